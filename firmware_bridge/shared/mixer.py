"""The open-blimp mixer without its defects: wrench (fx, fy, fz, tau_z) -> six fan thrusts, and back.

Geometry (gt-mab.md section 2; s = sqrt(2)/2, d_c = `actuators.fan_spacing_m`, H the Heaviside step, body FRD,
fz < 0 pushes up)::

    f1 = s max(-fx, 0) + s max( fy, 0) + (2/d_c) max( tz, 0)
    f2 = s max( fx, 0) + s max( fy, 0) + (2/d_c) max(-tz, 0)
    f3 = s max( fx, 0) + s max(-fy, 0) + (2/d_c) max( tz, 0)
    f4 = s max(-fx, 0) + s max(-fy, 0) + (2/d_c) max(-tz, 0)
    f5 = f6 = -fz / 2                       (vertical pair, reversible, asymmetric table)

Fans 1-4 push one way only (f >= 0). The map is exactly inverted by
``fx = s (f2 + f3 - f1 - f4)``, ``fy = s (f1 + f2 - f3 - f4)``, ``tau_z = (d_c / 4)(f1 + f3 - f2 - f4)``,
``fz = -(f5 + f6)`` (`wrench_from_fan_thrusts`), which is what the emulated motor board uses.

What differs from `open-blimp/src/pyBlimp/mixer.py` (its defects, not copied):
- saturation is per fan, after mixing, against the real thrust tables, and scales the *whole* wrench by one
  factor, so the direction of (fx, fy, fz, tau_z) is kept (no per-axis clipping, no circle-for-diamond limit);
- downward thrust (fz > 0) is mixed onto the reversed vertical fans, never silently dropped;
- nothing is scaled by 0.1 when |fz| is large;
- inputs are never mutated (tuples in, tuples out).

All six thrusts are positively homogeneous in the wrench (f(a w) = a f(w) for a >= 0), so the set of wrenches the
fans make without saturating is a polytope containing the origin: `Mixer.envelope` gives it as rows A w <= b for
the ground station's QP, and saturation is the largest a in (0, 1] that puts a w inside it.

Pure Python, no numpy: this runs on the Pi.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

from firmware_bridge.shared.settings import ActuatorSettings
from firmware_bridge.shared.thrust import ThrustTable

S = math.sqrt(2.0) / 2.0
N_FANS = 6

Wrench = tuple[float, float, float, float]
FanVector = tuple[float, float, float, float, float, float]


class MixerError(ValueError):
    """A wrench the mixer cannot take (wrong length, not finite)."""


def _as_wrench(wrench: Sequence[float]) -> Wrench:
    try:
        fx, fy, fz, tz = (float(v) for v in wrench)
    except (TypeError, ValueError) as exc:
        raise MixerError(f"expected a wrench of 4 numbers (fx, fy, fz, tau_z), got {wrench!r}") from exc
    if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz) and math.isfinite(tz)):
        raise MixerError(f"expected a finite wrench, got {(fx, fy, fz, tz)!r}")
    return fx, fy, fz, tz


def wrench_from_fan_thrusts(thrusts: Sequence[float], fan_spacing_m: float) -> Wrench:
    """The exact inverse of the mixer: six fan thrusts (motor order 1..6, N) -> (fx, fy, fz, tau_z)."""
    f1, f2, f3, f4, f5, f6 = thrusts
    return (
        S * (f2 + f3 - f1 - f4),
        S * (f1 + f2 - f3 - f4),
        -(f5 + f6),
        0.25 * fan_spacing_m * (f1 + f3 - f2 - f4),
    )


@dataclass(frozen=True)
class WrenchEnvelope:
    """The wrenches the fans make without saturating, exactly: { w : A w <= b } with w = (fx, fy, fz, tau_z).

    Each row is a sum of the positive-part terms of one fan (see the module docstring) and its bound is that
    fan's thrust limit in N, so b scales linearly with the fans' limits: `scaled(0.9)` keeps 10 % margin.
    Horizontal rows come from every pair and the triple of a fan's three terms (a single term is implied by two
    pair rows of other fans with the same limit, so those are left out); the last two rows bound fz via the
    vertical pair. 18 rows; none is redundant (tests/unit/test_mixer.py checks each with a linear program).
    """

    rows: tuple[Wrench, ...]
    bounds: tuple[float, ...]
    labels: tuple[str, ...]
    fan_min: FanVector
    fan_max: FanVector

    @property
    def a(self) -> tuple[Wrench, ...]:
        """A of A w <= b (alias of `rows`)."""
        return self.rows

    @property
    def b(self) -> tuple[float, ...]:
        """b of A w <= b (alias of `bounds`)."""
        return self.bounds

    def slack(self, wrench: Sequence[float]) -> tuple[float, ...]:
        """b - A w per row (negative where the wrench needs more than a fan has)."""
        w = _as_wrench(wrench)
        return tuple(b - (r[0] * w[0] + r[1] * w[1] + r[2] * w[2] + r[3] * w[3]) for r, b in zip(self.rows, self.bounds))

    def contains(self, wrench: Sequence[float], tol: float = 1e-12) -> bool:
        """True when the fans make `wrench` without saturating (within `tol` newtons of fan thrust)."""
        return min(self.slack(wrench)) >= -tol

    def scaled(self, margin: float) -> WrenchEnvelope:
        """The same polytope with every fan limit multiplied by `margin` (0 < margin <= 1)."""
        if not (0.0 < margin <= 1.0):
            raise ValueError(f"expected 0 < margin <= 1, got {margin!r}")
        return WrenchEnvelope(
            rows=self.rows,
            bounds=tuple(b * margin for b in self.bounds),
            labels=self.labels,
            fan_min=tuple(v * margin for v in self.fan_min),  # type: ignore[arg-type]
            fan_max=tuple(v * margin for v in self.fan_max),  # type: ignore[arg-type]
        )


@dataclass(frozen=True, slots=True)
class MixResult:
    """What the mixer made of one wrench."""

    requested: Wrench
    applied: Wrench  # = scale * requested: what the fans will make (before throttle quantization)
    scale: float  # 1.0 inside the envelope, < 1 when saturated
    thrusts: FanVector  # per motor 1..6, N
    duties: FanVector  # per motor 1..6, in [-1, 1] (negative: a reversed vertical fan)

    @property
    def saturated(self) -> bool:
        return self.scale < 1.0


class Mixer:
    """Wrench -> fan thrusts -> duties for the open-blimp gondola (see the module docstring)."""

    def __init__(self, actuators: ActuatorSettings | None = None) -> None:
        act = actuators or ActuatorSettings()
        self.actuators = act
        self.fan_spacing_m = float(act.fan_spacing_m)
        self.horizontal = ThrustTable.from_settings(act.horizontal, act.newtons_per_gram)
        self.vertical = ThrustTable.from_settings(act.vertical, act.newtons_per_gram)
        self.tables: tuple[ThrustTable, ...] = (self.horizontal,) * 4 + (self.vertical,) * 2
        self.fan_min: FanVector = tuple(max(0.0, t.min_thrust) if i < 4 else t.min_thrust for i, t in enumerate(self.tables))  # type: ignore[assignment]
        self.fan_max: FanVector = tuple(t.max_thrust for t in self.tables)  # type: ignore[assignment]
        self._k = 2.0 / self.fan_spacing_m
        if self.fan_max[0] <= 0.0 or self.fan_max[4] <= 0.0 or self.fan_min[4] >= 0.0:
            raise ValueError("the mixer needs horizontal fans that push and vertical fans that push both ways")
        self.envelope = self._build_envelope()

    # ------------------------------------------------------------------ mixing
    def fan_thrusts(self, wrench: Sequence[float]) -> FanVector:
        """The six fan thrusts (motor order 1..6, N) for `wrench`, without saturation (may exceed the tables)."""
        fx, fy, fz, tz = _as_wrench(wrench)
        px, nx = (S * fx, 0.0) if fx > 0.0 else (0.0, -S * fx)
        py, ny = (S * fy, 0.0) if fy > 0.0 else (0.0, -S * fy)
        pt, nt = (self._k * tz, 0.0) if tz > 0.0 else (0.0, -self._k * tz)
        fv = -0.5 * fz
        return (nx + py + pt, px + py + nt, px + ny + pt, nx + ny + nt, fv, fv)

    def saturation_scale(self, thrusts: Sequence[float]) -> float:
        """Largest a in (0, 1] with a * thrusts inside every fan's table."""
        scale = 1.0
        for f, lo, hi in zip(thrusts, self.fan_min, self.fan_max):
            if f > hi:
                scale = min(scale, hi / f)
            elif f < lo:
                scale = min(scale, lo / f)
        return scale

    def mix(self, wrench: Sequence[float]) -> MixResult:
        """Mix and saturate `wrench`: one factor scales the whole wrench into the envelope, keeping its direction."""
        w = _as_wrench(wrench)
        thrusts = self.fan_thrusts(w)
        scale = self.saturation_scale(thrusts)
        if scale < 1.0:
            applied: Wrench = (w[0] * scale, w[1] * scale, w[2] * scale, w[3] * scale)
            # Homogeneous map: the scaled thrusts are the thrusts of the scaled wrench; clamp only float dust.
            thrusts = tuple(  # type: ignore[assignment]
                min(hi, max(lo, f * scale)) for f, lo, hi in zip(thrusts, self.fan_min, self.fan_max)
            )
        else:
            applied = w
        duties = tuple(table.duty(f) for table, f in zip(self.tables, thrusts))
        return MixResult(requested=w, applied=applied, scale=scale, thrusts=thrusts, duties=duties)  # type: ignore[arg-type]

    def duties(self, wrench: Sequence[float]) -> FanVector:
        """Shortcut: the six saturated duties (motor order 1..6) for `wrench`."""
        return self.mix(wrench).duties

    def saturate(self, wrench: Sequence[float]) -> tuple[Wrench, float]:
        """(the wrench the fans will make, the scale factor applied) for `wrench`."""
        r = self.mix(wrench)
        return r.applied, r.scale

    def wrench_from_thrusts(self, thrusts: Sequence[float]) -> Wrench:
        """Exact inverse of `fan_thrusts` (for any thrusts the mixer produced)."""
        return wrench_from_fan_thrusts(thrusts, self.fan_spacing_m)

    def thrusts_from_duties(self, duties: Sequence[float]) -> FanVector:
        """Fan thrusts the tables give for six duties (motor order)."""
        return tuple(table.thrust(d) for table, d in zip(self.tables, duties))  # type: ignore[return-value]

    # ------------------------------------------------------------------ envelope
    def _build_envelope(self) -> WrenchEnvelope:
        k = self._k
        # The three positive-part terms of each horizontal fan, as coefficient rows on (fx, fy, fz, tz).
        terms = {
            1: (((-S, 0.0, 0.0, 0.0), "-fx"), ((0.0, S, 0.0, 0.0), "+fy"), ((0.0, 0.0, 0.0, k), "+tz")),
            2: (((S, 0.0, 0.0, 0.0), "+fx"), ((0.0, S, 0.0, 0.0), "+fy"), ((0.0, 0.0, 0.0, -k), "-tz")),
            3: (((S, 0.0, 0.0, 0.0), "+fx"), ((0.0, -S, 0.0, 0.0), "-fy"), ((0.0, 0.0, 0.0, k), "+tz")),
            4: (((-S, 0.0, 0.0, 0.0), "-fx"), ((0.0, -S, 0.0, 0.0), "-fy"), ((0.0, 0.0, 0.0, -k), "-tz")),
        }
        rows: list[Wrench] = []
        bounds: list[float] = []
        labels: list[str] = []
        seen: set[Wrench] = set()
        for fan, fan_terms in terms.items():
            for size in (2, 3):
                for combo in itertools.combinations(fan_terms, size):
                    row = tuple(sum(c[0][j] for c in combo) for j in range(4))
                    if row in seen:
                        continue
                    seen.add(row)  # type: ignore[arg-type]
                    rows.append(row)  # type: ignore[arg-type]
                    bounds.append(self.fan_max[fan - 1])
                    labels.append(f"fan{fan}: " + " ".join(c[1] for c in combo))
        # Vertical pair: f5 = f6 = -fz/2 within [fan_min, fan_max].
        rows.append((0.0, 0.0, -0.5, 0.0))
        bounds.append(self.fan_max[4])
        labels.append("fan5/6 up: -fz/2 <= max")
        rows.append((0.0, 0.0, 0.5, 0.0))
        bounds.append(-self.fan_min[4])
        labels.append("fan5/6 down: fz/2 <= -min")
        return WrenchEnvelope(
            rows=tuple(rows), bounds=tuple(bounds), labels=tuple(labels), fan_min=self.fan_min, fan_max=self.fan_max
        )
