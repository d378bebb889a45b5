"""The settings mechanism: strict leaves, tables for sections, dotted-key errors, cut quotes.

(``mapping/config_schema.py``, used by mapping's configs and the server's settings.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any, Literal

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mapping.config_schema

COPIES = [mapping.config_schema]


class DemoError(ValueError):
    pass


@dataclass(frozen=True, slots=True)
class Leaf:
    rate_hz: float = 1.0
    count: int = 2
    on: bool = True
    name: str | None = None
    mode: Literal["a", "b"] = "a"
    angles_rad: tuple[float, ...] = (0.0,)

    def __post_init__(self) -> None:
        if self.rate_hz < 0:
            raise ValueError(f"rate_hz: must not be negative, got {self.rate_hz}")


@dataclass(frozen=True)
class Root:
    leaf: Leaf = field(default_factory=Leaf)
    extra: dict[str, Any] = field(default_factory=dict)
    required_n: int = 0


@pytest.mark.parametrize("cs", COPIES)
def test_tables_build_the_dataclasses_with_their_defaults(cs: ModuleType) -> None:
    built = cs.build(Root, {"leaf": {"rate_hz": 2, "angles_rad": [1, 0.5]}, "extra": {"x": [1]}}, DemoError)
    assert built == Root(Leaf(rate_hz=2.0, angles_rad=(1.0, 0.5)), {"x": [1]})
    assert isinstance(built.leaf.rate_hz, float) and isinstance(built.leaf.angles_rad, tuple)
    assert cs.build(Root, {}, DemoError) == Root()


@pytest.mark.parametrize("cs", COPIES)
@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"leaf": {"count": "2"}}, "leaf.count: expected an integer, got '2'"),
        ({"leaf": {"count": 2.0}}, "leaf.count: expected an integer, got 2.0"),
        ({"leaf": {"count": True}}, "leaf.count: expected an integer, got True"),
        ({"leaf": {"rate_hz": "1.5"}}, "leaf.rate_hz: expected a number, got '1.5'"),
        ({"leaf": {"on": 1}}, "leaf.on: expected true or false, got 1"),
        ({"leaf": {"name": 5}}, "leaf.name: expected a string, got 5"),
        ({"leaf": {"mode": "c"}}, "leaf.mode: expected one of 'a', 'b', got 'c'"),
        ({"leaf": {"angles_rad": 1.0}}, "leaf.angles_rad: expected an array, got 1.0"),
        ({"leaf": {"angles_rad": [0.0, "x"]}}, "leaf.angles_rad[1]: expected a number, got 'x'"),
        ({"leaf": 3}, "leaf: expected a table, got 3"),
        ({"extra": []}, "extra: expected a table, got []"),
        (
            {"leaf": {"colour": 1}},
            "leaf.colour: unknown key (known: rate_hz, count, on, name, mode, angles_rad)",
        ),
        ({"lead": {}}, "lead: unknown key (known: leaf, extra, required_n)"),
        ({"leaf": {"rate_hz": -1}}, "leaf.rate_hz: must not be negative, got -1.0"),
        ({"extra": {1: 2}}, "extra: keys must be strings, got 1"),
        ([1, 2], "(top level): expected a table"),
    ],
)
def test_errors_name_the_dotted_key(cs: ModuleType, table: Any, message: str) -> None:
    with pytest.raises(DemoError) as exc:
        cs.build(Root, table, DemoError)
    assert str(exc.value).startswith(message)


@pytest.mark.parametrize("cs", COPIES)
def test_prefix_finite_and_constraints(cs: ModuleType) -> None:
    from pydantic import Field

    with pytest.raises(DemoError, match=r"^robot\.leaf\.count: expected an integer"):
        cs.build(Root, {"leaf": {"count": "x"}}, DemoError, prefix="robot")
    assert math.isnan(cs.build(Leaf, {"rate_hz": math.nan}, DemoError, finite=False).rate_hz)
    with pytest.raises(DemoError, match="rate_hz: expected a finite number, got inf"):
        cs.build(Leaf, {"rate_hz": math.inf}, DemoError)
    with pytest.raises(DemoError, match=r"angles_rad\[0\]: expected a finite number, got nan"):
        cs.build(Leaf, {"angles_rad": [math.nan]}, DemoError)
    positive = {"count": (Field(gt=0),)}
    with pytest.raises(DemoError, match=r"leaf\.count: expected a positive number, got 0"):
        cs.build(Root, {"leaf": {"count": 0}}, DemoError, field_metadata=positive)


@pytest.mark.parametrize("cs", COPIES)
def test_quoted_values_and_keys_are_cut(cs: ModuleType) -> None:
    huge = "y" * 1_000_000
    for table in ({"leaf": {"name": [huge]}}, {"leaf": {huge: 1}}, {"leaf": {"mode": huge}}, {huge: 1}):
        with pytest.raises(DemoError) as exc:
            cs.build(Root, table, DemoError)
        assert len(str(exc.value)) < 250 and "..." in str(exc.value)
    assert cs.quote("x" * 100) == repr("x" * 100)[: cs.QUOTE_MAX - 3] + "..."
    assert cs.key_name("a b") == "'a b'" and cs.key_name("port") == "port"
    assert cs.shorten("k: " + "9" * 500) == "k: " + "9" * (cs.QUOTE_MAX - 3) + "..."


_ANY = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8,
)
_LEAFISH = st.fixed_dictionaries(
    {}, optional={k: _ANY for k in ("rate_hz", "count", "on", "name", "mode", "angles_rad")}
)


@pytest.mark.parametrize("cs", COPIES)
@settings(max_examples=100, deadline=None)
@given(table=st.fixed_dictionaries({}, optional={"leaf": _LEAFISH | _ANY, "extra": _ANY}) | _ANY)
def test_random_tables_raise_only_the_callers_error(cs: ModuleType, table: Any) -> None:
    try:
        built = cs.build(Root, table, DemoError)
    except DemoError:
        return
    assert isinstance(built, Root) and isinstance(built.leaf, Leaf)
