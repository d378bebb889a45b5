"""Announcing the console on the robot's LAN over mDNS/DNS-SD (python-zeroconf).

Off unless ``[server] mdns = true``: it sends multicast on the robot's networks. When on and
bound beyond loopback, the server registers one service, e.g.
``amr-console on robot7._http._tcp.local.`` (``_https._tcp`` under TLS) pointing at
``robot7.local.`` and the LAN addresses it trusts (``server.http.netnames.local_names``),
with TXT ``path=/`` and ``scheme``. A phone's service browser (or ``avahi-browse -a``) then
finds the console without an address. Where avahi already runs, it announces the same
``robot7.local`` name with the same addresses; zeroconf picks another instance name if one
is taken. A failure to announce is logged and never stops the server.
"""

from __future__ import annotations

import ipaddress
import logging
from collections.abc import Iterable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from zeroconf import ServiceInfo
    from zeroconf.asyncio import AsyncZeroconf

log = logging.getLogger(__name__)

SERVICE_TYPES = {"http": "_http._tcp.local.", "https": "_https._tcp.local."}


def lan_addresses(names: Iterable[str]) -> list[str]:
    """The IP addresses among ``names`` worth announcing (no loopback, no link-local)."""
    out = []
    for name in names:
        try:
            addr = ipaddress.ip_address(name)
        except ValueError:
            continue
        if not (addr.is_loopback or addr.is_link_local or addr.is_unspecified):
            out.append(str(addr))
    return out


def service_info(names: Iterable[str], hostname: str, port: int, scheme: str) -> ServiceInfo:
    """The DNS-SD record for the console; ValueError when there is nothing to announce."""
    from zeroconf import ServiceInfo

    if scheme not in SERVICE_TYPES:
        raise ValueError(f"scheme {scheme!r} is not http or https")
    if not 0 < port < 65536:
        raise ValueError(f"port {port} is out of range")
    addresses = lan_addresses(names)
    if not addresses:
        raise ValueError("no LAN address to announce (bound to loopback?)")
    short = hostname.strip().lower().split(".", 1)[0]
    if not short or not all(c.isalnum() or c == "-" for c in short) or len(short) > 63:
        raise ValueError(f"hostname {hostname[:40]!r} is not a DNS label")
    kind = SERVICE_TYPES[scheme]
    return ServiceInfo(
        kind,
        f"amr-console on {short}.{kind}",
        port=port,
        properties={"path": "/", "scheme": scheme},
        server=f"{short}.local.",
        parsed_addresses=addresses,
    )


class MdnsAnnouncer:
    """Registers ``info`` on start and withdraws it on stop (both from the event loop)."""

    def __init__(self, info: ServiceInfo, interfaces: list[str] | None = None) -> None:
        self.info = info
        self._interfaces = interfaces
        self._zc: AsyncZeroconf | None = None

    async def start(self) -> None:
        from zeroconf import InterfaceChoice
        from zeroconf.asyncio import AsyncZeroconf

        zc = AsyncZeroconf(interfaces=self._interfaces or InterfaceChoice.All)
        try:
            await zc.async_register_service(self.info, allow_name_change=True)
        except BaseException:
            await zc.async_close()
            raise
        self._zc = zc
        log.info("mDNS: announced %s at %s", self.info.name, ", ".join(self.info.parsed_addresses()))

    async def stop(self) -> None:
        zc, self._zc = self._zc, None
        if zc is not None:
            try:
                await zc.async_unregister_service(self.info)
            finally:
                await zc.async_close()
