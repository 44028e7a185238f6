"""Re-run the estimator and the controller on a flight log, in the order the flight saw its inputs.

The flight log keeps records in the order they were written, across channels, so a replay feeds the estimator
exactly what the flight fed it: every mocap sample as it was accepted, every IMU packet as the tick drained it,
and asks for an estimate at each tick's own start time. The controller then runs on the replayed state with the
logged reference, on the ticks where the flight ran it (armed, flying, landing), in order, so OSQP's warm start
follows the same path. With the flight's own configuration the replay reproduces the logged states and commands
exactly on a machine with the log's numerics (groundstation/logs/numerics.py: same CPU, SIMD dispatch and numeric
builds) and within CROSS_MACHINE_TOLERANCE elsewhere (`ReplayResult.same_numerics` says which); with overrides
(`--set controller.cbf.gamma_phi=3`, `--controller lqr`) it answers "what would this controller have commanded on
the same inputs".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from firmware_bridge.shared.typed_config import build, merge
from groundstation.config import SystemConfig
from groundstation.control import ControllerError, make_controller
from groundstation.estimator import ImuMeasurement, MocapMeasurement, StateEstimator
from groundstation.logs.numerics import CROSS_MACHINE_TOLERANCE, numerics_fingerprint
from groundstation.logs.reader import read_flight_metadata, read_records
from groundstation.records import ACTIVE_STATES, ControllerKind, ImuRecord, MocapRecord, TickRecord, TrajectoryKind
from groundstation.trajectory import Reference, cbf_gamma_override


@dataclass
class ReplayResult:
    ticks: int = 0
    controlled: int = 0
    state_error_max: float = 0.0          # max |x_replay - x_logged| over every tick with a valid estimate
    command_error_max: float = 0.0        # max |u_nominal_replay - u_nominal_logged| over controlled ticks
    command_error_p99: float = 0.0
    controller_errors: int = 0
    controller: str = ""
    same_numerics: bool | None = None     # the log's numerics fingerprint is this machine's (None: the log has none)
    t: list[float] = field(default_factory=list)
    u_replay: list[list[float]] = field(default_factory=list)
    u_logged: list[list[float]] = field(default_factory=list)
    # t_start -> what this replay computed at that tick: "state" (where the log has one to compare), "u_nominal"
    replayed: dict[float, dict[str, list[float]]] = field(default_factory=dict)

    @property
    def tolerance(self) -> float:
        """How far a replay with the flight's own configuration may differ: 0 on the flight's numerics."""
        return 0.0 if self.same_numerics else CROSS_MACHINE_TOLERANCE

    def reproduces(self) -> bool:
        """Every state and nominal command within `tolerance` of what was logged (meaningful without overrides)."""
        return max(self.state_error_max, self.command_error_max) <= self.tolerance

    def as_dict(self) -> dict:
        return {"ticks": self.ticks, "controlled_ticks": self.controlled, "controller": self.controller,
                "state_error_max": self.state_error_max, "command_error_max": self.command_error_max,
                "command_error_p99": self.command_error_p99, "controller_errors": self.controller_errors,
                "same_numerics": self.same_numerics, "tolerance": self.tolerance}


def replay(path, overrides: dict | None = None, controller: str | None = None) -> ReplayResult:
    """Replay `path` with its own configuration (plus `overrides`), optionally with another controller kind."""
    meta = read_flight_metadata(path)
    if meta.config is None:
        raise ValueError(f"{path}: the log's metadata holds no configuration to replay with")
    config = build(SystemConfig, merge(meta.config, overrides or {}))
    kind = ControllerKind(controller or meta.controller or config.controller.kind)
    rate = float(meta.rate_hz or config.loop.rate_hz)
    gamma = meta.gamma
    trajectory = meta.trajectory
    if gamma is None and trajectory is not None and trajectory in TrajectoryKind.__members__.values():
        gamma = cbf_gamma_override(TrajectoryKind(trajectory), config.trajectories)  # as the flight chose it
    ctrl = make_controller(kind, config, rate, gamma=gamma)
    est = StateEstimator(config.estimator)
    logged = meta.versions.get("numerics")
    out = ReplayResult(controller=kind, same_numerics=None if logged is None else logged == numerics_fingerprint())
    errors = []
    saw_inputs = False
    for _, rec in read_records(path, [MocapRecord, ImuRecord, TickRecord]):
        if isinstance(rec, MocapRecord):
            saw_inputs = True
            est.add_mocap(MocapMeasurement(rec.t_exposure, rec.position, rec.quaternion, rec.tracking_valid))
        elif isinstance(rec, ImuRecord):
            est.add_imu(ImuMeasurement(rec.t_read, rec.gyro))
        elif isinstance(rec, TickRecord):
            out.ticks += 1
            if rec.t_start is None:
                continue
            e = est.estimate(rec.t_start)
            if e.valid and rec.valid is not False and rec.state is not None:
                out.state_error_max = max(out.state_error_max, float(np.max(np.abs(e.x - np.asarray(rec.state)))))
                out.replayed[rec.t_start] = {"state": e.x.tolist()}
            if rec.safety not in ACTIVE_STATES or rec.ref is None or rec.ref_dot is None or rec.ref_ddot is None:
                continue
            ref = Reference(np.asarray(rec.ref), np.asarray(rec.ref_dot), np.asarray(rec.ref_ddot))
            try:
                result = ctrl.step(rec.t_flight if rec.t_flight is not None else math.nan, e.x, ref)
            except ControllerError:
                out.controller_errors += 1
                continue
            out.controlled += 1
            if rec.u_nominal is not None:
                errors.append(float(np.max(np.abs(result.u_nominal - np.asarray(rec.u_nominal)))))
            out.replayed.setdefault(rec.t_start, {})["u_nominal"] = result.u_nominal.tolist()
            out.t.append(rec.t_start)
            out.u_replay.append(result.u.tolist())
            out.u_logged.append(list(rec.u or ()))
    if not saw_inputs:
        raise ValueError(f"{path}: no mocap records (a simulator log?): nothing to replay the estimator on")
    if errors:
        out.command_error_max = max(errors)
        out.command_error_p99 = float(np.percentile(errors, 99))
    return out
