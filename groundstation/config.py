"""The system configuration: every option of the ground station, the emulator and the simulator.

The defaults are the GT-MAB as the paper flew it (`../shared/reference/gt-mab.md`); `config/gt-mab.yaml` spells
the same values out and a test keeps the two equal. Files are YAML, merged in order (`--config a.yaml --config
b.yaml`), and validated into frozen dataclasses; an unknown key, a wrong type or an out-of-range value fails with
the key path and what was expected. The sections both ends read (blimp, link, actuators) are declared in
`firmware_bridge.shared.settings` and the bridge's own in `firmware_bridge.config`, so that the Pi can read this
same file without numpy.

`groundstation config docs` prints every option with its description; `docs/configuration.md` is that output.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from firmware_bridge.config import BridgeSettings
from firmware_bridge.shared.scheduling import RealtimeMode
from firmware_bridge.shared.settings import ActuatorSettings, BlimpSettings, LinkSettings, operator_name_problem
from firmware_bridge.shared.typed_config import (
    ConfigError,
    build,
    iter_options,
    option,
    parse_assignment,  # noqa: F401 -- re-exported: the station's --set
    read_config_files,
    to_plain,
)
from groundstation.records import ControllerKind, TrajectoryKind  # noqa: F401 -- TrajectoryKind: re-exported for trajectory.py

Realism = Literal["ideal", "lab"]
BridgesMode = Literal["auto", "process", "hub"]
HUB_ABOVE_BLIMPS = 4  # emulator.bridges: auto runs a hub above this many blimps (docs/results.md section 9)

REPO_CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"


# --------------------------------------------------------------------------------------------- vehicle
@dataclass(frozen=True)
class VehicleSettings:
    """GT-MAB rigid body, added mass and damping (gt-mab.md section 1). Body origin at the centre of buoyancy."""

    m_rb: float = option(0.1249, "Rigid-body mass m_RB.", gt=0, unit="kg")
    inertia: tuple[float, ...] = option(
        [0.005821, 0.005821, 0.005821], "I_RB about the CG: (I_x, I_y, I_z).", gt=0, length=3, unit="kg m^2"
    )
    added_mass: tuple[float, ...] = option(
        [0.0466, 0.0466, 0.0545], "Added mass (m_Ax, m_Ay, m_Az); added inertia is taken as 0.", ge=0, length=3, unit="kg"
    )
    r_z_gb: float = option(0.05, "r_z,g/b: CB to CG along body z (+ down).", gt=0, unit="m")
    r_z_tg: float = option(0.245, "r_z,t/g: CG to thrust point along body z (lever arm of fx, fy about the CG).", gt=0, unit="m")
    damping_linear: tuple[float, ...] = option([0.0125, 0.0125, 0.0480], "Linear damping D_v (x, y, z).", ge=0, length=3, unit="N s/m")
    damping_angular: tuple[float, ...] = option(
        [0.000862, 0.000862, 0.000862], "Angular damping D_w (x, y, z).", ge=0, length=3, unit="N m s/rad"
    )
    gravity: float = option(9.8, "g; f_z,g = m_RB g produces restoring torque only (buoyancy cancels weight).", gt=0, unit="m/s^2")
    net_weight_n: float = option(
        0.0, "Weight minus buoyancy (+ down). The paper's model has none; the real blimp flew ~0.014 N heavy.", unit="N"
    )


# --------------------------------------------------------------------------------------------- controller
@dataclass(frozen=True)
class FblSettings:
    k1: tuple[float, ...] = option([1.1, 1.1, 5.0, 0.4], "Position gains k1 on (x, y, z, psi) errors (paper section V).", gt=0, length=4)
    k2: tuple[float, ...] = option([0.5, 0.5, 5.0, 0.4], "Velocity gains k2 on (x, y, z, psi) error rates.", gt=0, length=4)


@dataclass(frozen=True)
class YawBarrierSettings:
    enabled: bool = option(False, "Add a third HOCBF row that keeps |psi - psi_ref| within limit_deg.")
    limit_deg: float = option(10.0, "Yaw-error limit of the optional yaw barrier.", gt=0, lt=180, unit="deg")
    gamma: float = option(10.0, "gamma of the yaw barrier.", gt=0)


@dataclass(frozen=True)
class QpSettings:
    eps_abs: float = option(1e-8, "OSQP absolute tolerance (tight: the CBF rows are thin half-spaces).", gt=0, le=1e-3)
    eps_rel: float = option(1e-8, "OSQP relative tolerance.", gt=0, le=1e-3)
    max_iter: int = option(
        4000, "OSQP iteration cap; hitting it is a solver failure with a defined fallback (the relaxed QP's answer at the "
        "cap is kept when it beats that fallback).", ge=10)
    polish: bool = option(
        True, "OSQP solution polishing: the exact answer on the active set OSQP found (the QP only runs when a row is active)."
    )
    slack_weight: float = option(
        1e3, "Weight of the CBF slack (rows normalised: slack in N) in the relaxed QP solved when the hard QP is infeasible.", gt=0
    )
    actuator_margin: float = option(1.0, "Fraction of the fans' thrust envelope the QP may use.", gt=0, le=1.0)
    least_distance: bool = option(
        True, "Answer each QP exactly as a least-distance problem by NNLS (or prove it infeasible, Farkas), checked "
        "against its KKT conditions, before OSQP (docs/controller.md); false: OSQP for every QP.")
    input_weights: tuple[float, ...] = option(
        [1.0, 1.0, 1.0, 100.0],
        "W of the QP objective (mu - u)' W (mu - u) on (fx, fy, fz, tau_z). 100 m^-2 on the torque = 1/(0.1 m)^2 "
        "prices a yaw torque like the force that makes it at a 10 cm arm; [1, 1, 1, 1] is the paper's unweighted QP, "
        "which buys roll corrections with yaw torque (docs/controller.md).", gt=0, length=4,
    )


@dataclass(frozen=True)
class CbfSettings:
    barrier: Literal["quadratic", "quartic"] = option("quadratic", "h = (lim^2 - a^2)/2 as flown, or the paper's quartic (lim^4 - a^4)/4.")
    phi_limit_deg: float = option(5.0, "Roll limit of the barrier.", gt=0, lt=90, unit="deg")
    theta_limit_deg: float = option(5.0, "Pitch limit of the barrier.", gt=0, lt=90, unit="deg")
    gamma_phi: float = option(10.0, "gamma_phi (10 on the line and helix, 1 on the sawtooth as flown).", gt=0)
    gamma_theta: float = option(10.0, "gamma_theta.", gt=0)
    yaw: YawBarrierSettings = option(YawBarrierSettings(), "Optional yaw-error barrier.")
    actuator_limits: bool = option(True, "Bound the QP by the fans' thrust envelope (the paper's QP had no bounds).")
    qp: QpSettings = option(QpSettings(), "OSQP settings.")


@dataclass(frozen=True)
class LqrSettings:
    q_diag: tuple[float, ...] = option(
        [100, 100, 100, 0.01, 0.01, 0.04, 400, 400, 400, 32.83, 32.83, 32.83],
        "Q on (vx, vy, vz, wx, wy, wz, x, y, z, phi, theta, psi) errors (paper's Bryson weights).", ge=0, length=12,
    )
    r_diag: tuple[float, ...] = option([81632.65, 81632.65, 2500, 1e8], "R on (fx, fy, fz, tau_z).", gt=0, length=4)
    discrete: bool = option(True, "Discrete-time LQR on the zero-order-hold model at the loop rate (else continuous-time).")


@dataclass(frozen=True)
class NmpcWeights:
    q: tuple[float, ...] = option(
        [100.0, 100.0, 100.0, 0.04, 400.0, 400.0, 400.0, 328.28],
        "Stage weights on (vx, vy, vz, wz, x, y, z, psi) errors (velocities in NED): the paper's Bryson-style 1/e_max^2 "
        "with e_max = 0.1 m/s, 5 rad/s (wz), 0.05 m, and 10/(10 deg)^2 on psi.", ge=0, length=8,
    )
    r: tuple[float, ...] = option(
        [8163.27, 8163.27, 250.0, 1.0e7],
        "Weights on (fx, fy, fz, tau_z): the paper's 0.1 x 100/u_max^2 with u_max = (0.035, 0.035, 0.2 N, 0.001 N m).",
        gt=0, length=4,
    )


@dataclass(frozen=True)
class NmpcStateLimits:
    phi_limit_deg: float = option(5.0, "Roll limit of the optional state constraint (the HOCBF's 5 deg).", gt=0, lt=90, unit="deg")
    theta_limit_deg: float = option(5.0, "Pitch limit of the optional state constraint.", gt=0, lt=90, unit="deg")
    slack_l1: float = option(
        1.0e3,
        "Exact-penalty (L1) weight of the constraint slack; the limits are soft so a start beyond them stays feasible.", gt=0, unit="1/rad",
    )
    slack_l2: float = option(1.0e6, "Quadratic weight of the constraint slack.", ge=0, unit="1/rad^2")


@dataclass(frozen=True)
class NmpcFallbackSettings:
    max_shifted_ticks: int = option(
        5,
        "Consecutive failed or timed-out solves served from the shifted previous plan before the hold rung.", ge=0,
    )
    hold: Literal["lqr", "zeros"] = option(
        "lqr", "Last rung of the ladder: the LQR baseline's command (always available) or the zero wrench (hover of the "
        "neutrally buoyant model).")


@dataclass(frozen=True)
class NmpcIpoptSettings:
    horizon_steps: int = option(10, "Horizon length N (the paper: 10).", ge=1, le=200)
    step_s: float = option(0.05, "Horizon step (the paper: 0.05 s, i.e. 0.5 s of horizon).", gt=0, le=0.5, unit="s")
    substeps: int = option(1, "RK4 steps per horizon step (the paper's code: one explicit-Euler step).", ge=1, le=50)
    input_bounds: Literal["paper_box", "envelope"] = option(
        "paper_box", "paper_box: |fx|, |fy| <= 0.035 N, |fz| <= 0.2 N, |tau_z| <= 0.001 N m as the paper; envelope: the "
        "fans' exact wrench envelope (A u <= b from the mixer). The command is scaled into the envelope either way.")
    state_constraints: bool = option(False, "Add the roll/pitch limits of `controller.nmpc.state_limits` (soft).")
    budget_fraction: float = option(0.8, "Compute budget as a fraction of the control period.", gt=0, le=1.0)
    budget_s: float | None = option(None, "Compute budget in seconds; null: budget_fraction x period.", gt=0, unit="s")
    max_iter: int = option(100, "IPOPT iteration cap (hitting it is a failed solve: the ladder).", ge=1)
    tol: float = option(1e-6, "IPOPT tol.", gt=0, le=1e-2)
    acceptable_tol: float = option(1e-4, "IPOPT acceptable_tol ('solved to acceptable level' counts as solved).", gt=0, le=1.0)
    warm_start: bool = option(True, "Start from the shifted previous solution, primal and dual (warm_start_init_point).")
    hessian: Literal["exact", "gauss-newton"] = option(
        "gauss-newton", "IPOPT's Hessian of the Lagrangian: exact (CasADi AD, with the dynamics' curvature) or the cost's "
        "Gauss-Newton J'J (several times cheaper per iteration; the same solution).")
    jit: bool = option(False, "Compile the NLP's functions with CasADi's JIT (gcc) at construction.")


@dataclass(frozen=True)
class NmpcRtiSettings:
    horizon_steps: int = option(10, "Horizon length N.", ge=1, le=200)
    step_s: float = option(
        0.1,
        "Horizon step: 0.1 s gives a 1 s horizon at N = 10 (the paper's 0.5 s horizon tracks worse than LQR).", gt=0, le=0.5, unit="s",
    )
    substeps: int = option(1, "RK4 steps per horizon step.", ge=1, le=50)
    state_constraints: bool = option(True, "Add the roll/pitch limits of `controller.nmpc.state_limits` (soft, linearised).")
    budget_fraction: float = option(0.5, "Compute budget as a fraction of the control period.", gt=0, le=1.0)
    budget_s: float | None = option(None, "Compute budget in seconds; null: budget_fraction x period.", gt=0, unit="s")
    qp_solver: Literal["daqp", "qpoases"] = option(
        "daqp",
        "Dense QP solver of the real-time iteration (CasADi conic plugin): DAQP (dual active set) or qpOASES.",
    )
    jit: bool = option(False, "Compile the linearisation function with CasADi's JIT (gcc) at construction.")


@dataclass(frozen=True)
class NmpcSettings:
    weights: NmpcWeights = option(NmpcWeights(), "The paper's cost weights.")
    paper_box: tuple[float, ...] = option(
        [0.035, 0.035, 0.2, 0.001],
        "The paper's input bounds |u_i| <= value on (fx, fy, fz, tau_z); also the input scaling.", gt=0, length=4,
    )
    state_limits: NmpcStateLimits = option(NmpcStateLimits(), "Roll/pitch state constraints (when a variant enables them).")
    fallback: NmpcFallbackSettings = option(NmpcFallbackSettings(), "Deadline and failure ladder.")
    ipopt: NmpcIpoptSettings = option(NmpcIpoptSettings(), "`nmpc`: the full NLP solved by IPOPT every tick.")
    rti: NmpcRtiSettings = option(NmpcRtiSettings(), "`nmpc-rti`: one Gauss-Newton SQP iteration (a QP) per tick.")


@dataclass(frozen=True)
class ControllerSettings:
    kind: ControllerKind = option(
        ControllerKind.FBL_CBF,
        "fbl-cbf (FBL + HOCBF QP), fbl (FBL alone), lqr, nmpc (IPOPT) or nmpc-rti (real-time iteration).",
    )
    fbl: FblSettings = option(FblSettings(), "Feedback-linearization gains.")
    cbf: CbfSettings = option(CbfSettings(), "HOCBF safety filter.")
    lqr: LqrSettings = option(LqrSettings(), "LQR baseline.")
    nmpc: NmpcSettings = option(NmpcSettings(), "Nonlinear MPC baselines (docs/controller.md).")


# --------------------------------------------------------------------------------------------- trajectories
@dataclass(frozen=True)
class LineSettings:
    speed_mps: float = option(0.05, "Speed along +x.", gt=0, unit="m/s")
    duration_s: float = option(40.0, "Moving time at speed 1.", gt=0, unit="s")
    settle_s: float = option(20.0, "Hold at the end point afterwards (not sped up).", ge=0, unit="s")
    cbf_gamma: float | None = option(None, "Override of the CBF gammas for this trajectory; null keeps the controller's.", gt=0)


@dataclass(frozen=True)
class HelixSettings:
    radius_m: float = option(0.75, "Radius of the circle.", gt=0, unit="m")
    period_s: float = option(40.0, "Time of one turn at speed 1 (the whole helix).", gt=0, unit="s")
    climb_m: float = option(0.5, "Height gained over the turn (z decreases: NED).", unit="m")
    settle_s: float = option(20.0, "Hold at the end point afterwards.", ge=0, unit="s")
    cbf_gamma: float | None = option(None, "Override of the CBF gammas for this trajectory.", gt=0)


@dataclass(frozen=True)
class SawtoothSettings:
    side_m: float = option(0.5, "Side of the square (legs +x, +y, -x, -y).", gt=0, unit="m")
    leg_s: float = option(45.0, "Time per leg at speed 1.", gt=0, unit="s")
    height_m: float = option(0.5, "Climb, then descent, on every leg.", gt=0, unit="m")
    settle_s: float = option(0.0, "Hold at the end point afterwards.", ge=0, unit="s")
    cbf_gamma: float | None = option(1.0, "Override of the CBF gammas (the paper flew gamma = 1 on the sawtooth).", gt=0)


@dataclass(frozen=True)
class SwapSettings:
    hold_s: float = option(3.0, "Hover at the start before moving (not sped up).", ge=0, unit="s")
    move_s: float = option(
        40.0, "Time of the crossing at speed 1 (minimum jerk: peak speed 1.875 x distance / move_s).", gt=0, unit="s")
    settle_s: float = option(15.0, "Hover at the goal afterwards (not sped up).", ge=0, unit="s")
    distance_m: float = option(
        1.5, "A single blimp (no fleet) flies out along +x by this much and back; in a fleet each blimp crosses to the "
        "slot point-reflected through the formation's centre.", gt=0, unit="m")
    cbf_gamma: float | None = option(None, "Override of the CBF gammas for this trajectory.", gt=0)


@dataclass(frozen=True)
class BreakoutSettings:
    speed_mps: float = option(0.3, "Speed along +x, from the start (a velocity step, as the line's).", gt=0, unit="m/s")
    distance_m: float = option(
        4.0, "How far it goes: from sim.start_ned, 1 m past the default room's x_max wall.", gt=0, unit="m")
    settle_s: float = option(5.0, "Hold at the end point afterwards.", ge=0, unit="s")
    cbf_gamma: float | None = option(None, "Override of the CBF gammas for this trajectory.", gt=0)


@dataclass(frozen=True)
class SwingSettings:
    hold_s: float = option(3.0, "Hover at the start before the first step (not sped up).", ge=0, unit="s")
    step_m: float = option(
        0.1, "Size of each reference step (minimum jerk): +x, back, +y, back. Small enough that the swing stays within "
        "the CBF's roll and pitch limits, or the runtime assurance's backup takes over and damps the ringing.",
        gt=0, le=1, unit="m")
    step_s: float = option(2.0, "Duration of each step at speed 1: short, so the step is a force pulse.", gt=0, unit="s")
    ring_s: float = option(8.0, "Hold after each step, the swing ringing freely (zero dynamics) at speed 1.", gt=0, unit="s")
    settle_s: float = option(2.0, "Hover at the start point afterwards.", ge=0, unit="s")
    cbf_gamma: float | None = option(None, "Override of the CBF gammas for this trajectory.", gt=0)


@dataclass(frozen=True)
class SysidSettings:
    duration_s: float = option(60.0, "Length of the multi-sine at speed 1 (also its base period).", gt=0, unit="s")
    amplitude_m: float = option(0.4, "Peak x and y excursion of the multi-sine (each axis).", gt=0, le=2, unit="m")
    amplitude_z_m: float = option(0.1, "Peak z excursion.", gt=0, le=2, unit="m")
    amplitude_yaw_deg: float = option(20.0, "Peak yaw excursion.", gt=0, le=90, unit="deg")
    accel_mps2: float = option(
        0.15, "Peak x and y acceleration of the multi-sine (z and yaw scaled by their peaks): each sine's amplitude is "
        "the smaller of its share of the peak excursion and its share of this over (2 pi f)^2, so the fast ones stay "
        "within the fans and the roll and pitch within the CBF's limits.", gt=0, unit="m/s^2")
    min_frequency_hz: float = option(0.05, "Lowest sine.", gt=0, unit="Hz")
    max_frequency_hz: float = option(
        0.4, "Highest sine: few, strong sines at the low frequencies that show the linear damping and the mass (their "
        "time constant is ~10 s); the swing trajectory rings the swing mode (near 0.5 Hz).", gt=0, unit="Hz")
    ramp_s: float = option(3.0, "Minimum-jerk fade in and out of the multi-sine (starts and ends at rest).", gt=0, unit="s")
    settle_s: float = option(5.0, "Hover at the start point afterwards.", ge=0, unit="s")
    cbf_gamma: float | None = option(None, "Override of the CBF gammas for this trajectory.", gt=0)

    def validate(self) -> None:
        if self.max_frequency_hz <= self.min_frequency_hz:
            raise ConfigError("max_frequency_hz", f"expected above min_frequency_hz ({self.min_frequency_hz}), "
                                                  f"got {self.max_frequency_hz}")
        if 2 * self.ramp_s >= self.duration_s:
            raise ConfigError("ramp_s", f"expected under half of duration_s ({self.duration_s}), got {self.ramp_s}")


@dataclass(frozen=True)
class TrajectorySettings:
    line: LineSettings = option(LineSettings(), "x = x0 + 0.05 t for 40 s, then hold.")
    helix: HelixSettings = option(HelixSettings(), "One turn of radius 0.75 m climbing 0.5 m in 40 s, then hold.")
    sawtooth: SawtoothSettings = option(SawtoothSettings(), "A 0.5 m square with a 0.5 m climb and descent per leg.")
    swap: SwapSettings = option(
        SwapSettings(), "Fleet: every blimp crosses to the opposite slot through the formation's centre (two blimps: "
        "head-on), minimum jerk between hovers.")
    swing: SwingSettings = option(
        SwingSettings(), "Identification: short steps at hover (+x, back, +y, back), each followed by free ringing.")
    sysid: SysidSettings = option(SysidSettings(), "Identification: a multi-sine in x, y, z and yaw within the envelope.")
    breakout: BreakoutSettings = option(
        BreakoutSettings(), "Not a flight to fly: straight at the x_max wall at 0.3 m/s and past it (runtime assurance "
        "tests).")


# --------------------------------------------------------------------------------------------- loop, safety
@dataclass(frozen=True)
class LoopSettings:
    trigger: Literal["frame", "timer"] = option(
        "frame",
        "frame: each mocap frame releases the tick (every `frame_divisor`-th frame), so a command leaves one compute "
        "after its frame at any camera rate, with a watchdog release when frames stop; timer: releases on a fixed "
        "schedule at rate_hz (see `sync`).",
    )
    rate_hz: float = option(
        100.0,
        "Control rate (the paper flew 20 Hz). With trigger: frame, the expected rate: the measured camera rate divided "
        "by frame_divisor takes over once known (the controller is built for it before arming).",
        ge=20, le=500, unit="Hz",
    )
    frame_divisor: int = option(1, "trigger: frame: tick on every N-th mocap frame (a 360 Hz camera, N = 3: 120 Hz).", ge=1, le=32)
    deadline_fraction: float = option(
        1.0,
        "trigger: frame: a command must be out within this fraction of the tick interval after its frame arrived "
        "(the deadline); later is a miss, and `safety.missed_deadline_streak` misses in a row abort. 1: before the "
        "next frame releases the next tick (with a fleet, the k-th blimp's command also waits for k-1 others'). How "
        "soon commands actually leave is measured apart (arrival -> published, in the report).",
        gt=0, le=1,
    )
    watchdog_intervals: float = option(
        2.5,
        "trigger: frame: when no frame released a tick for this many tick intervals, the watchdog releases one (stale "
        "mocap then takes its own path through the supervisor).",
        gt=1, le=100,
    )
    prepare_lead_s: float = option(
        0.0015,
        "trigger: frame: this long before the next frame is expected, take the link's inputs, predict the state and "
        "run the controller's model terms, so the tick after the frame has less to do and finds its code warm "
        "(docs/timing.md); 0: off.",
        ge=0, le=0.02, unit="s",
    )
    timer: Literal["timerfd", "asyncio"] = option(
        "timerfd", "Release timer: Linux timerfd (ns, counts expirations) or asyncio call_at (ms)."
    )
    realtime: RealtimeMode = option(
        "auto",
        "auto: SCHED_FIFO at realtime_priority when the kernel allows it (root, CAP_SYS_NICE or RLIMIT_RTPRIO), the "
        "normal scheduler otherwise, with a warning saying how to grant it; require: refuse to fly without it; off.",
    )
    realtime_priority: int | None = option(
        50, "SCHED_FIFO priority (1-99) of the ground-station process, set before its threads start (they inherit it); "
        "null: 50. On a busy machine it is what keeps the command on time (docs/timing.md).", ge=1, le=99,
    )
    cpu_affinity: tuple[int, ...] | None = option(None, "Pin the ground-station process to these CPUs (null: all).", ge=0)
    sync: Literal["free", "mocap"] = option(
        "free", "trigger: timer: free: releases on the loop's own schedule; mocap: phase-locked to the camera (releases "
        "`sync_margin_s` after each expected frame arrival; needs a loop rate that is a multiple or a divisor of the "
        "mocap rate).")
    sync_margin_s: float = option(
        0.0005, "Phase-locked loop: release this long after a frame is expected to arrive.", ge=0, le=0.01, unit="s"
    )


@dataclass(frozen=True)
class GeofenceSettings:
    min_ned: tuple[float, ...] = option([-3.0, -3.0, -3.0], "Lower corner of the allowed box (x, y, z in NED).", length=3, unit="m")
    max_ned: tuple[float, ...] = option(
        [3.0, 3.0, -0.1], "Upper corner of the allowed box (z = -0.1 m: 10 cm above the floor).", length=3, unit="m"
    )

    def validate(self) -> None:
        for i, (lo, hi) in enumerate(zip(self.min_ned, self.max_ned)):
            if lo >= hi:
                raise ConfigError(f"max_ned[{i}]", f"expected a number > min_ned[{i}] ({lo:g}), got {hi:g}")


@dataclass(frozen=True)
class SafetySettings:
    mocap_stale_s: float = option(0.2, "Abort when no mocap frame arrived for this long.", gt=0, unit="s")
    tracking_lost_s: float = option(1.0, "Abort when the rigid body has been untracked (tracking_valid = 0) for this long.", gt=0, unit="s")
    imu_stale_s: float | None = option(
        1.0, "Abort when no IMU packet arrived for this long; null flies on mocap-derived rates.", gt=0, unit="s"
    )
    bridge_lost_s: float = option(0.5, "Abort when the bridge's liveliness token is gone or its status is this old.", gt=0, unit="s")
    max_roll_deg: float = option(25.0, "Hard roll limit (far beyond the CBF's): abort.", gt=0, lt=90, unit="deg")
    max_pitch_deg: float = option(25.0, "Hard pitch limit: abort.", gt=0, lt=90, unit="deg")
    missed_deadline_streak: int = option(10, "Abort after this many consecutive missed releases.", ge=1)
    geofence: GeofenceSettings = option(GeofenceSettings(), "Box the blimp must stay in.")
    landing_ramp_s: float = option(1.0, "After the trajectory ends, commands ramp to zero over this long.", ge=0, unit="s")
    arm_hold_s: float = option(1.0, "After arming, hold the start pose this long before the trajectory starts.", ge=0, unit="s")
    auto_arm: bool = option(True, "Arm by itself once mocap, IMU and bridge are fresh (the dashboard's 'a' key otherwise).")
    arm_timeout_s: float = option(15.0, "Give up (exit non-zero) when arming preconditions are not met within this long.", gt=0, unit="s")


# --------------------------------------------------------------------------------------------- room, runtime assurance
@dataclass(frozen=True)
class RoomSettings:
    """The lab's volume: four walls, the floor and the ceiling, each a position barrier (docs/safety.md)."""

    min_ned: tuple[float, ...] = option(
        [-3.0, -3.0, -3.0], "Walls at the low x and y, and the ceiling (z min: NED z points down). The default "
        "encloses the paper's trajectories from sim.start_ned (x 0..2 m, y -0.75..0.75 m, z -1.5..-1 m) with at least "
        "0.6 m between the blimp's surface and every wall.", length=3, unit="m")
    max_ned: tuple[float, ...] = option([3.0, 3.0, 0.0], "Walls at the high x and y, and the floor (z = 0).", length=3, unit="m")
    blimp_radius_m: float = option(
        0.4, "Radius of the sphere about the CB that holds the whole blimp (envelope 0.51 m tall, gondola below it; "
        "Baird's RTA on this blimp used 0.38 m): a barrier keeps the CB this far from its wall.", gt=0, le=2, unit="m")
    barriers: bool = option(True, "Add the six room rows (relative degree 2) to fbl-cbf's QP.")
    gamma: tuple[float, ...] = option(
        [0.4, 0.4], "(gamma_1, gamma_2) of the walls' HOCBF h_ddot + (g1 + g2) h_dot + g1 g2 h >= 0: small, because "
        "the 5 deg pitch limit allows only ~0.1 m/s^2 of horizontal braking.", gt=0, length=2)
    gamma_vertical: tuple[float, ...] = option(
        [1.5, 1.5], "(gamma_1, gamma_2) of the floor and the ceiling: fz brakes without tilting the blimp (~0.5 m/s^2 "
        "up), so they may act late (the sawtooth x8 descends at 0.18 m/s to 0.6 m above the floor's barrier).",
        gt=0, length=2)
    slack_weight: float = option(
        1e5, "Weight of a room row's slack in the relaxed QP (the attitude rows' is controller.cbf.qp.slack_weight): "
        "when both cannot hold, the attitude limit gives way first.", gt=0)

    def validate(self) -> None:
        for i, (lo, hi) in enumerate(zip(self.min_ned, self.max_ned)):
            if hi - lo <= 2.0 * self.blimp_radius_m:
                raise ConfigError(f"max_ned[{i}]", f"expected a number > min_ned[{i}] + 2 blimp_radius_m "
                                                  f"({lo + 2.0 * self.blimp_radius_m:g}), got {hi:g}")


@dataclass(frozen=True)
class BackupSettings:
    """The backup controller of the runtime assurance: brake and hold (groundstation/control/backup.py)."""

    velocity_gain: float = option(
        0.04, "k_v: fx, fy = -k_v v (body frame): brakes at ~0.02 N from 0.5 m/s, a steady pitch of 4.6 deg.", gt=0,
        unit="N s/m")
    swing_damping: float = option(
        0.08, "k_q: fx -= k_q w_y, fy += k_q w_x: damps the 0.51 Hz roll/pitch swing (zeta 0.02 -> 0.47).", ge=0,
        unit="N s/rad")
    altitude_gain: float = option(0.1, "k_z: fz = -k_z (z - z_hold) - k_vz vz.", gt=0, unit="N/m")
    climb_damping: float = option(0.1, "k_vz.", gt=0, unit="N s/m")
    heading_gain: float = option(0.002, "k_psi: tau_z = -k_psi (psi - psi_hold) - k_r w_z.", gt=0, unit="N m/rad")
    yaw_damping: float = option(0.004, "k_r.", gt=0, unit="N m s/rad")


@dataclass(frozen=True)
class RtaSettings:
    """Runtime assurance (Simplex): a monitor hands over to the backup before a barrier can be crossed."""

    enabled: bool = option(True, "Run the monitor and the switch in sim and fly (`sim --rta on|off` overrides).")
    horizon_s: float = option(
        8.0, "How far the backup is rolled out: its slowest mode (braking) has a 3 s time constant, so 8 s leaves 7 % "
        "of the initial speed; the rest position (t -> inf, closed form) is checked as well.", gt=0, le=30, unit="s")
    sample_s: float = option(0.1, "Spacing of the rollout's checked points.", gt=0, le=1, unit="s")
    model_margin_m: float = option(
        0.08, "Distance the rollout keeps from a wall beyond the barrier: the linear rollout's error against the "
        "nonlinear model from the envelope's worst states (0.5 m/s, 5 deg of roll and pitch: tested below 0.06 m), "
        "plus what the estimate may be off.",
        ge=0, unit="m")
    attitude_tolerance_deg: float = option(
        0.5, "Roll and pitch along the rollout may exceed the CBF limits by this much.", ge=0, le=10, unit="deg")
    separation_tolerance_m: float = option(
        0.2, "A fleet: the rollout may come this much nearer a neighbour than fleet.min_separation_m (each neighbour "
        "taken to brake with the same backup from its own velocity): 0.6 m, above fleet.breach_m. Braking is weaker "
        "than the barrier's active avoidance: at 0.1 the monitor stopped a two-blimp swap the barrier held at 0.80 m, "
        "at 0.69 m, where both stayed on the backup (it does not steer apart).", ge=0, unit="m")
    actuator_lag_s: float = option(
        0.05, "How long the nominal command goes on acting after the backup's goes out: the fans' first-order lag "
        "(identify.fan_time_constant_s, 50 ms) and the command's latency. The rollout starts that far on; 0 (one "
        "tick only) let plain FBL overshoot the pitch limit by 1.1 deg in lab realism.", ge=0, le=0.5, unit="s")
    mocap_gap_s: float = option(
        0.05, "A mocap gap this long (no new sample) hands over to the backup, which flies on the estimator's coasting "
        "prediction; safety.mocap_stale_s still aborts.", gt=0, unit="s")
    command_gap_s: float = option(
        0.15, "A degraded link: while armed, no command known applied at the bridge (its timing echoes) for this long "
        "hands over to the backup, so the first command through after the gap is the backup's brake and hold, not "
        "a tracker chasing a reference that moved on. Above the ~0.12 s gaps a loaded machine gives on loopback "
        "(docs/link.md), as link_health.max_gap_ms; under bridge.command_timeout_s (past it the bridge zeroes the "
        "fans) and safety.bridge_lost_s (bridge lost still aborts: the backup's commands cross the same link).",
        gt=0, le=5, unit="s")
    abort_streak: int = option(
        50, "With the runtime assurance on, safety.missed_deadline_streak missed releases in a row hand over to the "
        "backup, and only this many abort (0.5 s at 100 Hz: a blind spot that long ends the flight).", ge=1)
    recover_s: float = option(
        1.0, "Hysteresis: back to the nominal controller once its command has been accepted for this long.", ge=0,
        unit="s")
    recover_margin_m: float = option(
        0.0, "... with a rollout room margin of at least model_margin_m + this. The backup does not back away from a "
        "wall, so a larger value can keep a blimp braked near a wall on the backup for good.", ge=0, unit="m")
    backup: BackupSettings = option(BackupSettings(), "The backup controller.")


# --------------------------------------------------------------------------------------------- estimator
@dataclass(frozen=True)
class EstimatorSettings:
    position_noise_m: float = option(0.0005, "Mocap position noise (1 sigma) assumed by the Kalman filter.", gt=0, unit="m")
    acceleration_noise: float = option(
        0.05, "White-acceleration process noise density of the position filter.", gt=0, unit="m/s^2/sqrt(Hz)"
    )
    outlier_gate_m: float = option(0.15, "A mocap position this far from the prediction is rejected as a bad sample.", gt=0, unit="m")
    max_consecutive_outliers: int = option(3, "After this many rejected samples in a row the filter re-initialises on mocap.", ge=1)
    gyro_bias_gain: float = option(0.2, "Gain of the gyro-bias estimate (0 disables bias estimation).", ge=0, unit="1/s")
    imu_timeout_s: float = option(
        0.1, "Without IMU data for this long, body rates come from differentiated mocap attitude.", gt=0, unit="s"
    )
    rate_filter_hz: float = option(3.0, "Cut-off of the low-pass on mocap-derived rates (fallback only).", gt=0, unit="Hz")


# --------------------------------------------------------------------------------------------- natnet
@dataclass(frozen=True)
class MocapFrameSettings:
    """How Motive's world (streamed Y-up or Z-up) and the rigid body map to NED/FRD (reference natnet.md section 13)."""

    long_arm_heading_deg: float = option(0.0, "Compass heading of the calibration square's long arm (+Z of Motive); 0 = North.", unit="deg")
    origin_ned: tuple[float, ...] = option([0.0, 0.0, 0.0], "NED position of Motive's origin in the lab frame.", length=3, unit="m")
    body_yaw_deg: float = option(0.0, "Yaw of the blimp's nose relative to the rigid body's local +Z at creation.", unit="deg")
    up_axis: Literal["y", "z"] = option(
        "y", "Motive's streaming setting Up Axis: y (Motive's native frame) or z (the stream turned +90 deg about X); "
        "`groundstation doctor` warns when the tracked body looks like the other one.")


@dataclass(frozen=True)
class NatNetSettings:
    server_address: str = option("127.0.0.1", "IP of the Motive PC (command port).")
    local_address: str = option("127.0.0.1", "Local interface address: multicast is joined on it, commands leave from it.")
    command_port: int = option(1510, "Motive command port.", ge=1, le=65535)
    data_port: int = option(1511, "Motive data port (multicast).", ge=1, le=65535)
    multicast_group: str = option("239.255.42.99", "Motive's multicast group.")
    transport: Literal["multicast", "unicast"] = option("multicast", "Motive's transmission type.")
    rigid_body: str = option("blimp", "Rigid body to fly: its Motive name, or its numeric id as a string.")
    version: str | None = option(None, "Force a bitstream version (\"4.1\"); null learns it from the server info.")
    keepalive_s: float = option(1.0, "Unicast keep-alive period.", gt=0, unit="s")
    echo_interval_s: float = option(0.25, "Clock-sync echo period once converged.", gt=0, unit="s")
    clock_window_s: float = option(
        30.0, "Echo exchanges older than this are dropped from the clock fit (min-RTT filter and skew).", gt=1, unit="s"
    )
    connect_retry_s: float = option(
        1.0, "Resend NAT_CONNECT / model-definition requests this often until the server answers.", gt=0, unit="s"
    )
    receive_buffer_bytes: int = option(
        1 << 20, "SO_RCVBUF asked for on the client's sockets (the kernel caps it at net.core.rmem_max).", ge=65536
    )
    frame: MocapFrameSettings = option(MocapFrameSettings(), "Motive frame to NED.")


# --------------------------------------------------------------------------------------------- realism / emulator / sim
@dataclass(frozen=True)
class MismatchSettings:
    """Plant parameters as multiples of the controller's model (lab realism): what identification got wrong."""

    m_rb: float = option(1.0, "Plant m_RB / model m_RB.", gt=0)
    inertia: float = option(1.1, "Plant inertia / model inertia.", gt=0)
    added_mass: float = option(1.15, "Plant added mass / model added mass.", gt=0)
    r_z_gb: float = option(1.1, "Plant CB-to-CG distance / model.", gt=0)
    damping_linear: float = option(1.2, "Plant linear damping / model.", gt=0)
    damping_angular: float = option(1.3, "Plant angular damping / model.", gt=0)


@dataclass(frozen=True)
class RealismSettings:
    """What the real blimp has and the model lacks (used by `sim --realism lab` and by the emulator)."""

    mocap_rate_hz: float = option(120.0, "Motive frame rate.", gt=0, le=360, unit="Hz")
    mocap_latency_s: float = option(0.0055, "Mid-exposure to frame arrival (Motive's system latency plus the network).", ge=0, unit="s")
    mocap_latency_jitter_s: float = option(0.0003, "Jitter of that latency (1 sigma).", ge=0, unit="s")
    position_noise_m: float = option(0.0003, "Mocap position noise (1 sigma).", ge=0, unit="m")
    attitude_noise_deg: float = option(0.05, "Mocap attitude noise (1 sigma, each axis).", ge=0, unit="deg")
    gyro_noise_dps: float = option(0.1, "BNO055 gyro noise (1 sigma).", ge=0, unit="deg/s")
    gyro_bias_dps: tuple[float, ...] = option([0.3, -0.2, 0.1], "BNO055 gyro bias (sensor axes).", length=3, unit="deg/s")
    imu_rate_hz: float = option(100.0, "BNO055 output rate.", gt=0, unit="Hz")
    imu_latency_s: float = option(0.003, "Sensor read to ground-station arrival of an IMU sample (lock-step sim).", ge=0, unit="s")
    fan_time_constant_s: float = option(0.05, "First-order lag of the fans' thrust.", ge=0, unit="s")
    net_weight_n: float = option(0.014, "Weight minus buoyancy of the plant (+ down): the logs show ~0.014 N.", unit="N")
    mismatch: MismatchSettings = option(MismatchSettings(), "Plant vs model parameter mismatch.")
    command_latency_s: float = option(0.002, "Command computed to motor packet written (lock-step sim).", ge=0, unit="s")


STATION_FAULTS = ("controller_fail", "controller_garbage")
"""Fault kinds that act in the station (its pilots' controllers), not in the emulator."""


@dataclass(frozen=True)
class FaultSettings:
    kind: Literal["tracking_lost", "drop_frames", "freeze", "imu_silent", "garbage", "controller_fail",
                  "controller_garbage"] = option(
        "tracking_lost", "tracking_lost: tracking_valid = 0; drop_frames: frames not sent; freeze: the same frame re-sent; "
        "imu_silent: the BNO055 stops answering; garbage: random datagrams to the client's data port; "
        "controller_fail / controller_garbage: the station's controller raises / returns a non-finite command (an "
        "emulated flight's pilots only: tests of the runtime assurance)."
    )
    start_s: float = option(
        0.0, "Start, in seconds after the trajectory's start (`fly --emulator`: the station tells the emulator, and "
             "nothing fires before it); after the emulator's own start for `groundstation emulate lab` alone.", ge=0,
        unit="s")
    duration_s: float = option(1.0, "How long it lasts.", gt=0, unit="s")
    blimp: str | None = option(
        None, "The blimp it hits (its id) when the emulator flies several; null: every blimp. Only tracking_lost, "
        "imu_silent and the controller faults can hit one blimp (the frames are shared by all).")

    def validate(self) -> None:
        if self.blimp is not None and self.kind not in ("tracking_lost", "imu_silent", *STATION_FAULTS):
            raise ConfigError("blimp", f"expected null for a {self.kind} fault (every blimp shares the frames), "
                                       f'got "{self.blimp}"')


@dataclass(frozen=True)
class MotiveEmulatorSettings:
    natnet_version: Literal["3.0", "3.1", "4.0", "4.1", "4.2"] = option("4.1", "Bitstream version the emulator streams.")
    transport: Literal["multicast", "unicast"] = option("multicast", "Transmission type (multicast uses IP_MULTICAST_IF = 127.0.0.1).")
    command_port: int = option(1510, "Command port the emulator answers on (at `address`).", ge=0, le=65535)
    address: str = option(
        "127.0.0.1", "Where the emulated Motive's command socket binds and its frames leave from: 127.0.0.1 keeps it on "
        "this machine; 0.0.0.0 serves every address of its network namespace (tests/support/shards_lab.py: stations in "
        "namespaces of their own read it there, unicast).")
    data_port: int = option(1511, "Data port frames are sent to.", ge=1, le=65535)
    multicast_group: str = option("239.255.42.99", "Multicast group.")
    rigid_body_id: int = option(1, "Streamed rigid-body id.", ge=0)
    rigid_body_name: str = option("blimp", "Streamed rigid-body name (model definitions).")
    hpc_frequency: int = option(10_000_000, "High-resolution clock frequency reported in the server info.", gt=0, unit="Hz")
    software_latency_s: float = option(
        0.0009, "Camera data received to transmit (Motive's software latency; 0.5-1.1 ms in the real capture).", ge=0, unit="s"
    )
    unicast_timeout_s: float = option(
        5.0, "A unicast client that sent nothing (no keep-alive) for this long gets no more frames.", gt=0, unit="s"
    )
    up_axis: Literal["y", "z"] | None = option(
        None, "Up axis the emulator streams; null: the same as natnet.frame.up_axis (set it to the other one to emulate a "
        "lab whose Motive streams differently from what the ground station expects).")


@dataclass(frozen=True)
class EmulatorLinkSettings:
    """The emulated Wi-Fi between the station and the emulated bridges (docs/link.md)."""

    impairment: str | None = option(
        None, "null: loopback, as before. Else the bridges run in their own network namespace behind a veth pair with "
        "this impairment: a profile (wifi-good, wifi-busy, wifi-bad, blackout-200ms, blackout-1s) or terms such as "
        "loss=5%,delay=20ms,jitter=10ms,burst=50ms/2s,blackout=200ms@5s (needs root or CAP_NET_ADMIN and nft).")
    seed: int = option(0, "Seed of the random bursts' schedule (the kernel's random loss has its own).", ge=0)
    transport: Literal["tls", "quic"] = option(
        "quic", "The emulated flight's links on a secured link: quic (TLS 1.3 over UDP; measured best under loss, "
        "docs/timing.md) or tls (TLS over TCP, the fallback where UDP is blocked); mutual TLS and the ACL either way.")

    def validate(self) -> None:
        from groundstation.impairment.spec import ImpairmentError, parse_impairment

        if self.impairment is not None:
            try:
                parse_impairment(self.impairment)
            except ImpairmentError as exc:
                raise ConfigError("impairment", f"{exc} (got \"{self.impairment}\")") from None


@dataclass(frozen=True)
class EmulatorSettings:
    physics_rate_hz: float = option(1000.0, "Plant integration rate (RK4).", ge=200, unit="Hz")
    start_ned: tuple[float, ...] = option([0.0, 0.0, -1.0], "Start position of the blimp (NED).", length=3, unit="m")
    start_yaw_deg: float = option(0.0, "Start yaw.", unit="deg")
    held_until_armed: bool = option(
        True, "Each emulated blimp is held at its start, at rest (as a hand or a cradle holds a real one), until its "
        "fans are first commanded: its station has armed it. false: free from the emulator's start (a blimp heavier "
        "than air sinks while the station gets ready: 0.6 m in the 4 s a 16-blimp fleet once took; docs/fleet.md).")
    realism: Realism = option("lab", "lab: noise, latency, fan lag, net weight, mismatch; ideal: the model itself.")
    seed: int = option(1, "Random seed of the emulator's noise.", ge=0)
    motive: MotiveEmulatorSettings = option(MotiveEmulatorSettings(), "The emulated Motive server.")
    faults: tuple[FaultSettings, ...] = option(
        [], "Scripted faults (tests and demonstrations), each {kind, start_s, duration_s, blimp}: blimp (an id) for a "
        "fault that hits one blimp of a fleet.")
    truth_rate_hz: float = option(100.0, "Rate of the true-state stream blimp/<id>/emulator/truth (for estimator error).", gt=0, unit="Hz")
    realtime: RealtimeMode = option(
        "auto", "The emulator plays hardware (Motive's PC, the motor board): SCHED_FIFO when allowed (auto), required, or off."
    )
    realtime_priority: int = option(
        40, "SCHED_FIFO priority of the emulator: below the station's (50) and the bridges'. In a lab the hardware never "
        "takes the station's CPU; above it here, the station's loop waited 44-55 ms a second for a CPU with 16 blimps "
        "and missed 5.9-8.2 % of its deadlines, against 0.3-10 ms and 0.4-2.9 % below it (docs/results.md 9f).",
        ge=1, le=99)
    cpu_affinity: tuple[int, ...] | None = option(None, "Pin the emulator to these CPUs (null: all).", ge=0)
    link: EmulatorLinkSettings = option(EmulatorLinkSettings(), "The emulated Wi-Fi to the bridges (docs/link.md).")
    bridges: BridgesMode = option(
        "auto", "How the emulated bridges run: process (one firmware-bridge process per blimp, as on N Pis), hub (one "
        "process holding every blimp's bridge, each with its own Zenoh session, keys and nonce: for big fleets, where N "
        f"interpreters cost the machine more than the station), or auto (process up to {HUB_ABOVE_BLIMPS} blimps, hub "
        "above).")

    def bridges_in_hub(self, blimps: int) -> bool:
        """Whether a flight of `blimps` emulated blimps runs its bridges in one hub process."""
        return self.bridges == "hub" or (self.bridges == "auto" and blimps > HUB_ABOVE_BLIMPS)


@dataclass(frozen=True)
class SimSettings:
    physics_step_s: float = option(0.001, "RK4 step of the lock-step simulator (at most 5 ms).", gt=0, le=0.005, unit="s")
    realism: Realism = option("ideal", "ideal: the controller's own model, true state; lab: see the realism section.")
    seed: int = option(0, "Random seed of the lab-realism noise.", ge=0)
    start_ned: tuple[float, ...] = option([0.0, 0.0, -1.0], "Start position.", length=3, unit="m")


@dataclass(frozen=True)
class IdentifySettings:
    """System identification from flight logs (`groundstation identify`, docs/identification.md)."""

    segment_s: float = option(2.0, "Length of each simulated segment (multiple shooting).", ge=0.2, le=30, unit="s")
    holdout_every: int = option(
        4, "Every n-th segment of the fitted logs is held out to judge the fit (not fitted); --validate logs are all "
        "held out.", ge=2, le=100)
    start_smoothing_s: float = option(
        0.1, "Each segment starts from a quadratic fit of the logged position and attitude over this much either side "
        "of its first tick (velocities and rates from its slope); 0: from the logged state as it is.", ge=0, le=2, unit="s")
    derivative_half_window_s: float = option(
        0.05, "The logs' body velocities and rates are rebuilt from their pose by a quadratic Savitzky-Golay "
        "differentiator over this much either side of each tick (at least one tick: central differences), not taken "
        "from the estimator, whose velocity and rates lag the pose; 0: ours as logged, the paper's by central "
        "differences.", ge=0, le=1, unit="s")
    fit_tilt: bool = option(
        True, "Fit a constant roll and pitch offset per fitted log (the real blimp hangs a few degrees tilted, "
        "differently by day; the model has no term for it), taken out of its attitudes; a --validate log's is its "
        "median roll and pitch. false: the attitudes are used as logged.")
    max_step_s: float = option(0.01, "Largest RK4 step of the segment simulations (substeps per tick).", gt=0, le=0.05, unit="s")
    fan_time_constant_s: float = option(0.05, "First-order lag of the fans' thrust (the actuator model).", ge=0, le=1, unit="s")
    command_latency_s: float = option(0.003, "Tick start to the command reaching the fans.", ge=0, le=0.1, unit="s")
    scale_position_m: float = option(0.01, "Position misfit that counts as one unit.", gt=0, unit="m")
    scale_attitude_deg: float = option(0.5, "Roll, pitch and yaw misfit that counts as one unit.", gt=0, unit="deg")
    scale_velocity_mps: float = option(0.02, "Body-velocity misfit that counts as one unit.", gt=0, unit="m/s")
    scale_rate_dps: float = option(2.0, "Body-rate misfit that counts as one unit.", gt=0, unit="deg/s")
    max_evaluations: int = option(40, "Most model evaluations (Jacobians included) the least-squares solver may use.",
                                  ge=2, le=1000)
    max_relative_stderr: float = option(0.2, "Warn when a parameter's standard error exceeds this fraction of it.", gt=0)
    max_correlation: float = option(0.95, "Warn when two parameters' estimates correlate more strongly than this.",
                                    gt=0, le=1)
    min_sensitivity: float = option(
        1e-3, "A parameter whose misfit sensitivity is below this fraction of the largest one is not excited by the "
        "logs: kept at its nominal value, with a warning.", ge=0, lt=1)


# --------------------------------------------------------------------------------------------- telemetry, log, dashboard
@dataclass(frozen=True)
class TelemetrySettings:
    rate_hz: float = option(20.0, "Rate of blimp/<id>/telemetry.", ge=1, le=50, unit="Hz")
    fleet_max_hz: float = option(
        200.0, "A fleet's telemetry messages a second at most, all blimps together: above fleet_max_hz / rate_hz "
        "blimps each is sent at fleet_max_hz / blimps (16 blimps: 12.5 Hz). A message costs ~0.5 ms of the "
        "station's CPU (docs/timing.md).", ge=1, le=2000, unit="Hz"
    )


@dataclass(frozen=True)
class LogSettings:
    directory: str = option("flights", "Where flight logs go (created if missing).")
    flush_interval_s: float = option(0.1, "The log writer flushes at least this often.", gt=0, le=0.2, unit="s")
    compression: Literal["zstd", "lz4", "none"] = option("zstd", "Compression of the MCAP chunks (one chunk per flush).")
    max_backlog_mib: float = option(
        64.0, "Records the pipe to the writer cannot take yet are held in memory up to this much; beyond it they are dropped "
        "and counted.", gt=0, unit="MiB"
    )
    writer: Literal["shared", "per-log"] = option(
        "shared", "Who writes a fleet's logs: shared (one writer process for every log of the flight, each log still its "
        "own file and pipe: a fleet pays one process, and one writer's death stops every log at its last flush) or "
        "per-log (one writer process per log, as on separate stations). A single blimp's log has its writer to itself "
        "either way (docs/flightlog.md).")

    def shares_writer(self, logs: int) -> bool:
        """Whether a flight of `logs` logs has them written by one shared writer process."""
        return self.writer == "shared" and logs >= 2


@dataclass(frozen=True)
class DashboardSettings:
    refresh_hz: float = option(4.0, "Dashboard redraw rate (its own process).", gt=0, le=30, unit="Hz")
    stale_after_s: float = option(1.0, "The dashboard marks telemetry stale when none arrived for this long.", gt=0, le=60, unit="s")
    operator: str | None = option(
        None,
        "Open the dashboard as operator-<NAME> (that person's certificate, a name of link.operators): it may also arm, "
        "disarm, land and reset. null: a viewer with the dashboard certificate (telemetry and e-stop only).",
    )

    def validate(self) -> None:
        if self.operator is not None and (problem := operator_name_problem(self.operator)) is not None:
            raise ConfigError("operator", problem)


# --------------------------------------------------------------------------------------------- fleet
@dataclass(frozen=True)
class FleetBlimpSettings:
    """One blimp of a fleet."""

    id: str = option("01", "Blimp id: the <id> in its Zenoh keys (blimp/<id>/cmd, ...).", min_length=1)
    rigid_body: str = option("", "Its Motive rigid body: name, or numeric id as a string (empty: blimp-<id>).")
    connect: tuple[str, ...] = option([], "Zenoh endpoints of its bridge (a real lab; empty: link.groundstation.connect).")
    slot: tuple[float, ...] | None = option(
        None, "Its place in the formation: NED offset from the fleet's centre (null: from fleet.formation).", length=3, unit="m")
    shard: str = option(
        "", "The fleet shard (station) that flies it (fleet.shard); empty: every station that reads this manifest "
        "flies it unless fleet.shard is set, in which case no station does.")

    def validate(self) -> None:
        if any(c in self.id for c in "/*$?#@ "):
            raise ConfigError("id", f'expected a key-safe id (no / * $ ? # @ or spaces), got "{self.id}"')


@dataclass(frozen=True)
class FleetSharingSettings:
    """Several stations flying one fleet (fleet.shard): how each tells the others where its blimps are, and how old a
    neighbour's state may be (docs/fleet.md, "Several stations, one fleet": the margin's derivation)."""

    rate_hz: float = option(
        50.0, "How often a station publishes each of its blimps' estimated states (blimp/<id>/fleet/state), after the "
        "tick (never inside it); at most the tick rate.", gt=0, le=1000, unit="Hz")
    v_max_mps: float = option(
        0.6, "Fastest any blimp of the fleet moves (trajectory speed plus tracking error): bounds how far a neighbour "
        "can have gone since its state.", gt=0, le=10, unit="m/s")
    a_max_mps2: float = option(
        0.5, "Largest acceleration of any blimp of the fleet: bounds how far a neighbour's speed can have changed.",
        gt=0, le=20, unit="m/s^2")
    stale_s: float = option(
        0.3, "A neighbour's state older than this (Motive's clock) counts as lost: held at its last known position "
        "with the margin of stale_s plus bridge.command_timeout_s, plus drift_m.", gt=0, le=10, unit="s")
    drift_m: float = option(
        0.3, "How far a lost neighbour may still drift once its bridge has stopped its fans (a floating blimp "
        "coasting to rest against the air's drag).", ge=0, le=5, unit="m")
    lost_share: float = option(
        1.0, "Share of the separation constraint a blimp's QP takes for a lost neighbour (its station is gone: it "
        "does not avoid back).", gt=0, le=1)


@dataclass(frozen=True)
class FleetSettings:
    """Several blimps flown together (`fly --blimps N` against the emulator, `fly --fleet FILE` in a lab)."""

    blimps: tuple[FleetBlimpSettings, ...] = option(
        [], "The fleet's blimps; empty: the one blimp of the `blimp` section (rigid body natnet.rigid_body).")
    formation: Literal["line", "grid", "circle"] = option(
        "grid", "Where blimps without a slot go: a line along y, a square grid, or a circle (spacing_m apart).")
    spacing_m: float = option(1.5, "Distance between neighbours in the formation.", gt=0, unit="m")
    min_separation_m: float = option(
        0.8, "d of the pairwise separation barrier |p_i - p_j|^2 - d^2 >= 0 (two 0.51 m envelopes plus margin).",
        gt=0, unit="m")
    separation: bool = option(True, "Add the separation barrier to each blimp's QP (fbl-cbf).")
    separation_gamma: tuple[float, ...] = option(
        [1.0, 1.0], "(gamma_1, gamma_2) of the separation HOCBF (relative degree 2 in the linearized outputs).",
        gt=0, length=2)
    separation_share: float = option(
        0.5, "Share of each pairwise separation constraint a blimp's QP takes, the neighbour's acceleration taken as "
        "zero: 0.5 when every neighbour runs the barrier too (each brakes half); 1 when neighbours do not react "
        "(other controllers, other stations without it): this blimp then avoids alone.", gt=0, le=1)
    separation_slack_weight: float = option(
        1e5, "Weight of a separation row's slack in the relaxed QP (the attitude rows' is controller.cbf.qp."
        "slack_weight, 1e3): when both cannot hold, the separation takes 1e3/1e5 = 1 % of the violation and the "
        "attitude limits the rest (1e7 left OSQP at its iteration cap near infeasibility).", gt=0)
    max_neighbours: int = option(
        7, "Separation rows reserved in each QP (the QP's sparsity is fixed at setup): with more neighbours the "
        "nearest this many get a row.", ge=1, le=64)
    swerve_gain: float = option(
        1.0, "Deadlock breaking while a pair approaches: a sideways acceleration of this gain x the closing speed, to "
        "the right of the direction towards the neighbour, added to the nominal command (every blimp turns the same "
        "way, so head-on and symmetric crossings roll around each other instead of stopping at the barrier); 0: off.",
        ge=0, unit="1/s")
    swerve_push: float = option(
        0.05, "Deadlock breaking once the barrier holds a pair (nearer than 1.25 d) and the nominal command presses it "
        "together: a sideways acceleration of this much, to the same side; 0: off.", ge=0, unit="m/s^2")
    swerve_radius_m: float = option(
        2.5, "Neighbours nearer than this swerve (fading linearly to 0 from min_separation_m out to here).", gt=0,
        unit="m")
    error_limit_m: float = option(
        0.2, "With neighbours, fbl-cbf pulls towards its reference with the position error saturated at this norm: a "
        "blimp held back by the barrier then presses against it with at most k1 x this, and catches up without the "
        "large overshoot of the FBL's lightly damped error dynamics once it is free (the true error is still "
        "reported).", gt=0, unit="m")
    breach_m: float = option(
        0.55, "Last line: two blimps closer than this are both aborted by their supervisors (logged).", gt=0, unit="m")
    on_abort: Literal["blimp", "fleet"] = option(
        "blimp", "One blimp's abort lands only that blimp (blimp) or every blimp of this station (fleet).")
    batch_from: int = option(
        2, "A fleet of at least this many fbl-cbf blimps ticks as one batch: every blimp's nominal command and "
        "barrier rows in one numpy pass, the QPs back to back, then every command published as a burst "
        "(docs/timing.md: where it pays); smaller fleets, and 0, compute and publish each blimp's command in turn.",
        ge=0, le=1000)
    shard: str = option(
        "", "This station flies the blimps of fleet.blimps whose shard is this one; the others are neighbours whose "
        "states it reads (fleet.sharing) and publishes its own for. Empty: it flies every blimp, alone.")
    sharing: FleetSharingSettings = option(FleetSharingSettings(), "Several stations, one fleet (fleet.shard).")

    def validate(self) -> None:
        self._validate_unique()
        if self.shard:
            shards = sorted({b.shard for b in self.blimps if b.shard})
            if self.shard not in shards:
                raise ConfigError("shard", f'expected one of the shards of fleet.blimps ({", ".join(shards) or "none set"}), '
                                           f'got "{self.shard}"')
        self._validate_distances()

    def _validate_unique(self) -> None:
        for name in ("id", "rigid_body"):
            seen: dict[str, int] = {}
            for i, b in enumerate(self.blimps):
                value = getattr(b, name) or (f"blimp-{b.id}" if name == "rigid_body" else "")
                if value in seen:
                    raise ConfigError(f"blimps[{i}].{name}", f'expected a unique {name}, got "{value}" again '
                                                            f"(blimps[{seen[value]}] has it)")
                seen[value] = i

    def _validate_distances(self) -> None:
        if self.swerve_radius_m <= self.min_separation_m:
            raise ConfigError("swerve_radius_m", f"expected a number > min_separation_m ({self.min_separation_m:g}), "
                                                 f"got {self.swerve_radius_m:g}")
        if self.breach_m >= self.min_separation_m:
            raise ConfigError("breach_m", f"expected a number < min_separation_m ({self.min_separation_m:g}), "
                                          f"got {self.breach_m:g}")


@dataclass(frozen=True)
class LinkHealthSettings:
    """When the station warns about its link to a bridge (Crazyswarm2's thresholds: unicast latency 10 ms, ack and
    receive rates 0.9, mocap 80-120 Hz; docs/link.md)."""

    window_s: float = option(2.0, "The window the live figures are taken over.", gt=0, le=60, unit="s")
    grace_s: float = option(
        0.25, "A command the bridge has not applied this long after it was sent counts as not delivered (the bridge "
        "refuses it after bridge.max_command_delay_s).", gt=0, le=5, unit="s")
    max_delay_ms: float = option(10.0, "Warn when the commands' one-way delay p99 exceeds this.", gt=0, unit="ms")
    min_delivery_ratio: float = option(0.9, "Warn when fewer armed commands than this share were applied.", ge=0, le=1)
    max_gap_ms: float = option(
        150.0, "Warn when two commands applied at the bridge were this far apart (its timeout is 250 ms).", gt=0, unit="ms")
    min_receive_ratio: float = option(0.9, "Warn when IMU samples or bridge status arrive at less than this share of "
                                      "the bridge's rates.", ge=0, le=1)
    mocap_min_hz: float = option(80.0, "Warn when the mocap rate falls below this.", ge=0, unit="Hz")
    mocap_max_hz: float = option(
        130.0, "Warn above this (Crazyswarm2 says 120 for a 100 Hz camera; the 120 Hz camera here counts 119-121 a "
        "second).", gt=0, unit="Hz")
    period_s: float = option(1.0, "How often the figures are logged (`link_health` records).", gt=0, le=60, unit="s")


# --------------------------------------------------------------------------------------------- the whole file
@dataclass(frozen=True)
class SystemConfig:
    """Everything one file can hold; see docs/configuration.md."""

    blimp: BlimpSettings = option(BlimpSettings(), "Which blimp this is.")
    vehicle: VehicleSettings = option(VehicleSettings(), "Physical parameters of the blimp (the model).")
    actuators: ActuatorSettings = option(ActuatorSettings(), "The gondola's fans and the motor-board packet.")
    controller: ControllerSettings = option(ControllerSettings(), "FBL + HOCBF and the baselines.")
    trajectories: TrajectorySettings = option(TrajectorySettings(), "The paper's trajectories.")
    loop: LoopSettings = option(LoopSettings(), "Fixed-rate control loop.")
    safety: SafetySettings = option(SafetySettings(), "Safety supervisor thresholds.")
    estimator: EstimatorSettings = option(EstimatorSettings(), "Mocap + IMU state estimator.")
    natnet: NatNetSettings = option(NatNetSettings(), "OptiTrack Motive connection.")
    link: LinkSettings = option(LinkSettings(), "Zenoh link.")
    link_health: LinkHealthSettings = option(LinkHealthSettings(), "When the station warns about its link to a bridge.")
    bridge: BridgeSettings = option(BridgeSettings(), "Bridge on the Pi.")
    realism: RealismSettings = option(RealismSettings(), "Unmodelled effects of the real lab (lab realism).")
    emulator: EmulatorSettings = option(EmulatorSettings(), "The lab emulator.")
    sim: SimSettings = option(SimSettings(), "Lock-step simulator.")
    identify: IdentifySettings = option(IdentifySettings(), "System identification from flight logs.")
    telemetry: TelemetrySettings = option(TelemetrySettings(), "Telemetry for dashboards.")
    log: LogSettings = option(LogSettings(), "Flight log.")
    dashboard: DashboardSettings = option(DashboardSettings(), "Live dashboard.")
    fleet: FleetSettings = option(FleetSettings(), "Several blimps flown together.")
    room: RoomSettings = option(RoomSettings(), "The lab's walls, floor and ceiling as barriers.")
    rta: RtaSettings = option(RtaSettings(), "Runtime assurance: monitor, switch and backup controller.")


def load_config(paths: Iterable[str | Path] = (), overrides: Mapping[str, Any] | None = None) -> SystemConfig:
    """Load and validate config files (merged in order); no files gives the embedded GT-MAB defaults."""
    return build(SystemConfig, read_config_files(paths, overrides))


def describe_options() -> str:
    """Every option as a Markdown table: key, default, unit, description (the source of docs/configuration.md)."""
    import dataclasses

    lines = [
        "# Configuration options",
        "",
        "Generated by `groundstation config docs` from `groundstation/config.py`, `firmware_bridge/shared/settings.py` and",
        "`firmware_bridge/config.py`; a test keeps this file equal to that output. Values are SI unless the unit says",
        "otherwise.",
        "",
        "Files and `--set` are read as YAML with one change: only true/false are booleans, so a choice takes the word",
        "written (`realtime: off`, `--set bridge.realtime=off`: the word \"off\"); a boolean option also takes",
        "yes/no/on/off. A choice of numbers-as-words takes the number (`natnet_version: 4.1`); a name YAML would read",
        "as a number (`id: 01`) needs quotes.",
        "",
        "| key | default | unit | description |",
        "|---|---|---|---|",
    ]
    defaults = SystemConfig()
    for path, field, tp in iter_options(SystemConfig):
        if dataclasses.is_dataclass(tp):
            lines.append(f"| **{path}** | | | {field.metadata.get('doc', '')} |")
            continue
        value: Any = defaults
        for part in path.split("."):
            value = getattr(value, part)
        shown = to_plain(value)
        if shown is None:
            text = "null"
        elif isinstance(shown, bool):
            text = "true" if shown else "false"
        else:
            text = str(shown)
        lines.append(f"| `{path}` | `{text}` | {field.metadata.get('unit', '')} | {field.metadata.get('doc', '')} |")
    return "\n".join(lines) + "\n"

