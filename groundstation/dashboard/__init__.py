"""`groundstation dashboard`: a live rich view of one blimp or of a fleet, in its own process, fed by telemetry over
Zenoh.

Entry points for other commands:
- `run_dashboard(config, connect_endpoints, blimp_id) -> int` (groundstation.dashboard.app): the interactive view
  of blimp `blimp_id`, or with None of every blimp whose telemetry arrives;
- `spawn_dashboard(config, connect_endpoints, blimp_id) -> multiprocessing Process`: the same in a spawned process;
- `status_line(telemetry) -> str` (groundstation.dashboard.status): the plain one-line status, pure and rich-free.

Both are loaded on first use, so importing this package for `status_line` does not import rich or Zenoh.
"""

from __future__ import annotations

from typing import Any

__all__ = ["run_dashboard", "spawn_dashboard", "status_line"]


def __getattr__(name: str) -> Any:
    if name in ("run_dashboard", "spawn_dashboard"):
        from groundstation.dashboard import app

        return getattr(app, name)
    if name == "status_line":
        from groundstation.dashboard.status import status_line

        return status_line
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
