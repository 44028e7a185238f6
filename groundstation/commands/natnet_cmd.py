"""`groundstation natnet decode [--json] FILE...` and `groundstation natnet listen`: tools for debugging a lab.

`decode` prints each packet file (one NatNet datagram per file, header included) decoded; the version
needed for frames and model definitions is `--natnet`, or else every supported version is tried and the
ones that decode strictly are reported. `listen` runs the real client and prints a summary once a second.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys


def register(sub: argparse._SubParsersAction) -> None:
    from groundstation.cli import add_config_arguments

    p = sub.add_parser("natnet", help="decode NatNet packet files or watch a live Motive stream")
    nsub = p.add_subparsers(dest="natnet_command", metavar="ACTION")
    nsub.required = True

    dec = nsub.add_parser("decode", help="print packet files decoded (one datagram per file)")
    dec.add_argument("files", nargs="+", metavar="FILE")
    dec.add_argument("--json", action="store_true", help="one JSON object per file, one per line")
    dec.add_argument("--natnet", metavar="VERSION", help="bitstream version (default: try 3.0 to 4.2)")
    dec.set_defaults(func=run_decode)

    lis = nsub.add_parser("listen", help="print a live summary of a stream (rate, latency, rigid bodies, drops)")
    add_config_arguments(lis)
    lis.add_argument("--unicast", action="store_true", help="connect in unicast (default: config natnet.transport)")
    lis.add_argument("--multicast", action="store_true", help="listen to multicast (default: config)")
    lis.add_argument("--server", metavar="IP", help="Motive's address (default: config natnet.server_address)")
    lis.add_argument("--command-port", type=int, help="Motive's command port (default: config)")
    lis.add_argument("--data-port", type=int, help="multicast data port (default: config)")
    lis.add_argument("--natnet", metavar="VERSION", help="force the bitstream version (default: from the server)")
    lis.add_argument("--rigid-body", help="name or id to follow (default: config natnet.rigid_body)")
    lis.add_argument("--interval", type=float, default=1.0, help="seconds between summaries (default 1)")
    lis.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    lis.add_argument("--json", action="store_true", help="one JSON object per summary")
    lis.set_defaults(func=run_listen)


# ------------------------------------------------------------------------------------------ decode
def jsonable(value):
    """Dataclasses, tuples, bytes and non-finite floats as JSON-friendly values."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, bytes):
        return value.hex()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def message_json(message, versions: list[str] | None = None) -> dict:
    """A decoded message as a dict: `message_id`, `message`, the fields; frames also get each rigid body's
    `quaternion` (x, y, z, w, wire order) and `tracking_valid`."""
    from groundstation.natnet.frame_data import FrameOfData

    out = {"message_id": int(message.message_id), "message": type(message).__name__}
    if versions is not None:
        out["natnet_versions"] = versions
    body = jsonable(message)
    if isinstance(message, FrameOfData):
        for rb_json, rb in zip(body["rigid_bodies"], message.rigid_bodies):
            rb_json["quaternion"] = rb_json.pop("orientation")
            rb_json["tracking_valid"] = rb.tracking_valid
    out.update(body)
    return out


def decode_file(data: bytes, forced: str | None):
    """(message, versions that decode it, or None if no version was needed); raises NatNetError."""
    from groundstation.natnet.codec import decode, peek_header
    from groundstation.natnet.wire import SUPPORTED_VERSIONS, MessageId, NatNetError, Version

    if forced:
        return decode(data, Version.parse(forced)), [forced]
    message_id, _ = peek_header(data)
    if message_id not in (MessageId.FRAMEOFDATA, MessageId.MODELDEF):
        return decode(data), None
    found, first, error = [], None, None
    for v in SUPPORTED_VERSIONS:
        try:
            m = decode(data, v)
        except NatNetError as exc:
            error = error or exc
            continue
        found.append(str(v))
        first = first or m
    if first is None:
        assert error is not None  # no version decoded it: each one raised
        raise error
    return first, found


def run_decode(args: argparse.Namespace) -> int:
    from groundstation.natnet.wire import NatNetError, Version

    if args.natnet:
        try:
            Version.parse(args.natnet)
        except ValueError as exc:
            print(f"groundstation natnet decode: {exc}", file=sys.stderr)
            return 2
    failed = 0
    for path in args.files:
        try:
            with open(path, "rb") as fh:
                data = fh.read()
            message, versions = decode_file(data, args.natnet)
        except (OSError, NatNetError) as exc:
            failed += 1
            if args.json:
                print(json.dumps({"file": path, "error": str(exc)}))
            else:
                print(f"{path}: {exc}", file=sys.stderr)
            continue
        if args.json:
            print(json.dumps({"file": path, **message_json(message, versions)}))
        else:
            print(f"{path}: {describe(message, versions)}")
    return 1 if failed else 0


def describe(message, versions: list[str] | None) -> str:
    """A few human lines about a message."""
    from groundstation.natnet.frame_data import FrameOfData
    from groundstation.natnet.modeldef import ModelDefinitions

    head = f"{type(message).__name__} (id {int(message.message_id)})"
    if versions:
        head += f", decodes as NatNet {', '.join(versions)}"
    if isinstance(message, FrameOfData):
        lines = [head, f"  frame {message.frame_number}, timestamp {message.timestamp:.6f} s, params 0x{message.params:02x}",
                 f"  stamps: mid-exposure {message.mid_exposure}, data received {message.data_received}, "
                 f"transmit {message.transmit} (transmit - mid-exposure = {message.transmit - message.mid_exposure} ticks)",
                 f"  {len(message.marker_sets)} marker sets, {len(message.other_markers)} other markers, "
                 f"{len(message.labeled_markers)} labeled markers, {len(message.skeletons)} skeletons, "
                 f"{len(message.assets)} assets, {len(message.force_plates)} force plates, {len(message.devices)} devices"]
        for rb in message.rigid_bodies:
            p, q = rb.position, rb.orientation
            lines.append(f"  rigid body {rb.id}: position ({p[0]:.5f}, {p[1]:.5f}, {p[2]:.5f}) m, quaternion xyzw "
                         f"({q[0]:.5f}, {q[1]:.5f}, {q[2]:.5f}, {q[3]:.5f}), mean error {rb.mean_error:.3g} m, "
                         f"{'tracked' if rb.tracking_valid else 'NOT tracked'}")
        return "\n".join(lines)
    if isinstance(message, ModelDefinitions):
        lines = [head]
        for d in message.descriptions:
            name = getattr(d, "name", "")
            ident = getattr(d, "id", None)
            extra = f" id {ident}" if ident is not None else ""
            lines.append(f"  {type(d).__name__} {name!r}{extra}")
        return "\n".join(lines)
    return f"{head}: " + ", ".join(f"{k}={v!r}" for k, v in jsonable(message).items())


# ------------------------------------------------------------------------------------------ listen
def run_listen(args: argparse.Namespace) -> int:
    import asyncio

    from groundstation.cli import config_from_args

    config = config_from_args(args)
    changes = {}
    if args.unicast:
        changes["transport"] = "unicast"
    if args.multicast:
        changes["transport"] = "multicast"
    if args.server:
        changes["server_address"] = args.server
    if args.command_port is not None:
        changes["command_port"] = args.command_port
    if args.data_port is not None:
        changes["data_port"] = args.data_port
    if args.natnet:
        changes["version"] = args.natnet
    settings = dataclasses.replace(config.natnet, **changes)
    try:
        return asyncio.run(_listen(settings, args))
    except KeyboardInterrupt:
        return 0


async def _listen(settings, args) -> int:
    import asyncio
    import time

    from groundstation.natnet.client import NatNetClient

    client = NatNetClient(settings, rigid_bodies=[args.rigid_body if args.rigid_body is not None else settings.rigid_body])
    try:
        await client.start()
    except OSError as exc:
        print(f"groundstation natnet listen: cannot open the sockets: {exc}", file=sys.stderr)
        return 1
    end = time.monotonic() + args.duration if args.duration else math.inf
    try:
        while time.monotonic() < end:
            await asyncio.sleep(max(0.05, min(args.interval, end - time.monotonic())))
            summary = listen_summary(client)
            print(json.dumps(summary) if args.json else format_summary(summary), flush=True)
    finally:
        await client.stop()
    return 0


def listen_summary(client) -> dict:
    """What `listen` prints: server, rate, latencies, clock, counters, every rigid body of the newest frame."""
    from firmware_bridge.shared.attitude import quat_to_euler

    st = client.stats
    info = client.server_info
    names = {}
    if client.model_definitions is not None:
        names = {rb.id: rb.name for rb in client.model_definitions.rigid_bodies}
    bodies = []
    frame = client.latest_frame
    if frame is not None:
        for rb in frame.rigid_bodies:
            q = client.frame.quaternion_to_ned(rb.orientation)
            e = quat_to_euler(q) if q is not None else (math.nan,) * 3
            bodies.append({"id": rb.id, "name": names.get(rb.id), "position_ned": client.frame.position_to_ned(rb.position),
                           "euler_deg": [math.degrees(a) for a in e], "tracking_valid": rb.tracking_valid,
                           "mean_error": rb.mean_error})
    return jsonable({
        "server": None if info is None else {"name": info.name, "natnet": str(info.version),
                                             "multicast": info.is_multicast, "hpc_frequency": info.hpc_frequency},
        "version": None if client.version is None else str(client.version),
        "frame_number": None if frame is None else frame.frame_number,
        "rate_hz": st.rate_hz(),
        "latency_ms": {"system": st.system_latency_s * 1e3, "network": st.network_latency_s * 1e3,
                       "total": st.total_latency_s * 1e3},
        "clock": {"converged": client.clock.converged, "rtt_min_ms": client.clock.rtt_min * 1e3,
                  "skew_ppm": client.clock.skew * 1e6, "samples": client.clock.samples},
        "counts": {k: getattr(st, k) for k in ("received", "accepted", "malformed", "superseded", "duplicates",
                                               "out_of_order", "missing", "waiting_version")},
        "selected": client.bodies[0].id, "tracking_valid": client.bodies[0].tracking_valid,
        "rigid_bodies": bodies, "last_error": st.last_error,
    })


def format_summary(s: dict) -> str:
    """One summary as a few terminal lines."""
    def ms(v):
        return f"{v:.2f}" if isinstance(v, float) else "-"

    server = s["server"]
    head = ("waiting for the server info" if server is None else
            f"{server['name']} NatNet {server['natnet']} {'multicast' if server['multicast'] else 'unicast'}")
    lat = s["latency_ms"]
    c = s["counts"]
    lines = [f"{head} | frame {s['frame_number']} | {s['rate_hz']:.1f} Hz | latency ms: system {ms(lat['system'])} "
             f"network {ms(lat['network'])} total {ms(lat['total'])} | clock {'synced' if s['clock']['converged'] else 'syncing'}"
             f" (min rtt {ms(s['clock']['rtt_min_ms'])} ms)",
             "  received {received}, accepted {accepted}, missing {missing}, malformed {malformed}, superseded {superseded}, "
             "duplicates {duplicates}, out of order {out_of_order}".format(**c)]
    for rb in s["rigid_bodies"]:
        p, e = rb["position_ned"], rb["euler_deg"]
        mark = "*" if rb["id"] == s["selected"] else " "
        lines.append(f" {mark}{rb['id']:>4} {rb['name'] or '':<12} NED ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}) m  "
                     f"rpy ({ms(e[0])}, {ms(e[1])}, {ms(e[2])}) deg  {'ok' if rb['tracking_valid'] else 'LOST'}")
    if s["last_error"]:
        lines.append(f"  last error: {s['last_error']}")
    return "\n".join(lines)
