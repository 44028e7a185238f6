"""`groundstation doctor`: what stands between this lab and a flight, one line per check with the fix.

- `result.py`: `CheckResult` (name, level ok / warn / fail / skip, detail, fix) and the text / JSON forms;
- `probes.py`: the evidence, gathered once (a short NatNet session with the project's client, a short Zenoh session);
- `natnet_checks.py`, `link_checks.py`, `system_checks.py`: one small class per check, one method each;
- `runner.py`: `run_checks` (all, or the quick subset), `preflight_fleet` (what `fly` runs before arming, for one blimp or N), `run_doctor`.

It sits above the NatNet client and the shared contract and below the command line; the flight layer never
imports it (`fly` calls `preflight_fleet` from groundstation/commands/fly_cmd.py). docs/doctor.md lists every check.
"""

from __future__ import annotations

from groundstation.doctor.result import CheckResult, Level

__all__ = ["CheckResult", "Level"]
