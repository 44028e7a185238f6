"""A NatNet client nobody here wrote (PyPI `natnet` 0.3.0, TimSchneider42/python-natnet-client) against the Motive
emulator over real UDP: it must decode the same rigid-body poses the emulator sent, frame by frame.

natnet 0.3.0 sends the 9-byte "Ping" connect, reads the 264-byte sender of the server info, parses 4.1+ frames
without the precision timestamp (so its frame params are wrong there, which it does not check) and runs two
threads. Its blocking `connect()` runs in a worker thread so the emulator's loop keeps serving.
"""

from __future__ import annotations

import asyncio
import socket
import threading

import natnet
import pytest

from groundstation.config import SystemConfig
from groundstation.emulator.motive import CirclePath, EmulatedBody, HoverPath, MotiveEmulator

pytestmark = pytest.mark.e2e


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("transport, version", [("multicast", "3.0"), ("multicast", "4.1"), ("unicast", "4.2"),
                                                ("unicast", "4.0")])
def test_pypi_natnet_decodes_the_poses_the_emulator_sent(transport, version):
    bodies = [EmulatedBody(1, "blimp", CirclePath(period_s=5.0)), EmulatedBody(9, "wand", HoverPath((1.0, -1.0, -0.3)))]
    em = MotiveEmulator.from_config(SystemConfig(), bodies, command_port=0, data_port=free_port(),
                                    transport=transport, natnet_version=version)
    frames: list = []
    descriptions: list = []
    lock = threading.Lock()

    async def main():
        await em.start()
        client = natnet.NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1",
                                     multicast_address=em.settings.multicast_group, command_port=em.command_port,
                                     data_port=em.data_port, use_multicast=transport == "multicast")

        def on_frame(frame):
            with lock:
                frames.append(frame)

        client.on_data_frame_received_event.handlers.append(on_frame)
        client.on_data_description_received_event.handlers.append(descriptions.append)
        try:
            await asyncio.to_thread(client.connect, 5.0)
            info = client.server_info
            client.run_async()
            client.request_modeldef()
            await asyncio.sleep(0.8)
        finally:
            await asyncio.to_thread(client.shutdown)
            await em.stop()
        return info

    info = asyncio.run(main())
    assert info.application_name == "Motive" and str(info.nat_net_protocol_version).startswith(version)
    sent = {f.frame_number: f.frame for f in em.history if f.frame is not None}
    with lock:
        received = list(frames)
    assert len(received) > 0.8 * 120 * 0.5, len(received)
    compared = 0
    for frame in received:
        ours = sent[frame.prefix.frame_number]
        assert len(frame.rigid_bodies) == len(ours.rigid_bodies) == 2
        for theirs, mine in zip(frame.rigid_bodies, ours.rigid_bodies):
            assert theirs.id_num == mine.id
            assert theirs.pos == pytest.approx(mine.position, abs=0) and theirs.rot == pytest.approx(mine.orientation, abs=0)
            assert theirs.tracking_valid and theirs.marker_error == pytest.approx(mine.mean_error, abs=0)
            compared += 1
        assert len(frame.labeled_markers) == len(ours.labeled_markers)
        assert frame.suffix.stamp_camera_mid_exposure == ours.mid_exposure
        assert frame.suffix.timestamp == ours.timestamp
    assert compared >= 2 * len(received)
    assert descriptions, "no model definitions decoded"
    names = {rb.id_num: rb.name for rb in descriptions[-1].rigid_bodies}
    assert names == {1: "blimp", 9: "wand"}
