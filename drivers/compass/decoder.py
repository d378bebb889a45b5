"""Compass bytes -> attitudes, for every supported format (sans-I/O).

:class:`CompassDecoder` is fed whatever bytes arrived and returns the attitudes they
complete. It never raises for stream content: garbage, bad checksums and undecodable
payloads are counted (``checksum_errors``, ``resyncs``) and the latest reason is kept in
``last_error``. The driver (:mod:`drivers.compass.driver`), the probe
(:mod:`drivers.compass.cli`), the simulator's byte links and the bus benchmark share it.
"""

from __future__ import annotations

from drivers.compass.nmea_stream import NmeaAttitudeTracker, NmeaCompassParser
from drivers.compass.types import COMPASS_FORMATS, CompassAttitude, CompassFormat
from drivers.compass.xsens import Mid, XsensFrame, XsensParser, attitude_from_euler
from drivers.compass.xsens_data import LegacyOutputConfig, MtData, MtData2
from drivers.errors import ProtocolError


class CompassDecoder:
    """Bytes -> attitudes for one format (sans-I/O; the driver and the probe share it)."""

    def __init__(self, fmt: CompassFormat, legacy_config: LegacyOutputConfig | None = None) -> None:
        if fmt not in COMPASS_FORMATS:
            raise ValueError(f"unknown compass format {fmt!r}; choose one of {', '.join(COMPASS_FORMATS)}")
        self.fmt = fmt
        self.legacy_config = legacy_config or LegacyOutputConfig()
        self.legacy_config.check()
        self.nmea = NmeaCompassParser()
        self.tracker = NmeaAttitudeTracker()
        self.xsens = XsensParser()
        self.bad_payloads = 0
        self.last_error: str | None = None
        #: Xsens frames that are not measurements (acks, DeviceID, ...), for the probe.
        self.other_frames: list[XsensFrame] = []

    @property
    def checksum_errors(self) -> int:
        """Bad checksums so far."""
        return self.nmea.checksum_errors + self.xsens.checksum_errors

    @property
    def resyncs(self) -> int:
        """Garbage bytes, rejected lines/frames and undecodable payloads so far."""
        return (
            self.nmea.garbage_bytes
            + self.nmea.bad_lines
            + self.xsens.garbage_bytes
            + self.xsens.too_long
            + self.bad_payloads
        )

    def feed(self, data: bytes) -> list[CompassAttitude]:
        """Consume bytes; return the attitudes they complete. Never raises for stream content."""
        out: list[CompassAttitude] = []
        if self.fmt in ("nmea", "hmr3000"):
            for msg in self.nmea.feed(data):
                att = self.tracker.update(msg)
                if att is not None:
                    out.append(att)
            self.last_error = self.nmea.last_error or self.last_error
            return out
        for frame in self.xsens.feed(data):
            try:
                att = self._xsens_attitude(frame)
            except ProtocolError as exc:
                self.bad_payloads += 1
                self.last_error = str(exc)
                continue
            if att is not None:
                out.append(att)
        self.last_error = self.xsens.last_error or self.last_error
        return out

    def _learn_output_config(self, frame: XsensFrame) -> None:
        """Adopt the OutputMode/OutputSettings a legacy MTi reports (answers to requests)."""
        cfg = self.legacy_config
        if frame.mid == Mid.OUTPUT_MODE_ACK and len(frame.data) == 2:
            new = LegacyOutputConfig(int.from_bytes(frame.data, "big"), cfg.settings)
        elif frame.mid == Mid.OUTPUT_SETTINGS_ACK and len(frame.data) == 4:
            new = LegacyOutputConfig(cfg.mode, int.from_bytes(frame.data, "big"))
        else:
            return
        new.check()  # ProtocolError: the device is set up in a way we cannot decode
        self.legacy_config = new

    def _xsens_attitude(self, frame: XsensFrame) -> CompassAttitude | None:
        if self.fmt == "xsens-mtdata":
            self._learn_output_config(frame)
        if frame.mid == Mid.MT_DATA and self.fmt == "xsens-mtdata":
            return attitude_from_euler(
                MtData.decode(frame.data, self.legacy_config).euler(self.legacy_config)
            )
        if frame.mid == Mid.MT_DATA2 and self.fmt == "xsens-mtdata2":
            euler = MtData2.decode(frame.data).euler()
            if euler is None:
                raise ProtocolError("MTData2 without EulerAngles or Quaternion: configure orientation output")
            return attitude_from_euler(euler)
        if len(self.other_frames) < 16:
            self.other_frames.append(frame)
        return None
