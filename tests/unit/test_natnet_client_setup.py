"""The NatNet client's one shape, without sockets: the bodies it follows are always a list (one blimp is a list of
one), given by name or id; nothing is taken from the settings behind the caller's back. (The client on the wire:
tests/e2e/test_natnet_client.py.)"""

from __future__ import annotations

import dataclasses

import pytest

from groundstation.config import SystemConfig
from groundstation.natnet.client import NatNetClient

SETTINGS = dataclasses.replace(SystemConfig().natnet, rigid_body="wand")


def test_the_bodies_are_the_list_given_in_order_with_ids_from_digits():
    client = NatNetClient(SETTINGS, rigid_bodies=["blimp-02", 3, "7", "blimp-01"])
    assert [(b.index, b.selector, b.id) for b in client.bodies] == [
        (0, "blimp-02", None), (1, 3, 3), (2, "7", 7), (3, "blimp-01", None)]  # names resolve from Motive's definitions
    assert client.latest(0) is None and client.latest(3) is None and not client.bodies[1].tracking_valid


def test_one_blimp_is_a_list_of_one_and_the_settings_name_no_body():
    one = NatNetClient(SETTINGS, rigid_bodies=[1])
    assert [b.id for b in one.bodies] == [1]  # not settings.rigid_body ("wand")
    none = NatNetClient(SETTINGS, rigid_bodies=[])
    assert none.bodies == [] and none.latest() is None


def test_a_lone_name_or_a_positional_body_is_refused():
    with pytest.raises(TypeError, match="list of names or ids"):
        NatNetClient(SETTINGS, rigid_bodies="blimp")  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        NatNetClient(SETTINGS, "blimp")  # type: ignore[misc]
    with pytest.raises(TypeError):
        NatNetClient(SETTINGS)  # type: ignore[call-arg]
