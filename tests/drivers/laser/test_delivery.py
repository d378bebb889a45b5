"""Scan stamping: timer gaps (wrap included), window matching, step-0 host stamps."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from drivers.laser.delivery import STEP_NS, ScanStamper, reply_command
from drivers.laser.messages import ScanCommand, ScanReply, TimeReply, VersionInfo

_WRAP_MS = 1 << 24


def _scan(command: str, stamp_ms: int, first: int = 44, last: int = 725, cluster: int = 1) -> ScanReply:
    return ScanReply(command, first, last, cluster, 0, stamp_ms, np.zeros(last - first + 1, dtype=np.uint32))


def test_a_missing_md_scan_is_counted_once_even_across_the_timer_wrap() -> None:
    stamper = ScanStamper(ScanCommand("MD"))
    t0 = _WRAP_MS - 150  # the next scans straddle the 24-bit wrap
    for k, stamp in enumerate((t0, t0 + 100, t0 + 300, t0 + 400)):
        stamper.stamp(_scan("MD", stamp % _WRAP_MS), received_ns=k * 100_000_000)
    assert stamper.gaps == 1  # t0 + 200 never came


def test_polled_scans_never_count_gaps() -> None:
    stamper = ScanStamper(ScanCommand("GD"))
    for k, stamp in enumerate((0, 1000, 5000)):
        stamper.stamp(_scan("GD", stamp), received_ns=k)
    assert stamper.gaps == 0


def test_the_host_stamp_is_step_0_not_the_last_step() -> None:
    stamper = ScanStamper(ScanCommand("GD"))
    msg = stamper.stamp(_scan("GD", 1000, last=725), received_ns=5_000_000_000)
    # One scan: the offset is receive - latency - device time, so the stamp is receive - latency.
    assert msg.host_stamp_ns == 5_000_000_000 - 725 * STEP_NS
    assert (msg.device_stamp_ms, msg.first_step, msg.last_step, msg.cluster) == (1000, 44, 725, 1)


def test_reset_forgets_the_timer() -> None:
    stamper = ScanStamper(ScanCommand("MD"))
    stamper.stamp(_scan("MD", 10_000), received_ns=0)
    stamper.reset()
    stamper.stamp(_scan("MD", 50), received_ns=1)  # sensor was reset: no gap, no wrap
    assert stamper.gaps == 0
    assert stamper.stamp(_scan("MD", 150), received_ns=100_000_001).device_stamp_ms == 150


@given(st.sampled_from([0, 1]), st.sampled_from([0, 1]))
def test_cluster_0_and_1_are_the_same_window(ours: int, theirs: int) -> None:
    stamper = ScanStamper(ScanCommand("GD", 44, 725, ours))
    assert stamper.wanted(_scan("GD", 0, cluster=theirs))
    assert not stamper.wanted(_scan("GD", 0, cluster=2))
    assert not stamper.wanted(_scan("GS", 0, cluster=theirs))
    assert not stamper.wanted(_scan("GD", 0, first=0, cluster=theirs))


def test_reply_command_names_what_each_reply_answers() -> None:
    assert reply_command(_scan("MS", 0)) == "MS"
    assert reply_command(TimeReply(5)) == "TM"
    assert reply_command(VersionInfo("v", "p", "f", "SCIP 2.0", "s")) == "VV"
