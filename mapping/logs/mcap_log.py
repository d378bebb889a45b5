"""Reads amr-console MCAP recordings (``server/sinks/recorder.py``) back as typed log events.

Only the raw device topics are read: ``/laser/raw`` (URG replies in mm, with error codes),
``/encoders`` and ``/compass``, all JSON. Messages come in MCAP log-time order, which is the
order the live mapper was fed; each event carries the sample's own ``stamp_ns`` from the
message body. The derived topics (pose, map) are for viewing and are ignored, so replay
rebuilds the map from the raw data alone.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from mapping.errors import LogFormatError
from mapping.logs.events import CompassEvent, EncoderEvent, LogEvent, urg_range_scan
from mapping.types import CompassSample, EncoderSample

TOPIC_LASER_RAW = "/laser/raw"
TOPIC_ENCODERS = "/encoders"
TOPIC_COMPASS = "/compass"
RAW_TOPICS = (TOPIC_LASER_RAW, TOPIC_ENCODERS, TOPIC_COMPASS)
#: A reply longer than this many values is rejected (the URG-04LX has 769 steps).
MAX_SCAN_VALUES = 1081


def _field(body: dict[str, Any], key: str, kind: type, where: str) -> Any:
    value = body.get(key)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if not isinstance(value, kind) or isinstance(value, bool):
        raise LogFormatError(f"{where}: field {key!r} missing or not {kind.__name__}")
    return value


def _decode(topic: str, data: bytes, where: str) -> LogEvent:
    try:
        body = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LogFormatError(f"{where}: not JSON ({exc})") from exc
    if not isinstance(body, dict):
        raise LogFormatError(f"{where}: expected a JSON object")
    stamp_ns = _field(body, "stamp_ns", int, where)
    if topic == TOPIC_ENCODERS:
        return EncoderEvent(
            EncoderSample(
                stamp_ns, _field(body, "left_count", int, where), _field(body, "right_count", int, where)
            )
        )
    if topic == TOPIC_COMPASS:
        return CompassEvent(
            CompassSample(
                stamp_ns,
                _field(body, "yaw_rad", float, where),
                _field(body, "pitch_rad", float, where),
                _field(body, "roll_rad", float, where),
            )
        )
    ranges = _field(body, "ranges_mm", list, where)
    if not 0 < len(ranges) <= MAX_SCAN_VALUES:
        raise LogFormatError(f"{where}: {len(ranges)} range values (expected 1..{MAX_SCAN_VALUES})")
    if not all(isinstance(v, int) and 0 <= v < 2**18 for v in ranges):
        raise LogFormatError(f"{where}: ranges_mm must be integers in 0..262143")
    first = _field(body, "first_step", int, where)
    cluster = max(1, _field(body, "cluster", int, where))
    return urg_range_scan(np.asarray(ranges, dtype=np.uint32), first, cluster, stamp_ns)


def read_events(path: str | Path) -> Iterator[LogEvent]:
    """Stream the raw events of an amr-console MCAP recording in recorded order.

    Raises:
        LogFormatError: not a readable MCAP, no raw amr-console topics, or a malformed
            message (named by topic and log time).
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    path = Path(path)
    try:
        f = path.open("rb")
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot open: {exc.strerror or exc}") from exc
    with f:
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
            topics = {ch.topic for ch in summary.channels.values()} if summary is not None else None
            if topics is not None and not topics & set(RAW_TOPICS):
                raise LogFormatError(
                    f"{path}: no raw amr-console topics ({', '.join(RAW_TOPICS)}); "
                    "only recordings made by `amr-console serve --record` can be replayed"
                )
            for _schema, channel, message in reader.iter_messages(
                topics=list(RAW_TOPICS), log_time_order=True
            ):
                where = f"{path}: {channel.topic} at log time {message.log_time}"
                yield _decode(channel.topic, message.data, where)
        except McapError as exc:
            raise LogFormatError(f"{path}: damaged MCAP file: {exc}") from exc


def read_metadata(path: str | Path) -> dict[str, str]:
    """The ``amr-console`` metadata record of a recording (``format_version`` and whatever
    the recorder was given); empty when there is none.

    Raises:
        LogFormatError: not a readable MCAP.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    path = Path(path)
    try:
        with path.open("rb") as f:
            for record in make_reader(f).iter_metadata():
                if record.name == "amr-console":
                    return dict(record.metadata)
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot open: {exc.strerror or exc}") from exc
    except McapError as exc:
        raise LogFormatError(f"{path}: damaged MCAP file: {exc}") from exc
    return {}


def count_scans(path: str | Path) -> int | None:
    """Number of ``/laser/raw`` messages from the MCAP summary (None without one)."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with Path(path).open("rb") as f:
            summary = make_reader(f).get_summary()
    except (OSError, McapError):
        return None
    if summary is None or summary.statistics is None:
        return None
    ids = [cid for cid, ch in summary.channels.items() if ch.topic == TOPIC_LASER_RAW]
    return sum(summary.statistics.channel_message_counts.get(cid, 0) for cid in ids)
