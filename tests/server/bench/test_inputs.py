"""``server/bench/inputs.py``: where bench inputs come from and the check that every figure
names its input."""

from __future__ import annotations

from pathlib import Path

import pytest

from server.bench import inputs
from server.errors import BenchError, ServerError


def test_shared_data_dir_follows_the_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(inputs.DATA_ENV, str(tmp_path))
    assert inputs.shared_data_dir() == tmp_path
    monkeypatch.delenv(inputs.DATA_ENV)
    assert inputs.shared_data_dir() == Path(inputs.__file__).resolve().parents[3] / "shared" / "data"


def test_shared_file_found_and_missing(tmp_path: Path) -> None:
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "a.dat").write_text("x")
    assert inputs.shared_file("logs/a.dat", tmp_path) == tmp_path / "logs" / "a.dat"
    with pytest.raises(BenchError, match=r"logs/b.dat not found in") as info:
        inputs.shared_file("logs/b.dat", tmp_path)
    assert isinstance(info.value, ServerError)


def test_describe_log_inside_and_outside_the_shared_data(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(inputs.DATA_ENV, str(tmp_path))
    inside = tmp_path / "breezyslam-mines" / "exp2.dat"
    assert inputs.describe_log(inside, 641) == (
        f"breezyslam-mines/exp2.dat from $AMR_SHARED_DATA ({tmp_path}), 641 scans"
    )
    assert inputs.describe_log(Path("/elsewhere/x.bag"), 3, "messages") == "/elsewhere/x.bag, 3 messages"


def test_with_inputs_adds_the_entry_when_every_figure_is_described() -> None:
    out = inputs.with_inputs("s", {"s_a_ms": 1, "s_b_ms": 2, "s_c": 3}, {"s_*_ms": "log A", "s_c": "log C"})
    assert out == {"s_a_ms": 1, "s_b_ms": 2, "s_c": 3, "s_inputs": {"s_*_ms": "log A", "s_c": "log C"}}


@pytest.mark.parametrize(
    ("described", "message"),
    [
        ({"s_a": "A"}, r"figure 's_b' matches input patterns \[\]"),
        ({"s_*": "all", "s_a": "A", "s_b": "B"}, r"figure 's_a' matches input patterns \['s_\*', 's_a'\]"),
        ({"s_a": "A", "s_b": "B", "s_z": "Z"}, r"input patterns \['s_z'\] match no figure"),
    ],
)
def test_with_inputs_refuses_undescribed_doubly_described_and_stale_patterns(
    described: dict[str, str], message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        inputs.with_inputs("s", {"s_a": 1, "s_b": 2}, described)
