"""tools/bench_controller.py's machine speed: the figure tools/bench_fleet.py prints before every flight."""

from __future__ import annotations

from tools import bench_controller


def test_the_machine_speed_is_the_median_inactive_controller_tick_of_its_recording():
    from groundstation.config import load_config
    from groundstation.control import make_controller
    from groundstation.control.hocbf import CbfStatus

    speed = bench_controller.machine_speed_us(0.05)
    assert bench_controller._SPEED_FLIGHT, "the calibration flight is recorded once and kept"
    assert 1.0 < speed < 10_000.0, speed  # a controller tick: microseconds, never NaN (NaN: no inactive tick timed)
    # the recording has ticks the barrier lets be, and ones it does not (the figure picks the former)
    controller = make_controller("fbl-cbf", load_config(), 100.0)
    statuses = {controller.step(k / 100.0, x, ref).cbf.status for k, (x, ref) in enumerate(bench_controller._SPEED_FLIGHT)}
    assert CbfStatus.INACTIVE in statuses and len(statuses) > 1, statuses
