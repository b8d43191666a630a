"""Opening Zenoh sessions the way every process of a run does.

Default: peer mode on loopback with explicit links only. The runner listens on
``tcp/127.0.0.1:PORT``; the plant listens on a second port the runner chose and
connects to the runner; the controller connects to both. In peer mode nothing
routes for others, so every pair that talks needs its own link. Scouting is off
(multicast and gossip): gossip-made links were seen to come up with the
subscriptions of one side missing when two peers dialled each other at once,
which left the plant's states unheard; one dialler per link avoids that race.
Two runs side by side never meet.

A Zenoh configuration file (``--zenoh-config FILE`` or ``HIL_ZENOH_CONFIG``)
replaces all of that, e.g. to point every process at a ``zenohd`` router on
another machine (see ``config/zenoh/``). Each process may have its own
(``--zenoh-config NODE=FILE``, ``node_configs``): over mutual TLS each presents
its own certificate, and the router's access control tells them apart by it
(``fr3_bridge/zenoh/``).
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from pathlib import Path
from typing import Mapping, Sequence

import zenoh

from harness.contract import vocabulary as vocab
from harness.contract.errors import ConfigError

ENV_CONFIG = "HIL_ZENOH_CONFIG"
CONFIG_NODES = (vocab.RUNNER, vocab.PLANT, vocab.CONTROLLER)  # each opens one session: the runner's holds the recorder
ZenohConfigs = str | Path | Sequence[str | Path] | Mapping[str, str | Path] | None  # what node_configs reads


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ep(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def loopback_config(listen: list[int], connect: list[int]) -> dict:
    return {
        "mode": "peer",
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "listen": {"endpoints": [_ep(p) for p in listen]},
        "connect": {"endpoints": [_ep(p) for p in connect]},
    }


def config_file_in_use(config_file: str | Path | None) -> str | None:
    """The Zenoh configuration file a process will use: the one given, else $HIL_ZENOH_CONFIG, else none."""
    return str(config_file) if config_file else (os.environ.get(ENV_CONFIG) or None)


def node_configs(spec: ZenohConfigs) -> dict[str, str]:
    """The Zenoh configuration file of each of the run's sessions ({node: file} for every node of
    ``CONFIG_NODES``), or {} when the run is on loopback peer links.

    ``spec``: ``FILE`` (every process; $HIL_ZENOH_CONFIG when none is given), ``NODE=FILE`` entries (a bare
    ``FILE`` among them is the default for the nodes not named), or a mapping {node: file}. Every node needs
    a file once any has one: a process on loopback links would never meet the others on a router.
    """
    if isinstance(spec, Mapping):
        entries = [f"{node}={file}" for node, file in spec.items()]
    elif isinstance(spec, (str, Path)):
        entries = [str(spec)]
    else:
        entries = [str(e) for e in spec or ()]
    if not entries:
        default = config_file_in_use(None)
        entries = [default] if default else []
    every: str | None = None
    named: dict[str, str] = {}
    for entry in entries:
        node, sep, file = entry.partition("=")
        if sep and node in CONFIG_NODES:
            if node in named:
                raise ConfigError(f"zenoh config: {node} is given twice ({named[node]}, {file})")
            named[node] = file
        elif sep and "/" not in node and "." not in node:  # looks like NODE=FILE with a mistyped node
            raise ConfigError(f"zenoh config {entry}: unknown node {node!r}; nodes are {', '.join(CONFIG_NODES)}")
        elif every is not None:
            raise ConfigError(f"zenoh config: two files for every process ({every}, {entry}); name the node of "
                              "one (NODE=FILE)")
        else:
            every = entry
    if every is None and not named:
        return {}
    missing = [n for n in CONFIG_NODES if n not in named and every is None]
    if missing:
        raise ConfigError(f"zenoh config: no file for {', '.join(missing)} (give NODE=FILE for each of "
                          f"{', '.join(CONFIG_NODES)}, or a FILE for the nodes not named)")
    return {n: named.get(n, every) for n in CONFIG_NODES}


def read_config(config_file: str | Path) -> zenoh.Config:
    """A Zenoh configuration file, parsed; ConfigError naming the file when it is missing or does not parse."""
    path = Path(config_file)
    if not path.is_file():
        raise ConfigError(f"zenoh config {path}: no such file")
    try:
        return zenoh.Config.from_file(str(path))
    except Exception as exc:  # zenoh raises its own ZError with the parser's message
        raise ConfigError(f"zenoh config {path}: {exc}") from None


def open_session(
    port: int | None,
    *,
    hub: bool = False,
    listen_port: int | None = None,
    connect_ports: tuple[int, ...] = (),
    config_file: str | Path | None = None,
) -> zenoh.Session:
    """Open a session: from ``config_file`` (or $HIL_ZENOH_CONFIG) if given, else loopback peer.

    ``hub``: listen on ``port``; otherwise connect to it. ``listen_port`` and
    ``connect_ports`` add the direct links between the run's other processes.
    """
    config_file = config_file_in_use(config_file)
    if config_file:
        conf = read_config(config_file)
    else:
        if port is None:
            raise ValueError("open_session needs a port or a zenoh config file")
        listen = [port] if hub else []
        connect = [] if hub else [port]
        if listen_port is not None:
            listen.append(listen_port)
        connect.extend(connect_ports)
        conf = zenoh.Config.from_json5(json.dumps(loopback_config(listen, connect)))
    return zenoh.open(conf)


def wait_unlinked(session: zenoh.Session, timeout_s: float) -> bool:
    """Wait until ``session`` has no peer and no router linked (True) or ``timeout_s`` passed (False).

    Zenoh reads a link in order and closes it after the last message on it (a peer's close, or the end of the
    stream of a process that exited), so once the processes that were linked to this Zenoh session have exited
    and their links are gone, every sample they sent has reached its subscribers."""
    deadline = time.monotonic() + timeout_s
    while True:
        if not any(True for _ in session.info.peers_zid()) and not any(True for _ in session.info.routers_zid()):
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.002)


# How zenoh-python names the Python thread that runs a subscriber's callback (one per subscriber; it ends
# once the subscriber is undeclared or its session closed)
CALLBACK_THREAD = "(pyo3-closure)"


def callbacks_ended(timeout_s: float) -> bool:
    """Wait up to ``timeout_s`` for Zenoh's daemon callback threads to end; True when none is left.

    Why a process must not finalize with one alive: zenoh-python gives each subscriber a Python thread that
    waits in Zenoh's receive with the GIL released, daemon when the subscriber was declared on a daemon
    thread (``hil conform``'s runner thread, a suite executor's). A sample, or the close of its session,
    that wakes it while the interpreter finalizes makes it ask for the GIL; CPython ends such a thread with
    ``pthread_exit``, whose forced unwind meets PyO3's ``catch_unwind``, and glibc aborts the process with
    "FATAL: exception not rethrown" (exit 134), after the command's output."""
    deadline = time.monotonic() + timeout_s
    for t in threading.enumerate():
        if t.daemon and t.name.endswith(CALLBACK_THREAD):
            t.join(max(0.0, deadline - time.monotonic()))
    return not any(t.daemon and t.name.endswith(CALLBACK_THREAD) and t.is_alive() for t in threading.enumerate())
