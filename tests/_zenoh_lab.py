"""A Zenoh lab for tests: throwaway certificate authorities for mutual TLS, and a router as a real process.

Leaf certificates carry both serverAuth and clientAuth: rustls (Zenoh's TLS) checks the extended key usage of
whichever side presents one, and one kind of leaf keeps the helper small. Keys are P-256 in PKCS#8 PEM, which
Zenoh reads.
"""

from __future__ import annotations

import datetime as _dt
import ipaddress
import subprocess
import sys
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID


@dataclass(frozen=True)
class Identity:
    """A certificate and its private key, as PEM files."""

    cert: Path
    key: Path


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    path.chmod(0o600)
    return path


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


class CertificateAuthority:
    """A CA whose certificate is ``folder/ca.pem``, issuing leaves as ``folder/<stem>-cert.pem`` and
    ``folder/<stem>-key.pem``: the file names of fr3_bridge/zenoh/'s recipes."""

    def __init__(self, folder: Path, name: str) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self._key = ec.generate_private_key(ec.SECP256R1())
        subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"{name} CA")])
        now = _dt.datetime.now(_dt.timezone.utc)
        self._cert = (
            x509.CertificateBuilder().subject_name(subject).issuer_name(subject)
            .public_key(self._key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - _dt.timedelta(minutes=5)).not_valid_after(now + _dt.timedelta(days=1))
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(self._key.public_key()), critical=False)
            .sign(self._key, hashes.SHA256())
        )
        self.cert = _write(folder / "ca.pem", self._cert.public_bytes(serialization.Encoding.PEM))

    def issue(self, common_name: str, stem: str | None = None, *,
              hosts: tuple[str, ...] = ("localhost", "127.0.0.1")) -> Identity:
        """A leaf with CN ``common_name``; ``hosts`` become its subject alternative names (a router's name as its
        clients dial it, which ``verify_name_on_connect`` checks)."""
        key = ec.generate_private_key(ec.SECP256R1())
        now = _dt.datetime.now(_dt.timezone.utc)
        sans: list[x509.GeneralName] = []
        for h in hosts:
            try:
                sans.append(x509.IPAddress(ipaddress.ip_address(h)))
            except ValueError:
                sans.append(x509.DNSName(h))
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)]))
            .issuer_name(self._cert.subject).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - _dt.timedelta(minutes=5)).not_valid_after(now + _dt.timedelta(days=1))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(self._key.public_key()), critical=False)
            .sign(self._key, hashes.SHA256())
        )
        stem = stem or common_name
        return Identity(_write(self.folder / f"{stem}-cert.pem", cert.public_bytes(serialization.Encoding.PEM)),
                        _write(self.folder / f"{stem}-key.pem", _key_pem(key)))


ROUTER = """
import sys, zenoh
session = zenoh.open(zenoh.Config.from_file(sys.argv[1]))
print("up", flush=True)
sys.stdin.read()  # until the test closes our stdin (or dies): the router never outlives it
"""


@contextmanager
def router(config_file: Path) -> Iterator[subprocess.Popen]:
    """A Zenoh router process opened from ``config_file``, up (listening) when this yields."""
    proc = subprocess.Popen([sys.executable, "-c", ROUTER, str(config_file)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline().strip()
        if line != "up":
            raise RuntimeError(f"the router did not start from {config_file}: {proc.stderr.read()}")
        yield proc
    finally:
        proc.kill()
        proc.wait()
