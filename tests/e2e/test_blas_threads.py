"""A real-time process's BLAS product does not wait for a worker thread (groundstation/realtime/blas_threads.py).

A SCHED_FIFO 50 process, numpy imported first as the station does, makes the fleet's runtime-assurance product at
32 blimps ((992, 6) x (6, 246)) while a SCHED_FIFO 40 busy loop holds each core: with OpenBLAS's worker (the
control, `OPENBLAS_NUM_THREADS=2` kept by `single_threaded_blas`) a product waited up to 682 ms for it; limited to
the calling thread, at most ~1 ms. Real processes; needs the kernel to grant SCHED_FIFO.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from firmware_bridge.shared.scheduling import realtime_allowed

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]

# The busy loops are started by the real-time process itself (from the test, a normal process, they would hold both
# cores before it could start anything), and end on their own after HOG_S whatever happens. Under a second: from
# Linux 6.12 on, normal tasks starved by real-time ones for 0.95 s are served 50 ms a second by the kernel's fair
# server, ahead of any real-time task, so a longer hold stalled our product 48-50 ms whenever a normal task was
# runnable on each core (two normal busy loops beside the test: 50.5 ms); that is the kernel, not a BLAS worker.
HOG_S = 0.9
HOG = f"""
import os, time
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(40))
end = time.monotonic() + {HOG_S}
while time.monotonic() < end:
    pass
"""
PRODUCT = """
import json, os, subprocess, sys, time
import numpy as np
from groundstation.realtime.blas_threads import single_threaded_blas
from threadpoolctl import threadpool_info
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
limit = single_threaded_blas()
threads = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
pv, paths, out = np.random.rand(992, 6), np.random.rand(6, 246), np.empty((992, 246))
started = time.monotonic()
hogs = [subprocess.Popen([sys.executable, "-c", sys.argv[1]]) for _ in range(os.cpu_count() or 2)]
try:
    time.sleep(0.2)  # the busy loops start and take the cores
    worst, end = 0.0, started + float(sys.argv[2]) - 0.1  # while they hold them (a product may outlast it)
    while time.monotonic() < end:
        t0 = time.perf_counter()
        np.matmul(pv, paths, out=out)
        worst = max(worst, time.perf_counter() - t0)
        time.sleep(0.002)
finally:
    for h in hogs:
        h.kill()
        h.wait()
print(json.dumps({"limit": limit, "threads": threads, "worst_ms": worst * 1e3}), flush=True)
"""


def worst_product_ms(env: dict[str, str]) -> dict:
    out = subprocess.run([sys.executable, "-c", PRODUCT, HOG, str(HOG_S)], env=env, capture_output=True, text=True, timeout=60,
                         check=True)
    return json.loads(out.stdout)


@pytest.mark.skipif(not realtime_allowed(50), reason="the kernel does not grant SCHED_FIFO here: no inversion to show")
def test_a_real_time_product_does_not_wait_for_a_blas_worker():
    base = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    ours = worst_product_ms(base)
    assert ours["limit"] == 1 and set(ours["threads"]) == {1}, ours
    # Measured 1.0 ms at most with the busy loops (0.6 ms without them); the control's worst was 682 ms.
    assert ours["worst_ms"] < 20, ours
    if (os.cpu_count() or 1) >= 2:  # the control: the worker kept, it waits behind the busy loops
        control = worst_product_ms({**base, "OPENBLAS_NUM_THREADS": "2"})
        assert control["limit"] == 2, control
        assert control["worst_ms"] > 100, control
