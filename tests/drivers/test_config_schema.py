"""``drivers/config_schema.py`` is the twin of ``mapping/config_schema.py``.

The behaviour of both copies is tested in ``tests/mapping/test_config_schema.py``; here: they
stay one module, so a fix in one copy cannot be forgotten in the other.
"""

from __future__ import annotations

import drivers.config_schema
import mapping.config_schema
from tests.util import REPO_ROOT


def test_the_two_copies_are_identical() -> None:
    a = (REPO_ROOT / "mapping" / "config_schema.py").read_bytes()
    b = (REPO_ROOT / "drivers" / "config_schema.py").read_bytes()
    assert a == b, "edit mapping/config_schema.py and copy it to drivers/config_schema.py"
    assert drivers.config_schema.QUOTE_MAX == mapping.config_schema.QUOTE_MAX
