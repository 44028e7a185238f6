"""The emulated bridges of a big fleet in one process (`emulator.bridges: hub`): the real bridge code, one
`firmware_bridge.bridge.Bridge` per blimp, as the gondola hub serves N boards from one thread.

Each bridge is what a `firmware-bridge --id <id>` process would be: its own configuration (blimp.id set), so its own
keys (blimp/<id>/...), command secret and certificate on a secured link; its own Zenoh session, and so its own
liveliness token and session nonce; its own threads (motor, imu). What the hub shares is the interpreter: one
process instead of N, which on a 2-vCPU machine is what lets 16 blimps fly (N interpreters, N Zenoh runtimes and
their threads compete with the station; docs/results.md section 9). What it gives up: one bridge can no longer be
killed alone, and a crash of the process takes every blimp's bridge (the station then lands them all: their tokens
go).

    code = serve_hub(config_path, [HubBlimp("01", motor, imu), ...], connect=["quic/127.0.0.1:7447"], stop=event)

`serve_hub` starts the bridges one after the other (a bridge that cannot start is logged and left out; the others
fly), prints READY, waits for `stop`, and closes every bridge (zeros first, its Zenoh session last) on every path.
"""

from __future__ import annotations

import gc
import logging
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from firmware_bridge.bridge import Bridge
from firmware_bridge.config import load_bridge_config
from firmware_bridge.shared.scheduling import SchedulingError, apply_scheduling
from firmware_bridge.shared.session import route_zenoh_log
from groundstation.realtime.blas_threads import single_threaded_blas

log = logging.getLogger("firmware_bridge.hub")


@dataclass(frozen=True)
class HubBlimp:
    """One blimp the hub serves: its id and its gondola's pseudo-terminals."""

    id: str
    motor_port: str
    imu_port: str


def build_bridges(config_path: Path, blimps: Sequence[HubBlimp], connect: Sequence[str], listen: Sequence[str]) -> list[Bridge]:
    """One Bridge per blimp, each from the config file with its own blimp.id (raises ConfigError naming the key)."""
    bridges = []
    for b in blimps:
        config = load_bridge_config([config_path], {"blimp": {"id": b.id}})
        bridges.append(Bridge(config, motor_port=b.motor_port, imu_port=b.imu_port, listen=list(listen),
                              connect=list(connect)))
    return bridges


def start_bridges(bridges: Sequence[Bridge], stop: threading.Event) -> list[Bridge]:
    """Start each bridge; returns those that started (one that cannot is logged and closed: the others fly)."""
    started = []
    for bridge in bridges:
        if stop.is_set():
            break
        try:
            bridge.start()
        except Exception as exc:  # a missing key, a bad endpoint: that blimp's bridge only
            log.error("bridge %s cannot start: %s", bridge.config.blimp.id, exc)
            bridge.close()
            continue
        started.append(bridge)
    return started


def _stop_all_on(stop: threading.Event, bridges: Sequence[Bridge]) -> None:
    stop.wait()
    for bridge in bridges:
        bridge.stop()


def serve_hub(config_path: Path, blimps: Sequence[HubBlimp], connect: Sequence[str], stop: threading.Event,
              listen: Sequence[str] = ()) -> int:
    """Run the blimps' bridges until `stop` is set; 0 when every bridge started, 1 when some could not, 2 on a
    configuration error (then none started)."""
    from firmware_bridge.shared.typed_config import ConfigError

    try:
        bridges = build_bridges(config_path, blimps, connect, listen)
    except ConfigError as exc:
        print(f"bridge hub: configuration error: {exc}", file=sys.stderr)
        return 2
    # As firmware-bridge does: many threads share the GIL (here N bridges' worth), so hand it over after 0.5 ms.
    sys.setswitchinterval(0.0005)
    settings = bridges[0].settings if bridges else None
    try:  # every bridge reads the same file: one process, one policy, applied before any thread starts
        if settings is not None:
            apply_scheduling(settings.realtime, settings.realtime_priority, settings.cpu_affinity, who="bridge hub")
            single_threaded_blas()
    except SchedulingError as exc:
        print(f"bridge hub: {exc}", file=sys.stderr)
        return 2
    route_zenoh_log()
    started: list[Bridge] = []
    # A bridge through a router (link.topology: router) waits in start() until the router answers: stop ends that wait
    threading.Thread(target=_stop_all_on, args=(stop, bridges), name="hub-stop", daemon=True).start()
    try:
        started = start_bridges(bridges, stop)
        gc.collect()
        gc.freeze()  # as firmware-bridge: what lives until exit stays out of full collections
        print(f"READY {len(started)}/{len(bridges)}", flush=True)
        while not stop.wait(0.2):
            pass
    finally:
        for bridge in bridges:  # zeros, then each session closed; close() is safe on one that never started
            bridge.close()
    return 0 if len(started) == len(bridges) else 1
