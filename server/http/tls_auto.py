"""``serve --tls auto``: a self-signed certificate for the names the console answers to.

On first start the server makes an ECDSA P-256 key and a self-signed certificate whose
subjectAltName lists every name and address of :func:`server.http.netnames.local_names`,
and keeps both in the state dir (``tls/cert.pem``, ``tls/key.pem``, key mode 0600). Later
starts reuse them, so the fingerprint an operator trusted stays the same; a new one is made
only when the certificate no longer covers a name (a new DHCP address, a renamed host), is
unreadable, or expires within :data:`RENEW_BEFORE`.

There is no CA: an operator checks the SHA-256 fingerprint printed at start-up against the
one the browser shows, then trusts the certificate (``docs/deployment.md``).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from server.atomic import atomic_write

TLS_DIR = "tls"
VALIDITY = dt.timedelta(days=825)
RENEW_BEFORE = dt.timedelta(days=30)


@dataclass(frozen=True, slots=True)
class AutoCert:
    """The certificate in force and whether this start made it."""

    cert_path: Path
    key_path: Path
    sha256_fingerprint: str  # "AB:CD:..." as browsers show it
    created: bool


def fingerprint(cert: x509.Certificate) -> str:
    """The SHA-256 fingerprint of a certificate, colon-separated upper-case hex."""
    return ":".join(f"{b:02X}" for b in cert.fingerprint(hashes.SHA256()))


def _san_entries(names: Iterable[str]) -> list[x509.GeneralName]:
    out: list[x509.GeneralName] = []
    for name in names:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(name)))
        except ValueError:
            out.append(x509.DNSName(name))
    return out


def _covers(cert: x509.Certificate, names: Iterable[str], now: dt.datetime) -> bool:
    if cert.not_valid_after_utc - RENEW_BEFORE < now or cert.not_valid_before_utc > now:
        return False
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return False
    have = set(san)
    return all(entry in have for entry in _san_entries(names))


def ensure_certificate(
    state_dir: Path,
    names: Iterable[str],
    *,
    now: Callable[[], dt.datetime] = lambda: dt.datetime.now(dt.UTC),
) -> AutoCert:
    """The state dir's certificate for ``names``, made (or remade) when needed."""
    wanted = list(dict.fromkeys(names))
    if not wanted:
        raise ValueError("a certificate needs at least one name")
    folder = Path(state_dir) / TLS_DIR
    cert_path, key_path = folder / "cert.pem", folder / "key.pem"
    t = now()
    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        serialization.load_pem_private_key(key_path.read_bytes(), password=None)
        if _covers(cert, wanted, t):
            return AutoCert(cert_path, key_path, fingerprint(cert), created=False)
    except (OSError, ValueError):
        pass  # none yet, or unreadable: make a new one
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name(
        [
            x509.NameAttribute(NameOID.COMMON_NAME, wanted[0][:64]),
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "amr-console (self-signed)"),
        ]
    )
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(t - dt.timedelta(minutes=5))
        .not_valid_after(t + VALIDITY)
        .add_extension(x509.SubjectAlternativeName(_san_entries(wanted)), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .sign(key, hashes.SHA256())
    )
    folder.mkdir(parents=True, exist_ok=True)
    key_pem = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    atomic_write(key_path, key_pem, 0o600)
    atomic_write(cert_path, cert.public_bytes(serialization.Encoding.PEM), 0o644)
    return AutoCert(cert_path, key_path, fingerprint(cert), created=True)
