"""Zero dynamics (Lemma 1, Theorem 2, Remark 2): numerical linearisation of the model vs the closed form."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from gs_cli import run_here

from groundstation.analysis.zero_dynamics import analyze, linearized_zero_dynamics, zero_dynamics_field
from groundstation.config import VehicleSettings
from groundstation.model import BlimpModel


def _match(numeric, closed):
    numeric = sorted(numeric, key=lambda z: (z.real, z.imag))
    closed = sorted(closed, key=lambda z: (z.real, z.imag))
    return max(abs(a - b) for a, b in zip(numeric, closed))


def test_gt_mab_eigenvalues_match_theorem_2():
    report = analyze(BlimpModel(VehicleSettings()))
    assert _match(report.eigenvalues, report.closed_form) < 1e-6
    assert report.stable_condition and report.oscillatory_condition
    # Lightly damped: the paper's point.
    assert 0.0 < report.damping_ratio < 0.05
    assert all(z.real < 0 for z in report.eigenvalues)


@pytest.mark.parametrize("seed", range(25))
def test_random_parameter_sets_match_theorem_2(seed):
    rng = np.random.default_rng(seed)
    while True:  # redraw the rare sets too close to I = m r_gb r_tg, where B (and the closed form) are singular
        m = rng.uniform(0.05, 0.6)
        ix, iy = rng.uniform(1e-3, 3e-2, 2)
        v = dataclasses.replace(
            VehicleSettings(), m_rb=m, inertia=(ix, iy, rng.uniform(1e-3, 3e-2)), r_z_gb=rng.uniform(0.01, 0.15),
            r_z_tg=rng.uniform(0.05, 0.4), damping_angular=tuple(rng.uniform(1e-4, 5e-3, 3)),
            added_mass=tuple(rng.uniform(0.0, 0.1, 3)), damping_linear=tuple(rng.uniform(0.0, 0.1, 3)),
        )
        model = BlimpModel(v)
        if min(abs(b) for b in model.beta()) > 1e-4:
            break
    report = analyze(model)
    scale = max(abs(z) for z in report.closed_form)
    assert _match(report.eigenvalues, report.closed_form) < 1e-5 * scale
    # Remark 2: stable exactly when I > m r_gb r_tg on both axes.
    assert report.stable_condition == all(z.real < 0 for z in report.eigenvalues)


def test_zero_dynamics_keep_outputs_still():
    """On the manifold, Lemma 1: phi_dot = wx and theta_dot = wy / cos(phi)."""
    model = BlimpModel(VehicleSettings())
    for xz in ([0.05, 0.02, 0.1, -0.2], [-0.03, 0.04, -0.05, 0.07]):
        phi, _theta, wx, wy = xz
        d = zero_dynamics_field(model, np.array(xz))
        assert d[0] == pytest.approx(wx, abs=1e-12)
        assert d[1] == pytest.approx(wy / np.cos(phi), rel=1e-9)
    a = linearized_zero_dynamics(model)
    assert a[0, 2] == pytest.approx(1.0) and a[1, 3] == pytest.approx(1.0)


def test_analyze_cli_json():
    out = run_here("analyze", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    eig = data["zero_dynamics_eigenvalues"]
    assert len(eig) == 4 and all(len(p) == 2 and p[0] < 0 for p in eig)
    assert data["oscillatory_condition"] is True
