"""Which of the model's parameters a fit moves, and how a vector of free numbers becomes model Parameters.

Names are those of the `vehicle` section; a per-axis parameter (a 3-list there) is fitted axis by axis, and
`--params` may name one axis (`damping_linear.z`) or all three (`damping_linear`). Each free number is the
parameter in units of its nominal value (1.0 = nominal), so the solver's steps, bounds and finite differences are
alike for a 0.0009 N m s damping and a 0.05 m offset; the net weight, nominally 0, is in units of 0.01 N.

Moving the centre of gravity moves nothing else: the thrust point is where the gondola is, so r_z_tg follows
(r_z_gb + r_z_tg stays the configured CB-to-gondola distance), as the emulator's mismatched plant does.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from groundstation.config import VehicleSettings
from groundstation.model import Parameters

PER_AXIS = ("damping_linear", "damping_angular", "added_mass", "inertia")
SCALAR = ("r_z_gb", "net_weight_n")
IDENTIFIABLE = ("r_z_gb", "damping_linear", "damping_angular", "added_mass", "inertia", "net_weight_n")
AXES = ("x", "y", "z")
NET_WEIGHT_UNIT_N = 0.01
# Bounds of a positive parameter, as multiples of its nominal value; the net weight's in newtons.
POSITIVE_BOUNDS = (0.1, 10.0)
NET_WEIGHT_BOUNDS_N = (-0.2, 0.2)
# The CG may not reach the gondola (r_z_tg > 0): at most this fraction of the CB-to-gondola distance.
MAX_CG_FRACTION = 0.9


class ParameterError(ValueError):
    """A --params entry that names no identifiable parameter."""


@dataclass(frozen=True)
class Component:
    """One free number: a parameter, or one axis of a per-axis parameter."""

    name: str  # vehicle key
    axis: int | None  # 0, 1, 2 for a per-axis parameter

    @property
    def label(self) -> str:
        return self.name if self.axis is None else f"{self.name}.{AXES[self.axis]}"


def parse_components(names: Sequence[str] | None) -> list[Component]:
    """The components named (all identifiable ones for None), in the canonical order, each once."""
    wanted: set[tuple[str, int | None]] = set()
    for raw in names if names is not None else IDENTIFIABLE:
        name, _, axis = raw.strip().partition(".")
        if name not in IDENTIFIABLE:
            raise ParameterError(f"unknown parameter {raw!r}: expected one of {', '.join(IDENTIFIABLE)} "
                                 f"(a per-axis one optionally with .x, .y or .z)")
        if name in SCALAR:
            if axis:
                raise ParameterError(f"{name} has no axes (got {raw!r})")
            wanted.add((name, None))
        elif axis:
            if axis not in AXES:
                raise ParameterError(f"unknown axis {axis!r} in {raw!r}: expected x, y or z")
            wanted.add((name, AXES.index(axis)))
        else:
            wanted.update((name, i) for i in range(3))
    if not wanted:
        raise ParameterError("no parameters to fit")
    order = {n: i for i, n in enumerate(IDENTIFIABLE)}
    return [Component(n, a) for n, a in sorted(wanted, key=lambda c: (order[c[0]], -1 if c[1] is None else c[1]))]


class ParameterMap:
    """Free numbers theta (one per component) <-> the model's Parameters, around the nominal vehicle."""

    def __init__(self, vehicle: VehicleSettings, components: Sequence[Component]) -> None:
        self.vehicle = vehicle
        self.nominal = Parameters.from_settings(vehicle)
        self.components = list(components)
        self.thrust_point = vehicle.r_z_gb + vehicle.r_z_tg
        self.units = np.array([self._nominal_value(c) if c.name != "net_weight_n" else NET_WEIGHT_UNIT_N
                               for c in self.components])

    def _nominal_value(self, c: Component) -> float:
        value = getattr(self.nominal, c.name)
        value = value if c.axis is None else value[c.axis]
        if not value > 0:
            raise ParameterError(f"vehicle.{c.label} is {value!r}: a fitted parameter needs a positive nominal value")
        return float(value)

    @property
    def labels(self) -> list[str]:
        return [c.label for c in self.components]

    def theta0(self) -> np.ndarray:
        """The nominal values as free numbers."""
        return np.array([self.value(self.nominal, c) for c in self.components]) / self.units

    @staticmethod
    def value(p: Parameters, c: Component) -> float:
        v = getattr(p, c.name)
        return float(v if c.axis is None else v[c.axis])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = [], []
        for c, unit in zip(self.components, self.units):
            if c.name == "net_weight_n":
                lo.append(NET_WEIGHT_BOUNDS_N[0] / unit)
                hi.append(NET_WEIGHT_BOUNDS_N[1] / unit)
            elif c.name == "r_z_gb":
                lo.append(POSITIVE_BOUNDS[0])
                hi.append(min(POSITIVE_BOUNDS[1], MAX_CG_FRACTION * self.thrust_point / unit))
            else:
                lo.append(POSITIVE_BOUNDS[0])
                hi.append(POSITIVE_BOUNDS[1])
        return np.array(lo), np.array(hi)

    def physical(self, theta: np.ndarray) -> np.ndarray:
        """The components' values in SI units."""
        return np.asarray(theta, dtype=float) * self.units

    def parameters(self, theta: np.ndarray) -> Parameters:
        """The model's Parameters with the components set from theta (r_z_tg following r_z_gb)."""
        fields: dict[str, object] = {}
        per_axis = {name: list(getattr(self.nominal, name)) for name in PER_AXIS}
        for c, v in zip(self.components, self.physical(theta)):
            if c.axis is None:
                fields[c.name] = float(v)
            else:
                per_axis[c.name][c.axis] = float(v)
        for name, values in per_axis.items():
            fields[name] = tuple(values)
        if "r_z_gb" in fields:
            fields["r_z_tg"] = self.thrust_point - float(fields["r_z_gb"])  # type: ignore[arg-type]
        return dataclasses.replace(self.nominal, **fields)  # type: ignore[arg-type]

    def vehicle_overlay(self, theta: np.ndarray) -> dict[str, object]:
        """The `vehicle` keys a fit changes (per-axis ones as whole lists, r_z_tg with r_z_gb), for a config overlay."""
        p = self.parameters(theta)
        names = {c.name for c in self.components}
        out: dict[str, object] = {}
        for name in IDENTIFIABLE:
            if name in names:
                value = getattr(p, name)
                out[name] = [float(v) for v in value] if name in PER_AXIS else float(value)
        if "r_z_gb" in names:
            out["r_z_tg"] = float(p.r_z_tg)
        return out
