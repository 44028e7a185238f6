"""High-order control barrier functions on roll and pitch (and optionally yaw error), solved as a QP with OSQP.

For an angle-like output y with y_ddot = c(x) + d(x) u (rows of the model's output dynamics, so the drift and
input terms are exact for roll, pitch and yaw: the paper's code got the roll and yaw drifts wrong), a barrier
h = g(y) gives
    h_dot   = g'(y) y_dot
    Psi     = h_dot + gamma h                                (the paper's Psi_i = L_f h_i + gamma_i h_i)
    Psi_dot = g''(y) y_dot^2 + g'(y) (c + d u) + gamma h_dot = L_f Psi + L_g Psi u
and the HOCBF constraint L_f Psi + L_g Psi mu >= -gamma Psi. With the quadratic barrier g = (lim^2 - y^2)/2 (as
flown) g' = -y, g'' = -1; with the paper's quartic alternative g = (lim^4 - y^4)/4, g' = -y^3, g'' = -3 y^2.

The QP  min (mu - u_fbl)' W (mu - u_fbl)  s.t. the HOCBF rows and the fans' thrust envelope  is set up once in
OSQP and updated every tick (warm start, tight tolerances, status checked). W = diag(`qp.input_weights`) prices the
yaw torque against the forces: with the paper's W = I a roll or pitch correction is bought largely with yaw
torque, since torques are numbers two orders of magnitude smaller than forces. OSQP solves it in the scaled input
z = W^(1/2) mu, where the objective is a plain distance and the rows can be normalised. What happens when it
cannot be solved:
1. the nominal command already satisfies every row: it is the answer (exactly), status "inactive";
2. otherwise the QP is a Euclidean projection: first onto the previous answer's active rows held as equalities (a
   flight's active set rarely changes between ticks), taken when its multipliers are >= 0 and it meets every row;
   else one non-negative least-squares problem answers it exactly (Lawson and Hanson's least-distance
   programming, groundstation.control.least_distance): its answer, checked
   against the KKT conditions, is the QP's unique answer, and OSQP is not called (status "solved", 0 iterations);
   the same NNLS proves the QP infeasible when it is (a Farkas certificate: case 3); what it cannot settle (a QP
   at the edge of feasibility) OSQP solves: status "solved" (docs/timing.md, "The active QP, exactly");
3. the hard QP is primal infeasible (the barrier asks for more than the fans can give, or L_g Psi = 0 with a
   negative margin), proven by a Farkas certificate (OSQP not asked) or reported by OSQP: a relaxed QP with a
   slack per HOCBF row (weight `qp.slack_weight`) and the envelope kept hard is solved instead, as a projection in
   (z, sqrt(w) s) by the same least-distance NNLS, else by OSQP; status "infeasible_relaxed", counted (also OSQP's
   answer at the iteration cap, when that is in the envelope and better than the fallback of 4 on the relaxed
   objective);
4. any other solver outcome (iteration cap, numerical trouble) or a non-finite answer: the nominal command scaled
   into the envelope along its own direction; status "solver_failed", counted.
The loop never exits because of the QP.

The room adds `room_rows` rows (groundstation.control.room: its walls, floor and ceiling), after roll, pitch (and
yaw), and a fleet `separation_rows` more (groundstation.control.separation) after those: always that many in the QP,
so its sparsity never changes; a tick with fewer neighbours fills the rest with zero rows and no lower bound. Their
slack in the relaxed QP weighs `room_slack_weight` and `separation_slack_weight` instead of `qp.slack_weight`, so
when the attitude, room and separation rows cannot all hold it is the attitude limits that give way.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import scipy.sparse as sp

from groundstation.config import CbfSettings
from groundstation.control import least_distance
from groundstation.control.base import CbfReport
from groundstation.control.qp_solver import OsqpProblem
from groundstation.records import CbfStatus
from groundstation.rotations import wrap_pi
from groundstation.trajectory import Reference

_INF = 1e30  # OSQP's infinity
_MIN_ROW_NORM = 1e-6  # |L_g Psi| below this: the barrier cannot be steered by the input at this state


Value = TypeVar("Value", float, np.ndarray)


def angle_barrier(y: Value, yd: Value, c: Value, lim: Value, gamma: Value, quartic: bool
                  ) -> tuple[Value, Value, Value, Value]:
    """(g'(y), rhs, h, Psi) of an angle's HOCBF row (the module docstring): the row is g'(y) d . mu >= rhs. Plain
    floats for one blimp, or arrays over a fleet's blimps (groundstation.control.fleet_batch), the same arithmetic."""
    if quartic:
        h = 0.25 * (lim**4 - y**4)
        g1 = -(y**3)
        curvature = -3.0 * y * y * yd * yd  # g''(y) y_dot^2
    else:
        h = 0.5 * (lim * lim - y * y)
        g1 = -y
        curvature = -(yd * yd)
    h_dot = g1 * yd
    psi = h_dot + gamma * h
    lf_psi = curvature + g1 * c + gamma * h_dot
    return g1, -gamma * psi - lf_psi, h, psi


@dataclass(frozen=True)
class BarrierRow:
    """One HOCBF constraint at one state: lg . mu >= rhs."""

    name: str
    lg: np.ndarray
    rhs: float
    h: float
    psi: float


@dataclass(frozen=True)
class Envelope:
    """Linear inequality rows A w <= b on the wrench w = (fx, fy, fz, tau_z) that the fans can produce."""

    A: np.ndarray
    b: np.ndarray

    def scale_into(self, w: np.ndarray) -> np.ndarray:
        """The largest alpha in [0, 1] with A (alpha w) <= b, applied to w (keeps the direction; b >= 0)."""
        aw = self.A @ w
        alpha = 1.0
        for num, den in zip(self.b, aw):
            if den > num and den > 0:
                alpha = min(alpha, num / den)
        return w * max(alpha, 0.0)

    def contains(self, w: np.ndarray, tol: float = 0.0) -> bool:
        return bool((self.A @ w <= self.b + tol).all())


class HocbfFilter:
    """The safety filter of section IV."""

    def __init__(self, settings: CbfSettings, envelope: Envelope | None = None, separation_rows: int = 0,
                 separation_slack_weight: float = 1e5, room_rows: int = 0, room_slack_weight: float = 1e5) -> None:
        self.settings = settings
        self.room_rows = int(room_rows)
        self.room_slack_weight = float(room_slack_weight)
        self.separation_rows = int(separation_rows)
        self.separation_slack_weight = float(separation_slack_weight)
        self.quartic = settings.barrier == "quartic"
        self.exact = settings.qp.least_distance  # the exact answers before OSQP (least_distance)
        self.gamma = {"cbf_phi": settings.gamma_phi, "cbf_theta": settings.gamma_theta, "cbf_yaw": settings.yaw.gamma}
        self.limits = {
            "cbf_phi": math.radians(settings.phi_limit_deg),
            "cbf_theta": math.radians(settings.theta_limit_deg),
            "cbf_yaw": math.radians(settings.yaw.limit_deg),
        }
        self.names = ["cbf_phi", "cbf_theta"] + (["cbf_yaw"] if settings.yaw.enabled else [])
        if envelope is not None and settings.actuator_limits:
            # Rows normalised to unit length: every row of the QP is then a half-space in input units (N), which
            # keeps OSQP well conditioned without its own rescaling.
            a_env = np.asarray(envelope.A, float)
            norms = np.linalg.norm(a_env, axis=1)
            b_env = np.asarray(envelope.b, float) * settings.qp.actuator_margin
            self.envelope: Envelope | None = Envelope(a_env / norms[:, None], b_env / norms)
        else:
            self.envelope = None
        self.weights = np.asarray(settings.qp.input_weights, dtype=float)
        self._scale = 1.0 / np.sqrt(self.weights)  # mu = scale * z
        self._qp_envelope: Envelope | None = None  # the envelope in z, rows normalised again
        if self.envelope is not None:
            a_z = self.envelope.A * self._scale
            n_z = np.linalg.norm(a_z, axis=1)
            self._qp_envelope = Envelope(a_z / n_z[:, None], self.envelope.b / n_z)
        self.counters = dict.fromkeys((CbfStatus.SOLVED, CbfStatus.INACTIVE, CbfStatus.INFEASIBLE_RELAXED,
                                       CbfStatus.SOLVER_FAILED), 0)
        self._reach = self._envelope_reach()
        self._setup_solvers()

    # ------------------------------------------------------------------------------------------- setup
    def _envelope_reach(self) -> float:
        """Radius of a ball around 0 containing the QP's (scaled) envelope (from its bounding box, by LPs)."""
        env = self._qp_envelope
        if env is None:
            return math.inf
        from scipy.optimize import linprog

        corner = []
        for j in range(4):
            extent = 0.0
            for sign in (1.0, -1.0):
                c = np.zeros(4)
                c[j] = -sign
                res = linprog(c, A_ub=env.A, b_ub=env.b, bounds=[(None, None)] * 4, method="highs")
                if res.status != 0 or res.x is None:  # (status 0, solved, always comes with x)
                    return math.inf
                extent = max(extent, abs(res.x[j]))
            corner.append(extent)
        return float(np.linalg.norm(corner))

    def _setup_solvers(self) -> None:
        n_att = len(self.names)
        n_cbf = n_att + self.room_rows + self.separation_rows
        env = self._qp_envelope
        n_env = 0 if env is None else len(env.b)
        qp = self.settings.qp
        common = {"verbose": False, "eps_abs": qp.eps_abs, "eps_rel": qp.eps_rel, "max_iter": qp.max_iter,
                  "polishing": qp.polish, "warm_starting": True, "eps_prim_inf": 1e-9, "eps_dual_inf": 1e-9,
                  "scaling": 0}  # rows are normalised already; OSQP's own equilibration only slowed convergence here
        # Hard QP: rows [cbf (dense pattern, updated each tick); envelope (constant)].
        a_cbf = np.ones((n_cbf, 4))  # placeholder values fix a dense sparsity pattern
        rows = [a_cbf] + ([env.A] if env is not None else [])
        a_hard = sp.csc_matrix(np.vstack(rows))
        l_hard = np.concatenate([np.zeros(n_cbf), -_INF * np.ones(n_env)])
        u_hard = np.concatenate([_INF * np.ones(n_cbf), env.b if env is not None and n_env else np.zeros(0)])
        self._hard = OsqpProblem(sp.csc_matrix(2.0 * np.eye(4)), np.zeros(4), a_hard, l_hard, u_hard, **common)
        self._twin_hard = OsqpProblem(sp.csc_matrix(2.0 * np.eye(4)), np.zeros(4), a_hard, l_hard, u_hard, **common)
        self._hard_cbf_idx = self._entry_indices(a_hard, n_cbf, 4)
        self._l_hard = l_hard  # the envelope's part stays -inf; the cbf part is written every tick
        self._u_hard = u_hard
        # Relaxed QP: variables (z, s), s >= 0 one per cbf row; objective ||z - z_nominal||^2 + w ||s||^2.
        w = qp.slack_weight
        p_soft = sp.csc_matrix(np.diag([2.0] * 4 + [2.0 * w] * n_att + [2.0 * self.room_slack_weight] * self.room_rows
                                       + [2.0 * self.separation_slack_weight] * self.separation_rows))
        a_cbf_soft = np.hstack([np.ones((n_cbf, 4)), np.eye(n_cbf)])
        a_slack = np.hstack([np.zeros((n_cbf, 4)), np.eye(n_cbf)])
        blocks = [a_cbf_soft, a_slack] + ([np.hstack([env.A, np.zeros((n_env, n_cbf))])] if env is not None and n_env else [])
        a_soft = sp.csc_matrix(np.vstack(blocks))
        l_soft = np.concatenate([np.zeros(n_cbf), np.zeros(n_cbf), -_INF * np.ones(n_env)])
        u_soft = np.concatenate([_INF * np.ones(2 * n_cbf), env.b if env is not None and n_env else np.zeros(0)])
        self._soft = OsqpProblem(p_soft, np.zeros(4 + n_cbf), a_soft, l_soft, u_soft, **common)
        self._twin_soft = OsqpProblem(p_soft, np.zeros(4 + n_cbf), a_soft, l_soft, u_soft, **common)
        self._soft_cbf_idx = self._entry_indices(a_soft, n_cbf, 4)
        self._l_soft = l_soft  # slack and envelope parts constant; the cbf part is written on a relaxed tick
        self._q_soft = np.zeros(4 + n_cbf)
        self._n_rows = n_cbf
        self._slack_weights = np.array([w] * n_att + [self.room_slack_weight] * self.room_rows
                                       + [self.separation_slack_weight] * self.separation_rows)
        # Buffers of the padded rows: a tick with fewer separation rows than the QP has leaves zero rows, -inf bounds.
        self._lg_padded = np.zeros((n_cbf, 4))
        self._rhs_padded = np.full(n_cbf, -_INF)
        self._soft_iterations = 0  # of the newest relaxed QP
        # The exact answers (least_distance): every constraint as C z >= d (cbf rows on top, written each tick; the
        # envelope's rows negated, constant), and which rows are bounded this tick.
        self._c = np.zeros((n_cbf + n_env, 4))
        self._d = np.full(n_cbf + n_env, -_INF)
        self._d_scale = np.abs(self._d) + 1.0
        if env is not None and n_env:
            self._c[n_cbf:] = -env.A
            self._d[n_cbf:] = -env.b
        self._bounded = np.flatnonzero(self._d > -_INF / 2)
        self._last_tight = np.zeros(0, dtype=np.int64)  # the previous hard answer's active rows (_project tries them)
        # The newest exact answer (primal, its multipliers, their rows), OSQP's next start (hard QP, relaxed QP): the
        # dual OSQP starts from is built only when OSQP is next called (`_osqp_dual`), not on every tick answered.
        self._warm_from: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._soft_warm_from: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.exact_solves = 0  # hard QPs answered by least_distance (of counters[SOLVED])
        self.certified_infeasible = 0  # hard QPs proven infeasible without OSQP (a Farkas certificate)
        self.exact_relaxed = 0  # relaxed QPs answered by least_distance (of counters[INFEASIBLE_RELAXED])

    @staticmethod
    def _entry_indices(a: sp.csc_matrix, n_rows: int, n_cols: int) -> np.ndarray:
        """Positions in the CSC data array of the entries (i, j), i < n_rows, j < n_cols, in row-major order."""
        index = np.empty((n_rows, n_cols), dtype=np.int64)
        for j in range(n_cols):
            start, end = a.indptr[j], a.indptr[j + 1]
            for k in range(start, end):
                i = a.indices[k]
                if i < n_rows:
                    index[i, j] = k
        return index.ravel()

    # ------------------------------------------------------------------------------------------- rows
    def rows(self, x: np.ndarray, a: np.ndarray, b: np.ndarray, euler_rates: np.ndarray, reference: Reference) -> list[BarrierRow]:
        """The HOCBF rows at state x, from eta_ddot = a + b u (model.output_dynamics) and Theta_dot."""
        out = []
        for name in self.names:
            if name == "cbf_phi":
                y, yd, c, d = x[9], euler_rates[0], a[3], b[3]
            elif name == "cbf_theta":
                y, yd, c, d = x[10], euler_rates[1], a[4], b[4]
            else:  # yaw error against the reference
                y = wrap_pi(float(x[11] - reference.y[3]))
                yd = euler_rates[2] - reference.y_dot[3]
                c, d = a[5] - reference.y_ddot[3], b[5]
            g1, rhs, h, psi = angle_barrier(y, yd, c, self.limits[name], self.gamma[name], self.quartic)
            out.append(BarrierRow(name, g1 * d, float(rhs), float(h), float(psi)))
        return out

    def set_gamma(self, gamma: float) -> None:
        """Use one gamma for roll and pitch (a trajectory's as-flown override)."""
        self.gamma["cbf_phi"] = self.gamma["cbf_theta"] = float(gamma)

    # ------------------------------------------------------------------------------------------- solve
    def filter(self, u_nominal: np.ndarray, rows: list[BarrierRow]) -> tuple[np.ndarray, CbfReport]:
        """u* = argmin (mu - u_nominal)' W (mu - u_nominal) subject to the rows and the envelope (fallbacks above).

        `rows`: the attitude rows of `rows()` (in that order), the `room_rows` room rows, then at most
        `separation_rows` separation rows. (Array methods `.all()`, `.any()` here, not `np.all`: numpy's Python
        wrapper costs ~1 us a call, a tenth of this whole path when the barrier is inactive.)
        """
        t0 = time.perf_counter()
        lg = np.array([r.lg for r in rows])
        rhs = np.array([r.rhs for r in rows])
        barrier = {r.name: r.h for r in rows}
        psi = {r.name: r.psi for r in rows}
        env = self.envelope
        feasible = bool((lg @ u_nominal >= rhs).all()) and (env is None or env.contains(u_nominal))
        if feasible:
            self.counters[CbfStatus.INACTIVE] += 1
            return u_nominal.copy(), CbfReport(CbfStatus.INACTIVE, (), barrier, psi, solve_time_s=time.perf_counter() - t0)
        if len(rows) > self._n_rows:
            raise ValueError(f"{len(rows) - len(self.names) - self.room_rows} separation rows given, the QP has "
                             f"{self.separation_rows}")
        return self.solve_active(u_nominal, lg, rhs, [r.name for r in rows], barrier, psi, t0)

    def solve_active(self, u_nominal: np.ndarray, lg: np.ndarray, rhs: np.ndarray, names: list[str],
                     barrier: dict[str, float], psi: dict[str, float], t0: float) -> tuple[np.ndarray, CbfReport]:
        """`filter` once the nominal command is known to violate a row or the envelope: the rows as arrays (`lg`
        (rows, 4), `rhs`, their `names`: attitude, room, then at most `separation_rows` separation rows), the
        report's h and psi by row name, `t0` the perf_counter the report's solve time counts from (the fleet's
        batch, groundstation.control.fleet_batch, builds the rows of every blimp at once and calls this)."""
        env = self.envelope
        given = len(names)
        if given < self._n_rows:  # unused separation rows: zero rows without a lower bound (the pattern stays)
            self._lg_padded[:given] = lg
            self._lg_padded[given:] = 0.0
            self._rhs_padded[:given] = rhs
            self._rhs_padded[given:] = -_INF
            lg, rhs = self._lg_padded, self._rhs_padded
        names = names + [""] * (self._n_rows - given)
        lg_n, rhs_n, unsteerable_violated = self._normalised(lg, rhs)
        z_nominal = u_nominal / self._scale
        self._fill_rows(lg_n, rhs_n)
        status, iterations = "unsolved", 0
        infeasible = unsteerable_violated  # then the hard QP is infeasible for sure
        if not infeasible and self.exact:
            found = self._project(z_nominal)
            if isinstance(found, least_distance.Projection):
                self.counters[CbfStatus.SOLVED] += 1
                self.exact_solves += 1
                self._warm_from = (found.z, found.multipliers, self._bounded)  # OSQP's next start (_hard_osqp)
                self._last_tight = self._bounded[found.tight]
                tight = self._last_tight.tolist()
                return found.z * self._scale, CbfReport(CbfStatus.SOLVED, self._active(tight, names, len(names)),
                                                        barrier, psi, 0.0, 0, time.perf_counter() - t0)
            infeasible = isinstance(found, least_distance.Conflict)
            self.certified_infeasible += infeasible
        if not infeasible:
            status, iterations, z = self._hard_osqp(z_nominal, lg_n, rhs_n)
            if status == "solved" or (status == "solved inaccurate" and self._acceptable(z, lg_n, rhs_n)):
                if np.isfinite(z).all():
                    self.counters[CbfStatus.SOLVED] += 1
                    self._last_tight = np.asarray(self._tight_rows(z), dtype=np.int64)
                    return z * self._scale, CbfReport(CbfStatus.SOLVED, self._active(self._last_tight.tolist(), names,
                                                                                     len(names)),
                                                      barrier, psi, 0.0, iterations, time.perf_counter() - t0)
        if infeasible or "primal infeasible" in status or status == "maximum iterations reached":
            relaxed = self._relaxed(z_nominal, u_nominal, lg, rhs, lg_n, rhs_n)
            if relaxed is not None:
                z, slacks, soft_iterations = relaxed
                return z * self._scale, CbfReport(CbfStatus.INFEASIBLE_RELAXED,
                                                  self._active(self._tight_rows(z), names, len(names)),
                                                  barrier, psi, slacks[0], iterations + soft_iterations,
                                                  time.perf_counter() - t0, slacks[1], slacks[2])
            iterations += self._soft_iterations
        self.counters[CbfStatus.SOLVER_FAILED] += 1
        u = env.scale_into(u_nominal) if env is not None else u_nominal.copy()
        if not np.all(np.isfinite(u)):
            u = np.zeros(4)
        return u, CbfReport(CbfStatus.SOLVER_FAILED, (), barrier, psi, 0.0, iterations, time.perf_counter() - t0)

    def _hard_osqp(self, z_nominal: np.ndarray, lg_n: np.ndarray, rhs_n: np.ndarray) -> tuple[str, int, np.ndarray]:
        """OSQP's hard QP on this tick's rows: (status, iterations, z). From the newest exact answer when one was
        found since OSQP last solved; once more from z_nominal when it does not solve it: its doubt may come from its
        start, an old tick's iterates."""
        l_hard = self._l_hard
        l_hard[:len(rhs_n)] = rhs_n
        self._hard.update(-2.0 * z_nominal, l_hard, lg_n.ravel(), self._hard_cbf_idx)
        if self._warm_from is not None:
            z, multipliers, rows = self._warm_from
            self._hard.warm_start(z, self._osqp_dual(multipliers, rows, 0))
            self._warm_from = None
        status, iterations, z = self._hard.solve()
        if status not in ("solved", "solved inaccurate"):
            self._hard.warm_start(z_nominal, np.zeros(len(self._d)))
            status, more, z = self._hard.solve()
            iterations += more
        return status, iterations, z

    def warm(self, u_nominal: np.ndarray, rows: list[BarrierRow]) -> None:
        """`filter` for a predicted state, discarded, on twins of the flight's OSQP problems (set up alike): the next
        tick finds the solver's code and data warm, and the flight's own warm start and counters stay untouched."""
        hard, soft, soft_iterations, tallies = self._hard, self._soft, self._soft_iterations, self.tallies()
        memory = (self._warm_from, self._soft_warm_from, self._last_tight)
        self._hard, self._soft = self._twin_hard, self._twin_soft
        try:
            self.filter(u_nominal, rows)
        finally:
            self._hard, self._soft, self._soft_iterations = hard, soft, soft_iterations
            self._warm_from, self._soft_warm_from, self._last_tight = memory
            self.restore_tallies(tallies)

    def tallies(self) -> tuple[dict[CbfStatus, int], int, int, int]:
        """What the filter has counted (statuses, exact solves, certified infeasible, exact relaxed), to put
        back with `restore_tallies` after work that must not count (`warm`; a fleet batch that raised)."""
        return dict(self.counters), self.exact_solves, self.certified_infeasible, self.exact_relaxed

    def restore_tallies(self, tallies: tuple[dict[CbfStatus, int], int, int, int]) -> None:
        counters, self.exact_solves, self.certified_infeasible, self.exact_relaxed = tallies
        self.counters.update(counters)

    # ------------------------------------------------------------------------------------------- the exact answers
    def _project(self, z_nominal: np.ndarray) -> least_distance.Projection | least_distance.Conflict | None:
        """The hard QP, exactly: on the previous answer's active rows when they are still bounded (checked), else by
        the least-distance NNLS (an answer or a certificate, checked), else None (OSQP)."""
        held = self._last_tight
        if 0 < len(held) <= 4 and (self._d[held] > -_INF / 2).all():
            found = least_distance.project_on(z_nominal, self._c, self._d, self._d_scale, self._bounded, held)
            if found is not None:
                return found
        return least_distance.project(z_nominal, self._c, self._d, self._d_scale, self._bounded)

    def _fill_rows(self, lg_n: np.ndarray, rhs_n: np.ndarray) -> None:
        """This tick's barrier rows into C z >= d (the envelope's rows are constant), and 1 + |d|."""
        n_cbf = len(rhs_n)
        self._c[:n_cbf] = lg_n
        self._d[:n_cbf] = rhs_n
        self._d_scale = np.abs(self._d) + 1.0
        self._bounded = np.flatnonzero(self._d > -_INF / 2)

    def _osqp_dual(self, multipliers: np.ndarray, rows: np.ndarray, offset: int) -> np.ndarray:
        """OSQP's dual y at an exact answer (P z + q + A' y = 0, P = 2 I): from the multipliers of `rows` (that
        tick's bounded ones), -2 lam on a barrier row (a lower bound) and +2 lam on an envelope row (an upper bound, negated
        in C); `offset` is where the envelope's rows start past the barrier rows' (the relaxed problem has the slacks'
        own bounds between). OSQP's next solve starts there: left at the last answer OSQP found, its warm start goes
        stale over the ticks answered here (on the line x8 the ticks that still reached OSQP took 1,831 iterations on
        average instead of 1,136)."""
        n_cbf = self._n_rows
        y = np.zeros(len(self._d) + offset)
        envelope = rows >= n_cbf
        y[np.where(envelope, rows + offset, rows)] = np.where(envelope, 2.0, -2.0) * multipliers
        return y

    def _tight_rows(self, z: np.ndarray, tol: float = 1e-6) -> list[int]:
        """The rows of C z >= d (this tick's: _fill_rows) that hold with equality at the scaled input z."""
        return np.flatnonzero(self._c @ z - self._d <= tol * self._d_scale).tolist()

    @staticmethod
    def _active(rows: list[int], names: list[str], n_cbf: int) -> tuple[str, ...]:
        """The report's active rows: the tight barrier rows' names, and "actuators" for any tight envelope row."""
        active = [names[i] for i in rows if i < n_cbf and names[i]]
        if rows and rows[-1] >= n_cbf:
            active.append("actuators")
        return tuple(active)

    def _normalised(self, lg: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """(rows on z normalised, their bounds, whether a row no admissible input can meet is violated).

        In z = W^(1/2) mu, each row is normalised to unit length: the QP is then a Euclidean projection (well
        conditioned for OSQP) and a slack is a distance in (scaled) newtons. A row with L_g Psi ~ 0 cannot be
        steered by the input (at a zero angle): it is left out (bound -inf), and if it is violated the hard QP counts
        as infeasible. A row whose normalised margin lies beyond the envelope's reach cannot be met by any admissible
        input: the hard QP is skipped, and the relaxed QP gets the row with its margin clipped to that reach (it then
        pushes as hard as the fans allow in the barrier's direction, and stays well conditioned)."""
        lg = lg * self._scale  # rows on z
        norms = np.sqrt((lg * lg).sum(axis=1))  # np.linalg.norm's own arithmetic, without its dispatch
        steerable = norms > _MIN_ROW_NORM
        if steerable.all():  # the usual case, in fewer numpy calls (each ~1 us of dispatch)
            rhs_scaled = rhs / norms
            return lg / norms[:, None], np.minimum(rhs_scaled, self._reach), bool((rhs_scaled > self._reach).any())
        safe_norms = np.where(steerable, norms, 1.0)
        rhs_scaled = rhs / safe_norms
        lg_n = np.where(steerable[:, None], lg / safe_norms[:, None], 0.0)
        rhs_n = np.where(steerable, np.minimum(rhs_scaled, self._reach), -_INF)
        violated = bool(np.where(steerable, rhs_scaled > self._reach, rhs > 0.0).any())
        return lg_n, rhs_n, violated

    def _relaxed(self, z_nominal: np.ndarray, u_nominal: np.ndarray, lg: np.ndarray, rhs: np.ndarray,
                 lg_n: np.ndarray, rhs_n: np.ndarray) -> tuple[np.ndarray, tuple[float, float, float], int] | None:
        """The relaxed QP (a slack per cbf row, the envelope hard): (z, (attitude, separation, room) slack, its
        iterations), counted; None when OSQP does not solve it either (its iterations in `_soft_iterations`)."""
        z, iterations = (self._relaxed_exact(z_nominal) if self.exact else None), 0
        if z is not None:
            self.exact_relaxed += 1
        else:
            z, iterations = self._relaxed_osqp(z_nominal, u_nominal, lg_n, rhs_n)
            if z is None:
                return None
        violation = np.maximum(rhs - lg @ (z * self._scale), 0.0)
        n_att = len(self.names)
        n_fixed = n_att + self.room_rows
        slack = float(np.max(violation[:n_att])) if n_att else 0.0
        sep_slack = float(np.max(violation[n_fixed:])) if self.separation_rows else 0.0
        room_slack = float(np.max(violation[n_att:n_fixed])) if self.room_rows else 0.0
        self.counters[CbfStatus.INFEASIBLE_RELAXED] += 1
        return z, (slack, sep_slack, room_slack), iterations

    def _relaxed_exact(self, z_nominal: np.ndarray) -> np.ndarray | None:
        """The relaxed QP's checked answer as a least-distance problem (least_distance.relax), or None."""
        found = least_distance.relax(z_nominal, self._c, self._d, self._d_scale, self._n_rows, self._slack_weights,
                                     self._bounded)
        if found is None:
            return None
        self._soft_warm_from = (np.concatenate([found.z, found.slack]), found.multipliers, self._bounded)
        return found.z

    def _relaxed_osqp(self, z_nominal: np.ndarray, u_nominal: np.ndarray, lg_n: np.ndarray,
                      rhs_n: np.ndarray) -> tuple[np.ndarray | None, int]:
        """OSQP's answer of the relaxed QP (None when it has none worth taking) and its iterations."""
        n = len(rhs_n)
        q = self._q_soft
        q[:4] = -2.0 * z_nominal
        l_soft = self._l_soft
        l_soft[:n] = rhs_n
        self._soft.update(q, l_soft, lg_n.ravel(), self._soft_cbf_idx)
        if self._soft_warm_from is not None:  # answered exactly since OSQP last solved it (as `_warm_from`)
            x, multipliers, rows = self._soft_warm_from
            self._soft.warm_start(x, self._osqp_dual(multipliers, rows, self._n_rows))
            self._soft_warm_from = None
        status, iterations, x = self._soft.solve()
        self._soft_iterations = iterations
        solved = status in ("solved", "solved inaccurate") and bool(np.isfinite(x).all())
        if not solved and not self._beats_fallback(status, x, z_nominal, u_nominal, lg_n, rhs_n):
            return None, iterations
        return x[:4], iterations

    def _beats_fallback(self, status: str, x: np.ndarray, z_nominal: np.ndarray, u_nominal: np.ndarray,
                        lg_n: np.ndarray, rhs_n: np.ndarray) -> bool:
        """Whether the relaxed QP's answer at the iteration cap is a better relaxation than the fallback (the nominal
        command scaled into the envelope): inside the envelope, with a lower relaxed objective. The slack weights'
        spread (attitude 1e3, room 1e5) makes ADMM slow to reach 1e-8 when rows conflict (sawtooth x8: 4000
        iterations leave the objective within 1e-6 of the optimum, while the fallback's is four times larger)."""
        if status != "maximum iterations reached" or not np.isfinite(x[:4]).all() \
                or not self._acceptable(x[:4], lg_n[:0], rhs_n[:0]):
            return False
        fallback = (self.envelope.scale_into(u_nominal) if self.envelope is not None else u_nominal) / self._scale

        def cost(z: np.ndarray) -> float:
            return float(np.sum((z - z_nominal) ** 2) + np.sum(self._slack_weights * np.maximum(rhs_n - lg_n @ z, 0.0) ** 2))
        return cost(x[:4]) < cost(fallback)

    def _acceptable(self, z: np.ndarray, lg: np.ndarray, rhs: np.ndarray, tol: float = 1e-5) -> bool:
        """Rows and envelope hold for the scaled input z (rows on z, normalised)."""
        if z is None or not np.all(np.isfinite(z)):
            return False
        ok = bool(np.all(lg @ z >= rhs - tol * (1 + np.abs(rhs))))
        return ok and (self._qp_envelope is None or self._qp_envelope.contains(z, tol))
