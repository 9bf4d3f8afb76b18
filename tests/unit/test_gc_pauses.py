"""The collector's pauses in a flight are measured (app/drivers/gc_pauses.py)."""

from __future__ import annotations

import gc

from app.drivers.gc_pauses import GcPauses


def test_every_collection_is_counted_with_its_pause():
    with GcPauses() as pauses:
        gc.collect(0)
        gc.collect(2)
    gc.collect(2)  # after stop: not counted
    d = pauses.as_dict()
    assert d["collections"][0] >= 1 and d["collections"][2] == 1
    assert d["longest_ms"] == max(d["max_ms"]) >= 0.0 and d["total_ms"] >= d["longest_ms"] - 0.1
