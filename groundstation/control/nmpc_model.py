"""The blimp model in CasADi, for the NMPC controllers: `BlimpModel`'s equations on `BlimpModel`'s numbers.

One source of truth: every number comes from a `BlimpModel` instance (its mass matrix M and M^-1, which already
hold the rigid body moved from the CG to the CB and the added mass, the damping D, the input map L, the CG offset
r_g, the restoring weight f_z,g and the optional net weight). What is re-expressed here is only the structure of
the paper's equations (3), (4) and (1), written with CasADi's symbols instead of floats:
    nu_dot  = M^-1 (L u - C(M, nu) nu - D nu - G(Theta)),   C(M, nu) nu = [w x a1 ; v x a1 + w x a2],  a = M nu
    G       = -[f_net down_b ; r_g x (f_z,g down_b)],        down_b = R_b^n(Theta)^T e_z
    p_dot   = R_b^n(Theta) v,   Theta_dot = T(phi, theta) w
`tests/unit/test_nmpc.py` holds `derivative_function(model)` equal to `BlimpModel.derivative` (and the RK4 step to
`BlimpModel.rk4_step`) to 1e-9 on random states and inputs, so an edit to one that is not made in the other fails.

Discretisation: classical RK4 with `substeps` steps per horizon interval and the input held (zero-order hold), as
the simulator integrates the plant. The paper's NMPC used explicit Euler at 50 ms, which adds energy to the 0.51 Hz
roll/pitch swing (about +20 % amplitude per second): a predictor that is unstable where the blimp is not.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from groundstation.model import INPUT_SIZE, STATE_SIZE, BlimpModel

# Rows of the state the paper's NMPC cost acts on, in its order: vx, vy, vz, wz, x, y, z, psi (the velocities are
# taken in the world frame here: see tracking_residual).
COST_LABELS = ("vx", "vy", "vz", "wz", "x", "y", "z", "psi")
RESIDUAL_SIZE = len(COST_LABELS)


def _sparse(matrix: np.ndarray) -> ca.DM:
    """A numeric matrix as a CasADi DM with its exact zeros structural (so products with symbols stay small)."""
    return ca.sparsify(ca.DM(np.asarray(matrix, dtype=float)))


def rotation_sx(phi, theta, psi):
    """R_b^n = Rz(psi) Ry(theta) Rx(phi), as a CasADi 3x3."""
    cf, sf = ca.cos(phi), ca.sin(phi)
    ct, st = ca.cos(theta), ca.sin(theta)
    cp, sp = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(
        ca.horzcat(cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st),
        ca.horzcat(sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf),
        ca.horzcat(-st, ct * sf, ct * cf),
    )


def derivative_expression(model: BlimpModel, x, u):
    """x_dot = f(x, u) of `model` as a CasADi expression (x: 12, u: 4)."""
    p = model.params
    v, w = x[0:3], x[3:6]
    phi, theta, psi = x[9], x[10], x[11]
    nu = x[0:6]
    a = ca.mtimes(_sparse(model.M), nu)
    a1, a2 = a[0:3], a[3:6]
    coriolis = ca.vertcat(ca.cross(w, a1), ca.cross(v, a1) + ca.cross(w, a2))
    cf, sf = ca.cos(phi), ca.sin(phi)
    ct, st = ca.cos(theta), ca.sin(theta)
    down_b = ca.vertcat(-st, ct * sf, ct * cf)
    r_g = ca.DM(model.r_g.tolist())
    gravity = -ca.vertcat(p.net_weight_n * down_b, ca.cross(r_g, p.f_zg * down_b))
    damping = ca.DM(np.diag(model.D).tolist()) * nu
    tau = ca.mtimes(_sparse(model.L), u)
    nu_dot = ca.mtimes(_sparse(model.M_inv), tau - coriolis - damping - gravity)
    p_dot = ca.mtimes(rotation_sx(phi, theta, psi), v)
    tt = st / ct
    euler_dot = ca.vertcat(w[0] + sf * tt * w[1] + cf * tt * w[2], cf * w[1] - sf * w[2], (sf * w[1] + cf * w[2]) / ct)
    return ca.vertcat(nu_dot, p_dot, euler_dot)


def derivative_function(model: BlimpModel) -> ca.Function:
    """f(x, u) -> x_dot as a CasADi Function (SX)."""
    x = ca.SX.sym("x", STATE_SIZE)
    u = ca.SX.sym("u", INPUT_SIZE)
    return ca.Function("blimp_f", [x, u], [derivative_expression(model, x, u)], ["x", "u"], ["x_dot"])


def rk4_function(model: BlimpModel, dt: float, substeps: int = 1) -> ca.Function:
    """F(x, u) -> x after `dt` seconds: `substeps` classical RK4 steps with u held (SX, expanded)."""
    if substeps < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    f = derivative_function(model)
    x = ca.SX.sym("x", STATE_SIZE)
    u = ca.SX.sym("u", INPUT_SIZE)
    h = dt / substeps
    xk = x
    for _ in range(substeps):
        k1 = f(xk, u)
        k2 = f(xk + 0.5 * h * k1, u)
        k3 = f(xk + 0.5 * h * k2, u)
        k4 = f(xk + h * k3, u)
        xk = xk + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return ca.Function("blimp_rk4", [x, u], [xk], ["x", "u"], ["x_next"])


def tracking_residual(x, ref):
    """The paper's tracked quantities minus their reference: (v_world - v_ref, wz - psi_dot_ref, p - p_ref, psi - psi_ref).

    `ref` = (vx, vy, vz, psi_dot, x, y, z, psi) of the reference, velocities in NED. The paper's code compared the
    body-frame velocity with the world-frame reference velocity; here the body velocity is rotated into NED first
    (p_dot = R v), so the velocity term means what it says at any heading.
    """
    v_world = ca.mtimes(rotation_sx(x[9], x[10], x[11]), x[0:3])
    return ca.vertcat(v_world - ref[0:3], x[5] - ref[3], x[6:9] - ref[4:7], x[11] - ref[7])
