#!/usr/bin/env python3
"""Identify, then re-fly: the table of docs/results.md section 10 (issue 22 item 4).

1. Fly `swing` and `sysid` in the lock-step simulator, lab realism (the plant off the controller's model by
   realism.mismatch and 0.014 N heavy; noisy, late mocap; a biased gyro; fan lag, the motor packet), and write their
   flight logs as `groundstation sim --log` does.
2. `identify` on those two logs (the estimate and the commands they hold; never the truth): every parameter.
3. Fly `helix` and `sawtooth` twice in the same lab: the controller with the nominal model, then with the fitted
   overlay, the plant being the same blimp both times (`sim --config OVERLAY --plant-config BASE`).

    python -m tools.identify_reflight [--out DIR] [--rate HZ] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from groundstation.analysis.identify import identify
from groundstation.analysis.identify_data import load_flight_data
from groundstation.analysis.identify_params import parse_components
from groundstation.analysis.sim import LockstepSimulator, SimOptions
from groundstation.commands.sim_cmd import write_sim_log
from groundstation.config import load_config
from groundstation.emulator.plant import plant_parameters
from tools.benchlib import machine


def fly(config, trajectory: str, rate: float, plant_vehicle=None, log: Path | None = None) -> dict:
    sim = LockstepSimulator(config, SimOptions(controller=config.controller.kind, trajectory=trajectory,  # type: ignore[arg-type]
                                               rate_hz=rate, realism="lab", plant_vehicle=plant_vehicle))
    result = sim.run()
    if log is not None:
        write_sim_log(str(log), config, result, sim)
    return result.metrics()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="where the logs and the overlay go (default: a temp dir)")
    ap.add_argument("--rate", type=float, default=100.0, help="control rate (Hz)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="reflight-"))
    out.mkdir(parents=True, exist_ok=True)
    base = load_config()
    t0 = time.perf_counter()
    logs = []
    for kind in ("swing", "sysid"):
        path = out / f"{kind}.mcap"
        fly(base, kind, args.rate, log=path)
        logs.append(load_flight_data(path))
    fitted = identify(base, parse_components(None), logs)
    overlay = out / "fitted.yaml"
    import yaml

    overlay.write_text(yaml.safe_dump({"vehicle": fitted.overlay}, sort_keys=False))
    refit = load_config([overlay])
    truth = plant_parameters(base.vehicle, base.realism)
    rows = []
    for kind in ("helix", "sawtooth"):
        nominal = fly(base, kind, args.rate)
        with_overlay = fly(refit, kind, args.rate, plant_vehicle=base.vehicle)
        rows.append({"trajectory": kind, "nominal": nominal, "overlay": with_overlay})
    report = {"machine": machine(), "wall_s": time.perf_counter() - t0, "rate_hz": args.rate,
              "parameters": fitted.as_dict()["parameters"], "warnings": fitted.warnings,
              "truth": {n: getattr(truth, n) for n in fitted.parameters}, "misfit": fitted.misfit,
              "reflight": [{"trajectory": r["trajectory"],
                            **{f"{k}_{m}": r[k][m] for k in ("nominal", "overlay")
                               for m in ("mean_position_error_m", "rms_position_error_m", "peak_roll_deg", "peak_pitch_deg")}}
                           for r in rows]}
    if args.json:
        print(json.dumps(report))
        return 0
    print(f"{machine()}; {report['wall_s']:.0f} s; logs and overlay in {out}")
    for name, p in report["parameters"].items():
        print(f"  {name:<16} fitted {p['value']}  +- {p['stderr']}  truth {report['truth'][name]}")
    for w in fitted.warnings:
        print(f"  warning: {w}")
    print("| trajectory | mean position error, nominal | with the overlay | RMS nominal | RMS overlay "
          "| peak roll/pitch nominal | overlay |")
    print("|---|---|---|---|---|---|---|")
    for r in report["reflight"]:
        print(f"| {r['trajectory']} | {r['nominal_mean_position_error_m']:.4f} m | {r['overlay_mean_position_error_m']:.4f} m | "
              f"{r['nominal_rms_position_error_m']:.4f} m | {r['overlay_rms_position_error_m']:.4f} m | "
              f"{r['nominal_peak_roll_deg']:.2f} / {r['nominal_peak_pitch_deg']:.2f} deg | "
              f"{r['overlay_peak_roll_deg']:.2f} / {r['overlay_peak_pitch_deg']:.2f} deg |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
