"""The bridge's command rules as one pure object: a raw command sample and its arrival time in, a verdict out.

No I/O, no threads, no clock of its own, no numpy: `Bridge` (firmware_bridge/bridge.py) keeps the ports, the
threads and Zenoh and asks the gate; the tests ask it directly (tests/unit/test_command_gate.py, one test per
refusal reason). The rules are in two stages, so that the bridge can shed junk before it takes its motor lock:

- `screen(raw)` needs no state but the gate's fixed keys: size and version (`malformed`), on a secured link the MAC
  (`bad_mac`), flags and reserved bytes (`malformed`) and this bridge session's nonce (`bad_nonce`). It may run on
  any thread at once with anything else.
- `judge(command, t_rx_ns, groundstation_alive)` holds the state, in this order: the epoch (`epoch_reused`,
  `epoch_busy`, or taken; on a secured link every authenticated epoch is burnt the first time it is seen, whether
  it flies or is refused as busy), the sequence (`stale`), the delay (`delayed`: older than the epoch's learnt
  clock offset plus `max_command_delay_s`), shutting down, finite values, the sanity limits, the armed flag (a
  disarm releases the e-stop latch and cuts the fans), the e-stop latch and the station's liveliness token.
  The caller serialises calls to it (the bridge's motor lock).

The delay rule learns, per epoch, the smallest `arrival - sender_time_ns` of its commands (the one-way clock
offset plus the fastest transit seen; the two machines' clocks need not agree) and refuses a command whose own
difference exceeds it by more than `max_command_delay_s`. Only commands that passed `screen` teach it, and a held
back command can only raise the difference, so nobody without the secret can loosen the bound.

An epoch's first commands have nothing faster to be judged against: a lossy link that delivers them in one late
burst (the backlog of a TCP stall) would have them all applied, the oldest first. So an epoch's *armed* commands
fly only once the epoch has been seen for `epoch_hold_s` (bridge.epoch_hold_s, 0.1 s like the delay bound; by
arrivals, the bridge's clock): until then they
teach the offset, take the sequence and hold the epoch but are refused as `delayed` (`Verdict.settling`), and
disarmed ones cut the fans as always. A backlog drains within a round trip and the live commands behind it arrive
at the fastest transit, so by the time anything flies the offset is the live stream's. The station sends disarmed
commands from its first tick until it arms, so a normal start never meets the hold. What it leaves open (a link
late for the whole hold) is in docs/security.md section 4.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from firmware_bridge.shared.wire import (
    COMMAND,
    COMMAND_VERSION,
    Command,
    CommandAuth,
    RejectReason,
    WireError,
    decode_command,
)

MAX_EPOCHS_REMEMBERED = 65536  # a station start adds one; far more than a bridge session ever sees
_EPOCH_SEQ = struct.Struct("<II")  # at offset 4 of a command (docs/wire-formats.md section 1.1)
_NONCE = struct.Struct("<Q")  # at offset 40


@dataclass(frozen=True, slots=True)
class GateLimits:
    """The numbers the rules judge by (from `bridge.*`: firmware_bridge/config.py)."""

    max_force_n: float
    max_torque_nm: float
    command_timeout_s: float  # an epoch with no newer authenticated command for this long no longer holds the bridge
    max_command_delay_s: float
    require_groundstation: bool = True
    epoch_hold_s: float = 0.1  # an epoch's armed commands wait this long after its first arrival (0: not at all)


@dataclass(frozen=True, slots=True)
class Verdict:
    """What to do with one command: fly `command.wrench` (`reason` None), or refuse it for `reason`.

    `cut_fans`: a disarmed command: zeros to the motor board now. `estop_released`: that disarm released the
    e-stop latch. `epoch_taken`: the command started a new epoch (the sequence restarted). `settling`: an armed
    command refused as `delayed` because its epoch has not been seen for `epoch_hold_s` yet (a delay can be judged
    only against a faster command of the same epoch)."""

    reason: RejectReason | None
    command: Command | None = None
    cut_fans: bool = False
    estop_released: bool = False
    epoch_taken: bool = False
    settling: bool = False

    @property
    def accepted(self) -> bool:
        return self.reason is None


class CommandGate:
    """Epoch, nonce, sequence, delay, limits and e-stop state of one bridge session.

    `auth` None: an insecure link (no MAC, no nonce, any new epoch restarts the sequence and nothing is burnt)."""

    def __init__(self, limits: GateLimits, *, auth: CommandAuth | None, session_nonce: int) -> None:
        self.limits = limits
        self.auth = auth
        self.session_nonce = session_nonce
        self._timeout_ns = int(limits.command_timeout_s * 1e9)
        self._max_delay_ns = int(limits.max_command_delay_s * 1e9)
        self._hold_ns = int(limits.epoch_hold_s * 1e9)
        self.epoch: int | None = None
        self.newest_seq: int | None = None
        self.epochs_seen: set[int] = set()  # every authenticated epoch this session saw: never taken (again)
        self._busy_epochs: set[int] = set()  # those first seen while another epoch commanded
        self.epoch_active_ns: int | None = None  # arrival of the current epoch's last newer command
        self.offset_ns: int | None = None  # the current epoch's smallest arrival - sender time
        self.epoch_first_ns: int | None = None  # arrival of the current epoch's first command: its armed ones wait
        self.epoch_changes = 0
        self.estop_latched = False
        self.stopping = False

    # ------------------------------------------------------------------ the two stages
    def decide(self, raw: bytes, t_rx_ns: int, groundstation_alive: bool) -> Verdict:
        """`screen`, then `judge`: the whole rule set for one sample."""
        screened = self.screen(raw)
        if isinstance(screened, RejectReason):
            return Verdict(screened)
        return self.judge(screened, t_rx_ns, groundstation_alive)

    def looks_current(self, raw: bytes) -> bool:
        """Whether `raw` has the shape of the next command of the flying epoch (size, version, epoch, nonce, a newer
        seq), read without the MAC. The bridge lets such samples past its sample cap, so a flood of anything else
        cannot crowd the station's own stream out; a look-alike still has to pass `screen`. Safe without the
        caller's lock: it only reads two numbers that another thread may be changing, and a wrong guess only
        means the sample meets the cap."""
        if len(raw) != COMMAND.size or raw[0] != COMMAND_VERSION:
            return False
        epoch, seq = _EPOCH_SEQ.unpack_from(raw, 4)
        newest = self.newest_seq
        if epoch != self.epoch or newest is None or seq <= newest:
            return False
        return self.auth is None or _NONCE.unpack_from(raw, 40)[0] == self.session_nonce

    def screen(self, raw: bytes) -> Command | RejectReason:
        """The stateless checks, cheapest first: size and version, then (secured link) the MAC, then the rest of the
        decoding (flags, reserved bytes) and the session nonce. Junk without the secret costs one HMAC, no decode."""
        if len(raw) != COMMAND.size or raw[0] != COMMAND_VERSION:
            return RejectReason.MALFORMED
        if self.auth is not None and not self.auth.verify(raw):
            return RejectReason.BAD_MAC
        try:
            cmd = decode_command(raw)
        except WireError:
            return RejectReason.MALFORMED
        if self.auth is not None and cmd.nonce != self.session_nonce:
            return RejectReason.BAD_NONCE
        return cmd

    def judge(self, cmd: Command, t_rx_ns: int, groundstation_alive: bool) -> Verdict:
        """The rules with state, for a command that passed `screen` (the caller serialises calls)."""
        taken = cmd.epoch != self.epoch
        reason = self._take_epoch(cmd.epoch, t_rx_ns)
        if reason is not None:
            return Verdict(reason, cmd)
        delay = t_rx_ns - cmd.sender_time_ns
        self.offset_ns = delay if self.offset_ns is None else min(self.offset_ns, delay)
        if self.newest_seq is not None and cmd.seq <= self.newest_seq:
            return Verdict(RejectReason.STALE, cmd, epoch_taken=taken)
        if delay - self.offset_ns > self._max_delay_ns:
            return Verdict(RejectReason.DELAYED, cmd, epoch_taken=taken)
        self.newest_seq = cmd.seq
        self.epoch_active_ns = t_rx_ns
        return self._judge_values(cmd, groundstation_alive, taken, self._settling(t_rx_ns))

    def _settling(self, t_rx_ns: int) -> bool:
        """Whether the current epoch is younger (by arrivals) than its hold: too young to judge a delay by."""
        return self.epoch_first_ns is None or t_rx_ns - self.epoch_first_ns < self._hold_ns

    def _judge_values(self, cmd: Command, groundstation_alive: bool, taken: bool, settling: bool) -> Verdict:
        lim = self.limits
        if self.stopping:  # shutting down: the last packet must stay zeros
            return Verdict(RejectReason.DISARMED, cmd, epoch_taken=taken)
        if not cmd.is_finite():
            return Verdict(RejectReason.NOT_FINITE, cmd, epoch_taken=taken)
        if max(abs(cmd.fx), abs(cmd.fy), abs(cmd.fz)) > lim.max_force_n or abs(cmd.tau_z) > lim.max_torque_nm:
            return Verdict(RejectReason.OVER_LIMIT, cmd, epoch_taken=taken)
        if not cmd.armed:
            released = self.estop_latched
            self.estop_latched = False
            return Verdict(RejectReason.DISARMED, cmd, cut_fans=True, estop_released=released, epoch_taken=taken)
        if settling:
            return Verdict(RejectReason.DELAYED, cmd, epoch_taken=taken, settling=True)
        if self.estop_latched:
            return Verdict(RejectReason.ESTOP, cmd, epoch_taken=taken)
        if lim.require_groundstation and not groundstation_alive:
            return Verdict(RejectReason.NO_GROUNDSTATION, cmd, epoch_taken=taken)
        return Verdict(None, cmd, epoch_taken=taken)

    def _take_epoch(self, epoch: int, t_rx_ns: int) -> RejectReason | None:
        """Keep the current epoch, or take a new one (None), or refuse it."""
        if epoch == self.epoch:
            return None
        if self.auth is not None:  # a secured link: every authenticated epoch is burnt when first seen
            busy = self._current_is_commanding(t_rx_ns)
            if epoch in self.epochs_seen:  # the rest of a busy stream stays busy while the other one flies
                return RejectReason.EPOCH_BUSY if busy and epoch in self._busy_epochs else RejectReason.EPOCH_REUSED
            if len(self.epochs_seen) >= MAX_EPOCHS_REMEMBERED:
                raise RuntimeError("too many command epochs in one bridge session")  # unreachable in practice: fail closed
            self.epochs_seen.add(epoch)
            if busy:
                self._busy_epochs.add(epoch)
                return RejectReason.EPOCH_BUSY
        if self.epoch is not None:
            self.epoch_changes += 1
        self.epoch = epoch
        self.newest_seq = None
        self.offset_ns = None
        self.epoch_first_ns = t_rx_ns
        return None

    def _current_is_commanding(self, t_rx_ns: int) -> bool:
        return (self.epoch is not None and self.epoch_active_ns is not None
                and t_rx_ns - self.epoch_active_ns < self._timeout_ns)

    # ------------------------------------------------------------------ outside events
    def latch_estop(self) -> None:
        """Any e-stop sample: refuse armed commands until an authenticated disarm."""
        self.estop_latched = True

    def stop(self) -> None:
        """Shutting down: refuse every command from now on (as disarmed, without cutting twice)."""
        self.stopping = True


class SampleRateCap:
    """A token bucket over command samples: at most `rate_hz` per second on average, `burst` at once.

    The bridge applies it to every sample that does not look like the flying epoch's next command
    (`CommandGate.looks_current`) before anything else is read from it, so a flood costs one call per sample past
    the cap and never takes the station's own stream down with it. Not thread-safe: the caller serialises `admit`."""

    def __init__(self, rate_hz: float, burst: int) -> None:
        self.rate_per_ns = rate_hz * 1e-9
        self.burst = float(burst)
        self._tokens = float(burst)
        self._last_ns: int | None = None

    def admit(self, t_ns: int) -> bool:
        if self._last_ns is not None:
            self._tokens = min(self.burst, self._tokens + (t_ns - self._last_ns) * self.rate_per_ns)
        self._last_ns = t_ns
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False
