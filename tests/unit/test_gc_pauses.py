"""The collector's pauses: startup objects frozen out of later scans, and every collection timed."""

from __future__ import annotations

import gc

from groundstation.realtime.gc_pauses import GcPauseRecorder, freeze_startup_objects


class Node:
    def __init__(self) -> None:
        self.other = self  # a reference cycle: only the collector frees it


def test_freeze_moves_survivors_out_of_the_scanned_generations():
    keep = [Node() for _ in range(2000)]
    try:
        scanned_before = len(gc.get_objects())
        frozen = freeze_startup_objects()
        assert frozen >= 2000
        assert len(gc.get_objects()) < scanned_before - 2000  # frozen objects are not scanned any more
    finally:
        gc.unfreeze()
        del keep


def test_recorder_times_each_collection_and_drains_once():
    recorder = GcPauseRecorder()
    recorder.install()
    recorder.install()  # idempotent: one callback, one record per collection
    try:
        garbage = [Node() for _ in range(1000)]
        del garbage
        gc.collect(2)
        gc.collect(0)
    finally:
        recorder.uninstall()
        recorder.uninstall()
    assert recorder.collections[2] >= 1 and recorder.collections[0] >= 1
    pauses: list[float] = []
    recorder.drain(pauses.append)
    assert len(pauses) == sum(recorder.collections)
    assert all(p >= 0 for p in pauses) and max(pauses) == recorder.longest_s
    assert abs(sum(pauses) - recorder.total_s) < 1e-9
    again: list[float] = []
    recorder.drain(again.append)
    assert again == []
    gc.collect()  # uninstalled: nothing more is recorded
    recorder.drain(again.append)
    assert again == []
    summary = recorder.summary()
    assert summary["collections_by_generation"] == recorder.collections and summary["longest_s"] == recorder.longest_s
