"""One OSQP problem, set up once and then updated and solved every tick at the cost of the solver alone.

osqp's Python `update()` and `solve()` wrap the extension's calls with work a control tick does not need: every
update copies the new data into a cache kept for OSQP's derivatives (`A.data[idx] = Ax` on a scipy matrix) and looks
its infinity up through importlib, and every solve builds a namespace of all 20-odd info fields by reflection. That
was ~25 us of a ~25 us solve on the line x8 (tools/bench_controller.py, docs/timing.md). `OsqpProblem` is set up
through the public API, then calls the extension object's own `update_data_vec`, `update_data_mat` and `solve` and
reads the two info fields and the solution it needs. It is the same solver doing the same arithmetic: the results
are tested equal to the public API's (tests/unit/test_qp_solver.py). An osqp without that object (another major
version) falls back to the public calls.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp


class OsqpProblem:
    """min 1/2 z'Pz + q'z s.t. l <= Az <= u: `update` the vectors q, l and some entries of A, then `solve`."""

    def __init__(self, P: sp.csc_matrix, q: np.ndarray, A: sp.csc_matrix, lower: np.ndarray, upper: np.ndarray,
                 **settings: Any) -> None:
        self.solver = osqp.OSQP()
        self.solver.setup(P=P, q=q, A=A, l=lower, u=upper, **settings)
        ext = getattr(self.solver, "_solver", None)
        needed = ("update_data_vec", "update_data_mat", "solve", "info", "solution")
        self._ext = ext if ext is not None and all(hasattr(ext, name) for name in needed) else None

    @property
    def direct(self) -> bool:
        """Whether the extension's calls are used (False: the public API)."""
        return self._ext is not None

    def update(self, q: np.ndarray, lower: np.ndarray, a_x: np.ndarray, a_idx: np.ndarray) -> None:
        """New q and lower bounds l (u unchanged) and A's entries `a_idx` (positions in its CSC data) set to `a_x`.
        `lower` must lie within OSQP's infinity (the public update clips it; callers here build it so)."""
        ext = self._ext
        if ext is None:
            self.solver.update(q=q, l=lower, Ax=a_x, Ax_idx=a_idx)
            return
        ext.update_data_vec(q=q, l=lower, u=None)
        ext.update_data_mat(P_x=None, P_i=None, A_x=a_x, A_i=a_idx)

    def warm_start(self, x: np.ndarray, y: np.ndarray) -> None:
        """Start the next solve from the primal x and the dual y (an answer found without OSQP: the one it would
        have warm-started from)."""
        if self._ext is None:
            self.solver.warm_start(x=x, y=y)
        else:
            self._ext.warm_start(x, y)

    def solve(self) -> tuple[str, int, np.ndarray]:
        """(status, iterations, a copy of the primal solution)."""
        ext = self._ext
        if ext is None:
            res = self.solver.solve(raise_error=False)
            return res.info.status, int(res.info.iter), np.array(res.x, dtype=float)
        ext.solve()
        info = ext.info
        return info.status, int(info.iter), np.array(ext.solution.x, dtype=float)
