"""The names this machine answers to on its network, for the Host and Origin checks.

Bound to loopback the console is reached as ``localhost``/``127.0.0.1`` only. Bound to all
interfaces (``0.0.0.0``, ``::``) or to one address, an operator on the robot's LAN types the
robot's address or name, so by default the server trusts (:func:`local_names`):

* the machine's hostname and ``<hostname>.local`` (mDNS, as avahi announces it);
* the IPv4 addresses of its interfaces (all of them for a wildcard bind, else the bound one);
* ``localhost`` and ``127.0.0.1``.

A DNS-rebinding attack points a foreign name at one of these addresses: that Host header
still names the foreign host, so it stays refused. ``auth.trusted_hosts`` and
``auth.allowed_origins`` replace the defaults when set.

IPv6 addresses are left out: Starlette's TrustedHostMiddleware cuts the Host header at the
first ``:``, so a ``[fd00::2]:8000`` Host can never match; reach the robot by name instead.
"""

from __future__ import annotations

import ipaddress
import socket
from collections.abc import Callable, Iterable, Mapping, Sequence

WILDCARD_HOSTS = frozenset({"0.0.0.0", "::", ""})
LOOPBACK_NAMES = ("localhost", "127.0.0.1")

#: Interface name -> addresses, the shape of ``psutil.net_if_addrs()`` reduced to strings.
InterfaceLister = Callable[[], Mapping[str, Sequence[str]]]


def interface_addresses() -> dict[str, list[str]]:
    """Every interface's addresses as strings (psutil; IPv4, IPv6 and link-layer mixed)."""
    import psutil

    out: dict[str, list[str]] = {}
    for name, addrs in psutil.net_if_addrs().items():
        out[name] = [a.address for a in addrs if a.family in (socket.AF_INET, socket.AF_INET6)]
    return out


def _ipv4(text: str) -> ipaddress.IPv4Address | None:
    try:
        addr = ipaddress.ip_address(text.split("%", 1)[0])
    except ValueError:
        return None
    return addr if isinstance(addr, ipaddress.IPv4Address) else None


def is_loopback_bind(host: str) -> bool:
    """True for a bind host only this machine reaches (127.x, ::1, ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _valid_hostname(name: str) -> bool:
    labels = name.rstrip(".").split(".")
    return (
        bool(name)
        and len(name) <= 253
        and all(0 < len(label) <= 63 and all(c.isalnum() or c == "-" for c in label) for label in labels)
    )


def local_names(
    bind_host: str,
    *,
    interfaces: InterfaceLister = interface_addresses,
    hostname: Callable[[], str] = socket.gethostname,
) -> tuple[str, ...]:
    """The host names and addresses the console answers to when bound to ``bind_host``.

    Ordered for display: ``<hostname>.local``, the hostname, the LAN addresses, then
    ``localhost`` and ``127.0.0.1``. A loopback bind gives the loopback names (plus the bind
    host itself if it is a name such as ``127.0.0.2``); a bind to one address or name gives
    that one plus the hostname names.
    """
    names: list[str] = []

    def add(name: str) -> None:
        if name and name not in names:
            names.append(name)

    if is_loopback_bind(bind_host):
        add(bind_host)
    else:
        host = hostname().strip().lower()
        if _valid_hostname(host) and host != "localhost":
            short = host.split(".", 1)[0]
            add(f"{short}.local")
            add(host)
        if bind_host in WILDCARD_HOSTS:
            found: list[ipaddress.IPv4Address] = []
            for addrs in interfaces().values():
                for text in addrs:
                    addr = _ipv4(text)
                    if addr is not None and not addr.is_loopback and not addr.is_link_local:
                        found.append(addr)
            for addr in sorted(set(found)):
                add(str(addr))
        else:
            add(bind_host)
    for name in LOOPBACK_NAMES:
        add(name)
    return tuple(names)


def console_urls(names: Iterable[str], scheme: str, port: int) -> list[str]:
    """One console URL per name, in the order given (for the start-up message)."""
    default_port = (scheme == "http" and port == 80) or (scheme == "https" and port == 443)
    out = []
    for h in names:
        shown = f"[{h}]" if ":" in h else h
        out.append(f"{scheme}://{shown}/" if default_port else f"{scheme}://{shown}:{port}/")
    return out
