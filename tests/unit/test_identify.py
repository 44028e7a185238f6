"""System identification (groundstation identify): recovery where the truth is known, honest errors, the CLI.

The lab-realism test flies the swing and sysid trajectories in the lock-step simulator with the plant off the
controller's model (realism.mismatch: r_z_gb x1.1, added mass x1.15, angular damping x1.3, linear damping x1.2,
inertia x1.1, 0.014 N heavy) and the controller seeing only the estimator's state from noisy, late mocap and a
biased gyro; identify sees what a flight log holds (the estimate and the commands), never the truth. The runtime
assurance is on, as in any flight: the manoeuvres stay within the CBF's limits, so its backup never takes over
(when it does, it damps the swing the flight is meant to show; the commands logged are still the ones that flew).
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from groundstation.analysis.identify import identify
from groundstation.analysis.identify_data import FlightData, load_flight_data, load_paper_csv
from groundstation.analysis.identify_params import ParameterError, ParameterMap, parse_components
from groundstation.analysis.sim import simulate
from groundstation.config import load_config
from groundstation.emulator.motor_board import MotorBoard
from groundstation.emulator.plant import plant_parameters
from groundstation.model import BlimpModel, Parameters
from groundstation.records import RtaMode

# Fast lock-step settings: 50 Hz control, 5 ms RK4, shorter rings and multi-sine (the physics is the same); the
# multi-sine's fades as long as the shorter base period needs to keep the roll and pitch within the CBF's limits.
# The shorter ring leaves the swing still ringing when the next step starts, and the shorter multi-sine is faster:
# gentler steps (3 s) and accelerations (0.12 m/s^2) keep both inside the limits, where the runtime assurance's
# monitor (its prediction covers the fans' lag) does not take over.
FAST = {"sim": {"physics_step_s": 0.005}, "realism": {"mocap_rate_hz": 100.0},
        "trajectories": {"swing": {"ring_s": 5.0, "hold_s": 1.0, "settle_s": 0.0, "step_s": 3.0},
                         "sysid": {"duration_s": 24.0, "settle_s": 0.0, "ramp_s": 4.0, "accel_mps2": 0.12}}}
LAB_PARAMS = ["r_z_gb", "damping_linear.x", "damping_linear.y", "damping_angular.x", "damping_angular.y",
              "added_mass.x", "added_mass.y", "inertia.x", "inertia.y", "net_weight_n"]


@pytest.fixture(scope="module")
def lab_flights():
    """(config, plant's true Parameters, [swing, sysid] as FlightData, {kind: SimResult})."""
    config = load_config([], FAST)
    # runtime assurance on, as a lab flies: FAST's gentler steps keep the monitor from taking over (asserted below)
    results = {kind: simulate(config, controller="fbl-cbf", trajectory=kind, rate_hz=50, realism="lab")
               for kind in ("swing", "sysid")}
    logs = [FlightData(kind, "mcap", r.t, r.estimate, r.u) for kind, r in results.items()]
    return config, plant_parameters(config.vehicle, config.realism), logs, results


def _axis_value(p: Parameters, label: str) -> float:
    name, _, axis = label.partition(".")
    value = getattr(p, name)
    return float(value if not axis else value["xyz".index(axis)])


def test_lab_flights_recover_the_plant_within_the_targets_and_three_sigma(lab_flights):
    config, truth, logs, flights = lab_flights
    for kind, flight in flights.items():  # the excitation is the trajectory's: the backup never took over
        assert flight.rta_mode and set(flight.rta_mode) == {RtaMode.NOMINAL}, kind
    result = identify(config, parse_components(LAB_PARAMS), logs)
    tolerance = {"r_z_gb": 0.05, "damping_linear": 0.15, "damping_angular": 0.15, "added_mass": 0.15}
    for label in LAB_PARAMS:
        name, _, axis = label.partition(".")
        if name not in tolerance:
            continue
        est = result.parameters[name]
        i = "xyz".index(axis) if axis else None
        value = est.value if i is None else est.value[i]  # type: ignore[index]
        stderr = est.stderr if i is None else est.stderr[i]  # type: ignore[index]
        true = _axis_value(truth, label)
        assert abs(value / true - 1.0) <= tolerance[name], f"{label}: {value:.6g} vs true {true:.6g}"
        assert stderr is not None and abs(value - true) <= 3.0 * stderr, f"{label}: {value:.6g} +- {stderr:.2g}, true {true:.6g}"
    # Judged on segments that were not fitted: the fitted model predicts them much better than the nominal one.
    misfit = result.misfit
    assert misfit["held_out_segments"] >= 4
    assert misfit["after"]["weighted_rms"] < 0.5 * misfit["before"]["weighted_rms"]
    assert misfit["after"]["weighted_rms"] < misfit["hold_first_state"]["weighted_rms"]
    # The overlay keeps the gondola where it is: r_z_gb + r_z_tg unchanged.
    overlay = result.overlay
    assert math.isclose(overlay["r_z_gb"] + overlay["r_z_tg"], config.vehicle.r_z_gb + config.vehicle.r_z_tg)


def test_a_flight_the_backup_took_over_logs_the_commands_that_flew_it(tmp_path):
    """Steps too large for the attitude limits: the monitor hands over to the backup. The flight log's commands
    are the ones the fans were given (the backup's on its ticks), so the true model driven by them through identify's
    actuator model replays the true flight, backup stretches included."""
    from groundstation.analysis.identify_segments import cut_segments
    from groundstation.analysis.identify_segments import simulate as simulate_segments
    from groundstation.analysis.sim import LockstepSimulator, SimOptions
    from groundstation.commands.sim_cmd import write_sim_log

    config = load_config([], {**FAST, "trajectories": {"swing": {**FAST["trajectories"]["swing"], "step_m": 0.2,
                                                                                      "step_s": 2.0}}})
    sim = LockstepSimulator(config, SimOptions(trajectory="swing", rate_hz=50, realism="lab"))  # type: ignore[arg-type]
    flight = sim.run()
    backup = np.array([m == RtaMode.BACKUP for m in flight.rta_mode])
    assert backup.mean() > 0.1
    assert np.abs(flight.u[backup] - flight.u_nominal[backup]).max() > 1e-3  # not the nominal controller's
    log = tmp_path / "swing.mcap"
    write_sim_log(str(log), config, flight, sim)
    logged = load_flight_data(log)
    assert np.allclose(logged.u, flight.u)
    batch = cut_segments(FlightData("truth", "mcap", logged.t, flight.state, logged.u), config.identify, config.actuators)
    assert batch is not None
    predicted = simulate_segments([BlimpModel(plant_parameters(config.vehicle, config.realism))], batch)[0]
    starts = [r.start for r in batch.refs]
    on_backup = np.array([backup[s:s + batch.ticks].any() for s in starts])
    assert on_backup.sum() >= 3
    # Over 2 s the replay stays within a few mm and a tenth of a degree of the true flight (measured: 2.3 mm and
    # 0.11 deg on the backup's segments, whose fast commands show the sim's 5 ms physics steps; 0.4 mm and 0.01 deg
    # elsewhere). Driven by the nominal controller's commands instead it is off by 50-440 mm and 0.2-20 deg.
    error = predicted - batch.observed
    position_mm = 1e3 * np.abs(error[on_backup, :, 6:9]).max()
    attitude_deg = np.degrees(np.abs(error[on_backup, :, 9:11]).max())
    assert position_mm < 5.0 and attitude_deg < 0.3, (position_mm, attitude_deg)


def _excite(model_truth: BlimpModel, config, inputs: np.ndarray, rate_hz: float) -> FlightData:
    """A noise-free flight of the true model: the commands through a real motor board (packet, tables; no fan lag),
    integrated by the plain-float RK4 with identify's step (identify.max_step_s below)."""
    from firmware_bridge.shared.mixer import Mixer
    from firmware_bridge.shared.motor_packet import PacketEncoder

    mixer, encoder, board = Mixer(config.actuators), PacketEncoder(config.actuators), MotorBoard(config.actuators, 0.0)
    x = [0.0] * 12
    x[8] = -1.0
    states, step = [], config.identify.max_step_s
    substeps = round(1.0 / (rate_hz * step))
    for u in inputs:
        states.append(list(x))
        board.feed(encoder.encode(mixer.mix(u.tolist()).duties))
        w = board.wrench()
        for _ in range(substeps):
            x = model_truth.rk4_step(x, w, step)
    t = np.arange(len(inputs)) / rate_hz
    return FlightData("synthetic", "mcap", t, np.array(states), inputs)


def _noise_free_config():
    # The logged states are exact: no smoothing of the start states, velocities and rates used as logged.
    return load_config([], {"identify": {"fan_time_constant_s": 0.0, "command_latency_s": 0.0, "start_smoothing_s": 0.0,
                                         "derivative_half_window_s": 0.0, "max_step_s": 0.02}})


def test_noise_free_flight_of_a_known_model_is_recovered_exactly():
    config = _noise_free_config()
    nominal = Parameters.from_settings(config.vehicle)
    truth = dataclasses.replace(nominal, r_z_gb=0.06, r_z_tg=nominal.r_z_gb + nominal.r_z_tg - 0.06,
                                damping_angular=(0.0012, 0.0010, 0.000862), added_mass=(0.055, 0.050, 0.0545))
    rng = np.random.default_rng(3)
    t = np.arange(0, 16, 0.02)
    inputs = np.column_stack([0.02 * np.sin(2.1 * t) + 0.01 * np.sign(np.sin(0.7 * t)), 0.02 * np.sin(1.7 * t + 1.0),
                              np.full_like(t, -0.01), 2e-4 * np.sin(0.9 * t)]) + rng.normal(0, 2e-3, (len(t), 4)) * [1, 1, 0, 0]
    data = _excite(BlimpModel(truth), config, inputs, 50.0)
    labels = ["r_z_gb", "damping_angular.x", "damping_angular.y", "added_mass.x", "added_mass.y"]
    result = identify(config, parse_components(labels), [data])
    for label in labels:
        name, _, axis = label.partition(".")
        est = result.parameters[name]
        value = est.value if not axis else est.value["xyz".index(axis)]  # type: ignore[index]
        assert value == pytest.approx(_axis_value(truth, label), rel=0.01), label
    assert result.misfit["after"]["weighted_rms"] < 0.05 * result.misfit["before"]["weighted_rms"]


def test_a_log_that_only_turns_in_yaw_cannot_show_the_added_mass_or_the_cg_and_says_so():
    config = _noise_free_config()
    t = np.arange(0, 12, 0.02)
    inputs = np.column_stack([np.zeros_like(t), np.zeros_like(t), np.zeros_like(t), 4e-4 * np.sin(1.3 * t)])
    data = _excite(BlimpModel(Parameters.from_settings(config.vehicle)), config, inputs, 50.0)
    result = identify(config, parse_components(["r_z_gb", "added_mass", "inertia.z", "damping_angular.z"]), [data])
    unseen = {w.split(":")[0] for w in result.warnings if "not identifiable" in w}
    assert {"r_z_gb", "added_mass.x", "added_mass.y", "added_mass.z"} <= unseen
    assert "inertia.z" not in unseen and result.parameters["inertia"].fitted == [False, False, True]
    assert result.parameters["added_mass"].stderr == [None, None, None]
    assert result.overlay["added_mass"] == list(config.vehicle.added_mass)  # kept at nominal


def test_parameter_names_are_checked_and_the_cg_moves_alone():
    with pytest.raises(ParameterError, match="unknown parameter 'mass'"):
        parse_components(["mass"])
    with pytest.raises(ParameterError, match="has no axes"):
        parse_components(["r_z_gb.x"])
    with pytest.raises(ParameterError, match="unknown axis"):
        parse_components(["inertia.w"])
    comps = parse_components(["inertia.z", "r_z_gb", "inertia"])
    assert [c.label for c in comps] == ["r_z_gb", "inertia.x", "inertia.y", "inertia.z"]
    vehicle = load_config().vehicle
    pmap = ParameterMap(vehicle, comps)
    p = pmap.parameters(np.array([1.2, 1.0, 1.0, 0.5]))
    assert p.r_z_gb == pytest.approx(1.2 * vehicle.r_z_gb)
    assert p.r_z_gb + p.r_z_tg == pytest.approx(vehicle.r_z_gb + vehicle.r_z_tg)
    assert p.inertia[2] == pytest.approx(0.5 * vehicle.inertia[2])


def test_cli_fits_a_flight_log_writes_an_overlay_that_sim_and_analyze_accept(lab_flights, tmp_path, capsys):
    from groundstation.cli import main
    from groundstation.commands.sim_cmd import write_sim_log

    config, _, _, flights = lab_flights
    swing = flights["swing"]
    log = tmp_path / "swing.mcap"
    write_sim_log(str(log), config, swing, None)
    overlay = tmp_path / "fitted.yaml"
    # A few solver evaluations: this checks the command's plumbing (the fit's accuracy is tested above).
    assert main(["identify", str(log), "--params", "r_z_gb,damping_angular.x,damping_angular.y,inertia.x",
                 "--set", "identify.max_evaluations=4", "--json", "--write", str(overlay)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"parameters", "misfit", "warnings"}
    assert isinstance(out["parameters"]["r_z_gb"]["value"], float) and out["parameters"]["r_z_gb"]["stderr"] > 0
    assert len(out["parameters"]["damping_angular"]["value"]) == 3  # a per-axis parameter is a list
    assert out["parameters"]["damping_angular"]["stderr"][2] is None  # the z axis was not fitted
    assert out["misfit"]["held_out_segments"] > 0
    fitted = load_config([overlay])
    assert fitted.vehicle.r_z_gb == pytest.approx(out["parameters"]["r_z_gb"]["value"])
    assert main(["analyze", "--config", str(overlay), "--json"]) == 0
    after = json.loads(capsys.readouterr().out)
    assert main(["analyze", "--json"]) == 0
    before = json.loads(capsys.readouterr().out)
    assert after["natural_frequency_rad_s"] != pytest.approx(before["natural_frequency_rad_s"], rel=1e-3)
    assert load_flight_data(log).source == "mcap"


def test_cli_names_a_bad_log_and_an_unknown_parameter(tmp_path, capsys):
    from groundstation.cli import main

    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    assert main(["identify", str(bad)]) == 2
    assert "bad.csv" in capsys.readouterr().err
    assert main(["identify", str(bad), "--params", "nope"]) == 2
    assert "unknown parameter 'nope'" in capsys.readouterr().err


def test_paper_csv_attitude_and_velocities_are_rebuilt_in_the_models_conventions(flightlog_fixtures):
    from scipy.spatial.transform import Rotation

    from groundstation.logs.paper_csv import read_paper_csv
    from groundstation.model import rotation

    path = flightlog_fixtures / "cbf_helix.csv"
    data = load_paper_csv(path)
    raw = read_paper_csv(path).columns
    assert data.dt == pytest.approx(0.05)
    k = 400
    # The model's R from the rebuilt Z-Y-X angles is scipy's intrinsic 'XYZ' rotation of the logged angles.
    logged = Rotation.from_euler("XYZ", [raw["phi"][k], raw["theta"][k], raw["psi"][k]]).as_matrix()
    assert np.allclose(rotation(data.x[k, 9:12]), logged, atol=1e-12)
    # Body velocity rotated back to NED is the central difference of the position (to rounding).
    p = data.x[:, 6:9]
    assert np.allclose(rotation(data.x[k, 9:12]) @ data.x[k, 0:3], (p[k + 1] - p[k - 1]) / 0.1, atol=1e-12)
