"""Real-time scheduling by default where the kernel allows it, a clear word on how to grant it where it does not."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from firmware_bridge.shared import scheduling
from firmware_bridge.shared.scheduling import SchedulingError, apply_scheduling

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="needs sched_setscheduler (Linux)")


@pytest.fixture
def restore_policy():
    before = os.sched_getscheduler(0), os.sched_getparam(0), os.sched_getaffinity(0)
    yield
    os.sched_setscheduler(0, before[0], before[1])
    os.sched_setaffinity(0, before[2])


def refuse(*_args):
    raise PermissionError(1, "Operation not permitted")


def test_off_leaves_the_policy_alone(restore_policy):
    before = os.sched_getscheduler(0)
    result = apply_scheduling("off", 50)
    assert not result.realtime and os.sched_getscheduler(0) == before and "realtime: off" in result.message


def test_refused_auto_keeps_the_normal_scheduler_and_says_how_to_grant_it(restore_policy, monkeypatch):
    monkeypatch.setattr(scheduling.os, "sched_setscheduler", refuse)
    result = apply_scheduling("auto", 50, who="the bridge")
    assert not result.realtime
    assert result.message.startswith("the bridge: SCHED_FIFO priority 50 refused")
    for how in ("setcap cap_sys_nice+ep", "limits.conf", "LimitRTPRIO"):
        assert how in result.message


def test_refused_require_is_an_error(restore_policy, monkeypatch):
    monkeypatch.setattr(scheduling.os, "sched_setscheduler", refuse)
    with pytest.raises(SchedulingError, match="refused"):
        apply_scheduling("require", 50)


def test_auto_takes_sched_fifo_when_allowed(restore_policy):
    if not scheduling.realtime_allowed(10):
        pytest.skip("this user may not use SCHED_FIFO (the refusal path is tested above)")
    result = apply_scheduling("auto", 10)
    assert result.realtime
    assert os.sched_getscheduler(0) == os.SCHED_FIFO and os.sched_getparam(0).sched_priority == 10
    # Threads started afterwards inherit it (Zenoh's carry the commands); a child process inherits it too, and one
    # that must not keep time drops it with normal_scheduling().
    seen = []
    thread = threading.Thread(target=lambda: seen.append(os.sched_getscheduler(0)))
    thread.start()
    thread.join()
    assert seen == [os.SCHED_FIFO]
    code = ("import os; from firmware_bridge.shared.scheduling import normal_scheduling; a = os.sched_getscheduler(0); "
            "normal_scheduling(); print(a, os.sched_getscheduler(0))")
    child = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert child.stdout.split() == [str(os.SCHED_FIFO), str(os.SCHED_OTHER)]


def test_cpu_affinity_pins_the_process(restore_policy):
    cpus = sorted(os.sched_getaffinity(0))
    result = apply_scheduling("off", 50, [cpus[0]])
    assert result.cpus == (cpus[0],) and os.sched_getaffinity(0) == {cpus[0]}
