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
2. OSQP solves it: status "solved";
3. the hard QP is primal infeasible (the barrier asks for more than the fans can give, or L_g Psi = 0 with a
   negative margin): a relaxed QP with a slack per HOCBF row (weight `qp.slack_weight`) and the envelope kept hard
   is solved instead; status "infeasible_relaxed", counted (also its answer at the iteration cap, when that is in
   the envelope and better than the fallback of 4 on the relaxed objective);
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

import numpy as np
import osqp
import scipy.sparse as sp

from groundstation.config import CbfSettings
from groundstation.control.base import CbfReport
from groundstation.records import CbfStatus
from groundstation.rotations import wrap_pi
from groundstation.trajectory import Reference

_INF = 1e30  # OSQP's infinity
_MIN_ROW_NORM = 1e-6  # |L_g Psi| below this: the barrier cannot be steered by the input at this state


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
        return bool(np.all(self.A @ w <= self.b + tol))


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
        self._hard = osqp.OSQP()
        l_hard = np.concatenate([np.zeros(n_cbf), -_INF * np.ones(n_env)])
        u_hard = np.concatenate([_INF * np.ones(n_cbf), env.b if env is not None and n_env else np.zeros(0)])
        self._hard.setup(P=sp.csc_matrix(2.0 * np.eye(4)), q=np.zeros(4), A=a_hard, l=l_hard, u=u_hard, **common)
        self._hard_cbf_idx = self._entry_indices(a_hard, n_cbf, 4)
        self._u_hard = u_hard
        # Relaxed QP: variables (z, s), s >= 0 one per cbf row; objective ||z - z_nominal||^2 + w ||s||^2.
        w = qp.slack_weight
        p_soft = sp.csc_matrix(np.diag([2.0] * 4 + [2.0 * w] * n_att + [2.0 * self.room_slack_weight] * self.room_rows
                                       + [2.0 * self.separation_slack_weight] * self.separation_rows))
        a_cbf_soft = np.hstack([np.ones((n_cbf, 4)), np.eye(n_cbf)])
        a_slack = np.hstack([np.zeros((n_cbf, 4)), np.eye(n_cbf)])
        blocks = [a_cbf_soft, a_slack] + ([np.hstack([env.A, np.zeros((n_env, n_cbf))])] if env is not None and n_env else [])
        a_soft = sp.csc_matrix(np.vstack(blocks))
        self._soft = osqp.OSQP()
        l_soft = np.concatenate([np.zeros(n_cbf), np.zeros(n_cbf), -_INF * np.ones(n_env)])
        u_soft = np.concatenate([_INF * np.ones(2 * n_cbf), env.b if env is not None and n_env else np.zeros(0)])
        self._soft.setup(P=p_soft, q=np.zeros(4 + n_cbf), A=a_soft, l=l_soft, u=u_soft, **common)
        self._soft_cbf_idx = self._entry_indices(a_soft, n_cbf, 4)
        self._n_rows = n_cbf
        self._slack_weights = np.array([w] * n_att + [self.room_slack_weight] * self.room_rows
                                       + [self.separation_slack_weight] * self.separation_rows)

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
            lim, gamma = self.limits[name], self.gamma[name]
            if self.quartic:
                h = 0.25 * (lim**4 - y**4)
                g1, g2 = -(y**3), -3.0 * y * y
            else:
                h = 0.5 * (lim * lim - y * y)
                g1, g2 = -y, -1.0
            h_dot = g1 * yd
            psi = h_dot + gamma * h
            lf_psi = g2 * yd * yd + g1 * c + gamma * h_dot
            out.append(BarrierRow(name, g1 * d, float(-gamma * psi - lf_psi), float(h), float(psi)))
        return out

    def set_gamma(self, gamma: float) -> None:
        """Use one gamma for roll and pitch (a trajectory's as-flown override)."""
        self.gamma["cbf_phi"] = self.gamma["cbf_theta"] = float(gamma)

    # ------------------------------------------------------------------------------------------- solve
    def filter(self, u_nominal: np.ndarray, rows: list[BarrierRow]) -> tuple[np.ndarray, CbfReport]:
        """u* = argmin (mu - u_nominal)' W (mu - u_nominal) subject to the rows and the envelope (fallbacks above).

        `rows`: the attitude rows of `rows()` (in that order), the `room_rows` room rows, then at most
        `separation_rows` separation rows.
        """
        t0 = time.perf_counter()
        lg = np.array([r.lg for r in rows])
        rhs = np.array([r.rhs for r in rows])
        barrier = {r.name: r.h for r in rows}
        psi = {r.name: r.psi for r in rows}
        names = [r.name for r in rows]
        env = self.envelope
        feasible = bool(np.all(lg @ u_nominal >= rhs)) and (env is None or env.contains(u_nominal))
        if feasible:
            self.counters[CbfStatus.INACTIVE] += 1
            return u_nominal.copy(), CbfReport(CbfStatus.INACTIVE, (), barrier, psi, solve_time_s=time.perf_counter() - t0)
        n_att = len(self.names)
        n_fixed = n_att + self.room_rows
        if len(rows) > self._n_rows:
            raise ValueError(f"{len(rows) - n_fixed} separation rows given, the QP has {self.separation_rows}")
        if len(rows) < self._n_rows:  # unused separation rows: zero rows without a lower bound (the pattern stays)
            pad = self._n_rows - len(rows)
            lg = np.vstack([lg, np.zeros((pad, 4))])
            rhs = np.concatenate([rhs, np.full(pad, -_INF)])
            names += [""] * pad

        # In z = W^(1/2) mu, normalise each row to unit length: the QP is then a Euclidean projection (well
        # conditioned for OSQP) and a slack is a distance in (scaled) newtons. A row with L_g Psi ~ 0 cannot be
        # steered by the input (at a zero angle): it is left out, and if it is violated the hard QP counts as
        # infeasible.
        # A row whose normalised margin lies beyond the envelope's reach cannot be met by any admissible input: the
        # hard QP is skipped, and the relaxed QP gets the row with its margin clipped to that reach (it then pushes as
        # hard as the fans allow in the barrier's direction, and stays well conditioned).
        lg = lg * self._scale  # rows on z
        z_nominal = u_nominal / self._scale
        norms = np.linalg.norm(lg, axis=1)
        steerable = norms > _MIN_ROW_NORM
        safe_norms = np.where(steerable, norms, 1.0)
        rhs_scaled = rhs / safe_norms
        lg_n = np.where(steerable[:, None], lg / safe_norms[:, None], 0.0)
        index = np.arange(len(names))
        is_sep = index >= n_fixed
        is_att = index < n_att
        rhs_n = np.where(steerable, np.minimum(rhs_scaled, self._reach), -_INF)
        unsteerable_violated = bool(np.any(~steerable & (rhs > 0.0)) or np.any(steerable & (rhs_scaled > self._reach)))

        status = "unsolved"
        iterations = 0
        if not unsteerable_violated:  # else the hard QP is infeasible for sure
            self._hard.update(q=-2.0 * z_nominal, l=np.concatenate([rhs_n, self._hard_lower_env()]), Ax=lg_n.ravel(),
                              Ax_idx=self._hard_cbf_idx)
            res = self._hard.solve(raise_error=False)
            status, iterations = res.info.status, res.info.iter
            if status == "solved" or (status == "solved inaccurate" and self._acceptable(res.x, lg_n, rhs_n)):
                z = np.asarray(res.x, dtype=float)
                if np.all(np.isfinite(z)):
                    self.counters[CbfStatus.SOLVED] += 1
                    return z * self._scale, CbfReport(CbfStatus.SOLVED, self._active(names, z, lg_n, rhs_n), barrier, psi,
                                                      0.0, iterations, time.perf_counter() - t0)
        if unsteerable_violated or "primal infeasible" in status or status == "maximum iterations reached":
            n = len(names)
            q = np.concatenate([-2.0 * z_nominal, np.zeros(n)])
            l_soft = np.concatenate([np.where(steerable, rhs_n, -_INF), np.zeros(n), self._hard_lower_env()])
            self._soft.update(q=q, l=l_soft, Ax=lg_n.ravel(), Ax_idx=self._soft_cbf_idx)
            soft = self._soft.solve(raise_error=False)
            iterations += soft.info.iter
            if (soft.info.status in ("solved", "solved inaccurate") and np.all(np.isfinite(soft.x))) \
                    or self._beats_fallback(soft, z_nominal, u_nominal, lg_n, rhs_n):
                z = np.asarray(soft.x[:4], dtype=float)
                violation = np.maximum(rhs - lg @ z, 0.0)
                slack = float(np.max(violation[is_att])) if n_att else 0.0
                sep_slack = float(np.max(violation[is_sep])) if self.separation_rows else 0.0
                room_slack = float(np.max(violation[~is_att & ~is_sep])) if self.room_rows else 0.0
                self.counters[CbfStatus.INFEASIBLE_RELAXED] += 1
                return z * self._scale, CbfReport(CbfStatus.INFEASIBLE_RELAXED, self._active(names, z, lg_n, rhs_n), barrier,
                                                  psi, slack, iterations, time.perf_counter() - t0, sep_slack, room_slack)
        self.counters[CbfStatus.SOLVER_FAILED] += 1
        u = env.scale_into(u_nominal) if env is not None else u_nominal.copy()
        if not np.all(np.isfinite(u)):
            u = np.zeros(4)
        return u, CbfReport(CbfStatus.SOLVER_FAILED, (), barrier, psi, 0.0, iterations, time.perf_counter() - t0)

    def _beats_fallback(self, soft: object, z_nominal: np.ndarray, u_nominal: np.ndarray, lg: np.ndarray,
                        rhs: np.ndarray) -> bool:
        """Whether the relaxed QP's answer at the iteration cap is a better relaxation than the fallback (the nominal
        command scaled into the envelope): inside the envelope, with a lower relaxed objective. The slack weights'
        spread (attitude 1e3, room 1e5) makes ADMM slow to reach 1e-8 when rows conflict (sawtooth x8: 4000
        iterations leave the objective within 1e-6 of the optimum, while the fallback's is four times larger)."""
        info, x = soft.info, soft.x  # type: ignore[attr-defined]
        if info.status != "maximum iterations reached" or x is None or not self._acceptable(x[:4], lg[:0], rhs[:0]):
            return False
        fallback = (self.envelope.scale_into(u_nominal) if self.envelope is not None else u_nominal) / self._scale

        def cost(z: np.ndarray) -> float:
            return float(np.sum((z - z_nominal) ** 2) + np.sum(self._slack_weights * np.maximum(rhs - lg @ z, 0.0) ** 2))
        return bool(np.all(np.isfinite(x[:4]))) and cost(np.asarray(x[:4], dtype=float)) < cost(fallback)

    def _hard_lower_env(self) -> np.ndarray:
        return -_INF * np.ones(0 if self.envelope is None else len(self.envelope.b))

    def _acceptable(self, z: np.ndarray, lg: np.ndarray, rhs: np.ndarray, tol: float = 1e-5) -> bool:
        """Rows and envelope hold for the scaled input z (rows on z, normalised)."""
        if z is None or not np.all(np.isfinite(z)):
            return False
        ok = bool(np.all(lg @ z >= rhs - tol * (1 + np.abs(rhs))))
        return ok and (self._qp_envelope is None or self._qp_envelope.contains(z, tol))

    def _active(self, row_names: list[str], z: np.ndarray, lg: np.ndarray, rhs: np.ndarray, tol: float = 1e-6) -> tuple[str, ...]:
        """Names of the rows (and "actuators" for the envelope) that hold with equality at the scaled input z."""
        names = [n for n, row, r in zip(row_names, lg, rhs) if n and row @ z - r <= tol * (1 + abs(r))]
        env = self._qp_envelope
        if env is not None and np.any(env.A @ z >= env.b - tol * (1 + np.abs(env.b))):
            names.append("actuators")
        return tuple(names)
