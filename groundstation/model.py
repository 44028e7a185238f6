"""The GT-MAB's 6-DOF model (paper section II): one source of truth for the controller, the simulator and the emulator.

State x = (v, w, p, Theta) in R^12, as in the paper:
    v = (vx, vy, vz)        body-frame linear velocity of the CB (m/s)         x[0:3]
    w = (wx, wy, wz)        body-frame angular velocity (rad/s)                x[3:6]
    p = (x, y, z)           NED position of the CB (m)                         x[6:9]
    Theta = (phi, theta, psi)  ZYX Euler angles (rad)                          x[9:12]
Input u = (fx, fy, fz, tau_z) applied at the gondola (fz < 0 pushes up).

Dynamics (3): tau = M nu_dot + C(nu) nu + D nu + G(x), tau = L u, and the kinematics (1): eta_dot = J(x) nu.
The control-affine form (4)-(7): nu_dot = K u + N(x) nu + F(x).

Two notes where this code departs from the printed paper (see docs/model.md):
- J_dot: the printed J_dot has R_b^n in its upper-left block; d/dt(R v) = R v_dot + R S(w) v, so the block is
  R_dot = R S(w). Tests check sigma_ddot = A + B u against finite differences of the dynamics.
- L: the matrix printed as (2) lost its row order; the cross product (0, 0, r_tg) x (fx, fy, 0) gives
  torque_x = -r_tg fy, torque_y = +r_tg fx, which is what is used here (gt-mab.md section 1).
The optional net weight (weight minus buoyancy, + down; the real blimp was ~0.014 N heavy) is a force only: the
restoring torque comes from the full weight at the CG, as in the paper.

`derivative()` evaluates the same equations in plain floats for the integrators (a 60 s flight at 1 kHz is 240,000
evaluations); a test holds it equal to the matrix form.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from groundstation.config import VehicleSettings
from groundstation.rotations import GIMBAL_LOCK_MARGIN, GimbalLockError, euler_to_matrix

STATE_SIZE = 12
INPUT_SIZE = 4
# Rows of eta that are the outputs sigma = (x, y, z, psi): the paper's W.
OUTPUT_ROWS = (0, 1, 2, 5)

Vector = Sequence[float] | np.ndarray
"""A state, an input or a 3-vector: plain floats or a numpy array (every function here takes either)."""
Vec3 = tuple[float, float, float]
Rows = np.ndarray | Sequence[Sequence[float]]
"""N states or N inputs, one row per blimp: an (N, k) array or N sequences (BatchModel takes either)."""


def _vec3(values: Sequence[float]) -> Vec3:
    """Three numbers as a 3-tuple (the settings hold these as tuples that validation fixes at three elements)."""
    a, b, c = values
    return (a, b, c)


def skew(a: Vector) -> np.ndarray:
    """S(a): the cross-product matrix, S(a) b = a x b."""
    ax, ay, az = a
    return np.array([[0.0, -az, ay], [az, 0.0, -ax], [-ay, ax, 0.0]])


def rotation(euler: Vector) -> np.ndarray:
    """R_b^n(Theta) = Rz(psi) Ry(theta) Rx(phi): body to NED (Fossen eq. 2.31)."""
    phi, theta, psi = euler
    return euler_to_matrix(phi, theta, psi)


def _check_pitch(theta: float) -> float:
    ct = math.cos(theta)
    if abs(ct) < GIMBAL_LOCK_MARGIN:
        raise GimbalLockError(f"pitch {math.degrees(theta):.6f} deg is at +-90 deg: Euler rates T(phi, theta) are singular")
    return ct


def euler_rate_matrix(phi: float, theta: float) -> np.ndarray:
    """T(phi, theta): Theta_dot = T w (Fossen eq. 2.41). Raises GimbalLockError at pitch +-90 deg."""
    ct = _check_pitch(theta)
    sf, cf = math.sin(phi), math.cos(phi)
    tt = math.sin(theta) / ct
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def euler_rate_matrix_dot(phi: float, theta: float, phi_dot: float, theta_dot: float) -> np.ndarray:
    """dT/dt along (phi_dot, theta_dot)."""
    ct = _check_pitch(theta)
    sf, cf = math.sin(phi), math.cos(phi)
    st = math.sin(theta)
    tt = st / ct
    sec2 = 1.0 / (ct * ct)
    d_phi = np.array([[0.0, cf * tt, -sf * tt], [0.0, -sf, -cf], [0.0, cf / ct, -sf / ct]])
    d_theta = np.array([[0.0, sf * sec2, cf * sec2], [0.0, 0.0, 0.0], [0.0, sf * st * sec2, cf * st * sec2]])
    return d_phi * phi_dot + d_theta * theta_dot


@dataclass(frozen=True)
class Parameters:
    """The model's numbers, taken from VehicleSettings (and optionally scaled: a plant that differs from the model)."""

    m_rb: float
    inertia: Vec3
    added_mass: Vec3
    r_z_gb: float
    r_z_tg: float
    damping_linear: Vec3
    damping_angular: Vec3
    gravity: float
    net_weight_n: float = 0.0

    @classmethod
    def from_settings(cls, v: VehicleSettings) -> Parameters:
        return cls(v.m_rb, _vec3(v.inertia), _vec3(v.added_mass), v.r_z_gb, v.r_z_tg,
                   _vec3(v.damping_linear), _vec3(v.damping_angular), v.gravity, v.net_weight_n)

    @property
    def f_zg(self) -> float:
        """f_z,g = m_RB g: the weight whose moment about the CB is the restoring torque."""
        return self.m_rb * self.gravity


class BlimpModel:
    """M^CB, C(nu), D^CB, G^CB(x), L, K, N(x), F(x), R_b^n, T, J, J_dot and the state derivative."""

    def __init__(self, params: Parameters | VehicleSettings) -> None:
        if isinstance(params, VehicleSettings):
            params = Parameters.from_settings(params)
        self.params = params
        p = params
        r_g = np.array([0.0, 0.0, p.r_z_gb])
        self.r_g = r_g
        s_r = skew(r_g)
        i_g = np.diag(p.inertia)
        # M_RB^CB = H(r)^T diag(m I, I_g) H(r), H(r) = [[I, S(r)^T], [0, I]]  (rigid body moved from CG to CB).
        h = np.block([[np.eye(3), s_r.T], [np.zeros((3, 3)), np.eye(3)]])
        m_rb_cg = np.block([[p.m_rb * np.eye(3), np.zeros((3, 3))], [np.zeros((3, 3)), i_g]])
        self.M_RB = h.T @ m_rb_cg @ h
        self.M_A = np.diag([*p.added_mass, 0.0, 0.0, 0.0])
        self.M = self.M_RB + self.M_A
        self.M_inv = np.linalg.inv(self.M)
        self.D = np.diag([*p.damping_linear, *p.damping_angular])
        r = p.r_z_tg
        # Columns: fx, fy, fz, tau_z. Rows: forces x y z, torques x y z (torque from (0, 0, r) x (fx, fy, 0)).
        self.L = np.array(
            [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, -r, 0.0, 0.0],
                [r, 0.0, 0.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        self.K = self.M_inv @ self.L
        # Plain-float copies for derivative(): the entries M and M^-1 can have with the CG on the z axis.
        pattern = ((0, 0), (0, 4), (1, 1), (1, 3), (2, 2), (3, 1), (3, 3), (4, 0), (4, 4), (5, 5))
        mask = np.zeros((6, 6), dtype=bool)
        for i, j in pattern:
            mask[i, j] = True
        for name, mat in (("M", self.M), ("M^-1", self.M_inv)):
            if np.any(np.abs(mat[~mask]) > 1e-15 * np.abs(mat).max()):
                raise ValueError(f"{name} has couplings outside the CG-on-z-axis pattern")  # guards derivative()
        self._m_pattern = tuple(float(self.M[i, j]) for i, j in pattern)
        self._minv_pattern = tuple(float(self.M_inv[i, j]) for i, j in pattern)
        self._d = tuple(float(d) for d in np.diag(self.D))
        self._net_weight = float(p.net_weight_n)
        self._restoring = float(p.r_z_gb * p.f_zg)
        self._r_tg = float(p.r_z_tg)

    # ----------------------------------------------------------------------------------- the paper's matrices
    def coriolis(self, nu: Vector) -> np.ndarray:
        """C(M, nu) (Fossen): [[0, -S(M11 v + M12 w)], [-S(M11 v + M12 w), -S(M21 v + M22 w)]]."""
        nu = np.asarray(nu, dtype=float)
        a = self.M @ nu
        s1 = skew(a[:3])
        s2 = skew(a[3:])
        return np.block([[np.zeros((3, 3)), -s1], [-s1, -s2]])

    def gravity_vector(self, euler: Vector) -> np.ndarray:
        """G^CB(x) = -[f_net^b; r_g/b x f_g^b], f_g^b = R^-1 (0, 0, f_z,g); f_net^b the optional net weight."""
        r = rotation(euler)
        down_b = r.T @ np.array([0.0, 0.0, 1.0])
        f_g = self.params.f_zg * down_b
        return -np.concatenate([self.params.net_weight_n * down_b, np.cross(self.r_g, f_g)])

    def N(self, x: Vector) -> np.ndarray:
        """N(x) = -M^-1 (C(nu) + D)  (6)."""
        x = np.asarray(x, dtype=float)
        return -self.M_inv @ (self.coriolis(x[:6]) + self.D)

    def F(self, x: Vector) -> np.ndarray:
        """F(x) = -M^-1 G(x)  (7)."""
        x = np.asarray(x, dtype=float)
        return -self.M_inv @ self.gravity_vector(x[9:12])

    def J(self, x: Vector) -> np.ndarray:
        """J(x) = diag(R_b^n, T): eta_dot = J nu  (1)."""
        x = np.asarray(x, dtype=float)
        j = np.zeros((6, 6))
        j[:3, :3] = rotation(x[9:12])
        j[3:, 3:] = euler_rate_matrix(x[9], x[10])
        return j

    def J_dot(self, x: Vector) -> np.ndarray:
        """dJ/dt = diag(R S(w), T_dot(phi_dot, theta_dot)) along the state's own motion."""
        x = np.asarray(x, dtype=float)
        r = rotation(x[9:12])
        t = euler_rate_matrix(x[9], x[10])
        euler_dot = t @ x[3:6]
        jd = np.zeros((6, 6))
        jd[:3, :3] = r @ skew(x[3:6])
        jd[3:, 3:] = euler_rate_matrix_dot(x[9], x[10], euler_dot[0], euler_dot[1])
        return jd

    def nu_dot(self, x: Vector, u: Vector) -> np.ndarray:
        """nu_dot = K u + N(x) nu + F(x)  (4), in matrix form."""
        x = np.asarray(x, dtype=float)
        return self.K @ np.asarray(u, dtype=float) + self.N(x) @ x[:6] + self.F(x)

    def state_derivative_matrix_form(self, x: Vector, u: Vector) -> np.ndarray:
        """x_dot from the matrices above (slow; the reference that derivative() is tested against)."""
        x = np.asarray(x, dtype=float)
        return np.concatenate([self.nu_dot(x, u), self.J(x) @ x[:6]])

    # ----------------------------------------------------------------------------------- fast evaluation
    def derivative(self, x: Vector, u: Vector) -> list[float]:
        """x_dot = f(x) + g(x) u in plain floats: the same equations as the matrix form, for integrators.

        With the CG on the body z axis, M and M^-1 couple only (vx, wy) and (vy, wx); the products below use
        that pattern (checked in __init__).
        """
        vx, vy, vz, wx, wy, wz, _, _, _, phi, theta, psi = x
        fx, fy, fz, tz = u
        m00, m04, m11, m13, m22, m31, m33, m40, m44, m55 = self._m_pattern
        # a = M nu = (a1, a2)
        a1x = m00 * vx + m04 * wy
        a1y = m11 * vy + m13 * wx
        a1z = m22 * vz
        a2x = m31 * vy + m33 * wx
        a2y = m40 * vx + m44 * wy
        a2z = m55 * wz
        # C(nu) nu = [w x a1 ; v x a1 + w x a2]
        c0 = wy * a1z - wz * a1y
        c1 = wz * a1x - wx * a1z
        c2 = wx * a1y - wy * a1x
        c3 = (vy * a1z - vz * a1y) + (wy * a2z - wz * a2y)
        c4 = (vz * a1x - vx * a1z) + (wz * a2x - wx * a2z)
        c5 = (vx * a1y - vy * a1x) + (wx * a2y - wy * a2x)
        sf, cf = math.sin(phi), math.cos(phi)
        st, ct = math.sin(theta), math.cos(theta)
        sp, cp = math.sin(psi), math.cos(psi)
        # Body-frame "down": the third row of R_b^n.
        dx, dy, dz = -st, ct * sf, ct * cf
        wnet, rf, r, d = self._net_weight, self._restoring, self._r_tg, self._d
        # G = -[w_net down ; r_g x f_zg down], r_g x (a, b, c) = (-r_gb b, r_gb a, 0)
        r0 = fx - c0 - d[0] * vx + wnet * dx
        r1 = fy - c1 - d[1] * vy + wnet * dy
        r2 = fz - c2 - d[2] * vz + wnet * dz
        r3 = -r * fy - c3 - d[3] * wx - rf * dy
        r4 = r * fx - c4 - d[4] * wy + rf * dx
        r5 = tz - c5 - d[5] * wz
        i00, i04, i11, i13, i22, i31, i33, i40, i44, i55 = self._minv_pattern
        if abs(ct) < GIMBAL_LOCK_MARGIN:
            raise GimbalLockError(f"pitch {math.degrees(theta):.6f} deg is at +-90 deg: Euler rates are singular")
        tt = st / ct
        return [
            i00 * r0 + i04 * r4,
            i11 * r1 + i13 * r3,
            i22 * r2,
            i31 * r1 + i33 * r3,
            i40 * r0 + i44 * r4,
            i55 * r5,
            # Kinematics: p_dot = R v, Theta_dot = T w.
            cp * ct * vx + (-sp * cf + cp * st * sf) * vy + (sp * sf + cp * cf * st) * vz,
            sp * ct * vx + (cp * cf + sf * st * sp) * vy + (-cp * sf + st * sp * cf) * vz,
            -st * vx + ct * sf * vy + ct * cf * vz,
            wx + sf * tt * wy + cf * tt * wz,
            cf * wy - sf * wz,
            (sf * wy + cf * wz) / ct,
        ]

    def rk4_step(self, x: Vector, u: Vector, dt: float) -> list[float]:
        """One classical Runge-Kutta step with u held constant (explicit Euler pumps energy into the 0.5 Hz swing)."""
        f = self.derivative
        k1 = f(x, u)
        h = 0.5 * dt
        k2 = f([xi + h * ki for xi, ki in zip(x, k1)], u)
        k3 = f([xi + h * ki for xi, ki in zip(x, k2)], u)
        k4 = f([xi + dt * ki for xi, ki in zip(x, k3)], u)
        s = dt / 6.0
        return [xi + s * (a + 2.0 * b + 2.0 * c + e) for xi, a, b, c, e in zip(x, k1, k2, k3, k4)]

    # ----------------------------------------------------------------------------------- output dynamics
    def output_dynamics(self, x: Vector) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(a, b, eta_dot): eta_ddot = a(x) + b(x) u for all six of (p, Theta), a = J (N nu + F) + J_dot nu, b = J K.

        Theorem 1's A and B are rows OUTPUT_ROWS (x, y, z, psi); the roll and pitch rows feed the HOCBF.
        Evaluated block by block (J and J_dot are block diagonal): p_ddot = R (v_dot + w x v) and
        Theta_ddot = T w_dot + T_dot w.
        """
        xs = [float(c) for c in x]
        v = xs[0:3]
        w = xs[3:6]
        phi, theta = xs[9], xs[10]
        drift = self.derivative(xs, (0.0, 0.0, 0.0, 0.0))  # N(x) nu + F(x), and eta_dot
        r = rotation(xs[9:12])
        t = euler_rate_matrix(phi, theta)
        wxv = (w[1] * v[2] - w[2] * v[1], w[2] * v[0] - w[0] * v[2], w[0] * v[1] - w[1] * v[0])
        t_dot = euler_rate_matrix_dot(phi, theta, drift[9], drift[10])
        a = np.empty(6)
        a[:3] = r @ np.array([drift[0] + wxv[0], drift[1] + wxv[1], drift[2] + wxv[2]])
        a[3:] = t @ np.array(drift[3:6]) + t_dot @ np.array(w)
        b = np.empty((6, 4))
        b[:3] = r @ self.K[:3]
        b[3:] = t @ self.K[3:]
        return a, b, np.array(drift[6:12])

    def output_dynamics_matrix_form(self, x: Vector) -> tuple[np.ndarray, np.ndarray]:
        """The same as output_dynamics() with the full 6x6 J, J_dot, N and F (the reference in tests)."""
        x = np.asarray(x, dtype=float)
        j = self.J(x)
        a = j @ (self.F(x) + self.N(x) @ x[:6]) + self.J_dot(x) @ x[:6]
        return a, j @ self.K

    def output_matrices(self, x: Vector) -> tuple[np.ndarray, np.ndarray]:
        """Theorem 1: sigma_ddot = A(x) + B(x) u with sigma = (x, y, z, psi)."""
        a, b, _ = self.output_dynamics(x)
        rows = list(OUTPUT_ROWS)
        return a[rows], b[rows]

    def beta(self) -> tuple[float, float]:
        """(beta_1, beta_2) of Theorem 1 with the inertias about the CB: I_y - m r_gb r_tg, I_x - m r_gb r_tg."""
        p = self.params
        coupling = p.m_rb * p.r_z_gb * p.r_z_tg
        return self.M[4, 4] - coupling, self.M[3, 3] - coupling


def hover_state(position: Vector = (0.0, 0.0, 0.0), yaw: float = 0.0) -> np.ndarray:
    """A level blimp at rest at `position` with heading `yaw`."""
    x = np.zeros(STATE_SIZE)
    x[6:9] = position
    x[11] = yaw
    return x


# ======================================================================================================= N blimps
# Rows of the base vector the monomials of BatchModel are made of (one column per blimp).
_ONE, _NU, _SIN, _COS, _TAN, _SEC, _U = 0, 1, 7, 10, 13, 14, 15
_BASE_ROWS = 19
_PHI, _THETA, _PSI = 0, 1, 2
# R_b^n = Rz(psi) Ry(theta) Rx(phi) entry by entry, as in derivative()'s kinematics: (sign, factors) per term,
# a factor being (_SIN or _COS) + angle.
_R_TERMS: dict[tuple[int, int], tuple[tuple[float, tuple[int, ...]], ...]] = {
    (0, 0): ((1.0, (_COS + _PSI, _COS + _THETA)),),
    (0, 1): ((-1.0, (_SIN + _PSI, _COS + _PHI)), (1.0, (_COS + _PSI, _SIN + _THETA, _SIN + _PHI))),
    (0, 2): ((1.0, (_SIN + _PSI, _SIN + _PHI)), (1.0, (_COS + _PSI, _COS + _PHI, _SIN + _THETA))),
    (1, 0): ((1.0, (_SIN + _PSI, _COS + _THETA)),),
    (1, 1): ((1.0, (_COS + _PSI, _COS + _PHI)), (1.0, (_SIN + _PHI, _SIN + _THETA, _SIN + _PSI))),
    (1, 2): ((-1.0, (_COS + _PSI, _SIN + _PHI)), (1.0, (_SIN + _THETA, _SIN + _PSI, _COS + _PHI))),
    (2, 0): ((-1.0, (_SIN + _THETA,)),),
    (2, 1): ((1.0, (_COS + _THETA, _SIN + _PHI)),),
    (2, 2): ((1.0, (_COS + _THETA, _COS + _PHI)),),
}
# T(phi, theta) (Theta_dot = T w), likewise.
_T_TERMS: dict[tuple[int, int], tuple[tuple[float, tuple[int, ...]], ...]] = {
    (0, 0): ((1.0, ()),),
    (0, 1): ((1.0, (_SIN + _PHI, _TAN)),),
    (0, 2): ((1.0, (_COS + _PHI, _TAN)),),
    (1, 1): ((1.0, (_COS + _PHI,)),),
    (1, 2): ((-1.0, (_SIN + _PHI,)),),
    (2, 1): ((1.0, (_SIN + _PHI, _SEC)),),
    (2, 2): ((1.0, (_COS + _PHI, _SEC)),),
}
_LEVI_CIVITA = {(0, 1, 2): 1.0, (1, 2, 0): 1.0, (2, 0, 1): 1.0, (0, 2, 1): -1.0, (2, 1, 0): -1.0, (1, 0, 2): -1.0}


class BatchModel:
    """derivative() and rk4_step() for N blimps of the same parameters at once: x (N, 12), u (N, 4).

    The same equations as `BlimpModel.derivative()`, in another arrangement: x_dot is a sum of monomials in
    (nu, sin and cos of the Euler angles, tan theta, sec theta, u) with constant coefficients (the Coriolis terms
    are products nu_j nu_l, the kinematics products of trigonometric factors with v or w, gravity products of
    trigonometric factors, the input map and damping linear terms). The coefficient matrix W (12 x monomials) is
    built once from the model's own M, M^-1, D and L and its restoring and net-weight terms; each evaluation
    computes every monomial for every blimp with a few numpy calls and contracts them with W in one matmul. The
    cost is a fixed ~15 numpy calls whatever N is (an emulator stepping 8 blimps pays about what it pays for 2);
    for a single blimp the plain-float derivative() is faster (see emulator/plant.py). Tests hold it equal to
    derivative() per blimp.

    Not thread-safe: an instance keeps its scratch arrays (one integrating thread per instance).
    """

    def __init__(self, model: BlimpModel) -> None:
        self.model = model
        coefficients: dict[tuple[int, ...], np.ndarray] = {}

        def add(factors: Sequence[int], row: int | slice, value: float | np.ndarray) -> None:
            key = tuple(sorted(factors))
            column = coefficients.setdefault(key, np.zeros(STATE_SIZE))
            column[row] += value

        m, m_inv = model.M, model.M_inv
        # nu_dot = M^-1 (L u - C(nu) nu - D nu - G(Theta))
        for k in range(INPUT_SIZE):
            add((_U + k,), slice(0, 6), model.K[:, k])
        d = np.diag(model.D)
        for j in range(6):
            add((_NU + j,), slice(0, 6), -m_inv[:, j] * d[j])
        # C(nu) nu = [w x a1 ; v x a1 + w x a2], a = M nu: quadratic in nu, coefficient of nu_j nu_l per row.
        quadratic = np.zeros((6, 6, 6))
        for (i, j, k), eps in _LEVI_CIVITA.items():
            for col in range(6):
                quadratic[i, 3 + j, col] += eps * m[k, col]  # (w x a1)_i
                quadratic[3 + i, j, col] += eps * m[k, col]  # (v x a1)_i
                quadratic[3 + i, 3 + j, col] += eps * m[3 + k, col]  # (w x a2)_i
        for j in range(6):
            for col in range(6):
                if quadratic[:, j, col].any():
                    add((_NU + j, _NU + col), slice(0, 6), -m_inv @ quadratic[:, j, col])
        # -G = [w_net down ; r_g x (f_zg down)], r_g x (a, b, c) = (-r_gb b, r_gb a, 0); down = the third row of R.
        w_net, restoring = model._net_weight, model._restoring
        minus_g = np.zeros((6, 3))
        minus_g[0, 0] = minus_g[1, 1] = minus_g[2, 2] = w_net
        minus_g[3, 1] = -restoring
        minus_g[4, 0] = restoring
        per_down = m_inv @ minus_g
        for component, terms in enumerate((_R_TERMS[2, 0], _R_TERMS[2, 1], _R_TERMS[2, 2])):
            for sign, factors in terms:
                add(factors, slice(0, 6), sign * per_down[:, component])
        # p_dot = R v, Theta_dot = T w
        for (i, j), terms in _R_TERMS.items():
            for sign, factors in terms:
                add((*factors, _NU + j), 6 + i, sign)
        for (i, j), terms in _T_TERMS.items():
            for sign, factors in terms:
                add((*factors, _NU + 3 + j), 9 + i, sign)
        keys = sorted(coefficients, key=lambda f: (-len(f), f))
        degree = max(len(f) for f in keys)
        # Factor rows of each monomial, padded with the constant row 1 (a product with 1.0 is exact): (degree, monomials).
        self._factors = np.array([[f[i] if i < len(f) else _ONE for f in keys] for i in range(degree)], dtype=np.intp)
        self._w = np.column_stack([coefficients[f] for f in keys])
        self._base: np.ndarray | None = None

    @property
    def monomials(self) -> int:
        """How many monomials x_dot is made of."""
        return self._w.shape[1]

    def _base_for(self, n: int) -> np.ndarray:
        base = self._base
        if base is None or base.shape[1] != n:
            base = self._base = np.ones((_BASE_ROWS, n))
        return base

    def _xdot(self, xt: np.ndarray, base: np.ndarray) -> np.ndarray:
        """x_dot (12, N) of the states xt (12, N), the inputs being already in base[_U:]."""
        return self._w @ self._monomials(xt, base)

    def _monomials(self, xt: np.ndarray, base: np.ndarray) -> np.ndarray:
        """Every monomial (monomials, N) of the states xt (12, N), the inputs being already in base[_U:]."""
        np.sin(xt[9:12], out=base[_SIN:_SIN + 3])
        np.cos(xt[9:12], out=base[_COS:_COS + 3])
        cos_theta = base[_COS + _THETA]
        if min(cos_theta.tolist()) < GIMBAL_LOCK_MARGIN:  # cheap test first; the exact one as derivative()'s
            for i, ct in enumerate(cos_theta.tolist()):
                if abs(ct) < GIMBAL_LOCK_MARGIN:
                    theta = float(xt[10, i])
                    raise GimbalLockError(f"pitch {math.degrees(theta):.6f} deg is at +-90 deg: Euler rates are singular")
        np.divide(base[_SIN + _THETA], cos_theta, out=base[_TAN])
        np.divide(1.0, cos_theta, out=base[_SEC])
        base[_NU:_NU + 6] = xt[0:6]
        # Every monomial of every blimp: gather the factors (degree, monomials, N), multiply them in order.
        return base.take(self._factors, axis=0).prod(axis=0)

    def derivative(self, x: Rows, u: Rows) -> np.ndarray:
        """x_dot (N, 12) for states x (N, 12) and inputs u (N, 4)."""
        xt = np.asarray(x, dtype=float).T
        base = self._base_for(xt.shape[1])
        base[_U:_U + INPUT_SIZE] = np.asarray(u, dtype=float).T
        return self._xdot(xt, base).T

    def rk4_step(self, x: Rows, u: Rows, dt: float) -> np.ndarray:
        """One classical RK4 step of every blimp, u held constant: the arithmetic of BlimpModel.rk4_step, per row."""
        xt = np.asarray(x, dtype=float).T
        base = self._base_for(xt.shape[1])
        base[_U:_U + INPUT_SIZE] = np.asarray(u, dtype=float).T
        f = self._xdot
        k1 = f(xt, base)
        h = 0.5 * dt
        k2 = f(xt + h * k1, base)
        k3 = f(xt + h * k2, base)
        k4 = f(xt + dt * k3, base)
        return (xt + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)).T


class ParameterBatchModel:
    """rk4_step for G parameter sets at once, S states each: x (G, S, 12), u (S, 4) shared by every set.

    What system identification needs (groundstation.analysis.identify): the same segments simulated under the
    nominal parameters and under each perturbed one (a finite-difference Jacobian) in one pass. Every set's x_dot
    is BatchModel's sum of monomials with that set's own coefficients W_g: the monomials are computed once for all
    G x S states and contracted with the stacked W (G, 12, monomials) in one batched matmul. The monomials are the
    same for every set whose CG is below the CB (r_z_gb > 0, which the configuration requires); checked here.
    Tests hold it equal to BlimpModel.rk4_step per set.
    """

    def __init__(self, models: Sequence[BlimpModel]) -> None:
        if not models:
            raise ValueError("a parameter batch needs at least one model")
        batches = [BatchModel(m) for m in models]
        self._first = batches[0]
        for b in batches[1:]:
            if b._factors.shape != self._first._factors.shape or np.any(b._factors != self._first._factors):
                raise ValueError("parameter sets whose models have different monomials cannot be batched")
        self._w = np.stack([b._w for b in batches])  # (G, 12, monomials)
        self.groups = len(models)

    def _xdot(self, xt: np.ndarray, base: np.ndarray, s: int) -> np.ndarray:
        """x_dot (12, G S) of the states xt (12, G S), set g owning columns g S .. (g + 1) S."""
        mono = self._first._monomials(xt, base)  # (monomials, G S)
        per_set = mono.reshape(mono.shape[0], self.groups, s).transpose(1, 0, 2)  # (G, monomials, S)
        return np.matmul(self._w, per_set).transpose(1, 0, 2).reshape(STATE_SIZE, self.groups * s)

    def rk4_step(self, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """One classical RK4 step of every state of every set, u (S, 4) held constant: BlimpModel.rk4_step's arithmetic."""
        g, s, _ = x.shape
        if g != self.groups:
            raise ValueError(f"expected states for {self.groups} parameter sets, got {g}")
        xt = x.reshape(g * s, STATE_SIZE).T
        base = self._first._base_for(g * s)
        base[_U:_U + INPUT_SIZE] = np.tile(np.asarray(u, dtype=float).T, (1, g))
        h = 0.5 * dt
        k1 = self._xdot(xt, base, s)
        k2 = self._xdot(xt + h * k1, base, s)
        k3 = self._xdot(xt + h * k2, base, s)
        k4 = self._xdot(xt + dt * k3, base, s)
        out = xt + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return out.T.reshape(g, s, STATE_SIZE)
