"""The safety filter's QPs answered from a guessed active set, when the guess provably is the answer.

The filter's hard QP (groundstation.control.hocbf) lives in the scaled input z, with every barrier row
normalised: all its constraints read C z >= d (a barrier row g z >= rhs; an envelope row a z <= b as -a z >= -b),
and it is the Euclidean projection of z_nom onto that polyhedron. It is strictly convex, so a point that meets its
KKT conditions is its unique optimum: guess which constraints hold with equality (a flight's change rarely
between ticks: the previous tick's), solve the small linear system that equality makes, and check the rest. What
passes is the QP's answer to the solver's accuracy and better (1e-9 relative); what fails goes to OSQP, which
stays the solver of every QP no guess answers. The second check certifies that the hard QP has no solution
(Farkas), so a tick whose rows still conflict as on the previous one skips OSQP's ~850 iterations of proving it
and goes to the relaxed QP (OSQP's, always: a guess for it was tried and not kept, docs/timing.md).

Pure functions of arrays (no state: the filter keeps the guesses), tested against OSQP and quadprog
(tests/unit/test_hocbf.py).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import nnls

TOLERANCE = 1e-9  # relative (to 1 + |d|): tighter than OSQP's eps (1e-8) at which the filter solves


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


def infeasible(c: np.ndarray, d: np.ndarray, rows: list[int]) -> bool:
    """Whether the rows `rows` of C z >= d alone have no solution, by a Farkas certificate: y >= 0 with C_S' y = 0
    and d_S' y = 1 (then 0 = (C_S' y)' z = y' C_S z >= y' d_S = 1 for any z that met them: a contradiction). Found,
    when there is one, by non-negative least squares on [C_S'; d_S'] y = [0; 1] (scipy's NNLS, an exact active-set
    method: ~5 us here), then checked; False when there is none (OSQP then decides). The rows a relaxed answer holds
    are often more than a minimal conflict (an envelope vertex where six facets meet), which NNLS does not mind."""
    if len(rows) < 2:
        return False
    m = c[rows]
    a = np.vstack([m.T, d[rows]])
    target = np.zeros(a.shape[0])
    target[-1] = 1.0
    try:
        y, _ = nnls(a, target)
    except (ValueError, RuntimeError):  # (non-finite rows, or its iteration cap)
        return False
    return bool(np.isfinite(y).all() and d[rows] @ y >= 1.0 - TOLERANCE
                and np.abs(m.T @ y).max() <= TOLERANCE * max(1.0, float(y.sum())))
