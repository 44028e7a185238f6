"""`groundstation natnet decode` through the command line in this process, and `groundstation emulate mocap`'s
refusals run as a person would (`natnet listen` against a running `emulate mocap`: tests/e2e/test_natnet_cli_live.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from gs_cli import run, run_here

FIXTURES = Path(__file__).resolve().parents[1] / "data" / "natnet"


def test_decode_json_prints_one_object_per_file():
    files = sorted(str(p) for p in FIXTURES.glob("*.bin"))
    out = run_here("natnet", "decode", "--json", *files)
    assert out.returncode == 0, out.stderr
    objects = [json.loads(line) for line in out.stdout.splitlines()]
    assert [o["file"] for o in objects] == files
    by_name = {Path(o["file"]).name: o for o in objects}
    assert by_name["connect_packet_v3.bin"]["message_id"] == 0
    assert by_name["serverinfo_packet_v3.bin"]["hpc_frequency"] == 3312787
    frame = by_name["mocapframe_packet_v3.bin"]
    assert frame["message_id"] == 7 and frame["frame_number"] == 162734
    assert frame["timestamp"] == pytest.approx(162734 / 120)
    assert "3.0" in frame["natnet_versions"] and "4.1" not in frame["natnet_versions"]
    (rb,) = frame["rigid_bodies"]
    assert rb["id"] == 2 and rb["tracking_valid"] is True
    assert rb["position"] == pytest.approx([0.17445, 1.44713, -0.73430], abs=1e-5)
    assert rb["quaternion"] == pytest.approx([-0.05459, 0.50995, 0.04370, -0.85736], abs=1e-5)  # x, y, z, w
    assert rb["mean_error"] == pytest.approx(5.152e-4, rel=1e-3)


def test_decode_text_and_errors(tmp_path):
    bad = tmp_path / "bad.bin"
    data = (FIXTURES / "mocapframe_packet_v3.bin").read_bytes()
    bad.write_bytes(data[:100])
    out = run_here("natnet", "decode", str(FIXTURES / "mocapframe_packet_v3.bin"), str(bad))
    assert out.returncode == 1
    assert "rigid body 2: position (0.17445, 1.44713, -0.73430)" in out.stdout and "tracked" in out.stdout
    assert "bad.bin" in out.stderr and "at byte 2" in out.stderr  # the header declares more than the file holds
    forced = run_here("natnet", "decode", "--json", "--natnet", "4.1", str(FIXTURES / "mocapframe_packet_v3.bin"))
    assert forced.returncode == 1 and "NatNet 4.1" in json.loads(forced.stdout)["error"]


def test_emulate_mocap_refuses_a_rate_above_360():
    out = run("emulate", "mocap", "--rate", "500", "--command-port", "0", "--duration", "0.1")
    assert out.returncode == 2 and "360" in out.stdout
