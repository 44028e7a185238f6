"""The simulated blimp: the paper's model integrated with RK4, plus what the real blimp has and the model lacks.

In `lab` realism the plant's parameters differ from the controller's model (RealismSettings.mismatch: scale
factors on mass, inertia, added mass, CB-to-CG distance and damping; the thrust point stays where it is, so the
CG-to-thrust lever changes with the CG) and the blimp is `net_weight_n` heavy (the flight logs show ~0.014 N).
In `ideal` realism the plant is the controller's model exactly.

The input is the wrench (fx, fy, fz, tau_z) at the gondola, held constant over a step (the emulated motor board
supplies it, fan lag included); the model's input map L turns fx, fy into the lever-arm roll and pitch torques.

`Plant` is one blimp; `BatchPlant` is N blimps of the same true parameters (the lab emulator's fleet), stepped
together with the model's batched form (`model.BatchModel`: one set of numpy calls for all N) from two blimps on,
and with the plain-float form for one (faster there). Both are tested equal to N independent `Plant`s.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from firmware_bridge.shared.attitude import Quat, euler_to_quat
from groundstation.config import RealismSettings, VehicleSettings
from groundstation.model import STATE_SIZE, BatchModel, BlimpModel, Parameters, Vec3, Vector, hover_state


def _scaled(v: Vec3, k: float) -> Vec3:
    return (v[0] * k, v[1] * k, v[2] * k)


def plant_parameters(vehicle: VehicleSettings, realism: RealismSettings | None) -> Parameters:
    """The true parameters: the model's, or (lab realism) the model's with the configured mismatch."""
    p = Parameters.from_settings(vehicle)
    if realism is None:
        return p
    mm = realism.mismatch
    r_gb = p.r_z_gb * mm.r_z_gb
    thrust_point = p.r_z_gb + p.r_z_tg  # CB to gondola: fixed by the hardware
    return dataclasses.replace(
        p,
        m_rb=p.m_rb * mm.m_rb,
        inertia=_scaled(p.inertia, mm.inertia),
        added_mass=_scaled(p.added_mass, mm.added_mass),
        r_z_gb=r_gb,
        r_z_tg=thrust_point - r_gb,
        damping_linear=_scaled(p.damping_linear, mm.damping_linear),
        damping_angular=_scaled(p.damping_angular, mm.damping_angular),
        net_weight_n=realism.net_weight_n,
    )


class Plant:
    """True state of the emulated blimp; `step(dt)` integrates it with the current wrench."""

    def __init__(self, vehicle: VehicleSettings, realism: RealismSettings | None = None,
                 start_position: Vector = (0.0, 0.0, -1.0), start_yaw: float = 0.0) -> None:
        self.model = BlimpModel(plant_parameters(vehicle, realism))
        # Plain floats: numpy float64 elements (what list(ndarray) gives) make derivative()'s arithmetic ~3x slower.
        self.x: list[float] = hover_state(start_position, start_yaw).tolist()
        self.u: list[float] = [0.0, 0.0, 0.0, 0.0]
        self.t = 0.0

    def set_wrench(self, u: Vector) -> None:
        """The wrench (fx, fy, fz, tau_z) at the gondola from now on."""
        self.u = [float(v) for v in u]

    def step(self, dt: float) -> None:
        """Advance by dt with RK4 (use steps of a few ms at most: the swing mode is at ~0.5 Hz)."""
        self.x = self.model.rk4_step(self.x, self.u, dt)
        self.t += dt

    @property
    def state(self) -> np.ndarray:
        """The true 12-state (v_b, w_b, p, Theta)."""
        return np.array(self.x)

    def quaternion(self) -> Quat:
        """Body-to-NED attitude, (w, x, y, z)."""
        return euler_to_quat(self.x[9], self.x[10], self.x[11])

    def body_rates(self) -> np.ndarray:
        return np.array(self.x[3:6])

    def linear_acceleration_body(self) -> np.ndarray:
        """Acceleration of the CB in the body frame, gravity excluded (what the BNO055 calls linear acceleration)."""
        return np.array(_linear_acceleration(self.model, self.x, self.u))


# From this many blimps on, one batched RK4 step is cheaper than N plain-float ones (measured, docs/results.md:
# ~20 us a blimp in plain floats, ~50 us for one to ~60 us for eight batched, on the 2-vCPU test VM).
VECTORISE_FROM = 3
Start = tuple[Vector, float]
"""A blimp's start: NED position and yaw (rad)."""


class BatchPlant:
    """True states of N emulated blimps with the same true parameters; `step(dt)` integrates all of them.

    `states` holds the N 12-states (row i is blimp i; an (N, 12) array, or a list of lists on the plain-float
    path): each step *replaces* it and never mutates it, so a reader on another thread (the gondolas' BNO055)
    that took a reference sees one consistent step. `set_wrenches()` likewise replaces the inputs.
    """

    def __init__(self, vehicle: VehicleSettings, realism: RealismSettings | None = None,
                 starts: Sequence[Start] = (((0.0, 0.0, -1.0), 0.0),), *, vectorised: bool | None = None) -> None:
        """`vectorised`: None picks by N (VECTORISE_FROM); True or False forces the form (tests, benchmarks)."""
        if not starts:
            raise ValueError("a batch plant needs at least one blimp")
        self.model = BlimpModel(plant_parameters(vehicle, realism))
        self.n = len(starts)
        self.vectorised = self.n >= VECTORISE_FROM if vectorised is None else vectorised
        self.batch = BatchModel(self.model) if self.vectorised else None
        rows = [hover_state(position, yaw).tolist() for position, yaw in starts]  # plain floats (see Plant)
        self.states: np.ndarray | list[list[float]] = np.array(rows) if self.vectorised else rows
        self.start_states = self.states  # never mutated either: hold() copies rows out of it
        self.inputs: np.ndarray | list[list[float]] = (np.zeros((self.n, 4)) if self.vectorised
                                                       else [[0.0, 0.0, 0.0, 0.0] for _ in range(self.n)])
        self.t = 0.0

    def hold(self, held: Sequence[bool]) -> None:
        """Put the blimps whose `held` is true back at their start, at rest (a hand holding each one); the states
        are replaced, not mutated, as by step()."""
        if isinstance(self.states, np.ndarray):
            mask = np.asarray(held, dtype=bool)
            states = self.states.copy()
            states[mask] = np.asarray(self.start_states)[mask]
            self.states = states
        else:
            self.states = [list(s0) if h else x for x, s0, h in zip(self.states, self.start_states, held)]

    def set_wrenches(self, u: Sequence[Vector] | np.ndarray) -> None:
        """Each blimp's wrench (fx, fy, fz, tau_z) at its gondola from now on (one row per blimp)."""
        if len(u) != self.n:
            raise ValueError(f"expected {self.n} wrenches, got {len(u)}")
        if self.vectorised:
            self.inputs = np.array(u, dtype=float).reshape(self.n, 4)
        else:
            self.inputs = [[float(v) for v in row] for row in u]

    def set_wrench(self, i: int, u: Vector) -> None:
        """Blimp i's wrench from now on (the others keep theirs)."""
        rows = [list(map(float, row)) for row in self.inputs]
        rows[i] = [float(v) for v in u]
        self.set_wrenches(rows)

    def step(self, dt: float) -> None:
        """Advance every blimp by dt with RK4 (the same arithmetic as Plant.step, blimp by blimp)."""
        if self.batch is not None:
            self.states = self.batch.rk4_step(self.states, self.inputs, dt)
        else:
            rk4 = self.model.rk4_step
            self.states = [rk4(x, u, dt) for x, u in zip(self.states, self.inputs)]
        self.t += dt

    # ------------------------------------------------------------------ one blimp's view
    def row(self, i: int) -> list[float]:
        """Blimp i's true 12-state (v_b, w_b, p, Theta) as plain floats."""
        x = self.states[i]
        return x.tolist() if isinstance(x, np.ndarray) else list(x)

    def state(self, i: int) -> np.ndarray:
        return np.array(self.row(i))

    @property
    def x(self) -> np.ndarray:
        """All true states, (N, 12)."""
        return np.asarray(self.states, dtype=float).reshape(self.n, STATE_SIZE)

    def quaternion(self, i: int) -> Quat:
        x = self.states[i]
        return euler_to_quat(float(x[9]), float(x[10]), float(x[11]))

    def body_rates(self, i: int) -> np.ndarray:
        return np.array(self.row(i)[3:6])

    def linear_acceleration_body(self, i: int) -> np.ndarray:
        """Blimp i's CB acceleration in its body frame, gravity excluded (the BNO055's linear acceleration)."""
        return np.array(self.linear_acceleration(i))

    def linear_acceleration(self, i: int, x: list[float] | None = None) -> Vec3:
        """linear_acceleration_body(i) as plain floats (what blimp i's BNO055 asks for, 100 times a second); `x`:
        blimp i's state as the caller already read it (`row(i)`), so that both come from one step."""
        u = self.inputs[i]
        return _linear_acceleration(self.model, self.row(i) if x is None else x,
                                    u.tolist() if isinstance(u, np.ndarray) else u)


def _linear_acceleration(model: BlimpModel, x: list[float], u: Sequence[float]) -> Vec3:
    """v_dot + w x v of the CB, body frame, in plain floats (np.cross on 3-vectors alone costs ~30 us)."""
    vx, vy, vz, wx, wy, wz = x[0:6]
    ax, ay, az = model.derivative(x, u)[0:3]
    return (ax + (wy * vz - wz * vy), ay + (wz * vx - wx * vz), az + (wx * vy - wy * vx))
