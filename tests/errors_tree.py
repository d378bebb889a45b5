"""Check a package's ``errors.py`` docstring tree against its real exception classes."""

from __future__ import annotations

import re
from types import ModuleType

_SUFFIX = "Error|Disconnected|Timeout|Mismatch|Long|NotFound|Conflict"
#: One row of a tree: box-drawing prefix, then a (maybe dotted) class name.
_ROW = re.compile(rf"^(?P<indent>[ │]*)(?:[├└]── )?(?P<name>[A-Za-z_.]*[A-Z]\w*(?:{_SUFFIX}))\b")


def drawn_parents(module: ModuleType) -> dict[str, str | None]:
    """``{class name: parent name}`` as drawn in the module docstring's first tree (the
    block of rows under the root); dotted names keep their last part."""
    doc = module.__doc__ or ""
    block = doc.split("::", 1)[1]
    rows: list[tuple[int, str]] = []
    for line in block.splitlines():
        if not line.strip():
            if rows:
                break  # the tree ends at the first blank line after it started
            continue
        m = _ROW.match(line.removeprefix("    "))
        if m is None:
            continue
        depth = 0 if "──" not in line else (line.index("──") - 4) // 4 + 1
        rows.append((depth, m.group("name").rsplit(".", 1)[-1]))
    parents: dict[str, str | None] = {}
    stack: list[str] = []
    for depth, name in rows:
        del stack[depth:]
        parents[name] = stack[-1] if stack else None
        stack.append(name)
    return parents


def package_exceptions(package: str) -> dict[str, type[BaseException]]:
    """Every public exception class defined in ``package`` (all its modules imported)."""
    import importlib
    import pkgutil

    root = importlib.import_module(package)
    found: dict[str, type[BaseException]] = {}
    for info in pkgutil.walk_packages(root.__path__, f"{package}."):
        if info.name.endswith("__main__"):
            continue
        module = importlib.import_module(info.name)
        for value in vars(module).values():
            if (
                isinstance(value, type)
                and issubclass(value, BaseException)
                and value.__module__.startswith(f"{package}.")
                and not value.__name__.startswith("_")
            ):
                found[value.__name__] = value
    return found


def check_tree(package: str, outside: set[str]) -> str:
    """The drawn tree is the real one: every public exception class of ``package`` is drawn
    under its real parent, except the ``outside`` ones, which the docstring names apart.
    Returns the drawn root's name."""
    import importlib

    errors = importlib.import_module(f"{package}.errors")
    drawn = drawn_parents(errors)
    real = package_exceptions(package)
    (root,) = [name for name, parent in drawn.items() if parent is None]
    assert set(real) - outside == set(drawn), "drawn tree and defined classes differ"
    for name, parent in drawn.items():
        cls = real[name]
        if parent is None:
            continue
        assert issubclass(cls, real[parent]), f"{name} is drawn under {parent}"
        assert issubclass(cls, real[root])
        # Drawn under its nearest package base, not a grandparent.
        nearest = [b.__name__ for b in cls.__mro__[1:] if b.__name__ in drawn]
        assert nearest[0] == parent, f"{name}: nearest drawn base is {nearest[0]}, drawn under {parent}"
    doc = errors.__doc__ or ""
    for name in outside:
        assert name in real and name in doc, f"{name} is neither defined nor named in the docstring"
        assert not issubclass(real[name], real[root]), f"{name} joined the tree: draw it there"
    return root
