"""Nonlinear MPC baselines: the paper's NMPC solved by IPOPT (`nmpc`), and its real-time iteration (`nmpc-rti`).

The formulation (paper section V, its released code for the weights and bounds), on this project's model
(`nmpc_model`, the same equations and numbers as `BlimpModel`):

    min   sum_{k=1..N} r_k' Q r_k  +  sum_{k=0..N-1} u_k' R u_k        (+ slack penalty when state limits are on)
    s.t.  x_0 = x(t),  x_{k+1} = F(x_k, u_k)       F: RK4 over one horizon step, `substeps` sub-steps, u held
          u_k within the input bounds (the paper's box, or the fans' exact wrench envelope A u <= b)
          optionally |phi_k|, |theta_k| <= limit + s_k, s_k >= 0   (k = 1..N)

with r_k = (R(Theta_k) v_k - v_ref, wz_k - psi_dot_ref, p_k - p_ref, psi_k - psi_ref)(t + k h): the paper's cost on
vx, vy, vz, wz, x, y, z, psi, its Bryson-style weights (`controller.nmpc.weights`). The horizon's reference comes
from the one `Reference` a controller is given (y, y_dot, y_ddot at t), extrapolated to second order:
y(t + tau) = y + y_dot tau + y_ddot tau^2 / 2. On the helix that is within 1e-4 m of the true reference over 0.5 s;
at the kinks of the line and the sawtooth it lags the corner as FBL does. It keeps `step(t, x, reference)` the same
for the simulator, a flight and a replay (none of which hands the controller the trajectory itself).

Deadline ladder (`_LadderController.step`, the same for both variants; see docs/controller.md):
1. `solved`: the solve converged within the budget: its first input goes out, it becomes the plan in force.
2. `overrun_shifted`: the solve overran the budget (IPOPT stopped by its time limit, or any solve that took longer
   than the budget): the input the plan in force planned for this instant goes out (the shifted previous plan),
   and the overrun is counted. A solve that converged late becomes the plan in force from the next tick.
3. `failed_shifted`: the solver failed (status, iteration cap, non-finite answer): the shifted plan's input as in 2.
4. `overrun_hold` / `failed_hold`: no plan covers this instant any more (horizon exhausted), or more than
   `fallback.max_shifted_ticks` solves in a row failed: the hold command (the LQR baseline, or zeros), the warm start
   is dropped and the next tick solves from a cold start.
`ControllerError` only for a non-finite state (no command can be computed from it); every other case is a status in
`ControlOutput.solver`. The command is scaled into the fans' envelope along its own direction if it is outside.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from groundstation.config import NmpcIpoptSettings, NmpcSettings, SystemConfig
from groundstation.control.base import Controller, ControllerError, ControlOutput
from groundstation.control.fbl import tracking_error
from groundstation.control.hocbf import Envelope
from groundstation.control.lqr import LqrController
from groundstation.control.nmpc_model import RESIDUAL_SIZE, rk4_function, tracking_residual
from groundstation.model import INPUT_SIZE, STATE_SIZE, BlimpModel
from groundstation.records import SolverReport, SolverStatus
from groundstation.rotations import wrap_pi
from groundstation.trajectory import Reference

NX, NU, NR = STATE_SIZE, INPUT_SIZE, RESIDUAL_SIZE


def reference_horizon(reference: Reference, psi_now: float, times: np.ndarray) -> np.ndarray:
    """(len(times), 8) rows (vx, vy, vz, psi_dot, x, y, z, psi) of the reference at t + times (second-order Taylor).

    psi is unwrapped next to the current heading, so the cost's psi - psi_ref is the wrapped yaw error.
    """
    tau = np.asarray(times, dtype=float)[:, None]
    y, yd, ydd = reference.y, reference.y_dot, reference.y_ddot
    pos = y[:3] + yd[:3] * tau + 0.5 * ydd[:3] * tau * tau
    vel = yd[:3] + ydd[:3] * tau
    psi0 = psi_now + wrap_pi(float(y[3]) - psi_now)
    psi = psi0 + yd[3] * tau[:, 0] + 0.5 * ydd[3] * tau[:, 0] ** 2
    psi_dot = yd[3] + ydd[3] * tau[:, 0]
    return np.column_stack([vel, psi_dot, pos, psi])


def shift_inputs(u: np.ndarray, shift_s: float, step_s: float) -> np.ndarray:
    """An (N, m) piecewise-constant plan moved `shift_s` seconds forward, for a warm start.

    The new input k is the average of the old inputs over the new interval [k h + shift, (k + 1) h + shift): with
    pos = k + shift / h, (1 - frac) u[floor(pos)] + frac u[floor(pos) + 1]; past the end the last input is repeated.
    """
    n = len(u)
    pos = np.minimum(np.arange(n) + shift_s / step_s, float(n - 1))
    lo = np.floor(pos + 1e-9).astype(int)
    frac = np.clip(pos - lo, 0.0, 1.0)
    hi = np.minimum(lo + 1, n - 1)
    return u[lo] * (1.0 - frac[:, None]) + u[hi] * frac[:, None]


def shift_nodes(x_start: np.ndarray, nodes: np.ndarray, shift_s: float, step_s: float) -> np.ndarray:
    """Nodes x_1..x_N (N, 12) of a plan that started at x_start, moved `shift_s` forward (interpolated, last held)."""
    n = len(nodes)
    allnodes = np.vstack([x_start, nodes])  # x_0..x_N
    pos = np.minimum(np.arange(1, n + 1) + shift_s / step_s, float(n))
    lo = np.minimum(np.floor(pos + 1e-9).astype(int), n - 1)
    frac = np.clip(pos - lo, 0.0, 1.0)
    return allnodes[lo] * (1.0 - frac[:, None]) + allnodes[lo + 1] * frac[:, None]


@dataclass
class Plan:
    """An accepted solution: the inputs u_0..u_{N-1} (N x 4, N) that start at the tick it was computed on."""

    u: np.ndarray
    age: int = 0  # ticks since it was computed


@dataclass
class SolveResult:
    """What one solver call produced (before the ladder)."""

    converged: bool          # the solver reports success and the answer is finite
    timed_out: bool          # the solver stopped on its own time limit
    u: np.ndarray | None     # the plan's inputs (N x 4, N), when converged
    solver_status: str
    iterations: int
    cost: float = math.nan


def compute_budget(fraction: float, absolute: float | None, rate_hz: float) -> float:
    return float(absolute) if absolute is not None else float(fraction) / float(rate_hz)


class _LadderController(Controller):
    """The deadline/failure ladder around a solver; subclasses implement `_solve` and `_reset_warm_start`."""

    name = "nmpc"

    def __init__(self, model: BlimpModel, settings: NmpcSettings, config: SystemConfig, rate_hz: float, envelope: Envelope) -> None:
        self.model = model
        self.settings = settings
        self.opts = opts = self._variant_settings(settings)
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.n = int(opts.horizon_steps)
        self.h = float(opts.step_s)
        self.budget_s = float(compute_budget(opts.budget_fraction, opts.budget_s, rate_hz))
        self.envelope = envelope
        self.times = self.h * np.arange(1, self.n + 1)  # the times of nodes x_1..x_N after the tick
        self.u_scale = np.asarray(settings.paper_box, dtype=float)  # solver inputs are u / u_scale
        self.q = np.asarray(settings.weights.q, dtype=float)
        self.r = np.asarray(settings.weights.r, dtype=float)
        fb = settings.fallback
        self.max_shifted = int(fb.max_shifted_ticks)
        self._hold = LqrController(model, config.controller.lqr, rate_hz) if fb.hold == "lqr" else None
        self.plan: Plan | None = None
        self.failures = 0
        self.counters = dict.fromkeys(SolverStatus, 0)
        self.overruns = 0
        t0 = time.perf_counter()
        self._build()
        self._reset_warm_start()
        self._warm_up()
        self.build_time_s = time.perf_counter() - t0

    # -------------------------------------------------------------------------------------- subclass interface
    @staticmethod
    def _variant_settings(settings: NmpcSettings) -> Any:
        """The variant's own section of `controller.nmpc` (horizon, step, budget and its solver's options)."""
        raise NotImplementedError

    def _build(self) -> None:
        """Build the solver once, at construction."""
        raise NotImplementedError

    def _solve(self, x: np.ndarray, refs: np.ndarray) -> SolveResult:
        raise NotImplementedError

    def _reset_warm_start(self) -> None:
        raise NotImplementedError

    def _warm_up(self) -> None:
        """One solve at hover before the first tick: CasADi and the solvers allocate their memory on the first call
        (a few ms), which must not land on the first tick of a flight. Leaves no plan and no warm start behind."""
        x = np.zeros(NX)
        refs = reference_horizon(Reference(np.zeros(4), np.zeros(4), np.zeros(4)), 0.0, self.times)
        self._solve(x, refs)
        self._reset_warm_start()

    # -------------------------------------------------------------------------------------- ladder
    def _hold_command(self, t: float, x: np.ndarray, reference: Reference) -> np.ndarray:
        if self._hold is not None:
            try:
                return np.asarray(self._hold.step(t, x, reference).u, dtype=float)
            except ControllerError:
                pass
        return np.zeros(NU)

    def _shifted_input(self) -> np.ndarray | None:
        """The input the plan in force planned for this tick (its age already advanced), or None if none covers it."""
        if self.plan is None:
            return None
        idx = math.floor(self.plan.age * self.period / self.h + 1e-9)
        if idx >= self.n:
            return None
        return self.plan.u[idx].copy()

    def step(self, t: float, x: np.ndarray, reference: Reference) -> ControlOutput:
        x = np.asarray(x, dtype=float)
        if not np.all(np.isfinite(x)):
            raise ControllerError(f"non-finite state: {x}")
        t0 = time.perf_counter()
        refs = reference_horizon(reference, float(x[11]), self.times)
        res = self._solve(x, refs)
        elapsed = time.perf_counter() - t0
        late = res.timed_out or elapsed > self.budget_s
        if self.plan is not None:
            self.plan.age += 1
        if res.converged and not late:
            assert res.u is not None  # a converged solve has a plan
            self.plan = Plan(res.u, 0)
            self.failures = 0
            status, u_plan, cost, age_out = "solved", res.u[0].copy(), res.cost, 0
        else:
            if late:
                self.overruns += 1
            if not res.converged:
                self.failures += 1
            kind = "overrun" if late else "failed"
            shifted = self._shifted_input() if self.failures <= self.max_shifted else None
            if shifted is not None:
                assert self.plan is not None  # a shifted input comes from the plan in force
                status, u_plan, age_out = f"{kind}_shifted", shifted, self.plan.age
            else:
                status, u_plan, age_out = f"{kind}_hold", self._hold_command(t, x, reference), 0
                self.plan = None
                if not res.converged:
                    self._reset_warm_start()  # the next tick solves from a cold start
            cost = math.nan
            if res.converged and res.u is not None:  # converged but late: the plan in force from the next tick on
                self.plan = Plan(res.u, 0)
                self.failures = 0
        self.counters[SolverStatus(status)] += 1
        u = u_plan
        clipped = not self.envelope.contains(u, 1e-12)
        if clipped:
            u = self.envelope.scale_into(u)
        report = SolverReport(SolverStatus(status), res.solver_status, res.iterations, time.perf_counter() - t0,
                              self.budget_s, age_out, self.failures, cost if math.isfinite(cost) else None, clipped)
        return ControlOutput(u=u, u_nominal=u_plan, cbf=None, error=tracking_error(x, reference), solver=report)


class IpoptNmpc(_LadderController):
    """`nmpc`: the paper's NMPC, multiple shooting with RK4, solved to convergence by IPOPT every tick."""

    name = "nmpc"

    opts: NmpcIpoptSettings

    @staticmethod
    def _variant_settings(settings: NmpcSettings) -> NmpcIpoptSettings:
        return settings.ipopt

    # -------------------------------------------------------------------------------------- NLP, built once
    def _build(self) -> None:
        s, n = self.opts, self.n
        lim = self.settings.state_limits
        use_env = s.input_bounds == "envelope"
        self.state_constraints = bool(s.state_constraints)
        F = rk4_function(self.model, self.h, s.substeps)
        x0 = ca.SX.sym("x0", NX)
        ref = ca.SX.sym("ref", NR, n)
        scale = ca.DM(self.u_scale.tolist())
        q = ca.DM(self.q.tolist())
        r_scaled = ca.DM((self.r * self.u_scale**2).tolist())  # u' R u in the scaled inputs
        a_env = ca.DM(self.envelope.A) @ ca.diag(scale)
        b_env = self.envelope.b
        w, lbw, ubw, g, lbg, ubg = [], [], [], [], [], []
        cost = 0
        lsq = []  # the cost's least-squares residuals (for the Gauss-Newton Hessian)
        xk = x0
        box = [-1.0] * NU if not use_env else [-ca.inf] * NU  # |u_i| <= box_i is |u_i / scale_i| <= 1
        phi_lim, theta_lim = math.radians(lim.phi_limit_deg), math.radians(lim.theta_limit_deg)
        for k in range(n):
            us = ca.SX.sym(f"u{k}", NU)
            xn = ca.SX.sym(f"x{k + 1}", NX)
            w += [us, xn]
            lbw += box
            ubw += [-b for b in box]
            lbw += [-ca.inf] * NX
            ubw += [ca.inf] * NX
            g.append(xn - F(xk, scale * us))
            lbg += [0.0] * NX
            ubg += [0.0] * NX
            if use_env:
                g.append(a_env @ us)
                lbg += [-ca.inf] * len(b_env)
                ubg += list(b_env)
            res = tracking_residual(xn, ref[:, k])
            cost += ca.sum1(q * res * res) + ca.sum1(r_scaled * us * us)
            lsq += [ca.sqrt(q) * res, ca.sqrt(r_scaled) * us]
            if self.state_constraints:
                sk = ca.SX.sym(f"s{k}")
                w.append(sk)
                lbw.append(0.0)
                ubw.append(ca.inf)
                g.append(ca.vertcat(xn[9] - sk, -xn[9] - sk, xn[10] - sk, -xn[10] - sk))
                lbg += [-ca.inf] * 4
                ubg += [phi_lim, phi_lim, theta_lim, theta_lim]
                cost += lim.slack_l1 * sk + lim.slack_l2 * sk * sk
                lsq.append(math.sqrt(lim.slack_l2) * sk)
            xk = xn
        self.stage_w = NU + NX + (1 if self.state_constraints else 0)
        self.stage_g = NX + (len(b_env) if use_env else 0) + (4 if self.state_constraints else 0)
        nlp = {"x": ca.vertcat(*w), "p": ca.vertcat(x0, ca.vec(ref)), "f": cost, "g": ca.vertcat(*g)}
        opts = {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": s.max_iter,
            "ipopt.tol": s.tol,
            "ipopt.acceptable_tol": s.acceptable_tol,
            "ipopt.acceptable_iter": 3,
            "ipopt.max_wall_time": self.budget_s,
            "ipopt.max_cpu_time": self.budget_s * 4.0,  # a backstop only: the wall-clock limit is the deadline
            "ipopt.linear_solver": "mumps",
        }
        if s.warm_start:
            opts.update({"ipopt.warm_start_init_point": "yes", "ipopt.warm_start_bound_push": 1e-6,
                         "ipopt.warm_start_slack_bound_push": 1e-6, "ipopt.warm_start_mult_bound_push": 1e-6,
                         "ipopt.mu_init": 1e-4})
        if s.hessian == "gauss-newton":
            # Generalised Gauss-Newton: the cost's own curvature J' J (of its least-squares residuals); the dynamics'
            # second derivatives are left out (they are what makes the exact Hessian expensive and indefinite).
            wv, pv = nlp["x"], nlp["p"]
            lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", nlp["g"].numel())
            jr = ca.jacobian(ca.vertcat(*lsq), wv)
            hess = ca.triu(lam_f * 2.0 * ca.mtimes(jr.T, jr))
            opts["hess_lag"] = ca.Function("nlp_hess_l", [wv, pv, lam_f, lam_g], [hess],
                                           ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        if s.jit:
            opts.update({"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O1"], "verbose": False}})
        self.solver = ca.nlpsol("nmpc", "ipopt", nlp, opts)
        self.lbw, self.ubw = np.array(lbw, dtype=float), np.array(ubw, dtype=float)
        self.lbg, self.ubg = np.array(lbg, dtype=float), np.array(ubg, dtype=float)
        self.n_w, self.n_g = len(lbw), len(lbg)

    # -------------------------------------------------------------------------------------- warm start
    def _reset_warm_start(self) -> None:
        self._w: np.ndarray | None = None  # primal guess (flat), or None: cold start from the current state
        self._lam_w: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._x_start: np.ndarray | None = None  # the state the guess's plan started from (node 0)

    def _cold_guess(self, x: np.ndarray) -> np.ndarray:
        w = np.zeros((self.n, self.stage_w))
        w[:, NU:NU + NX] = x
        return w.ravel()

    def _shifted_guess(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The previous solution moved one control period forward (primal interpolated, duals by nearest stage)."""
        n, sw = self.n, self.stage_w
        assert self._w is not None and self._lam_w is not None and self._lam_g is not None and self._x_start is not None
        w = self._w.reshape(n, sw)
        new = np.empty_like(w)
        new[:, :NU] = shift_inputs(w[:, :NU], self.period, self.h)
        new[:, NU:NU + NX] = shift_nodes(self._x_start, w[:, NU:NU + NX], self.period, self.h)
        if sw > NU + NX:
            new[:, NU + NX:] = shift_inputs(w[:, NU + NX:], self.period, self.h)
        stage = np.minimum(np.rint(np.arange(n) + self.period / self.h).astype(int), n - 1)
        lam_w = self._lam_w.reshape(n, sw)[stage].ravel()
        lam_g = self._lam_g.reshape(n, self.stage_g)[stage].ravel()
        return new.ravel(), lam_w, lam_g

    # -------------------------------------------------------------------------------------- one solve
    def _solve(self, x: np.ndarray, refs: np.ndarray) -> SolveResult:
        p = np.concatenate([x, refs.ravel()])  # ref is 8 x N column-major: one column per node
        args = {"p": p, "lbx": self.lbw, "ubx": self.ubw, "lbg": self.lbg, "ubg": self.ubg}
        if self.opts.warm_start and self._w is not None:
            w0, lam_w, lam_g = self._shifted_guess(x)
            args.update(x0=w0, lam_x0=lam_w, lam_g0=lam_g)
        else:
            args["x0"] = self._cold_guess(x)
        try:
            sol = self.solver(**args)
        except RuntimeError as exc:  # CasADi raises on evaluation errors (e.g. NaN in a function)
            self._reset_warm_start()
            return SolveResult(False, False, None, f"exception: {exc}"[:120], 0)
        stats = self.solver.stats()
        status = str(stats.get("return_status", ""))
        iters = int(stats.get("iter_count", 0))
        w = np.asarray(sol["x"], dtype=float).ravel()
        finite = bool(np.all(np.isfinite(w)))
        timed_out = status in ("Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded")
        converged = bool(stats.get("success", False)) and finite
        if finite and (converged or timed_out):
            # Keep the iterate as the next warm start (a timed-out one continues where it stopped).
            self._w = w
            self._lam_w = np.asarray(sol["lam_x"], dtype=float).ravel()
            self._lam_g = np.asarray(sol["lam_g"], dtype=float).ravel()
            self._x_start = x.copy()
        elif not converged:
            self._reset_warm_start()
        u = None
        if converged:
            u = w.reshape(self.n, self.stage_w)[:, :NU] * self.u_scale
        return SolveResult(converged, timed_out, u, status, iters, float(sol["f"]) if finite else math.nan)

    def predicted_states(self) -> np.ndarray | None:
        """x_1..x_N of the last kept iterate (N x 12), for plots and tests."""
        if self._w is None:
            return None
        return self._w.reshape(self.n, self.stage_w)[:, NU:NU + NX].copy()
