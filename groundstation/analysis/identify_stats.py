"""What an identification can honestly say: standard errors, correlations, warnings, held-out misfits.

- Covariance of the estimates from the Jacobian J of the weighted residuals at the optimum: s^2 (J^T J)^-1 with s^2
  the residual variance (`stderr_white`), and the cluster-robust (sandwich) form with the segments as clusters
  (J^T J)^-1 (sum_s J_s^T r_s r_s^T J_s) (J^T J)^-1: the misfits inside one segment are far from independent (a
  model error is carried along the whole segment), which the white form ignores and so understates the errors
  several times over. `stderr` is the larger of the two per parameter.
- Warnings: a large relative standard error, strongly correlated pairs, an estimate at its bound, an
  ill-conditioned Jacobian.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from groundstation.analysis.identify_segments import SegmentBatch, state_error
from groundstation.config import IdentifySettings

# Above this condition number (of the Jacobian with unit-norm columns) the fit is ill-posed.
MAX_CONDITION = 1e4
GROUPS = {"velocity_mps": slice(0, 3), "rate_dps": slice(3, 6), "position_m": slice(6, 9), "attitude_deg": slice(9, 12),
          "roll_pitch_deg": slice(9, 11)}


def covariances(j: np.ndarray, r: np.ndarray, blocks: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """(white, cluster-robust) covariances of the unknowns from the Jacobian j (n, p) and residuals r (n,) at the
    optimum; the clusters are the segments, `blocks` their residual counts in order."""
    n, p = j.shape
    s2 = float(r @ r) / max(n - p, 1)
    info_inv = np.linalg.pinv(j.T @ j)
    white = s2 * info_inv
    edges = np.cumsum([0, *blocks])
    scores = np.array([j[a:b].T @ r[a:b] for a, b in itertools.pairwise(edges)])
    segments = len(blocks)
    meat = scores.T @ scores * (segments / max(segments - p, 1))
    return white, info_inv @ meat @ info_inv


def larger(white: np.ndarray, robust: np.ndarray) -> np.ndarray:
    """The covariance whose rows have the larger variance of the two, kept symmetric."""
    cov = np.where(np.diag(robust)[:, None] >= np.diag(white)[:, None], robust, white)
    return 0.5 * (cov + cov.T)


def correlation(cov: np.ndarray) -> np.ndarray:
    sd = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    return cov / np.outer(sd, sd)


def fit_warnings(labels: Sequence[str], values: np.ndarray, cov: np.ndarray, j: np.ndarray,
                 bounds: tuple[np.ndarray, np.ndarray], settings: IdentifySettings) -> list[str]:
    """Warnings about the fitted components (labels; values, cov, j's columns and bounds in their units)."""
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    out = []
    for lab, v, e in zip(labels, values, sd):
        if abs(v) > 0 and e > settings.max_relative_stderr * abs(v):
            out.append(f"{lab}: standard error {100 * e / abs(v):.0f} % of the estimate: poorly identified by these logs")
    corr = correlation(cov)
    for a, b in itertools.combinations(range(len(labels)), 2):
        if abs(corr[a, b]) > settings.max_correlation:
            out.append(f"{labels[a]} and {labels[b]} correlate {corr[a, b]:+.3f}: the logs tell mostly their "
                       "combination, not each")
    for lab, v, low, high in zip(labels, values, *bounds):
        if math.isclose(v, low, rel_tol=1e-3) or math.isclose(v, high, rel_tol=1e-3):
            out.append(f"{lab}: the estimate sits at its bound: the model cannot explain the logs with it inside")
    norms = np.linalg.norm(j, axis=0)
    if len(norms) > 1 and norms.min() > 0:
        cond = float(np.linalg.cond(j / norms))
        if cond > MAX_CONDITION:
            out.append(f"ill-conditioned fit (condition number {cond:.1e}): some combination of the parameters is "
                       "barely seen by the logs")
    return out


def group_rms(observed: Sequence[np.ndarray], predicted: Sequence[np.ndarray]) -> dict[str, float]:
    """RMS misfit per channel group (angles and rates in degrees) over the samples after each segment's start."""
    errors = np.concatenate([state_error(p[:, 1:], o[:, 1:]).reshape(-1, 12) for o, p in zip(observed, predicted)])
    out = {}
    for name, cols in GROUPS.items():
        e = errors[:, cols]
        if name.endswith("_deg") or name == "rate_dps":
            e = np.degrees(e)
        out[name] = float(np.sqrt(np.mean(e[np.isfinite(e)] ** 2))) if np.isfinite(e).any() else math.inf
    return out


def per_log_rms(batches: Sequence[SegmentBatch], observed: Sequence[np.ndarray], predicted: Sequence[np.ndarray],
                names: Sequence[str]) -> dict[str, dict[str, float]]:
    """group_rms of each log's held-out segments."""
    out = {}
    for index, name in enumerate(names):
        obs = [o[b.log_index == index] for b, o in zip(batches, observed)]
        pred = [p[b.log_index == index] for b, p in zip(batches, predicted)]
        if sum(len(o) for o in obs):
            out[name] = group_rms([o for o in obs if len(o)], [p for p in pred if len(p)])
    return out
