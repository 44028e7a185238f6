"""The paper's reference trajectories, relative to the start pose, with analytic first and second derivatives.

As flown (gt-mab.md section 5), psi held at the start yaw:
- line: x = x0 + 0.05 t for 40 s, then a 20 s settle (hold);
- helix: x = x0 + r (1 - cos(2 pi t / T)), y = y0 + r sin(2 pi t / T), z = z0 - h t / T for T = 40 s, then a 20 s
  settle at (x0, y0, z0 - h). The reference starts with a velocity step (dy/dt = 2 pi r / T = 0.118 m/s at t = 0),
  exactly as flown;
- sawtooth: 180 s around a 0.5 m square (legs +x, +y, -x, -y, 45 s each) while z climbs 0.5 m in the first half of
  every leg and comes back down in the second half;
- swap (not the paper's; for fleets): hover, a minimum-jerk crossing to the opposite slot of the formation, hover
  (one blimp alone: out along +x and back).
- swing and sysid (not the paper's; for system identification, docs/identification.md): steps at hover followed by
  free ringing of the roll/pitch swing, and a multi-sine in x, y, z and yaw.

`speed` K > 1 replays the motion K times faster (the paper's 'aggressive' runs): p(t) = p1(K t), v = K p1',
a = K^2 p1''. The settle phase afterwards is not sped up. Second derivatives are exact away from the kinks of the
piecewise-linear paths (line start/end, sawtooth corners), where they are zero as in the paper's references.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from groundstation.config import TrajectoryKind, TrajectorySettings
from groundstation.records import ReferencePhase


@dataclass(frozen=True)
class Reference:
    """y_d = (x, y, z, psi) and its first two derivatives at one time (NED, rad)."""

    y: np.ndarray
    y_dot: np.ndarray
    y_ddot: np.ndarray
    phase: ReferencePhase = ReferencePhase.TRACK  # TRACK while moving, SETTLE while holding the end point, DONE after

    @property
    def position(self) -> np.ndarray:
        return self.y[:3]

    @property
    def yaw(self) -> float:
        return float(self.y[3])


class Trajectory:
    """Base class: a motion of `move_duration` seconds (at speed 1) followed by a settle hold."""

    name = "trajectory"

    def __init__(self, start_position: np.ndarray, start_yaw: float, speed: float, settle_s: float, move_duration: float) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self.start = np.asarray(start_position, dtype=float).copy()
        self.yaw0 = float(start_yaw)
        self.speed = float(speed)
        self.settle_s = float(settle_s)
        self.move_duration_1x = float(move_duration)

    @property
    def move_duration(self) -> float:
        """Moving time at this speed."""
        return self.move_duration_1x / self.speed

    @property
    def duration(self) -> float:
        """Moving time plus settle time."""
        return self.move_duration + self.settle_s

    def offset(self, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Offset from the start, and its derivatives, at time s of the speed-1 motion (0 <= s <= move_duration_1x)."""
        raise NotImplementedError

    def __call__(self, t: float) -> Reference:
        """The reference at time t since the start of the trajectory."""
        k = self.speed
        if t < self.move_duration:
            s = max(t, 0.0) * k
            d, dd, ddd = self.offset(s)
            phase = ReferencePhase.TRACK
            vel, acc = dd * k, ddd * k * k
        else:
            d, _, _ = self.offset(self.move_duration_1x)
            vel = acc = np.zeros(3)
            phase = ReferencePhase.SETTLE if t < self.duration else ReferencePhase.DONE
        y = np.array([*(self.start + d), self.yaw0])
        return Reference(y=y, y_dot=np.array([*vel, 0.0]), y_ddot=np.array([*acc, 0.0]), phase=phase)


class Line(Trajectory):
    name = "line"

    def __init__(self, start_position, start_yaw, settings, speed: float = 1.0) -> None:
        super().__init__(start_position, start_yaw, speed, settings.settle_s, settings.duration_s)
        self.v = settings.speed_mps

    def offset(self, s: float):
        return np.array([self.v * s, 0.0, 0.0]), np.array([self.v, 0.0, 0.0]), np.zeros(3)


class Helix(Trajectory):
    name = "helix"

    def __init__(self, start_position, start_yaw, settings, speed: float = 1.0) -> None:
        super().__init__(start_position, start_yaw, speed, settings.settle_s, settings.period_s)
        self.r = settings.radius_m
        self.period = settings.period_s
        self.climb = settings.climb_m

    def offset(self, s: float):
        w = 2.0 * math.pi / self.period
        c, sn = math.cos(w * s), math.sin(w * s)
        r, h, T = self.r, self.climb, self.period
        d = np.array([r * (1.0 - c), r * sn, -h * s / T])
        dd = np.array([r * w * sn, r * w * c, -h / T])
        ddd = np.array([r * w * w * c, -r * w * w * sn, 0.0])
        return d, dd, ddd


class Sawtooth(Trajectory):
    name = "sawtooth"
    LEGS = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))

    def __init__(self, start_position, start_yaw, settings, speed: float = 1.0) -> None:
        super().__init__(start_position, start_yaw, speed, settings.settle_s, 4 * settings.leg_s)
        self.side = settings.side_m
        self.leg = settings.leg_s
        self.height = settings.height_m

    def offset(self, s: float):
        leg = min(int(s // self.leg), 3)
        tau = s - leg * self.leg
        corner = np.zeros(2)
        for i in range(leg):
            corner += self.side * np.array(self.LEGS[i])
        dx, dy = self.LEGS[leg]
        speed = self.side / self.leg
        xy = corner + speed * tau * np.array([dx, dy])
        half = self.leg / 2.0
        climb_rate = self.height / half
        if tau < half:
            z, vz = -climb_rate * tau, -climb_rate
        else:
            z, vz = -self.height + climb_rate * (tau - half), climb_rate
        return np.array([xy[0], xy[1], z]), np.array([speed * dx, speed * dy, vz]), np.zeros(3)


class Breakout(Trajectory):
    """Straight along +x at `speed_mps` for `distance_m`, through whatever wall is there (the RTA's adversary)."""

    name = "breakout"

    def __init__(self, start_position, start_yaw, settings, speed: float = 1.0) -> None:
        super().__init__(start_position, start_yaw, speed, settings.settle_s, settings.distance_m / settings.speed_mps)
        self.v = settings.speed_mps

    def offset(self, s: float):
        return np.array([self.v * s, 0.0, 0.0]), np.array([self.v, 0.0, 0.0]), np.zeros(3)


def minimum_jerk(tau: float) -> tuple[float, float, float]:
    """The minimum-jerk blend s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 on [0, 1] and its first two derivatives."""
    tau = min(max(tau, 0.0), 1.0)
    t2, t3 = tau * tau, tau * tau * tau
    return 10 * t3 - 15 * t3 * tau + 6 * t3 * t2, 30 * t2 - 60 * t3 + 30 * t2 * t2, 60 * tau - 180 * t2 + 120 * t3


class HeldTrajectory(Trajectory):
    """A hover of `hold_s` at the start (not sped up), the motion, then a hover at `end` (the settle, not sped up)."""

    hold_s: float
    end: np.ndarray

    @property
    def move_duration(self) -> float:
        """Hover before plus the motion at this speed."""
        return self.hold_s + self.move_duration_1x / self.speed

    def __call__(self, t: float) -> Reference:
        k = self.speed
        zero = np.zeros(4)
        if t < self.hold_s:
            return Reference(y=np.array([*self.start, self.yaw0]), y_dot=zero, y_ddot=zero.copy(), phase=ReferencePhase.TRACK)
        if t < self.move_duration:
            d, dd, ddd = self.offset((t - self.hold_s) * k)
            return Reference(y=np.array([*(self.start + d), self.yaw0]), y_dot=np.array([*(dd * k), 0.0]),
                             y_ddot=np.array([*(ddd * k * k), 0.0]), phase=ReferencePhase.TRACK)
        phase = ReferencePhase.SETTLE if t < self.duration else ReferencePhase.DONE
        return Reference(y=np.array([*self.end, self.yaw0]), y_dot=zero, y_ddot=zero.copy(), phase=phase)


class Swap(HeldTrajectory):
    """Hover, then minimum-jerk legs through `waypoints` (equal time each), then hover at the last one.

    Rest to rest on every leg (velocity and acceleration zero at each waypoint), so the reference has no steps.
    In a fleet each blimp gets two waypoints: its slot and the slot point-reflected through the formation's centre
    (`groundstation.fleet.member_trajectory`); alone, a blimp flies out along +x by `distance_m` and back. The hover
    before the motion (`hold_s`) and after it (`settle_s`) are not sped up by `speed`.
    """

    name = "swap"

    def __init__(self, start_position, start_yaw, settings, speed: float = 1.0, goal=None) -> None:
        super().__init__(start_position, start_yaw, speed, settings.settle_s, settings.move_s)
        self.hold_s = float(settings.hold_s)
        if goal is None:
            self.waypoints = [self.start, self.start + np.array([settings.distance_m, 0.0, 0.0]), self.start]
        else:
            self.waypoints = [self.start, np.asarray(goal, dtype=float).copy()]
        self.leg_s = self.move_duration_1x / (len(self.waypoints) - 1)
        self.end = self.waypoints[-1]

    def offset(self, s: float):
        leg = min(int(s // self.leg_s), len(self.waypoints) - 2)
        p0, p1 = self.waypoints[leg], self.waypoints[leg + 1]
        blend, rate, accel = minimum_jerk((s - leg * self.leg_s) / self.leg_s)
        delta = p1 - p0
        return p0 + blend * delta - self.start, delta * (rate / self.leg_s), delta * (accel / self.leg_s**2)


class Swing(HeldTrajectory):
    """Swing tests at hover: short minimum-jerk steps (+x, back, +y, back), each followed by a hold.

    Each step asks the controller for a short force pulse, which tips the gondola; during the hold the roll or pitch
    swing rings freely (the zero dynamics: nothing tracks it), which is what shows the CG offset, the inertia and the
    angular damping. The hover before (`hold_s`) and after (`settle_s`) is not sped up.
    """

    name = "swing"

    def __init__(self, start_position, start_yaw, settings, speed: float = 1.0) -> None:
        self.leg_1x = settings.step_s + settings.ring_s
        super().__init__(start_position, start_yaw, speed, settings.settle_s, 4 * self.leg_1x)
        self.hold_s = float(settings.hold_s)
        self.step_s = float(settings.step_s)
        d = settings.step_m
        self.waypoints = [self.start + np.array(o) for o in ((0, 0, 0), (d, 0, 0), (0, 0, 0), (0, d, 0), (0, 0, 0))]
        self.end = self.start

    def offset(self, s: float):
        leg = min(int(s // self.leg_1x), 3)
        p0, p1 = self.waypoints[leg], self.waypoints[leg + 1]
        blend, rate, accel = minimum_jerk((s - leg * self.leg_1x) / self.step_s)
        delta = p1 - p0
        return p0 + blend * delta - self.start, delta * (rate / self.step_s), delta * (accel / self.step_s**2)


class Sysid(Trajectory):
    """A multi-sine in x, y, z and yaw about the start pose, faded in and out (minimum jerk) so it starts and ends at rest.

    The sines are the harmonics k / duration_s between min_frequency_hz and max_frequency_hz, dealt to the four axes
    in turn (no two axes share a frequency, so their effects can be told apart), with Schroeder phases (a low peak
    for the power). A sine's amplitude is its share of the axis's peak excursion, or less where its acceleration
    would exceed its share of `accel_mps2` (the fans' forces grow with the square of the frequency): the sum never
    exceeds the axis's peak excursion nor its peak acceleration (the fade adds a little at its ends).
    """

    name = "sysid"

    def __init__(self, start_position, start_yaw, settings, speed: float = 1.0) -> None:
        super().__init__(start_position, start_yaw, speed, settings.settle_s, settings.duration_s)
        period = settings.duration_s
        harmonics = [k for k in range(math.ceil(settings.min_frequency_hz * period), math.floor(settings.max_frequency_hz * period) + 1)
                     if k > 0]
        peaks = (settings.amplitude_m, settings.amplitude_m, settings.amplitude_z_m, math.radians(settings.amplitude_yaw_deg))
        self.ramp = float(settings.ramp_s)
        self.components: list[list[tuple[float, float, float]]] = []  # per axis: (omega, amplitude, phase)
        for axis, peak in enumerate(peaks):
            ks = harmonics[axis::4]
            accel = settings.accel_mps2 * peak / settings.amplitude_m
            omegas = [2 * math.pi * k / period for k in ks]
            self.components.append([(w, min(peak, accel / (w * w)) / len(ks), -math.pi * i * (i + 1) / len(ks))
                                    for i, w in enumerate(omegas)])
        # The same as (4, n) arrays, padded with silent sines (amplitude 0), for one numpy pass per call.
        n = max(len(c) for c in self.components)
        self._omega, self._amplitude, self._phase = (np.zeros((4, n)) for _ in range(3))
        for axis, comps in enumerate(self.components):
            for i, (w, a, phi) in enumerate(comps):
                self._omega[axis, i], self._amplitude[axis, i], self._phase[axis, i] = w, a, phi

    def _envelope(self, s: float) -> tuple[float, float, float]:
        end = self.move_duration_1x
        if s < self.ramp:
            e, de, dde = minimum_jerk(s / self.ramp)
            return e, de / self.ramp, dde / self.ramp**2
        if s > end - self.ramp:
            e, de, dde = minimum_jerk((end - s) / self.ramp)
            return e, -de / self.ramp, dde / self.ramp**2
        return 1.0, 0.0, 0.0

    def signal(self, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The four axes' offsets (x, y, z, yaw) at time s of the speed-1 motion, and their first two derivatives."""
        w, a = self._omega, self._amplitude
        arg = w * s + self._phase
        sin, cos = np.sin(arg), np.cos(arg)
        m = (a * sin).sum(axis=1)
        dm = (a * w * cos).sum(axis=1)
        ddm = -(a * w * w * sin).sum(axis=1)
        e, de, dde = self._envelope(s)
        return e * m, de * m + e * dm, dde * m + 2 * de * dm + e * ddm

    def offset(self, s: float):
        d, dd, ddd = self.signal(s)
        return d[:3], dd[:3], ddd[:3]

    def __call__(self, t: float) -> Reference:
        k, zero = self.speed, np.zeros(4)
        if t < self.move_duration:
            d, dd, ddd = self.signal(max(t, 0.0) * k)
            base = np.array([*self.start, self.yaw0])
            return Reference(y=base + d, y_dot=dd * k, y_ddot=ddd * k * k, phase=ReferencePhase.TRACK)
        phase = ReferencePhase.SETTLE if t < self.duration else ReferencePhase.DONE
        return Reference(y=np.array([*self.start, self.yaw0]), y_dot=zero, y_ddot=zero.copy(), phase=phase)


def make_trajectory(kind: TrajectoryKind, settings: TrajectorySettings, start_position, start_yaw: float = 0.0,
                    speed: float = 1.0) -> Trajectory:
    """The named trajectory of the configuration, starting at (start_position, start_yaw).

    For one blimp of a fleet use `groundstation.fleet.member_trajectory` (its slot, and the swap's goal).
    """
    classes = {"line": (Line, settings.line), "helix": (Helix, settings.helix), "sawtooth": (Sawtooth, settings.sawtooth),
               "swap": (Swap, settings.swap), "swing": (Swing, settings.swing), "sysid": (Sysid, settings.sysid),
               "breakout": (Breakout, settings.breakout)}
    if kind not in classes:
        raise ValueError(f"unknown trajectory {kind!r}: expected one of {', '.join(classes)}")
    cls, own = classes[kind]
    return cls(start_position, start_yaw, own, speed)


def cbf_gamma_override(kind: TrajectoryKind, settings: TrajectorySettings) -> float | None:
    """The gamma this trajectory was flown with, when it overrides the controller's (the sawtooth: 1)."""
    return getattr(settings, kind).cbf_gamma
