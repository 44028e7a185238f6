"""The bridge's own authentication of commands (in process, its own Zenoh session, the emulated gondola on ptys):
every command of a secured link needs the MAC under the blimp's secret and this bridge session's nonce; a new epoch
is taken only from such a command, never twice in a session, and not while another epoch commands. Each refusal
has its own counter; a refused command never changes what the fans do. An insecure link keeps the old rules and
says so in every status. E-stops need no authentication."""

from __future__ import annotations

import time

import pytest
from recording_gondola import RecordingGondola, poll

from firmware_bridge.bridge import Bridge
from firmware_bridge.config import load_bridge_config
from firmware_bridge.shared.mixer import Mixer
from firmware_bridge.shared.motor_packet import PacketEncoder
from firmware_bridge.shared.security import SecurityError, read_command_secret
from firmware_bridge.shared.typed_config import to_plain
from firmware_bridge.shared.wire import BridgeState, CommandAuth, RejectReason, decode_status, encode_command, encode_estop, new_epoch
from groundstation.config import SystemConfig

pytestmark = pytest.mark.e2e  # real ptys and Zenoh sessions: not a unit test

ZERO = (0, 0, 0, 0, 0, 0)
W = (0.01, 0.0, -0.02, 0.0)


def expected_packet(wrench):
    return PacketEncoder().packet(Mixer().duties(wrench))


class Rig(RecordingGondola):
    """The emulated gondola (its packets kept) and a bridge with the given link on its ptys."""

    def __init__(self, tmp_path, link: dict, command_timeout_s: float = 0.25, bridge: dict | None = None) -> None:
        # epoch_hold_s 0: these tests hand the bridge an armed first command, as a station arming on its first tick
        # would; the hold itself: tests/unit/test_command_gate.py and test_an_epochs_first_armed_commands_are_held.
        cfg = load_bridge_config([], {"link": link, "bridge": {"imu_enabled": False, "imu_reset_gpio": None,
                                                               "command_timeout_s": command_timeout_s,
                                                               "epoch_hold_s": 0.0, **(bridge or {})}})
        super().__init__(tmp_path / "dev")
        self.bridge = Bridge(cfg, motor_port=self.gondola.motor_path, imu_port=self.gondola.imu_path, listen=[], connect=[])

    @staticmethod
    def wait_for(pred, timeout=5.0) -> bool:  # generous: a loaded 2-vCPU VM starves the gondola's thread
        return poll(pred, timeout)

    def token(self):
        b = self.bridge
        tok = b.session.liveliness().declare_token(b.keys.alive_groundstation)
        assert self.wait_for(lambda: b.gs_alive)
        return tok

    def close(self) -> None:
        try:
            self.bridge.close()
        finally:
            self.gondola.close()


@pytest.fixture
def secured(tmp_path, lab_pki):
    rig = Rig(tmp_path, to_plain(lab_pki.link))
    try:
        rig.bridge.start()
        yield rig
    finally:
        rig.close()


@pytest.fixture
def station_auth(lab_pki):
    return CommandAuth(read_command_secret(lab_pki.link, "01"), "01")


def test_every_authentication_failure_is_refused_counted_and_moves_no_fan(secured, station_auth, lab_pki):
    b = secured.bridge
    tok = secured.token()  # noqa: F841 (kept alive)
    nonce = b.session_nonce
    other_blimp = CommandAuth(read_command_secret(lab_pki.link, "02"), "02")
    stranger = CommandAuth(bytes(32), "01")
    e1, e2 = new_epoch(), new_epoch()
    assert b.handle_command(encode_command(1, *W, epoch=e1, nonce=nonce)) is RejectReason.BAD_MAC  # no MAC at all
    assert b.handle_command(encode_command(1, *W, epoch=e1, nonce=nonce, auth=stranger)) is RejectReason.BAD_MAC
    assert b.handle_command(encode_command(1, *W, epoch=e1, nonce=nonce, auth=other_blimp)) is RejectReason.BAD_MAC
    tampered = bytearray(encode_command(1, *W, epoch=e1, nonce=nonce, auth=station_auth))
    tampered[32] ^= 0x40  # fz changed after signing
    assert b.handle_command(bytes(tampered)) is RejectReason.BAD_MAC
    assert b.handle_command(encode_command(1, *W, epoch=e1, nonce=nonce ^ 1, auth=station_auth)) is RejectReason.BAD_NONCE
    assert b.handle_command(encode_command(1, *W, epoch=e1, nonce=0, auth=station_auth)) is RejectReason.BAD_NONCE
    time.sleep(0.05)
    assert all(p.throttles == ZERO for _, p in secured.packets)  # nothing refused ever reached the fans
    assert b.epoch is None  # and no epoch was taken from them
    # the station's own command flies
    assert b.handle_command(encode_command(1, *W, epoch=e1, nonce=nonce, auth=station_auth)) is None
    assert secured.wait_for(lambda: secured.last_packet() == expected_packet(W))
    # a second station (a valid secret, its own epoch) while the first commands: refused
    assert b.handle_command(encode_command(1, 0, 0, -0.05, 0, epoch=e2, nonce=nonce, auth=station_auth)) is RejectReason.EPOCH_BUSY
    assert b.handle_command(encode_command(2, *W, epoch=e1, nonce=nonce, auth=station_auth)) is None
    s = b.snapshot()
    assert (s.rejected_by(RejectReason.BAD_MAC), s.rejected_by(RejectReason.BAD_NONCE), s.rejected_by(RejectReason.EPOCH_BUSY)) == (4, 2, 1)
    assert s.rejected_auth == 7 and s.accepted == 2 and s.session_nonce == nonce and not s.insecure
    assert secured.last_packet() == expected_packet(W)


def test_a_new_epoch_only_after_the_old_one_fell_silent_and_never_an_old_one_again(secured, station_auth):
    b = secured.bridge
    tok = secured.token()  # noqa: F841
    nonce = b.session_nonce
    e1, e2 = new_epoch(), new_epoch()
    assert b.handle_command(encode_command(1, *W, epoch=e1, nonce=nonce, auth=station_auth)) is None
    time.sleep(b.settings.command_timeout_s + 0.05)  # the first station fell silent (the watchdog zeroed the fans)
    assert b.state == BridgeState.TIMEOUT
    w2 = (0.0, 0.01, -0.03, 0.0)
    assert b.handle_command(encode_command(1, *w2, epoch=e2, nonce=nonce, auth=station_auth)) is None  # a restarted station
    assert secured.wait_for(lambda: secured.last_packet() == expected_packet(w2))
    time.sleep(b.settings.command_timeout_s + 0.05)
    # the first station's epoch, even with newer seqs and a valid MAC: a replay of an earlier stream, refused
    assert b.handle_command(encode_command(100, *W, epoch=e1, nonce=nonce, auth=station_auth)) is RejectReason.EPOCH_REUSED
    s = b.snapshot()
    assert s.epoch_changes == 1 and s.rejected_by(RejectReason.EPOCH_REUSED) == 1
    assert secured.last_packet().throttles == ZERO


def test_a_flood_is_capped_unread_and_never_crowds_out_the_flying_stream(tmp_path, lab_pki, station_auth):
    """Junk over the cap is dropped before it is read (counted as rate limited); the station's own commands, shaped
    as the next of the flying epoch, pass the cap, and every one of them is applied. An insider's look-alike (the
    right epoch, nonce and next seq, no MAC) passes the cap too, and is refused by its MAC."""
    # 100 a second, bursts of 10; the arrival times are the test's (50 ms of them), the watchdog's clock is real: a
    # long timeout keeps a slow machine's watchdog from cutting the fans while this loop runs
    rig = Rig(tmp_path, to_plain(lab_pki.link), command_timeout_s=5.0, bridge={"max_command_rate_hz": 100.0})
    try:
        rig.bridge.start()
        b = rig.bridge
        tok = rig.token()  # noqa: F841
        epoch, nonce, t = new_epoch(), b.session_nonce, time.monotonic_ns()

        def signed(seq: int) -> bytes:
            return encode_command(seq, *W, epoch=epoch, nonce=nonce, auth=station_auth, sender_time_ns=t)

        assert b.handle_command(signed(1), t) is None  # the first of an epoch meets the cap (a full bucket)
        junk = [bytes(64), b"\x02" + bytes(63), encode_command(1, *W, epoch=epoch, nonce=nonce)]
        for seq in range(2, 52):  # 50 ms of bridge time: 100 junk samples, a look-alike and the command per ms
            t += 1_000_000
            for i in range(100):
                b.handle_command(junk[i % 3], t)
            assert b.handle_command(encode_command(seq, *W, epoch=epoch, nonce=nonce, sender_time_ns=t), t) is RejectReason.BAD_MAC
            assert b.handle_command(signed(seq), t) is None
        s = b.snapshot()
        assert s.accepted == 51 and s.received == 1 + 50 * 102
        screened = s.rejected_by(RejectReason.MALFORMED) + s.rejected_by(RejectReason.BAD_MAC) - 50
        stale = s.rejected_by(RejectReason.STALE)  # the unsigned seq 1 (never: it fails its MAC first)
        assert stale == 0 and 9 <= screened <= 9 + 5 + 1  # the burst left, plus 100 Hz for 50 ms
        assert s.rejected_by(RejectReason.RATE_LIMITED) == 5000 - screened
        assert rig.wait_for(lambda: rig.last_packet() == expected_packet(W))
    finally:
        rig.close()


def test_a_recorded_stream_does_not_fly_after_the_bridge_restarts(tmp_path, lab_pki, station_auth):
    """The replay of item 5: a whole signed stream, recorded, sent again to a restarted bridge: refused (bad nonce)."""
    rig = Rig(tmp_path / "one", to_plain(lab_pki.link))
    recorded = []
    try:
        rig.bridge.start()
        tok = rig.token()
        epoch = new_epoch()
        for seq in range(1, 21):
            payload = encode_command(seq, *W, epoch=epoch, nonce=rig.bridge.session_nonce, auth=station_auth)
            recorded.append(payload)
            assert rig.bridge.handle_command(payload) is None
        tok.undeclare()
    finally:
        rig.close()
    rig = Rig(tmp_path / "two", to_plain(lab_pki.link))
    try:
        rig.bridge.start()
        tok = rig.token()  # kept alive: a ground station is even present
        assert all(rig.bridge.handle_command(p) is RejectReason.BAD_NONCE for p in recorded)
        time.sleep(0.05)
        assert all(p.throttles == ZERO for _, p in rig.packets)
        s = rig.bridge.snapshot()
        assert s.rejected_by(RejectReason.BAD_NONCE) == 20 and s.accepted == 0 and s.state == BridgeState.STARTING
    finally:
        rig.close()


def test_an_unauthenticated_disarm_does_not_release_the_estop_but_any_estop_latches(secured, station_auth):
    b = secured.bridge
    tok = secured.token()  # noqa: F841
    nonce, epoch = b.session_nonce, new_epoch()
    assert b.handle_command(encode_command(1, *W, epoch=epoch, nonce=nonce, auth=station_auth)) is None
    b.session.put(b.keys.estop, b"\x00garbage")  # any sample, undecodable, unauthenticated: latched
    assert secured.wait_for(lambda: b.estop_latched and secured.last_packet().throttles == ZERO)
    assert b.handle_command(encode_command(2, *W, armed=False, epoch=epoch, nonce=nonce)) is RejectReason.BAD_MAC
    assert b.estop_latched
    assert b.handle_command(encode_command(3, *W, epoch=epoch, nonce=nonce, auth=station_auth)) is RejectReason.ESTOP
    assert b.handle_command(encode_command(4, *W, armed=False, epoch=epoch, nonce=nonce, auth=station_auth)) is RejectReason.DISARMED
    assert not b.estop_latched  # the station's own disarm releases it
    b.session.put(b.keys.estop, encode_estop())
    assert secured.wait_for(lambda: b.snapshot().estops == 2)


def test_an_epochs_first_armed_commands_are_held(tmp_path, lab_pki, station_auth, caplog):
    """The default bridge.epoch_hold_s (0.1 s): an epoch's armed commands within 0.1 s of its first arrival are
    refused as delayed, said so in the log, and move no fan; the same stream flies from then on."""
    rig = Rig(tmp_path, to_plain(lab_pki.link), bridge={"epoch_hold_s": 0.1})
    try:
        rig.bridge.start()
        tok = rig.token()  # noqa: F841
        b, e1 = rig.bridge, new_epoch()
        t0 = time.monotonic_ns()
        with caplog.at_level("WARNING", logger="firmware_bridge"):
            for seq in range(1, 6):  # a late first burst: five commands, 10 ms apart when sent, arriving at once
                raw = encode_command(seq, *W, epoch=e1, nonce=b.session_nonce, auth=station_auth,
                                     sender_time_ns=t0 - (6 - seq) * 10_000_000)
                assert b.handle_command(raw, t0) is RejectReason.DELAYED
        assert "within bridge.epoch_hold_s of its epoch's first command" in caplog.text
        time.sleep(0.05)
        assert all(p.throttles == ZERO for _, p in rig.packets)
        raw = encode_command(6, *W, epoch=e1, nonce=b.session_nonce, auth=station_auth, sender_time_ns=t0 + 100_000_000)
        assert b.handle_command(raw, t0 + 100_000_000) is None
        assert rig.wait_for(lambda: rig.last_packet() == expected_packet(W))
        assert b.snapshot().rejected_by(RejectReason.DELAYED) == 5
    finally:
        rig.close()


def test_an_insecure_bridge_keeps_the_old_rules_and_flags_every_status(tmp_path):
    rig = Rig(tmp_path, {"security": "insecure"})
    try:
        rig.bridge.start()
        tok = rig.token()  # noqa: F841
        b = rig.bridge
        assert b.handle_command(encode_command(1, *W, epoch=5)) is None  # no MAC, no nonce: applied (today's rules)
        assert b.handle_command(encode_command(1, *W, epoch=6)) is None  # any new epoch restarts the sequence
        assert b.handle_command(encode_command(1, *W, epoch=5)) is None
        s = b.snapshot()
        assert s.insecure and s.epoch_changes == 2 and s.rejected_auth == 0
        got = []
        sub = b.session.declare_subscriber(b.keys.status, lambda smp: got.append(decode_status(smp.payload.to_bytes())))
        assert rig.wait_for(lambda: bool(got), 2.0) and got[-1].insecure
        del sub
    finally:
        rig.close()


def test_a_secured_bridge_without_its_secret_refuses_to_start_and_leaves_the_motor_port_alone(tmp_path, lab_pki):
    link = to_plain(lab_pki.link)
    link["tls"]["command_secret"] = str(tmp_path / "missing-{id}.secret")
    rig = Rig(tmp_path, link)
    try:
        with pytest.raises(SecurityError, match=r"missing-01\.secret: no such file"):
            rig.bridge.start()
        assert rig.bridge.session is None and rig.bridge._motor is None
    finally:
        rig.close()


def test_the_station_signs_with_the_bridges_nonce_and_holds_commands_until_it_knows_it(lab_pki):
    """GroundLink on a secured link: nothing is sent before a bridge status has given the session nonce, every
    command then carries it and a MAC the bridge accepts, and a vanished bridge (token gone) makes it wait again."""
    from zenoh.handlers import RingChannel

    from firmware_bridge.shared.typed_config import with_updates
    from firmware_bridge.shared.wire import BridgeStatus, decode_command, encode_status
    from groundstation.flight.link import GroundLink

    config = with_updates(SystemConfig(), {"link": to_plain(lab_pki.link)})
    link = GroundLink(config, listen=[], connect=[]).open()  # no endpoints: its own subscribers hear it
    try:
        s = link.session
        sent = s.declare_subscriber(link.keys.cmd, RingChannel(16))
        link.send_command((0.01, 0.0, -0.02, 0.0), True, time.monotonic())
        time.sleep(0.1)
        assert sent.try_recv() is None and link.counters.commands_held == 1
        token = s.liveliness().declare_token(link.keys.alive_bridge)
        s.put(link.keys.status, encode_status(BridgeStatus(session_nonce=0x1234)))
        time.sleep(0.1)
        link.poll(time.monotonic())
        assert link.bridge_nonce == 0x1234
        seq = link.send_command((0.01, 0.0, -0.02, 0.0), True, time.monotonic())
        time.sleep(0.1)
        sample = sent.try_recv()
        assert sample is not None
        raw = sample.payload.to_bytes()
        cmd = decode_command(raw)
        assert (cmd.seq, cmd.nonce, cmd.epoch) == (seq, 0x1234, link.epoch)
        assert CommandAuth(read_command_secret(lab_pki.link, "01"), "01").verify(raw)
        token.undeclare()
        time.sleep(0.1)
        link.poll(time.monotonic())
        assert link.bridge_nonce is None  # a restarted bridge has a new nonce: wait for its status
        link.send_command((0.0, 0.0, 0.0, 0.0), False, time.monotonic())
        assert link.counters.commands_held == 2
        del sent
    finally:
        link.close()
