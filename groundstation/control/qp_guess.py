"""The safety filter's QPs answered from a guessed active set, when the guess provably is the answer.

The filter's hard QP (groundstation.control.hocbf) lives in the scaled input z, with every barrier row
normalised: all its constraints read C z >= d (a barrier row g z >= rhs; an envelope row a z <= b as -a z >= -b),
and it is the Euclidean projection of z_nom onto that polyhedron. It is strictly convex, so a point that meets its
KKT conditions is its unique optimum: guess which constraints hold with equality (a flight's change rarely
between ticks: the previous tick's), solve the small linear system that equality makes, and check the rest. What
passes is the QP's answer to the solver's accuracy and better (1e-9 relative); what fails goes to OSQP, which
stays the solver of every QP no guess answers. The second check decides whether the hard QP has a solution at
all (Farkas, exactly), so an infeasible tick skips OSQP's ~850 iterations of proving it. The third answers the
relaxed QP (a slack s_i >= 0 per barrier row, w_i s_i^2 in the objective) from the rows the previous relaxed
answer held, or those of this tick's conflict, by its own KKT conditions (OSQP takes ~550 iterations on it, up to
its cap of 4,000: its slack weights span 1e3-1e5).

Pure functions of arrays (no state: the filter keeps the guesses), tested against OSQP and quadprog
(tests/unit/test_hocbf.py).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.optimize import nnls

TOLERANCE = 1e-9  # relative (to 1 + |d|): tighter than OSQP's eps (1e-8) at which the filter solves
MIN_GAP = 1e-6  # a conflict certified only when no z comes within ~this of meeting every row (1 / sum y): thinner
# ones are left to OSQP, which within its eps may call them solved (the sawtooth x8 flies some)


def projection(z0: np.ndarray, c: np.ndarray, d: np.ndarray, d_scale: np.ndarray,
               rows: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The hard QP's answer if `rows` are its active constraints: (z, the rows tight at z as `_active` counts them
    (1e-6), the multipliers of `rows`); else None. `d_scale` = 1 + |d|.

    z = z0 + C_S' lam with C_S C_S' lam = d_S - C_S z0 holds the rows S with equality; it is the optimum when it
    meets every other row and lam >= 0 (KKT; complementary slackness is checked too for S of two rows or more,
    against an ill-conditioned solve)."""
    g = c[rows]
    lam = d[rows] - g @ z0
    if len(rows) > 1:  # (one row is a unit vector: C_S C_S' = 1)
        try:
            lam = np.linalg.solve(g @ g.T, lam)
        except np.linalg.LinAlgError:  # dependent rows: no unique multipliers; OSQP decides
            return None
    if lam.min() < -TOLERANCE:
        return None
    z = z0 + lam @ g
    slack = c @ z - d
    if not (slack >= -TOLERANCE * d_scale).all():  # a row broken (or NaN): not the optimum
        return None
    if len(rows) > 1 and (np.abs(slack[rows]) > TOLERANCE * d_scale[rows]).any():
        return None  # a held row not tight: complementary slackness fails
    return z, slack <= 1e-6 * d_scale, lam


def conflict(c: np.ndarray, d: np.ndarray, rows: list[int]) -> list[int] | None:
    """The rows of `rows` that cannot all hold, when C z >= d over `rows` has no solution; None when it has one.

    Farkas' lemma: the system has no solution if and only if some y >= 0 has C_S' y = 0 and d_S' y = 1 (then
    0 = (C_S' y)' z = y' C_S z >= y' d_S = 1 for any z that met them: a contradiction). Non-negative least squares
    on [C_S'; d_S'] y = [0; 1] (scipy's NNLS, an exact active-set method: ~5-10 us here) finds such a y when there
    is one, with a residual of zero; it is then checked. Its rows with y > 0 are the conflict (a first guess of
    the rows the relaxed QP gives slack to, or holds at the envelope)."""
    if len(rows) < 2:
        return None
    m = c[rows]
    a = np.vstack([m.T, d[rows]])
    target = np.zeros(a.shape[0])
    target[-1] = 1.0
    try:
        y, _ = nnls(a, target)
    except (ValueError, RuntimeError):  # (non-finite rows, or its iteration cap)
        return None
    scale = float(y.sum())
    if not (np.isfinite(y).all() and 1.0 <= scale <= 1.0 / MIN_GAP and d[rows] @ y >= 1.0 - TOLERANCE
            and np.abs(m.T @ y).max() <= TOLERANCE * scale):
        return None  # no certificate, or one of a conflict thinner than MIN_GAP (OSQP's tolerances decide those)
    return [rows[i] for i in np.flatnonzero(y > 1e-12 * scale).tolist()]


class RelaxedAnswer(NamedTuple):
    """`relaxed`'s answer: z, every barrier row's slack, OSQP's dual of its relaxed problem there (`soft_dual`),
    and the rows it gave slack to and held (the next tick's guess)."""

    z: np.ndarray
    slack: np.ndarray
    dual: np.ndarray
    rows: list[int]


def relaxed(z0: np.ndarray, c: np.ndarray, d: np.ndarray, d_scale: np.ndarray, n_rows: int, weights: np.ndarray,
            slacked: list[int], held: list[int], steps: int = 4) -> RelaxedAnswer | None:
    """The relaxed QP's answer if `slacked` (barrier rows, index < n_rows) are the rows given slack and `held`
    (envelope rows, index >= n_rows) the envelope rows active, or sets a few steps from them; else None.

    With s_i = d_i - g_i z on the slacked rows the objective is |z - z0|^2 + sum w_i (d_i - g_i z)^2, strictly
    convex in z (H = 2 I + 2 sum w_i g_i g_i'), and the held rows are equalities: z solves H z - C_E' nu = r,
    C_E z = d_E (r = 2 z0 + 2 sum w_i d_i g_i; least squares, so that an envelope vertex where more facets meet than
    z has dimensions still gives its unique z). It is the optimum when its slacks are >= 0, every other barrier
    row holds without one, the envelope holds, and some nu >= 0 makes C_E' nu = H z - r (found by NNLS, as
    `conflict` finds y): the KKT conditions of the QP in (z, s). When they fail, the sets are mended as an
    active-set method would (a row given slack it does not need leaves, a broken barrier row gets slack, a broken
    envelope row is held, a held one pulling the wrong way is let go) and tried again, `steps` times at most: the
    answer is only ever taken where the KKT conditions hold, so the steps are a search, never an approximation."""
    tol = TOLERANCE * d_scale
    for _ in range(steps):
        found = _relaxed_point(z0, c, d, d_scale, weights, slacked, held)
        if found is None:
            return None
        z, nu, pulls_wrong = found
        margin = c @ z - d  # barrier rows: g z - d (-s on the slacked ones); envelope rows: b - a z
        needless = [i for i in slacked if -margin[i] < -tol[i]]
        others = np.ones(len(d), dtype=bool)
        others[slacked] = False
        broken = np.flatnonzero(others & (margin < -tol)).tolist()
        if not (pulls_wrong or needless or broken):
            slack = np.zeros(n_rows)
            slack[slacked] = -margin[slacked]
            return RelaxedAnswer(z, slack, soft_dual(weights, slack, held, nu, n_rows, len(d) - n_rows), slacked + held)
        slacked = sorted(set(slacked).difference(needless).union(i for i in broken if i < n_rows))
        held = sorted(set(held).difference(pulls_wrong).union(i for i in broken if i >= n_rows))
    return None


def _relaxed_point(z0: np.ndarray, c: np.ndarray, d: np.ndarray, d_scale: np.ndarray, weights: np.ndarray,
                   slacked: list[int], held: list[int]) -> tuple[np.ndarray, np.ndarray, list[int]] | None:
    """`relaxed`'s z for these sets, the held rows' multipliers (NNLS) and the held rows that pull the wrong way
    (a negative least-squares multiplier, when NNLS finds no exact non-negative one); None when z is not finite
    or the held rows do not meet in one point."""
    g, w, dp = c[slacked], weights[slacked], d[slacked]
    h = 2.0 * np.eye(4) + 2.0 * (g.T * w) @ g
    r = 2.0 * z0 + 2.0 * g.T @ (w * dp)
    if not held:
        z = np.linalg.solve(h, r)
        return (z, np.zeros(0), []) if np.isfinite(z).all() else None
    ce = c[held]
    k = len(held)
    kkt = np.zeros((4 + k, 4 + k))
    kkt[:4, :4], kkt[:4, 4:], kkt[4:, :4] = h, -ce.T, ce
    z = np.linalg.lstsq(kkt, np.concatenate([r, d[held]]), rcond=None)[0][:4]
    if not np.isfinite(z).all() or np.abs(ce @ z - d[held]).max() > TOLERANCE * d_scale[held].max():
        return None
    nu, residual = nnls(ce.T, h @ z - r)
    if residual <= TOLERANCE * max(1.0, float(np.abs(r).max())):
        return z, nu, []
    least = np.linalg.lstsq(ce.T, h @ z - r, rcond=None)[0]
    wrong = [held[i] for i in np.flatnonzero(least < 0).tolist()] or [held[int(least.argmin())]]
    return z, nu, wrong


def soft_dual(weights: np.ndarray, slack: np.ndarray, held: list[int], nu: np.ndarray, n_rows: int,
              n_env: int) -> np.ndarray:
    """OSQP's dual y of the relaxed problem (rows g z + s >= d, then s >= 0, then a z <= b; P z + q + A' y = 0) at
    `relaxed`'s answer: -2 w s on a barrier row (a lower bound; 0 where s = 0), 0 on the slacks' own bounds, nu
    on a held envelope row (an upper bound)."""
    y = np.zeros(2 * n_rows + n_env)
    y[:n_rows] = -2.0 * weights * slack
    if held:
        y[2 * n_rows + np.asarray(held) - n_rows] = nu
    return y
