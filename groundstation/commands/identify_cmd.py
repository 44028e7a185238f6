"""`groundstation identify LOG...`: fit the model's parameters to flight logs (docs/identification.md)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from groundstation.cli import add_config_arguments, config_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("identify", help="fit the model's parameters to flight logs (output error, multiple shooting)")
    add_config_arguments(p)
    p.add_argument("logs", nargs="+", metavar="LOG", help="flight logs (MCAP) or the paper's CSV logs to fit")
    p.add_argument("--params", metavar="NAMES", default=None,
                   help="comma-separated vehicle parameters to fit (default: r_z_gb, damping_linear, damping_angular, "
                        "added_mass, inertia, net_weight_n); one axis as e.g. damping_linear.z")
    p.add_argument("--validate", action="append", default=[], metavar="LOG",
                   help="a log only to judge the fit on, never fitted (repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plots", metavar="DIR", help="write figures of the held-out segments (logged, nominal, fitted)")
    p.add_argument("--write", metavar="OVERLAY.yaml", help="write the fitted vehicle parameters as a config overlay")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from groundstation.analysis.identify import IdentifyError, identify
    from groundstation.analysis.identify_data import IdentifyDataError, load_flight_data
    from groundstation.analysis.identify_params import ParameterError, parse_components

    config = config_from_args(args)
    try:
        components = parse_components(args.params.split(",") if args.params else None)
        fit_logs = [load_flight_data(p) for p in args.logs]
        validate_logs = [load_flight_data(p) for p in args.validate]
        result = identify(config, components, fit_logs, validate_logs)
    except (IdentifyDataError, ParameterError, IdentifyError) as exc:
        print(f"groundstation identify: {exc}", file=sys.stderr)
        return 2
    if args.write:
        write_overlay(args.write, result.overlay, result.logs)
    if args.plots:
        from groundstation.analysis.identify_plots import write_plots

        write_plots(result, Path(args.plots))
    if args.json:
        out = result.as_dict()
        out["overlay_path"] = args.write
        print(json.dumps(out))
    else:
        print_result(result, args.write)
    return 0


def write_overlay(path: str, vehicle: dict, logs: list[str]) -> None:
    """A config file holding only the fitted `vehicle` keys: `--config base.yaml --config OVERLAY.yaml`."""
    import yaml

    header = "# Fitted by `groundstation identify` from: " + ", ".join(logs) + "\n"
    Path(path).write_text(header + yaml.safe_dump({"vehicle": vehicle}, sort_keys=False))


def _fmt(value, stderr) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v, s) for v, s in zip(value, stderr)) + "]"
    return f"{value:.5g}" + (f" +- {stderr:.2g}" if stderr is not None else " (not fitted)")


def print_result(result, overlay_path: str | None) -> None:
    """The terminal summary: parameters, held-out misfits, warnings."""
    seg = result.segments
    print(f"Fitted {', '.join(result.components)} on {seg['fitted']} segments of {seg['length_s']:g} s "
          f"({seg['held_out']} held out) from {len(result.logs)} log(s) in {result.wall_time_s:.1f} s")
    for name, p in result.parameters.items():
        print(f"  {name:<16} {_fmt(p.value, p.stderr)}   (nominal {p.nominal})")
    m = result.misfit
    if m.get("held_out_segments"):
        print(f"Held-out misfit (RMS over {m['held_out_segments']} segments):")
        print(f"  {'':<18} {'position m':>11} {'roll/pitch deg':>15} {'+ yaw deg':>10} {'velocity m/s':>13} "
              f"{'rates deg/s':>12} {'weighted':>9}")
        for key, label in (("hold_first_state", "hold first state"), ("before", "nominal model"), ("after", "fitted model")):
            g = m[key]
            print(f"  {label:<18} {g['position_m']:11.4f} {g['roll_pitch_deg']:15.3f} {g['attitude_deg']:10.3f} "
                  f"{g['velocity_mps']:13.4f} {g['rate_dps']:12.3f} {g['weighted_rms']:9.3f}")
        print(f"  fitted vs nominal: {100 * m['improvement']:.0f} % closer (weighted)")
    else:
        print("No held-out segments: the misfit is not judged (give longer logs or --validate LOG).")
    for w in result.warnings:
        print(f"warning: {w}")
    if overlay_path:
        print(f"Overlay written to {overlay_path} (fly / sim / analyze --config {overlay_path})")
