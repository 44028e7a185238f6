"""Stands in for `groundstation fly` starting its dashboard (run in tmux by tests/e2e/test_dashboard_tmux.py).

    python tests/support/dashboard_spawn_launcher.py REPORT_FILE ENDPOINT [--set KEY=VALUE ...]

Opens a Zenoh session first (as fly does: spawning must be safe then), starts the dashboard with
`spawn_dashboard`, waits for it to end, writes `dashboard-exit <code>` to REPORT_FILE and then goes on "flying"
(writes `still-flying <n>` lines a few times a second) until SIGTERM, when it writes `launcher-exit` and exits.
"""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from firmware_bridge.shared.session import open_session
from firmware_bridge.shared.typed_config import merge
from groundstation.config import load_config, parse_assignment
from groundstation.dashboard import spawn_dashboard


def main() -> int:
    report, endpoint, *rest = sys.argv[1:]
    overrides: dict = {}
    for flag, value in zip(rest[::2], rest[1::2]):
        if flag == "--set":
            overrides = merge(overrides, parse_assignment(value))
    config = load_config([], overrides)
    stop = {"flag": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__("flag", True))
    session = open_session()
    try:
        dashboard = spawn_dashboard(config, [endpoint], config.blimp.id)
        dashboard.join()
        with open(report, "a") as out:
            out.write(f"dashboard-exit {dashboard.exitcode}\n")
        n = 0
        while not stop["flag"]:
            n += 1
            with open(report, "a") as out:
                out.write(f"still-flying {n}\n")
            time.sleep(0.2)
        with open(report, "a") as out:
            out.write("launcher-exit\n")
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
