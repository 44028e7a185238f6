"""The lab emulator: the blimps' physics, Motive and the gondolas, in real time, in one process.

What it replaces is only hardware: the plants (RK4 at `emulator.physics_rate_hz`, `lab` realism by default),
OptiTrack Motive (a NatNet server on 127.0.0.1 whose pose sources are the plants), and each blimp's gondola: its
motor board and BNO055 on two pseudo-terminals of its own (a real `firmware-bridge` per blimp opens them). Every
physics step reads the wrench each blimp's emulated fans make (with their lag) and integrates all blimps at once
(`BatchPlant`); the NatNet server and the BNO055s sample the plants' recent history. Each blimp's true state is
published on its own `blimp/<id>/emulator/truth` for estimator-error measurements.

The fleet is a list of `FleetMember`s (groundstation/fleet.py: `fleet_members(config, count)`); without one it is
the configuration's single blimp, exactly as before the fleet existed. Blimp i starts at its formation slot plus
`emulator.start_ned`, heading `emulator.start_yaw_deg`, held there at rest until its fans are first commanded
(`emulator.held_until_armed`: as a hand holds a real blimp until its station arms it); its rigid body is in
every NatNet frame under the name and id `rigid_bodies()` gives it. What is shared is what a lab shares: one
physics loop, one Motive stream (so the frame faults drop_frames, freeze and garbage hit every blimp), one serving
thread for all gondolas; what is a blimp's own is its plant row, its ptys, its truth key, its IMU noise seed, and
the faults that name it (tracking_lost, imu_silent with `blimp: <id>`).

Run it as a child of `groundstation fly --emulator` (`lab_process_main`, started with multiprocessing spawn: it
reports its pty paths and ports on a pipe, takes "flight started" / "stop" messages, and exits when its parent
goes away), or alone: `groundstation emulate lab [--blimps N]`.

Scripted faults (`emulator.faults`) count from the flight's start when the parent says when that is, else from
the emulator's start.
"""

from __future__ import annotations

import asyncio
import bisect
import dataclasses
import functools
import logging
import math
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from firmware_bridge.shared.attitude import euler_to_quat
from firmware_bridge.shared.motor_packet import MotorPacket
from firmware_bridge.shared.scheduling import apply_scheduling
from groundstation.config import STATION_FAULTS, MotiveEmulatorSettings, SystemConfig
from groundstation.emulator.bno055 import ImuTruth
from groundstation.emulator.gondola import Gondola, GondolaHub
from groundstation.emulator.lab_info import LabBlimp, LabInfo, LabThreads, NatNetEndpoint
from groundstation.emulator.motive import EmulatedBody, MocapPose, MotiveEmulator
from groundstation.emulator.plant import BatchPlant
from groundstation.fleet import FleetMember, fleet_members, member_config
from groundstation.realtime.blas_threads import single_threaded_blas
from groundstation.realtime.gc_pauses import freeze_startup_objects
from groundstation.realtime.latency_histogram import LatencyHistogram
from groundstation.records import TruthRecord

if TYPE_CHECKING:
    import zenoh  # imported at run time only when a Zenoh session is opened (_open_zenoh)

log = logging.getLogger(__name__)
HISTORY_S = 0.25  # how far back the pose sources can look (Motive samples ~5 ms after exposure)
# Frames the Motive emulator keeps of what it sent (MotiveEmulator.history, its default 2048: tests of the emulator
# read it). Nobody reads the lab's, and 2048 frames of 16 rigid bodies are ~300k small objects that survive into the
# collector's oldest generation: its full collections then took 8 -> 46 ms (growing with the history), inside the
# frame callback, and Motive sent the frames behind them in one burst (up to 47 ms late) that the station counted as
# missed releases (docs/results.md 9d).
SENT_FRAMES_KEPT = 8
WAKE_STEPS = 2  # physics steps per wake-up of the emulator's loop

PacketCallback = Callable[[int, float, MotorPacket], None]
"""on_packet(blimp index, gondola time, packet): every good motor packet a blimp's emulated board accepts."""


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nobody is bound to now."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rigid_bodies(members: Sequence[FleetMember], motive: MotiveEmulatorSettings) -> list[tuple[int, str]]:
    """(Motive id, name) of each member's rigid body, so that the station finds it by `member.rigid_body`.

    A rigid body given as digits is that id (named `<emulator.motive.rigid_body_name>-<id>`); a name keeps its
    name and gets an id: `emulator.motive.rigid_body_id` for a single blimp (as before fleets), else the smallest
    id from 1 up that no member has. A single blimp named by digits keeps emulator.motive.rigid_body_name.
    """
    fixed = {int(m.rigid_body) for m in members if m.rigid_body.strip().isdigit()}
    out: list[tuple[int, str]] = []
    next_id = 1
    for m in members:
        if m.rigid_body.strip().isdigit():
            rb_id = int(m.rigid_body)
            name = motive.rigid_body_name if len(members) == 1 else f"{motive.rigid_body_name}-{rb_id}"
        else:
            name = m.rigid_body
            if len(members) == 1:
                rb_id = motive.rigid_body_id
            else:
                while next_id in fixed:
                    next_id += 1
                rb_id = next_id
                next_id += 1
        out.append((rb_id, name))
    return out


class PlantHistory:
    """The plants' recent states, for sources that sample them after the fact (Motive's exposure time).

    Stores the plant's `states` object of each step (the plant makes a new one each step and never mutates it)
    and converts only what is asked for: Motive asks ~120 times a second per blimp, the plant steps 1000 times.
    """

    def __init__(self) -> None:
        self.t: deque[float] = deque()
        self.states: deque[Any] = deque()

    def add(self, t: float, states: Any) -> None:
        self.t.append(t)
        self.states.append(states)
        while self.t[0] < t - HISTORY_S:
            self.t.popleft()
            self.states.popleft()

    def pose_at(self, index: int, t: float) -> MocapPose | None:
        """Blimp `index`'s pose at the last step at or before t (1 ms steps: no need to interpolate)."""
        if not self.t:
            return None
        i = bisect.bisect_right(self.t, t) - 1
        x = self.states[max(i, 0)][index]
        return MocapPose((float(x[6]), float(x[7]), float(x[8])), euler_to_quat(float(x[9]), float(x[10]), float(x[11])))


class FleetFans:
    """Every blimp's fan wrench at a physics step, evaluated for all blimps at once.

    Each gondola reports its motor board's lag state on every good packet (`MotorBoard.lag_state`: time, wrench
    then, commanded wrench; from the gondolas' thread); a step evaluates w_cmd + (w_then - w_cmd) exp(-(t -
    t_then) / tau) for all N rows in a few numpy calls instead of advancing N boards one by one (~3 us a blimp
    a step). A step time before a blimp's last packet (the physics runs up to 2 ms behind real time) takes the
    wrench at the packet, as the board itself would. Updates go through a deque, so a row is never read half
    written.
    """

    def __init__(self, n: int, tau_s: float) -> None:
        self.tau = float(tau_s)
        self.t_then = np.zeros(n)
        self.w_then = np.zeros((n, 4))
        self.w_cmd = np.zeros((n, 4))
        self._pending: deque[tuple[int, float, tuple[float, ...], tuple[float, ...]]] = deque()

    def report(self, index: int, t: float, w_now: tuple[float, ...], w_cmd: tuple[float, ...]) -> None:
        """Blimp `index`'s board at gondola time t (any thread)."""
        self._pending.append((index, t, w_now, w_cmd))

    def wrenches(self, t: np.ndarray) -> np.ndarray:
        """(N, 4) wrenches at the gondola times t (N,)."""
        pending = self._pending
        while pending:
            i, t_then, w_then, w_cmd = pending.popleft()
            self.t_then[i] = t_then
            self.w_then[i] = w_then
            self.w_cmd[i] = w_cmd
        if self.tau == 0.0:
            return self.w_cmd.copy()
        decay = np.exp(np.minimum(self.t_then - t, 0.0) / self.tau)
        return self.w_cmd + (self.w_then - self.w_cmd) * decay[:, None]


class LabEmulator:
    """Plants + Motive + gondolas. `await run()` until `stop()`; `ready` holds the device paths and ports."""

    def __init__(self, config: SystemConfig, *, members: Sequence[FleetMember] | None = None,
                 zenoh_connect: list[str] | None = None, zenoh_listen: list[str] | None = None,
                 command_port: int | None = None, data_port: int | None = None,
                 on_packet: PacketCallback | None = None, await_flight_start: bool = False) -> None:
        """`members`: the blimps (default: the configuration's one blimp). `zenoh_connect` / `zenoh_listen`: where
        the truth is published (neither: it is not). `await_flight_start`: a station will say when its flight
        starts (`schedule_faults`; fly's child), so the scripted faults wait for that instead of counting from the
        emulator's own start (which, for a fault before the station had armed and held, fired it twice: in the
        hold, then in the flight)."""
        self.config = config
        em = config.emulator
        self.members = list(members) if members is not None else fleet_members(config, 1)
        ids = [m.id for m in self.members]
        if len(set(ids)) != len(ids):
            raise ValueError(f"blimp ids must be unique, got {ids}")
        for f in em.faults:
            if f.blimp is not None and f.blimp not in ids:
                raise ValueError(f"emulator.faults: a {f.kind} fault names blimp {f.blimp!r}, which is not one of {ids}")
        lab = em.realism == "lab"
        start = em.start_ned
        yaw = math.radians(em.start_yaw_deg)
        self.starts = [((start[0] + m.slot[0], start[1] + m.slot[1], start[2] + m.slot[2]), yaw) for m in self.members]
        self.plant = BatchPlant(config.vehicle, config.realism if lab else None, self.starts)
        self.held = [em.held_until_armed] * len(self.members)  # blimp i held at its start until its fans first run
        self.history = PlantHistory()
        self.dt = 1.0 / em.physics_rate_hz
        self.bodies = rigid_bodies(self.members, em.motive)
        no_faults = dataclasses.replace(em, faults=())  # scheduled here, relative to the flight
        # Batched plants take batched fans (one evaluation for all blimps); one or two blimps ask their boards.
        self.fans = FleetFans(len(self.members), config.realism.fan_time_constant_s if lab else 0.0) \
            if self.plant.vectorised else None
        self.gondolas: list[Gondola] = []
        for i, m in enumerate(self.members):
            blimp_config = dataclasses.replace(member_config(config, m), emulator=no_faults)
            packet = None if on_packet is None else functools.partial(self._on_packet, on_packet, i)
            fans = None if self.fans is None else functools.partial(self.fans.report, i)
            # Each blimp its own IMU noise (seed + index): N identical gyro streams would hide cross-talk.
            self.gondolas.append(Gondola(blimp_config, truth=functools.partial(self._imu_truth, i), on_packet=packet,
                                         on_fans=fans, seed=em.seed + i))
        self.hub = GondolaHub(self.gondolas)
        overrides: dict[str, Any] = {"faults": (), "history": SENT_FRAMES_KEPT}
        if command_port is not None:
            overrides["command_port"] = command_port
        if data_port is not None:
            overrides["data_port"] = data_port
        bodies = [EmulatedBody(rb_id, name, functools.partial(self.history.pose_at, i), blimp=m.id)
                  for i, (m, (rb_id, name)) in enumerate(zip(self.members, self.bodies))]
        self.motive = MotiveEmulator.from_config(config, bodies, **overrides)
        self.zenoh_connect = zenoh_connect
        self.zenoh_listen = zenoh_listen
        self._session: zenoh.Session | None = None
        self._truth_pubs: list[zenoh.Publisher] = []
        self._stop = asyncio.Event()
        self.t_start = math.nan
        self.t_flight: float | None = None
        self.await_flight_start = await_flight_start
        self.steps = 0
        self.max_step_lag_s = 0.0
        self.step_us = LatencyHistogram()  # one physics step of every blimp: wrenches in, RK4, history, truth
        self.ready: LabInfo | None = None

    def _on_packet(self, callback: PacketCallback, index: int, t: float, packet: MotorPacket) -> None:
        callback(index, t, packet)

    # ------------------------------------------------------------------------------------------- faults
    def schedule_faults(self, t0: float) -> None:
        """Start the scripted faults counting from monotonic time t0 (the flight's start); called again, the new times
        replace the old ones, Motive's and the IMUs' alike."""
        faults = self.config.emulator.faults
        shift = t0 - self.motive.t0
        self.motive.faults = tuple(dataclasses.replace(f, start_s=f.start_s + shift) for f in faults
                                   if f.kind not in ("imu_silent", *STATION_FAULTS))
        for m, g in zip(self.members, self.gondolas):
            g0 = t0 - (time.monotonic() - g.now())
            g.set_imu_silent([(g0 + f.start_s, g0 + f.start_s + f.duration_s) for f in faults
                              if f.kind == "imu_silent" and f.blimp in (None, m.id)])
        self.t_flight = t0

    # ------------------------------------------------------------------------------------------- running
    async def run(self, on_ready=None) -> None:
        """Serve until stop(); `on_ready(info)` is called once everything listens (see `ready_info`)."""
        self.hub.start()
        try:
            await self.motive.start()
            try:
                self._open_zenoh()
                freeze_startup_objects()  # full collections would stall the physics clock (gc_pauses.py)
                self.t_start = time.monotonic()
                self.ready = self.ready_info()
                if self.config.emulator.faults and self.t_flight is None and not self.await_flight_start:
                    self.schedule_faults(self.t_start)  # standalone: relative to our start
                if on_ready is not None:
                    on_ready(self.ready)
                await self._physics()
            finally:
                await self.motive.stop()
        finally:
            self.hub.close()
            if self._session is not None:
                self._session.close()
                self._session = None

    def ready_info(self) -> LabInfo:
        """What a parent needs to attach to us: the NatNet endpoint and, per blimp, its ptys and rigid body."""
        s = self.motive.settings
        natnet = NatNetEndpoint(self.motive.command_port, self.motive.data_port, s.multicast_group, s.transport)
        blimps = tuple(LabBlimp(m.id, m.index, name, rb_id, g.motor_path, g.imu_path, start)
                       for m, g, (rb_id, name), (start, _) in zip(self.members, self.gondolas, self.bodies, self.starts))
        return LabInfo(natnet, blimps, os.getpid(), LabThreads(threading.get_native_id(), self.hub.native_id))

    def stop(self) -> None:
        self._stop.set()

    def _open_zenoh(self) -> None:
        if self.zenoh_connect is None and self.zenoh_listen is None:
            return
        from firmware_bridge.shared.keys import blimp_keys
        from firmware_bridge.shared.security import EMULATOR
        from firmware_bridge.shared.session import open_session

        # Its ACL: each blimp's truth out to the station, nothing in from anyone.
        self._session = open_session(listen=self.zenoh_listen or (), connect=self.zenoh_connect or (),
                                     link=self.config.link, role=EMULATOR, blimps=[m.id for m in self.members])
        self._truth_pubs = [self._session.declare_publisher(blimp_keys(self.config.link, m.id).truth)
                            for m in self.members]

    async def _physics(self) -> None:
        """Advance the plants to 'now' in fixed steps, waking every WAKE_STEPS steps (a wake-up costs more than a step).

        The fans' lag and the plants are still integrated at every step; what the wake period changes is only how
        late (at most ~2 ms) a new motor packet starts acting, like a board's own control loop would.
        """
        dt = self.dt
        plant, gondolas, pubs = self.plant, self.gondolas, self._truth_pubs
        hist = self.step_us
        t = time.monotonic()
        self.history.add(t, plant.states)
        truth_period = 1.0 / self.config.emulator.truth_rate_hz
        next_truth = t
        # gondola clock = monotonic - offset (each gondola's own)
        offsets = [time.monotonic() - g.now() for g in gondolas]
        fans = self.fans
        offsets_array = np.array(offsets)
        perf = time.perf_counter
        held_any = any(self.held)
        while not self._stop.is_set():
            now = time.monotonic()
            lag = now - t
            if lag > 0.2:  # a stall (debugger, suspended VM): do not replay it at full physics resolution
                self.max_step_lag_s = max(self.max_step_lag_s, lag)
                t = now - dt
            while t + dt <= now:
                c0 = perf()
                if fans is not None:
                    wrenches: Any = fans.wrenches(t - offsets_array)
                else:
                    wrenches = [g.wrench(t - off) for g, off in zip(gondolas, offsets)]
                plant.set_wrenches(wrenches)
                plant.step(dt)
                if held_any:
                    held_any = self._hold(wrenches)
                t += dt
                self.steps += 1
                self.history.add(t, plant.states)
                if t >= next_truth and pubs:
                    for i, pub in enumerate(pubs):
                        pub.put(TruthRecord(tuple(plant.row(i))).to_wire(t))
                    next_truth += truth_period
                hist.record(int((perf() - c0) * 1e6))
            await asyncio.sleep(max(0.0, t + WAKE_STEPS * dt - time.monotonic()))

    def _hold(self, wrenches: Any) -> bool:
        """Release each held blimp whose fans are commanded (any non-zero wrench: its station armed it) and put the
        others back at their start; whether any is still held."""
        held = self.held
        for i, w in enumerate(wrenches):
            if held[i] and any(w):
                held[i] = False
        if any(held):
            self.plant.hold(held)
            return True
        return False

    def _imu_truth(self, index: int, _t: float) -> ImuTruth:
        """What blimp `index`'s BNO055 senses now (called from the gondolas' thread at the IMU rate); a held blimp is
        at rest, accelerating nowhere."""
        x = self.plant.row(index)  # the plant replaces its states each step, never mutates them
        accel = (0.0, 0.0, 0.0) if self.held[index] else self.plant.linear_acceleration(index, x)
        return ImuTruth(euler_to_quat(x[9], x[10], x[11]), (x[3], x[4], x[5]), accel)

    def stats(self) -> dict[str, Any]:
        gondolas = {m.id: g.stats() for m, g in zip(self.members, self.gondolas)}
        return {"steps": self.steps, "blimps": len(self.members), "vectorised": self.plant.vectorised,
                "max_step_lag_s": self.max_step_lag_s, "step_us": self.step_us.summary(),
                "motive": dataclasses.asdict(self.motive.stats), "gondola": gondolas[self.members[0].id],
                "gondolas": gondolas}


# ============================================================================================== child process
def lab_process_main(config: SystemConfig, control, zenoh_connect: list[str] | None, packets_path: str | None = None,
                     members: Sequence[FleetMember] | None = None) -> None:
    """Entry point of the emulator child (multiprocessing spawn): serves until told to stop or orphaned.

    `control` is a duplex Connection: we send {"ready": info} once (`LabEmulator.ready_info`), then accept
    {"flight_start": t0} and {"stop": True}, and answer the stop with {"stopped": stats}. EOF on it (the parent
    died) stops us after a short linger, so the bridges' own failsafe can still be observed on the emulated motor
    boards. Every motor packet a board accepted is written to `packets_path` (CSV: monotonic time, fans off 0/1,
    six throttles, the blimp's id) when we exit. `members`: the blimps (default: the configuration's one blimp).
    """
    logging.basicConfig(level=logging.WARNING, format="emulator: %(message)s")
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the whole group: the parent decides
    # Before any thread (the gondolas', Zenoh's) starts, so that they inherit it: the emulator is the hardware.
    em = config.emulator
    # require: a refusal stops the emulator (fly then says it did not start)
    apply_scheduling(em.realtime, em.realtime_priority, em.cpu_affinity, who="lab emulator")
    single_threaded_blas()

    async def main() -> None:
        packets: list[tuple] = []  # (time, fans off, throttles, blimp) of every motor packet: what the fans were told

        # Ports of our own (command: the kernel's pick; data: a free one): a second flight, or `emulate mocap`
        # on Motive's default ports, must never cross-talk with this one.
        emulator = LabEmulator(config, members=members, zenoh_connect=zenoh_connect, command_port=0,
                               data_port=free_udp_port(), await_flight_start=True,
                               on_packet=lambda i, _t, packet: packets.append(
                                   (time.monotonic(), not any(packet.throttles), packet.throttles, i)))
        ids = [m.id for m in emulator.members]
        loop = asyncio.get_running_loop()
        loop.add_signal_handler(signal.SIGTERM, emulator.stop)

        def readable() -> None:
            try:
                while control.poll():
                    msg = control.recv()
                    if "flight_start" in msg:
                        emulator.schedule_faults(float(msg["flight_start"]))
                    if msg.get("stop"):
                        emulator.stop()
            except (EOFError, OSError):
                loop.remove_reader(control.fileno())
                loop.call_later(float(os.environ.get("GS_EMULATOR_LINGER_S", "2.0")), emulator.stop)

        loop.add_reader(control.fileno(), readable)
        try:
            await emulator.run(on_ready=lambda info: control.send({"ready": info}))
        finally:
            if packets_path:
                with open(packets_path, "w") as f:  # noqa: ASYNC230 -- the emulator has stopped: nothing else to run
                    f.write("t,fans_off,t1,t2,t3,t4,t5,t6,blimp\n")
                    for t, off, th, i in packets:
                        f.write(f"{t:.6f},{int(off)},{','.join(map(str, th))},{ids[i]}\n")
        try:
            control.send({"stopped": emulator.stats()})
        except (OSError, EOFError):
            pass

    asyncio.run(main())


# ============================================================================================== command line
def run_cli(args, config: SystemConfig) -> int:
    """`groundstation emulate lab [--blimps N] [--formation F]`: the whole lab emulator until --duration or Ctrl-C.

    Prints the NatNet endpoints and, per blimp, its ptys and the `firmware-bridge` command that attaches to them.
    """
    try:
        members = fleet_members(config, getattr(args, "blimps", None), getattr(args, "formation", None))
    except ValueError as exc:
        print(f"groundstation emulate lab: {exc}")
        return 2
    connect = list(getattr(args, "connect", None) or []) or None
    listen = list(getattr(args, "listen", None) or []) or None
    em = config.emulator
    # As fly's emulator child does, before any thread starts: the emulator is the hardware. Without it, on a loaded
    # machine its Motive stream stalled past safety.mocap_stale_s (0.2 s) while stations flew from it.
    apply_scheduling(em.realtime, em.realtime_priority, em.cpu_affinity, who="lab emulator")
    single_threaded_blas()
    try:
        emulator = LabEmulator(config, members=members, zenoh_connect=connect, zenoh_listen=listen,
                               command_port=getattr(args, "command_port", None), data_port=getattr(args, "data_port", None))
    except ValueError as exc:
        print(f"groundstation emulate lab: {exc}")
        return 2
    try:
        return asyncio.run(_serve(emulator, getattr(args, "duration", None)))
    except KeyboardInterrupt:
        return 0


async def _serve(emulator: LabEmulator, duration: float | None) -> int:
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, emulator.stop)
    if duration is not None:
        loop.call_later(duration, emulator.stop)

    def announce(info: LabInfo) -> None:
        n = info.natnet
        where = f"multicast {n.multicast_group}:{n.data_port}" if n.transport == "multicast" else "unicast to connected clients"
        host = emulator.config.emulator.motive.address
        print(f"lab emulator: {len(info.blimps)} blimp(s); Motive (NatNet) commands on {host}:{n.command_port}, "
              f"frames {where}", flush=True)
        for b in info.blimps:
            print(f"  blimp {b.id}: rigid body {b.rigid_body_id} '{b.rigid_body}' at NED {list(b.start_ned)}; "
                  f"attach: firmware-bridge --id {b.id} --motor-port {b.motor_port} --imu-port {b.imu_port} "
                  f"--connect <station endpoint>", flush=True)

    try:
        await emulator.run(on_ready=announce)
    except OSError as exc:
        print(f"groundstation emulate lab: {exc}")
        return 1
    st = emulator.stats()
    print(f"lab emulator stopped: {st['steps']} physics steps, step p50 {st['step_us']['p50']} us, "
          f"p99 {st['step_us']['p99']} us; {st['motive']['sent']} frames sent", flush=True)
    return 0
