"""``drivers/errors.py``: the drawn error tree is the real one, rooted at ``DriverError``."""

from __future__ import annotations

from tests.errors_tree import check_tree


def test_the_docstring_tree_matches_the_classes() -> None:
    assert check_tree("drivers", {"RegisterMapError"}) == "DriverError"
