"""The model (paper section II) and feedback linearization (Theorem 1) checked against the dynamics themselves."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from groundstation.config import FblSettings, VehicleSettings
from groundstation.control.base import ControllerError
from groundstation.control.fbl import FeedbackLinearization
from groundstation.model import OUTPUT_ROWS, BlimpModel, Parameters, euler_rate_matrix, rotation, skew
from groundstation.rotations import GimbalLockError
from groundstation.trajectory import Reference

MODEL = BlimpModel(VehicleSettings())


def random_state(rng, attitude=0.6):
    x = np.zeros(12)
    x[0:3] = rng.uniform(-0.3, 0.3, 3)
    x[3:6] = rng.uniform(-0.5, 0.5, 3)
    x[6:9] = rng.uniform(-2, 2, 3)
    x[9:12] = rng.uniform(-attitude, attitude, 3) * np.array([1, 1, 5])
    return x


def test_mass_matrix_is_the_rigid_body_moved_to_the_cb_plus_added_mass():
    m, r = 0.1249, 0.05
    M = MODEL.M
    assert np.allclose(M, M.T)
    assert M[0, 0] == pytest.approx(m + 0.0466) and M[2, 2] == pytest.approx(m + 0.0545)
    assert M[3, 3] == pytest.approx(0.005821 + m * r * r) and M[5, 5] == pytest.approx(0.005821)
    assert M[0, 4] == pytest.approx(m * r) and M[1, 3] == pytest.approx(-m * r)
    assert np.all(np.linalg.eigvalsh(M) > 0)


def test_coriolis_does_no_work_and_gravity_restores():
    rng = np.random.default_rng(1)
    for _ in range(100):
        nu = rng.normal(size=6)
        assert nu @ MODEL.coriolis(nu) @ nu == pytest.approx(0.0, abs=1e-12)  # skew-symmetric
    g = MODEL.gravity_vector((0.1, 0.0, 0.0))
    assert g[3] > 0 and abs(g[4]) < 1e-15  # positive roll -> restoring torque (G enters with + on the left)
    assert MODEL.L[3, 1] == -0.245 and MODEL.L[4, 0] == 0.245


def test_fast_derivative_equals_matrix_form():
    rng = np.random.default_rng(2)
    heavy = BlimpModel(dataclasses.replace(VehicleSettings(), net_weight_n=0.014))
    for model in (MODEL, heavy):
        for _ in range(500):
            x, u = random_state(rng), rng.normal(size=4) * 0.03
            assert np.allclose(model.derivative(x, u), model.state_derivative_matrix_form(x, u), atol=1e-13)


def test_jacobian_and_its_derivative():
    rng = np.random.default_rng(3)
    for _ in range(50):
        x = random_state(rng)
        e = x[9:12]
        assert np.allclose(rotation(e).T @ rotation(e), np.eye(3))
        # J_dot equals the time derivative of J along the motion (finite difference of the kinematics).
        h = 1e-6
        xdot = np.asarray(MODEL.derivative(x, np.zeros(4)))
        jd_num = (MODEL.J(x + h * xdot) - MODEL.J(x - h * xdot)) / (2 * h)
        assert np.allclose(MODEL.J_dot(x), jd_num, atol=1e-6)
    assert np.allclose(MODEL.J_dot(np.r_[np.zeros(3), [0, 0, 0.3], np.zeros(6)])[:3, :3], rotation((0, 0, 0)) @ skew((0, 0, 0.3)))


def test_pitch_at_90_degrees_raises_instead_of_inf():
    with pytest.raises(GimbalLockError, match="90"):
        euler_rate_matrix(0.1, math.pi / 2)
    x = np.zeros(12)
    x[10] = -math.pi / 2
    with pytest.raises(GimbalLockError):
        MODEL.derivative(x, np.zeros(4))


def _sigma_ddot_by_differences(model, x, u, h=1e-5):
    """sigma_ddot from the model's own dynamics: central difference of sigma_dot = W J nu along the motion."""
    def sigma_dot(state):
        return np.asarray(model.derivative(state, np.zeros(4))[6:12])[list(OUTPUT_ROWS)]
    xp = np.asarray(model.rk4_step(x, u, h))
    xm = np.asarray(model.rk4_step(x, u, -h))
    return (sigma_dot(xp) - sigma_dot(xm)) / (2 * h)


def test_sigma_ddot_equals_a_plus_b_u():
    rng = np.random.default_rng(4)
    for _ in range(300):
        x, u = random_state(rng), rng.normal(size=4) * np.array([0.03, 0.03, 0.03, 1e-3])
        A, B = MODEL.output_matrices(x)
        assert np.allclose(A + B @ u, _sigma_ddot_by_differences(MODEL, x, u), rtol=1e-6, atol=1e-7)
        a, b = MODEL.output_dynamics_matrix_form(x)
        a2, b2, _ = MODEL.output_dynamics(x)
        assert np.allclose(a, a2, atol=1e-14) and np.allclose(b, b2, atol=1e-14)


def test_fbl_makes_sigma_ddot_equal_q():
    rng = np.random.default_rng(5)
    fbl = FeedbackLinearization(MODEL, FblSettings())
    for _ in range(300):
        x = random_state(rng)
        ref = Reference(y=rng.normal(size=4), y_dot=rng.normal(size=4) * 0.1, y_ddot=rng.normal(size=4) * 0.01)
        u, e, _a, _b, eta_dot = fbl.nominal(x, ref)
        q = -fbl.k1 * e - fbl.k2 * (eta_dot[list(OUTPUT_ROWS)] - ref.y_dot) + ref.y_ddot
        A, B = MODEL.output_matrices(x)
        assert np.allclose(A + B @ u, q, rtol=0, atol=1e-9)


@pytest.mark.parametrize("seed", range(20))
def test_b_is_invertible_exactly_where_theorem_1_says(seed):
    rng = np.random.default_rng(100 + seed)
    base = VehicleSettings()
    m, r_gb, r_tg = rng.uniform(0.05, 0.5), rng.uniform(0.01, 0.2), rng.uniform(0.05, 0.5)
    ix_cg = rng.uniform(1e-3, 2e-2)
    v = dataclasses.replace(base, m_rb=m, r_z_gb=r_gb, r_z_tg=r_tg, inertia=(ix_cg, ix_cg, rng.uniform(1e-3, 2e-2)))
    model = BlimpModel(v)
    x = random_state(rng, attitude=0.5)
    _, B = model.output_matrices(x)
    beta_1, _beta_2 = model.beta()
    assert beta_1 == pytest.approx(ix_cg + m * r_gb**2 - m * r_gb * r_tg)
    assert abs(np.linalg.det(B)) > 1e-12 * np.abs(B).max() ** 4
    # Move the CG so that I = m r_gb r_tg (beta = 0): B becomes singular.
    r_tg_singular = (ix_cg + m * r_gb**2) / (m * r_gb)
    singular = BlimpModel(dataclasses.replace(v, r_z_tg=r_tg_singular))
    _, Bs = singular.output_matrices(x)
    assert abs(np.linalg.det(Bs)) < 1e-9 * abs(np.linalg.det(B)) + 1e-18
    with pytest.raises(ControllerError, match="beta"):
        FeedbackLinearization(singular, FblSettings())


def test_b_is_singular_at_roll_90_degrees():
    x = np.zeros(12)
    _, B0 = MODEL.output_matrices(x)
    x[9] = math.pi / 2
    _, B = MODEL.output_matrices(x)
    assert abs(np.linalg.det(B)) < 1e-10 * abs(np.linalg.det(B0))
    with pytest.raises(ControllerError):
        FeedbackLinearization(MODEL, FblSettings()).nominal(x, Reference(np.zeros(4), np.zeros(4), np.zeros(4)))


def test_rk4_conserves_the_undamped_pendulum():
    params = dataclasses.replace(Parameters.from_settings(VehicleSettings()), damping_linear=(0, 0, 0), damping_angular=(0, 0, 0))
    model = BlimpModel(params)
    x = np.zeros(12)
    x[9] = math.radians(5)
    amp = []
    for _ in range(int(20 / 0.01)):
        x = model.rk4_step(x, (0, 0, 0, 0), 0.01)
        amp.append(abs(x[9]))
    # Explicit Euler at this step grows the swing by tens of percent; RK4 keeps it to a fraction of a percent.
    assert max(amp[-300:]) == pytest.approx(math.radians(5), rel=5e-3)


def test_parameter_batch_equals_each_models_own_rk4_step():
    """ParameterBatchModel: G parameter sets x S states in one pass, equal to BlimpModel.rk4_step per set."""
    from groundstation.model import ParameterBatchModel

    base = Parameters.from_settings(VehicleSettings())
    sets = [base, dataclasses.replace(base, r_z_gb=0.08, r_z_tg=0.215, damping_linear=(0.02, 0.01, 0.06),
                                      inertia=(0.007, 0.006, 0.004), added_mass=(0.05, 0.04, 0.06), net_weight_n=0.012),
            dataclasses.replace(base, damping_angular=(0.002, 0.0005, 0.001))]
    models = [BlimpModel(p) for p in sets]
    rng = np.random.default_rng(7)
    x = rng.normal(0.0, 0.3, (len(models), 6, 12))
    u = rng.normal(0.0, 0.02, (6, 4))
    batch = ParameterBatchModel(models)
    for _ in range(20):
        expected = np.array([[m.rk4_step(x[g, s], u[s], 0.01) for s in range(6)] for g, m in enumerate(models)])
        x = batch.rk4_step(x, u, 0.01)
        assert np.allclose(x, expected, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="parameter sets"):
        batch.rk4_step(x[:2], u, 0.01)
