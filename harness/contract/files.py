"""Reading a file a user named (a scenario, a suite, a robot description, a summary): one way, with limits.

A user may name anything: a FIFO (an ordinary ``open`` waits for a writer, and ignores SIGTERM while it
waits), a device (``/dev/zero`` never ends), a folder, a file of gigabytes. ``read_user_bytes`` opens
without blocking, refuses what is not a regular file, and reads at most its limit; ``load_yaml`` parses
with the same limits and turns a nesting too deep for the parser into an error of the file. Each raises
the caller's error class (a ``HilError``) with a message naming the file and the reason.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any

import yaml

from harness.contract.errors import HilError

KIB, MIB = 1 << 10, 1 << 20
TEXT_LIMIT = 4 * MIB  # a scenario, suite, mapping or summary: kilobytes; more is not something a person wrote
ROBOT_LIMIT = 64 * MIB  # a URDF/MJCF: an arm with every visual inline is a few MB


def _kind(mode: int) -> str:
    return ("a folder" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode)
            else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "not a regular file")


def read_user_bytes(path: str | Path, error: type[HilError], *, limit: int = TEXT_LIMIT, what: str = "file") -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes; ``error`` (naming the file) otherwise."""
    try:  # O_NONBLOCK: opening a FIFO must not wait for a writer; reads of a regular file ignore it
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise error(f"{path}: cannot read the {what}: {exc.strerror}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise error(f"{path}: the {what} is {_kind(mode)}, not a regular file")
        chunks, n = [], 0
        while n <= limit:  # st_size may lie (/proc) or grow: count what is read, never more than limit + 1
            chunk = os.read(fd, min(limit + 1 - n, MIB))
            if not chunk:
                break
            chunks.append(chunk)
            n += len(chunk)
    except OSError as exc:
        raise error(f"{path}: cannot read the {what}: {exc.strerror}") from None
    finally:
        os.close(fd)
    if n > limit:
        raise error(f"{path}: the {what} is larger than {limit // MIB} MiB, the most the harness reads of one")
    return b"".join(chunks)


def read_user_text(path: str | Path, error: type[HilError], *, limit: int = TEXT_LIMIT, what: str = "file") -> str:
    """``read_user_bytes`` as UTF-8 text."""
    data = read_user_bytes(path, error, limit=limit, what=what)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: the {what} is not UTF-8 text (byte {exc.start})") from None


def parse_yaml(text: str, source: str, error: type[HilError]) -> Any:
    """YAML (or JSON) text; ``error`` for a syntax error or a nesting deeper than the parser goes."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise error(f"{source}: not valid YAML: {exc}") from None
    except RecursionError:  # the parser recurses per level: thousands of [[[ ... are not a scenario
        raise error(f"{source}: not valid YAML: nested too deeply") from None


def load_yaml(path: str | Path, error: type[HilError], *, what: str = "file") -> Any:
    """A YAML file read with ``read_user_text`` and parsed with ``parse_yaml``."""
    return parse_yaml(read_user_text(path, error, what=what), str(path), error)


def load_json(path: str | Path, error: type[HilError], *, what: str = "file") -> Any:
    """A JSON file read with ``read_user_text``; ``error`` when it does not parse."""
    try:
        return json.loads(read_user_text(path, error, what=what))
    except (ValueError, RecursionError) as exc:
        raise error(f"{path}: the {what} is not JSON: {exc if isinstance(exc, ValueError) else 'nested too deeply'}") from None
