"""The emulated gondola: the motor board and the BNO055 behind two pseudo-terminals (raw mode).

A bridge opens the two device paths (`motor_path`, `imu_path`) as it would open /dev/ttyAMA1 and /dev/serial0
on the Pi; the gondola reads the motor line into a `MotorBoard` and answers the BNO055 register protocol with a
`Bno055Emulator`. A `Gondola` is the two chips and their ptys; a `GondolaHub` serves them: one thread, one
select() over the ptys of one or N gondolas, one wake pipe, a pass every 2 ms at most. A gondola on its own is
a hub of one (`Gondola.start()` makes it).

For the lab emulator (someone embedding this in a physics loop)::

    gondola = Gondola(config, truth=lambda t: ImuTruth(q_nb, omega_b, accel_b))   # t: seconds since it was made
    with gondola:                       # start(): ptys + a hub of one to serve them; close() on exit
        print(gondola.motor_path, gondola.imu_path)
        ... every physics step:
        fx, fy, fz, tau_z = gondola.wrench()     # fans' lag advanced to now; at the gondola (apply through L)

    with GondolaHub([Gondola(...), Gondola(...)]) as hub:   # N gondolas, one serving thread; close() closes them
        hub.gondolas[1].motor_path

`truth` is called from the serving thread at the IMU rate (keep it cheap and thread-safe: e.g. return the last
state the physics step stored). Time is `clock()` (default time.monotonic) minus the start time. The plant applies
the wrench through the paper's input map L, which adds the lever-arm roll and pitch torques; see
`MotorBoard.generalized_force`.

`motor_path` and `imu_path` are symlinks `<link_dir>/motor` and `<link_dir>/imu` to the current ptys (by default
`link_dir` is a fresh temporary directory, removed by `close()`; `link_dir=None` hands out the raw /dev/pts paths).
Two reasons: `replug_motor()` / `replug_imu()` stand for a cable pulled and put back (new pty, same path); and a
bridge whose gondola went away keeps reopening its port, which with a raw /dev/pts/N path would capture the next,
unrelated pty that gets the same number (another test's gondola) -- a symlink that is gone cannot be reopened.
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import sys
import tempfile
import threading
import time
import tty
from collections.abc import Callable, Collection, Sequence
from pathlib import Path

from firmware_bridge.shared.motor_packet import MotorPacket
from groundstation.emulator.bno055 import Bno055Emulator, ImuTruth, TruthSource, at_rest
from groundstation.emulator.motor_board import MotorBoard

POLL_S = 0.002  # longest wait between two passes (the BNO055 refreshes its registers and times out commands then)


class _Pty:
    """One pseudo-terminal pair in raw mode; we keep the slave open too, so a bridge can close and reopen it."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        tty.setraw(self.master)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


class Gondola:
    """Motor board + BNO055 on pseudo-terminals, served by a `GondolaHub`. Thread-safe `wrench()`; `close()` always
    (or use `with`)."""

    def __init__(
        self,
        config=None,
        truth: TruthSource | None = None,
        *,
        realism: str | None = "config",
        link_dir: str | os.PathLike | None = "auto",
        imu_reset_time_s: float = 0.65,
        imu_overrun_probability: float = 0.0,
        seed: int | None = None,
        clock: Callable[[], float] = time.monotonic,
        on_packet: Callable[[float, MotorPacket], None] | None = None,
        on_fans: Callable[[float, tuple[float, ...], tuple[float, ...]], None] | None = None,
    ) -> None:
        """`config`: a SystemConfig (default: the GT-MAB defaults). `realism`: "config" follows
        `config.emulator.realism`; "lab" or "ideal" force it (ideal: no fan lag, no gyro noise or bias).
        `on_packet(t, packet)` is called for every good motor packet (t on the gondola's clock), and then
        `on_fans(*board.lag_state())`: the fans' wrench now and where it is heading (from the serving thread,
        with the gondola's lock held: keep it short)."""
        if config is None:
            from groundstation.config import SystemConfig

            config = SystemConfig()
        self.config = config
        mode = config.emulator.realism if realism == "config" else realism
        if mode not in ("lab", "ideal"):
            raise ValueError(f'realism must be "config", "lab" or "ideal", got {realism!r}')
        self.lab = mode == "lab"
        r = config.realism
        self.clock = clock
        self._t0 = clock()
        self._lock = threading.Lock()
        self._on_packet = on_packet
        self._on_fans = on_fans
        self.board = MotorBoard(config.actuators, r.fan_time_constant_s if self.lab else 0.0,
                                on_packet=self._board_packet)
        silent = [(f.start_s, f.start_s + f.duration_s) for f in config.emulator.faults if f.kind == "imu_silent"]
        self._truth = truth or at_rest
        self.imu = Bno055Emulator(
            self._truth_at, config.bridge.imu_mounting,
            gyro_noise_dps=r.gyro_noise_dps if self.lab else 0.0,
            gyro_bias_dps=r.gyro_bias_dps if self.lab else (0.0, 0.0, 0.0),
            rate_hz=r.imu_rate_hz, seed=config.emulator.seed if seed is None else seed,
            reset_time_s=imu_reset_time_s, overrun_probability=imu_overrun_probability, silent_windows=silent,
        )
        self._own_link_dir = link_dir == "auto"
        self.link_dir = Path(tempfile.mkdtemp(prefix="gondola-")) if self._own_link_dir else (
            Path(link_dir) if link_dir is not None else None)
        self._motor: _Pty | None = None
        self._imu: _Pty | None = None
        self._own_hub: GondolaHub | None = None  # the hub of one that start() made, closed with the gondola
        self._wake_server: Callable[[], None] | None = None  # the serving hub's wake-up: other ptys to wait on
        self.imu_dropped_bytes = 0
        self.serve_errors = 0

    # ------------------------------------------------------------------ time and truth
    def now(self) -> float:
        """Seconds since the gondola was made (the clock of faults, truth and the fans' lag)."""
        return self.clock() - self._t0

    def _truth_at(self, t: float) -> ImuTruth:
        return self._truth(t)

    def _board_packet(self, packet: MotorPacket) -> None:
        if self._on_packet is not None:
            self._on_packet(self.board.time_s, packet)
        if self._on_fans is not None:
            self._on_fans(*self.board.lag_state())

    # ------------------------------------------------------------------ life cycle
    def start(self) -> Gondola:
        """Open the ptys and serve them from a hub of its own (`GondolaHub([self])`), closed by `close()`."""
        self._own_hub = GondolaHub([self]).start()
        return self

    def open(self, wake_server: Callable[[], None] | None = None) -> None:
        """Open the ptys and publish their links (the hub that serves this gondola calls it); `wake_server` is
        called when the ptys change (a replug, a close), from the thread that changed them, so that the server
        waits on the new ones."""
        self._wake_server = wake_server
        self._motor = _Pty()
        self._imu = _Pty()
        self._publish_links()

    def close(self) -> None:
        """Close the ptys and remove the links (idempotent); a gondola that `start()`ed stops its hub first."""
        hub, self._own_hub = self._own_hub, None
        if hub is not None:
            hub.close()  # stops the serving thread, then closes this gondola (back here, with no hub left)
            return
        with self._lock:
            for p in (self._motor, self._imu):
                if p is not None:
                    p.close()
            self._motor = self._imu = None
        if self._wake_server is not None:
            self._wake_server()
        if self.link_dir is not None:
            for name in ("motor", "imu"):
                try:
                    (self.link_dir / name).unlink()
                except OSError:
                    pass
            if self._own_link_dir:
                try:
                    self.link_dir.rmdir()
                except OSError:
                    pass

    def __enter__(self) -> Gondola:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def _publish_links(self) -> None:
        if self.link_dir is None:
            return
        self.link_dir.mkdir(parents=True, exist_ok=True)
        for name, p in (("motor", self._motor), ("imu", self._imu)):
            assert p is not None
            tmp = self.link_dir / f".{name}.tmp"
            try:
                tmp.unlink()
            except FileNotFoundError:
                pass
            os.symlink(p.path, tmp)
            os.replace(tmp, self.link_dir / name)

    @property
    def motor_path(self) -> str:
        """The device a bridge opens for the motor board (a symlink under link_dir if one was given)."""
        if self.link_dir is not None:
            return str(self.link_dir / "motor")
        assert self._motor is not None, "start() the gondola first"
        return self._motor.path

    @property
    def motor_pty(self) -> str:
        """The raw /dev/pts path of the motor line now (changes on replug)."""
        assert self._motor is not None, "start() the gondola first"
        return self._motor.path

    @property
    def imu_pty(self) -> str:
        assert self._imu is not None, "start() the gondola first"
        return self._imu.path

    @property
    def imu_path(self) -> str:
        if self.link_dir is not None:
            return str(self.link_dir / "imu")
        assert self._imu is not None, "start() the gondola first"
        return self._imu.path

    def replug_motor(self) -> None:
        """Pull the motor cable and put it back: the old pty goes away (the bridge's writes fail), a new one
        appears at the same `motor_path` (needs link_dir). The board keeps its last packet, like a powered PCB."""
        self._replug("motor")

    def replug_imu(self) -> None:
        self._replug("imu")

    def _replug(self, which: str) -> None:
        if self.link_dir is None:
            raise RuntimeError("replugging needs a link_dir (stable device paths)")
        with self._lock:
            old = self._motor if which == "motor" else self._imu
            new = _Pty()
            if which == "motor":
                self._motor = new
            else:
                self._imu = new
            self._publish_links()
            if old is not None:
                old.close()
        if self._wake_server is not None:
            self._wake_server()

    # ------------------------------------------------------------------ the wrench
    def _advance_to(self, t: float) -> None:
        dt = t - self.board.time_s
        if dt > 0:
            self.board.advance(dt)

    def wrench(self, now: float | None = None) -> tuple[float, float, float, float]:
        """(fx, fy, fz, tau_z) the fans make at `now` (default: the gondola clock now), lag included."""
        t = self.now() if now is None else now
        with self._lock:
            self._advance_to(t)
            return self.board.wrench()

    def fan_thrusts(self) -> tuple[float, ...]:
        with self._lock:
            self._advance_to(self.now())
            return self.board.fan_thrusts()

    def set_imu_silent(self, windows: Sequence[tuple[float, float]]) -> None:
        """Make the BNO055 stop answering within each (start, end) of `windows` (the gondola's clock, `now()`),
        instead of the windows set before (a rescheduled fault replaces its earlier times, as Motive's do)."""
        with self._lock:
            self.imu.set_silent_windows(windows)

    # ------------------------------------------------------------------ served by the hub's thread
    def poll_fds(self) -> list[int]:
        """The descriptors to wait on: the two pty masters (none once closed)."""
        with self._lock:
            return [p.master for p in (self._motor, self._imu) if p is not None]

    def service(self, ready: Collection[int], now: float) -> None:
        """One pass for this gondola: read what is `ready` (descriptors from poll_fds), feed the motor board and
        the BNO055, answer, and let the BNO055 refresh its registers (`now`: this gondola's clock)."""
        with self._lock:
            m, i = self._motor, self._imu
        for p in (m, i):
            if p is None or p.master not in ready:
                continue
            try:
                data = os.read(p.master, 4096)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:  # EIO while nobody has the slave open (cannot happen: we hold it) or replugged
                self.serve_errors += 1
                continue
            if not data:
                continue
            with self._lock:
                if p is m and self._motor is m:
                    self._advance_to(now)
                    self.board.feed(data)
                elif p is i and self._imu is i:
                    out = self.imu.feed(data, now)
                    if out:
                        self._send_imu(i, out)
        with self._lock:
            if self._imu is not None:
                out = self.imu.poll(now)
                if out:
                    self._send_imu(self._imu, out)

    def _send_imu(self, p: _Pty, data: bytes) -> None:
        try:
            os.write(p.master, data)
        except (BlockingIOError, OSError):  # the host is not reading and the pty buffer is full
            self.imu_dropped_bytes += len(data)

    # ------------------------------------------------------------------ reporting
    def stats(self) -> dict:
        with self._lock:
            c = self.board.counters
            i = self.imu.counters
            return {
                "packets_good": c.good, "packets_bad": c.bad, "bad_checksum": c.bad_checksum, "bad_range": c.bad_range,
                "truncated": c.truncated, "wrong_format": c.wrong_format, "wrong_id": c.wrong_id,
                "skipped_bytes": c.skipped_bytes, "imu_requests": i.requests, "imu_samples": i.samples,
                "imu_errors_sent": dict(i.errors_sent), "imu_silent_bytes": i.silent_bytes, "imu_resets": i.resets,
            }


class GondolaHub:
    """One or N gondolas served by one thread: one select() over all their ptys, one wake-up every POLL_S.

    The lab emulator with N blimps uses it: N serving threads would wake N times as often and contend for the
    GIL with the physics; one thread costs the same wake-ups for any N and only the per-gondola work grows.
    `start()` opens every gondola's ptys; `close()` stops the thread, then closes the gondolas (or use `with`).
    Its wake pipe ends the select() early: on close, and when a gondola's ptys changed (a replug, a close).
    """

    def __init__(self, gondolas: Sequence[Gondola]) -> None:
        self.gondolas = list(gondolas)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake_r, self._wake_w = os.pipe()

    def start(self) -> GondolaHub:
        try:
            for g in self.gondolas:
                g.open(wake_server=self._wake)
        except BaseException:
            self.close()  # the gondolas opened so far, and the wake pipe
            raise
        self._thread = threading.Thread(target=self._serve, name="gondolas", daemon=True)
        self._thread.start()
        return self

    @property
    def native_id(self) -> int | None:
        """The serving thread's kernel thread id (for per-thread CPU accounting), None before start()."""
        return self._thread.native_id if self._thread is not None else None

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except OSError:  # closed (the hub is stopping), or full (a wake-up is already pending)
            pass

    def close(self) -> None:
        """Stop the serving thread, close every gondola and the wake pipe (idempotent)."""
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close_gondolas()
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        self._wake_r = self._wake_w = -1

    def _close_gondolas(self) -> None:
        for g in self.gondolas:
            g.close()

    def __enter__(self) -> GondolaHub:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def _serve(self) -> None:
        """Serve the gondolas whose ptys have bytes as they come; every POLL_S, a pass that serves the chips that
        are due (the BNO055s refresh their registers at their own rate and time out half-sent commands). With N
        blimps the ptys wake us ~250 N times a second: each wake serves only the gondolas it concerns, and the
        descriptors stay registered with one epoll between wakes (select() handed the kernel all 2 N + 1 of them
        on every wake), so the cost per wake does not grow with N."""
        gondolas = self.gondolas
        poller, owner = self._poller()
        next_pass = time.monotonic()
        try:
            while not self._stop.is_set():
                try:
                    events = poller.poll(max(0.0, next_pass - time.monotonic()))
                except OSError:  # (EINTR is retried by Python itself)
                    poller.close()
                    poller, owner = self._poller()
                    continue
                now = time.monotonic()
                ready = {fd for fd, _ in events}
                serve = {owner[fd] for fd in ready if fd in owner}
                if now >= next_pass:  # the pass: only the chips that have something to do (a full service costs more)
                    next_pass = next_pass + POLL_S if now < next_pass + POLL_S else now + POLL_S
                    serve.update(g for g in gondolas if g.imu.due(g.now()))
                for g in serve:
                    g.service(ready, g.now())
                if self._wake_r in ready:  # a gondola's ptys changed, or close()
                    try:
                        os.read(self._wake_r, 64)
                    except OSError:
                        pass
                    poller.close()
                    poller, owner = self._poller()
        finally:
            poller.close()

    def _poller(self) -> tuple[select.epoll, dict[int, Gondola]]:
        """An epoll of the descriptors to wait on (the wake pipe, every gondola's ptys), and the gondola of each."""
        fds, owner = self._fds()
        poller = select.epoll()
        for fd in fds:
            try:
                poller.register(fd, select.EPOLLIN)
            except OSError:  # closed since _fds (a replug in between): the wake pipe brings the new ones
                pass
        return poller, owner

    def _fds(self) -> tuple[list[int], dict[int, Gondola]]:
        """The descriptors to wait on, and the gondola each belongs to."""
        fds = [self._wake_r]
        owner: dict[int, Gondola] = {}
        for g in self.gondolas:
            for fd in g.poll_fds():
                fds.append(fd)
                owner[fd] = g
        return fds, owner


# ---------------------------------------------------------------------------------------------- CLI
def _motion(kind: str) -> TruthSource:
    if kind == "rest":
        return at_rest
    import math

    def yawing(t: float) -> ImuTruth:  # a slow turn on the spot: 10 deg/s of yaw
        rate = math.radians(10.0)
        half = 0.5 * rate * t
        return ImuTruth(q_nb=(math.cos(half), 0.0, 0.0, math.sin(half)), omega_b=(0.0, 0.0, rate))

    return yawing


def run_cli(args: argparse.Namespace, config) -> int:
    """`groundstation emulate gondola`: print the two device paths, serve until Ctrl-C or --duration."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    interval = getattr(args, "print_interval", 0.5) or 0.5
    gondola = Gondola(config, truth=_motion(getattr(args, "motion", "rest")),
                      link_dir=getattr(args, "link_dir", None) or "auto")
    with gondola:
        print(f"motor board: {gondola.motor_path}")
        print(f"BNO055:      {gondola.imu_path}")
        print(f"attach a bridge: firmware-bridge --motor-port {gondola.motor_path} --imu-port {gondola.imu_path} "
              f"--listen tcp/127.0.0.1:7447", flush=True)
        deadline = None if args.duration is None else time.monotonic() + args.duration
        last = None
        try:
            while not stop.is_set():
                wait = interval if deadline is None else min(interval, deadline - time.monotonic())
                if wait <= 0 or stop.wait(wait):
                    break
                w = gondola.wrench()
                s = gondola.stats()
                line = (f"t={gondola.now():7.2f}s  wrench fx={w[0]:+.4f} fy={w[1]:+.4f} fz={w[2]:+.4f} N  "
                        f"tau_z={w[3]:+.5f} N m  packets good={s['packets_good']} bad={s['packets_bad']}  "
                        f"imu requests={s['imu_requests']}")
                if line[13:] != last:
                    print(line, flush=True)
                    last = line[13:]
        except (KeyboardInterrupt, BrokenPipeError):  # Ctrl-C, or whoever read our output went away
            pass
    print("gondola stopped", file=sys.stderr)
    return 0
