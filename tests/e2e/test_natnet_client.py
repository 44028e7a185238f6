"""The asyncio client against the Motive emulator over real UDP on 127.0.0.1: poses and clock-synced exposure
times equal the emulator's truth, rigid bodies by name or id, faults, backlog, requests, version changes,
restarts and clean shutdown. Every test picks its own ports (command port 0, a free data port)."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import itertools
import math
import os
import socket
import threading
import time

import pytest

from firmware_bridge.shared.attitude import quat_to_euler as euler_zyx
from groundstation.config import FaultSettings, NatNetSettings, SystemConfig
from groundstation.emulator.motive import TICK_OFFSET_S, CirclePath, EmulatedBody, HoverPath, MotiveEmulator
from groundstation.natnet import NatNetError
from groundstation.natnet.client import NatNetClient

pytestmark = pytest.mark.e2e
CONFIG = SystemConfig()


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def emulator(source=None, **overrides) -> MotiveEmulator:
    overrides.setdefault("command_port", 0)
    overrides.setdefault("data_port", free_port())
    return MotiveEmulator.from_config(CONFIG, source or CirclePath(period_s=8.0), **overrides)


def client_for(em: MotiveEmulator, rigid_body: str | int | None = None, **changes) -> NatNetClient:
    """A client of `em` following `rigid_body` (default: the configured natnet.rigid_body)."""
    settings = dataclasses.replace(CONFIG.natnet, command_port=em.command_port, data_port=em.data_port,
                                   transport="multicast" if em.multicast else "unicast", **changes)
    return NatNetClient(settings, rigid_bodies=[settings.rigid_body if rigid_body is None else rigid_body])


def angle_between(q1, q2) -> float:
    dot = abs(sum(a * b for a, b in zip(q1, q2)))
    return 2 * math.acos(min(1.0, dot))


async def collect(client: NatNetClient, seconds: float) -> list:
    samples = []
    client.on_sample = samples.append
    await asyncio.sleep(seconds)
    client.on_sample = None
    return samples


@pytest.mark.parametrize("transport, version", [("multicast", "3.0"), ("multicast", "4.2"), ("unicast", "4.1"),
                                                ("unicast", "4.0")])
def test_stream_decodes_to_the_emulators_truth_on_the_local_clock(transport, version):
    async def main():
        em = emulator(transport=transport, natnet_version=version)
        await em.start()
        client = client_for(em)
        try:
            await client.start()
            await client.wait_for_sample(5.0, synced=True)
            samples = await collect(client, 0.6)
        finally:
            await client.stop()
            await em.stop()
        return em, client, samples

    em, client, samples = asyncio.run(main())
    assert str(client.version) == version and client.clock.converged
    assert len(samples) >= 0.6 * 120 * 0.7
    sent = {f.frame_number: f for f in em.history}
    noise = CONFIG.realism.position_noise_m
    for s in samples:
        truth = sent[s.frame_number]
        pose = truth.truth[1]
        assert s.rigid_body_id == 1 and s.tracking_valid and s.clock_synced
        assert max(abs(a - b) for a, b in zip(s.position, pose.position)) < 6 * noise + 1e-5
        assert math.degrees(angle_between(s.quaternion, pose.quaternion)) < 0.5
        assert abs(s.t_exposure - truth.t_exposure) < 0.5e-3  # the clock sync puts the exposure where it was
        assert abs(s.t_transmit - truth.t_transmit) < 0.5e-3
        assert s.t_exposure < s.t_transmit <= s.t_arrival + 0.5e-3
        assert s.timestamp == pytest.approx(s.frame_number / 120)
    s = samples[-1]
    assert s.euler[:2] == pytest.approx(euler_zyx(s.quaternion)[:2])
    assert math.remainder(s.euler[2] - euler_zyx(s.quaternion)[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    st = client.stats
    assert st.malformed == 0 and st.missing == 0 and st.out_of_order == 0
    assert 3e-3 < st.system_latency_s < 20e-3 and st.network_latency_s < 5e-3
    # local - server offset: the emulator's HPC clock runs a week ahead of CLOCK_MONOTONIC
    assert client.clock.offset_at(time.monotonic()) == pytest.approx(-TICK_OFFSET_S, abs=0.5e-3)


def test_several_rigid_bodies_from_one_frame():
    """A fleet's client: one sample per tracked body per frame, in the order asked (by name or id), each with its
    index, then the frame's end; a body missing from the stream is counted for itself only."""
    bodies = [EmulatedBody(3, "blimp-01", HoverPath((0.0, -0.75, -1.0), yaw_deg=10.0)),
              EmulatedBody(4, "blimp-02", HoverPath((0.0, 0.75, -1.0), yaw_deg=-20.0)),
              EmulatedBody(9, "wand", HoverPath((1.0, 2.0, -0.5)))]

    async def main():
        em = emulator(bodies)
        await em.start()
        settings = dataclasses.replace(CONFIG.natnet, command_port=em.command_port, data_port=em.data_port,
                                       transport="multicast" if em.multicast else "unicast")
        client = NatNetClient(settings, rigid_bodies=["blimp-02", 3, "nobody"])
        order: list = []
        client.on_frame_end = lambda n, t, c: order.append(("end", n))
        client.on_sample = lambda s: order.append((s.body, s.frame_number, s))
        try:
            await client.start()
            await client.wait_for_sample(5.0, predicate=lambda s: client.latest(1) is not None)
            await asyncio.sleep(0.5)
        finally:
            await client.stop()
            await em.stop()
        return client, order

    client, order = asyncio.run(main())
    assert [b.id for b in client.bodies] == [4, 3, None] and client.bodies[0].name == "blimp-02"
    first, second = client.latest(0), client.latest(1)
    assert first is not None and second is not None and client.latest(2) is None
    assert first.rigid_body_id == 4 and first.body == 0 and first.position == pytest.approx((0.0, 0.75, -1.0), abs=3e-3)
    assert second.rigid_body_id == 3 and second.body == 1
    assert math.degrees(second.euler[2]) == pytest.approx(10.0, abs=0.5)
    # every accepted frame after the names resolved: body 0, body 1, then the end, all of the same frame number
    ends = [i for i, item in enumerate(order) if item[0] == "end"]
    complete = [(order[i - 2], order[i - 1], order[i]) for i in ends[5:]]
    assert complete and all(a[0] == 0 and b[0] == 1 and a[1] == b[1] == e[1] for a, b, e in complete)
    assert client.bodies[2].samples == 0 and client.bodies[0].absent <= 5
    assert client.stats.samples == client.bodies[0].samples + client.bodies[1].samples


def test_rigid_bodies_by_name_or_id_and_yaw_unwrapping():
    bodies = [EmulatedBody(1, "blimp", CirclePath(center=(0.0, 0.0, -1.0), radius_m=0.5, period_s=1.0)),
              EmulatedBody(7, "wand", HoverPath((1.0, 2.0, -0.5), yaw_deg=-45.0))]

    async def main():
        em = emulator(bodies)
        await em.start()
        by_name, by_id = client_for(em, "wand"), client_for(em, 1)
        try:
            await by_name.start()
            await by_id.start()
            wand = await by_name.wait_for_sample(5.0)
            blimp_samples = await collect(by_id, 1.6)
        finally:
            await by_name.stop()
            await by_id.stop()
            await em.stop()
        return wand, blimp_samples, by_name

    wand, blimp, by_name = asyncio.run(main())
    assert by_name.bodies[0].id == 7 and by_name.bodies[0].name == "wand"
    assert wand.rigid_body_id == 7 and wand.position == pytest.approx((1.0, 2.0, -0.5), abs=3e-3)
    assert math.degrees(wand.euler[2]) == pytest.approx(-45.0, abs=0.5)
    assert {s.rigid_body_id for s in blimp} == {1}
    yaws = [s.euler[2] for s in blimp]
    assert max(abs(b - a) for a, b in itertools.pairwise(yaws)) < 0.2  # continuous across +-pi
    assert yaws[-1] - yaws[0] > 1.4 * 2 * math.pi  # more than a full turn, unwrapped


def test_scripted_faults_are_seen_and_counted():
    faults = [FaultSettings("tracking_lost", 0.3, 0.3), FaultSettings("drop_frames", 0.8, 0.25),
              FaultSettings("freeze", 1.3, 0.25), FaultSettings("garbage", 1.8, 0.3)]

    async def main():
        em = emulator(HoverPath(), faults=faults)
        await em.start()
        client = client_for(em)
        lost_seen = []
        try:
            await client.start()
            samples = await collect(client, 0.0)
            client.on_sample = lambda s: (samples.append(s), lost_seen.append(client.bodies[0].tracking_valid))
            while time.monotonic() - em.t0 < 2.3:  # noqa: ASYNC110 -- streams for a fixed time, not until an event
                await asyncio.sleep(0.05)
        finally:
            await client.stop()
            await em.stop()
        return em, client, samples, lost_seen

    em, client, samples, tracking = asyncio.run(main())
    t0 = em.t0
    hit = {kind: {f.frame_number for f in em.history if kind in f.faults} for kind in ("tracking_lost", "freeze")}
    lost = [s for s in samples if s.frame_number in hit["tracking_lost"]]
    assert len(lost) > 20 and not any(s.tracking_valid for s in lost)
    assert all(s.tracking_valid for s in samples if s.frame_number not in hit["tracking_lost"])
    assert False in tracking and tracking[-1] is True
    frozen_pose = lost[0].position
    assert all(s.position == frozen_pose for s in lost)  # Motive repeats the last solved pose
    st, es = client.stats, em.stats
    assert es.dropped > 20 and es.frozen > 20 and es.garbage > 20
    assert st.duplicates == es.frozen
    assert st.missing == es.dropped + es.frozen  # frozen periods also skip frame numbers
    assert st.malformed > 0.8 * es.garbage
    assert hit["freeze"] and not [s for s in samples if s.frame_number in hit["freeze"]]  # nothing new while frozen
    assert [s for s in samples if s.t_exposure - t0 > 1.8]  # the stream goes on through the garbage


@contextlib.contextmanager
def emulator_in_thread(em: MotiveEmulator):
    """Serve `em` from its own event loop in a thread, so the test's loop can be blocked while frames keep coming."""
    ready = threading.Event()
    stop = threading.Event()

    async def run():
        await em.start()
        ready.set()
        while not stop.is_set():  # noqa: ASYNC110 -- set from the test's thread: a threading.Event, polled
            await asyncio.sleep(0.01)
        await em.stop()

    thread = threading.Thread(target=lambda: asyncio.run(run()), daemon=True)
    thread.start()
    assert ready.wait(5)
    try:
        yield em
    finally:
        stop.set()
        thread.join(5)


def test_a_stalled_loop_decodes_only_the_newest_frame():
    """The emulator runs in its own thread; the client's loop is blocked for 150 ms (a stuck tick)."""
    em = emulator(rate_hz=360.0)

    async def main():
        client = client_for(em)
        try:
            await client.start()
            await client.wait_for_sample(5.0)
            before = client.stats.superseded
            time.sleep(0.15)  # noqa: ASYNC251 -- blocks the loop on purpose: ~54 frames pile up in the socket buffer
            await asyncio.sleep(0)
            await asyncio.sleep(0.001)
            newest_sent = em.history[-1].frame_number
            latest = client.latest()
            return client, before, newest_sent, latest
        finally:
            await client.stop()

    with emulator_in_thread(em):
        client, before, newest_sent, latest = asyncio.run(main())
    st = client.stats
    assert st.superseded - before >= 20 and st.max_batch >= 20
    assert latest.frame_number >= newest_sent - 2
    assert st.missing == 0 and st.malformed == 0


@pytest.mark.parametrize("transport", ["multicast", "unicast"])
def test_poll_reads_a_waiting_frame_before_the_event_loop_does(transport):
    """The tick calls poll() first: a frame already in the socket is used even though no reader callback ran."""
    em = emulator(rate_hz=120.0, transport=transport)

    async def main():
        client = client_for(em)
        try:
            await client.start()
            await client.wait_for_sample(5.0)
            seen = client.latest().frame_number
            time.sleep(0.05)  # noqa: ASYNC251 -- blocks the loop on purpose: ~6 frames wait in the kernel, no reader runs
            stale = client.latest().frame_number
            client.poll()  # synchronous: no await in between
            polled = client.latest().frame_number
            return seen, stale, polled, em.history[-1].frame_number
        finally:
            await client.stop()

    with emulator_in_thread(em):
        seen, stale, polled, newest_sent = asyncio.run(main())
    assert stale == seen  # nothing was read while the loop was blocked...
    assert polled >= seen + 4 and polled >= newest_sent - 1  # ...and poll() read the newest waiting frame


def test_requests_version_switch_and_unicast_bookkeeping():
    async def main():
        em = emulator(transport="unicast", natnet_version="4.2")
        await em.start()
        client = client_for(em)
        try:
            await client.start()
            await client.wait_for_sample(5.0)
            assert len(em.clients) == 1
            rate = (await client.request("FrameRate")).as_float
            bitstream = (await client.request("Bitstream")).text
            with pytest.raises(NatNetError, match="recognise"):
                await client.request("NoSuchCommand")
            switched = (await client.request("Bitstream,4.0")).as_int
            deadline = time.monotonic() + 3
            while client.version != (4, 0) and time.monotonic() < deadline:  # noqa: ASYNC110 -- the client has no event for it
                await asyncio.sleep(0.02)
            after = await client.wait_for_sample(2.0)
        finally:
            await client.stop()
            await asyncio.sleep(0.05)
            clients_after_stop = len(em.clients)
            await em.stop()
        return rate, bitstream, switched, client, after, clients_after_stop

    rate, bitstream, switched, client, after, clients_after_stop = asyncio.run(main())
    assert rate == 120.0 and bitstream == "Bitstream,4.2.0" and switched == 0
    assert client.version == (4, 0) and after.tracking_valid
    assert client.stats.malformed <= 2  # the change is noticed from the first frame's params
    assert clients_after_stop == 0  # NAT_DISCONNECT on stop


def test_a_restarted_server_is_followed():
    async def main():
        em = emulator()
        await em.start()
        client = client_for(em)
        try:
            await client.start()
            await client.wait_for_sample(5.0)
            await asyncio.sleep(0.5)
            port, data_port = em.command_port, em.data_port
            await em.stop()
            em2 = emulator(command_port=port, data_port=data_port)
            await em2.start()
            try:
                sample = await client.wait_for_sample(3.0, predicate=lambda s: s.frame_number < 50)
            finally:
                await em2.stop()
        finally:
            await client.stop()
        return client, sample

    client, sample = asyncio.run(main())
    assert client.stats.restarts == 1 and sample.frame_number < 50


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def test_start_failure_and_double_stop_close_every_socket():
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # no SO_REUSEADDR: the data port is taken
    blocker.bind(("", 0))
    port = blocker.getsockname()[1]

    async def main():
        settings = dataclasses.replace(NatNetSettings(), command_port=free_port(), data_port=port)
        before = _open_fds()
        client = NatNetClient(settings, rigid_bodies=[settings.rigid_body])
        with pytest.raises(OSError):
            await client.start()
        assert _open_fds() == before
        await client.stop()
        ok = NatNetClient(dataclasses.replace(settings, data_port=free_port()), rigid_bodies=[settings.rigid_body])
        await ok.start()
        await ok.start()  # idempotent
        assert _open_fds() > before
        await ok.stop()
        await ok.stop()
        assert _open_fds() == before and ok.latest() is None and not ok.bodies[0].tracking_valid

    try:
        asyncio.run(main())
    finally:
        blocker.close()
