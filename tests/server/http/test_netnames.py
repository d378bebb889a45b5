"""The names the console answers to: unit cases, and a real uvicorn on 0.0.0.0 reached through
this machine's own LAN address (never another host)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import httpx
import pytest
from websockets.asyncio.client import connect
from websockets.typing import Origin

from server.http.auth import COOKIE_NAME
from server.http.netnames import console_urls, interface_addresses, is_loopback_bind, local_names
from server.settings import AuthSettings, ServerSettings, Settings
from tests.server.harness import OPERATOR, running_server
from tests.util import MS

IFACES = {
    "lo": ["127.0.0.1", "::1"],
    "eth0": ["192.168.5.20", "fe80::1%eth0", "fd00::2"],
    "wlan0": ["10.0.0.7"],
}


def test_wildcard_bind_trusts_hostname_mdns_name_and_every_ipv4() -> None:
    names = local_names("0.0.0.0", interfaces=lambda: IFACES, hostname=lambda: "Robot7")
    assert names == ("robot7.local", "robot7", "10.0.0.7", "192.168.5.20", "localhost", "127.0.0.1")


def test_loopback_bind_stays_loopback_only() -> None:
    assert local_names("127.0.0.1", interfaces=lambda: IFACES, hostname=lambda: "robot7") == (
        "127.0.0.1",
        "localhost",
    )
    assert is_loopback_bind("localhost") and is_loopback_bind("::1") and not is_loopback_bind("10.0.0.7")


def test_one_interface_bind_trusts_that_address_and_the_names() -> None:
    names = local_names("10.0.0.7", interfaces=lambda: IFACES, hostname=lambda: "robot7.lab.example")
    assert names == ("robot7.local", "robot7.lab.example", "10.0.0.7", "localhost", "127.0.0.1")


def test_a_junk_hostname_is_left_out() -> None:
    names = local_names("0.0.0.0", interfaces=lambda: {}, hostname=lambda: "bad name!")
    assert names == ("localhost", "127.0.0.1")


def test_overrides_win_over_the_local_names() -> None:
    names = ("robot7.local", "10.0.0.7", "localhost", "127.0.0.1")
    s = Settings(server=ServerSettings(host="0.0.0.0", port=8000))
    assert "http://10.0.0.7:8000" in s.origins(names) and "10.0.0.7" in s.hosts(names)
    o = Settings(
        server=ServerSettings(host="0.0.0.0"),
        auth=AuthSettings(allowed_origins=("https://robot.lan/",), trusted_hosts=("robot.lan",)),
    )
    assert o.origins(names) == {"https://robot.lan"} and o.hosts(names) == ("robot.lan",)
    assert console_urls(["robot7.local", "10.0.0.7"], "https", 443) == [
        "https://robot7.local/",
        "https://10.0.0.7/",
    ]


def lan_address() -> str | None:
    """A non-loopback IPv4 address of this machine, if it has one."""
    for name in local_names("0.0.0.0", interfaces=interface_addresses):
        if name[0].isdigit() and not name.startswith("127."):
            return name
    return None


async def test_wildcard_bind_is_reached_through_the_lan_address(tmp_path: Path) -> None:
    lan = lan_address()
    if lan is None:
        pytest.skip("this machine has no non-loopback IPv4 address to reach itself through")
    async with running_server(tmp_path / "state", bind="0.0.0.0") as srv:
        base = f"http://{lan}:{srv.port}"
        async with httpx.AsyncClient(base_url=base, timeout=5000 * MS) as c:
            assert (await c.get("/login")).status_code == 200
            r = await c.post(
                "/api/login",
                json={"username": OPERATOR[0], "password": OPERATOR[1]},
                headers={"Origin": base},
            )
            assert r.status_code == 200, r.text
            cookie = r.cookies[COOKIE_NAME]
            # the mDNS name, sent to the same address, is trusted too
            mdns = local_names("0.0.0.0", interfaces=interface_addresses)[0]
            if mdns.endswith(".local"):
                assert (await c.get("/login", headers={"Host": f"{mdns}:{srv.port}"})).status_code == 200
            # DNS rebinding: a foreign name resolving to our address is still refused
            rebind = await c.get("/login", headers={"Host": f"evil.example:{srv.port}"})
            assert rebind.status_code == 400
            # a foreign page cannot post to us
            foreign = await c.post(
                "/api/login",
                json={"username": OPERATOR[0], "password": OPERATOR[1]},
                headers={"Origin": "http://evil.example"},
            )
            assert foreign.status_code == 403
        async with connect(
            f"ws://{lan}:{srv.port}/ws",
            origin=Origin(base),
            additional_headers={"Cookie": f"{COOKIE_NAME}={cookie}"},
            open_timeout=5000 * MS,
        ) as ws:
            hello = json.loads(await asyncio.wait_for(ws.recv(), 5000 * MS))
            assert hello["type"] == "Hello"


def test_ipv6_wildcard_adds_global_and_unique_local_ipv6_but_not_link_local() -> None:
    ifaces = {**IFACES, "eth1": ["2001:db8::7", "ff02::1", "::ffff:10.0.0.9", "junk"]}
    names = local_names("::", interfaces=lambda: ifaces, hostname=lambda: "robot7")
    assert names == (
        "robot7.local",
        "robot7",
        "10.0.0.7",
        "192.168.5.20",
        "2001:db8::7",
        "fd00::2",
        "localhost",
        "127.0.0.1",
        "::1",
    )
    # 0.0.0.0 listens on IPv4 only: no IPv6 name is offered
    assert not any(":" in n for n in local_names("0.0.0.0", interfaces=lambda: ifaces, hostname=lambda: "r"))
    assert local_names("::1", interfaces=lambda: ifaces, hostname=lambda: "r") == (
        "::1",
        "localhost",
        "127.0.0.1",
    )
    s = Settings(server=ServerSettings(host="::", port=8000))
    assert "[fd00::2]" in s.hosts(names) and "[::1]" in s.hosts(names) and "fd00::2" not in s.hosts(names)
    assert "http://[fd00::2]:8000" in s.origins(names)
    assert console_urls(["fd00::2", "robot7"], "http", 8000) == [
        "http://[fd00::2]:8000/",
        "http://robot7:8000/",
    ]


def lan_ipv6_address() -> str | None:
    """A global or unique-local IPv6 address of this machine, if it has one."""
    for name in local_names("::", interfaces=interface_addresses):
        if ":" in name and name != "::1":
            return name
    return None


async def test_ipv6_wildcard_bind_is_reached_through_a_bracketed_ipv6_host(tmp_path: Path) -> None:
    v6 = lan_ipv6_address()
    if v6 is None:
        pytest.skip("this machine has no global or unique-local IPv6 address to reach itself through")
    async with running_server(tmp_path / "state", bind="::") as srv:
        for addr in (v6, "::1"):
            base = f"http://[{addr}]:{srv.port}"
            async with httpx.AsyncClient(base_url=base, timeout=5000 * MS) as c:
                assert (await c.get("/login")).status_code == 200, addr
                r = await c.post(
                    "/api/login",
                    json={"username": OPERATOR[0], "password": OPERATOR[1]},
                    headers={"Origin": base},
                )
                assert r.status_code == 200, r.text
                # another IPv6 address, or a rebinding name, sent to ours: refused
                assert (
                    await c.get("/login", headers={"Host": f"[fd00::dead]:{srv.port}"})
                ).status_code == 400
                assert (
                    await c.get("/login", headers={"Host": f"evil.example:{srv.port}"})
                ).status_code == 400
                assert (await c.get("/login", headers={"Host": f"[{addr}:{srv.port}"})).status_code == 400
                foreign = await c.post(
                    "/api/login",
                    json={"username": OPERATOR[0], "password": OPERATOR[1]},
                    headers={"Origin": "http://[fd00::dead]"},
                )
                assert foreign.status_code == 403
        lan = lan_address()
        if lan is not None:  # dual-stack: IPv4 reaches the same socket
            async with httpx.AsyncClient(base_url=f"http://{lan}:{srv.port}", timeout=5000 * MS) as c:
                assert (await c.get("/login")).status_code == 200
