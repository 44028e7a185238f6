"""The bridge alone, as the Pi installs it: the `blimp-bridge` wheel built from tools/pi/ into a fresh venv that holds only
eclipse-zenoh, pyserial and pyyaml; `groundstation` (and numpy) cannot be imported there; that venv's
`firmware-bridge` flies commands from a Zenoh stand-in of the station onto the emulated gondola's ptys; and the
systemd unit's stop hook (ExecStopPost, run here the way systemd runs it: after the main process is gone) puts the
zero packet on the motor line after a SIGKILL, which otherwise leaves the fans at their last throttles.

No systemd supervises anything here: the test kills the bridge, waits for it to be reaped, then runs the unit's
ExecStopPost command line (read from tools/pi/firmware-bridge.service, paths pointed at the test venv), as systemd would.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
from test_bridge_e2e import Lab

from firmware_bridge.shared.mixer import Mixer
from firmware_bridge.shared.motor_packet import PacketEncoder

pytestmark = pytest.mark.e2e
REPO = Path(__file__).resolve().parents[2]
# The Pi venv's processes see nothing of this checkout: no PYTHONPATH (a test run may set one to pick the tree).
PI_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
ZERO = bytes(PacketEncoder().zero_packet)
ALLOWED = {"blimp-bridge", "eclipse-zenoh", "pyserial", "pyyaml", "pip", "setuptools", "wheel"}


def unit_lines(key: str) -> list[str]:
    return [line.split("=", 1)[1].strip() for line in (REPO / "tools" / "pi" / "firmware-bridge.service").read_text().splitlines()
            if line.startswith(key + "=")]


@pytest.fixture(scope="module")
def pi_venv(tmp_path_factory) -> Path:
    """A fresh venv with the bridge wheel and its three dependencies, nothing else."""
    tmp = tmp_path_factory.mktemp("pi")
    wheels = tmp / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(REPO / "tools" / "pi")],
                   check=True, timeout=120)
    (wheel,) = wheels.glob("blimp_bridge-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert all(n.startswith(("firmware_bridge/", "blimp_bridge-")) for n in names), names
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", str(wheel)], check=True, timeout=300)
    return venv


def test_the_pi_venv_holds_the_bridge_and_its_three_dependencies_only(pi_venv):
    py = str(pi_venv / "bin" / "python")
    listed = json.loads(subprocess.run([py, "-m", "pip", "list", "--format", "json"], capture_output=True, text=True,
                                       check=True, timeout=60).stdout)
    names = {p["name"].lower() for p in listed}
    assert {"blimp-bridge", "eclipse-zenoh", "pyserial", "pyyaml"} <= names
    assert names <= ALLOWED, names - ALLOWED
    for module in ("groundstation", "numpy", "scipy", "rich", "mcap"):
        p = subprocess.run([py, "-c", f"import {module}"], capture_output=True, text=True, cwd=pi_venv, env=PI_ENV,
                           timeout=60)
        assert p.returncode != 0 and "ModuleNotFoundError" in p.stderr, module
    p = subprocess.run([str(pi_venv / "bin" / "firmware-bridge"), "--help"], capture_output=True, text=True, env=PI_ENV,
                       timeout=60)
    assert p.returncode == 0 and "--stop-fans" in p.stdout


def test_the_unit_file_is_valid_and_restarts_and_stops_the_fans(pi_venv, tmp_path):
    assert unit_lines("Restart") == ["on-failure"]
    assert unit_lines("ExecStopPost") and "--stop-fans" in unit_lines("ExecStopPost")[0]
    assert "dialout" in unit_lines("SupplementaryGroups")[0] and unit_lines("LimitRTPRIO") == ["20"]
    assert "--realtime" in unit_lines("ExecStart")[0]
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is not installed")
    unit = tmp_path / "firmware-bridge.service"
    unit.write_text((REPO / "tools" / "pi" / "firmware-bridge.service").read_text().replace("/opt/blimp/bin", str(pi_venv / "bin")))
    p = subprocess.run([analyze, "verify", str(unit)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "firmware-bridge.service:" not in p.stderr, p.stderr  # no complaint about our unit (others' may appear)


class PiLab(Lab):
    """tests/test_bridge_e2e.Lab with the bridge installed in the Pi venv, started outside the repository."""

    def __init__(self, tmp: Path, venv: Path, config: Path, pki) -> None:
        self.venv, self.config, self.bridge_cwd, self.bridge_env = venv, config, venv, PI_ENV
        super().__init__(tmp, pki)

    def bridge_command(self) -> list[str]:
        # The lab's config, then its secured-link overlay (`groundstation pki init`'s link.yaml), as on a real Pi.
        return [str(self.venv / "bin" / "firmware-bridge"), "--config", str(self.config), "--config", str(self.pki.overlay),
                "--motor-port", self.board.gondola.motor_path, "--imu-port", self.board.gondola.imu_path, "--listen", "tls/127.0.0.1:0",
                "--print-locators", "--set", "bridge.imu_reset_gpio=null", "--log-level", "WARNING"]

    def stop_hook(self) -> subprocess.CompletedProcess:
        """The unit's ExecStopPost, as systemd would run it, with its paths pointed at this lab."""
        argv = shlex.split(unit_lines("ExecStopPost")[0])
        argv[0] = str(self.venv / "bin" / Path(argv[0]).name)
        lab_files = {"/etc/blimp/gt-mab.yaml": str(self.config), "/etc/blimp/pki/link.yaml": str(self.pki.overlay)}
        argv = [lab_files.get(a, a) for a in argv]
        argv += ["--motor-port", self.board.gondola.motor_path]
        return subprocess.run(argv, capture_output=True, text=True, timeout=30, cwd=self.venv, env=PI_ENV)


def test_the_pi_bridge_flies_commands_and_the_stop_hook_zeroes_the_fans_after_sigkill(pi_venv, tmp_path, lab_pki):
    config = tmp_path / "gt-mab.yaml"
    shutil.copy(REPO / "config" / "gt-mab.yaml", config)
    lab = PiLab(tmp_path, pi_venv, config, lab_pki)
    try:
        assert lab.bridge.args[0] == str(pi_venv / "bin" / "firmware-bridge")
        wrench = (0.01, 0.0, -0.02, 0.0)
        flying = PacketEncoder().encode(Mixer().duties(wrench))
        assert flying == bytes([255, 0, 0, 95, 95, 72, 72, 0, 253])  # gt-mab.md section 3, worked example
        gs = lab.groundstation(wrench)
        assert lab.board.wait_packet(flying, 5.0), lab.board.bytes_since(0)[-3:]
        time.sleep(0.3)
        assert lab.status is not None and lab.status.accepted > 10 and lab.status.motor_open

        # The hole: SIGKILL, and nothing writes to the board any more; it holds the last throttles.
        t_kill = time.monotonic()
        lab.bridge.send_signal(signal.SIGKILL)
        lab.bridge.wait(5)
        t_reaped = time.monotonic()
        time.sleep(0.5)
        assert all(p == flying for _, p in lab.board.bytes_since(t_kill)), "the bridge wrote something after SIGKILL"
        assert lab.board.last_bytes() == flying  # the fans keep going

        # The unit's stop hook closes it, timed from the hook's start (systemd starts it when the process is reaped).
        t_hook = time.monotonic()
        hook = lab.stop_hook()
        t_done = time.monotonic()
        assert hook.returncode == 0, hook.stderr
        assert lab.board.wait_packet(ZERO, 2.0)
        t_zero = next(t for t, p in lab.board.bytes_since(t_hook) if p == ZERO)
        print(f"\nPI-STOP-HOOK kill->reaped {(t_reaped - t_kill) * 1e3:.1f} ms, hook start->zero packet at the board "
              f"{(t_zero - t_hook) * 1e3:.1f} ms, hook exit {(t_done - t_hook) * 1e3:.0f} ms")
        assert t_zero - t_hook < 2.0
        gs.kill()
        gs.wait(5)
    finally:
        lab.close()


def test_stop_fans_fails_clearly_without_the_port(pi_venv, tmp_path):
    p = subprocess.run([str(pi_venv / "bin" / "firmware-bridge"), "--stop-fans", "--motor-port", str(tmp_path / "nope")],
                       capture_output=True, text=True, timeout=60, env=PI_ENV)
    assert p.returncode == 1 and "cannot write the zero packet" in p.stderr
