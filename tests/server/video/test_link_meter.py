"""``server/video/link_meter.py``: the socket's rates from the JPEG lane's acks."""

from __future__ import annotations

import pytest

from server.video.link_meter import LinkMeter

S = 1_000_000_000


def test_goodput_counts_every_byte_up_to_the_acknowledged_frame_and_other_traffic_is_apart() -> None:
    meter = LinkMeter(window_s=2.0)
    assert meter.goodput_bps() is None and meter.written_bps() is None and meter.other_bps() == 0
    stream = 0
    for i in range(40):  # 4 s: each 100 ms, 5 kB of scans and a 2 kB frame, acked 200 ms later
        t = i * S // 10
        stream += 5_000
        meter.note_sent(2_000)
        stream += 2_000
        meter.note_stream(t, stream)
        meter.note_ack(t + S // 5, stream, 2_000)
    assert meter.goodput_bps() == pytest.approx(7_000 * 8 * 10, rel=0.01)  # 560 kbit/s in all
    assert meter.video_goodput_bps() == pytest.approx(2_000 * 8 * 10, rel=0.01)
    assert meter.written_bps() == pytest.approx(560e3, rel=0.01)
    assert meter.other_bps() == pytest.approx(400e3, rel=0.01)
    assert meter.last_ack == (39 * S // 10 + S // 5, stream)
    assert meter.video_bytes == 80_000


def test_an_ack_that_does_not_move_the_delivered_offset_on_is_not_a_sample() -> None:
    meter = LinkMeter(window_s=1.0)
    meter.note_ack(0, 10_000, 1_000)
    meter.note_ack(S // 2, 20_000, 1_000)
    meter.note_ack(S // 2 + 1, 15_000, 1_000)  # an older frame's, acknowledged late
    assert meter.last_ack == (S // 2, 20_000)
    assert meter.goodput_bps() == pytest.approx(10_000 * 8 * 2)


def test_a_window_of_no_length_is_refused() -> None:
    with pytest.raises(ValueError, match="window"):
        LinkMeter(window_s=0)
