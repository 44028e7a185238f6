"""Several stations, one fleet, as a benchmark: N blimps in a grid, half flown by station a and half by station b
(each a real `groundstation fly --fleet`), one Zenoh router with mutual TLS, the lab emulator and a real
`firmware-bridge` per blimp, all on 127.0.0.1; the swap crosses the shards. Prints one line per blimp and the
closest approach from both stations' logs (docs/results.md section 13).

    .venv/bin/python tests/support/demo_shards.py --blimps 8 [--camera-hz 60] [--dir DIR]

The lab is tests/support/shards_lab.py (beside it: a script's own directory is on its path), the one the e2e
test (tests/e2e/test_fleet_shards.py, 2 + 2) flies.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from shards_lab import ShardedLab, min_distance, shard_plan


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--blimps", type=int, default=8, help="blimps in the grid, split in two shards (default 8)")
    parser.add_argument("--camera-hz", type=float, default=60.0, help="the emulated camera's rate (default 60)")
    parser.add_argument("--dir", type=Path, help="keep the logs here (default: a temporary directory)")
    args = parser.parse_args(argv)
    directory = args.dir or Path(tempfile.mkdtemp(prefix="shards-"))
    directory.mkdir(parents=True, exist_ok=True)
    lab = ShardedLab(directory, shard_plan(args.blimps), camera_hz=args.camera_hz)
    load_before = os.getloadavg()
    t0 = time.monotonic()
    try:
        lab.start()
        results = lab.wait_done(300)
    finally:
        lab.close()
    print(f"{args.blimps} blimps, 2 stations, camera {args.camera_hz:g} Hz; {time.monotonic() - t0:.0f} s; load average "
          f"before {load_before[0]:.2f}, after {os.getloadavg()[0]:.2f}; logs in {directory}")
    print("shard blimp final_state  misses/releases  mean_err_m  reason")
    for shard, result in results.items():
        for b in result.get("blimps", []):
            err = b.get("mean_position_error_m")
            print(f"{shard:5} {b['id']:5} {b['final_state']:12} {b['deadline_misses']:>6}/{b['releases']:<8} "
                  f"{err if err is None else round(err, 3)!s:>10}  {b['reason']}")
        if "blimps" not in result:
            print(f"{shard:5} no result: {result}")
    distance, pair = min_distance(lab.member_logs())
    print(f"closest approach from both stations' logs: {distance:.3f} m between {pair[0]} and {pair[1]}")
    for shard in lab.shards:
        line = next((ln for ln in (directory / f"station-{shard}.log").read_text().splitlines()
                     if ln.startswith("fleet share:")), "fleet share: (no summary)")
        print(f"station {shard}: {line}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
