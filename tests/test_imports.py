"""The import rules of ``docs/architecture.md``, checked with ``ast`` over every source file.

* ``mapping/`` imports no ``drivers``, ``server`` or ``sim`` code;
* ``drivers/`` imports no ``mapping``, ``server`` or ``sim`` code;
* ``server/control/`` (everything that can move the robot) imports nothing from
  ``server/http/`` or ``server/sinks/``;
* no module outside ``server/control/`` (and ``drivers/plc/`` itself) calls the PLC
  driver's command methods: every actuator goes through the safety supervisor. Emulators
  and simulator models may *define* methods of those names; tests may call them.

Every import counts: top level, inside functions, under ``TYPE_CHECKING``, and
``importlib.import_module("...")`` with a literal name. The checker itself is tested on
synthetic snippets below, so a rule that stopped biting would show.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.util import REPO_ROOT

PACKAGES = ("server", "drivers", "mapping", "sim")

#: The PLC driver's command methods (``drivers/plc/driver.py``: ``PlcDriver``).
PLC_COMMANDS = frozenset(
    {"set_tracks", "set_arms", "set_camera", "set_enabled", "set_estop", "set_heartbeat"}
)

#: (importing folder, forbidden package prefixes).
IMPORT_RULES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("mapping/", ("drivers", "server", "sim")),
    ("drivers/", ("mapping", "server", "sim")),
    ("server/control/", ("server.http", "server.sinks")),
    # The video follows the selected camera; it never reaches the control path or the PLC.
    ("server/video/", ("server.control", "server.http", "server.sinks", "drivers.plc")),
)

#: Where PLC command calls are allowed (besides tests).
PLC_CALLERS = ("server/control/", "drivers/plc/")

#: Calls outside ``PLC_CALLERS`` that are allowed, with the reason. Benchmarks drive a
#: ``PlcDriver`` against the ``PlcEmulator`` they start themselves, never a real bus.
PLC_CALL_EXCEPTIONS: dict[str, str] = {
    "server/bench/bus.py": "drives a PlcDriver against its own PlcEmulator to time polling",
    "server/bench/sim_readers.py": "drives the EmbeddedSim's PLC emulator that the sim section starts",
}

#: Known violations owned by another change, allowed until it lands (then delete the entry).
KNOWN_IMPORT_VIOLATIONS: dict[tuple[str, str], str] = {}


@dataclass(frozen=True)
class Finding:
    path: str
    line: int
    what: str  # a module name for imports, a method name for PLC calls


def imported_modules(tree: ast.AST) -> Iterator[tuple[int, str]]:
    """(line, absolute module name) of every import in ``tree``; ``from a import b`` gives
    both ``a`` and ``a.b`` (``b`` may be a submodule)."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.lineno, node.module
            for alias in node.names:
                yield node.lineno, f"{node.module}.{alias.name}"
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute | ast.Name)
            and (node.func.attr if isinstance(node.func, ast.Attribute) else node.func.id) == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            yield node.lineno, node.args[0].value


def plc_command_calls(tree: ast.AST) -> Iterator[tuple[int, str]]:
    """(line, method) of every call ``<anything>.set_tracks(...)`` etc. in ``tree``."""
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr in PLC_COMMANDS
        ):
            yield node.lineno, node.func.attr


def _matches(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def import_violations(path: str, source: str) -> list[Finding]:
    """Imports in ``source`` (file ``path``, repository-relative) that break a rule."""
    tree = ast.parse(source, path)
    found: list[Finding] = []
    for folder, forbidden in IMPORT_RULES:
        if not path.startswith(folder):
            continue
        for line, module in imported_modules(tree):
            if any(_matches(module, prefix) for prefix in forbidden):
                found.append(Finding(path, line, module))
    return found


def plc_call_violations(path: str, source: str) -> list[Finding]:
    """PLC command calls in ``source`` made outside the allowed folders."""
    if path.startswith(PLC_CALLERS) or path.startswith("tests/") or path in PLC_CALL_EXCEPTIONS:
        return []
    return [Finding(path, line, method) for line, method in plc_command_calls(ast.parse(source, path))]


def source_files() -> list[Path]:
    files = [f for pkg in PACKAGES for f in sorted((REPO_ROOT / pkg).rglob("*.py"))]
    assert len(files) > 100  # the tree really was found
    return files


def _all(check: object) -> list[Finding]:
    out: list[Finding] = []
    for f in source_files():
        out += check(f.relative_to(REPO_ROOT).as_posix(), f.read_text())  # type: ignore[operator]
    return out


# ---------------------------------------------------------------- the real tree


def test_the_import_rules_hold() -> None:
    found = [f for f in _all(import_violations) if (f.path, f.what) not in KNOWN_IMPORT_VIOLATIONS]
    # ``from a import b`` reports ``a`` and ``a.b``: one line per import is enough to read.
    lines = sorted({f"{f.path}:{f.line} imports {f.what}" for f in found})
    assert lines == []


def test_only_the_control_package_commands_the_plc() -> None:
    lines = [f"{f.path}:{f.line} calls {f.what}" for f in _all(plc_call_violations)]
    assert lines == []


def test_the_exceptions_still_exist() -> None:
    """An exception for a file that no longer needs it (or is gone) must be deleted."""
    for path in PLC_CALL_EXCEPTIONS:
        calls = list(plc_command_calls(ast.parse((REPO_ROOT / path).read_text())))
        assert calls, f"{path} no longer calls PLC commands: delete its exception"


# ---------------------------------------------------------------- the checker bites


@pytest.mark.parametrize(
    ("path", "source", "module"),
    [
        ("mapping/x.py", "import drivers.plc.driver\n", "drivers.plc.driver"),
        ("mapping/scanmatch/y.py", "from server.stream import protocol\n", "server.stream"),
        ("mapping/x.py", "def f():\n    from sim import world\n", "sim"),
        (
            "mapping/x.py",
            "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import sim.world\n",
            "sim.world",
        ),
        ("drivers/laser/z.py", "from mapping.types import Pose2D\n", "mapping.types"),
        ("drivers/z.py", "import importlib\nimportlib.import_module('server.app')\n", "server.app"),
        ("server/control/c.py", "from server.sinks.recorder import Recorder\n", "server.sinks.recorder"),
        ("server/control/c.py", "from server import http\n", "server.http"),
    ],
)
def test_a_forbidden_import_is_found(path: str, source: str, module: str) -> None:
    assert module in {f.what for f in import_violations(path, source)}


@pytest.mark.parametrize(
    ("path", "source"),
    [
        ("mapping/x.py", "import numpy\nfrom mapping.types import Pose2D\n"),
        ("mapping/x.py", "import servers_of_others\n"),  # a prefix of a name is not the package
        ("drivers/x.py", "from drivers.errors import DriverError\n"),
        (
            "server/control/c.py",
            "from server.stream import protocol\nfrom server.errors import RecorderError\n",
        ),
        ("server/http/api.py", "from server.sinks import recorder\n"),  # the rule is control's only
        ("sim/x.py", "from drivers.plc.emulator import PlcEmulator\nfrom mapping.types import Pose2D\n"),
    ],
)
def test_an_allowed_import_is_not_reported(path: str, source: str) -> None:
    assert import_violations(path, source) == []


def test_a_plc_command_outside_control_is_found() -> None:
    source = "def go(plc):\n    plc.set_enabled(True)\n    plc.set_tracks(0.5, 0.5)\n"
    assert [(f.line, f.what) for f in plc_call_violations("server/http/api.py", source)] == [
        (2, "set_enabled"),
        (3, "set_tracks"),
    ]
    assert plc_call_violations("sim/robot.py", "self.plc.set_camera(2)\n")[0].what == "set_camera"


def test_defining_plc_commands_or_calling_them_from_control_is_allowed() -> None:
    model = "class Model:\n    def set_tracks(self, left_mps, right_mps):\n        self.left = left_mps\n"
    assert plc_call_violations("sim/plc_model.py", model) == []
    assert plc_call_violations("server/control/runtime.py", "self.plc.set_tracks(0.0, 0.0)\n") == []
    assert plc_call_violations("drivers/plc/cli.py", "driver.set_heartbeat(False)\n") == []
    assert plc_call_violations("tests/server/x.py", "plc.set_tracks(1, 1)\n") == []
