"""Configuration: defaults equal the shipped file, errors name the key path, docs stay current."""

from __future__ import annotations

import dataclasses

import pytest
from gs_cli import run_here

from firmware_bridge.config import BridgeConfig, BridgeSettings, load_bridge_config
from firmware_bridge.shared.typed_config import ConfigError, merge, to_plain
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


# ---------------------------------------------------------------- words YAML 1.1 would read as booleans
@pytest.mark.parametrize("word", ["off", "auto", "require"])
def test_a_choice_takes_the_word_written_in_a_file_and_in_set(tmp_path, word):
    from_file = load_config([write(tmp_path, f"loop:\n  realtime: {word}\nemulator:\n  realtime: {word}\n")])
    assert from_file.loop.realtime == word and from_file.emulator.realtime == word
    from_set = load_config([], merge(parse_assignment(f"loop.realtime={word}"),
                                     parse_assignment(f"bridge.realtime={word}")))
    assert from_set.loop.realtime == word and from_set.bridge.realtime == word


@pytest.mark.parametrize("word", ["off", "auto", "require"])
def test_the_bridge_takes_the_word_written_in_its_file_and_in_set(tmp_path, word):
    assert load_bridge_config([write(tmp_path, f"bridge:\n  realtime: {word}\n")]).bridge.realtime == word
    assert load_bridge_config([], parse_assignment(f"bridge.realtime={word}")).bridge.realtime == word


def test_the_bridge_command_line_reads_set_with_the_shared_parser(tmp_path, capsys):
    from firmware_bridge.main import main

    # Refused before any port is opened: the message holds the word as written, not a boolean.
    assert main(["--config", str(write(tmp_path, "{}")), "--set", "bridge.realtime=offf", "--stop-fans"]) == 2
    assert 'bridge.realtime: expected one of "auto", "require", "off", got "offf"' in capsys.readouterr().err
    assert main(["--set", "bridge.realtime", "--stop-fans"]) == 2
    assert "expected KEY=VALUE (for example bridge.command_timeout_s=0.2)" in capsys.readouterr().err


def test_a_capitalised_choice_is_refused_with_the_word_it_was():
    with pytest.raises(ConfigError, match=r'bridge\.realtime: expected one of "auto", "require", "off", got "Off"'):
        load_bridge_config([], parse_assignment("bridge.realtime=Off"))


@pytest.mark.parametrize("word, value", [("yes", True), ("on", True), ("True", True), ("no", False), ("off", False),
                                         ("OFF", False), ("false", False)])
def test_a_boolean_option_still_takes_the_yaml_1_1_words(tmp_path, word, value):
    assert load_config([write(tmp_path, f"safety:\n  auto_arm: {word}\n")]).safety.auto_arm is value
    assert load_config([], parse_assignment(f"safety.auto_arm={word}")).safety.auto_arm is value


def test_a_word_choice_written_as_a_number_is_the_word_and_a_name_written_as_a_number_says_to_quote_it(tmp_path):
    assert load_config([write(tmp_path, "emulator:\n  motive:\n    natnet_version: 4.1\n")]).emulator.motive.natnet_version == "4.1"
    assert load_config([], parse_assignment("emulator.motive.natnet_version=3.0")).emulator.motive.natnet_version == "3.0"
    with pytest.raises(ConfigError, match=r"emulator\.motive\.natnet_version: expected one of .* got 5\.0"):
        load_config([], parse_assignment("emulator.motive.natnet_version=5.0"))
    with pytest.raises(ConfigError, match=r"blimp\.id: expected a string, got 1 \(YAML reads this as a number: write it in quotes\)"):
        load_config([write(tmp_path, "blimp:\n  id: 01\n")])
    assert load_config([write(tmp_path, "blimp:\n  id: '01'\n")]).blimp.id == "01"


def test_a_set_value_that_is_not_yaml_names_its_key():
    with pytest.raises(ConfigError, match=r"controller\.cbf\.gamma_phi: the value is not valid YAML"):
        parse_assignment("controller.cbf.gamma_phi=[1,")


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
    good = run_here("config", "check", str(repo_root / "config" / "gt-mab.yaml"))
    assert good.returncode == 0, good.stderr
    bad = run_here("config", "check", str(write(tmp_path, "loop:\n  rate_hz: fast\n")))
    assert bad.returncode == 1
    assert 'loop.rate_hz: expected a number >= 20 and <= 500, got "fast"' in bad.stderr
