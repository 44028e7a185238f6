"""`groundstation emulate mocap|gondola|lab`: run one piece of the lab emulator, or all of it, on its own."""

from __future__ import annotations

import argparse

from groundstation.cli import add_config_arguments, config_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulate", help="run a piece of the lab emulator on its own (127.0.0.1 only)")
    esub = p.add_subparsers(dest="emulate_command", metavar="PIECE")
    esub.required = True

    mocap = esub.add_parser("mocap", help="a Motive (NatNet) server streaming a scripted pose")
    add_config_arguments(mocap)
    mocap.add_argument("--natnet", choices=["3.0", "3.1", "4.0", "4.1", "4.2"], help="bitstream version (default: config)")
    mocap.add_argument("--rate", type=float, help="frame rate in Hz, up to 360 (default: config realism.mocap_rate_hz)")
    mocap.add_argument("--unicast", action="store_true", help="unicast to connected clients instead of multicast")
    mocap.add_argument("--command-port", type=int, help="command port (default: config)")
    mocap.add_argument("--data-port", type=int, help="data port (default: config)")
    mocap.add_argument("--path", choices=["hover", "circle"], default="circle", help="scripted pose to stream")
    mocap.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    mocap.set_defaults(func=_run_mocap)

    gondola = esub.add_parser("gondola", help="the motor board and BNO055 on pseudo-terminals")
    add_config_arguments(gondola)
    gondola.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    gondola.add_argument("--motion", choices=["rest", "yaw"], default="rest",
                         help="what the emulated BNO055 senses: a level blimp at rest, or a slow turn (10 deg/s)")
    gondola.add_argument("--link-dir", metavar="DIR",
                         help="put the device symlinks DIR/motor and DIR/imu here (default: a new temporary directory)")
    gondola.add_argument("--print-interval", type=float, default=0.5, metavar="S",
                         help="print the wrench the fans make at most this often, when it changes (default 0.5 s)")
    gondola.set_defaults(func=_run_gondola)

    lab = esub.add_parser("lab", help="the whole lab emulator: N blimps' physics, one Motive stream, a gondola per blimp")
    add_config_arguments(lab)
    lab.add_argument("--blimps", type=int, metavar="N",
                     help="emulate N blimps (ids 01..N, rigid bodies blimp-01..N; default: the configured blimp)")
    lab.add_argument("--formation", choices=["line", "grid", "circle"],
                     help="where the blimps start, around emulator.start_ned (default: config fleet.formation)")
    lab.add_argument("--connect", action="append", metavar="ENDPOINT",
                     help="publish each blimp's true state over Zenoh through this endpoint (repeatable)")
    lab.add_argument("--listen", action="append", metavar="ENDPOINT",
                     help="publish the true states on a Zenoh session listening here, e.g. tcp/127.0.0.1:7447")
    lab.add_argument("--command-port", type=int, help="NatNet command port (default: config; 0 picks one)")
    lab.add_argument("--data-port", type=int, help="NatNet data port (default: config)")
    lab.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    lab.set_defaults(func=_run_lab)


def _run_mocap(args: argparse.Namespace) -> int:
    from groundstation.emulator.motive import run_cli

    return run_cli(args, config_from_args(args))


def _run_gondola(args: argparse.Namespace) -> int:
    from groundstation.emulator.gondola import run_cli

    return run_cli(args, config_from_args(args))


def _run_lab(args: argparse.Namespace) -> int:
    from groundstation.emulator.lab import run_cli

    return run_cli(args, config_from_args(args))
