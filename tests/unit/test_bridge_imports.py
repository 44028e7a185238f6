"""The bridge must run on the Pi with eclipse-zenoh, pyserial and pyyaml only: no numpy, no cryptography (its
certificate checks use `ssl`), nothing from groundstation."""

from __future__ import annotations

import subprocess
import sys


def test_bridge_imports_no_numpy_and_no_groundstation():
    code = (
        "import sys, firmware_bridge.main, firmware_bridge.bridge, firmware_bridge.shared.wire, firmware_bridge.shared.mixer, "
        "firmware_bridge.bno055, firmware_bridge.imu, firmware_bridge.shared.motor_packet, firmware_bridge.shared.thrust, "
        "firmware_bridge.shared.security, firmware_bridge.shared.session; "
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('numpy', 'scipy', 'groundstation', 'osqp', 'cryptography')); "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr


def test_console_script_help():
    p = subprocess.run([sys.executable, "-m", "firmware_bridge.main", "--help"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0
    for flag in ("--config", "--motor-port", "--imu-port", "--listen", "--connect", "--print-locators", "--realtime"):
        assert flag in p.stdout


def test_config_error_exits_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("bridge:\n  command_timeout_s: -1\n")
    p = subprocess.run([sys.executable, "-m", "firmware_bridge.main", "--config", str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "bridge.command_timeout_s" in p.stderr
