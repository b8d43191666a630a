"""Signed seals: an Ed25519 signature, with a key the user holds, over everything a sealed log claims.

``hil keygen --out lab.key`` writes ``lab.key`` (the private key, PEM, mode 0600) and ``lab.key.pub``
(the public key). ``hil run --sign-key lab.key`` (or ``$HIL_SIGN_KEY``) signs each log's seal;
``hil audit LOG --key lab.key.pub`` verifies it.

What is signed (``statement``): the seal record (per-channel message counts and SHA-256 digests, the
outcome, the time), every other metadata record (run, scenario text and effective scenario, versions,
recorder counters, metrics) and the SHA-256 of every attachment (scenario file, reference, model).

What a valid signature proves: the log is, byte for byte in every message, metadata record and
attachment, what a holder of the private key sealed; editing a failure out and re-sealing with the
project's own ``seal_log`` does not reproduce it. What it does not prove: that the machine that held
the key ran the plant it claims (a compromised runner signs whatever it records), or that the arm was
real rather than simulated beyond what the log itself says (its ``run`` metadata and channels).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from harness.contract.errors import ConfigError

ENV_SIGN_KEY = "HIL_SIGN_KEY"


def statement(seal: dict[str, str], metadata: dict[str, dict[str, str]], attachments: dict[str, bytes]) -> bytes:
    """The bytes a seal's signature covers: a SHA-256 over a canonical JSON of the log's claims."""
    doc = {
        "seal": {k: v for k, v in seal.items() if k not in ("signature", "public_key")},
        "metadata": {name: rec for name, rec in metadata.items() if name != "seal"},
        "attachments": {name: hashlib.sha256(data).hexdigest() for name, data in attachments.items()},
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()).digest()


def generate_keypair(path: Path) -> tuple[Path, Path]:
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    key = Ed25519PrivateKey.generate()
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    pub = key.public_key().public_bytes(serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo)
    path = Path(path)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise ConfigError(f"{path}: exists; refusing to overwrite a signing key") from None
    with os.fdopen(fd, "wb") as f:
        f.write(pem)
    pub_path = path.with_name(path.name + ".pub")
    pub_path.write_bytes(pub)
    return path, pub_path


def load_private_key(path: str | Path):
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    return _load(Path(path), "signing key", "private", lambda b: serialization.load_pem_private_key(b, password=None),
                 Ed25519PrivateKey)


def load_public_key(path: str | Path):
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

    return _load(Path(path), "public key", "public", serialization.load_pem_public_key, Ed25519PublicKey)


def _load(path: Path, what: str, kind: str, parse, cls):
    try:
        key = parse(path.read_bytes())
    except OSError as exc:
        raise ConfigError(f"{what} {path}: cannot read: {exc.strerror}") from None
    except ValueError as exc:
        raise ConfigError(f"{what} {path}: not a PEM {kind} key ({exc})") from None
    if not isinstance(key, cls):
        raise ConfigError(f"{what} {path}: not an Ed25519 key (make one with hil keygen)")
    return key


def public_key_hex(key) -> str:
    from cryptography.hazmat.primitives import serialization

    return key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw).hex()


def sign(private_key, message: bytes) -> tuple[str, str]:
    """(signature hex, the signer's raw public key hex)."""
    return private_key.sign(message).hex(), public_key_hex(private_key.public_key())


def verify(public_key, message: bytes, signature_hex: str) -> bool:
    from cryptography.exceptions import InvalidSignature

    try:
        public_key.verify(bytes.fromhex(signature_hex), message)
    except (InvalidSignature, ValueError):
        return False
    return True
