"""Which checks run, in which order, on which evidence: `run_checks` (everything, or the quick subset that `fly`
runs before it arms), and `preflight_fleet` (the quick subset for every blimp of a fleet at once).

The NatNet probe (asyncio) and the Zenoh probe (a thread: Zenoh's calls block) run at the same time, so the
doctor takes about as long as the slower of the two: ~1.5 s when everything answers, its budget when something
does not (less for a refused command port).
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from groundstation.doctor.link_checks import BridgeCheck, CertificatesCheck, EndpointsCheck, LinkProbeCheck
from groundstation.doctor.natnet_checks import NATNET_CHECKS, NATNET_QUICK
from groundstation.doctor.probes import probe_natnet, probe_natnet_bodies, probe_zenoh
from groundstation.doctor.result import CheckResult, fail
from groundstation.doctor.system_checks import GovernorCheck, LoadCheck, RealtimeCheck, SchedulingCheck, WakeupCheck

DEFAULT_BUDGET_S = 3.0
LINK_PROBE_S = 1.0  # the full doctor listens to the bridge this long once it is found (not `fly`'s quick checks)


async def run_checks(config: Any, *, quick: bool = False, natnet: Any = None, session: Any = None,
                     budget_s: float = DEFAULT_BUDGET_S, connect: list[str] | None = None) -> list[CheckResult]:
    """Run the doctor's checks against `config` (a SystemConfig).

    `natnet` replaces config.natnet (fly --emulator passes the emulator's ports); `session` is an open Zenoh session
    to look for the bridge on (fly passes its own; otherwise one that only connects to link.groundstation.connect is
    opened and closed); `budget_s` bounds each probe. `quick`: the checks `fly` needs before arming (NatNet server,
    transport, frames, rigid body, up axis, bridge), which return as soon as they pass: a fleet of one's preflight.
    """
    settings = natnet if natnet is not None else config.natnet
    if quick:
        member = config if natnet is None else dataclasses.replace(config, natnet=settings)
        return (await _fleet_checks([member], settings, session, budget_s, connect=connect))[0]
    imu_required = _imu_required(config)
    loop = asyncio.get_running_loop()
    give_up = threading.Event()  # Motive already fails: the bridge's answer is still wanted, but not for the whole budget
    zenoh_task = loop.run_in_executor(None, lambda: probe_zenoh(config, session, budget_s, connect=connect,
                                                                imu_required=imu_required, give_up=give_up,
                                                                listen_s=LINK_PROBE_S))
    try:
        ev = await probe_natnet(settings, budget_s)
    except BaseException:
        give_up.set()
        await zenoh_task  # its session is closed before this returns
        raise
    if ev.server_info is None or ev.accepted == 0 or ev.sample is None:
        give_up.set()
    zev = await zenoh_task
    fence = config.safety.geofence
    ev.geofence = (tuple(fence.min_ned), tuple(fence.max_ned))
    h = config.link_health
    ep = config.link.groundstation
    return [*(check.run(ev) for check in NATNET_CHECKS),
            BridgeCheck(imu_required).run(zev, config.blimp.id),
            LinkProbeCheck(config.bridge.imu_rate_hz, config.bridge.status_rate_hz, h.min_receive_ratio,
                           h.max_gap_ms).run(zev),
            EndpointsCheck(connect if connect is not None else ep.connect, ep.listen).run(),
            CertificatesCheck(config.link, blimps=[config.blimp.id]).run(),
            RealtimeCheck(config.loop.realtime_priority).run(),
            LoadCheck().run(), GovernorCheck().run(), WakeupCheck().run(), SchedulingCheck().run()]


async def preflight_fleet(configs: Sequence[Any], *, natnet: Any = None, session: Any = None,
                          budget_s: float | None = None) -> list[list[CheckResult]]:
    """The quick subset, for `fly` before it arms, for a fleet (one blimp is a fleet of one; each blimp's member
    config, one Motive): one NatNet probe for every blimp's rigid body and every bridge looked for at the same time,
    so N blimps take about as long as one; waits up to `budget_s` (default safety.arm_timeout_s) for the pieces to
    come up and returns as soon as they pass; each blimp's quick checks, in the order of `configs`. `natnet`: the
    shared settings (fly --emulator's ports; rigid_body is each member's own). Never raises: a doctor bug is a
    failed line, not a crash."""
    first = configs[0]
    budget = first.safety.arm_timeout_s if budget_s is None else budget_s
    try:
        return await _fleet_checks(configs, natnet if natnet is not None else first.natnet, session, budget)
    except Exception as exc:
        return [[fail("doctor", f"the checks themselves failed: {type(exc).__name__}: {exc}", "report this bug")]
                for _ in configs]


async def _fleet_checks(configs: Sequence[Any], settings: Any, session: Any, budget_s: float,
                        connect: list[str] | None = None) -> list[list[CheckResult]]:
    loop = asyncio.get_running_loop()
    give_up = threading.Event()  # Motive already fails: the bridges' answers are still wanted, not for the whole budget
    # One thread per bridge: each Zenoh probe blocks in its own calls (the default executor has ~cores + 4 threads,
    # which would look for 16 bridges in batches).
    with ThreadPoolExecutor(max_workers=len(configs), thread_name_prefix="doctor-bridge") as pool:
        zenoh_tasks = [loop.run_in_executor(pool, functools.partial(
            probe_zenoh, c, session, budget_s, connect=connect, imu_required=_imu_required(c), give_up=give_up))
            for c in configs]
        try:
            bodies = await probe_natnet_bodies(settings, [c.natnet.rigid_body for c in configs], budget_s, want_rate=False)
        except BaseException:
            give_up.set()
            await asyncio.gather(*zenoh_tasks, return_exceptions=True)  # their sessions are closed before this returns
            raise
        if bodies[0].server_info is None or bodies[0].accepted == 0 or any(ev.sample is None for ev in bodies):
            give_up.set()
        bridges = await asyncio.gather(*zenoh_tasks)
    results = []
    for config, ev, zev in zip(configs, bodies, bridges):
        fence = config.safety.geofence
        ev.geofence = (tuple(fence.min_ned), tuple(fence.max_ned))
        results.append([*(check.run(ev) for check in NATNET_QUICK),
                        BridgeCheck(_imu_required(config)).run(zev, config.blimp.id)])
    return results


def _imu_required(config: Any) -> bool:
    return config.safety.imu_stale_s is not None and config.bridge.imu_enabled


def run_doctor(config: Any, *, quick: bool = False, budget_s: float = DEFAULT_BUDGET_S) -> tuple[list[CheckResult], float]:
    """`groundstation doctor`: (results, seconds taken)."""
    t0 = time.monotonic()
    results = asyncio.run(run_checks(config, quick=quick, budget_s=budget_s))
    return results, time.monotonic() - t0
