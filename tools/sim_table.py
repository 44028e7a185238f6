#!/usr/bin/env python3
"""The full simulation table (controllers x trajectories x speeds x realism), as Markdown, beside the paper's Table I.

Nominal runs at the paper's 20 Hz; the aggressive runs (line x3, helix x2, sawtooth x8) at 100 Hz, as in the
paper's Fig. 3 (which flew the fast line at 100 Hz). Every run is one seeded lock-step simulation. Controllers:
fbl-cbf, fbl, lqr, nmpc (the paper's NMPC, IPOPT, 10 x 50 ms) and nmpc-rti (the real-time iteration).

The NMPC rows depend on the machine: a solve that overruns its budget sends the previous plan's input (the
deadline ladder), so a loaded machine changes the closed loop. The last NMPC column counts the ticks that were
not `solved` on time. Run on a quiet machine, one simulation at a time for the NMPC rows (`--workers 1`, the default
for them), under `nice` if the machine is shared.

    python -m tools.sim_table [--workers N] [--controllers nmpc,nmpc-rti] [--set KEY=VALUE ...] > table.md
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor

from firmware_bridge.shared.typed_config import build, merge, to_plain
from groundstation.analysis.sim import simulate
from groundstation.config import SystemConfig, parse_assignment

PAPER = {  # Table I (hardware, mean of three runs): pos. error m, psi error deg, peak theta, peak phi
    ("fbl-cbf", "line"): (0.0428, 0.7234, 1.7381, 2.3452),
    ("lqr", "line"): (0.0766, 1.4702, 1.4796, 4.0809),
    ("nmpc", "line"): (0.0737, 1.3810, 2.2390, 3.5070),
    ("fbl-cbf", "helix"): (0.1352, 1.5061, 2.3561, 2.2190),
    ("lqr", "helix"): (0.1221, 4.1411, 2.2157, 5.4025),
    ("nmpc", "helix"): (0.2375, 3.7629, 2.7816, 3.6289),
    ("fbl-cbf", "sawtooth"): (0.0345, 0.5864, 1.9895, 1.7607),
    ("lqr", "sawtooth"): (0.0946, 2.0743, 1.6922, 5.3107),
    ("nmpc", "sawtooth"): (0.0704, 1.3670, 1.3982, 1.7154),
}
RUNS = [(traj, 1.0, 20.0) for traj in ("line", "helix", "sawtooth")] + [("line", 3.0, 100.0), ("helix", 2.0, 100.0),
                                                                       ("sawtooth", 8.0, 100.0)]
CONTROLLERS = ("fbl-cbf", "fbl", "lqr", "nmpc", "nmpc-rti")
NMPC = ("nmpc", "nmpc-rti")


def one(args):
    controller, trajectory, speed, rate, realism, overrides = args
    config = build(SystemConfig, merge(to_plain(SystemConfig()), overrides)) if overrides else SystemConfig()
    # rta off: the table reproduces the paper's controllers, not the station's runtime assurance around them
    m = simulate(config, controller=controller, trajectory=trajectory, speed=speed, rate_hz=rate, realism=realism,
                 rta=False).metrics()
    return args[:5], m


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2, help="parallel simulations for the non-NMPC rows (NMPC rows: one at a time)")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS), help="comma-separated subset")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides", help="configuration override")
    args = ap.parse_args()
    overrides: dict = {}
    for text in args.overrides:
        overrides = merge(overrides, parse_assignment(text))
    controllers = [c for c in args.controllers.split(",") if c]
    jobs = [(c, t, s, r, realism, overrides) for realism in ("ideal", "lab") for (t, s, r) in RUNS for c in controllers]
    results = {}
    cheap = [j for j in jobs if j[0] not in NMPC]
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        results.update(dict(pool.map(one, cheap)))
    for job in jobs:  # NMPC: one at a time, so their compute time (and the ladder) is not disturbed by each other
        if job[0] in NMPC:
            key, m = one(job)
            results[key] = m
    out = sys.stdout
    out.write("| realism | trajectory | speed | rate | controller | pos. error [m] | RMS [m] | psi error [deg] | peak theta [deg] | "
              "peak phi [deg] | CBF active | NMPC not solved on time | paper (hardware): pos. / psi / theta / phi |\n")
    out.write("|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    for job in jobs:
        c, t, s, r, realism = job[:5]
        m = results[job[:5]]
        paper = PAPER.get((c, t)) if s == 1.0 else None
        paper_text = f"{paper[0]:.4f} / {paper[1]:.2f} / {paper[2]:.2f} / {paper[3]:.2f}" if paper else ""
        ladder = m.get("solver_status")
        late = f"{100 * (1 - ladder.get('solved', 0) / max(1, sum(ladder.values()))):.1f} %" if ladder else ""
        cbf = f"{100 * m['cbf_active_fraction']:.1f} %" if c == "fbl-cbf" else ""
        out.write(f"| {realism} | {t} | x{s:g} | {r:g} Hz | {c} | {m['mean_position_error_m']:.4f} | {m['rms_position_error_m']:.4f} | "
                  f"{m['mean_yaw_error_deg']:.3f} | {m['peak_pitch_deg']:.2f} | {m['peak_roll_deg']:.2f} | "
                  f"{cbf} | {late} | {paper_text} |\n")


if __name__ == "__main__":
    main()
