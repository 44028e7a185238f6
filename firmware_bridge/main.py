"""`firmware-bridge`: the bridge on the blimp's Raspberry Pi (see firmware_bridge/bridge.py and docs/bridge.md).

    firmware-bridge --config /etc/blimp/gt-mab.yaml
    firmware-bridge --config config/gt-mab.yaml --motor-port /dev/pts/5 --imu-port /dev/pts/6 \\
        --listen tcp/127.0.0.1:0 --print-locators          # against `groundstation emulate gondola`

    firmware-bridge --config /etc/blimp/gt-mab.yaml --stop-fans   # the all-off packet, then exit (after a crash)

Exit status: 0 after SIGINT/SIGTERM, 2 for a configuration error (a missing or bad key, an expired certificate, a
plain tcp/ endpoint without `link.security: insecure` included), 1 if the Zenoh session cannot be opened (or,
with --stop-fans, the motor port cannot be written).
Serial and IMU failures never end the process: they are retried and reported in blimp/<id>/bridge/status.

Zenoh's own (Rust) log goes to stderr, at `RUST_LOG` or else `firmware_bridge.shared.session.ZENOH_LOG_DEFAULT`:
warnings, which include one line per refused TLS handshake (no certificate, another CA, expired, plain TCP) and little
else.
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import resource
import signal
import sys
import threading
import time

from firmware_bridge.shared.scheduling import SchedulingError, apply_scheduling
from firmware_bridge.shared.typed_config import ConfigError, merge, parse_assignment


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="firmware-bridge", description=__doc__.splitlines()[0])
    p.add_argument("--config", action="append", default=[], metavar="FILE",
                   help="system config YAML (repeatable, merged in order); only blimp/link/actuators/bridge are read")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override one option, e.g. --set bridge.command_timeout_s=0.2 (repeatable)")
    p.add_argument("--id", help="blimp id (overrides blimp.id)")
    p.add_argument("--motor-port", metavar="DEV", help="motor-board serial device (overrides bridge.motor_port)")
    p.add_argument("--imu-port", metavar="DEV", help="BNO055 serial device (overrides bridge.imu_port)")
    p.add_argument("--no-imu", action="store_true", help="do not drive the BNO055 (motor bridge only)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:0 (repeatable; replaces link.bridge.listen)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable; replaces link.bridge.connect)")
    p.add_argument("--print-locators", action="store_true",
                   help="print 'LOCATORS [..]' (the real listening endpoints, JSON) on stdout once the session is open")
    p.add_argument("--stats-on-exit", action="store_true",
                   help="print 'STATS {..}' (JSON: latency, counters, CPU time) on stdout at shutdown")
    p.add_argument("--realtime", type=int, metavar="PRIO",
                   help="SCHED_FIFO priority of every thread of the bridge (overrides bridge.realtime_priority; by default "
                        "the bridge takes bridge.realtime_priority when the kernel allows it: bridge.realtime)")
    p.add_argument("--stop-fans", action="store_true",
                   help="write the all-off packet to the motor port and exit (the systemd unit's ExecStopPost)")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s firmware-bridge %(levelname)s %(message)s")
    from firmware_bridge.config import load_bridge_config

    try:
        overrides: dict = {}
        for text in args.overrides:
            overrides = merge(overrides, parse_assignment(text, example="bridge.command_timeout_s=0.2"))
        if args.id:
            overrides = merge(overrides, {"blimp": {"id": args.id}})
        config = load_bridge_config(args.config, overrides)
    except ConfigError as exc:
        print(f"firmware-bridge: configuration error: {exc}", file=sys.stderr)
        return 2

    if args.stop_fans:  # before anything else is imported: this runs after a crash, as fast as it can
        from firmware_bridge.stop_fans import stop_fans

        return stop_fans(config, args.motor_port)

    from firmware_bridge.bridge import Bridge
    from firmware_bridge.shared.security import SecurityError
    from firmware_bridge.shared.session import route_zenoh_log

    log = logging.getLogger("firmware_bridge")
    out = route_zenoh_log()
    if config.link.security == "insecure":
        log.warning("link.security is insecure: plain tcp/, no access control, commands not authenticated; any peer on "
                    "the network can fly this blimp (flagged in every status; docs/security.md)")
    # Several threads share the GIL (command callback, re-send/watchdog, IMU, Zenoh's own): hand it over after
    # at most 0.5 ms instead of 5 ms, so a command never waits long behind another thread's Python work.
    sys.setswitchinterval(0.0005)
    b = config.bridge
    try:  # before the Zenoh runtime and our threads start: they inherit it
        apply_scheduling(b.realtime, args.realtime if args.realtime is not None else b.realtime_priority, b.cpu_affinity,
                         who="firmware-bridge")
    except SchedulingError as exc:
        print(f"firmware-bridge: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    bridge = Bridge(
        config, motor_port=args.motor_port, imu_port=args.imu_port, listen=args.listen, connect=args.connect,
        imu_enabled=False if args.no_imu else None, admin=args.print_locators,
    )

    def on_signal(signum, _frame) -> None:
        log.info("signal %d: shutting down", signum)
        stop.set()
        bridge.stop()  # also ends a wait for the router (link.topology: router) in bridge.start()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    t_start = time.monotonic()
    try:
        try:
            bridge.start()
        except SecurityError as exc:  # a missing or bad key, an expired certificate, a plain endpoint
            print(f"firmware-bridge: refusing to start: {exc}", file=sys.stderr)
            return 2
        except Exception as exc:  # zenoh.ZError for a bad endpoint, a port in use, ...
            print(f"firmware-bridge: cannot start: {exc}", file=sys.stderr)
            return 1
        session = bridge.session
        if session is None:  # a signal came while it waited for the router
            return 0
        if args.print_locators:
            from firmware_bridge.shared.session import own_locators

            print("LOCATORS " + json.dumps(own_locators(session)), file=out, flush=True)
        # Everything built so far lives until exit: keep the collector from rescanning it in full collections,
        # which stall the command path for tens of ms (measured on the ground station; groundstation/gc_pauses.py).
        gc.collect()
        gc.freeze()
        print("READY", file=out, flush=True)
        while not stop.wait(0.2):
            pass
    finally:
        bridge.close()
        if args.stats_on_exit:
            ru = resource.getrusage(resource.RUSAGE_SELF)
            snap = bridge.snapshot()
            stats = {
                "latency": bridge.latency_summary(),
                "cpu_s": ru.ru_utime + ru.ru_stime,
                "wall_s": time.monotonic() - t_start,
                "max_rss_kb": ru.ru_maxrss,
                "received": snap.received,
                "accepted": snap.accepted,
                "rejected": list(snap.rejected),
                "trips": list(snap.trips),
                "packets_written": snap.packets_written,
                "serial_errors": snap.serial_errors,
                "imu_samples": snap.imu_samples,
                "imu_errors": snap.imu_errors,
                "links": list(snap.links),
                "insecure": snap.insecure,
            }
            print("STATS " + json.dumps(stats), file=out, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
