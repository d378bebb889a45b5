"""``serve --tls auto``: the self-signed certificate, made once, kept and reused, remade when it
no longer fits. (The console over it in Chromium: ``tests/web/test_console_field.py``.)"""

from __future__ import annotations

import datetime as dt
import re
import stat
from pathlib import Path

import pytest
from cryptography import x509

from server.http.tls_auto import TLS_DIR, ensure_certificate

NAMES = ["robot7.local", "robot7", "10.0.0.7", "localhost", "127.0.0.1"]


def _san(path: Path) -> list[str]:
    cert = x509.load_pem_x509_certificate(path.read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    return [str(v) for v in san.get_values_for_type(x509.DNSName)] + [
        str(v) for v in san.get_values_for_type(x509.IPAddress)
    ]


def test_made_once_then_reused(tmp_path: Path) -> None:
    first = ensure_certificate(tmp_path, NAMES)
    assert first.created and re.fullmatch(r"([0-9A-F]{2}:){31}[0-9A-F]{2}", first.sha256_fingerprint)
    assert sorted(_san(first.cert_path)) == sorted(NAMES)
    assert stat.S_IMODE(first.key_path.stat().st_mode) == 0o600
    assert first.cert_path.parent == tmp_path / TLS_DIR
    again = ensure_certificate(tmp_path, NAMES[1:])  # a subset is still covered
    assert not again.created and again.sha256_fingerprint == first.sha256_fingerprint


def test_remade_for_a_new_address_or_near_expiry_or_a_broken_file(tmp_path: Path) -> None:
    first = ensure_certificate(tmp_path, NAMES)
    moved = ensure_certificate(tmp_path, [*NAMES, "10.0.0.9"])
    assert moved.created and moved.sha256_fingerprint != first.sha256_fingerprint
    assert "10.0.0.9" in _san(moved.cert_path)
    later = ensure_certificate(tmp_path, NAMES, now=lambda: dt.datetime.now(dt.UTC) + dt.timedelta(days=800))
    assert later.created
    later.cert_path.write_text("not a certificate")
    assert ensure_certificate(tmp_path, NAMES).created


def test_no_names_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="at least one name"):
        ensure_certificate(tmp_path, [])
