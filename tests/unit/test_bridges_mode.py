"""emulator.bridges: which flights run their emulated bridges in one hub process, and a bad value named."""

from __future__ import annotations

import threading

import pytest

from firmware_bridge.shared.typed_config import ConfigError
from groundstation.config import HUB_ABOVE_BLIMPS, SystemConfig, load_config
from groundstation.emulator.bridge_hub import HubBlimp, serve_hub


def emulator(tmp_path, mode: str):
    path = tmp_path / "c.yaml"
    path.write_text(f"emulator:\n  bridges: {mode}\n")
    return load_config([path]).emulator


def test_auto_runs_per_process_bridges_for_small_fleets_and_a_hub_above():
    auto = SystemConfig().emulator
    assert auto.bridges == "auto"
    assert not auto.bridges_in_hub(1) and not auto.bridges_in_hub(HUB_ABOVE_BLIMPS)
    assert auto.bridges_in_hub(HUB_ABOVE_BLIMPS + 1) and auto.bridges_in_hub(16)


def test_process_and_hub_hold_whatever_the_fleet(tmp_path):
    assert not any(emulator(tmp_path, "process").bridges_in_hub(n) for n in (1, 5, 16))
    assert all(emulator(tmp_path, "hub").bridges_in_hub(n) for n in (1, 5, 16))


def test_a_bad_mode_names_the_key_and_the_choices(tmp_path):
    with pytest.raises(ConfigError, match=r"emulator\.bridges: .*auto.*process.*hub"):
        emulator(tmp_path, "threads")


def test_a_hub_whose_config_is_bad_starts_no_bridge_and_says_why(tmp_path, capsys):
    path = tmp_path / "bridge.yaml"
    path.write_text("bridge:\n  resend_rate_hz: -1\n")
    code = serve_hub(path, [HubBlimp("01", "/nonexistent/motor", "/nonexistent/imu")], ["tcp/127.0.0.1:1"],
                     threading.Event())
    assert code == 2
    assert "bridge.resend_rate_hz" in capsys.readouterr().err
