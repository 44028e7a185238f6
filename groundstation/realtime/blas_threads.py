"""BLAS on the calling thread only, in the processes that keep time (the station, the lab emulator, the bridge hub).

numpy's OpenBLAS splits a product whose m n k exceeds ~262 thousand between the calling thread and a worker thread
it starts when numpy is imported. The station imports numpy before it takes SCHED_FIFO, so that worker runs under
the normal scheduler, and the tick's thread waits for it while the other core runs real-time work (the emulator,
the bridges): a priority inversion. The fleet's runtime-assurance check makes such a product at 16 blimps and more
((pairs, 6) x (6, 3 samples): 240 x 6 x 246 at 16, 992 x 6 x 246 at 32). Measured with a FIFO 50 process and a
FIFO 40 busy loop on each of the two cores: that product's p99 682 ms with the worker, 0.13 ms without it (0.04 ms
with, 0.08 ms without, on a quiet machine); a 32-blimp flight's first armed ticks took 142-295 ms and every blimp
aborted (docs/results.md 9f). A worker started after the switch would inherit SCHED_FIFO instead and spin on the
other core after each product, which is no better. So these processes limit BLAS to one thread, and set the
variables the BLAS libraries read at load for the processes they start.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def blas_limit(environ: Mapping[str, str] = os.environ) -> int:
    """The BLAS threads `single_threaded_blas` allows under `environ`: 1, or the user's OPENBLAS_NUM_THREADS."""
    try:
        return max(1, int(environ.get("OPENBLAS_NUM_THREADS", "1")))
    except ValueError:
        return 1


def single_threaded_blas() -> int:
    """Limit the loaded BLAS libraries to one thread (threadpoolctl) and set THREAD_VARIABLES for the libraries and
    processes started later. A value the user set already is kept (`OPENBLAS_NUM_THREADS=2` gives back the worker:
    how the inversion above is measured). Returns the limit applied."""
    for name in THREAD_VARIABLES:
        os.environ.setdefault(name, "1")
    limit = blas_limit()
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=limit, user_api="blas")
    return limit


def loaded_blas() -> list[tuple[str, str, int]]:
    """(library, version, threads) of each BLAS this process has loaded (threadpoolctl's view)."""
    from threadpoolctl import threadpool_info

    return [(str(i.get("internal_api", "blas")), str(i.get("version") or "?"), int(i.get("num_threads", 1)))
            for i in threadpool_info() if i.get("user_api") == "blas"]
