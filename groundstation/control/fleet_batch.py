"""The fleet's FBL + HOCBF step as one batch: every blimp's nominal command and barrier rows in one numpy pass over
the blimp axis, then the QPs of the blimps whose nominal command violates a row solved back to back.

`FblCbfController.step` for one blimp is a few hundred small numpy calls and plain-float loops (the model's output
dynamics, the tracking error, the separation rows and swerve, the FBL solve, the attitude and room rows, the
feasibility test): ~1 us of dispatch each, so N blimps pay N times a fixed cost. Here the same arithmetic runs once
on (N, ...) arrays: the output dynamics (a, b, eta_dot) of every blimp, every pair's separation row and swerve,
every blimp's FBL command (one batched `np.linalg.solve`), every attitude and room row, and the feasibility of every
nominal command. The blimps whose nominal command satisfies every row and the envelope are done ("inactive", as
`HocbfFilter.filter` says); the others' QPs are solved one after another by their own `HocbfFilter` (its OSQP
problems, warm starts and fallbacks unchanged), all of them back to back before any report is finished. The result
per blimp is what `step` returns, tested equal to it (tests/unit/test_fleet_batch.py: random states and fleets; the
nominal commands and rows to 1e-12, a QP's answer to OSQP's own spread).

A blimp that cannot be batched with the others (another controller kind, an injected fault, other parameters) is
stepped on its own; a blimp whose state makes the step fail (non-finite, gimbal lock, a singular B) gets its own
ControllerError, and a blimp whose QP raises gets that exception (its pilot aborts it), the others their commands.
Should the batch itself raise, every blimp is stepped on its own (its filter's counters put back first, so that no QP
is counted twice).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np

from groundstation.control.base import CbfReport, Controller, ControllerError, ControlOutput
from groundstation.control.fbl import MIN_COS
from groundstation.control.fbl_cbf import FblCbfController
from groundstation.control.hocbf import angle_barrier
from groundstation.control.room import ROW_PREFIX as ROOM_PREFIX
from groundstation.control.separation import CONTACT, PRESS_MPS2
from groundstation.control.separation import ROW_PREFIX as SEP_PREFIX
from groundstation.model import OUTPUT_ROWS, BatchModel
from groundstation.records import CbfStatus
from groundstation.rotations import GIMBAL_LOCK_MARGIN
from groundstation.trajectory import Reference

_ROWS = list(OUTPUT_ROWS)
_TWO_PI = 2.0 * math.pi
_INF = 1e30  # OSQP's infinity, as HocbfFilter pads its unused rows
StepResult = ControlOutput | Exception
"""A blimp's step: its output, or what its own step raised (ControllerError: the pilot's usual failure path)."""


@dataclass(frozen=True)
class StepRequest:
    """One blimp's step: its controller, the trajectory time, its estimated state and its reference."""

    controller: Controller
    t: float
    x: np.ndarray
    reference: Reference


def step_alone(request: StepRequest) -> StepResult:
    """The blimp's own `controller.step`, its exception as the result."""
    try:
        return request.controller.step(request.t, request.x, request.reference)
    except Exception as exc:  # the pilot decides: ControllerError -> its failure path, anything else -> abort
        return exc


def _wrap_pi(a: np.ndarray) -> np.ndarray:
    """wrap_pi elementwise (the kernel's arithmetic): into (-pi, pi]."""
    w = np.fmod(a + math.pi, _TWO_PI)
    return np.where(w <= 0.0, w + _TWO_PI, w) - math.pi


class FleetBatch:
    """`step` for a fleet of FblCbfControllers of one vehicle model and one set of settings (the first one seen)."""

    def __init__(self, template: FblCbfController) -> None:
        fbl, flt = template.fbl, template.filter
        self.params = fbl.model.params
        self.model = BatchModel(fbl.model)
        self.k_pos, self.k_att = fbl.model.K[:3], fbl.model.K[3:]
        self.k1, self.k2 = fbl.k1, fbl.k2
        self.cbf = flt.settings
        self.names = list(flt.names)
        self.limits = np.array([flt.limits[n] for n in self.names])
        self.envelope = flt.envelope
        self.room = template.room
        sep = template.separation
        self.sep_key = None if sep is None else _separation_key(sep)
        self._accepted: dict[int, object] = {}  # id -> controller (held, so the id is not reused)

    # ------------------------------------------------------------------------------------------- who
    def accepts(self, controller: object) -> bool:
        """Whether `controller` steps like the template (checked once per controller object)."""
        if id(controller) in self._accepted:
            return True
        if type(controller) is not FblCbfController:
            return False
        c, env = controller, self.envelope
        same = (c.fbl.model.params == self.params and np.array_equal(c.fbl.k1, self.k1)
                and np.array_equal(c.fbl.k2, self.k2) and c.filter.settings == self.cbf
                and list(c.filter.names) == self.names
                and (c.filter.envelope is None) == (env is None)
                and (env is None or (np.array_equal(c.filter.envelope.A, env.A)  # type: ignore[union-attr]
                                     and np.array_equal(c.filter.envelope.b, env.b)))  # type: ignore[union-attr]
                and _room_key(c.room) == _room_key(self.room)
                and (c.separation is None or self.sep_key is None or _separation_key(c.separation) == self.sep_key))
        if same and c.separation is not None and self.sep_key is None:
            self.sep_key = _separation_key(c.separation)
        if same:
            self._accepted[id(controller)] = controller
        return same

    # ------------------------------------------------------------------------------------------- step
    def step(self, requests: Sequence[StepRequest]) -> list[StepResult]:
        """Every request's step result, in order; never raises (see the module docstring)."""
        results: list[StepResult | None] = [None] * len(requests)
        batched = [i for i, r in enumerate(requests) if self.accepts(r.controller)]
        alone = set(range(len(requests))).difference(batched)
        for i in sorted(alone):
            results[i] = step_alone(requests[i])
        if batched:
            filters = [cast(FblCbfController, requests[i].controller).filter for i in batched]
            counted = [f.tallies() for f in filters]
            try:
                for i, out in zip(batched, self._batch([requests[i] for i in batched])):
                    results[i] = out
            except Exception:  # a bug of the batch must not take the fleet down: every blimp on its own, its
                for f, tallies in zip(filters, counted):  # counters as if the batch had not run
                    f.restore_tallies(tallies)
                for i in batched:
                    results[i] = step_alone(requests[i])
        return [r if r is not None else ControllerError("no result") for r in results]

    def _batch(self, requests: Sequence[StepRequest]) -> list[StepResult]:
        t0 = time.perf_counter()
        x = np.array([r.x for r in requests], dtype=float)
        failures = self._failures(x)
        if failures:  # computed on a level hover state instead, and their results dropped
            x[list(failures)] = 0.0
        y = np.array([r.reference.y for r in requests], dtype=float)
        y_dot = np.array([r.reference.y_dot for r in requests], dtype=float)
        y_ddot = np.array([r.reference.y_ddot for r in requests], dtype=float)
        a, b, eta_dot = self._output_dynamics(x)
        controllers = [cast(FblCbfController, r.controller) for r in requests]
        seps = [c.separation if c.separation is not None and c.separation.count else None for c in controllers]
        e = x[:, [6, 7, 8, 11]] - y
        e[:, 3] = _wrap_pi(e[:, 3])
        q = self._virtual_input(e, eta_dot[:, _ROWS] - y_dot, y_ddot, seps)
        pairs = _Pairs.gather(seps)
        if pairs is not None:
            self._separation(pairs, x, eta_dot, a, b, q)
        u_nom = self._fbl(x, q, a, b, failures)
        parts = [self._attitude(x, y, y_dot, y_ddot, a, b, eta_dot, controllers)]
        names = [list(self.names) for _ in controllers]
        if self.room is not None:
            parts.append(self._room(x, eta_dot, a, b))
            room_names = [ROOM_PREFIX + w.name for w in self.room.walls]
            for row in names:
                row.extend(room_names)
        if pairs is not None:
            parts.append(pairs.padded(len(controllers), names))
        lg, rhs, h, psi = (np.concatenate(arrays, axis=1) for arrays in zip(*parts))
        rows = _FleetRows(lg, rhs, h, psi, names)
        return self._filter(controllers, u_nom, rows, e, failures, time.perf_counter() - t0)

    def _failures(self, x: np.ndarray) -> dict[int, Exception]:
        """The blimps whose state the step cannot take, with the ControllerError their own step would raise."""
        out: dict[int, Exception] = {}
        finite = np.isfinite(x).all(axis=1)
        cos_theta, cos_phi = np.abs(np.cos(x[:, 10])), np.abs(np.cos(x[:, 9]))
        for i in np.flatnonzero(~finite | (cos_theta < GIMBAL_LOCK_MARGIN) | (cos_phi < MIN_COS)).tolist():
            if not finite[i]:
                out[i] = ControllerError(f"non-finite state: {x[i]}")
            elif cos_theta[i] < GIMBAL_LOCK_MARGIN:
                out[i] = ControllerError(f"pitch {math.degrees(x[i, 10]):.6f} deg is at +-90 deg: Euler rates are "
                                         "singular")
            else:
                out[i] = ControllerError(f"B(x) is singular at phi = {math.degrees(x[i, 9]):.4f} deg (Theorem 1 "
                                         "excludes +-90 deg)")
        return out

    def _output_dynamics(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(a (N, 6), b (N, 6, 4), eta_dot (N, 6)) of `BlimpModel.output_dynamics`, for every blimp at once."""
        n = len(x)
        drift = self.model.derivative(x, np.zeros((n, 4)))
        sf, cf, st, ct = np.sin(x[:, 9]), np.cos(x[:, 9]), np.sin(x[:, 10]), np.cos(x[:, 10])
        sp, cp = np.sin(x[:, 11]), np.cos(x[:, 11])
        r = np.empty((n, 3, 3))
        r[:, 0, 0], r[:, 0, 1], r[:, 0, 2] = cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st
        r[:, 1, 0], r[:, 1, 1], r[:, 1, 2] = sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf
        r[:, 2, 0], r[:, 2, 1], r[:, 2, 2] = -st, ct * sf, ct * cf
        tt, sec = st / ct, 1.0 / ct
        t = np.zeros((n, 3, 3))
        t[:, 0, 0], t[:, 0, 1], t[:, 0, 2] = 1.0, sf * tt, cf * tt
        t[:, 1, 1], t[:, 1, 2] = cf, -sf
        t[:, 2, 1], t[:, 2, 2] = sf / ct, cf / ct
        pd, td, sec2 = drift[:, 9], drift[:, 10], sec * sec
        t_dot = np.zeros((n, 3, 3))  # euler_rate_matrix_dot: d_phi * phi_dot + d_theta * theta_dot
        t_dot[:, 0, 1], t_dot[:, 0, 2] = cf * tt * pd + sf * sec2 * td, -sf * tt * pd + cf * sec2 * td
        t_dot[:, 1, 1], t_dot[:, 1, 2] = -sf * pd + 0.0 * td, -cf * pd + 0.0 * td
        t_dot[:, 2, 1] = cf / ct * pd + sf * st * sec2 * td
        t_dot[:, 2, 2] = -sf / ct * pd + cf * st * sec2 * td
        v, w = x[:, 0:3], x[:, 3:6]
        wxv = np.stack([w[:, 1] * v[:, 2] - w[:, 2] * v[:, 1], w[:, 2] * v[:, 0] - w[:, 0] * v[:, 2],
                        w[:, 0] * v[:, 1] - w[:, 1] * v[:, 0]], axis=1)
        a = np.empty((n, 6))
        a[:, :3] = np.matmul(r, (drift[:, :3] + wxv)[:, :, None])[:, :, 0]
        a[:, 3:] = np.matmul(t, drift[:, 3:6, None])[:, :, 0] + np.matmul(t_dot, w[:, :, None])[:, :, 0]
        b = np.empty((n, 6, 4))
        b[:, :3] = np.matmul(r, self.k_pos)
        b[:, 3:] = np.matmul(t, self.k_att)
        return a, b, drift[:, 6:12]

    def _virtual_input(self, e: np.ndarray, e_dot: np.ndarray, y_ddot: np.ndarray,
                       seps: list) -> np.ndarray:
        """q = -k1 e - k2 e_dot + yd_ddot, the position error saturated at the error limit for blimps with
        neighbours (FeedbackLinearization.virtual_input)."""
        limited = [i for i, s in enumerate(seps) if s is not None]
        e_pull = e
        if limited:
            e_pull = e.copy()
            sub = e[limited]
            norm = np.sqrt(sub[:, 0] * sub[:, 0] + sub[:, 1] * sub[:, 1] + sub[:, 2] * sub[:, 2])
            limit = np.array([seps[i].error_limit for i in limited])
            factor = np.where(norm > limit, limit / np.where(norm > 0, norm, 1.0), 1.0)
            e_pull[limited, :3] = sub[:, :3] * factor[:, None]
        return -self.k1 * e_pull - self.k2 * e_dot + y_ddot

    def _separation(self, pairs: _Pairs, x: np.ndarray, eta_dot: np.ndarray, a: np.ndarray, b: np.ndarray,
                    q: np.ndarray) -> None:
        """Every pair's row (into `pairs`) and every blimp's swerve (added to its q), as SeparationBarrier.evaluate."""
        o = pairs.owner
        r = x[o, 6:9] - pairs.position
        w = eta_dot[o, 0:3] - pairs.velocity
        s = pairs.settings
        d, g1, g2 = s[:, 0], s[:, 1], s[:, 2]
        rr = r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1] + r[:, 2] * r[:, 2]
        h = rr - d * d
        rw = r[:, 0] * w[:, 0] + r[:, 1] * w[:, 1] + r[:, 2] * w[:, 2]
        h_dot = 2.0 * rw
        k = 2.0 * (w[:, 0] * w[:, 0] + w[:, 1] * w[:, 1] + w[:, 2] * w[:, 2]) + (g1 + g2) * h_dot + g1 * g2 * h
        ap = a[o, :3]
        pairs.rhs = -s[:, 3] * k - 2.0 * (r[:, 0] * ap[:, 0] + r[:, 1] * ap[:, 1] + r[:, 2] * ap[:, 2])
        pairs.h, pairs.psi = h, h_dot + g1 * h
        bp = b[o, :3]
        pairs.lg = 2.0 * (r[:, 0, None] * bp[:, 0] + r[:, 1, None] * bp[:, 1] + r[:, 2, None] * bp[:, 2])
        _swerve(pairs, r, rw, rr, q)

    def _fbl(self, x: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray,
             failures: dict[int, Exception]) -> np.ndarray:
        """u = B(x)^-1 (q - A(x)) for every blimp (one batched solve; a singular one fails alone)."""
        bb, rhs = b[:, _ROWS], (q - a[:, _ROWS])[:, :, None]
        try:
            return np.linalg.solve(bb, rhs)[:, :, 0]
        except np.linalg.LinAlgError:
            u = np.zeros((len(x), 4))
            for i in range(len(x)):
                try:
                    u[i] = np.linalg.solve(bb[i], rhs[i, :, 0])
                except np.linalg.LinAlgError as exc:
                    failures.setdefault(i, ControllerError(f"B(x) is singular: {exc}"))
            return u

    def _attitude(self, x: np.ndarray, y: np.ndarray, y_dot: np.ndarray, y_ddot: np.ndarray, a: np.ndarray,
                  b: np.ndarray, eta_dot: np.ndarray, controllers: Sequence[FblCbfController]
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(lg (N, rows, 4), rhs, h, psi (N, rows)) of HocbfFilter.rows: roll, pitch (and yaw error)."""
        cols = []
        for name in self.names:
            if name == "cbf_phi":
                cols.append((x[:, 9], eta_dot[:, 3], a[:, 3], b[:, 3]))
            elif name == "cbf_theta":
                cols.append((x[:, 10], eta_dot[:, 4], a[:, 4], b[:, 4]))
            else:
                cols.append((_wrap_pi(x[:, 11] - y[:, 3]), eta_dot[:, 5] - y_dot[:, 3], a[:, 5] - y_ddot[:, 3], b[:, 5]))
        gamma = np.array([[c.filter.gamma[n] for n in self.names] for c in controllers])
        yv = np.stack([c[0] for c in cols], axis=1)
        yd = np.stack([c[1] for c in cols], axis=1)
        cc = np.stack([c[2] for c in cols], axis=1)
        dd = np.stack([c[3] for c in cols], axis=1)
        g1, rhs, h, psi = angle_barrier(yv, yd, cc, self.limits, gamma, self.cbf.barrier == "quartic")
        return g1[:, :, None] * dd, rhs, h, psi

    def _room(self, x: np.ndarray, eta_dot: np.ndarray, a: np.ndarray, b: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(lg (N, 6, 4), rhs, h, psi (N, 6)) of RoomBarrier.rows for every blimp."""
        room = self.room
        assert room is not None
        lg, rhs, h, psi = [], [], [], []
        for wall, (g1, g2) in zip(room.walls, room.gammas):
            i, s = wall.axis, wall.sign
            hw = s * (x[:, 6 + i] - wall.bound) - room.radius
            hd = s * eta_dot[:, i]
            rhs.append(-s * a[:, i] - (g1 + g2) * hd - g1 * g2 * hw)
            lg.append(s * b[:, i])
            h.append(hw)
            psi.append(hd + g1 * hw)
        return np.stack(lg, axis=1), np.stack(rhs, axis=1), np.stack(h, axis=1), np.stack(psi, axis=1)

    def _filter(self, controllers: Sequence[FblCbfController], u_nom: np.ndarray, rows: _FleetRows, e: np.ndarray,
                failures: dict[int, Exception], batch_s: float) -> list[StepResult]:
        """Every blimp's nominal command where it satisfies all its rows and the envelope (one test for the fleet;
        a blimp's unused separation rows are zero rows with no lower bound), else its own QP: the QPs back to back,
        the reports' h and psi by name filled in after the last one."""
        env = self.envelope
        feasible = (np.matmul(rows.lg, u_nom[:, :, None])[:, :, 0] >= rows.rhs).all(axis=1)
        if env is not None:
            feasible &= (u_nom @ env.A.T <= env.b).all(axis=1)
        barriers: list[dict[str, float]] = [{} for _ in controllers]
        psis: list[dict[str, float]] = [{} for _ in controllers]
        solved: dict[int, tuple[np.ndarray, CbfReport]] = {}
        for i in np.flatnonzero(~feasible).tolist():
            if i in failures:
                continue
            given = len(rows.names[i])
            try:  # a blimp's QP that raises fails that blimp alone (its pilot aborts it)
                solved[i] = controllers[i].filter.solve_active(u_nom[i], rows.lg[i, :given], rows.rhs[i, :given],
                                                               list(rows.names[i]), barriers[i], psis[i],
                                                               time.perf_counter())
            except Exception as exc:
                failures[i] = exc
        h_all, psi_all, inactive_s = rows.h.tolist(), rows.psi.tolist(), batch_s / len(controllers)
        out: list[StepResult] = []
        for i, c in enumerate(controllers):
            if i in failures:
                out.append(failures[i])
                continue
            names, barrier, psi = rows.names[i], barriers[i], psis[i]
            barrier.update(zip(names, h_all[i]))
            psi.update(zip(names, psi_all[i]))
            if i in solved:
                u, report = solved[i]
                out.append(ControlOutput(u=u, u_nominal=u_nom[i], cbf=report, error=e[i]))
                continue
            c.filter.counters[CbfStatus.INACTIVE] += 1
            report = CbfReport(CbfStatus.INACTIVE, (), barrier, psi, solve_time_s=inactive_s)
            out.append(ControlOutput(u=u_nom[i].copy(), u_nominal=u_nom[i], cbf=report, error=e[i]))
        return out


@dataclass
class _Pairs:
    """Every (blimp, neighbour) pair of the batch: the owner's index, the neighbour's id, position and velocity,
    the owner's barrier settings (d, gamma_1, gamma_2, share, swerve radius, gain, push, capacity); then their rows."""

    owner: np.ndarray
    ids: list[str]
    position: np.ndarray
    velocity: np.ndarray
    settings: np.ndarray
    rhs: np.ndarray | None = None
    h: np.ndarray | None = None
    psi: np.ndarray | None = None
    lg: np.ndarray | None = None
    swerve: np.ndarray | None = None

    @classmethod
    def gather(cls, seps: list) -> _Pairs | None:
        owner, ids, pos, vel, settings = [], [], [], [], []
        for i, sep in enumerate(seps):
            if sep is None:
                continue
            for (nid, p, v), (d, share) in zip(sep.neighbours, sep.distances):  # d: with the neighbour's margin
                owner.append(i)
                ids.append(nid)
                pos.append(p)
                vel.append(v)
                settings.append((d, sep.gamma_1, sep.gamma_2, share, sep.swerve_radius, sep.swerve_gain,
                                 sep.swerve_push, sep.capacity))
        if not owner:
            return None
        return cls(np.array(owner, dtype=np.intp), ids, np.array(pos, dtype=float), np.array(vel, dtype=float),
                   np.array(settings, dtype=float))

    def padded(self, n: int, names: list[list[str]]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(lg (n, capacity, 4), rhs, h, psi (n, capacity)): each blimp's rows sorted by h (stable, as
        SeparationBarrier.evaluate's sort), at most its capacity, then zero rows with no lower bound; their names
        appended to `names`."""
        assert self.h is not None and self.lg is not None and self.rhs is not None and self.psi is not None
        order = np.lexsort((self.h, self.owner))
        owners = self.owner[order]
        rank = np.arange(len(order)) - np.searchsorted(owners, owners, side="left")
        keep = rank < self.settings[order, 7]
        kept, owners, rank = order[keep], owners[keep], rank[keep]
        width = int(self.settings[:, 7].max())
        lg, rhs = np.zeros((n, width, 4)), np.full((n, width), -_INF)
        h, psi = np.zeros((n, width)), np.zeros((n, width))
        lg[owners, rank], rhs[owners, rank] = self.lg[kept], self.rhs[kept]
        h[owners, rank], psi[owners, rank] = self.h[kept], self.psi[kept]
        ids = self.ids
        for o, k in zip(owners.tolist(), kept.tolist()):
            names[o].append(SEP_PREFIX + ids[k])
        return lg, rhs, h, psi


def _swerve(pairs: _Pairs, r: np.ndarray, rw: np.ndarray, rr: np.ndarray, q: np.ndarray) -> None:
    """SeparationBarrier.evaluate's swerve for every pair, summed per owner into its q (q before the swerve)."""
    o, s = pairs.owner, pairs.settings
    d, radius, gain, push = s[:, 0], s[:, 4], s[:, 5], s[:, 6]
    dist = np.sqrt(rr)
    horizontal = np.hypot(r[:, 0], r[:, 1])
    near = (dist < radius) & (horizontal >= 1e-9)
    if not near.any():
        return
    safe_dist = np.where(near, dist, 1.0)
    closing = -rw / safe_dist
    drive = gain * np.maximum(closing, 0.0) * np.minimum(1.0, (radius - dist) / np.maximum(radius - d, 1e-3))
    qo = q[o]
    pressing = np.minimum(1.0, np.maximum(-(r[:, 0] * qo[:, 0] + r[:, 1] * qo[:, 1] + r[:, 2] * qo[:, 2])
                                          / (safe_dist * PRESS_MPS2), 0.0))
    contact = dist < CONTACT * d
    drive = np.where(contact, drive + push * np.minimum(1.0, (CONTACT * d - dist) / ((CONTACT - 1.0) * d)) * pressing,
                     drive)
    acting = near & (drive > 0.0)
    if not acting.any():
        return
    safe_h = np.where(acting, horizontal, 1.0)
    sx = np.zeros(len(q))
    sy = np.zeros(len(q))
    np.add.at(sx, o[acting], (drive * r[:, 1] / safe_h)[acting])
    np.add.at(sy, o[acting], -(drive * r[:, 0] / safe_h)[acting])
    swerved = np.zeros(len(q), dtype=bool)
    swerved[o[acting]] = True
    q[swerved, 0] += sx[swerved]
    q[swerved, 1] += sy[swerved]


@dataclass(frozen=True)
class _FleetRows:
    """Every blimp's rows in its QP's order (attitude, room, separation nearest first, then unused separation rows:
    zero, no lower bound): lg (N, rows, 4), rhs, h, psi (N, rows), and each blimp's row names (its rows in use)."""

    lg: np.ndarray
    rhs: np.ndarray
    h: np.ndarray
    psi: np.ndarray
    names: list[list[str]]


def _room_key(room: object) -> tuple | None:
    if room is None:
        return None
    return (room.walls, room.radius, room.gammas)  # type: ignore[attr-defined]


def _separation_key(sep: object) -> tuple:
    return tuple(getattr(sep, k) for k in ("d", "gamma_1", "gamma_2", "share", "swerve_gain", "swerve_radius",
                                           "swerve_push", "error_limit"))
