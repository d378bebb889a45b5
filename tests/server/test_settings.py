"""Settings: defaults, TOML loading, errors that name the dotted key, random tables."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapping.config_schema import key_name
from server.settings import Settings, SettingsError, load_settings, settings_from_dict
from tests.util import REPO_ROOT


def test_settings_defaults_and_derived_lists() -> None:
    s = Settings()
    assert s.use_sim and not s.tls
    assert s.origins() == {"http://127.0.0.1:8000", "http://localhost:8000"}
    assert set(s.hosts()) == {"127.0.0.1", "localhost"}
    assert len(s.devices.infrared.bearings_rad) == 8
    assert s.autonomy.link_behaviour == "stop" and s.autonomy.costmap.unknown == "cost"
    assert s.devices.infrared.bearings_rad[6] == pytest.approx(math.pi)
    assert settings_from_dict({}) == s


def test_settings_from_toml(tmp_path: Path) -> None:
    f = tmp_path / "amr.toml"
    f.write_text(
        '[server]\nhost = "0.0.0.0"\nport = 8443\n'
        '[devices.laser]\nurl = "/dev/hokuyo"\ncluster = 3\n'
        "[safety]\nmax_linear_mps = 0.3\n"
        '[auth]\ntls_cert = "c.pem"\ntls_key = "k.pem"\ntrusted_hosts = ["robot.lan"]\n'
    )
    s = load_settings(f)
    assert not s.use_sim and s.tls
    assert s.devices.laser.cluster == 3 and s.safety.max_linear_mps == 0.3
    assert s.origins() == {"https://localhost:8443", "https://127.0.0.1:8443"}
    assert s.hosts() == ("robot.lan",)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"server": {"port": "80"}}, "server.port: expected an integer, got '80'"),
        ({"server": {"port": 0}}, "server.port: expected 1..65535"),
        ({"server": {"colour": "red"}}, "server.colour: unknown key"),
        ({"bogus": {}}, "bogus: unknown key"),
        ({"auth": {"allowed_origins": "x"}}, "auth.allowed_origins: expected an array"),
        ({"auth": {"tls_cert": "c.pem"}}, "give both or neither"),
        ({"safety": {"watchdog_s": -1.0}}, "safety.watchdog_s"),
        ({"devices": {"laser": {"mode": "XX"}}}, "devices.laser.mode: expected one of"),
        ({"persistence": {"autosave_period_s": 0}}, "autosave_period_s"),
        ({"sim": {"feed": "carrier pigeon"}}, "sim.feed"),
        ({"devices": {"video": {"wiring": "mesh"}}}, "devices.video.wiring: expected one of"),
        ({"devices": {"video": {"urls": ["/dev/v0"], "wiring": "per_camera"}}}, "per_camera wiring takes 3"),
        ({"devices": {"video": {"jpeg_quality": 0}}}, "jpeg_quality 1..95"),
        ({"server": {"control_rt_priority": 100}}, "server.control_rt_priority: expected 0..99, got 100"),
        ({"server": {"control_rt_priority": -1}}, "server.control_rt_priority: expected 0..99"),
        # Strict types, as before: no string for a number, no 1 for true, no NaN.
        ({"server": {"sim": 1}}, "server.sim: expected true or false, got 1"),
        ({"safety": {"tread_m": "0.4"}}, "safety.tread_m: expected a number"),
        ({"safety": {"tread_m": math.inf}}, "safety.tread_m: expected a finite number"),
        ({"devices": {"infrared": {"bearings_rad": [0.0, "x"]}}}, r"devices.infrared.bearings_rad\[1\]"),
        ({"devices": {"plc": 5}}, "devices.plc: expected a table, got 5"),
        ({"autonomy": {"link_behaviour": "panic"}}, "autonomy.link_behaviour: expected one of"),
        ({"autonomy": {"control_hz": 2.0}}, "autonomy.control_hz: 2.0 Hz would starve the safety watchdog"),
        ({"autonomy": {"link_timeout_s": 0}}, "autonomy.link_timeout_s: must be a positive number"),
        ({"autonomy": {"costmap": {"unknown": "maybe"}}}, "autonomy.costmap.unknown: expected one of"),
        ({"autonomy": {"costmap": {"width_m": 2.0}}}, "width_m: must not exceed length_m"),
    ],
)
def test_bad_settings_name_the_key(table: dict[str, object], message: str) -> None:
    with pytest.raises(SettingsError, match=message):
        settings_from_dict(table)  # type: ignore[arg-type]


def test_quoted_values_are_cut() -> None:
    huge = "x" * 100_000
    for table in (
        {"server": {"port": huge}},
        {"server": {"port": 10**400}},
        {huge: 1},
        {"devices": {"laser": {"mode": huge}}},
    ):
        with pytest.raises(SettingsError) as exc:
            settings_from_dict(table)  # type: ignore[arg-type]
        assert len(str(exc.value)) < 200 and "..." in str(exc.value)


def test_unreadable_settings(tmp_path: Path) -> None:
    with pytest.raises(SettingsError, match="cannot read"):
        load_settings(tmp_path / "missing.toml")
    (tmp_path / "bad.toml").write_text("[server\n")
    with pytest.raises(SettingsError, match="not valid TOML"):
        load_settings(tmp_path / "bad.toml")
    (tmp_path / "latin1.toml").write_bytes(b'[server]\nhost = "caf\xe9"\n')
    with pytest.raises(SettingsError, match="not valid TOML"):
        load_settings(tmp_path / "latin1.toml")


def test_documented_example_loads() -> None:
    """The settings example in docs/http-api.md is a valid file that sets what it shows."""
    text = (REPO_ROOT / "docs" / "http-api.md").read_text()
    block = text.split("## Settings file", 1)[1].split("```toml\n", 1)[1].split("```", 1)[0]
    table = tomllib.loads(block)
    s = settings_from_dict(table)
    assert s.server.foxglove_port == 8765 and s.devices.plc.timeout_s == 0.25
    assert s.auth.trusted_hosts == ("robot.lan",) and s.sim.feed == "pty"
    assert len(s.devices.infrared.bearings_rad) == 8


# ---------------------------------------------------------------- random tables

_SCALARS = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats()
    | st.text(max_size=8)
    | st.sampled_from(["MD", "GD", "pty", "direct", "hmr3000", "fused", "", "0.0.0.0"])
)
_VALUES = st.recursive(
    _SCALARS,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=10,
)


def _shaped(cls: type[Any]) -> st.SearchStrategy[dict[str, Any]]:
    """Tables with the real keys of ``cls`` (so the search gets past the top level), any values."""
    optional: dict[str, st.SearchStrategy[Any]] = {}
    for f in dataclasses.fields(cls):
        tp = f.type if not isinstance(f.type, str) else None
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        section = type(default) if dataclasses.is_dataclass(default) else tp
        optional[f.name] = (
            _shaped(section) | _VALUES
            if isinstance(section, type) and dataclasses.is_dataclass(section)
            else _VALUES
        )
    return st.fixed_dictionaries({}, optional=optional)  # type: ignore[arg-type]


@settings(max_examples=300, deadline=None)
@given(table=_shaped(Settings) | _VALUES)
def test_random_tables_raise_only_settings_errors(table: Any) -> None:
    try:
        s = settings_from_dict(table)
    except SettingsError as exc:
        message = str(exc)
        # It starts with the dotted key: a key of the table (as shown), or the table itself.
        shown = {key_name(k) for k in table} if isinstance(table, dict) else set()
        assert any(message.startswith(k) for k in shown) or message.startswith("(top level): "), message
        assert len(message) < 400
        return
    assert isinstance(s, Settings)


_VALID = st.fixed_dictionaries(
    {},
    optional={
        "server": st.fixed_dictionaries(
            {},
            optional={
                "host": st.sampled_from(["127.0.0.1", "0.0.0.0", "robot.lan"]),
                "port": st.integers(1, 65535),
                "sim": st.booleans(),
                "pose_source": st.sampled_from(["odometry", "fused", "scanmatch"]),
                "foxglove_port": st.integers(0, 65535),
                "viz3d": st.booleans(),
            },
        ),
        "devices": st.fixed_dictionaries(
            {},
            optional={
                "laser": st.fixed_dictionaries(
                    {},
                    optional={
                        "url": st.text(min_size=1, max_size=12),
                        "mode": st.sampled_from(["GD", "MD"]),
                        "cluster": st.integers(1, 99),
                    },
                ),
                "infrared": st.fixed_dictionaries(
                    {},
                    optional={
                        "bearings_rad": st.lists(
                            st.floats(-math.pi, math.pi) | st.integers(-3, 3), max_size=8
                        ),
                        "adc_bits": st.integers(1, 24),
                    },
                ),
                "plc": st.fixed_dictionaries({}, optional={"poll_hz": st.floats(0.1, 1000.0)}),
            },
        ),
        "safety": st.fixed_dictionaries(
            {}, optional={"max_linear_mps": st.floats(0.01, 5.0), "watchdog_s": st.integers(1, 5)}
        ),
        "auth": st.fixed_dictionaries(
            {}, optional={"trusted_hosts": st.lists(st.text(max_size=10), max_size=3)}
        ),
        "sim": st.fixed_dictionaries(
            {},
            optional={"seed": st.integers(-(2**63), 2**63 - 1), "feed": st.sampled_from(["pty", "direct"])},
        ),
        "robot": st.dictionaries(st.text(max_size=5), st.integers(), max_size=2),
    },
)


def _plain(value: Any) -> Any:
    """Settings as the tables of a file (tuples as arrays, None left out)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {
            f.name: _plain(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if getattr(value, f.name) is not None
        }
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


@settings(max_examples=150, deadline=None)
@given(table=_VALID)
def test_valid_tables_round_trip(table: dict[str, Any]) -> None:
    s = settings_from_dict(table)
    assert settings_from_dict(_plain(s)) == s
    # Every value given is the value read (arrays as tuples, integers in float fields as floats).
    for section, values in table.items():
        for key, value in values.items():
            read = getattr(getattr(s, section), key) if section != "robot" else s.robot[key]
            if isinstance(value, dict):
                for k, v in value.items():
                    got = getattr(read, k)
                    assert got == (tuple(v) if isinstance(v, list) else v)
            else:
                assert read == (tuple(value) if isinstance(value, list) else value)
