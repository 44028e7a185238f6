"""The paper's metrics: known answers from constructed data, the real logs against an independent computation."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from gs_cli import run_here

from groundstation.logs.paper_csv import PAPER_COLUMNS, paper_csv_metrics
from groundstation.metrics import TrackingMetrics, mean_metrics, tracking_metrics, wrapped_difference


def constructed_run(n: int = 400, seed: int = 3):
    """Samples whose errors are chosen, so the metrics are known without using the code under test."""
    rng = np.random.default_rng(seed)
    p_ref = rng.uniform(-2.0, 2.0, (n, 3))
    distance = rng.uniform(0.0, 0.3, n)
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    p = p_ref + distance[:, None] * direction
    yaw_ref = np.full(n, math.pi - 0.01)
    yaw_offset = rng.uniform(-0.05, 0.05, n)  # crosses +-pi for about half the samples
    yaw = yaw_ref + yaw_offset
    yaw = np.where(yaw > math.pi, yaw - 2 * math.pi, yaw)
    roll = rng.uniform(-0.05, 0.05, n)
    pitch = rng.uniform(-0.05, 0.05, n)
    roll[n // 7], pitch[n // 2] = -0.09, 0.08  # the peaks, one of them negative
    expected = {
        "samples": n,
        "mean_position_error_m": float(np.mean(distance)),
        "rms_position_error_m": math.sqrt(float(np.mean(distance**2))),
        "mean_yaw_error_deg": math.degrees(float(np.mean(np.abs(yaw_offset)))),
        "peak_roll_deg": math.degrees(0.09),
        "peak_pitch_deg": math.degrees(0.08),
    }
    return (p, p_ref, yaw, yaw_ref, roll, pitch), expected


def test_metrics_from_arrays_match_the_constructed_errors():
    arrays, expected = constructed_run()
    got = tracking_metrics(*arrays).as_dict()
    assert list(got) == list(expected)
    for key, value in expected.items():
        assert got[key] == pytest.approx(value, rel=1e-9), key


def test_yaw_wrap_counts_the_short_way_round():
    assert wrapped_difference(np.array([math.pi - 0.01]), np.array([-math.pi + 0.01]))[0] == pytest.approx(-0.02)
    assert wrapped_difference(np.array([math.pi]), np.array([0.0]))[0] == pytest.approx(math.pi)  # (-pi, pi]


def test_bad_arrays_are_refused_with_the_name():
    arrays, _ = constructed_run(10)
    p, p_ref, yaw, yaw_ref, roll, pitch = arrays
    with pytest.raises(ValueError, match=r"position_ref: expected an array of shape \(N, 3\)"):
        tracking_metrics(p, p_ref[:, :2], yaw, yaw_ref, roll, pitch)
    with pytest.raises(ValueError, match="pitch: 9 samples, but position has 10"):
        tracking_metrics(p, p_ref, yaw, yaw_ref, roll, pitch[:9])
    yaw = yaw.copy()
    yaw[4] = np.nan
    with pytest.raises(ValueError, match=r"yaw: non-finite values in 1 sample.*index 4"):
        tracking_metrics(p, p_ref, yaw, yaw_ref, roll, pitch)
    with pytest.raises(ValueError, match="no samples"):
        tracking_metrics(np.zeros((0, 3)), np.zeros((0, 3)), [], [], [], [])


def test_mean_over_runs_is_metric_by_metric():
    a = tracking_metrics(*constructed_run(seed=1)[0])
    b = tracking_metrics(*constructed_run(n=100, seed=2)[0])
    m = mean_metrics([a, b])
    assert m.samples == 500
    assert m.peak_roll_deg == pytest.approx((a.peak_roll_deg + b.peak_roll_deg) / 2)
    assert m.mean_position_error_m == pytest.approx((a.mean_position_error_m + b.mean_position_error_m) / 2)
    with pytest.raises(ValueError):
        mean_metrics([])


def write_paper_csv(path, arrays):
    """A CSV in the paper's layout whose *_error columns are deliberately wrong (like the paper's)."""
    p, p_ref, yaw, yaw_ref, roll, pitch = arrays
    metadata = [str(float(len(p))), "0.05", "[[1. 0.]\n [0. 1.]]", "gamma_th = 10"]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(PAPER_COLUMNS)
        for i in range(len(p)):
            state = [0.0] * 6 + list(p[i]) + [roll[i], pitch[i], yaw[i]]
            row = [0.05 * (i + 1), *state, *([0.0] * 12), 0.0, 0.0, 0.0, 0.0, *p_ref[i], yaw_ref[i], 9.0, 9.0, 9.0, 9.0, 1000,
                   metadata[i] if i < len(metadata) else ""]
            w.writerow(row)


def test_metrics_of_a_paper_csv_recompute_errors_from_state_and_reference(tmp_path):
    arrays, expected = constructed_run()
    write_paper_csv(tmp_path / "run.csv", arrays)
    got = paper_csv_metrics(tmp_path / "run.csv").as_dict()
    for key, value in expected.items():
        assert got[key] == pytest.approx(value, rel=1e-9), key


def independent_metrics(path) -> dict[str, float]:
    """The paper's definitions in plain Python, straight from the CSV (no numpy, no code under test)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    dist = [math.dist([float(r["x"]), float(r["y"]), float(r["z"])], [float(r["x_ref"]), float(r["y_ref"]), float(r["z_ref"])])
            for r in rows]
    yaw = [abs(float(r["psi_ref"]) - float(r["psi"])) for r in rows]  # no wrap needed: these logs stay far from +-pi
    return {
        "samples": len(rows),
        "mean_position_error_m": sum(dist) / len(dist),
        "rms_position_error_m": math.sqrt(sum(d * d for d in dist) / len(dist)),
        "mean_yaw_error_deg": math.degrees(sum(yaw) / len(yaw)),
        "peak_roll_deg": math.degrees(max(abs(float(r["phi"])) for r in rows)),
        "peak_pitch_deg": math.degrees(max(abs(float(r["theta"])) for r in rows)),
    }


@pytest.mark.parametrize("name", ["cbf_helix.csv", "lqr_line.csv"])
def test_the_real_logs_agree_with_an_independent_computation(flightlog_fixtures, name):
    got = paper_csv_metrics(flightlog_fixtures / name).as_dict()
    for key, value in independent_metrics(flightlog_fixtures / name).items():
        assert got[key] == pytest.approx(value, rel=1e-9), key
    # Sanity: a tracking flight under 5-deg attitude limits, nothing like the logged *_error columns (~3 m).
    assert 0.0 < got["mean_position_error_m"] < 0.5
    assert got["peak_roll_deg"] < 10 and got["peak_pitch_deg"] < 10


def test_metrics_command_prints_one_row_per_file_and_the_mean(flightlog_fixtures, tmp_path):
    files = [str(flightlog_fixtures / "cbf_helix.csv"), str(flightlog_fixtures / "lqr_line.csv")]
    done = run_here("metrics", "--json", *files)
    assert done.returncode == 0, done.stderr
    doc = json.loads(done.stdout)
    assert [f["path"] for f in doc["files"]] == files
    runs = [TrackingMetrics(**{k: v for k, v in f.items() if k != "path"}) for f in doc["files"]]
    assert doc["mean"] == pytest.approx(mean_metrics(runs).as_dict())
    text = run_here("metrics", *files)
    assert text.returncode == 0 and len(text.stdout.strip().splitlines()) == 4 and "mean of 2" in text.stdout
    bad = tmp_path / "bad.csv"
    bad.write_text("time,x,y\n0,1,2\n")
    failed = run_here("metrics", files[0], str(bad))
    assert failed.returncode == 1 and "bad.csv: missing columns 'z', 'phi'" in failed.stderr
