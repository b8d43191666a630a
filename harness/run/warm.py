"""Starting a run's plant and controller warm: forked from a server that has imported them already.

A cold start is ``python -m plant_sim`` / ``python -m controller``: a fresh interpreter that imports MuJoCo,
pinocchio, Zenoh, PIQP and the project before it can say ready, about half a second each on this machine
(more where bytecode is not cached), two per scenario. Here one server process (``python -m
harness.run.warm``) imports them once (``PRELOAD``) and forks a child per process of a run; the child runs
the module as ``python -m`` would (``runpy``), with its own log, environment, session and run key. The
server opens no Zenoh session and loads no model, so a child starts as clean as a new interpreter that
happens to have its imports done. The server is single-threaded (a fork copies only the calling thread; a
lock held by another would stay held in the child forever).

Protocol, one JSON object per line: the client writes ``{"id", "module", "args", "log", "env", "key"}`` (key
in hex: the pipe to the server is the run's own, like the one ``--key-fd`` reads); the server answers
``{"id", "pid"}`` when it forked and ``{"pid", "code"}`` when a child ended (``code`` as Popen's returncode:
negative for a signal). Used by the suite's long-lived workers (``harness.run.worker --serve``); a single
``hil run`` starts cold. A process that needs another interpreter or host (``ip netns exec``), or another
start-up environment than the server's, starts cold too (``can_start_warm``).
"""

from __future__ import annotations

import importlib
import json
import os
import runpy
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from harness.contract import auth
from harness.run.processes import process_env

# imported by the server before it serves: the plant's and the controller's modules (by name, as the runner
# names them to start them cold), then every registered controller kind (PIQP for the Koopman MPC)
PRELOAD = ("plant_sim.process", "controller.process")
WARM_MODULES = frozenset({"plant_sim", "controller"})
# read when an interpreter starts, not when a module runs: a child asking for other values than the server
# started with must start cold
STARTUP_ENV = ("PYTHONPATH", "PYTHONHOME", "PYTHONHASHSEED", "PYTHONSAFEPATH", "PYTHONNOUSERSITE", "VIRTUAL_ENV")


# ------------------------------------------------------------------ server


def _child(req: dict) -> None:
    """In the fork: its own session, log, environment and key pipe, then the module as ``-m`` runs it."""
    os.setsid()  # as start_new_session: a Ctrl-C in the terminal reaches the runner, which stops it in order
    fd = os.open(req["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)  # nothing inherited but the three and the key pipe
    for sig in (signal.SIGCHLD, signal.SIGINT, signal.SIGTERM, signal.SIGPIPE):
        signal.signal(sig, signal.SIG_DFL)
    signal.set_wakeup_fd(-1)
    os.environ.clear()
    os.environ.update(req["env"])
    key_fd = auth.key_pipe(bytes.fromhex(req["key"]))
    sys.argv = [req["module"], *req["args"], "--key-fd", str(key_fd)]
    code: int | str | None = 0
    try:
        runpy.run_module(req["module"], run_name="__main__", alter_sys=True)
    except SystemExit as exc:
        code = exc.code
    except BaseException:
        import traceback

        traceback.print_exc()
        code = 1
    if isinstance(code, str):  # sys.exit("message"), as the interpreter says it
        print(code, file=sys.stderr)
        code = 1
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(int(code or 0))


def serve() -> int:
    """The server's loop: fork on each request on stdin, report forks and exits on stdout, end with stdin."""
    for name in PRELOAD:
        importlib.import_module(name)
    from harness.contract.controllers import controller_kinds

    controller_kinds()  # imports every registered kind's module
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # only to wake the select
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the runner stops its runs; the server ends with its stdin
    out = sys.stdout.buffer
    inp = sys.stdin.buffer.raw
    buf = b""
    open_ = True
    children = 0
    while open_ or children:
        ready, _, _ = select.select([inp, wake_r] if open_ else [wake_r], [], [], 1.0)
        if wake_r in ready:
            os.read(wake_r, 512)
        while children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                children = 0
                break
            if pid == 0:
                break
            children -= 1
            out.write(json.dumps({"pid": pid, "code": os.waitstatus_to_exitcode(status)}).encode() + b"\n")
            out.flush()
        if inp in ready:
            chunk = os.read(inp.fileno(), 65536)
            if not chunk:
                open_ = False
                continue
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                req = json.loads(line)
                pid = os.fork()
                if pid == 0:
                    os.close(wake_r)
                    os.close(wake_w)
                    _child(req)
                children += 1
                out.write(json.dumps({"id": req["id"], "pid": pid}).encode() + b"\n")
                out.flush()
    return 0


# ------------------------------------------------------------------ client


class WarmProcess:
    """A process forked by the warm server, with the parts of ``subprocess.Popen`` the runner uses."""

    def __init__(self, pid: int, args: list[str]) -> None:
        self.pid = pid
        self.args = args
        self.returncode: int | None = None
        self._ended = threading.Event()

    def _exited(self, code: int) -> None:
        self.returncode = code
        self._ended.set()

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if not self._ended.wait(timeout):
            raise subprocess.TimeoutExpired(self.args, timeout)
        return self.returncode

    def send_signal(self, signum: int) -> None:
        if self.returncode is None:
            try:
                os.kill(self.pid, signum)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class WarmServer:
    """This process's warm server: started on first use, with this process's environment less its secrets
    (``process_env``)."""

    def __init__(self) -> None:
        self.env = {k: os.environ.get(k) for k in STARTUP_ENV}
        # its children are forks: what the server's environment holds, /proc/<child>/environ shows
        self._proc = subprocess.Popen([sys.executable, "-m", "harness.run.warm"], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, start_new_session=True, env=process_env())
        self._lock = threading.Lock()
        self._next = 0
        self._forked: dict[int, tuple[threading.Event, list]] = {}
        self._live: dict[int, WarmProcess] = {}
        self._early: dict[int, int] = {}  # exits reported before the fork's answer was read
        threading.Thread(target=self._read, name="warm-server", daemon=True).start()

    def _read(self) -> None:
        for line in self._proc.stdout:
            msg = json.loads(line)
            with self._lock:
                if "id" in msg:
                    ev, slot = self._forked.pop(msg["id"])
                    slot.append(msg["pid"])
                    ev.set()
                elif msg["pid"] in self._live:
                    self._live.pop(msg["pid"])._exited(msg["code"])
                else:
                    self._early[msg["pid"]] = msg["code"]
        with self._lock:  # the server is gone: nobody who could tell us reaps its children any more
            orphans = list(self._live.values())
            self._live.clear()
            for ev, _slot in self._forked.values():
                ev.set()
        for p in orphans:
            threading.Thread(target=_watch_orphan, args=(p,), daemon=True).start()

    @property
    def alive(self) -> bool:
        return self._proc.poll() is None

    def stop(self, timeout_s: float) -> None:
        try:
            self._proc.stdin.close()
            self._proc.wait(timeout_s)
        except (OSError, subprocess.TimeoutExpired):
            self._proc.kill()
            self._proc.wait()

    def start(self, module: str, args: list[str], log: Path, env: dict[str, str], key: bytes) -> WarmProcess:
        ev, slot = threading.Event(), []
        with self._lock:
            rid = self._next
            self._next += 1
            self._forked[rid] = (ev, slot)
        req = {"id": rid, "module": module, "args": list(args), "log": str(log), "env": dict(env), "key": key.hex()}
        self._proc.stdin.write(json.dumps(req).encode() + b"\n")
        self._proc.stdin.flush()
        if not ev.wait(30.0) or not slot:
            raise OSError(f"the warm server did not start {module}")
        proc = WarmProcess(slot[0], [module, *args])
        with self._lock:
            if proc.pid in self._early:
                proc._exited(self._early.pop(proc.pid))
            else:
                self._live[proc.pid] = proc
        return proc


def wait_listening(port: int, proc, timeout_s: float) -> bool:
    """Wait until something listens on 127.0.0.1:``port`` (the kernel's table: no connection is made, so the
    listener sees nothing), ``proc`` exits, or ``timeout_s`` passes; True when it listens."""
    want = f"0100007F:{port:04X}"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            with open("/proc/net/tcp") as f:
                if any(cols[1] == want and cols[3] == "0A" for cols in (line.split() for line in f) if len(cols) > 3):
                    return True
        except OSError:
            return False  # no such table here: go on without waiting
        time.sleep(0.005)
    return False


UNKNOWN_EXIT = 255  # an orphan's exit status: nobody could read it


def _watch_orphan(p: WarmProcess) -> None:
    """A child whose server died: it ends when it is gone, its status unknown."""
    while not _gone(p.pid):
        time.sleep(0.05)
    p._exited(UNKNOWN_EXIT)


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
        return False
    except ProcessLookupError:
        return True


_server: WarmServer | None = None
_server_lock = threading.Lock()


def can_start_warm(module: str, env: dict[str, str]) -> bool:
    """Whether ``module`` may start as a fork of this process's warm server with ``env``."""
    if module not in WARM_MODULES:
        return False
    expected = _server.env if _server is not None else {k: os.environ.get(k) for k in STARTUP_ENV}
    return all(env.get(k) == v for k, v in expected.items())


def start_warm(module: str, args: list[str], log: Path, env: dict[str, str], key: bytes) -> WarmProcess:
    """``python -m module args`` as a fork of the warm server (see the module doc), its output in ``log``."""
    global _server
    with _server_lock:
        if _server is None or not _server.alive:
            _server = WarmServer()
        server = _server
    return server.start(module, args, log, env, key)


def stop_warm(timeout_s: float = 10.0) -> None:
    """End this process's warm server, if it has one (it ends with its stdin), and wait for it: for a process
    that used it once and goes on without it (a test)."""
    global _server
    with _server_lock:
        server, _server = _server, None
    if server is not None:
        server.stop(timeout_s)


if __name__ == "__main__":
    sys.exit(serve())
