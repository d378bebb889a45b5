"""TLS when a certificate and key are configured: https + wss, Secure cookies, https origins."""

from __future__ import annotations

import asyncio
import datetime as dt
import ssl
import time
from pathlib import Path

import httpx
import uvicorn
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID
from websockets.asyncio.client import connect
from websockets.typing import Origin

from server.app import create_app
from server.cli.serve import WS_MAX_FRAME_BYTES
from server.http.auth import COOKIE_NAME
from server.settings import AuthSettings, ServerSettings, Settings
from tests.server.harness import VIEWER, make_users
from tests.util import MS, free_port


def _self_signed(folder: Path) -> tuple[Path, Path]:
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")])
    now = dt.datetime.now(dt.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=1))
        .not_valid_after(now + dt.timedelta(days=1))
        .add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost")]), critical=False)
        .sign(key, hashes.SHA256())
    )
    cert_path, key_path = folder / "cert.pem", folder / "key.pem"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )
    )
    return cert_path, key_path


async def test_tls_serves_https_and_wss_with_secure_cookies(tmp_path: Path) -> None:
    cert, key = _self_signed(tmp_path)
    state = tmp_path / "state"
    state.mkdir()
    make_users(state)
    port = free_port()
    settings = Settings(
        server=ServerSettings(host="localhost", port=port, state_dir=str(state), sim=True, viz3d=False),
        auth=AuthSettings(tls_cert=str(cert), tls_key=str(key)),
    )
    assert f"https://localhost:{port}" in settings.origins()
    app = create_app(settings)
    config = uvicorn.Config(
        app,
        host="127.0.0.1",
        port=port,
        ssl_certfile=str(cert),
        ssl_keyfile=str(key),
        ws_max_size=WS_MAX_FRAME_BYTES,
        ws_per_message_deflate=False,
        log_level="warning",
    )
    server = uvicorn.Server(config)
    task = asyncio.create_task(server.serve())
    deadline = time.monotonic() + 20000 * MS
    while not server.started:
        assert time.monotonic() < deadline and not task.done()
        await asyncio.sleep(10 * MS)
    base = f"https://localhost:{port}"
    ctx = ssl.create_default_context(cafile=str(cert))
    try:
        async with httpx.AsyncClient(base_url=base, verify=ctx, headers={"Origin": base}) as c:
            r = await c.post("/api/login", json={"username": VIEWER[0], "password": VIEWER[1]})
            assert r.status_code == 200
            assert "secure" in r.headers["set-cookie"].lower()
            cookie = r.cookies[COOKIE_NAME]
            # the plain-http origin of the same host is foreign under TLS
            r2 = await c.post("/api/logout", headers={"Origin": f"http://localhost:{port}"})
            assert r2.status_code == 403
        async with connect(
            f"wss://localhost:{port}/ws",
            ssl=ctx,
            origin=Origin(base),
            additional_headers={"Cookie": f"{COOKIE_NAME}={cookie}"},
        ) as ws:
            first = await asyncio.wait_for(ws.recv(), 5000 * MS)
            assert '"Hello"' in str(first)
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}") as plain:
            try:
                await plain.get("/api/health")
                raise AssertionError("plain http answered on the TLS port")
            except httpx.TransportError:
                pass
    finally:
        server.should_exit = True
        await asyncio.wait_for(task, 20000 * MS)
