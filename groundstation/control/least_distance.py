"""The safety filter's QPs answered exactly, as least-distance problems solved by non-negative least squares.

In the scaled input z, with every row normalised (groundstation.control.hocbf), both of the filter's QPs are
Euclidean projections:
- the hard QP, min |z - z0|^2 s.t. C z >= d (barrier rows g z >= rhs; an envelope row a z <= b as -a z >= -b), is
  the projection of z0 onto that polyhedron;
- the relaxed QP, min |z - z0|^2 + sum w_i s_i^2 s.t. g_i z + s_i >= d_i and the envelope, is the projection of
  (z0, 0) onto a polyhedron in (z, t), t_i = sqrt(w_i) s_i: the rows g_i z + t_i / sqrt(w_i) >= d_i and the envelope
  (s_i >= 0 needs no row: a negative slack never lowers the objective, so the optimum has none).
With x = z - z0 each is a least-distance problem, min |x| s.t. G x >= h, which Lawson and Hanson ("Solving Least
Squares Problems", 1974, chapter 23) reduce to one non-negative least-squares problem: u = argmin_{u >= 0}
|E u - f| with E = [G'; h'] and f = (0, ..., 0, 1), r = E u - f. If r = 0, u is a Farkas certificate that the rows
cannot all hold (G' u = 0 and h' u = 1: 0 = u' G x >= u' h = 1 for any x that met them). Otherwise r_n = -|r|^2 < 0,
and lam = u / -r_n >= 0 with x = G' lam is the optimum: stationary, non-negative multipliers, and (NNLS's own
optimality conditions) feasible with complementary slackness. scipy's NNLS is an exact active-set method; here it
takes ~10-30 us, against OSQP's hundreds of ADMM iterations on the same QPs (the relaxed QP's slack weights span
1e3-1e5, which is what makes ADMM slow on it: docs/timing.md, "The active QP, exactly").

Each answer is then checked against every row of the QP, with z rebuilt as z0 + G' lam (exactly stationary), so
that only a point meeting the KKT conditions to 1e-9 (relative: tighter than OSQP's eps of 1e-8) is taken, and a
certificate only where it proves a conflict thicker than MIN_GAP. Before the NNLS the filter tries the previous
tick's active rows (`project_on`: a few products where the NNLS and its wrapper cost ~17 us on a 16-blimp fleet's
33 rows), checked by the same conditions. What fails a check (a QP at the edge of
feasibility, where x = -r / r_n divides by almost nothing) goes to OSQP, which stays the solver of every QP this
does not answer. Pure functions of arrays, tested against OSQP and quadprog (tests/unit/test_least_distance.py).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.optimize import nnls

TOLERANCE = 1e-9  # relative (to 1 + |d|): tighter than OSQP's eps (1e-8) at which the filter solves
MIN_GAP = 1e-6  # a conflict certified only when no z comes within ~this of meeting every row (1 / sum u): thinner
# ones are left to OSQP, which within its eps may call them solved (the sawtooth x8 flies some)


class Projection(NamedTuple):
    """The hard QP's answer: z, each given row's multiplier (>= 0; > 0 only where the row is tight), and which
    given rows are tight at z (within 1e-6 relative: what the filter reports as active)."""

    z: np.ndarray
    multipliers: np.ndarray
    tight: np.ndarray


class Conflict(NamedTuple):
    """A proof that the hard QP has no solution: the given rows' Farkas multipliers (u >= 0, C' u = 0, d' u >= 1)."""

    certificate: np.ndarray


class Relaxed(NamedTuple):
    """The relaxed QP's answer: z, each barrier row's slack, and each given row's multiplier."""

    z: np.ndarray
    slack: np.ndarray
    multipliers: np.ndarray


def least_distance(g: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, float]:
    """min |x| s.t. g x >= h, by NNLS (Lawson and Hanson): (u, r_n). When r_n < 0, lam = u / -r_n is the optimum's
    multipliers (x = g' lam); when r_n ~ 0, u is a candidate Farkas certificate (g' u = 0, h' u = 1). Unchecked:
    callers check. (NaN u when NNLS fails.)"""
    m, n = g.shape
    e = np.empty((n + 1, m))
    e[:n] = g.T
    e[n] = h
    f = np.zeros(n + 1)
    f[n] = 1.0
    try:
        u, _ = nnls(e, f)
    except (ValueError, RuntimeError):  # (non-finite rows, or its iteration cap)
        return np.full(m, np.nan), math.nan
    return u, float(h @ u) - 1.0  # r_n = -|E u - f|^2 at NNLS's optimum


def _multipliers(u: np.ndarray, r_n: float) -> np.ndarray | None:
    """The optimum's multipliers u / -r_n, or None when r_n does not make them finite."""
    if not r_n < 0.0:
        return None
    lam = u / -r_n
    return lam if np.isfinite(lam).all() else None


def _tight_where_held(margin: np.ndarray, lam: np.ndarray, tol: np.ndarray) -> bool:
    """Primal feasibility and complementary slackness: every margin >= -tol, and <= tol wherever lam > 0."""
    held = lam > 0.0
    return bool((margin >= -tol).all() and (margin[held] <= tol[held]).all())


def project(z0: np.ndarray, c: np.ndarray, d: np.ndarray, d_scale: np.ndarray,
            rows: np.ndarray) -> Projection | Conflict | None:
    """The hard QP min |z - z0|^2 s.t. C z >= d over `rows` (the bounded ones; `d_scale` = 1 + |d|): its checked
    answer, a checked certificate of its infeasibility, or None (OSQP decides)."""
    g, dr = c[rows], d[rows]
    u, r_n = least_distance(g, dr - g @ z0)
    lam = _multipliers(u, r_n)
    if lam is not None:
        z = z0 + g.T @ lam
        margin, scale = g @ z - dr, d_scale[rows]
        if _tight_where_held(margin, lam, TOLERANCE * scale):
            return Projection(z, lam, margin <= 1e-6 * scale)
    scale = float(u.sum())
    if np.isfinite(scale) and 1.0 <= scale <= 1.0 / MIN_GAP and dr @ u >= 1.0 - TOLERANCE \
            and np.abs(g.T @ u).max() <= TOLERANCE * scale:
        return Conflict(u)
    return None  # no certificate, or one of a conflict thinner than MIN_GAP (OSQP's tolerances decide those)


def project_on(z0: np.ndarray, c: np.ndarray, d: np.ndarray, d_scale: np.ndarray, rows: np.ndarray,
               held: np.ndarray) -> Projection | None:
    """The hard QP's answer if the rows `held` (a few of `rows`, sorted) are its active set, else None: the point
    z = z0 + C_H' lam with C_H C_H' lam = d_H - C_H z0 is the optimum when it meets every row of `rows` and lam >= 0
    (the KKT conditions; the held rows are tight by construction). A flight's active set rarely changes from one
    tick to the next, so `project`'s NNLS is mostly not needed: this is the previous tick's set, checked (~5 us
    against ~17 us for `project` on a 16-blimp fleet's 33 rows)."""
    g = c[held]
    lam = d[held] - g @ z0
    if len(held) > 1:  # (one row is a unit vector: C_H C_H' = 1)
        try:
            lam = np.linalg.solve(g @ g.T, lam)
        except np.linalg.LinAlgError:  # dependent rows: no unique multipliers; `project` decides
            return None
    if not lam.min() >= 0.0:
        return None
    z = z0 + lam @ g
    margin = c[rows] @ z - d[rows]
    scale = d_scale[rows]
    if not (margin >= -TOLERANCE * scale).all():  # a row broken (or NaN): not the optimum
        return None
    multipliers = np.zeros(len(rows))
    multipliers[np.searchsorted(rows, held)] = lam
    return Projection(z, multipliers, margin <= 1e-6 * scale)


def relax(z0: np.ndarray, c: np.ndarray, d: np.ndarray, d_scale: np.ndarray, n_rows: int, weights: np.ndarray,
          rows: np.ndarray) -> Relaxed | None:
    """The relaxed QP (a slack s_i >= 0 on each barrier row, index < n_rows, weighing w_i s_i^2; the envelope rows,
    index >= n_rows, hard) over `rows` (the bounded ones, barrier rows first): its checked answer, or None."""
    barrier = rows[rows < n_rows]
    k = len(barrier)
    g = np.zeros((len(rows), 4 + k))
    g[:, :4] = c[rows]
    root_w = np.sqrt(weights[barrier])
    g[np.arange(k), 4 + np.arange(k)] = 1.0 / root_w
    dr = d[rows]
    lam = _multipliers(*least_distance(g, dr - g[:, :4] @ z0))
    if lam is None:  # (the relaxed QP always has a solution when the envelope has one)
        return None
    x = g.T @ lam
    z = z0 + x[:4]
    s = x[4:] / root_w  # = lam_i / w_i
    margin = g[:, :4] @ z - dr
    margin[:k] += s
    if not _tight_where_held(margin, lam, TOLERANCE * d_scale[rows]):
        return None
    slack = np.zeros(n_rows)
    slack[barrier] = s
    return Relaxed(z, slack, lam)
