"""Grey-box output-error identification of the model's parameters from flight logs (docs/identification.md).

Multiple shooting: the logs are cut into segments of a few seconds (identify_segments); each is simulated from its
logged start state with the wrench the fans produced, and the weighted misfit to the logged states over all fitted
segments is minimised over the chosen parameters (identify_params) by scipy's bounded trust-region least squares.
scipy rather than CasADi: the model stays the one in groundstation/model.py (CasADi would need it written again
symbolically), and its batched form evaluates the Jacobian by finite differences as one pass over every segment
under every perturbed parameter set, which is fast enough (tools/bench_identify.py).

Honest output:
- standard errors from the Jacobian at the optimum: s^2 (J^T J)^-1 with s^2 the residual variance (`stderr_white`),
  and the same sandwiched with the residuals' correlation inside each segment (cluster-robust: the misfits of one
  segment are far from independent); `stderr` is the larger of the two;
- the correlation matrix of the estimates;
- misfits before (the nominal model) and after on held-out segments only, beside holding the first state;
- warnings: a parameter the logs do not excite (kept at nominal, not fitted), a large relative standard error,
  strongly correlated pairs, an estimate at its bound, an ill-conditioned problem.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from groundstation.analysis.identify_data import FlightData
from groundstation.analysis.identify_params import Component, ParameterMap
from groundstation.analysis.identify_segments import (
    SegmentBatch,
    channel_weights,
    cut_segments,
    merge_batches,
    residuals,
    simulate,
    state_error,
)
from groundstation.config import SystemConfig
from groundstation.model import BlimpModel

# Forward-difference step of the Jacobian, in the free numbers (1.0 = nominal).
FD_STEP = 1e-4
# Above this condition number (of the Jacobian with unit-norm columns) the fit is ill-posed.
MAX_CONDITION = 1e4
GROUPS = {"velocity_mps": slice(0, 3), "rate_dps": slice(3, 6), "position_m": slice(6, 9), "attitude_deg": slice(9, 12)}


class IdentifyError(ValueError):
    """Logs that cannot support a fit (too short, nothing excited)."""


@dataclass
class Problem:
    """The fitted and held-out segments and the weights, with the residual function over them."""

    config: SystemConfig
    pmap: ParameterMap
    fit: list[SegmentBatch]
    held_out: list[SegmentBatch]
    weights: np.ndarray
    evaluations: int = 0
    _cache: tuple[bytes, np.ndarray] | None = None

    def models(self, thetas: Sequence[np.ndarray]) -> list[BlimpModel]:
        return [BlimpModel(self.pmap.parameters(t)) for t in thetas]

    def residual_sets(self, thetas: Sequence[np.ndarray], batches: Sequence[SegmentBatch]) -> np.ndarray:
        """(G, n) stacked weighted residuals of every batch under each parameter vector."""
        models = self.models(thetas)
        parts = [residuals(simulate(models, b), b, self.weights).reshape(len(thetas), -1) for b in batches]
        self.evaluations += 1
        return np.concatenate(parts, axis=1)

    def fun(self, theta: np.ndarray) -> np.ndarray:
        r = self.residual_sets([theta], self.fit)[0]
        self._cache = (theta.tobytes(), r)
        return r

    def jac(self, theta: np.ndarray) -> np.ndarray:
        """Forward differences, every perturbed parameter set in one batched simulation."""
        r0 = self._cache[1] if self._cache is not None and self._cache[0] == theta.tobytes() else self.fun(theta)
        steps = FD_STEP * np.maximum(np.abs(theta), 1.0)
        thetas = [theta + np.eye(len(theta))[i] * steps[i] for i in range(len(theta))]
        return ((self.residual_sets(thetas, self.fit) - r0) / steps[:, None]).T


@dataclass
class ParameterEstimate:
    name: str
    nominal: float | list[float]
    value: float | list[float]
    stderr: float | list[float] | None
    stderr_white: float | list[float] | None
    fitted: bool | list[bool]


@dataclass
class IdentifyResult:
    """Everything `identify` reports (as_dict() is the --json form)."""

    parameters: dict[str, ParameterEstimate]
    components: list[str]
    correlation: np.ndarray
    misfit: dict[str, Any]
    warnings: list[str]
    overlay: dict[str, Any]
    logs: list[str]
    segments: dict[str, float]
    solver: dict[str, Any]
    wall_time_s: float
    theta: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    # The held-out segments and their predictions (nominal, fitted): for the plots.
    held_out: list[SegmentBatch] = field(repr=False, default_factory=list)
    predictions: dict[str, list[np.ndarray]] = field(repr=False, default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "parameters": {n: {"value": p.value, "stderr": p.stderr, "stderr_white": p.stderr_white,
                               "nominal": p.nominal, "fitted": p.fitted} for n, p in self.parameters.items()},
            "correlation": {"components": self.components, "matrix": np.round(self.correlation, 4).tolist()},
            "misfit": self.misfit, "warnings": self.warnings, "overlay": {"vehicle": self.overlay},
            "logs": self.logs, "segments": self.segments, "solver": self.solver, "wall_time_s": self.wall_time_s,
        }


def build_problem(config: SystemConfig, components: Sequence[Component], fit_logs: Sequence[FlightData],
                  validate_logs: Sequence[FlightData] = ()) -> Problem:
    """Segments of the fitted logs (every `holdout_every`-th held out) and of the validation logs (all held out)."""
    settings = config.identify
    fit, held = [], []
    for data in fit_logs:
        batch = cut_segments(data, settings, config.actuators)
        if batch is None:
            continue
        keep = [i for i in range(batch.size) if (i + 1) % settings.holdout_every != 0]
        fit.append(batch.subset(keep))
        held.append(batch.subset([i for i in range(batch.size) if i not in set(keep)]))
    for data in validate_logs:
        batch = cut_segments(data, settings, config.actuators)
        if batch is not None:
            held.append(batch)
    fit_batches = [b for b in merge_batches([b for b in fit if b.size]) if b.size]
    held_batches = [b for b in merge_batches([b for b in held if b.size]) if b.size]
    if not fit_batches:
        raise IdentifyError(f"no segment of {settings.segment_s:g} s to fit in the logs given")
    return Problem(config, ParameterMap(config.vehicle, components), fit_batches, held_batches, channel_weights(settings))


def _excited(problem: Problem, theta0: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Which components the fitted segments are sensitive to; warnings for the others (kept at nominal)."""
    j = problem.jac(theta0)
    norms = np.linalg.norm(j, axis=0)
    threshold = problem.config.identify.min_sensitivity * max(float(norms.max()), 1e-300)
    excited = norms > threshold
    warnings = [f"{label}: not identifiable from these logs (the misfit hardly depends on it: sensitivity "
                f"{n / max(float(norms.max()), 1e-300):.1e} of the largest); kept at its nominal value"
                for label, n, e in zip(problem.pmap.labels, norms, excited) if not e]
    return excited, warnings


class _Restricted:
    """The problem seen through the excited components only (the others held at theta0)."""

    def __init__(self, problem: Problem, theta0: np.ndarray, free: np.ndarray) -> None:
        self.problem, self.theta0, self.free = problem, theta0, free

    def full(self, sub: np.ndarray) -> np.ndarray:
        theta = self.theta0.copy()
        theta[self.free] = sub
        return theta

    def fun(self, sub: np.ndarray) -> np.ndarray:
        return self.problem.fun(self.full(sub))

    def jac(self, sub: np.ndarray) -> np.ndarray:
        return self.problem.jac(self.full(sub))[:, self.free]


def covariances(j: np.ndarray, r: np.ndarray, blocks: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """(white, cluster-robust) covariances of the free numbers from the Jacobian j (n, p) and residuals r (n,)
    at the optimum; the clusters are the segments, `blocks` their residual counts in order."""
    n, p = j.shape
    s2 = float(r @ r) / max(n - p, 1)
    info_inv = np.linalg.pinv(j.T @ j)
    white = s2 * info_inv
    edges = np.cumsum([0, *blocks])
    scores = np.array([j[a:b].T @ r[a:b] for a, b in itertools.pairwise(edges)])
    segments = len(blocks)
    meat = scores.T @ scores * (segments / max(segments - p, 1))
    return white, info_inv @ meat @ info_inv


def identify(config: SystemConfig, components: Sequence[Component], fit_logs: Sequence[FlightData],
             validate_logs: Sequence[FlightData] = ()) -> IdentifyResult:
    """Fit `components` of config.vehicle to the logs; misfits judged on the held-out segments."""
    from scipy.optimize import least_squares

    wall0 = time.perf_counter()
    problem = build_problem(config, components, fit_logs, validate_logs)
    pmap = problem.pmap
    theta0 = pmap.theta0()
    excited, warnings = _excited(problem, theta0)
    if not excited.any():
        raise IdentifyError("the logs excite none of the parameters asked for")
    view = _Restricted(problem, theta0, excited)
    lo, hi = pmap.bounds()
    sol = least_squares(view.fun, theta0[excited], jac=view.jac, bounds=(lo[excited], hi[excited]), method="trf",
                        x_scale=1.0, max_nfev=config.identify.max_evaluations)
    theta = view.full(sol.x)
    segments = sum(b.size for b in problem.fit)
    blocks = [b.ticks * 12 for b in problem.fit for _ in range(b.size)]
    jac_opt = np.asarray(sol.jac)  # our jac() returns an ndarray
    white, robust = covariances(jac_opt, sol.fun, blocks)
    result_parts = _estimates(pmap, theta, excited, white, robust)
    warnings += _warnings(pmap, theta, excited, result_parts[1], jac_opt, (lo, hi), config)
    corr = _correlation(result_parts[1])
    misfit, predictions = judge(problem, theta0, theta)
    return IdentifyResult(
        parameters=result_parts[0], components=[lab for lab, e in zip(pmap.labels, excited) if e], correlation=corr,
        misfit=misfit, warnings=warnings, overlay=pmap.vehicle_overlay(theta),
        logs=sorted({r.log for b in problem.fit + problem.held_out for r in b.refs}),
        segments={"fitted": segments, "held_out": sum(b.size for b in problem.held_out),
                  "length_s": config.identify.segment_s},
        solver={"method": "scipy.optimize.least_squares (trf)", "status": sol.message, "evaluations": problem.evaluations,
                "cost_before": float(0.5 * np.sum(view.fun(theta0[excited]) ** 2)), "cost_after": float(sol.cost)},
        wall_time_s=time.perf_counter() - wall0, theta=theta, held_out=problem.held_out, predictions=predictions)


def _estimates(pmap: ParameterMap, theta: np.ndarray, excited: np.ndarray, white: np.ndarray,
               robust: np.ndarray) -> tuple[dict[str, ParameterEstimate], np.ndarray]:
    """Per vehicle parameter (per-axis ones as lists): values, errors in SI; and the covariance used (SI)."""
    free_units = pmap.units[excited]
    cov = np.where(np.diag(robust)[:, None] >= np.diag(white)[:, None], robust, white)
    cov = 0.5 * (cov + cov.T)  # the larger of the two estimates, row by row, kept symmetric
    cov_si = cov * np.outer(free_units, free_units)
    sd_si = np.sqrt(np.maximum(np.diag(cov_si), 0.0))
    sd_white = np.sqrt(np.maximum(np.diag(white), 0.0)) * free_units
    values = pmap.physical(theta)
    nominal = pmap.physical(pmap.theta0())
    per: dict[str, dict[int | None, tuple[float, float, float | None, float | None, bool]]] = {}
    k = 0
    for i, c in enumerate(pmap.components):
        sd = sw = None
        if excited[i]:
            sd, sw = float(sd_si[k]), float(sd_white[k])
            k += 1
        per.setdefault(c.name, {})[c.axis] = (float(nominal[i]), float(values[i]), sd, sw, bool(excited[i]))
    out = {}
    fitted_params = pmap.parameters(theta)
    for name, axes in per.items():
        if None in axes:
            nom, val, sd, sw, fit = axes[None]
            out[name] = ParameterEstimate(name, nom, val, sd, sw, fit)
            continue
        full = list(getattr(fitted_params, name))
        noms = list(getattr(pmap.nominal, name))
        sds: list[float | None] = [None, None, None]
        sws: list[float | None] = [None, None, None]
        fits = [False, False, False]
        for axis, (_, _, sd, sw, fit) in axes.items():
            assert axis is not None
            sds[axis], sws[axis], fits[axis] = sd, sw, fit
        out[name] = ParameterEstimate(name, noms, full, sds, sws, fits)  # type: ignore[arg-type]
    return out, cov


def _correlation(cov: np.ndarray) -> np.ndarray:
    sd = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    return cov / np.outer(sd, sd)


def _warnings(pmap: ParameterMap, theta: np.ndarray, excited: np.ndarray, cov: np.ndarray, j: np.ndarray,
              bounds: tuple[np.ndarray, np.ndarray], config: SystemConfig) -> list[str]:
    s = config.identify
    labels = [lab for lab, e in zip(pmap.labels, excited) if e]
    free = theta[excited]
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    out = []
    for lab, v, e in zip(labels, free, sd):
        if abs(v) > 0 and e > s.max_relative_stderr * abs(v):
            out.append(f"{lab}: standard error {100 * e / abs(v):.0f} % of the estimate: poorly identified by these logs")
    corr = _correlation(cov)
    for a in range(len(labels)):
        for b in range(a + 1, len(labels)):
            if abs(corr[a, b]) > s.max_correlation:
                out.append(f"{labels[a]} and {labels[b]} correlate {corr[a, b]:+.3f}: the logs tell mostly their "
                           "combination, not each")
    lo, hi = bounds[0][excited], bounds[1][excited]
    for lab, v, low, high in zip(labels, free, lo, hi):
        if math.isclose(v, low, rel_tol=1e-3) or math.isclose(v, high, rel_tol=1e-3):
            out.append(f"{lab}: the estimate sits at its bound: the model cannot explain the logs with it inside")
    norms = np.linalg.norm(j, axis=0)
    if len(norms) > 1 and norms.min() > 0:
        cond = float(np.linalg.cond(j / norms))
        if cond > MAX_CONDITION:
            out.append(f"ill-conditioned fit (condition number {cond:.1e}): some combination of the parameters is "
                       "barely seen by the logs")
    return out


def group_rms(batches: Sequence[SegmentBatch], predicted: Sequence[np.ndarray]) -> dict[str, float]:
    """RMS misfit per channel group (angles and rates in degrees) over the samples after each segment's start."""
    errors = np.concatenate([state_error(p[:, 1:], b.observed[:, 1:]).reshape(-1, 12)
                             for b, p in zip(batches, predicted)])
    out = {}
    for name, cols in GROUPS.items():
        e = errors[:, cols]
        if name in ("rate_dps", "attitude_deg"):
            e = np.degrees(e)
        out[name] = float(np.sqrt(np.mean(e[np.isfinite(e)] ** 2))) if np.isfinite(e).any() else math.inf
    return out


def judge(problem: Problem, theta0: np.ndarray, theta: np.ndarray) -> tuple[dict[str, Any], dict[str, list[np.ndarray]]]:
    """Held-out misfits: holding the first state, the nominal model and the fitted one (and the weighted total);
    and the predictions per held-out batch ("before", "after")."""
    batches = problem.held_out
    predictions: dict[str, list[np.ndarray]] = {}
    if not batches:
        return {"held_out_segments": 0}, predictions
    hold = [np.broadcast_to(b.observed[:, :1], b.observed.shape) for b in batches]
    out: dict[str, Any] = {"held_out_segments": sum(b.size for b in batches), "hold_first_state": group_rms(batches, hold)}
    for key, th in (("before", theta0), ("after", theta)):
        models = problem.models([th])
        predicted = predictions[key] = [simulate(models, b)[0] for b in batches]
        out[key] = group_rms(batches, predicted)
        r = np.concatenate([residuals(p[None], b, problem.weights).ravel() for b, p in zip(batches, predicted)])
        out[key]["weighted_rms"] = float(np.sqrt(np.mean(r**2)))
    hold_r = np.concatenate([residuals(h[None], b, problem.weights).ravel() for b, h in zip(batches, hold)])
    out["hold_first_state"]["weighted_rms"] = float(np.sqrt(np.mean(hold_r**2)))
    before, after = out["before"]["weighted_rms"], out["after"]["weighted_rms"]
    out["improvement"] = 1.0 - after / before if before > 0 else 0.0
    return out, predictions
