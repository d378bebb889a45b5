"""``server.atomic.atomic_write``: the old or the new file, never half, and no litter."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest

from server.atomic import atomic_write


def test_text_and_bytes_replace_the_file_with_the_mode_asked(tmp_path: Path) -> None:
    target = tmp_path / "state.json"
    atomic_write(target, '{"a": "é"}')
    assert target.read_text(encoding="utf-8") == '{"a": "é"}'
    assert stat.S_IMODE(target.stat().st_mode) == 0o600
    atomic_write(target, b"\x00\x01", 0o644)
    assert target.read_bytes() == b"\x00\x01"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]


def test_a_failed_replace_keeps_the_old_content_and_removes_the_temporary(tmp_path: Path) -> None:
    target = tmp_path / "busy"
    target.mkdir()  # a directory cannot be replaced by a file: os.replace fails
    (target / "inside").write_text("kept")
    with pytest.raises(OSError):
        atomic_write(target, "new")
    assert (target / "inside").read_text() == "kept"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["busy"]
