"""The names this machine answers to on its network, for the Host and Origin checks.

Bound to loopback the console is reached as ``localhost``/``127.0.0.1`` only. Bound to all
interfaces (``0.0.0.0``, ``::``) or to one address, an operator on the robot's LAN types the
robot's address or name, so by default the server trusts (:func:`local_names`):

* the machine's hostname and ``<hostname>.local`` (mDNS, as avahi or ``server.mdns``
  announces it);
* the IPv4 addresses of its interfaces (all of them for a wildcard bind, else the bound one);
* with ``::`` (which listens on IPv6 and, dual-stack, IPv4) also the global and unique-local
  IPv6 addresses, and ``::1``. Link-local ``fe80::`` addresses are left out: a browser URL
  cannot carry their zone (``%eth0``). ``0.0.0.0`` listens on IPv4 only, so it offers none;
* ``localhost`` and ``127.0.0.1``.

IPv6 addresses are kept bare here; the Host check compares them bracketed (``[fd00::2]``,
as Starlette >= 1.10 parses a Host header) and URLs show them bracketed
(``http://[fd00::2]:8000/``).

A DNS-rebinding attack points a foreign name at one of these addresses: that Host header
still names the foreign host, so it stays refused. ``auth.trusted_hosts`` and
``auth.allowed_origins`` replace the defaults when set.
"""

from __future__ import annotations

import ipaddress
import socket
from collections.abc import Callable, Iterable, Mapping, Sequence

WILDCARD_HOSTS = frozenset({"0.0.0.0", "::", ""})
#: Wildcard binds that listen on IPv6 (Linux dual-stack: IPv4 too).
IPV6_WILDCARDS = frozenset({"::", ""})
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


def _address(text: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    try:
        return ipaddress.ip_address(text.split("%", 1)[0])
    except ValueError:
        return None


def host_header_form(name: str) -> str:
    """``name`` as it appears in a Host header or URL: IPv6 addresses bracketed."""
    return f"[{name}]" if ":" in name and not name.startswith("[") else name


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
            v4: set[ipaddress.IPv4Address] = set()
            v6: set[ipaddress.IPv6Address] = set()
            for addrs in interfaces().values():
                for text in addrs:
                    addr = _address(text)
                    if addr is None or addr.is_loopback or addr.is_link_local or addr.is_multicast:
                        continue
                    if isinstance(addr, ipaddress.IPv4Address):
                        v4.add(addr)
                    elif bind_host in IPV6_WILDCARDS and addr.ipv4_mapped is None:
                        v6.add(addr)
            for a4 in sorted(v4):
                add(str(a4))
            for a6 in sorted(v6):
                add(str(a6))
        else:
            add(bind_host)
    for name in LOOPBACK_NAMES:
        add(name)
    if bind_host in IPV6_WILDCARDS or bind_host == "::1":
        add("::1")
    return tuple(names)


def dual_stack_socket(port: int) -> socket.socket:
    """A listening-ready TCP socket on ``[::]:port`` that takes IPv4 too (``IPV6_V6ONLY`` off).

    uvicorn binds ``--host ::`` through asyncio, which makes an IPv6-only socket; handing it
    this one instead makes ``::`` mean "every address, both families"."""
    sock = socket.socket(socket.AF_INET6, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 0)
        sock.bind(("::", port))
    except OSError:
        sock.close()
        raise
    sock.set_inheritable(True)
    return sock


def console_urls(names: Iterable[str], scheme: str, port: int) -> list[str]:
    """One console URL per name, in the order given (for the start-up message)."""
    default_port = (scheme == "http" and port == 80) or (scheme == "https" and port == 443)
    out = []
    for h in names:
        shown = host_header_form(h)
        out.append(f"{scheme}://{shown}/" if default_port else f"{scheme}://{shown}:{port}/")
    return out
