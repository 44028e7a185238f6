"""The safety supervisor: disarmed -> armed -> flying -> landing, or aborted (fans off, latched), and why.

Layers (docs/safety.md): the bridge zeroes the fans by itself when commands stop or the ground station's
liveliness token disappears; this supervisor cuts them from the ground station on any of

    mocap stale (no new sample for `mocap_stale_s`)         tracking lost for longer than `tracking_lost_s`
    IMU stale (`imu_stale_s`; null disables)                bridge lost (liveliness gone, or status older than `bridge_lost_s`)
    outside the geofence box                               |phi| or |theta| beyond the hard limits
    a non-finite state or command                          a controller failure
    `missed_deadline_streak` missed releases in a row      an e-stop (signal, key, Zenoh message)

With the runtime assurance on (groundstation.control.rta) the pilot hands a controller failure, a non-finite
command and a shorter deadline streak over to its backup instead, and passes `rta.abort_streak` to `check()`.

An abort is latched: the state stays "aborted" (fans off, the bridge told "disarmed") until an operator reset,
which returns to "disarmed"; arming again needs every precondition fresh. "Fans off" is the safe state of a
blimp: it floats. Every transition is an event with a human-readable reason; the flight logs each one.

The supervisor is pure logic: the flight calls `check()` once per tick with a `Health` snapshot, before the
controller, and `command_ok()` after it. Times are monotonic seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from groundstation.config import SafetySettings
from groundstation.records import ACTIVE_STATES, SafetyState

DISARMED, ARMED, FLYING, LANDING, ABORTED = (SafetyState.DISARMED, SafetyState.ARMED, SafetyState.FLYING,
                                             SafetyState.LANDING, SafetyState.ABORTED)



@dataclass(frozen=True)
class Health:
    """What the supervisor looks at on one tick."""

    t: float
    mocap_age_s: float                 # now - arrival of the newest accepted mocap sample (inf: none yet)
    untracked_s: float                 # how long the rigid body has been reported untracked (0 when tracked)
    imu_age_s: float                   # now - arrival of the newest IMU packet (inf: none yet)
    bridge_alive: bool                 # the bridge's liveliness token is present
    bridge_status_age_s: float         # now - arrival of the newest bridge status (inf: none yet)
    state: np.ndarray | None           # the estimate (None until the estimator has mocap)
    missed_streak: int = 0             # consecutive missed releases
    command_gap_s: float = 0.0         # armed, and no command known applied at the bridge for this long (link health)


@dataclass(frozen=True)
class SafetyEvent:
    t: float
    state: SafetyState
    reason: str


@dataclass
class SafetySupervisor:
    settings: SafetySettings
    state: SafetyState = DISARMED
    reason: str = "starting"
    estop_latched: bool = False
    events: list[SafetyEvent] = field(default_factory=list)
    armed_at: float = math.nan
    landing_started: float = math.nan

    # ------------------------------------------------------------------------------------ transitions
    def _go(self, t: float, state: SafetyState, reason: str) -> SafetyEvent:
        self.state, self.reason = state, reason
        event = SafetyEvent(t, state, reason)
        self.events.append(event)
        return event

    def abort(self, t: float, reason: str) -> SafetyEvent | None:
        """Cut the fans and latch. A second abort while aborted keeps the first reason."""
        if self.state == ABORTED:
            return None
        return self._go(t, ABORTED, reason)

    def estop(self, t: float, source: str) -> SafetyEvent | None:
        """E-stop: abort and latch the e-stop itself (only `reset` clears it)."""
        self.estop_latched = True
        if self.state == ABORTED:
            self.reason = f"{self.reason}; e-stop ({source})"
            return None
        return self._go(t, ABORTED, f"e-stop ({source})")

    def reset(self, t: float) -> SafetyEvent | None:
        """Operator reset: aborted -> disarmed, e-stop latch cleared."""
        self.estop_latched = False
        if self.state != ABORTED:
            return None
        return self._go(t, DISARMED, "reset by operator")

    def disarm(self, t: float, reason: str = "disarmed by operator") -> SafetyEvent | None:
        if self.state in (DISARMED, ABORTED):
            return None
        return self._go(t, DISARMED, reason)

    def arm(self, t: float, h: Health) -> SafetyEvent | None:
        """Arm when every precondition holds; returns None (and leaves `reason` saying why) otherwise."""
        if self.state != DISARMED:
            return None
        problem = self.arming_problem(h)
        if problem:
            self.reason = f"cannot arm: {problem}"
            return None
        self.armed_at = t
        return self._go(t, ARMED, "armed: mocap, IMU and bridge fresh")

    def start_flying(self, t: float) -> SafetyEvent | None:
        if self.state != ARMED:
            return None
        return self._go(t, FLYING, "trajectory started")

    def land(self, t: float, reason: str = "trajectory complete") -> SafetyEvent | None:
        if self.state not in (ARMED, FLYING):
            return None
        self.landing_started = t
        return self._go(t, LANDING, reason)

    def landed(self, t: float) -> SafetyEvent | None:
        if self.state != LANDING:
            return None
        return self._go(t, DISARMED, "landed (commands ramped to zero)")

    # ------------------------------------------------------------------------------------ checks
    def arming_problem(self, h: Health) -> str:
        """Why the blimp cannot be armed now ('' when it can)."""
        s = self.settings
        if self.estop_latched:
            return "e-stop latched (reset first)"
        if not h.mocap_age_s < s.mocap_stale_s:
            return "no fresh mocap"
        if h.untracked_s > 0:
            return "rigid body not tracked"
        if s.imu_stale_s is not None and not h.imu_age_s < s.imu_stale_s:
            return "no fresh IMU"
        if not h.bridge_alive or not h.bridge_status_age_s < s.bridge_lost_s:
            return "bridge not alive"
        if h.state is None:
            return "no state estimate"
        return self._state_problem(h.state)

    def _state_problem(self, x: np.ndarray) -> str:
        s = self.settings
        # Plain floats: twelve numpy scalar reads and a numpy check cost more than the checks themselves.
        values = x.tolist() if isinstance(x, np.ndarray) else [float(v) for v in x]
        if not all(map(math.isfinite, values)):
            return "non-finite state estimate"
        p = values[6:9]
        lo, hi = s.geofence.min_ned, s.geofence.max_ned
        for i, axis in enumerate("xyz"):
            if not lo[i] <= p[i] <= hi[i]:
                return f"outside the geofence ({axis} = {p[i]:.2f} m, allowed {lo[i]:g}..{hi[i]:g})"
        roll, pitch = math.degrees(values[9]), math.degrees(values[10])
        if abs(roll) > s.max_roll_deg:
            return f"roll {roll:.1f} deg beyond the hard limit {s.max_roll_deg:g} deg"
        if abs(pitch) > s.max_pitch_deg:
            return f"pitch {pitch:.1f} deg beyond the hard limit {s.max_pitch_deg:g} deg"
        return ""

    def check(self, h: Health, streak_limit: int | None = None) -> SafetyEvent | None:
        """Once per tick, before the controller: abort on any stale input or bad state while the fans may run.

        `streak_limit`: missed releases in a row that abort (None: `missed_deadline_streak`; the runtime assurance
        hands a shorter streak over to its backup and passes its own `rta.abort_streak`)."""
        if self.state not in ACTIVE_STATES:
            return None
        s = self.settings
        if not h.mocap_age_s < s.mocap_stale_s:
            return self.abort(h.t, f"mocap stale: no new sample for {_ms(h.mocap_age_s)}")
        if h.untracked_s > s.tracking_lost_s:
            return self.abort(h.t, f"tracking lost for {h.untracked_s:.2f} s (limit {s.tracking_lost_s:g} s)")
        if s.imu_stale_s is not None and not h.imu_age_s < s.imu_stale_s:
            return self.abort(h.t, f"IMU stale: no packet for {_ms(h.imu_age_s)}")
        if not h.bridge_alive:
            return self.abort(h.t, "bridge lost: its liveliness token disappeared")
        if not h.bridge_status_age_s < s.bridge_lost_s:
            return self.abort(h.t, f"bridge lost: no status for {_ms(h.bridge_status_age_s)}")
        if h.missed_streak >= (s.missed_deadline_streak if streak_limit is None else streak_limit):
            return self.abort(h.t, f"{h.missed_streak} missed deadlines in a row")
        if h.state is not None:
            problem = self._state_problem(h.state)
            if problem:
                return self.abort(h.t, problem)
        return None

    def command_ok(self, t: float, u: np.ndarray | None, failure: str = "") -> SafetyEvent | None:
        """After the controller: abort on a controller failure or a non-finite command."""
        if self.state not in ACTIVE_STATES:
            return None
        if failure:
            return self.abort(t, f"controller failure: {failure}")
        if u is None or not np.isfinite(u).all():  # the array's method: np.all's wrapper costs ~1 us a call
            return self.abort(t, f"non-finite command {None if u is None else list(u)}")
        return None

    # ------------------------------------------------------------------------------------ outputs
    @property
    def fans_may_run(self) -> bool:
        return self.state in ACTIVE_STATES

    def command_scale(self, t: float) -> float:
        """1 while flying; ramps from 1 to 0 over `landing_ramp_s` while landing; 0 when the fans must be off."""
        if self.state in (ARMED, FLYING):
            return 1.0
        if self.state == LANDING:
            ramp = self.settings.landing_ramp_s
            return 0.0 if ramp <= 0 else max(0.0, 1.0 - (t - self.landing_started) / ramp)
        return 0.0


def _ms(seconds: float) -> str:
    return "ever" if not math.isfinite(seconds) else f"{seconds * 1e3:.0f} ms"


@dataclass(frozen=True)
class Breach:
    """Two blimps closer than the breach distance."""

    a: str
    b: str
    distance_m: float


@dataclass
class SeparationMonitor:
    """The fleet's last line: pairs of airborne blimps closer than `breach_m` (the separation barrier keeps them
    `fleet.min_separation_m` apart; a breach means it could not), and the closest approach seen so far.

    Pure logic like the supervisor: the flight calls `check(t, positions)` once per tick with the estimated
    positions of the blimps whose fans may run, and aborts both blimps of every breach it returns.
    """

    breach_m: float
    closest_m: float = math.inf
    closest_t: float = math.nan
    closest_pair: tuple[str, str] = ("", "")
    breaches: list[tuple[float, Breach]] = field(default_factory=list)

    def check(self, t: float, positions: dict[str, np.ndarray]) -> list[Breach]:
        """The pairs closer than `breach_m` now (each pair once, in id order); updates the closest approach."""
        ids = sorted(positions)
        # Plain floats first: math.dist on two numpy arrays reads them element by element (~2 us a pair, 120 pairs
        # at 16 blimps), on two lists it is ~0.15 us.
        points = {k: np.asarray(positions[k], dtype=float).tolist() for k in ids}
        found: list[Breach] = []
        for i, a in enumerate(ids):
            pa = points[a]
            for b in ids[i + 1:]:
                d = math.dist(pa, points[b])
                if d < self.closest_m:
                    self.closest_m, self.closest_t, self.closest_pair = d, t, (a, b)
                if d < self.breach_m:
                    found.append(Breach(a, b, d))
        for breach in found:
            self.breaches.append((t, breach))
        return found
