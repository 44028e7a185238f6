"""Motive's "Up Axis" for real: the emulator streams Z-up (or Y-up) and the real NatNet client, configured to
match, decodes its truth. (The conversion itself, on made-up streams: tests/unit/test_natnet_up_axis.py.)"""

from __future__ import annotations

import asyncio
import dataclasses
import math

import pytest
from free_ports import free_port

from groundstation.config import SystemConfig
from groundstation.natnet.axes import UP_INDEX

pytestmark = pytest.mark.e2e


@pytest.mark.parametrize("stream, configured", [("z", "z"), ("y", "y")])
def test_the_emulator_streams_z_up_and_the_client_decodes_its_truth(stream, configured):
    from groundstation.emulator.motive import HoverPath, MotiveEmulator
    from groundstation.natnet.client import NatNetClient

    config = SystemConfig()
    config = dataclasses.replace(config, natnet=dataclasses.replace(
        config.natnet, frame=dataclasses.replace(config.natnet.frame, up_axis=configured, long_arm_heading_deg=20.0)))

    async def main():
        em = MotiveEmulator.from_config(config, HoverPath((0.4, -0.3, -1.1), yaw_deg=30.0), command_port=0,
                                        data_port=free_port(), up_axis=stream, natnet_version="4.1")
        await em.start()
        client = NatNetClient(dataclasses.replace(config.natnet, command_port=em.command_port, data_port=em.data_port),
                              rigid_bodies=[config.natnet.rigid_body])
        try:
            await client.start()
            sample = await client.wait_for_sample(5.0)
            frame = client.latest_frame
        finally:
            await client.stop()
            await em.stop()
        return sample, frame

    sample, frame = asyncio.run(main())
    assert sample.position == pytest.approx((0.4, -0.3, -1.1), abs=0.01)
    assert [math.degrees(a) for a in sample.euler] == pytest.approx([0.0, 0.0, 30.0], abs=0.5)
    raw = frame.rigid_bodies[0].position
    assert raw[UP_INDEX[stream]] == pytest.approx(1.1, abs=0.01)  # the height is on the streamed up axis
