"""The server's settings: one typed, frozen object built from a TOML file.

Only the CLI decides where the file is (and may read the environment); everything else gets
a :class:`Settings` passed down. The table is validated by ``mapping.config_schema`` (pydantic,
the project's one settings mechanism; ``server`` may import ``mapping``): unknown keys and
values of the wrong type are errors that name the dotted key
(``SettingsError("auth.allowed_origins: expected an array ...")``).

TOML layout (every key optional; see ``docs/http-api.md`` for an example)::

    [server]       host, port, state_dir, sim (bool), pose_source, record (MCAP path), viz3d,
                   foxglove_port, gps_tile_url, gps_tile_attribution, gps_tiles_file,
                   mdns, control_rt_priority
    [devices.laser]   url, mode ("GD"|"MD"), first_step, last_step, cluster
    [devices.compass] url, format ("nmea"|"hmr3000"|"xsens-mtdata"|"xsens-mtdata2")
    [devices.plc]     url, poll_hz, [devices.plc.registers] (the register map table)
    [devices.infrared] bearings_rad (one per sensor, A/D register order), adc_bits, adc_vref_v
    [safety]       the fields of server.control.safety.SafetyConfig
    [autonomy]     server.control.autonomy_config.AutonomyConfig (with [autonomy.costmap],
                   [autonomy.navigator], [autonomy.navigator.controller]; docs/autonomy.md)
    [auth]         allowed_origins, trusted_hosts, tls_cert, tls_key, session_max_age_s,
                   login_attempts_per_minute
    [persistence]  autosave_period_s
    [sim]          seed, world (an occupancy image), feed ("pty" | "direct")
    [robot]        the mapping.config robot table (kinematics, laser_mount, grid, ...)

Without any device URL the server runs the simulated robot.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from mapping.config_schema import build, quote, shorten
from server.control.autonomy_config import AutonomyConfig
from server.control.safety import SafetyConfig

PoseSourceName = Literal["odometry", "fused", "scanmatch"]
CompassFormat = Literal["nmea", "hmr3000", "xsens-mtdata", "xsens-mtdata2"]


class SettingsError(ValueError):
    """A settings value is of the wrong type, out of range or unknown; names the key."""


@dataclass(frozen=True)
class LaserSettings:
    """The Hokuyo URG-04LX: ``url`` a device path (``/dev/ttyACM0``), pty or ``socket://``."""

    url: str | None = None
    mode: Literal["GD", "MD"] = "MD"
    first_step: int = 44
    last_step: int = 725
    cluster: int = 1


@dataclass(frozen=True)
class CompassSettings:
    """The compass/AHRS link and its output format."""

    url: str | None = None
    format: CompassFormat = "hmr3000"


@dataclass(frozen=True)
class PlcSettings:
    """The PLC bus (Modbus RTU via PLC1); ``registers`` overrides the default register map.

    ``poll_hz`` 20: telemetry rate. A changed command is written between polls at once (the
    driver wakes its poll loop), so the poll period does not bound the command latency.
    """

    url: str | None = None
    poll_hz: float = 20.0
    #: Per-request answer timeout; a missed answer is a PLC fault (the tracks stop).
    timeout_s: float = 0.25
    registers: dict[str, Any] = field(default_factory=dict)


def _default_ir_bearings() -> tuple[float, ...]:
    # The ring of eight Sharp sensors: three front, one per side, three rear (degrees CCW).
    return tuple(math.radians(d) for d in (30.0, 0.0, -30.0, 90.0, -90.0, 150.0, 180.0, -150.0))


@dataclass(frozen=True)
class InfraredSettings:
    """The infrared ring read through the PLC: each sensor's bearing in the robot frame
    (radians, in the order of the PLC's A/D registers) and the A/D converter."""

    bearings_rad: tuple[float, ...] = field(default_factory=_default_ir_bearings)
    adc_bits: int = 10
    adc_vref_v: float = 5.0


@dataclass(frozen=True)
class VideoSettings:
    """The cameras (``server.video``; ``docs/video.md``).

    ``wiring`` ``switched``: one capture device behind PLC1's video switch (``urls`` has one
    entry); ``per_camera``: one device per camera (``urls`` has three, camera 1 first).
    ``urls`` are opened with PyAV in ``format`` (``v4l2`` for ``/dev/video*``) with the
    demuxer ``options`` (e.g. ``{input_format = "mjpeg"}``); without URLs (and not in sim
    mode) the video device is reported ``stopped``. In sim mode the simulator's rendered
    cameras are used. ``webrtc = false`` refuses WebRTC so every console takes the JPEG lane
    (``jpeg_fps``, ``jpeg_quality``); ``max_webrtc_viewers`` caps the encoders running.
    """

    enabled: bool = True
    wiring: Literal["switched", "per_camera"] = "switched"
    urls: tuple[str, ...] = ()
    format: str = "v4l2"
    options: dict[str, Any] = field(default_factory=dict)
    width: int = 640
    height: int = 480
    fps: float = 15.0
    webrtc: bool = True
    max_webrtc_viewers: int = 4
    jpeg_fps: float = 5.0
    jpeg_quality: int = 70


@dataclass(frozen=True)
class DeviceSettings:
    laser: LaserSettings = field(default_factory=LaserSettings)
    compass: CompassSettings = field(default_factory=CompassSettings)
    plc: PlcSettings = field(default_factory=PlcSettings)
    infrared: InfraredSettings = field(default_factory=InfraredSettings)
    video: VideoSettings = field(default_factory=VideoSettings)


@dataclass(frozen=True)
class AuthSettings:
    """Browser-facing security.

    ``allowed_origins`` empty: the server's own origins (``http(s)://<host>:<port>`` for the
    bind host, ``localhost`` and ``127.0.0.1``). ``trusted_hosts`` empty: the bind host,
    ``localhost`` and ``127.0.0.1``. TLS is used when both ``tls_cert`` and ``tls_key`` are set.
    """

    allowed_origins: tuple[str, ...] = ()
    trusted_hosts: tuple[str, ...] = ()
    tls_cert: str | None = None
    tls_key: str | None = None
    session_max_age_s: float = 12 * 3600.0
    login_attempts_per_minute: int = 5


@dataclass(frozen=True)
class PersistenceSettings:
    """Map autosave period (s): a kill -9 loses at most this much mapping."""

    autosave_period_s: float = 10.0


@dataclass(frozen=True)
class SimSettings:
    """The simulated robot used by ``serve --sim`` (or when no device URL is configured)."""

    seed: int = 1
    world: str | None = None
    #: ``pty``: the real drivers read the emulators over ptys (``sim.embedded``);
    #: ``direct``: typed samples straight into the runtime (``server.devices.simfeed``; benchmarks).
    feed: Literal["pty", "direct"] = "pty"


@dataclass(frozen=True)
class ServerSettings:
    host: str = "127.0.0.1"
    port: int = 8000
    state_dir: str = "state"
    sim: bool = False
    pose_source: PoseSourceName | None = None
    record: str | None = None
    #: The 3D view (viser on loopback, reached through the authenticated ``/viser/`` proxy).
    viz3d: bool = True
    #: Optional live Foxglove websocket server (scan, pose, grid) on 127.0.0.1 at this port
    #: (0 picks a free one); None = off. It has no authentication: keep it on loopback.
    foxglove_port: int | None = None
    #: The GPS world map's tiles: a ``{z}/{x}/{y}`` URL the operator's browser can reach (e.g. a
    #: tile server on the site network); None = a plain lat/lon grid (the robot has no internet).
    gps_tile_url: str | None = None
    gps_tile_attribution: str = ""
    #: An offline MBTiles or PMTiles raster archive on the robot, served at
    #: ``/api/gps/tiles/{z}/{x}/{y}`` (``server.http.tile_sources``); it wins over the URL.
    gps_tiles_file: str | None = None
    #: Announce the console over mDNS/DNS-SD (``server.http.mdns``); off by default (multicast).
    mdns: bool = False
    #: SCHED_FIFO priority (1..99) for the control thread, so other processes on a busy robot
    #: PC cannot delay its ticks and e-stops; 0 = off. Needs CAP_SYS_NICE; without it the
    #: thread stays at normal priority with a warning (docs/deployment.md).
    control_rt_priority: int = 10


@dataclass(frozen=True)
class Settings:
    """Everything ``create_app`` needs. Build with :func:`load_settings` or directly."""

    server: ServerSettings = field(default_factory=ServerSettings)
    devices: DeviceSettings = field(default_factory=DeviceSettings)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    autonomy: AutonomyConfig = field(default_factory=AutonomyConfig)
    auth: AuthSettings = field(default_factory=AuthSettings)
    persistence: PersistenceSettings = field(default_factory=PersistenceSettings)
    sim: SimSettings = field(default_factory=SimSettings)
    robot: dict[str, Any] = field(default_factory=dict)

    @property
    def state_dir(self) -> Path:
        return Path(self.server.state_dir)

    @property
    def use_sim(self) -> bool:
        """True when the simulated robot drives the emulators (no hardware URL given)."""
        d = self.devices
        return self.server.sim or (d.laser.url is None and d.compass.url is None and d.plc.url is None)

    @property
    def tls(self) -> bool:
        return self.auth.tls_cert is not None and self.auth.tls_key is not None

    def origins(self, names: Iterable[str] | None = None) -> frozenset[str]:
        """The Origin allow-list in force: ``auth.allowed_origins``, else one origin per name
        the server answers to (``names``, default the bind host, ``localhost``, ``127.0.0.1``;
        the app passes ``server.http.netnames.local_names``)."""
        if self.auth.allowed_origins:
            return frozenset(o.rstrip("/") for o in self.auth.allowed_origins)
        scheme = "https" if self.tls else "http"
        port = self.server.port
        default_port = (scheme == "http" and port == 80) or (scheme == "https" and port == 443)
        out = set()
        for h in self._names(names):
            shown = _bracketed(h)
            out.add(f"{scheme}://{shown}" if default_port else f"{scheme}://{shown}:{port}")
        return frozenset(out)

    def hosts(self, names: Iterable[str] | None = None) -> tuple[str, ...]:
        """The trusted Host names in force: ``auth.trusted_hosts``, else ``names`` (as above)."""
        if self.auth.trusted_hosts:
            return self.auth.trusted_hosts
        # Starlette compares an IPv6 Host with its brackets ("[fd00::2]")
        return tuple(
            sorted(f"[{h}]" if ":" in h and not h.startswith("[") else h for h in self._names(names))
        )

    def _names(self, names: Iterable[str] | None) -> set[str]:
        if names is not None:
            return set(names)
        return {self.server.host, "localhost", "127.0.0.1"} - {"0.0.0.0", "::", ""}


def _bracketed(host: str) -> str:
    """An IPv6 address as a Host header or URL writes it (``[fd00::2]``)."""
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


def settings_from_dict(table: dict[str, Any]) -> Settings:
    """Build and check settings from a parsed TOML document."""
    s = build(Settings, table, SettingsError)
    try:
        s.safety.check()
        s.autonomy.check(s.safety.watchdog_s)
    except ValueError as exc:
        raise SettingsError(shorten(str(exc))) from exc
    if not 1 <= s.server.port <= 65535:
        raise SettingsError(f"server.port: expected 1..65535, got {quote(s.server.port)}")
    if not 0 <= s.server.control_rt_priority <= 99:
        raise SettingsError(
            f"server.control_rt_priority: expected 0..99, got {quote(s.server.control_rt_priority)}"
        )
    if s.persistence.autosave_period_s <= 0:
        raise SettingsError("persistence.autosave_period_s: expected a positive number")
    if s.auth.login_attempts_per_minute < 1:
        raise SettingsError("auth.login_attempts_per_minute: expected >= 1")
    if (s.auth.tls_cert is None) != (s.auth.tls_key is None):
        raise SettingsError("auth.tls_cert/auth.tls_key: give both or neither")
    v = s.devices.video
    if v.urls and len(v.urls) != (1 if v.wiring == "switched" else 3):
        raise SettingsError(
            f"devices.video.urls: {v.wiring} wiring takes {1 if v.wiring == 'switched' else 3} URL(s)"
        )
    if not (v.fps > 0 and v.jpeg_fps > 0 and 1 <= v.jpeg_quality <= 95 and v.max_webrtc_viewers >= 0):
        raise SettingsError("devices.video: fps and jpeg_fps must be positive, jpeg_quality 1..95")
    if s.devices.plc.poll_hz <= 0:
        raise SettingsError("devices.plc.poll_hz: expected a positive number")
    return s


def load_settings(path: Path) -> Settings:
    """Read a TOML settings file.

    Raises:
        SettingsError: unreadable file, bad TOML, or a bad value (the message names the key).
    """
    try:
        table = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise SettingsError(f"cannot read settings file {path}: {exc.strerror}") from exc
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SettingsError(f"{path}: not valid TOML: {exc}") from exc
    return settings_from_dict(table)
