"""Keep the cyclic garbage collector's pauses short while the server runs.

The server's heap after start-up (FastAPI, numba's and llvmlite's compiler objects, the
modules) holds about 200 000 objects that live as long as the process. A full (generation
2) collection walks all of them with the GIL held, so every thread stops: measured in the
``server`` bench (20 viewers, 2 shared cores at load 20), 190-340 ms, which was the p99 of
scan integrated -> delta received. :func:`frozen_heap` collects once at start-up and moves
what survives into the permanent generation (``gc.freeze``), so later collections walk only
objects made since; at shutdown it gives them back (``gc.unfreeze``), so a process that
starts several servers (the tests) can still collect their cycles.
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def frozen_heap() -> Iterator[None]:
    """Collect, freeze the surviving heap for the block, unfreeze after it."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
