"""Every numba kernel releases the GIL (``nogil=True``).

The scan matcher runs on the pose worker thread and the supervisor on the control thread
(``server/control/control_loop.py``); a kernel that keeps the GIL for its whole run stalls
both of them and the event loop for as long (tens of ms per scan for the matcher, measured
in the ``control`` bench's terms: a 50 Hz ticker went from p99 37-61 ms to 11-12 ms late when
the matcher's kernels released it).
"""

from __future__ import annotations

import importlib
import pkgutil

import pytest
from numba.core.registry import CPUDispatcher

PACKAGES = ("mapping", "sim", "drivers")


def _kernels() -> list[tuple[str, CPUDispatcher]]:
    found: list[tuple[str, CPUDispatcher]] = []
    for package in PACKAGES:
        root = importlib.import_module(package)
        for info in pkgutil.walk_packages(root.__path__, f"{package}."):
            try:
                module = importlib.import_module(info.name)
            except ImportError:  # an optional dependency is missing: nothing of it runs
                continue
            for name, value in vars(module).items():
                if isinstance(value, CPUDispatcher) and value.__module__ == module.__name__:
                    found.append((f"{info.name}.{name}", value))
    return found


def test_the_kernels_are_found() -> None:
    names = {name for name, _ in _kernels()}
    assert "mapping.scanmatch.correlative.search_window" in names
    assert "mapping.grid_kernel.integrate_scan" in names or any(
        n.startswith("mapping.grid_kernel.") for n in names
    )


@pytest.mark.parametrize(("name", "kernel"), _kernels(), ids=lambda v: v if isinstance(v, str) else "")
def test_every_kernel_releases_the_gil(name: str, kernel: CPUDispatcher) -> None:
    assert kernel.targetoptions.get("nogil") is True, f"{name} keeps the GIL: add nogil=True"
