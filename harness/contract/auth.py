"""Who may speak on a run's namespace: a per-run key and a MAC on every message.

The runner makes a fresh 32-byte key per run and hands it to each process it starts out of band: an
inherited pipe (``--key-fd N``; the key never touches a disk or a command line), or a file only its
owner can read (``--key-file F``, mode 0600, for a process started by hand or on another machine).
Every message a run's process puts carries, in its Zenoh attachment, its sequence number and a MAC:

    attachment = seq (8 bytes, little endian) || HMAC-SHA256(key, key_expr || seq || payload)[:16]

``key_expr`` is the full Zenoh key (``NS/channel``), so a message cannot be moved to another channel
or run. Receivers that act on messages (the plant on commands and the runner's start/stop, the
controller on states, the runner on statuses, the recorder on everything) drop what does not verify
and count it. An 8-byte attachment (the sequence number alone) is what ``hil replay`` and hand-made
publishers send: it is readable, but never authentic.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import struct
from pathlib import Path

from harness.contract.errors import ConfigError

KEY_BYTES = 32
MAC_BYTES = 16  # HMAC-SHA256 truncated to 128 bits: a forger has one try per message, per run key
SEQ_BYTES = 8
_SEQ = struct.Struct("<Q")


def new_key() -> bytes:
    return secrets.token_bytes(KEY_BYTES)


_KEYED: dict[bytes, "hmac.HMAC"] = {}  # key -> HMAC already keyed: a copy skips re-keying (two SHA-256 blocks)


def mac(key: bytes, key_expr: str, seq: int, payload: bytes) -> bytes:
    base = _KEYED.get(key)
    if base is None:
        base = _KEYED[key] = hmac.new(key, digestmod=hashlib.sha256)
    h = base.copy()
    h.update(key_expr.encode())
    h.update(_SEQ.pack(seq))
    h.update(payload)
    return h.digest()[:MAC_BYTES]


def signed_attachment(key: bytes, key_expr: str, seq: int, payload: bytes) -> bytes:
    return _SEQ.pack(seq) + mac(key, key_expr, seq, payload)


def plausible(attachment: bytes | None) -> bool:
    """Whether an attachment could carry a MAC at all: what fails this is refused before its payload is read."""
    return attachment is not None and len(attachment) == SEQ_BYTES + MAC_BYTES


def verify(key: bytes, key_expr: str, payload: bytes, attachment: bytes | None) -> int | None:
    """The sequence number of an authentic message, else None (unsigned, wrong key, altered, moved)."""
    if not plausible(attachment):
        return None
    seq = _SEQ.unpack_from(attachment)[0]
    if not hmac.compare_digest(attachment[SEQ_BYTES:], mac(key, key_expr, seq, payload)):
        return None
    return seq


# ---------------------------------------------------------------- handing the key to a process


def key_pipe(key: bytes) -> int:
    """A pipe holding ``key``: returns the read end, for ``subprocess.Popen(pass_fds=...)`` and ``--key-fd``.

    The caller closes it after the child started."""
    r, w = os.pipe()
    try:
        os.write(w, key)
    finally:
        os.close(w)
    return r


def read_key_fd(fd: int) -> bytes:
    try:
        with os.fdopen(fd, "rb") as f:
            key = f.read(KEY_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"--key-fd {fd}: cannot read the run key: {exc.strerror}") from None
    return _checked(key, f"--key-fd {fd}")


def write_key_file(key: bytes, path: Path) -> Path:
    """The key in a file only its owner can read (created that way: never readable by others, even briefly)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key)
    return path


def read_key_file(path: str | Path) -> bytes:
    path = Path(path)
    try:
        mode = path.stat().st_mode
        key = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"key file {path}: cannot read: {exc.strerror}") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"key file {path}: readable by others (mode {stat.S_IMODE(mode):o}); chmod 600 it")
    return _checked(key, f"key file {path}")


def _checked(key: bytes, where: str) -> bytes:
    if len(key) != KEY_BYTES:
        raise ConfigError(f"{where}: a run key is {KEY_BYTES} bytes, got {len(key)}")
    return key
