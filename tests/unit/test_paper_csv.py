"""The paper's CSV layout: reading the real logs, clear errors, and exporting our flight logs to it."""

from __future__ import annotations

import csv
import dataclasses
import math
import time

import numpy as np
import pytest
from gs_cli import run_here

from firmware_bridge.shared.typed_config import to_plain
from groundstation.config import SystemConfig
from groundstation.logs.flightlog import FlightLog, flight_metadata
from groundstation.logs.paper_csv import PAPER_COLUMNS, PaperCsvError, export_paper_csv, read_paper_csv
from groundstation.model import BlimpModel
from groundstation.rotations import euler_to_matrix


# ------------------------------------------------------------------------------------------------ reading
@pytest.mark.parametrize("name", ["cbf_helix.csv", "lqr_line.csv"])
def test_the_real_logs_read_as_they_are(flightlog_fixtures, name):
    log = read_paper_csv(flightlog_fixtures / name)
    assert log.rows == 1220
    assert set(log.columns) == set(PAPER_COLUMNS[:-1])
    assert all(np.isfinite(v).all() for v in log.columns.values())
    assert log.metadata[:2] == ["1220.0", "0.05"]  # step count and dT, as gt-mab.md section 6 says
    assert log.state().shape == (1220, 12)
    np.testing.assert_allclose(np.diff(log.columns["time"]), 0.05, atol=1e-9)  # time is step x dT there


def test_the_lqr_logs_multi_line_metadata_stays_one_entry(flightlog_fixtures):
    log = read_paper_csv(flightlog_fixtures / "lqr_line.csv")
    q = log.metadata[2]
    assert q.startswith("[[1.00000000e+02") and q.count("\n") >= 12  # the 12x12 Q matrix, one quoted cell


def test_cbf_log_metadata_lists_the_controller_settings(flightlog_fixtures):
    assert "gamma_th = 10" in read_paper_csv(flightlog_fixtures / "cbf_helix.csv").metadata


def write_csv(path, header, rows):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


def test_a_missing_column_is_named(tmp_path):
    header = [c for c in PAPER_COLUMNS if c != "psi_ref"]
    write_csv(tmp_path / "a.csv", header, [[0.0] * (len(header) - 1) + [""]])
    with pytest.raises(PaperCsvError, match=r"a.csv: missing column 'psi_ref'"):
        read_paper_csv(tmp_path / "a.csv")


def test_a_bad_cell_names_line_and_column(tmp_path):
    rows = [[0.0] * (len(PAPER_COLUMNS) - 1) + [""] for _ in range(3)]
    rows[1][PAPER_COLUMNS.index("theta")] = "n/a"
    write_csv(tmp_path / "b.csv", PAPER_COLUMNS, rows)
    with pytest.raises(PaperCsvError, match=r"line 3, column 'theta': expected a number, got 'n/a'"):
        read_paper_csv(tmp_path / "b.csv")


def test_files_that_are_not_paper_logs_say_so(tmp_path, flightlog_fixtures):
    with pytest.raises(PaperCsvError, match="not in the paper's CSV layout"):
        read_paper_csv(flightlog_fixtures / "README.md")
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(PaperCsvError, match="empty file"):
        read_paper_csv(tmp_path / "empty.csv")
    write_csv(tmp_path / "header.csv", PAPER_COLUMNS, [])
    with pytest.raises(PaperCsvError, match="no data rows"):
        read_paper_csv(tmp_path / "header.csv")
    with pytest.raises(PaperCsvError, match="cannot open"):
        read_paper_csv(tmp_path / "nothing.csv")


# ------------------------------------------------------------------------------------------------ export
def flight_ticks(n: int) -> list[dict]:
    rng = np.random.default_rng(7)
    ticks = []
    for k in range(n):
        state = rng.normal(0.0, 0.1, 12)
        state[6:9] += (1.0, -0.5, -1.2)
        state[11] = 3.1 if k % 2 else 0.3  # half the rows test the yaw wrap
        ref = [1.0 + 0.01 * k, -0.5, -1.2, -3.1 if k % 2 else 0.25]
        ticks.append({
            "k": k, "t_release": 100.0 + 0.05 * k, "t_start": 100.0 + 0.05 * k, "t_publish": 100.001 + 0.05 * k,
            "t_flight": None if k < 3 else 0.05 * (k - 3) + 0.0013 * (k % 5),  # measured, jittery; none before start
            "state": state.tolist(), "u": rng.normal(0.0, 0.01, 4).tolist(), "u_nominal": [0.0] * 4, "ref": ref,
            "ref_dot": [0.0] * 4, "ref_ddot": [0.0] * 4, "error": [9.0] * 4, "compute_s": 0.0021 + 1e-6 * k,
            "cbf_status": "optimal", "cbf_active": [], "safety": "armed", "controller": "fbl-cbf", "dt": 0.05,
        })
    return ticks


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """A flight log whose vehicle differs from the defaults, so the *dot columns must use the logged one."""
    config = SystemConfig()
    vehicle = dataclasses.replace(config.vehicle, damping_linear=(0.05, 0.07, 0.09), m_rb=0.2)
    config = dataclasses.replace(config, vehicle=vehicle)
    path = tmp_path_factory.mktemp("flight") / "f.mcap"
    ticks = flight_ticks(40)
    with FlightLog(path, flight_metadata(config, controller="fbl-cbf", trajectory="helix", rate_hz=20.0)) as log:
        for tick in ticks:
            log.write("tick", time.monotonic(), tick)
            log.write("mocap", time.monotonic(), {"position": tick["state"][6:9]})
    return path, ticks, config


def test_export_writes_the_paper_columns_with_fixed_semantics(flight, tmp_path):
    path, ticks, config = flight
    out = tmp_path / "out.csv"
    assert export_paper_csv(path, out) == 37
    with open(out, newline="") as f:
        assert next(csv.reader(f)) == list(PAPER_COLUMNS)
    log = read_paper_csv(out)
    flown = [t for t in ticks if t["t_flight"] is not None]
    c = log.columns
    np.testing.assert_array_equal(c["time"], [t["t_flight"] for t in flown])
    np.testing.assert_array_equal(log.state(), [t["state"] for t in flown])
    np.testing.assert_array_equal(np.column_stack([c[k] for k in ("fx", "fy", "fz", "tauz")]), [t["u"] for t in flown])
    np.testing.assert_array_equal(c["solve_time"], [round(t["compute_s"] * 1e9) for t in flown])
    logged_model = BlimpModel(config.vehicle)
    default_model = BlimpModel(SystemConfig().vehicle)
    for i, t in enumerate(flown):
        dots = [c[f"{name}dot"][i] for name in ("vx", "vy", "vz", "wx", "wy", "wz", "x", "y", "z", "phi", "theta", "psi")]
        np.testing.assert_allclose(dots, logged_model.derivative(t["state"], t["u"]), rtol=1e-12, atol=1e-15)
        assert dots[0] != pytest.approx(default_model.derivative(t["state"], t["u"])[0], rel=1e-6)
        # p_dot = R(Theta) v, checked independently of the model code's own kinematics.
        s = t["state"]
        np.testing.assert_allclose(dots[6:9], euler_to_matrix(*s[9:12]) @ np.array(s[0:3]), atol=1e-12)
        ex, ey, ez = (s[6] - t["ref"][0], s[7] - t["ref"][1], s[8] - t["ref"][2])
        assert (c["x_error"][i], c["y_error"][i], c["z_error"][i]) == pytest.approx((ex, ey, ez), abs=1e-15)
        dpsi = s[11] - t["ref"][3]
        wrapped = math.atan2(math.sin(dpsi), math.cos(dpsi))
        assert c["psi_error"][i] == pytest.approx(wrapped, abs=1e-12)
        assert abs(c["psi_error"][i]) <= math.pi
    assert abs(c["psi_error"][1]) < 0.1  # 3.1 vs -3.1 is 0.083 rad apart, not 6.2
    assert log.metadata[0] == "37.0" and float(log.metadata[1]) == pytest.approx(0.05)
    assert "controller = fbl-cbf" in log.metadata and "cbf.gamma_phi = 10.0" in log.metadata
    assert any("wall-clock ns" in m for m in log.metadata)


def test_export_and_metrics_through_the_command_line(flight, tmp_path):
    path, ticks, _ = flight
    out = tmp_path / "cli.csv"
    done = run_here("log", "export", str(path), "--format", "paper-csv", "-o", str(out))
    assert done.returncode == 0, done.stderr
    assert "37 rows" in done.stderr
    info = run_here("log", "info", str(path))
    assert info.returncode == 0, info.stderr
    assert "finalised (closed)" in info.stdout and "tick" in info.stdout and "fbl-cbf / helix at 20.0 Hz" in info.stdout
    flown = [t for t in ticks if t["t_flight"] is not None]
    expected = np.mean([math.dist(t["state"][6:9], t["ref"][:3]) for t in flown])
    import json

    metrics = run_here("metrics", "--json", str(out))
    assert metrics.returncode == 0, metrics.stderr
    assert json.loads(metrics.stdout)["files"][0]["mean_position_error_m"] == pytest.approx(expected, rel=1e-12)


def test_export_of_a_file_that_is_not_a_flight_log_fails_clearly(flightlog_fixtures, tmp_path):
    done = run_here("log", "export", str(flightlog_fixtures / "lqr_line.csv"), "-o", str(tmp_path / "x.csv"))
    assert done.returncode == 1 and "not a flight log" in done.stderr


def test_export_names_a_malformed_tick(tmp_path):
    path = tmp_path / "f.mcap"
    with FlightLog(path, flight_metadata(to_plain(SystemConfig()), controller="lqr", trajectory="line", rate_hz=20.0)) as log:
        log.write("tick", time.monotonic(), {"k": 5, "t_flight": 0.0, "state": [0.0] * 11, "u": [0.0] * 4, "ref": [0.0] * 4})
    with pytest.raises(PaperCsvError, match="tick 5: 'state' must hold 12 numbers, got 11 values"):
        export_paper_csv(path, tmp_path / "x.csv")
