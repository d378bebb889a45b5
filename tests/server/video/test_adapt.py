"""The adaptation policy (sans-I/O, times passed in) and the frame pacer."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.video.adapt import WEBRTC_LADDER, AdaptPolicy, BitrateHold, FramePacer, Rung, fitting
from server.video.webrtc import scaled_size

S = 1_000_000_000  # ns per second


def sizes(policy: AdaptPolicy) -> tuple[int, int, float]:
    r = policy.rung
    return r.width, r.height, r.fps


def test_it_starts_at_full_size_and_holds_there_without_estimates() -> None:
    policy = AdaptPolicy(down_hold_s=1.0, up_hold_s=4.0)
    assert sizes(policy) == (640, 480, 15.0)
    policy.update(100 * S)
    assert sizes(policy) == (640, 480, 15.0)
    assert policy.changes == 0


def test_a_drop_shorter_than_the_hold_changes_nothing() -> None:
    policy = AdaptPolicy(down_hold_s=1.0, up_hold_s=4.0)
    policy.observe(1_000_000, 0)
    policy.observe(100_000, 1 * S)
    policy.update(1 * S + 900_000_000)
    policy.observe(1_000_000, 2 * S)  # recovered inside the hold
    policy.update(10 * S)
    assert sizes(policy) == (640, 480, 15.0) and policy.changes == 0


def test_a_lasting_drop_jumps_straight_to_the_rung_that_fits() -> None:
    policy = AdaptPolicy(down_hold_s=1.0, up_hold_s=4.0)
    policy.observe(100_000, 0)
    assert sizes(policy) == (640, 480, 15.0)
    policy.update(S - 1)
    assert sizes(policy) == (640, 480, 15.0)
    policy.update(S)
    assert sizes(policy) == (160, 120, 10.0)  # 100 kbit/s fits the 80 kbit/s rung
    assert policy.changes == 1
    policy.observe(10_000, 2 * S)
    policy.update(3 * S)
    assert sizes(policy) == (160, 120, 5.0)


def test_a_drop_just_under_a_rung_steps_down_one() -> None:
    policy = AdaptPolicy(down_hold_s=0.5)
    policy.observe(440_000, 0)
    policy.update(S)
    assert sizes(policy) == (320, 240, 15.0)


def test_recovery_needs_the_margin_and_the_hold_and_climbs_one_rung_at_a_time() -> None:
    policy = AdaptPolicy(down_hold_s=1.0, up_hold_s=4.0, up_margin=1.3)
    policy.observe(50_000, 0)
    policy.update(S)
    assert sizes(policy) == (160, 120, 5.0)
    # 100 kbit/s fits the 80 kbit/s rung but not with the 30 % margin (104 kbit/s): stays.
    policy.observe(100_000, 2 * S)
    policy.update(20 * S)
    assert sizes(policy) == (160, 120, 5.0)
    # Plenty: one rung per 4 s hold, never more.
    policy.observe(5_000_000, 20 * S)
    policy.update(23 * S)
    assert sizes(policy) == (160, 120, 5.0)
    policy.update(24 * S)
    assert sizes(policy) == (160, 120, 10.0)
    policy.update(26 * S)
    assert sizes(policy) == (160, 120, 10.0)  # the hold restarts after each change
    policy.update(28 * S)
    assert sizes(policy) == (320, 240, 10.0)
    for t in (32, 36, 40):
        policy.update(t * S)
    assert sizes(policy) == (640, 480, 15.0) and policy.changes == 5
    policy.update(100 * S)
    assert sizes(policy) == (640, 480, 15.0)


def test_an_estimate_flapping_around_a_threshold_does_not_flap_the_picture() -> None:
    policy = AdaptPolicy(down_hold_s=1.0, up_hold_s=4.0, up_margin=1.3)
    policy.observe(400_000, 0)
    policy.update(S)
    assert sizes(policy) == (320, 240, 15.0)
    changes = policy.changes
    # 400 <-> 500 kbit/s every 0.5 s: above 450 but never 1.3 x 450 for long, never below 250.
    for i in range(2, 200):
        policy.observe(400_000 if i % 2 else 500_000, i * S // 2)
    assert sizes(policy) == (320, 240, 15.0) and policy.changes == changes


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="no rungs"):
        AdaptPolicy(ladder=())
    with pytest.raises(ValueError, match="start rung 7"):
        AdaptPolicy(start=7)
    with pytest.raises(ValueError, match="up_margin"):
        AdaptPolicy(up_margin=0.5)
    with pytest.raises(ValueError, match="hold times"):
        AdaptPolicy(down_hold_s=-1)


@given(st.lists(st.tuples(st.floats(0, 1e7, allow_nan=False), st.integers(0, 10 * S)), max_size=60))
def test_any_estimates_move_only_to_rungs_the_estimate_carries(steps: list[tuple[float, int]]) -> None:
    policy = AdaptPolicy(down_hold_s=0.5, up_hold_s=1.0, up_margin=1.3)
    now = 0
    for est, dt in steps:
        now += dt
        before = policy.index
        rung = policy.observe(est, now)
        assert rung in WEBRTC_LADDER
        if policy.index > before:  # down: onto a rung this estimate carries, or the floor
            assert est >= rung.min_bps or policy.index == len(WEBRTC_LADDER) - 1
        if policy.index < before:  # up: one rung, with the margin
            assert policy.index == before - 1 and est >= 1.3 * rung.min_bps


def test_fitting_picks_the_best_rung_the_estimate_carries() -> None:
    assert fitting(WEBRTC_LADDER, 10_000_000) == 0
    assert fitting(WEBRTC_LADDER, 449_999) == 1
    assert fitting(WEBRTC_LADDER, 0) == len(WEBRTC_LADDER) - 1


def admitted(fps_in: float, fps_out: float, seconds: float, start_ns: int = 0) -> list[int]:
    pacer = FramePacer()
    period = int(1e9 / fps_in)
    return [t for t in range(start_ns, start_ns + int(seconds * 1e9), period) if pacer.admit(t, fps_out)]


def test_the_pacer_thins_15_fps_to_the_rung_rate() -> None:
    assert len(admitted(15, 15, 10)) == len(range(0, 10 * S, int(1e9 / 15)))  # all pass
    assert len(admitted(15, 10, 10)) == pytest.approx(100, abs=2)
    assert len(admitted(15, 5, 10)) == pytest.approx(50, abs=1)
    out = admitted(15, 5, 10)
    gaps = {b - a for a, b in itertools.pairwise(out)}
    assert min(gaps) >= 150_000_000  # never two frames closer than 3/4 of the period


def test_the_pacer_does_not_burst_after_a_gap() -> None:
    pacer = FramePacer()
    assert pacer.admit(0, 10)
    assert pacer.admit(5 * S, 10)  # after a 5 s capture gap
    later = [t for t in range(5 * S + 66_666_667, 6 * S, 66_666_667) if pacer.admit(t, 10)]
    assert len(later) <= 10


def test_scaled_sizes_keep_the_aspect_and_are_even() -> None:
    assert scaled_size(640, 480, Rung(320, 240, 15, 0)) == (320, 240)
    assert scaled_size(640, 480, Rung(160, 120, 5, 0)) == (160, 120)
    assert scaled_size(640, 480, Rung(640, 480, 15, 0)) == (640, 480)
    assert scaled_size(320, 240, Rung(640, 480, 15, 0)) == (320, 240)  # never scaled up
    assert scaled_size(1280, 720, Rung(320, 240, 15, 0)) == (320, 180)
    w, h = scaled_size(1001, 333, Rung(160, 120, 5, 0))
    assert w % 2 == 0 and h % 2 == 0 and w <= 160


def test_the_encoder_bitrate_moves_only_by_real_steps() -> None:
    hold = BitrateHold(250_000, 1_500_000, 500_000, down=0.8, up=1.4, up_hold_s=2.0)
    # Jitter of the estimate within -20 % .. +40 %: nothing reaches the encoder.
    for i, est in enumerate([520e3, 450e3, 610e3, 480e3, 690e3, 410e3]):
        assert hold.observe(est, i * S // 2) is None
    assert hold.level_bps == 500_000 and hold.changes == 0
    # A drop applies at once; below the encoder's floor it is the floor.
    assert hold.observe(100e3, 4 * S) == 250_000
    # A rise applies only after staying up for the hold (the first estimate of it starts it).
    assert hold.observe(900e3, 5 * S) is None
    assert hold.observe(950e3, 6 * S) is None
    assert hold.observe(1e6, 7 * S) == 1_000_000
    # A rise that falls back before the hold is not applied.
    assert hold.observe(1.6e6, 8 * S) is None
    assert hold.observe(1.1e6, 9 * S) is None
    assert hold.observe(1.45e6, 10 * S) is None
    assert hold.level_bps == 1_000_000
    # The ceiling: anything above it is the ceiling, reached after the hold.
    assert hold.observe(9e6, 11 * S) is None and hold.observe(9e6, 13 * S) == 1_500_000
    assert hold.observe(9e6, 20 * S) is None
    assert hold.changes == 3


def test_bitrate_hold_refuses_bad_arguments() -> None:
    with pytest.raises(ValueError):
        BitrateHold(500_000, 250_000, 300_000)
    with pytest.raises(ValueError):
        BitrateHold(250_000, 1_500_000, 500_000, down=1.2)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(0, 1e8), min_size=1, max_size=60))
def test_any_estimates_keep_the_level_in_range_and_change_it_rarely(estimates: list[float]) -> None:
    hold = BitrateHold(250_000, 1_500_000, 500_000)
    for i, est in enumerate(estimates):
        before = hold.level_bps
        level = hold.observe(est, i * S // 10)
        assert 250_000 <= hold.level_bps <= 1_500_000
        if level is None:
            assert hold.level_bps == before
        else:
            assert level == hold.level_bps and (
                level <= 0.8 * before or level >= 1.4 * before or level == 1_500_000
            )


def test_a_low_estimate_above_what_the_sender_sends_is_not_a_weak_link() -> None:
    # A simple picture: the encoder sends 200 kbit/s at 640x480, and the receiver's estimate
    # (which cannot rise far above what it receives) sits at 1.5 times that, under the
    # rung's 450 kbit/s. That is the sender's limit, not the link's: no step down.
    policy = AdaptPolicy(down_hold_s=1.0, up_hold_s=4.0)
    for i in range(20):
        policy.observe(300e3, i * S, sent_bps=200e3)
    assert policy.app_limited and policy.index == 0 and policy.changes == 0
    # Overuse: the receiver cuts its estimate below what it receives. Down it goes.
    for i in range(20, 23):
        policy.observe(170e3, i * S, sent_bps=200e3)
    assert not policy.app_limited and sizes(policy) == (320, 240, 10.0)


def test_an_app_limited_sender_probes_up_and_a_failed_probe_backs_off() -> None:
    policy = AdaptPolicy(down_hold_s=1.0, up_hold_s=2.0, start=3)
    t = 0
    for _ in range(3):  # 160x120 at 10 fps sends 50 kbit/s; the estimate follows at 1.5 times
        t += S
        policy.observe(75e3, t, sent_bps=50e3)
    assert policy.index == 2  # climbed a rung after the hold: a probe
    t += S // 2
    for _ in range(3):  # the probe overused the link: the estimate falls below the sent rate
        t += S // 2
        policy.observe(85e3, t, sent_bps=90e3)
    assert policy.index == 3
    probed = t
    while policy.index == 3:
        t += S // 2
        policy.observe(75e3, t, sent_bps=50e3)
    assert t - probed >= 4 * S  # the next probe waited twice the hold


def test_the_policy_refuses_a_max_hold_below_the_hold() -> None:
    with pytest.raises(ValueError, match="max_up_hold_s"):
        AdaptPolicy(up_hold_s=10.0, max_up_hold_s=5.0)
