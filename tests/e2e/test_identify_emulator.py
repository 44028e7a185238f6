"""identify on a real flight against the emulator (issue 22 item 4): `groundstation fly --emulator` flies the swing
trajectory (real processes, NatNet over UDP, Zenoh, the bridge on ptys, the emulated motor board and plant) with the
emulator's blimp off the controller's model (its CG 20 % lower); identify, from the flight log alone, recovers the
emulated plant's r_z_gb within 5 % and with the truth inside three standard errors."""

from __future__ import annotations

import pytest
from flight_harness import fly

from groundstation.analysis.identify import identify
from groundstation.analysis.identify_data import load_flight_data
from groundstation.analysis.identify_params import parse_components
from groundstation.emulator.plant import plant_parameters

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]

# Shorter rings keep the flight ~30 s; the CG still comes out within ~1 %.
OVERLAY = {"trajectories": {"swing": {"hold_s": 1.0, "ring_s": 5.0, "settle_s": 0.0}},
           "realism": {"mismatch": {"r_z_gb": 1.2}}}


def test_identify_recovers_the_emulated_plants_cg_from_a_swing_flight_log(tmp_path):
    from firmware_bridge.shared.typed_config import build
    from groundstation.config import SystemConfig

    run = fly(tmp_path, "--trajectory", "swing", "--rate", "100", overlay=OVERLAY)
    assert run.returncode == 0, run.stdout[-3000:]
    config = build(SystemConfig, OVERLAY)
    truth = plant_parameters(config.vehicle, config.realism).r_z_gb
    assert truth != pytest.approx(config.vehicle.r_z_gb, rel=0.1)  # the controller's model is off
    # Every parameter the emulated plant has off (realism.mismatch) that the swing moves is fitted: a standard error
    # covers noise, not a model that is wrong in a term left out. Without added_mass and damping_linear (off by 15 and
    # 20 %) the CG came out 0.4-0.9 % low on every flight (0.05947-0.05972 m, 0.8-3.1 standard errors: the 3-sigma
    # check failed in one fresh-clone run of 881126e); with them, 0.06006-0.06021 m +- 0.00049-0.00077 (3 flights).
    # Those two are poorly identified by a swing (20-190 % errors, warned of) and are not checked.
    result = identify(config, parse_components(["r_z_gb", "damping_angular.x", "damping_angular.y", "inertia.x",
                                                "inertia.y", "net_weight_n", "added_mass.x", "added_mass.y",
                                                "damping_linear.x", "damping_linear.y"]), [load_flight_data(run.log)])
    estimate = result.parameters["r_z_gb"]
    assert isinstance(estimate.value, float) and isinstance(estimate.stderr, float)
    assert abs(estimate.value / truth - 1.0) <= 0.05, (estimate.value, truth)
    assert abs(estimate.value - truth) <= 3.0 * estimate.stderr, (estimate.value, estimate.stderr, truth)
    # Held-out 2-s predictions (measured: fitted / nominal weighted misfit 0.08-0.09 on 3 flights; the emulated blimp is heavy).
    assert result.misfit["after"]["weighted_rms"] < 0.3 * result.misfit["before"]["weighted_rms"]
