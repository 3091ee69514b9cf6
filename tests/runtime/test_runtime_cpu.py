"""The bench's CPU accounting: per thread from /proc, main against other threads, per step."""

from __future__ import annotations

import os
import threading
import time

import pytest

from activesense.runtime import cpu

pytestmark = pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="needs /proc")


def _burn(seconds: float) -> None:
    end = time.thread_time() + seconds
    while time.thread_time() < end:
        pass


def test_main_and_other_threads_are_told_apart():
    pid = os.getpid()
    m0, o0, _, s0 = cpu.thread_times(pid)
    _burn(0.15)  # on the main thread
    m1, o1, _, _ = cpu.thread_times(pid)
    # an ended thread's time is lost to a snapshot: the worker is measured while it runs
    worker = threading.Thread(target=_burn, args=(0.3,))
    worker.start()
    time.sleep(0.05)
    _, oa, _, _ = cpu.thread_times(pid)
    worker.join(timeout=5)
    assert m1 - m0 >= 0.14e9  # the main thread's burn, on the main thread
    assert o1 - o0 < 0.05e9  # and not on the others
    assert oa - o0 > 0.0  # the running worker's time counts as other
    assert cpu.thread_times(2**22 + 12345) is None  # no such process


def test_per_step_and_summary_from_two_snapshots():
    first = {"robot/0": (10, 1_000_000, 2_000_000, 0, 5), "robot/1": (11, 0, 0, 0, 0),
             "sim": (12, 0, 0, 0, 0), "gone": (13, 0, 0, 0, 0)}  # fmt: skip
    last = {"robot/0": (10, 5_000_000, 4_000_000, 8_000_000, 45),
            "robot/1": (99, 9e9, 9e9, 0, 0),  # respawned: another pid, left out
            "sim": (12, 2_000_000, 2_000_000, 4_000_000, 20)}  # fmt: skip
    res = cpu.per_step(first, last, steps=4)
    assert set(res) == {"robot/0", "sim"}
    r = res["robot/0"]
    assert r["main_ms"] == 1.0 and r["other_ms"] == 0.5 and r["total_ms"] == 1.5
    assert r["runqueue_ms"] == 2.0 and r["wakeups"] == 10.0
    out = cpu.summarize({"processes": res, "steps": 4, "wall_s": 0.02}, deliveries_per_step=10)
    assert out["kinds"]["robot"]["count"] == 1 and out["total_ms"] == 1.5 + 1.0
    assert out["us_per_delivery"] == pytest.approx(250.0)
    assert out["wall_ms_per_step"] == pytest.approx(5.0)


def test_a_thread_that_ended_between_snapshots_never_makes_cpu_negative():
    """Thread by thread: one that ended in between is left out, a new one counts from zero
    (summed totals went negative when a busy thread ended: the launcher's, at M = 20)."""
    first = {"launcher": (5, 1_000, 9_000_000, 100, 3, {5: (1_000, 100, 1), 6: (1_000_000, 0, 1),
                                                        7: (8_000_000, 0, 1)})}  # fmt: skip
    last = {"launcher": (5, 3_000, 1_500_000, 300, 6, {5: (3_000, 200, 2), 6: (1_400_000, 50, 2),
                                                       8: (100_000, 50, 2)})}  # fmt: skip
    r = cpu.per_step(first, last, steps=1)["launcher"]
    assert r["other_ms"] == (400_000 + 100_000) / 1e6 > 0  # thread 7 ended: left out
    assert r["main_ms"] == 2_000 / 1e6
    assert r["runqueue_ms"] == (100 + 50 + 50) / 1e6 and r["wakeups"] == 1 + 1 + 2


def test_snapshot_of_this_process_has_every_thread():
    import os

    snap = cpu.snapshot({"me": os.getpid()})["me"]
    pid, main, other, wait, slices, per = snap
    assert pid == os.getpid() and pid in per and main == per[pid][0]
    assert other == sum(t[0] for tid, t in per.items() if tid != pid)
