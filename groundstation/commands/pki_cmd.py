"""`groundstation pki init DIR | add-blimp ID | add-operator NAME | add-router | renew NAME | show`: the lab's keys
(docs/security.md).

    groundstation pki init lab-pki --blimps 01,02 [--operators alice,bob]
                                   # CA, groundstation, dashboard, router, operator-lab (or one per name given),
                                   # bridge-01/02, secrets, link.yaml
    groundstation pki add-blimp 03 --dir lab-pki
    groundstation pki add-operator carol --dir lab-pki    # operator-carol, and carol in link.yaml's link.operators
    groundstation pki add-router --dir lab-pki [--host 10.0.0.1]   # a directory made before routers
    groundstation pki renew bridge-01 --dir lab-pki [--secret]
    groundstation pki show --dir lab-pki                  # names and expiry; exit status 1 if anything is wrong

Every sub-command that writes files is a `Step` (its arguments, what it does, what it says) run by `run_step`.
The directory of add-blimp / add-operator / add-router / renew / show is --dir, else the directory of `link.tls.ca`
in --config (so `--config lab-pki/link.yaml` works), else ./pki.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Step:
    """One sub-command that writes files: its arguments, what it does to the directory and what it then says."""

    name: str
    help: str
    make: Callable[[Any, argparse.Namespace], list[Path]]  # (LabPki, args) -> the files written
    done: Callable[[Any, argparse.Namespace], str]  # the line before the list of files
    arguments: Callable[[argparse.ArgumentParser], object] = lambda p: None
    after: Callable[[Any], str] | None = None  # a line after the list


def _init(pki, args: argparse.Namespace) -> list[Path]:
    from groundstation.cli import config_from_args
    from groundstation.security.pki import DEFAULT_OPERATOR, parse_blimps, parse_operators

    config = config_from_args(args)
    args.blimp_ids = parse_blimps(args.blimps) if args.blimps else [config.blimp.id]
    operators = parse_operators(args.operators) if args.operators else [DEFAULT_OPERATOR]
    return pki.init(args.blimp_ids, operators=operators, link=config.link, hosts=args.host, **_days(args))


def _renew(pki, args: argparse.Namespace) -> list[Path]:
    return [p for name in args.names for p in pki.renew(name, secret=args.secret, hosts=args.host, **_days(args))]


def _init_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("directory", metavar="DIR")
    p.add_argument("--blimps", metavar="ID,ID,...", help="blimp ids, comma-separated (default: config blimp.id)")
    p.add_argument("--operators", metavar="NAME,NAME,...",
                   help="the operators (certificates operator-<name>: may arm, disarm, land, reset), comma-separated "
                        "(default: lab)")


def _renew_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("names", nargs="+", metavar="NAME",
                   help="groundstation, dashboard, operator-<name>, emulator, router or bridge-<id>")
    p.add_argument("--secret", action="store_true", help="bridge-<id>: also a new command secret for that blimp")


STEPS = (
    Step("init", "create a lab PKI in DIR and DIR/link.yaml (the config overlay for every process)", _init,
         lambda pki, a: f"lab PKI in {pki.directory} (blimps {', '.join(a.blimp_ids)}; operators "
                        f"{', '.join(pki.operators())}):",
         _init_arguments,
         lambda pki: f"use it with --config {pki.overlay} (groundstation fly / dashboard, firmware-bridge); keep "
                     f"{pki.path('ca', '.key')} off the lab network once the lab is set up (docs/security.md)"),
    Step("add-blimp", "a certificate and a command secret for one more blimp",
         lambda pki, a: pki.add_blimp(a.blimp_id, hosts=a.host, **_days(a)),
         lambda pki, a: f"blimp {a.blimp_id} added to {pki.directory}:",
         lambda p: p.add_argument("blimp_id", metavar="ID")),
    Step("add-operator", "a certificate for one more operator (operator-NAME: may arm, disarm, land and reset)",
         lambda pki, a: pki.add_operator(a.name, hosts=a.host, **_days(a)),
         lambda pki, a: f"operator {a.name} added to {pki.directory} (its dashboard: groundstation dashboard "
                        f"--operator {a.name}):",
         lambda p: p.add_argument("name", metavar="NAME"),
         lambda pki: "link.operators in link.yaml names them: copy it to the router's machine and restart the station"),
    Step("add-router", "the router's certificate (pki init makes it; this is for an older directory)",
         lambda pki, a: pki.add_router(hosts=a.host, **_days(a)),
         lambda pki, a: f"router added to {pki.directory} (copy ca.pem, router.pem/.key and link.yaml to the router's "
                        "machine):"),
    Step("renew", "a new key and certificate for a role (same name, same CA)", _renew,
         lambda pki, a: f"renewed in {pki.directory} (restart the processes that use them):", _renew_arguments),
)


def register(sub: argparse._SubParsersAction) -> None:
    from groundstation.cli import add_config_arguments

    p = sub.add_parser("pki", help="the lab's keys: a CA, one certificate per role, operator and blimp, command secrets")
    psub = p.add_subparsers(dest="pki_command", metavar="ACTION")
    psub.required = True
    for step in STEPS:
        sp = psub.add_parser(step.name, help=step.help)
        step.arguments(sp)
        sp.add_argument("--days", type=int, default=None, help="validity of the new certificates in days (default 397)")
        sp.add_argument("--host", action="append", default=[], metavar="ADDR",
                        help="an extra subjectAltName (IP or DNS name) for the new certificates (repeatable; only needed "
                             "with link.tls.verify_name)")
        if step.name != "init":  # init's directory is its argument
            sp.add_argument("--dir", metavar="DIR", help="the lab PKI directory")
        add_config_arguments(sp)
        sp.set_defaults(func=lambda args, step=step: run_step(step, args))
    show = psub.add_parser("show", help="every certificate with its name and expiry (exit status 1 if one is not usable)")
    show.add_argument("--dir", metavar="DIR", help="the lab PKI directory")
    add_config_arguments(show)
    show.set_defaults(func=run_show)


def _directory(args: argparse.Namespace) -> Path:
    if getattr(args, "directory", None):
        return Path(args.directory)
    if args.dir:
        return Path(args.dir)
    from groundstation.cli import config_from_args

    ca = config_from_args(args).link.tls.ca
    return Path(ca).parent if ca else Path("pki")


def _days(args: argparse.Namespace) -> dict:
    return {} if args.days is None else {"days": args.days}


def run_step(step: Step, args: argparse.Namespace) -> int:
    """Do `step` on the directory; print what was written (exit 0), or the reason it was not (exit 1)."""
    from groundstation.security.pki import LabPki, PkiError

    try:
        pki = LabPki(_directory(args))
        written = step.make(pki, args)
    except (PkiError, OSError) as exc:
        print(f"groundstation pki {step.name}: {exc}", file=sys.stderr)
        return 1
    print(step.done(pki, args))
    for path in written:
        private = path.suffix in (".key", ".secret")
        print(f"  {path}{'  (0600)' if private else ''}")
    if step.after is not None:
        print(step.after(pki))
    return 0


def run_show(args: argparse.Namespace) -> int:
    import datetime as dt

    from groundstation.security.pki import LabPki, PkiError

    pki = LabPki(_directory(args))
    try:
        certs = pki.certificates()
    except (PkiError, OSError, ValueError) as exc:
        print(f"groundstation pki show: {exc}", file=sys.stderr)
        return 1
    now = dt.datetime.now(dt.UTC)
    print(f"lab PKI {pki.directory}")
    print(f"{'name':<16} {'common name':<26} {'valid from':<17} {'valid until':<17} {'days left':>9}  state")
    bad = 0
    for c in certs:
        problem = c.problem(now)
        bad += problem is not None
        print(f"{c.name:<16} {c.common_name:<26} {c.not_before:%Y-%m-%d %H:%M} {c.not_after:%Y-%m-%d %H:%M} "
              f"{c.days_left(now):9.0f}  {problem or 'ok'}")
    for blimp_id in pki.blimps():
        path = pki.secret_path(blimp_id)
        if not path.exists():
            state = "MISSING"
            bad += 1
        elif path.stat().st_mode & 0o077:
            state = "READABLE BY OTHERS"
            bad += 1
        else:
            state = "ok (0600)"
        print(f"command secret of blimp {blimp_id}: {path.name}  {state}")
    ca_key = pki.path("ca", ".key")
    print(f"CA key: {ca_key if ca_key.exists() else 'not here (new certificates need it)'}")
    print(f"overlay: {pki.overlay if pki.overlay.exists() else 'MISSING (groundstation pki init writes it)'}")
    return 1 if bad else 0
