"""The dashboard process: poll telemetry, read keys, redraw at `dashboard.refresh_hz`, until `q` or a signal.

It runs in its own process (never inside the control loop's: a rich refresh holds the GIL for ~10 ms, see
docs/dashboard.md). One thread does everything: it waits on the keyboard with a short timeout, so a key (the
e-stop above all) is acted on within milliseconds rather than at the next frame, polls the telemetry ring every
TELEMETRY_POLL_S (often enough to see nearly every message at 20 Hz, so undecodable ones are counted), and redraws
when a frame is due or a key changed something. The terminal settings and the Zenoh session are restored and
closed on every exit path: `q`, Ctrl-C, SIGTERM, SIGHUP, or an exception.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.process
import signal
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from typing import Any, TextIO

from rich.console import Console
from rich.live import Live
from rich.panel import Panel
from rich.text import Text

from firmware_bridge.shared.scheduling import normal_scheduling
from firmware_bridge.shared.security import SecurityError
from groundstation.dashboard.fleet_link import FleetLink
from groundstation.dashboard.fleet_model import FleetDashboardState
from groundstation.dashboard.fleet_view import build_fleet_view
from groundstation.dashboard.keyboard import FLEET_KEY_ACTIONS, Keyboard
from groundstation.dashboard.link import DashboardLink, open_dashboard_session
from groundstation.dashboard.model import DashboardState
from groundstation.dashboard.status import status_line, waiting_line
from groundstation.dashboard.view import build_view
from groundstation.records import Telemetry

TELEMETRY_POLL_S = 0.02
PLAIN_INTERVAL_S = 1.0
OPERATOR_LABELS = {"arm": "ARM", "disarm": "DISARM", "reset": "RESET"}


def run_dashboard(config, connect_endpoints: Sequence[str], blimp_id: str, *, plain: bool | None = None) -> int:
    """Run the dashboard of blimp `blimp_id`, connecting to `connect_endpoints` (the ground station listens there).

    `config` is the SystemConfig (link settings, `dashboard.refresh_hz`, `dashboard.stale_after_s`,
    `dashboard.operator`); on a secured link the session is opened as `dashboard` (a viewer) or `operator-<name>`
    with the lab's keys of `link.tls` (a `SecurityError` before anything is drawn when they are missing or bad). The
    live view needs a terminal on stdout; with `plain` (default: when stdout is not a terminal) it prints a status line a
    second instead. Returns 0 after `q`; SIGTERM/SIGHUP raise SystemExit(128 + the signal number) and Ctrl-C
    raises KeyboardInterrupt, each after the terminal was restored and the session closed. Call it in the main
    thread of a process of its own (spawned, never forked from a process that opened a Zenoh session).
    """
    if plain is None:
        plain = not sys.stdout.isatty()
    endpoints = [str(e) for e in connect_endpoints]
    with _signals_raise():
        session = open_dashboard_session(config, endpoints, [blimp_id])
        try:
            link = DashboardLink(session, config.link, blimp_id, config.dashboard.operator)
            state = DashboardState(link.telemetry_key, time.monotonic(), config.dashboard.stale_after_s, tuple(endpoints),
                                   name=config.blimp.name, viewer=not link.may_operate)
            if plain:
                return _run_plain(link, state, sys.stdout)
            return _run_live(link, state, config.dashboard.refresh_hz)
        finally:
            session.close()


def spawn_dashboard(config, connect_endpoints: Sequence[str], blimp_id: str) -> multiprocessing.process.BaseProcess:
    """Start `run_dashboard` in a fresh interpreter (spawn: the caller may have a Zenoh session open) and return it.

    The child shares the caller's terminal (its keys are read from fd 0 or /dev/tty); the caller must not print
    to that terminal while it runs. It is a daemon process: when the caller exits, multiprocessing sends it
    SIGTERM and it restores the terminal. Its exit code is 0 after `q`.
    """
    return _spawn(f"dashboard-{blimp_id}", run_dashboard, config, [str(e) for e in connect_endpoints], blimp_id)


def _spawn(name: str, run: Any, *args: Any) -> multiprocessing.process.BaseProcess:
    context = multiprocessing.get_context("spawn")
    process = context.Process(target=_dashboard_process, args=(run, *args), name=name, daemon=True)
    process.start()
    return process


def _dashboard_process(run: Any, *args: Any) -> None:
    """A dashboard's process: `run(*args)` (run_dashboard or run_fleet_dashboard), its exit code the process's."""
    normal_scheduling()  # started by the real-time ground station: rendering must never compete with its tick
    try:
        code = run(*args)
    except SecurityError as exc:
        print(f"dashboard: {exc}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:  # Ctrl-C reaches the whole foreground group; no traceback over the caller's screen
        code = 130
    sys.exit(code)


def poll_telemetry(link: DashboardLink, state: DashboardState, now: float) -> bool:
    """Take the newest telemetry payload into `state` (undecodable ones are counted); True if one arrived."""
    payload = link.latest_payload()
    if payload is None:
        return False
    try:
        message = Telemetry.from_wire(payload)
    except Exception as exc:  # anything a sender can put on the key must end up counted, never raised
        state.on_bad(f"{type(exc).__name__}: {exc}"[:120], now)
        return True
    state.on_telemetry(message, now)
    return True


def handle_action(link: DashboardLink, state: DashboardState, action: str, now: float) -> None:
    """Publish what a key asks for and put a confirmation (or the failure) in the view."""
    try:
        if action == "estop":
            sent = link.estop()
            label, level = "E-STOP", "alarm"
        else:
            sent = link.request(action)
            label, level = OPERATOR_LABELS.get(action, action.upper()), "info"
    except Exception as exc:  # a closed or broken session must not end the view the operator is watching
        state.note(f"{action.upper()} NOT SENT: {exc}", "alarm", now)
        return
    note = f"{label} sent (seq {sent.seq}) on {sent.key}"
    if not sent.matched:
        note += " - no subscriber yet!"
        level = "alarm" if action == "estop" else "warn"
    state.note(note, level, now)


# ---------------------------------------------------------------------------------------------- the two views
def _run_live(link: DashboardLink, state: DashboardState, refresh_hz: float) -> int:
    period = 1.0 / refresh_hz
    console = Console()
    with Keyboard() as keyboard, Live(console=console, screen=True, auto_refresh=False,
                                      redirect_stdout=False, redirect_stderr=False) as live:
        state.keyboard = keyboard.available
        next_frame = time.monotonic()
        while True:
            now = time.monotonic()
            poll_telemetry(link, state, now)
            if now >= next_frame:
                live.update(_render(state, now, console), refresh=True)
                next_frame = max(next_frame + period, now)  # after a long stall, no burst of catch-up frames
            actions = keyboard.wait(min(next_frame, now + TELEMETRY_POLL_S) - time.monotonic())
            for action in actions:
                if action == "quit":
                    return 0
                handle_action(link, state, action, time.monotonic())
            if actions:
                next_frame = time.monotonic()  # show the confirmation now, not at the next frame


def _render(state: DashboardState, now: float, console: Console):
    width, height = console.size
    try:
        return build_view(state, now, width, height)
    except Exception as exc:  # telemetry that decodes but breaks a panel: say so, keep the keys working
        return Panel(Text(f"cannot render the telemetry: {type(exc).__name__}: {exc}\n"
                          "keys still work: [space] E-STOP  [q] quit view"), border_style="red")


def _run_plain(link: DashboardLink, state: DashboardState, out: TextIO) -> int:
    next_line = time.monotonic()
    while True:
        now = time.monotonic()
        poll_telemetry(link, state, now)
        if now >= next_line:
            next_line += PLAIN_INTERVAL_S
            out.write(_plain_line(state, now) + "\n")
            out.flush()
        time.sleep(TELEMETRY_POLL_S)


def _plain_line(state: DashboardState, now: float) -> str:
    if state.latest is None:
        return waiting_line(state.telemetry_key, state.waited_s(now))
    line = status_line(state.latest)
    if state.is_stale(now):
        line = f"[telemetry stale {state.age_s(now):.1f} s] {line}"
    if state.bad:
        line += f" | bad telemetry {state.bad}"
    return line


# ---------------------------------------------------------------------------------------------- the fleet's view
def run_fleet_dashboard(config, connect_endpoints: Sequence[str], *, plain: bool | None = None) -> int:
    """The fleet dashboard: every blimp whose telemetry reaches `connect_endpoints` (a station, or a router that
    several stations use), one line each, the selected one in detail; space e-stops them all. Same exits, signals
    and clean-up as `run_dashboard`."""
    if plain is None:
        plain = not sys.stdout.isatty()
    endpoints = [str(e) for e in connect_endpoints]
    with _signals_raise():
        session = open_dashboard_session(config, endpoints)
        try:
            link = FleetLink(session, config.link, config.dashboard.operator)
            state = FleetDashboardState(time.monotonic(), config.dashboard.stale_after_s, tuple(endpoints),
                                        config.link.key_prefix, viewer=not link.may_operate)
            if plain:
                return _run_fleet_plain(link, state, sys.stdout)
            return _run_fleet_live(link, state, config.dashboard.refresh_hz)
        finally:
            session.close()


def spawn_fleet_dashboard(config, connect_endpoints: Sequence[str]) -> multiprocessing.process.BaseProcess:
    """`run_fleet_dashboard` in a spawned process (as `spawn_dashboard`)."""
    return _spawn("dashboard-fleet", run_fleet_dashboard, config, [str(e) for e in connect_endpoints])


def poll_fleet_telemetry(link: FleetLink, state: FleetDashboardState, now: float) -> bool:
    """Take every waiting telemetry payload into `state` (undecodable ones are counted); True if any arrived."""
    arrived = link.payloads()
    for blimp_id, payload in arrived:
        link.know(blimp_id)  # its e-stop publisher exists from its first message on
        try:
            message = Telemetry.from_wire(payload)
        except Exception as exc:  # counted, never raised
            state.on_bad(blimp_id, f"{type(exc).__name__}: {exc}"[:120], now)
            continue
        state.on_telemetry(blimp_id, message, now)
    return bool(arrived)


def handle_fleet_action(link: FleetLink, state: FleetDashboardState, action: str, now: float) -> None:
    """What a key of the fleet view asks for: selection, e-stop all / selected, a request to the selected blimp."""
    if action in ("up", "down"):
        state.select(-1 if action == "up" else 1)
        return
    if action.startswith("select"):
        state.select_index(int(action.removeprefix("select")) - 1)
        return
    selected = state.selected_id
    try:
        if action == "estop_all":
            sent = link.estop_all()
            unheard = [s.key for s in sent if not s.matched]
            text = f"E-STOP ALL sent to {len(sent)} blimps" + (f" - no subscriber on {', '.join(unheard)}!" if unheard else "")
            state.note(text if sent else "E-STOP ALL: no blimp seen yet!", "alarm", now)
            return
        if selected is None:
            state.note(f"{action}: no blimp seen yet", "warn", now)
            return
        one = link.estop(selected) if action == "estop" else link.request(selected, action)
    except Exception as exc:  # a broken session must not end the view
        state.note(f"{action.upper()} NOT SENT: {exc}", "alarm", now)
        return
    label = "E-STOP" if action == "estop" else OPERATOR_LABELS.get(action, action.upper())
    level = "alarm" if action == "estop" else "info"
    note = f"{label} blimp {selected} sent (seq {one.seq})"
    if not one.matched:
        note += " - no subscriber yet!"
        level = "alarm" if action == "estop" else "warn"
    state.note(note, level, now)


def _run_fleet_live(link: FleetLink, state: FleetDashboardState, refresh_hz: float) -> int:
    period = 1.0 / refresh_hz
    console = Console()
    with Keyboard(FLEET_KEY_ACTIONS) as keyboard, Live(console=console, screen=True, auto_refresh=False,
                                                       redirect_stdout=False, redirect_stderr=False) as live:
        state.keyboard = keyboard.available
        next_frame = time.monotonic()
        while True:
            now = time.monotonic()
            poll_fleet_telemetry(link, state, now)
            if now >= next_frame:
                width, height = console.size
                try:
                    screen = build_fleet_view(state, now, width, height)
                except Exception as exc:  # keep the keys (space: e-stop all) working whatever the telemetry says
                    screen = Panel(Text(f"cannot render the telemetry: {type(exc).__name__}: {exc}\n"
                                        "keys still work: [space] E-STOP ALL  [q] quit view"), border_style="red")
                live.update(screen, refresh=True)
                next_frame = max(next_frame + period, now)
            actions = keyboard.wait(min(next_frame, now + TELEMETRY_POLL_S) - time.monotonic())
            for action in actions:
                if action == "quit":
                    return 0
                handle_fleet_action(link, state, action, time.monotonic())
            if actions:
                next_frame = time.monotonic()


def _run_fleet_plain(link: FleetLink, state: FleetDashboardState, out: TextIO) -> int:
    next_line = time.monotonic()
    while True:
        now = time.monotonic()
        poll_fleet_telemetry(link, state, now)
        if now >= next_line:
            next_line += PLAIN_INTERVAL_S
            if not state.blimps:
                out.write(waiting_line(f"{state.key_prefix}/*/telemetry", state.waited_s(now)) + "\n")
            for blimp in state.blimps.values():
                out.write(_plain_line(blimp, now) + "\n")
            out.flush()
        time.sleep(TELEMETRY_POLL_S)


# ---------------------------------------------------------------------------------------------- signals
@contextlib.contextmanager
def _signals_raise() -> Iterator[None]:
    """SIGTERM/SIGHUP raise SystemExit (128 + signum) so every `finally` runs; later signals are ignored.

    Ignoring repeats matters: a second SIGTERM (or Ctrl-C) while the terminal is being restored or the session
    closed would otherwise abort the clean-up half way. SIGINT keeps raising KeyboardInterrupt, once.
    """
    exiting = False

    def on_signal(signum: int, _frame) -> None:
        nonlocal exiting
        if exiting:
            return
        exiting = True
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + signum)

    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set from the main thread; the caller then owns the signals
        return
    watched = (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)
    previous = {s: signal.signal(s, on_signal) for s in watched}
    try:
        yield
    finally:
        exiting = True
        for s, handler in previous.items():
            signal.signal(s, handler)
