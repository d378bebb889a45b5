"""mDNS/DNS-SD announcement of the console (``server.http.mdns``): the service record, and a
real python-zeroconf registration resolved by a second zeroconf instance on this machine's
LAN interface."""

from __future__ import annotations

import socket
from dataclasses import replace
from pathlib import Path

import pytest
from zeroconf.asyncio import AsyncServiceInfo, AsyncZeroconf

from server.http.mdns import MdnsAnnouncer, lan_addresses, service_info
from server.settings import ServerSettings, Settings
from tests.server.harness import running_server
from tests.server.http.test_netnames import lan_address

NAMES = ("robot7.local", "robot7", "192.168.5.20", "fd00::2", "fe80::1", "localhost", "127.0.0.1", "::1")


def test_the_record_names_the_console_its_host_port_and_lan_addresses() -> None:
    info = service_info(NAMES, "Robot7.lab.example", 8000, "http")
    assert info.type == "_http._tcp.local."
    assert info.name == "amr-console on robot7._http._tcp.local."
    assert info.server == "robot7.local."
    assert info.port == 8000
    assert info.parsed_addresses() == ["192.168.5.20", "fd00::2"]  # no loopback, link-local or names
    assert info.properties == {b"path": b"/", b"scheme": b"http"}
    tls = service_info(NAMES, "robot7", 443, "https")
    assert tls.type == "_https._tcp.local." and tls.properties[b"scheme"] == b"https"
    assert lan_addresses(["::", "0.0.0.0", "10.1.2.3", "junk"]) == ["10.1.2.3"]


@pytest.mark.parametrize(
    ("names", "host", "port", "scheme", "reason"),
    [
        (("localhost", "127.0.0.1", "::1"), "robot7", 8000, "http", "no LAN address"),
        (NAMES, "robot7", 8000, "ftp", "not http or https"),
        (NAMES, "robot7", 0, "http", "out of range"),
        (NAMES, "bad name!", 8000, "http", "not a DNS label"),
    ],
)
def test_nothing_to_announce_is_an_error(
    names: tuple[str, ...], host: str, port: int, scheme: str, reason: str
) -> None:
    with pytest.raises(ValueError, match=reason):
        service_info(names, host, port, scheme)


async def test_a_registered_console_is_resolved_by_another_zeroconf() -> None:
    lan = lan_address()
    if lan is None:
        pytest.skip("this machine has no non-loopback IPv4 address for multicast")
    info = service_info(("robot7.local", lan), "amr-test-robot", 18765, "http")
    announcer = MdnsAnnouncer(info, interfaces=[lan])
    await announcer.start()
    browser = AsyncZeroconf(interfaces=[lan])
    try:
        found = AsyncServiceInfo(info.type, info.name)
        assert await found.async_request(browser.zeroconf, 3000), "not resolved over mDNS"
        assert found.port == 18765 and found.parsed_addresses() == [lan]
        assert found.server == "amr-test-robot.local." and found.properties[b"path"] == b"/"
    finally:
        await browser.async_close()
        await announcer.stop()


async def test_the_server_announces_when_asked_and_not_by_default(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # bound to loopback there is nothing to announce: the server says so and runs on
    settings = Settings(server=replace(ServerSettings(), mdns=True))
    with caplog.at_level("ERROR"):
        async with running_server(tmp_path / "state", settings) as srv:
            assert srv.runtime is not None
    assert any("mDNS announce off: no LAN address" in r.getMessage() for r in caplog.records)
    assert ServerSettings().mdns is False


async def test_a_lan_bound_server_announces_itself(tmp_path: Path) -> None:
    lan = lan_address()
    if lan is None:
        pytest.skip("this machine has no non-loopback IPv4 address for multicast")
    settings = Settings(server=replace(ServerSettings(), mdns=True))
    async with running_server(tmp_path / "state", settings, bind="0.0.0.0") as srv:
        host = socket.gethostname().lower().split(".", 1)[0]
        browser = AsyncZeroconf(interfaces=[lan])
        try:
            found = AsyncServiceInfo("_http._tcp.local.", f"amr-console on {host}._http._tcp.local.")
            assert await found.async_request(browser.zeroconf, 3000), "not resolved over mDNS"
            assert found.port == srv.port and lan in found.parsed_addresses()
        finally:
            await browser.async_close()
