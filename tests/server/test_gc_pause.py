"""The start-up heap is frozen while the server runs, and given back at shutdown."""

from __future__ import annotations

import gc

from server.gc_pause import frozen_heap


class _Node:
    def __init__(self) -> None:
        self.me = self  # a cycle: only the cyclic collector can free it


def test_the_heap_is_frozen_for_the_block_and_new_cycles_are_still_collected() -> None:
    before = _Node()
    with frozen_heap():
        assert gc.get_freeze_count() > 0
        # A full collection no longer walks what lived before the block...
        assert not any(o is before for o in gc.get_objects())
        # ...but still frees the cycles made since.
        young = _Node()
        ref = id(young)
        del young
        gc.collect()
        assert not any(id(o) == ref and isinstance(o, _Node) for o in gc.get_objects())
    assert gc.get_freeze_count() == 0
    assert any(o is before for o in gc.get_objects())
