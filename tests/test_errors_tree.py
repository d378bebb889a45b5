"""``tests/errors_tree.py`` reads the drawn trees correctly, so the per-package tree tests
would notice a class drawn under the wrong parent."""

from __future__ import annotations

import types

from tests.errors_tree import drawn_parents

DOC = """Errors.

::

    RootError
    ├── AError             one
    │   ├── pkg.mod.A1Error   nested, dotted
    │   └── A2Error
    └── BError             two

    OutsideError           named apart
"""


def test_depth_and_parents_are_read_from_the_drawing() -> None:
    module = types.ModuleType("m", DOC)
    assert drawn_parents(module) == {
        "RootError": None,
        "AError": "RootError",
        "A1Error": "AError",
        "A2Error": "AError",
        "BError": "RootError",
    }
