"""Configuration: defaults equal the shipped file, errors name the key path, docs stay current."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest

from firmware_bridge.config import BridgeConfig, BridgeSettings, load_bridge_config
from firmware_bridge.shared.typed_config import ConfigError, to_plain
from groundstation.config import SystemConfig, describe_options, load_config, parse_assignment


def write(tmp_path, text: str):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return p


def test_shipped_file_equals_embedded_defaults(repo_root):
    assert to_plain(load_config([repo_root / "config" / "gt-mab.yaml"])) == to_plain(SystemConfig())


@pytest.mark.parametrize(
    "text, message",
    [
        ("controller:\n  cbf:\n    gamma_theta: ten\n", 'controller.cbf.gamma_theta: expected a number > 0, got "ten"'),
        ("controller:\n  cbf:\n    gamma_theta: -1\n", "controller.cbf.gamma_theta: expected a number > 0, got -1"),
        ("controller:\n  cbf:\n    gama_phi: 3\n", 'controller.cbf.gama_phi: unknown key (did you mean "gamma_phi"?)'),
        ("controller:\n  kind: mpc\n", 'controller.kind: expected one of "fbl-cbf", "fbl", "lqr", "nmpc", "nmpc-rti", got "mpc"'),
        ("vehicle:\n  inertia: [1, 2]\n", "vehicle.inertia: expected a list of 3 elements, got a list of 2"),
        ("loop:\n  rate_hz: 1000\n", "loop.rate_hz: expected a number >= 20 and <= 500, got 1000"),
        ("safety:\n  auto_arm: 1\n", "safety.auto_arm: expected true or false, got 1"),
        ("emulator:\n  faults:\n    - {kind: freeze, duration_s: 0}\n", "emulator.faults[0].duration_s: expected a number > 0, got 0"),
        ("actuators:\n  channel_motors: [1, 1, 2, 3, 4, 5]\n", "actuators.channel_motors: expected each motor 1-6 exactly once"),
        ("bridge:\n  imu_mounting: [1, 0, 0, 0, 1, 0, 0, 0, -1]\n", "bridge.imu_mounting: expected a proper rotation"),
        ("nonsense: 1\n", "nonsense: unknown key"),
        ("- 1\n- 2\n", "expected a mapping of sections"),
    ],
)
def test_bad_values_name_the_key(tmp_path, text, message):
    with pytest.raises(ConfigError) as info:
        load_config([write(tmp_path, text)])
    assert message in str(info.value)


def test_files_merge_in_order(tmp_path):
    a = tmp_path / "a.yaml"
    b = tmp_path / "b.yaml"
    a.write_text("loop:\n  rate_hz: 20\ncontroller:\n  cbf:\n    gamma_phi: 3\n")
    b.write_text("loop:\n  rate_hz: 50\n")
    cfg = load_config([a, b])
    assert cfg.loop.rate_hz == 50.0
    assert cfg.controller.cbf.gamma_phi == 3.0
    assert cfg.controller.cbf.gamma_theta == 10.0


def test_assignment_overrides():
    assert parse_assignment("controller.cbf.gamma_phi=3") == {"controller": {"cbf": {"gamma_phi": 3}}}
    with pytest.raises(ConfigError):
        parse_assignment("controller.cbf.gamma_phi")


def test_bridge_reads_the_same_file_and_skips_ground_station_sections(repo_root, tmp_path):
    cfg = load_bridge_config([repo_root / "config" / "gt-mab.yaml"])
    assert cfg.bridge.command_timeout_s == 0.25
    with pytest.raises(ConfigError, match=r"bridge.command_timeout_s"):
        load_bridge_config([write(tmp_path, "bridge:\n  command_timeout_s: zero\n")])
    # Another program's section is not the bridge's business (the ground station's config check rejects "typo");
    # a near-miss of one of the bridge's own sections is an error, not a silently ignored section.
    assert load_bridge_config([write(tmp_path, "typo: 1\n")]).bridge == BridgeSettings()
    with pytest.raises(ConfigError, match='brige: unknown section \\(did you mean "bridge"\\?\\)'):
        load_bridge_config([write(tmp_path, "brige:\n  command_timeout_s: 0.1\n")])
    with pytest.raises(ConfigError, match="typo: unknown key"):
        load_config([write(tmp_path, "typo: 1\n")])


def test_the_bridge_sections_are_sections_of_the_system_file():
    system = {f.name: f.type for f in dataclasses.fields(SystemConfig)}
    for f in dataclasses.fields(BridgeConfig):
        assert system.get(f.name) == f.type, f"BridgeConfig.{f.name} must be the same section in SystemConfig"


def test_every_option_is_documented_and_docs_are_current(repo_root):
    text = describe_options()
    for line in text.splitlines():
        if line.startswith("| `"):
            assert line.rstrip().rstrip("|").strip().split("|")[-1].strip(), f"undocumented option: {line}"
    assert (repo_root / "docs" / "configuration.md").read_text() == text


def test_config_check_cli_exit_codes(repo_root, tmp_path):
    good = subprocess.run([sys.executable, "-m", "groundstation", "config", "check", str(repo_root / "config" / "gt-mab.yaml")],
                          capture_output=True, text=True)
    assert good.returncode == 0, good.stderr
    bad = subprocess.run([sys.executable, "-m", "groundstation", "config", "check", str(write(tmp_path, "loop:\n  rate_hz: fast\n"))],
                         capture_output=True, text=True)
    assert bad.returncode == 1
    assert 'loop.rate_hz: expected a number >= 20 and <= 500, got "fast"' in bad.stderr
