"""The blimps another station flies, as neighbours of this station's separation barriers: pure functions, no I/O.

A station publishes each of its blimps' estimated states on blimp/<id>/fleet/state (`encode_state`); the others
decode them (`decode_state`) and, every tick, judge each one's age on **Motive's clock**: the NatNet frame
timestamp (fTimestamp, seconds since Motive started) of the frame the state was estimated from, against the newest
frame this station has read. Every station of one lab reads the same Motive stream, so that clock is common to them
all without any clock synchronisation between the stations, and the age includes everything between the two
frames: the other station's estimate, its publishing, the router and this station's reading.

The margin (docs/fleet.md, "Several stations, one fleet", has the derivation): a neighbour whose state is `age`
seconds old can have moved, with its speed at most `v_max` and its acceleration at most `a_max`,

    |p(t) - p(t_s)| <= min(|v_s| age + a_max age^2 / 2,  v_max age)  =: motion_bound(age)

from its last known position, so the barrier keeps d + motion_bound(age) from that position. A state older than
`stale_s` is lost: the blimp is held where it last was, with velocity zero, with the margin of everything it can
still do: fly on for stale_s + the bridge's command_timeout_s (then its bridge zeroes its fans, its station's
commands having stopped) and drift `drift_m` after that; and since its station no longer avoids back, this side
takes `lost_share` (1: all) of the constraint.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from groundstation.config import FleetSharingSettings
from groundstation.control.separation import Neighbour

_STATE = struct.Struct("<BdQ3d3d")  # version, Motive timestamp, frame number, position NED, velocity NED
STATE_VERSION = 1


@dataclass(frozen=True)
class RemoteState:
    """One blimp's estimated state as its station published it."""

    id: str
    timestamp: float  # Motive's clock (fTimestamp) of the frame it was estimated from, s
    frame: int  # that frame's number
    position: tuple[float, float, float]  # NED, m
    velocity: tuple[float, float, float]  # NED, m/s


def encode_state(timestamp: float, frame: int, position: tuple[float, ...], velocity: tuple[float, ...]) -> bytes:
    """The payload of blimp/<id>/fleet/state (the id is the key's)."""
    return _STATE.pack(STATE_VERSION, float(timestamp), int(frame), *position, *velocity)


def decode_state(blimp_id: str, payload: bytes) -> RemoteState | None:
    """A published state, or None for a payload that is not one (wrong size or version, non-finite numbers)."""
    if len(payload) != _STATE.size:
        return None
    version, timestamp, frame, *numbers = _STATE.unpack(payload)
    if version != STATE_VERSION or not all(math.isfinite(c) for c in (timestamp, *numbers)):
        return None
    return RemoteState(blimp_id, timestamp, frame, (numbers[0], numbers[1], numbers[2]),
                       (numbers[3], numbers[4], numbers[5]))


def motion_bound(age_s: float, speed_mps: float, v_max_mps: float, a_max_mps2: float) -> float:
    """How far a blimp last seen moving at `speed_mps` can be from where it was `age_s` ago (m): the smaller of
    speed x age + a_max age^2 / 2 (its speed can grow by a_max a second) and v_max x age (never faster than v_max)."""
    age = max(0.0, age_s)
    return min(speed_mps * age + 0.5 * a_max_mps2 * age * age, v_max_mps * age)


def lost_margin(settings: FleetSharingSettings, command_timeout_s: float) -> float:
    """The margin around a lost neighbour's last known position (m): it may fly on at v_max for stale_s (until it
    counts as lost) plus command_timeout_s (until its bridge zeroes its fans), then drift drift_m."""
    return settings.v_max_mps * (settings.stale_s + command_timeout_s) + settings.drift_m


@dataclass(frozen=True)
class Judged:
    """A remote state judged at one moment: the neighbour the barrier gets, how old the state is, and whether lost."""

    neighbour: Neighbour
    age_s: float
    lost: bool


def judge(state: RemoteState, now_timestamp: float, settings: FleetSharingSettings, command_timeout_s: float) -> Judged:
    """The neighbour a remote state stands for at Motive time `now_timestamp` (the newest frame this station read).

    Fresh (age <= stale_s): where it was, at the velocity it had, with the margin motion_bound(age) and the
    fleet's usual share. Lost: held at its last known position, velocity zero, with `lost_margin` and `lost_share`.
    A state from the future (the other station read a newer frame than this one) has age 0.
    """
    age = max(0.0, now_timestamp - state.timestamp)
    if age > settings.stale_s:
        return Judged(Neighbour(state.id, state.position, (0.0, 0.0, 0.0), lost_margin(settings, command_timeout_s),
                                settings.lost_share), age, True)
    speed = math.sqrt(sum(c * c for c in state.velocity))
    margin = motion_bound(age, speed, settings.v_max_mps, settings.a_max_mps2)
    return Judged(Neighbour(state.id, state.position, state.velocity, margin), age, False)
