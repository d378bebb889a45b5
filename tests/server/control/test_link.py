"""The link monitor on an injected clock: gaps, round trips, good/poor, the trail, the way back."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from server.control.link import LinkMonitor, read_wireless_dbm

NS = 1_000_000_000
WIRELESS = """Inter-| sta-|   Quality        |   Discarded packets               | Missed | WE
 face | tus | link level noise |  nwid  crypt   frag  retry   misc | beacon | 22
 wlp2s0: 0000   54.  -56.  -256        0      0      0      0     0        0
"""


class Clock:
    def __init__(self) -> None:
        self.ns = 10 * NS

    def __call__(self) -> int:
        return self.ns

    def advance(self, s: float) -> None:
        self.ns += round(s * NS)


def monitor(clock: Clock, wireless: Path | None = None) -> LinkMonitor:
    return LinkMonitor(
        clock, timeout_s=0.25, good_rtt_s=0.3, spacing_m=0.25, max_points=100, wireless_path=wireless
    )


def test_gap_loss_and_good_with_a_window_of_memory() -> None:
    clock = Clock()
    link = monitor(clock)
    assert not link.lost() and not link.good() and link.gap_s() is None  # nobody heard yet
    link.reset()
    for _ in range(10):
        clock.advance(0.066)
        link.heard()
    assert link.good() and not link.lost()
    clock.advance(0.2)  # a gap past half the timeout: poor, not lost
    assert not link.good() and not link.lost()
    link.heard()
    assert not link.good()  # the long gap is still within the last 2 s
    for _ in range(40):
        clock.advance(0.066)
        link.heard()
    assert link.good()
    clock.advance(0.26)
    assert link.lost() and link.gap_s() == pytest.approx(0.26)


def test_round_trip_only_for_our_pings() -> None:
    clock = Clock()
    link = monitor(clock)
    link.reset()
    n = link.ping()
    clock.advance(0.12)
    assert link.pong(n) == pytest.approx(0.12)
    assert link.pong(n) is None  # answered already
    assert link.pong(999) is None  # never sent
    n2 = link.ping()
    clock.advance(0.4)
    link.heard()
    link.pong(n2)
    assert link.rtt_s == pytest.approx(0.4) and not link.good()  # slower than good_rtt_s


def test_trail_spacing_and_the_way_back_to_the_last_good_point() -> None:
    clock = Clock()
    link = monitor(clock)
    link.reset()
    assert link.retreat_path() is None
    for i in range(9):  # 0..2 m along x, 0.25 m apart, good link
        clock.advance(0.05)
        link.heard()
        assert link.record(i * 0.25, 0.0) is not None
        assert link.record(i * 0.25 + 0.1, 0.0) is None  # closer than the spacing
    for i in range(9, 17):  # on to 4 m with a silent link (poor)
        clock.advance(0.2)
        link.record(i * 0.25, 0.0)
    assert [p.good for p in link.trail].count(True) == 9
    back = link.retreat_path(min_step_m=0.5)
    assert back is not None
    assert back[0] == (4.0, 0.0) and back[-1] == (2.0, 0.0)
    assert all(a[0] - b[0] >= 0.5 - 1e-9 for a, b in itertools.pairwise(back))


def test_wireless_level(tmp_path: Path) -> None:
    f = tmp_path / "wireless"
    f.write_text(WIRELESS)
    assert read_wireless_dbm(f) == -56.0
    f.write_text(WIRELESS.replace("-56.", "200."))  # an old driver's unsigned level
    assert read_wireless_dbm(f) == -56.0
    f.write_text(WIRELESS.splitlines()[0] + "\n" + WIRELESS.splitlines()[1] + "\n")  # no interface
    assert read_wireless_dbm(f) is None
    assert read_wireless_dbm(tmp_path / "absent") is None
    clock = Clock()
    link = monitor(clock, f)
    f.write_text(WIRELESS)
    assert link.sample_wifi() == -56.0
