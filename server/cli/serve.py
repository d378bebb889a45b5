"""``amr-console serve`` and ``amr-console passwd``.

``serve [--config FILE] [--sim] [--host HOST] [--port PORT] [--state-dir DIR]
[--pose odometry|fused|scanmatch] [--record PATH] [--tls auto]`` runs the onboard server (uvicorn) with
the simulated robot unless the config names hardware. On first start without users it
creates the operator ``admin`` with a random password and prints it once. It prints one
console URL per name it answers to (``server.http.netnames``); ``--tls auto`` serves HTTPS
with a self-signed certificate from the state dir (``server.http.tls_auto``).

``passwd USER [--role operator|viewer] [--state-dir DIR]`` sets a password; it is read from
stdin when stdin is not a terminal (one line), else prompted for twice.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

#: A websocket frame larger than this closes that one connection (1009).
WS_MAX_FRAME_BYTES = 64 * 1024


def _load(args: argparse.Namespace) -> Any:
    from server.settings import Settings, SettingsError, load_settings

    try:
        settings = load_settings(Path(args.config)) if args.config else Settings()
    except SettingsError as exc:
        print(f"amr-console: {exc}", file=sys.stderr)
        return None
    server = settings.server
    changes: dict[str, Any] = {}
    for name in ("host", "port", "record", "foxglove_port"):
        value = getattr(args, name, None)
        if value is not None:
            changes[name] = value
    if getattr(args, "state_dir", None) is not None:
        changes["state_dir"] = args.state_dir
    if getattr(args, "sim", False):
        changes["sim"] = True
    if getattr(args, "pose", None) is not None:
        changes["pose_source"] = args.pose
    return dataclasses.replace(settings, server=dataclasses.replace(server, **changes))


def _ensure_admin(state_dir: Path) -> None:
    import secrets

    from server.app import USERS_FILE
    from server.http.auth import UserStore

    users = UserStore(state_dir / USERS_FILE)
    if len(users) == 0:
        password = secrets.token_urlsafe(12)
        users.set_user("admin", password, "operator")
        print(f"created operator 'admin' with password: {password}", flush=True)
        print("(shown once; change it with: amr-console passwd admin)", flush=True)


def _serve(args: argparse.Namespace) -> int:
    settings = _load(args)
    if settings is None:
        return 2
    import logging

    import uvicorn

    from server.app import create_app

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    state_dir = settings.state_dir
    state_dir.mkdir(parents=True, exist_ok=True)
    _ensure_admin(state_dir)
    from server.http.netnames import console_urls, local_names

    host = settings.server.host
    names = local_names(host)
    if args.tls == "auto":
        if settings.tls:
            print("amr-console: --tls auto and auth.tls_cert/tls_key: give one or the other", file=sys.stderr)
            return 2
        from server.http.tls_auto import ensure_certificate

        cert = ensure_certificate(state_dir, names)
        made = "made a new" if cert.created else "using the"
        print(f"tls: {made} self-signed certificate {cert.cert_path}", flush=True)
        print(f"tls: SHA-256 fingerprint {cert.sha256_fingerprint}", flush=True)
        print("(check it against the browser's before trusting; docs/deployment.md)", flush=True)
        auth = dataclasses.replace(settings.auth, tls_cert=str(cert.cert_path), tls_key=str(cert.key_path))
        settings = dataclasses.replace(settings, auth=auth)
    app = create_app(settings, names=names)
    scheme = "https" if settings.tls else "http"
    shown = names if not settings.auth.trusted_hosts else settings.auth.trusted_hosts
    for url in console_urls(shown, scheme, settings.server.port):
        print(f"console: {url}", flush=True)
    config = uvicorn.Config(
        app,
        host=host,
        port=settings.server.port,
        ws_max_size=WS_MAX_FRAME_BYTES,
        # Map and scan frames are zlib/float32 already; per-message deflate per client
        # would cost CPU on every fan-out for little gain.
        ws_per_message_deflate=False,
        ssl_certfile=settings.auth.tls_cert,
        ssl_keyfile=settings.auth.tls_key,
        proxy_headers=False,
        log_level="info",
    )
    from server.http.netnames import IPV6_WILDCARDS, dual_stack_socket

    if host in IPV6_WILDCARDS:  # "::": IPv6 and IPv4 on one socket (asyncio's would be IPv6 only)
        try:
            sock = dual_stack_socket(settings.server.port)
        except OSError as exc:
            print(f"amr-console: cannot listen on [::]:{settings.server.port}: {exc}", file=sys.stderr)
            return 1
        uvicorn.Server(config).run(sockets=[sock])
        return 0
    uvicorn.Server(config).run()
    return 0


def _passwd(args: argparse.Namespace) -> int:
    import getpass

    from server.app import USERS_FILE
    from server.errors import AuthError
    from server.http.auth import UserStore

    if args.remove:
        try:
            removed = UserStore(Path(args.state_dir) / USERS_FILE).remove_user(args.user)
        except (AuthError, OSError) as exc:
            print(f"amr-console: {exc}", file=sys.stderr)
            return 1
        if not removed:
            print(f"amr-console: no user {args.user}", file=sys.stderr)
            return 1
        print(f"removed {args.user} (a running server ends their sessions within a second)")
        return 0
    if sys.stdin.isatty():
        password = getpass.getpass(f"new password for {args.user}: ")
        if getpass.getpass("again: ") != password:
            print("amr-console: the passwords differ", file=sys.stderr)
            return 1
    else:
        password = sys.stdin.readline().rstrip("\r\n")
    state_dir = Path(args.state_dir)
    try:
        users = UserStore(state_dir / USERS_FILE)
        existing = users.get(args.user)
        role = args.role or (existing.role if existing is not None else "operator")
        users.set_user(args.user, password, role)
    except AuthError as exc:
        print(f"amr-console: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"amr-console: cannot write {state_dir / USERS_FILE}: {exc.strerror}", file=sys.stderr)
        return 1
    print(f"password set for {args.user} ({role}); a running server ends their old sessions")
    return 0


def register(sub: argparse._SubParsersAction[Any]) -> None:
    """Register ``serve`` and ``passwd``."""
    p = sub.add_parser("serve", help="run the onboard server and console")
    p.add_argument("--config", help="settings TOML file (hardware URLs, limits, auth)")
    p.add_argument("--sim", action="store_true", help="drive the simulated robot")
    p.add_argument("--host", help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, help="port (default 8000)")
    p.add_argument("--state-dir", help="users, session key, autosaved map (default ./state)")
    p.add_argument("--pose", choices=["odometry", "fused", "scanmatch"], help="pose source")
    p.add_argument("--record", help="record the run to this MCAP file from the start")
    p.add_argument(
        "--tls",
        choices=["auto"],
        help="auto: HTTPS with a self-signed certificate kept in the state dir (made on first run)",
    )
    p.add_argument(
        "--foxglove-port",
        type=int,
        metavar="PORT",
        help="also serve a live Foxglove websocket (scan, pose, grid) on 127.0.0.1:PORT (no auth)",
    )
    p.set_defaults(func=_serve)

    q = sub.add_parser("passwd", help="set a user's password (stdin when not a terminal)")
    q.add_argument("user")
    q.add_argument("--role", choices=["operator", "viewer"], help="role (new users: operator)")
    q.add_argument("--state-dir", default="state", help="the server's state dir (default ./state)")
    q.add_argument("--remove", action="store_true", help="remove the user instead")
    q.set_defaults(func=_passwd)
