"""frozen_heap: what exists on entry is frozen, cycles made in flight are still
collected, and everything is handed back on exit (a test process runs many missions)."""

import gc
import weakref

from companion.runtime.heap import frozen_heap


class _Node:
    def __init__(self) -> None:
        self.other: _Node | None = None


def test_freezes_on_entry_and_unfreezes_on_exit():
    with frozen_heap() as frozen:
        assert frozen > 0 and gc.get_freeze_count() > 0
    assert gc.get_freeze_count() == 0


def test_cycles_made_while_frozen_are_still_collected():
    with frozen_heap():
        a, b = _Node(), _Node()
        a.other, b.other = b, a
        ref = weakref.ref(a)
        del a, b
        gc.collect()
        assert ref() is None


def test_unfreezes_when_the_flight_raises():
    try:
        with frozen_heap():
            raise RuntimeError("mission aborted")
    except RuntimeError:
        pass
    assert gc.get_freeze_count() == 0
