"""`nmpc-rti`: the paper's NMPC as a real-time iteration: one Gauss-Newton SQP step (one dense QP) per tick.

Scheme (the real-time iteration of Diehl et al., in its single-shooting, condensed form):
1. The guess U (N inputs) is the previous tick's solution shifted by one control period.
2. One CasADi function, generated once, rolls the RK4 model out from the measured state under U and returns the
   weighted residuals r(U) = sqrt(Q) (tracked quantities - reference) of nodes 1..N, their Jacobian dr/dU, the roll
   and pitch of every node and their Jacobian (forward-mode AD through the rollout; no symbolic work per tick).
3. The Gauss-Newton QP in dU (the cost's own curvature J'J + R: positive definite by construction, no Hessian of the
   dynamics needed):
       min  |r + J dU|^2 + (U + dU)' R (U + dU) + l1 sum s + l2 |s|^2
       s.t. A_env (u_k + du_k) <= b                     the fans' exact wrench envelope, every node
            |phi_k + J_phi,k dU| <= phi_lim + s_k,  |theta_k + ...| <= theta_lim + s_k,  s >= 0   (optional)
   is solved by a dense active-set solver (DAQP through CasADi's conic interface; qpOASES selectable).
4. U + dU is the new plan; its first input goes out. The next tick re-linearises around its shift, so the SQP
   iterations continue across ticks while the problem moves (the contraction argument of the RTI).
Why this scheme: a full IPOPT solve costs ~5 Newton iterations per tick with an interior-point barrier that cannot
be warm-started well; the RTI does one, and its QP is small and dense (4N inputs, N slacks). The condensed QP keeps
the envelope rows block-diagonal and the QP dense in 4N + N variables, which an active-set solver warm starts from
the shifted active set. Single shooting is stable here because the blimp's open-loop dynamics are (damped,
lightly: the 0.51 Hz swing), so the rollout from the measured state does not blow up over the horizon.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

from groundstation.config import NmpcRtiSettings, NmpcSettings
from groundstation.control.nmpc import NR, NU, NX, SolveResult, _LadderController, shift_inputs
from groundstation.control.nmpc_model import rk4_function, tracking_residual


class RtiNmpc(_LadderController):
    """One SQP (Gauss-Newton) iteration per tick, condensed, with the fans' envelope and optional roll/pitch limits."""

    name = "nmpc-rti"

    opts: NmpcRtiSettings

    @staticmethod
    def _variant_settings(settings: NmpcSettings) -> NmpcRtiSettings:
        return settings.rti

    # -------------------------------------------------------------------------------------- built once
    def _build(self) -> None:
        s, n = self.opts, self.n
        lim = self.settings.state_limits
        self.state_constraints = bool(s.state_constraints)
        F = rk4_function(self.model, self.h, s.substeps)
        # One stage: x_{k+1} = F(x_k, u_k), its Jacobians A_k, B_k, the weighted residual of node k+1 and its
        # Jacobian C_{k+1} (AD, generated once). mapaccum rolls it out over the horizon with the loop inside CasADi
        # (no unrolled graph: the cost of the linearisation grows linearly with N).
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", NU)  # scaled
        rk = ca.SX.sym("ref", NR)
        xn = F(x, ca.DM(self.u_scale.tolist()) * u)
        xr = ca.SX.sym("xr", NX)
        res_x = ca.DM(np.sqrt(self.q).tolist()) * tracking_residual(xr, rk)
        res, res_jac = ca.Function("rti_residual", [xr, rk], [res_x, ca.jacobian(res_x, xr)])(xn, rk)
        fopts: dict[str, Any] = {"cse": True}
        if s.jit:
            fopts.update({"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O2"], "verbose": False}})
        stage = ca.Function("rti_stage", [x, u, rk], [xn, ca.jacobian(xn, x), ca.jacobian(xn, u), res, res_jac],
                            ["x", "u", "ref"], ["x_next", "A", "B", "r", "C"], fopts)
        rollout = stage.mapaccum("rti_rollout", n)
        nu_all = NU * n
        n_env = len(self.envelope.b)
        self.n_slack = n if self.state_constraints else 0
        self.nz = nu_all + self.n_slack
        # Envelope rows on the scaled inputs, normalised (the QP's tolerance is then in newtons of fan thrust).
        a_env = self.envelope.A * self.u_scale[None, :]
        a_env = a_env / np.linalg.norm(a_env, axis=1)[:, None]
        b_env = self.envelope.b / np.linalg.norm(self.envelope.A * self.u_scale[None, :], axis=1)
        r_s = ca.DM(np.tile(self.r * self.u_scale**2, n).tolist())  # u' R u in the scaled inputs
        lims = [math.radians(lim.phi_limit_deg), math.radians(lim.theta_limit_deg)]

        # The whole iteration is one MX function: rollout and AD, condensing, the QP, the step. One call per tick and
        # no conversion of the (dense) QP matrices between numpy and CasADi (that alone cost ~0.6 ms a tick).
        x0 = ca.MX.sym("x0", NX)
        ug = ca.MX.sym("u", NU, n)  # the guess (scaled), one column per node
        refs = ca.MX.sym("ref", NR, n)
        xs, a_all, b_all, r_all, c_all = rollout(x0, ug, refs)
        # Condensing: G_k = d x_{k+1} / dU by G_k = A_k G_{k-1} + [0 .. B_k .. 0].
        g_k = ca.MX(NX, nu_all)
        jr_rows, jc_rows = [], []
        for k in range(n):
            b_k = ca.horzcat(ca.MX(NX, NU * k), b_all[:, NU * k:NU * (k + 1)], ca.MX(NX, NU * (n - k - 1)))
            g_k = ca.mtimes(a_all[:, NX * k:NX * (k + 1)], g_k) + b_k
            jr_rows.append(ca.mtimes(c_all[:, NX * k:NX * (k + 1)], g_k))
            jc_rows.append(g_k[9:11, :])
        jr = ca.vertcat(*jr_rows)
        r = ca.vec(r_all)
        uv = ca.vec(ug)
        h = 2.0 * (ca.mtimes(jr.T, jr) + ca.diag(r_s))
        g = 2.0 * (ca.mtimes(jr.T, r) + r_s * uv)
        env_rows = ca.DM(np.kron(np.eye(n), a_env))
        a = env_rows
        uba = ca.repmat(ca.DM(b_env.tolist()), n, 1) - ca.mtimes(env_rows, uv)
        if self.state_constraints:
            sel = np.zeros((4 * n, 2 * n))  # rows +phi, -phi, +theta, -theta of every node, on (phi_1, theta_1, ...)
            for k in range(n):
                sel[4 * k, 2 * k], sel[4 * k + 1, 2 * k] = 1.0, -1.0
                sel[4 * k + 2, 2 * k + 1], sel[4 * k + 3, 2 * k + 1] = 1.0, -1.0
            sel = ca.DM(sel)
            slack_cols = ca.DM(np.kron(np.eye(n), -np.ones((4, 1))))  # the four rows of node k share slack k
            lim_rows = ca.DM(np.tile([lims[0], lims[0], lims[1], lims[1]], n).tolist())
            h = ca.blockcat([[h, ca.MX(nu_all, n)], [ca.MX(n, nu_all), ca.MX(ca.DM.eye(n) * 2.0 * max(lim.slack_l2, 1e-6))]])
            g = ca.vertcat(g, ca.MX(ca.DM.ones(n) * lim.slack_l1))
            a = ca.vertcat(ca.horzcat(env_rows, ca.DM(n_env * n, n)), ca.horzcat(ca.mtimes(sel, ca.vertcat(*jc_rows)), slack_cols))
            uba = ca.vertcat(uba, lim_rows - ca.mtimes(sel, ca.vec(xs[9:11, :])))
        n_rows = a.size1()
        lbz = ca.DM([-ca.inf] * nu_all + [0.0] * self.n_slack)
        qp_sp = {"h": ca.Sparsity.dense(self.nz, self.nz), "a": ca.Sparsity.dense(n_rows, self.nz)}
        qopts: dict[str, Any] = {"print_time": False, "error_on_fail": False}
        if s.qp_solver == "qpoases":
            qopts.update({"printLevel": "none", "sparse": False})
        self.qp = ca.conic("rti_qp", s.qp_solver, qp_sp, qopts)
        sol = self.qp(h=ca.densify(h), g=g, a=ca.densify(a), lba=-ca.inf * ca.DM.ones(n_rows), uba=uba, lbx=lbz,
                      ubx=ca.inf * ca.DM.ones(self.nz))
        z = sol["x"]
        du = z[:nu_all]
        u_new = ug + ca.reshape(du, NU, n)
        bound_violation = -z[nu_all:] if self.n_slack else ca.MX(0, 1)
        violation = ca.mmax(ca.vertcat(ca.mtimes(a, z) - uba, bound_violation))
        lin_cost = ca.sumsqr(r + ca.mtimes(jr, du)) + ca.dot(r_s, ca.vec(u_new) ** 2)
        self.iteration = ca.Function("rti_iteration", [x0, ug, refs], [u_new, violation, lin_cost, xs],
                                     ["x0", "u", "ref"], ["u_new", "violation", "cost", "X"])

    # -------------------------------------------------------------------------------------- warm start
    def _reset_warm_start(self) -> None:
        self._u: np.ndarray | None = None  # scaled plan (N x 4) of the last iteration, or None: start from zeros

    def _guess(self) -> np.ndarray:
        if self._u is None:
            return np.zeros((self.n, NU))
        return shift_inputs(self._u, self.period, self.h)

    # -------------------------------------------------------------------------------------- one iteration
    def _solve(self, x: np.ndarray, refs: np.ndarray) -> SolveResult:
        u0 = self._guess()
        try:
            u_new, violation, cost, _ = self.iteration(x, u0.T, refs.T)
        except RuntimeError as exc:
            self._reset_warm_start()
            return SolveResult(False, False, None, f"exception: {exc}"[:120], 0)
        # The QP runs inside the MX function, whose solver statistics CasADi does not expose: the answer is checked
        # instead (finite, and every QP row holds within 1e-6 of the normalised rows' units).
        u_new = np.asarray(u_new, dtype=float).T  # (N, 4), scaled
        violation = float(violation)
        ok = bool(np.all(np.isfinite(u_new))) and math.isfinite(violation) and violation <= 1e-6
        if not ok:
            # Keep the guess: the next tick linearises around its shift again.
            self._u = u0 if self._u is not None else None
            return SolveResult(False, False, None, f"qp_failed (violation {violation:.3g})", 1)
        self._u = u_new
        return SolveResult(True, False, u_new * self.u_scale, f"{self.opts.qp_solver}_ok", 1, float(cost))
