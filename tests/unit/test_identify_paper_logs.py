"""identify on the paper's real flight logs: fitted on three logs of two days, judged on a fourth (another day's
log of another controller and trajectory), against the committed result (tests/data/identify/paper-logs-fit.json,
written by the command below).

    groundstation identify tests/data/flightlogs/{lqr_line,0422_lqr_helix3,0425_cbf_line}.csv \
        --validate tests/data/flightlogs/cbf_helix.csv --json > tests/data/identify/paper-logs-fit.json

The floats are compared within tolerances (the solver's path may differ in the last bits from one CPU and BLAS to
another): each fitted parameter within a third of its standard error, each misfit within 3 %. The targets hold on
their own: 2-second predictions of the held-out log at least 40 % closer than the paper's values in position,
roll/pitch, velocity and rates; the paper's values worse than holding the first state.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from groundstation.analysis.identify import identify
from groundstation.analysis.identify_data import load_flight_data
from groundstation.analysis.identify_params import parse_components
from groundstation.config import load_config

TEST_DATA = Path(__file__).resolve().parents[1] / "data"
FIT = ("lqr_line.csv", "0422_lqr_helix3.csv", "0425_cbf_line.csv")
JUDGE = ("cbf_helix.csv",)
CHANNELS = ("position_m", "roll_pitch_deg", "velocity_mps", "rate_dps")


@pytest.fixture(scope="module")
def paper_fit():
    logs = TEST_DATA / "flightlogs"
    result = identify(load_config(), parse_components(None), [load_flight_data(logs / n) for n in FIT],
                      [load_flight_data(logs / n) for n in JUDGE])
    expected = json.loads((TEST_DATA / "identify" / "paper-logs-fit.json").read_text())
    return result.as_dict(), expected


def _pairs(got, want, stderr):
    if isinstance(want, list):
        return list(zip(got, want, stderr))
    return [(got, want, stderr)]


def test_the_fit_reproduces_the_committed_parameters_within_a_third_of_their_errors(paper_fit):
    got, expected = paper_fit
    for name, want in expected["parameters"].items():
        fit = got["parameters"][name]
        for value, reference, stderr in _pairs(fit["value"], want["value"], want["stderr"]):
            if stderr is None:  # not fitted: the nominal value
                assert value == pytest.approx(reference, rel=1e-12), name
            else:
                assert abs(value - reference) <= stderr / 3, f"{name}: {value:.6g} vs {reference:.6g} +- {stderr:.2g}"
    for log, tilt in expected["tilt_deg"].items():
        for axis in ("roll", "pitch"):
            assert got["tilt_deg"][log][axis] == pytest.approx(tilt[axis], abs=0.05), (log, axis)


def test_held_out_log_is_predicted_at_least_40_percent_closer_than_with_the_papers_values(paper_fit):
    got, expected = paper_fit
    misfit = got["misfit"]
    for key in ("before", "after", "hold_first_state"):
        for channel in (*CHANNELS, "weighted_rms"):
            assert misfit[key][channel] == pytest.approx(expected["misfit"][key][channel], rel=0.03), (key, channel)
    judged = misfit["per_log"]["cbf_helix.csv"]  # all of the log that was not fitted
    for key in ("before", "after"):
        for channel in CHANNELS:
            assert judged[key][channel] == pytest.approx(expected["misfit"]["per_log"]["cbf_helix.csv"][key][channel],
                                                         rel=0.03), (key, channel)
    for channel in CHANNELS:
        assert judged["after"][channel] <= 0.6 * judged["before"][channel], channel
    # Over every held-out segment (the fitted logs' every 4th too): the paper's values predict 2 s worse than
    # holding the first state, the fitted ones far better.
    assert misfit["before"]["weighted_rms"] > misfit["hold_first_state"]["weighted_rms"]
    assert misfit["after"]["weighted_rms"] < 0.5 * misfit["hold_first_state"]["weighted_rms"]


def test_what_the_real_logs_cannot_tell_is_said(paper_fit):
    got, _ = paper_fit
    warnings = got["warnings"]
    # The commanded forces move the blimp ~3x less than the thrust tables and the paper's masses predict: the added
    # mass runs to its bound (the logs see force over mass, not each); yaw and the vertical are barely excited.
    assert any(w.startswith("added_mass.y: the estimate sits at its bound") for w in warnings)
    assert any(w.startswith("damping_angular.z: standard error") for w in warnings)
    # What they do tell: the swing is stiffer than the paper's hand-tuned CG offset makes it, and the blimp heavy.
    cg, weight = got["parameters"]["r_z_gb"], got["parameters"]["net_weight_n"]
    assert cg["value"] > cg["nominal"] + 5 * cg["stderr"]
    assert weight["value"] > 5 * weight["stderr"]
