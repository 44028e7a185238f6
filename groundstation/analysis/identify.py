"""Grey-box output-error identification of the model's parameters from flight logs (docs/identification.md).

Multiple shooting: the logs are cut into segments of a few seconds (identify_segments); each is simulated from its
logged start state with the wrench the fans produced, and the weighted misfit to the logged states over all fitted
segments is minimised over the chosen parameters (identify_params) by scipy's bounded trust-region least squares.
scipy rather than CasADi: the model stays the one in groundstation/model.py (CasADi would need it written again
symbolically), and its batched form evaluates the Jacobian by forward differences as one pass over every segment
under every perturbed parameter set, which is fast enough (tools/bench_identify.py).

The velocities and rates compared are rebuilt from each log's pose (identify_data.rebuild_velocities): the
estimator's lag it, and a lag reads as dynamics.

Besides the parameters, each fitted log may have a constant roll and pitch offset (`identify.fit_tilt`): the real
blimp hangs tilted by a few degrees, differently by day (gt-mab.md section 6), which the model has no term for. The
offsets are nuisance unknowns (the rigid body's frame as Motive defines it vs the body's): taken out of the log's
attitudes before simulating and comparing. A --validate log's offsets are its median roll and pitch, for the
nominal and the fitted model alike. All of a log's offsets are perturbed in one Jacobian pass (a segment sees only
its own log's), so they cost two simulations per Jacobian, whatever the number of logs.

Honest output (identify_stats): standard errors and correlations from the Jacobian at the optimum, misfits
before (the nominal model) and after on held-out segments only, beside holding the first state, and warnings for
what the logs cannot show.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from groundstation.analysis.identify_data import FlightData, rebuild_velocities
from groundstation.analysis.identify_params import Component, ParameterMap
from groundstation.analysis.identify_segments import SegmentBatch, channel_weights, cut_segments, merge_batches, residuals, simulate
from groundstation.analysis.identify_stats import correlation, covariances, fit_warnings, group_rms, larger, per_log_rms
from groundstation.config import SystemConfig
from groundstation.model import BlimpModel

# Forward-difference step of the Jacobian, in the free numbers (1.0 = nominal; offsets in degrees).
FD_STEP = 1e-4
TILT_UNIT = math.radians(1.0)
TILT_BOUND_DEG = 10.0


class IdentifyError(ValueError):
    """Logs that cannot support a fit (too short, nothing excited)."""


@dataclass
class Problem:
    """The fitted and held-out segments, the logs' tilts, and the residuals under (theta, offsets) pairs."""

    config: SystemConfig
    pmap: ParameterMap
    fit: list[SegmentBatch]
    held_out: list[SegmentBatch]
    weights: np.ndarray
    log_names: list[str]
    fitted_logs: int  # logs 0 .. fitted_logs - 1 are fitted; the rest only judge
    tilt0: np.ndarray  # (logs, 2) roll and pitch offsets (rad): the medians
    evaluations: int = 0

    def residual_sets(self, sets: Sequence[tuple[np.ndarray, np.ndarray]], batches: Sequence[SegmentBatch]) -> np.ndarray:
        """(G, n) stacked weighted residuals of every batch under each (theta, offsets) pair."""
        models = [BlimpModel(self.pmap.parameters(theta)) for theta, _ in sets]
        parts = []
        for b in batches:
            adjusted = [b.tilted(offsets) for _, offsets in sets]
            x0 = np.stack([a[0] for a in adjusted])
            observed = np.stack([a[1] for a in adjusted])
            parts.append(residuals(simulate(models, b, x0), observed, self.weights).reshape(len(sets), -1))
        self.evaluations += 1
        return np.concatenate(parts, axis=1)

    def predictions(self, theta: np.ndarray, offsets: np.ndarray, batches: Sequence[SegmentBatch]):
        """(observed, predicted) per batch with the tilts taken out, under one parameter vector."""
        models = [BlimpModel(self.pmap.parameters(theta))]
        observed, predicted = [], []
        for b in batches:
            x0, obs = b.tilted(offsets)
            observed.append(obs)
            predicted.append(simulate(models, b, x0[None])[0])
        return observed, predicted


class Unknowns:
    """The solver's vector z: the free components (in ParameterMap units), then each fitted log's roll and pitch
    offsets (degrees) when tilts are fitted; and the residuals and Jacobian in z."""

    def __init__(self, problem: Problem, free: np.ndarray, fit_tilt: bool) -> None:
        self.problem, self.free, self.fit_tilt = problem, free, fit_tilt
        self.theta0 = problem.pmap.theta0()
        self.tilts = problem.fitted_logs if fit_tilt else 0
        self.entry_log = np.concatenate([np.repeat(b.log_index, b.ticks * 12) for b in problem.fit])
        self._cache: tuple[bytes, np.ndarray] | None = None

    def z0(self) -> np.ndarray:
        return np.concatenate([self.theta0[self.free], self.problem.tilt0[: self.tilts].ravel() / TILT_UNIT])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.problem.pmap.bounds()
        return (np.concatenate([lo[self.free], np.full(2 * self.tilts, -TILT_BOUND_DEG)]),
                np.concatenate([hi[self.free], np.full(2 * self.tilts, TILT_BOUND_DEG)]))

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(theta over every component, offsets (logs, 2) in rad)."""
        theta = self.theta0.copy()
        n = int(self.free.sum())
        theta[self.free] = z[:n]
        offsets = self.problem.tilt0.copy()
        if self.tilts:
            offsets[: self.tilts] = z[n:].reshape(self.tilts, 2) * TILT_UNIT
        return theta, offsets

    def fun(self, z: np.ndarray) -> np.ndarray:
        r = self.problem.residual_sets([self.unpack(z)], self.problem.fit)[0]
        self._cache = (z.tobytes(), r)
        return r

    def jac(self, z: np.ndarray) -> np.ndarray:
        """Forward differences: every perturbed component, and every log's roll (then pitch) at once, in one pass."""
        r0 = self._cache[1] if self._cache is not None and self._cache[0] == z.tobytes() else self.fun(z)
        theta, offsets = self.unpack(z)
        free = np.flatnonzero(self.free)
        steps = FD_STEP * np.maximum(np.abs(theta[free]), 1.0)
        sets = []
        for i, h in zip(free, steps):
            t = theta.copy()
            t[i] += h
            sets.append((t, offsets))
        for axis in range(2 if self.tilts else 0):
            o = offsets.copy()
            o[: self.tilts, axis] += FD_STEP * TILT_UNIT
            sets.append((theta, o))
        h = np.concatenate([steps, [FD_STEP] * (len(sets) - len(free))])
        d = (self.problem.residual_sets(sets, self.problem.fit) - r0) / h[:, None]
        columns = [d[k] for k in range(len(free))]
        for log in range(self.tilts):
            mask = self.entry_log == log
            columns += [np.where(mask, d[len(free) + axis], 0.0) for axis in range(2)]
        return np.column_stack(columns)


@dataclass
class ParameterEstimate:
    name: str
    nominal: float | list[float]
    value: float | list[float]
    stderr: float | list[float | None] | None
    stderr_white: float | list[float | None] | None
    fitted: bool | list[bool]


@dataclass
class IdentifyResult:
    """Everything `identify` reports (as_dict() is the --json form)."""

    parameters: dict[str, ParameterEstimate]
    components: list[str]
    correlation: np.ndarray
    tilts_deg: dict[str, dict[str, Any]]
    misfit: dict[str, Any]
    warnings: list[str]
    overlay: dict[str, Any]
    logs: list[str]
    segments: dict[str, float]
    solver: dict[str, Any]
    wall_time_s: float
    # The held-out segments with the tilts out, and their predictions ("before": nominal, "after": fitted): plots.
    held_out: list[SegmentBatch] = field(repr=False, default_factory=list)
    validation_logs: list[str] = field(default_factory=list)  # the --validate logs (never fitted)
    predictions: dict[str, list[np.ndarray]] = field(repr=False, default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "parameters": {n: {"value": p.value, "stderr": p.stderr, "stderr_white": p.stderr_white,
                               "nominal": p.nominal, "fitted": p.fitted} for n, p in self.parameters.items()},
            "correlation": {"components": self.components, "matrix": np.round(self.correlation, 4).tolist()},
            "tilt_deg": self.tilts_deg, "misfit": self.misfit, "warnings": self.warnings,
            "overlay": {"vehicle": self.overlay}, "logs": self.logs, "segments": self.segments, "solver": self.solver,
            "wall_time_s": self.wall_time_s,
        }


def build_problem(config: SystemConfig, components: Sequence[Component], fit_logs: Sequence[FlightData],
                  validate_logs: Sequence[FlightData] = ()) -> Problem:
    """Segments of the fitted logs (every `holdout_every`-th held out) and of the validation logs (all held out)."""
    settings = config.identify
    fit, held = [], []
    logs = [*fit_logs, *validate_logs]
    if settings.derivative_half_window_s > 0:
        logs = [rebuild_velocities(d, settings.derivative_half_window_s) for d in logs]
    for index, data in enumerate(logs):
        batch = cut_segments(data, settings, config.actuators, index)
        if batch is None:
            continue
        if index >= len(fit_logs):
            held.append(batch)
            continue
        keep = [i for i in range(batch.size) if (i + 1) % settings.holdout_every != 0]
        fit.append(batch.subset(keep))
        held.append(batch.subset(sorted(set(range(batch.size)) - set(keep))))
    fit_batches = merge_batches([b for b in fit if b.size])
    held_batches = merge_batches([b for b in held if b.size])
    if not fit_batches:
        raise IdentifyError(f"no segment of {settings.segment_s:g} s to fit in the logs given")
    tilt0 = np.array([np.median(d.x[:, 9:11], axis=0) if settings.fit_tilt else np.zeros(2) for d in logs])
    return Problem(config, ParameterMap(config.vehicle, components), fit_batches, held_batches,
                   channel_weights(settings), [d.name for d in logs], len(fit_logs), tilt0)


def _excited(problem: Problem) -> tuple[np.ndarray, list[str]]:
    """Which components the fitted segments are sensitive to; warnings for the others (kept at nominal)."""
    every = Unknowns(problem, np.ones(len(problem.pmap.components), dtype=bool), fit_tilt=False)
    norms = np.linalg.norm(every.jac(every.z0()), axis=0)
    largest = max(float(norms.max()), 1e-300)
    excited = norms > problem.config.identify.min_sensitivity * largest
    warnings = [f"{label}: not identifiable from these logs (the misfit hardly depends on it: sensitivity "
                f"{n / largest:.1e} of the largest); kept at its nominal value"
                for label, n, e in zip(problem.pmap.labels, norms, excited) if not e]
    return excited, warnings


def identify(config: SystemConfig, components: Sequence[Component], fit_logs: Sequence[FlightData],
             validate_logs: Sequence[FlightData] = ()) -> IdentifyResult:
    """Fit `components` of config.vehicle (and the logs' tilts) to the logs; misfits judged on held-out segments."""
    from scipy.optimize import least_squares

    wall0 = time.perf_counter()
    problem = build_problem(config, components, fit_logs, validate_logs)
    excited, warnings = _excited(problem)
    if not excited.any():
        raise IdentifyError("the logs excite none of the parameters asked for")
    unknowns = Unknowns(problem, excited, config.identify.fit_tilt)
    z0 = unknowns.z0()
    cost_before = float(0.5 * np.sum(unknowns.fun(z0) ** 2))
    sol = least_squares(unknowns.fun, z0, jac=unknowns.jac, bounds=unknowns.bounds(), method="trf", x_scale=1.0,
                        max_nfev=config.identify.max_evaluations)
    jac = np.asarray(sol.jac)  # Unknowns.jac returns an ndarray
    white, robust = covariances(jac, sol.fun, [b.ticks * 12 for b in problem.fit for _ in range(b.size)])
    cov = larger(white, robust)
    theta, offsets = unknowns.unpack(sol.x)
    n = int(excited.sum())
    labels = [lab for lab, e in zip(problem.pmap.labels, excited) if e]
    lo, hi = unknowns.bounds()
    warnings += fit_warnings(labels, sol.x[:n], cov[:n, :n], jac[:, :n], (lo[:n], hi[:n]), config.identify)
    misfit, held, predictions = judge(problem, unknowns.theta0, theta, offsets)
    return IdentifyResult(
        parameters=_estimates(problem.pmap, theta, excited, cov[:n, :n], white[:n, :n]), components=labels,
        correlation=correlation(cov[:n, :n]), tilts_deg=_tilts(problem, offsets, cov, n, unknowns.tilts),
        misfit=misfit, warnings=warnings, overlay=problem.pmap.vehicle_overlay(theta), logs=problem.log_names,
        segments={"fitted": sum(b.size for b in problem.fit), "held_out": sum(b.size for b in problem.held_out),
                  "length_s": config.identify.segment_s},
        solver={"method": "scipy.optimize.least_squares (trf)", "status": sol.message, "evaluations": problem.evaluations,
                "cost_before": cost_before, "cost_after": float(sol.cost)},
        wall_time_s=time.perf_counter() - wall0, held_out=held, predictions=predictions,
        validation_logs=problem.log_names[problem.fitted_logs:])


def _tilts(problem: Problem, offsets: np.ndarray, cov: np.ndarray, n: int, fitted: int) -> dict[str, dict[str, Any]]:
    """Each log's roll and pitch offset (deg): fitted (with its standard error) or its median."""
    sd = np.sqrt(np.maximum(np.diag(cov)[n:], 0.0))
    out = {}
    for i, name in enumerate(problem.log_names):
        entry: dict[str, Any] = {"roll": math.degrees(offsets[i, 0]), "pitch": math.degrees(offsets[i, 1])}
        if i < fitted:
            entry.update({"roll_stderr": float(sd[2 * i]), "pitch_stderr": float(sd[2 * i + 1]), "source": "fitted"})
        else:
            entry["source"] = "median" if problem.config.identify.fit_tilt else "none"
        out[name] = entry
    return out


def _estimates(pmap: ParameterMap, theta: np.ndarray, excited: np.ndarray, cov: np.ndarray,
               white: np.ndarray) -> dict[str, ParameterEstimate]:
    """Per vehicle parameter (per-axis ones as lists): values and errors in SI."""
    units = pmap.units[excited]
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0)) * units
    sd_white = np.sqrt(np.maximum(np.diag(white), 0.0)) * units
    fitted = pmap.parameters(theta)
    errors: dict[tuple[str, int | None], tuple[float, float]] = {}
    for k, c in enumerate(c for c, e in zip(pmap.components, excited) if e):
        errors[(c.name, c.axis)] = (float(sd[k]), float(sd_white[k]))
    out = {}
    for name in dict.fromkeys(c.name for c in pmap.components):
        value, nominal = getattr(fitted, name), getattr(pmap.nominal, name)
        if isinstance(value, tuple):
            pairs = [errors.get((name, axis)) for axis in range(3)]
            out[name] = ParameterEstimate(name, list(nominal), list(value), [p[0] if p else None for p in pairs],
                                          [p[1] if p else None for p in pairs], [p is not None for p in pairs])
        else:
            pair = errors.get((name, None))
            out[name] = ParameterEstimate(name, float(nominal), float(value), pair[0] if pair else None,
                                          pair[1] if pair else None, pair is not None)
    return out


def judge(problem: Problem, theta0: np.ndarray, theta: np.ndarray,
          offsets: np.ndarray) -> tuple[dict[str, Any], list[SegmentBatch], dict[str, list[np.ndarray]]]:
    """Held-out misfits of holding the first state, the nominal model and the fitted one (the same tilts taken out
    for both), overall and per log; and the predictions per held-out batch ("before", "after")."""
    batches = problem.held_out
    if not batches:
        return {"held_out_segments": 0}, [], {}
    out: dict[str, Any] = {"held_out_segments": sum(b.size for b in batches)}
    predictions: dict[str, list[np.ndarray]] = {}
    per_log: dict[str, dict[str, Any]] = {}
    for key, th in (("before", theta0), ("after", theta)):
        observed, predicted = problem.predictions(th, offsets, batches)
        predictions[key] = predicted
        out[key] = group_rms(observed, predicted)
        out[key]["weighted_rms"] = _weighted(observed, predicted, problem.weights)
        for name, rms in per_log_rms(batches, observed, predicted, problem.log_names).items():
            per_log.setdefault(name, {})[key] = rms
    hold = [np.broadcast_to(o[:, :1], o.shape) for o in observed]
    out["hold_first_state"] = group_rms(observed, hold)
    out["hold_first_state"]["weighted_rms"] = _weighted(observed, hold, problem.weights)
    for name, rms in per_log_rms(batches, observed, hold, problem.log_names).items():
        per_log[name]["hold_first_state"] = rms
    before, after = out["before"]["weighted_rms"], out["after"]["weighted_rms"]
    out["improvement"] = 1.0 - after / before if before > 0 else 0.0
    out["per_log"] = per_log
    return out, [_untilted(b, offsets) for b in batches], predictions


def _weighted(observed: Sequence[np.ndarray], predicted: Sequence[np.ndarray], weights: np.ndarray) -> float:
    r = np.concatenate([residuals(p[None], o, weights).ravel() for o, p in zip(observed, predicted)])
    return float(np.sqrt(np.mean(r**2)))


def _untilted(batch: SegmentBatch, offsets: np.ndarray) -> SegmentBatch:
    x0, observed = batch.tilted(offsets)
    return SegmentBatch(batch.dt, batch.substeps, x0, batch.inputs, observed, batch.refs, batch.log_index)
