"""Runtime assurance (Simplex): a monitor lets the nominal command out only if the backup could still catch the blimp.

Pure logic like the SafetySupervisor (no threads, no clock of its own): the tick calls `decide(t, x, u_nominal,
fault)` once, after the nominal controller, and sends the command it returns. Each tick

1. predicts the state under the nominal command one tick plus the fans' lag ahead (`rta.actuator_lag_s`: the
   state at which a backup command sent on the next tick would take hold; one midpoint step of the model);
2. rolls the backup (brake and hold, groundstation.control.backup) out from there in closed form
   (groundstation.control.rollout: `rta.horizon_s` sampled every `rta.sample_s`, and the rest position);
3. lets the nominal command out only if along that rollout every room margin stays >= `rta.model_margin_m`, roll
   and pitch within the CBF limits + `rta.attitude_tolerance_deg`, and every neighbour (braking likewise) farther
   than `fleet.min_separation_m` - `rta.separation_tolerance_m`; else the backup's command goes out, this tick.
   The backup's own rollout was checked one tick earlier, from this very state: that is the invariant.
4. A recoverable fault (`fault`, from `recoverable_fault`: the controller raised or returned garbage, the QP failed,
   the NMPC had no plan, a mocap gap, a deadline streak) engages the backup at once as well.
5. Back to the nominal controller once its command has passed the check, with a room margin of at least
   `rta.model_margin_m` + `rta.recover_margin_m` and no fault, for `rta.recover_s` (hysteresis).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from groundstation.config import SystemConfig
from groundstation.control.backup import BrakeAndHold
from groundstation.control.hocbf import Envelope
from groundstation.control.rollout import BackupRollout, Rollout
from groundstation.control.room import walls
from groundstation.control.separation import CheckedNeighbours, NeighbourLike, neighbour_floats
from groundstation.model import BlimpModel
from groundstation.records import CbfStatus, RtaMode, SolverReport, SolverStatus

NMPC_NO_PLAN = frozenset({SolverStatus.OVERRUN_HOLD, SolverStatus.FAILED_HOLD})
"""The NMPC ladder's rungs with no usable plan left (its shifted-plan rungs send a recent plan's input, which the
monitor judges like any other command)."""


def recoverable_fault(config: SystemConfig, failure: str, status: CbfStatus, solver: SolverReport | None,
                      mocap_age_s: float, missed_streak: int, command_gap_s: float = 0.0) -> str:
    """The tick's recoverable fault, which hands over to the backup at once ('' when none): the controller raised
    (`failure`), the QP failed, the NMPC had no plan, a mocap gap of `rta.mocap_gap_s` (the estimator coasts),
    `safety.missed_deadline_streak` missed releases in a row, or a degraded link: no command known applied at the
    bridge for `rta.command_gap_s` (`command_gap_s`: the pilot's link health; 0 in the lock-step sim, which has no
    link). The same in the lock-step sim and in flight."""
    if failure:
        return f"controller failure: {failure}"
    if status == CbfStatus.SOLVER_FAILED:
        return "QP failure"
    if solver is not None and solver.status in NMPC_NO_PLAN:
        return f"NMPC {solver.status}"
    if mocap_age_s >= config.rta.mocap_gap_s:
        return f"mocap gap of {1e3 * mocap_age_s:.0f} ms"
    if missed_streak >= config.safety.missed_deadline_streak:
        return f"{missed_streak} missed deadlines in a row"
    if command_gap_s >= config.rta.command_gap_s:
        return f"command link gap of {1e3 * command_gap_s:.0f} ms (nothing applied at the bridge)"
    return ""


@dataclass(frozen=True)
class RolloutCheck:
    """What the monitor found along one rollout."""

    safe: bool
    room_margin_m: float          # the closest the rollout comes to a wall (surface to wall; negative: through it)
    wall: str                     # which wall that is
    attitude_deg: float           # the largest |roll| or |pitch| along it
    separation_m: float = math.inf  # the closest a neighbour comes (centre to centre)

    def why(self, attitude_limit_deg: float, model_margin_m: float) -> str:
        if self.room_margin_m < model_margin_m:
            return f"predicted breach: {self.room_margin_m:.3f} m from the {self.wall} wall"
        if self.attitude_deg > attitude_limit_deg:
            return f"predicted attitude {self.attitude_deg:.2f} deg beyond {attitude_limit_deg:.2f} deg"
        return f"predicted separation {self.separation_m:.3f} m"


@dataclass(frozen=True)
class RtaDecision:
    u: np.ndarray
    mode: RtaMode
    margin_m: float               # room margin of the nominal command's rollout (nan: no nominal command to check)
    switched: str = ""            # why the mode changed on this tick ('' when it did not)


@dataclass(frozen=True)
class RtaSwitch:
    t: float
    mode: RtaMode
    reason: str


@dataclass
class RtaCounters:
    ticks: int = 0
    backup_ticks: int = 0
    engagements: int = 0
    releases: int = 0


class RuntimeAssurance:
    """The monitor and the switch of one blimp."""

    def __init__(self, config: SystemConfig, rate_hz: float, envelope: Envelope | None,
                 model: BlimpModel | None = None, actuator_lag_s: float | None = None) -> None:
        """`actuator_lag_s`: the plant's own (None: `rta.actuator_lag_s`; the ideal sim's plant has none)."""
        s = config.rta
        self.settings = s
        self.model = model or BlimpModel(config.vehicle)
        self._actuator_lag_s = s.actuator_lag_s if actuator_lag_s is None else float(actuator_lag_s)
        self.retime(rate_hz)
        self.backup = BrakeAndHold(s.backup, envelope)
        self.rollout = BackupRollout(self.model, s.backup, s.horizon_s, s.sample_s)
        cbf = config.controller.cbf
        self.attitude_limit_deg = max(cbf.phi_limit_deg, cbf.theta_limit_deg) + s.attitude_tolerance_deg
        self._att_limit = math.radians(self.attitude_limit_deg)
        self.walls = walls(config.room)
        self.radius = float(config.room.blimp_radius_m)
        self.min_distance = max(0.0, config.fleet.min_separation_m - s.separation_tolerance_m)
        self.mode = RtaMode.NOMINAL
        self.reason = ""
        self.counters = RtaCounters()
        self.switches: list[RtaSwitch] = []
        self._recovered_since = math.nan
        self._neighbours: list[tuple[str, tuple[float, ...], tuple[float, ...]]] = []
        self.last_check: RolloutCheck | None = None

    def retime(self, rate_hz: float) -> None:
        """The ticks run at `rate_hz`: the prediction looks one of them (plus the fans' lag) ahead. Only that depends
        on the rate, so a flight retimes the monitor (4.4 ms to build anew) when it learns the camera's."""
        self.dt = 1.0 / float(rate_hz)
        self._lead_s = self.dt + self._actuator_lag_s

    def reset(self) -> None:
        """Back to the nominal controller with nothing held (a new flight of the same session: at arming)."""
        self.mode, self.reason = RtaMode.NOMINAL, ""
        self._recovered_since = math.nan
        self.backup.z_hold = self.backup.psi_hold = math.nan

    def set_neighbours(self, neighbours: Iterable[NeighbourLike]) -> None:
        """The other blimps for the next decisions (as the controller's set_neighbours takes them; CheckedNeighbours
        as they are)."""
        if type(neighbours) is CheckedNeighbours:
            self._neighbours = neighbours
            return
        out = []
        for item in neighbours:
            n = neighbour_floats(item)
            if all(math.isfinite(c) for c in (*n[1], *n[2])):
                out.append(n)
        self._neighbours = out

    @property
    def neighbours(self) -> list[tuple[str, tuple[float, ...], tuple[float, ...]]]:
        """The neighbours set (finite ones), as (id, NED position, NED velocity) plain floats: what the fleet's
        batched check (groundstation.control.fleet_rta) reads."""
        return self._neighbours

    @property
    def lead_s(self) -> float:
        """How far `predict` looks ahead: one tick plus the fans' lag."""
        return self._lead_s

    # ------------------------------------------------------------------------------------ the monitor
    def predict(self, x: np.ndarray, u: np.ndarray) -> list[float]:
        """The state where the backup's thrust would take hold if it went out on the next tick: one tick plus
        `rta.actuator_lag_s` on under u (the fans' lag keeps the nominal wrench acting that long). One midpoint
        step of the model (60 ms at 100 Hz: the fastest mode it meets, the 0.51 Hz swing, is slow beside it)."""
        xs = [float(c) for c in x]
        us = [float(c) for c in u]
        h = self._lead_s
        f = self.model.derivative(xs, us)
        mid = [a + 0.5 * h * b for a, b in zip(xs, f)]
        f = self.model.derivative(mid, us)
        return [a + h * b for a, b in zip(xs, f)]

    def check(self, x: np.ndarray | list[float], z_hold: float, psi_hold: float) -> RolloutCheck:
        """Roll the backup out from x (holding z_hold, psi_hold) and check every barrier along it."""
        ro = self.rollout.run(x, z_hold, psi_hold)
        extremes = {0: (float(ro.x.min()), float(ro.x.max())), 1: (float(ro.y.min()), float(ro.y.max())),
                    2: (float(ro.z.min()), float(ro.z.max()))}
        margin, wall = math.inf, ""
        for w in self.walls:
            lo, hi = extremes[w.axis]
            h = (lo - w.bound if w.sign > 0 else w.bound - hi) - self.radius
            if h < margin:
                margin, wall = h, w.name
        attitude = max(float(np.abs(ro.roll).max()), float(np.abs(ro.pitch).max()))
        separation = self._separation(ro) if self._neighbours else math.inf
        s = self.settings
        safe = (margin >= s.model_margin_m and attitude <= self._att_limit and separation >= self.min_distance)
        return RolloutCheck(safe, margin, wall, math.degrees(attitude), separation)

    def _separation(self, ro: Rollout) -> float:
        """The closest any neighbour (braking likewise) comes along the rollout: every neighbour at once, (k,
        samples) arrays (a fleet of 16 has 15 neighbours: five numpy calls each cost ~75 us a blimp a tick); the
        same arithmetic elementwise as one neighbour at a time."""
        gh, gv = self.rollout.neighbour_h, self.rollout.neighbour_v
        ns = self._neighbours
        q = np.array([n[1] for n in ns])
        v = np.array([n[2] for n in ns])
        d2 = ((ro.x - (q[:, 0:1] + gh * v[:, 0:1])) ** 2 + (ro.y - (q[:, 1:2] + gh * v[:, 1:2])) ** 2
              + (ro.z - (q[:, 2:3] + gv * v[:, 2:3])) ** 2)
        return math.sqrt(float(d2.min()))

    # ------------------------------------------------------------------------------------ the switch
    def decide(self, t: float, x: np.ndarray, u_nominal: np.ndarray | None, fault: str = "",
               check: RolloutCheck | None = None) -> RtaDecision:
        """The command to send at this tick: the nominal one if the monitor accepts it, else the backup's. `check`:
        this tick's `check(predict(x, u_nominal))` computed already (a fleet's batch, FleetRtaCheck); used only when
        there is no fault, computed here when None."""
        self.counters.ticks += 1
        if not fault and (u_nominal is None or not all(math.isfinite(float(c)) for c in u_nominal)):
            fault = "non-finite nominal command"
        if fault:
            check = None
        else:
            if check is None:
                x1 = self.predict(x, u_nominal)  # type: ignore[arg-type]  # not None: checked above
                check = self.check(x1, x1[8], x1[11])
            self.last_check = check
        margin = check.room_margin_m if check is not None else math.nan
        s = self.settings
        if self.mode == RtaMode.NOMINAL:
            if check is not None and check.safe:
                return RtaDecision(np.asarray(u_nominal, dtype=float), RtaMode.NOMINAL, margin)
            reason = f"fault: {fault}" if fault else check.why(self.attitude_limit_deg, s.model_margin_m)  # type: ignore[union-attr]
            return self._engage(t, x, margin, reason)
        recovered = check is not None and check.safe and check.room_margin_m >= s.model_margin_m + s.recover_margin_m
        if not recovered:
            self._recovered_since = math.nan
        elif math.isnan(self._recovered_since):
            self._recovered_since = t
        if recovered and t - self._recovered_since >= s.recover_s - 1e-9:
            self.mode, self.reason = RtaMode.NOMINAL, f"margins recovered for {s.recover_s:g} s"
            self.backup.z_hold = self.backup.psi_hold = math.nan
            self.counters.releases += 1
            self.switches.append(RtaSwitch(t, RtaMode.NOMINAL, self.reason))
            return RtaDecision(np.asarray(u_nominal, dtype=float), RtaMode.NOMINAL, margin, self.reason)
        self.counters.backup_ticks += 1
        return RtaDecision(np.array(self.backup.command(x)), RtaMode.BACKUP, margin)

    def _engage(self, t: float, x: np.ndarray, margin: float, reason: str) -> RtaDecision:
        self.mode, self.reason = RtaMode.BACKUP, reason
        self._recovered_since = math.nan
        self.backup.hold(x)
        self.counters.engagements += 1
        self.counters.backup_ticks += 1
        self.switches.append(RtaSwitch(t, RtaMode.BACKUP, reason))
        return RtaDecision(np.array(self.backup.command(x)), RtaMode.BACKUP, margin, reason)
