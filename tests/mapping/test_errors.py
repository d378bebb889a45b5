"""``mapping/errors.py``: the drawn error tree is the real one, rooted at ``MappingError``."""

from __future__ import annotations

from pathlib import Path

import pytest

from mapping.errors import MapFileError, MappingError
from mapping.mapfiles import load_map
from tests.errors_tree import check_tree


def test_the_docstring_tree_matches_the_classes() -> None:
    assert check_tree("mapping", {"ConfigError", "ScanMatchConfigError"}) == "MappingError"


def test_a_bad_map_file_is_a_mapping_error_and_still_a_value_error(tmp_path: Path) -> None:
    bad = tmp_path / "x.yaml"
    bad.write_text("image: [\n")
    with pytest.raises(MapFileError) as info:
        load_map(bad)
    assert isinstance(info.value, MappingError) and isinstance(info.value, ValueError)
