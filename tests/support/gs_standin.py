"""A stand-in ground station, run as its own process by the end-to-end tests (never imported by pytest).

    python tests/support/gs_standin.py --connect '["tcp/127.0.0.1:40123"]' --wrench 0.01 0 -0.02 0 --rate 100

Declares the ground station's liveliness token, waits for the bridge's command subscriber, prints READY and then
publishes commands at --rate until killed (or --duration): disarmed zeros for the first --disarmed-s (0.15 s), as
the station sends before it arms (the bridge holds an epoch's armed commands for bridge.epoch_hold_s, 0.1 s, after
its first arrival), then armed ones. --hold-after S: stop sending after S seconds but keep the session (and the
token) open.

--telemetry-hz HZ: also publish a telemetry message (groundstation.records.Telemetry, no state) at that rate, as a
flying station does for its dashboards.

--link FILE: the lab's link overlay (DIR/link.yaml): the session is mutual TLS as --role (default groundstation),
and, unless --no-sign, every command carries the bridge's session nonce (from its status, awaited before READY)
and the MAC under the blimp's command secret. --record FILE writes every payload sent (hex, one a line);
--replay FILE sends those payloads instead of new commands (a recorded stream played again). --withhold FILE, with
--hold-after S: the commands made after S seconds are written there instead of being sent (the tail a relaying
router holds back, to release it later with --replay).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import yaml

from firmware_bridge.shared.keys import blimp_keys
from firmware_bridge.shared.security import GROUNDSTATION, read_command_secret
from firmware_bridge.shared.session import open_session, wait_matching
from firmware_bridge.shared.settings import LinkSettings
from firmware_bridge.shared.typed_config import build
from firmware_bridge.shared.wire import CommandAuth, StopReason, decode_status, encode_command, new_epoch


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True, help="JSON list of endpoints")
    p.add_argument("--id", default="01")
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--wrench", type=float, nargs=4, default=[0.01, 0.0, -0.02, 0.0])
    p.add_argument("--duration", type=float, default=None)
    p.add_argument("--hold-after", type=float, default=None)
    p.add_argument("--disarmed-s", type=float, default=0.15, help="disarmed commands first, for this long")
    p.add_argument("--no-token", action="store_true")
    p.add_argument("--link", metavar="FILE", help="the lab's link overlay (link.yaml): TLS, and signed commands")
    p.add_argument("--role", default=GROUNDSTATION, help="the certificate to connect with (with --link)")
    p.add_argument("--no-sign", action="store_true", help="with --link: no nonce and no MAC in the commands")
    p.add_argument("--record", metavar="FILE")
    p.add_argument("--replay", metavar="FILE")
    p.add_argument("--withhold", metavar="FILE", help="with --hold-after: write the commands made after it here, unsent")
    p.add_argument("--telemetry-hz", type=float, default=0.0)
    args = p.parse_args()
    stop = {"flag": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__("flag", True))
    if args.link is None:  # the plain link of the tests that are not about security
        link = build(LinkSettings, {"security": "insecure"})
    else:
        link = build(LinkSettings, yaml.safe_load(Path(args.link).read_text())["link"])
    keys = blimp_keys(link, args.id)
    auth = None if args.link is None or args.no_sign else CommandAuth(read_command_secret(link, args.id), args.id)
    session = open_session(connect=json.loads(args.connect), link=link, role=args.role, blimps=[args.id])
    nonce = {"value": 0}
    status_sub = None
    if auth is not None:
        def on_status(sample) -> None:
            nonce["value"] = decode_status(sample.payload.to_bytes()).session_nonce

        status_sub = session.declare_subscriber(keys.status, on_status)
    record = open(args.record, "w") if args.record else None
    withhold = open(args.withhold, "w") if args.withhold and args.hold_after is not None else None
    replay = [bytes.fromhex(line) for line in Path(args.replay).read_text().split()] if args.replay else None
    try:
        if not args.no_token:
            token = session.liveliness().declare_token(keys.alive_groundstation)  # noqa: F841 (kept alive)
        pub = session.declare_publisher(keys.cmd, express=True)
        telemetry = session.declare_publisher(keys.telemetry) if args.telemetry_hz > 0 else None
        if telemetry is not None:  # imported before the first command, not in the loop: the import takes ~50 ms,
            # and on the loop's first turn it held the first command back 57-69 ms (then sent in a burst)
            from groundstation.records import Telemetry
        if not wait_matching(pub, 10.0):
            print("NO-MATCH", flush=True)
            return 1
        deadline = time.monotonic() + 10.0
        while auth is not None and not nonce["value"] and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.05)  # let the token reach the bridge before the first command
        print("READY", flush=True)
        epoch = new_epoch()
        period = 1.0 / args.rate
        t0 = time.monotonic()
        nxt = t0
        seq = 0
        next_telemetry = t0
        while not stop["flag"]:
            now = time.monotonic()
            if telemetry is not None and now >= next_telemetry:
                next_telemetry += 1.0 / args.telemetry_hz
                telemetry.put(Telemetry(seq=seq, t=now, blimp=args.id).to_wire())
            if args.duration is not None and now - t0 > args.duration:
                break
            sending = args.hold_after is None or now - t0 < args.hold_after
            if sending or withhold is not None:
                seq += 1
                if replay is not None:
                    if seq > len(replay):
                        break
                    payload = replay[seq - 1]
                else:
                    armed = now - t0 >= args.disarmed_s
                    payload = encode_command(seq, *(args.wrench if armed else (0.0,) * 4), armed=armed, epoch=epoch,
                                             nonce=nonce["value"], auth=auth,
                                             stop=StopReason.NONE if armed else StopReason.IDLE)
                if sending:
                    pub.put(payload)
                    if record is not None:
                        record.write(payload.hex() + "\n")
                elif withhold is not None:
                    withhold.write(payload.hex() + "\n")
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))
    finally:
        for f in (record, withhold):
            if f is not None:
                f.close()
        del status_sub
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
