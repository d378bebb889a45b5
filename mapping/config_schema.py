"""Settings tables (parsed TOML) -> frozen dataclasses, validated by pydantic.

The one settings mechanism of the project: ``server.settings``, ``mapping.config``,
``mapping.scanmatch.config`` and ``drivers.plc.registers`` all call :func:`build`. The typed
objects stay plain frozen dataclasses owned by the modules that use them (cheap to build,
positional construction, ``dataclasses.replace``); pydantic checks the table against a model
derived from each dataclass's fields and type hints, then the dataclass is built, so its own
``__post_init__`` checks run too.

Why derived models and not pydantic's own dataclass support: in strict mode pydantic accepts
only instances for a dataclass (never a table), and in lax mode it accepts ``"80"`` for an
integer and ``1`` for a boolean, which a settings file must not. The derived models are
strict on the leaves (a float field takes an int, nothing else), take tables for sections
and arrays for tuples, and forbid unknown keys.

Errors: one exception of the caller's type whose message starts with the dotted key and
says briefly what was expected: ``server.port: expected an integer, got '80'``,
``grid.cell_size: unknown key (known: ...)``. A section's own check names its field first
(``p_hit: ...``); the section's path is put in front (``grid.p_hit: ...``). Quoted input is
cut to :data:`QUOTE_MAX` characters, so a huge value is never echoed back.

It is the one settings mechanism: ``mapping`` uses it for the robot and scan-matcher
configs, ``server`` for the settings file and the PLC register table
(``server.devices.plc_map``; ``drivers`` may not import ``mapping``, so the register map's
file form is read on the server side and the drivers keep only the map itself).
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import re
import types
import typing
from collections.abc import Mapping
from typing import Annotated, Any, TypeVar

_T = TypeVar("_T")

#: Longest quoted input in an error message (longer values end in "...").
QUOTE_MAX = 40
#: Unknown-key errors list the known keys when there are at most this many.
_LIST_KNOWN_MAX = 12
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_LONG_RUN = re.compile(rf"\S{{{QUOTE_MAX + 1},}}")


def quote(value: Any) -> str:
    """A short printable form of a user value: ``repr`` for strings, ``str`` otherwise."""
    text = repr(value) if isinstance(value, str) else str(value)
    return text if len(text) <= QUOTE_MAX else text[: QUOTE_MAX - 3] + "..."


def shorten(message: str) -> str:
    """``message`` with every run of more than :data:`QUOTE_MAX` non-blank characters cut."""
    return _LONG_RUN.sub(lambda m: m.group(0)[: QUOTE_MAX - 3] + "...", message)


def build(
    cls: type[_T],
    table: Any,
    error: type[ValueError],
    *,
    prefix: str = "",
    finite: bool = True,
    field_metadata: Mapping[str, tuple[Any, ...]] | None = None,
) -> _T:
    """Validate ``table`` against the dataclass ``cls`` and build it.

    Args:
        cls: a dataclass; nested dataclass fields are sections (tables).
        table: the parsed TOML (any value: a non-table is an error too).
        error: the exception raised (a ``ValueError`` subclass of the caller's package).
        prefix: dotted path of ``table`` in the file (``"scanmatch"``), for the messages.
        finite: refuse NaN and infinities in every float field (a settings file that says
            ``nan`` is a mistake; the free-form ``dict[str, Any]`` tables are not checked).
        field_metadata: extra pydantic constraints by field name, applied in every section
            (``{"resolution_m": (Field(gt=0),)}``).

    Raises:
        error: the first problem, as ``dotted.key: reason``.
    """
    meta = tuple(sorted((field_metadata or {}).items()))
    model = _model(typing.cast(Any, cls), finite, meta)
    from pydantic import ValidationError

    try:
        validated = model.model_validate(table)
    except ValidationError as exc:
        raise error(_describe_error(exc.errors()[0], model, prefix)) from None
    return typing.cast(_T, _to_dataclass(cls, validated, error, prefix))


# ---------------------------------------------------------------- models


#: The dataclass each derived model stands for; filled by :func:`_model`, part of its cache.
_DATACLASS_OF: dict[type[Any], type[Any]] = {}


@functools.cache
def _model(cls: type[Any], finite: bool, meta: tuple[tuple[str, tuple[Any, ...]], ...]) -> Any:
    from pydantic import ConfigDict, create_model

    config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=not finite, frozen=True)
    hints = typing.get_type_hints(cls)
    extra = dict(meta)
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = _schema_type(hints[f.name], finite, meta)
        if f.name in extra:
            tp = Annotated[tp, *extra[f.name]]
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        # Defaults stay the dataclass's: an absent key is left out when the dataclass is built.
        fields[f.name] = (tp, ...) if required else (tp, None)
    model = create_model(cls.__name__, __config__=config, **fields)
    _DATACLASS_OF[model] = cls
    return model


def _schema_type(tp: Any, finite: bool, meta: tuple[tuple[str, tuple[Any, ...]], ...]) -> Any:
    """The pydantic annotation for a dataclass field annotation."""
    from pydantic import Field

    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return _model(tp, finite, meta)
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return functools.reduce(lambda a, b: a | b, (_schema_type(a, finite, meta) for a in args))
    if origin is tuple:
        inner = tuple(a if a is Ellipsis else _schema_type(a, finite, meta) for a in args)
        # TOML arrays arrive as lists; the items stay strict.
        return Annotated[tuple[inner], Field(strict=False)]  # type: ignore[valid-type,misc]
    if origin is dict:
        return dict[args[0], _schema_type(args[1], finite, meta)]  # type: ignore[valid-type,misc]
    return tp


def _to_dataclass(cls: type[Any], model: Any, error: type[ValueError], prefix: str) -> Any:
    """Build ``cls`` from the given fields of a validated model (absent: the default)."""
    given = model.model_fields_set
    kwargs = {name: _plain(getattr(model, name), error, _join(prefix, name)) for name in given}
    try:
        return cls(**kwargs)
    except error as exc:  # the section's check uses the caller's error: the key is in it already
        raise error(shorten(str(exc))) from None
    except (ValueError, TypeError, ArithmeticError) as exc:
        # The sections' own checks start with the field name; put the section in front.
        raise error(shorten(f"{prefix}.{exc}" if prefix else str(exc))) from None


def _plain(value: Any, error: type[ValueError], key: str) -> Any:
    dc = _DATACLASS_OF.get(type(value))
    if dc is not None:
        return _to_dataclass(dc, value, error, key)
    if isinstance(value, dict):
        return {k: _plain(v, error, f"{key}.{key_name(k)}") for k, v in value.items()}
    if isinstance(value, tuple):
        return tuple(_plain(v, error, f"{key}[{i}]") for i, v in enumerate(value))
    return value


# ---------------------------------------------------------------- messages


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def key_name(name: object) -> str:
    """A key as shown in a message: bare when TOML allows it bare, else quoted; cut like a value."""
    text = str(name)
    if not _BARE_KEY.fullmatch(text):
        text = repr(text)
    return text if len(text) <= QUOTE_MAX else text[: QUOTE_MAX - 3] + "..."


def _dotted(prefix: str, loc: tuple[int | str, ...]) -> str:
    out = prefix
    for part in loc:
        out = f"{out}[{part}]" if isinstance(part, int) else _join(out, key_name(part))
    return out


def _known_keys(model: Any, loc: tuple[int | str, ...]) -> list[str]:
    """The field names of the section at ``loc`` (empty when it is not a section)."""
    tp = model
    for part in loc:
        if tp in _DATACLASS_OF:
            field = tp.model_fields.get(part)
            if field is None:
                return []
            tp = _unwrap(field.annotation)
        elif typing.get_origin(tp) is dict:
            tp = _unwrap(typing.get_args(tp)[1])
        else:
            return []
    return list(tp.model_fields) if tp in _DATACLASS_OF else []


def _unwrap(tp: Any) -> Any:
    """``X`` from ``X | None`` and ``Annotated[X, ...]``."""
    while True:
        origin = typing.get_origin(tp)
        if origin is Annotated:
            tp = typing.get_args(tp)[0]
            continue
        if origin in (typing.Union, types.UnionType):
            options = [a for a in typing.get_args(tp) if a is not type(None)]
            if len(options) == 1:
                tp = options[0]
                continue
        return tp


_EXPECTED = {
    "int_type": "an integer",
    "float_type": "a number",
    "bool_type": "true or false",
    "string_type": "a string",
    "tuple_type": "an array",
    "list_type": "an array",
    "dict_type": "a table",
    "model_type": "a table",
    "finite_number": "a finite number",
}


def _describe_error(err: Any, model: Any, prefix: str) -> str:
    loc = tuple(err["loc"])
    kind = err["type"]
    ctx = err.get("ctx") or {}
    got = f", got {quote(err['input'])}" if "input" in err else ""
    if kind == "extra_forbidden":
        key = _dotted(prefix, loc)
        known = _known_keys(model, loc[:-1])
        if known and len(known) <= _LIST_KNOWN_MAX:
            return f"{key}: unknown key (known: {', '.join(known)})"
        close = difflib.get_close_matches(str(loc[-1]), known, n=1)
        return f"{key}: unknown key" + (f" (did you mean {close[0]}?)" if close else "")
    if len(loc) >= 2 and loc[-1] == "[key]":  # a key of a free-form table (loc[-2])
        return f"{_dotted(prefix, loc[:-2]) or '(top level)'}: keys must be strings, got {quote(loc[-2])}"
    key = _dotted(prefix, loc) or "(top level)"
    if kind in _EXPECTED:
        return f"{key}: expected {_EXPECTED[kind]}{got}"
    if kind == "literal_error":
        choices = str(ctx.get("expected", "")).replace(" or ", ", ")
        return f"{key}: expected one of {choices}{got}"
    if kind == "missing":
        return f"{key}: missing (no default)"
    if kind == "greater_than":
        bound = ctx.get("gt")
        return f"{key}: expected a positive number{got}" if bound == 0 else f"{key}: expected > {bound}{got}"
    if kind in ("greater_than_equal", "less_than_equal", "less_than"):
        op = {"greater_than_equal": ">=", "less_than_equal": "<=", "less_than": "<"}[kind]
        return f"{key}: expected {op} {next(iter(ctx.values()), '?')}{got}"
    if kind in ("too_short", "too_long"):
        return f"{key}: expected an array of {ctx.get('min_length', ctx.get('max_length'))} values{got}"
    if kind == "invalid_key":
        return f"{_dotted(prefix, loc[:-1]) or '(top level)'}: keys must be strings"
    if kind == "value_error" and "error" in ctx:
        return f"{key}: {ctx['error']}"
    msg = str(err.get("msg", kind))
    return f"{key}: {msg[:1].lower()}{msg[1:]}{got}"
