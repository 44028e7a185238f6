"""`epoch_refused`: when a disarmed station takes a fresh epoch (pure, from two bridge statuses)."""

from __future__ import annotations

from firmware_bridge.shared.wire import N_REASONS, BridgeStatus, RejectReason
from groundstation.flight.link import epoch_refused


def status(accepted: int = 0, nonce: int = 7, **refused: int) -> BridgeStatus:
    rejected = [0] * N_REASONS
    for name, n in refused.items():
        rejected[RejectReason[name.upper()]] = n
    return BridgeStatus(accepted=accepted, rejected=tuple(rejected), session_nonce=nonce)


def test_refused_by_epoch_with_nothing_taken_is_a_refusal():
    assert epoch_refused(status(epoch_busy=3), status(epoch_busy=23), sent_between=20)
    assert epoch_refused(status(epoch_reused=1), status(epoch_reused=5), sent_between=4)


def test_own_commands_taken_or_none_sent_or_a_new_bridge_session_is_not():
    before = status(accepted=10, epoch_busy=3, disarmed=40)
    assert not epoch_refused(before, status(accepted=10, epoch_busy=9, disarmed=45), 5)  # a replay beside us
    assert not epoch_refused(before, status(accepted=12, epoch_reused=2, epoch_busy=3, disarmed=40), 5)
    assert not epoch_refused(before, status(accepted=10, epoch_busy=9, disarmed=40), 0)  # we sent nothing
    assert not epoch_refused(before, status(accepted=0, epoch_busy=9, nonce=8), 5)  # the bridge restarted
    assert not epoch_refused(before, status(accepted=10, epoch_busy=3, disarmed=40), 5)  # nothing refused
