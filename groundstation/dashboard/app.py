"""The dashboard process: poll telemetry, read keys, redraw at `dashboard.refresh_hz`, until `q` or a signal.

One loop for one blimp and for a fleet: the state is always a `FleetDashboardState` (one blimp's dashboard is a
fleet of that blimp, known from the start) and the link a `DashboardLink`; what differs is the `Screen`: the
one-blimp detail view with its keys (space: e-stop this blimp), or the fleet table with the selected blimp's
detail and the fleet's keys (space: e-stop them all).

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
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import TextIO

from rich.console import Console, RenderableType
from rich.live import Live
from rich.panel import Panel
from rich.text import Text

from firmware_bridge.shared.scheduling import normal_scheduling
from firmware_bridge.shared.security import SecurityError
from groundstation.dashboard.fleet_model import FleetDashboardState
from groundstation.dashboard.fleet_view import build_fleet_view
from groundstation.dashboard.keyboard import FLEET_KEY_ACTIONS, KEY_ACTIONS, Keyboard
from groundstation.dashboard.link import DashboardLink, open_dashboard_session
from groundstation.dashboard.model import DashboardState
from groundstation.dashboard.status import status_line, waiting_line
from groundstation.dashboard.view import build_view
from groundstation.records import Telemetry

TELEMETRY_POLL_S = 0.02
PLAIN_INTERVAL_S = 1.0
OPERATOR_LABELS = {"arm": "ARM", "disarm": "DISARM", "reset": "RESET"}


@dataclass(frozen=True)
class Screen:
    """What a dashboard draws from its state, and which keys it reads."""

    keys: Mapping[str, str]  # key -> action (groundstation.dashboard.keyboard)
    draw: Callable[[FleetDashboardState, float, int, int], RenderableType]  # (state, now, width, height) -> screen
    keys_left: str  # what the keys still do when the telemetry cannot be drawn


def _one_blimp_view(state: FleetDashboardState, now: float, width: int, height: int) -> RenderableType:
    blimp = state.selected_blimp
    assert blimp is not None, "a one-blimp dashboard knows its blimp from the start (FleetDashboardState.of_one)"
    return build_view(blimp, now, width, height)


ONE_BLIMP = Screen(KEY_ACTIONS, _one_blimp_view, "[space] E-STOP  [q] quit view")
FLEET = Screen(FLEET_KEY_ACTIONS, build_fleet_view, "[space] E-STOP ALL  [q] quit view")


def run_dashboard(config, connect_endpoints: Sequence[str], blimp_id: str | None, *, plain: bool | None = None) -> int:
    """Run the dashboard of blimp `blimp_id`, or with None of every blimp whose telemetry reaches
    `connect_endpoints` (a ground station, or a router that several stations use; one line each, the selected
    one in detail, space e-stops them all).

    `config` is the SystemConfig (link settings, `dashboard.refresh_hz`, `dashboard.stale_after_s`,
    `dashboard.operator`); on a secured link the session is opened as `dashboard` (a viewer) or `operator-<name>`
    with the lab's keys of `link.tls` (a `SecurityError` before anything is drawn when they are missing or bad).
    The live view needs a terminal on stdout; with `plain` (default: when stdout is not a terminal) it prints a
    status line a second (one per blimp) instead. Returns 0 after `q`; SIGTERM/SIGHUP raise SystemExit(128 + the signal
    number) and Ctrl-C raises KeyboardInterrupt, each after the terminal was restored and the session closed.
    Call it in the main thread of a process of its own (spawned, never forked from a process that opened a
    Zenoh session).
    """
    if plain is None:
        plain = not sys.stdout.isatty()
    endpoints = [str(e) for e in connect_endpoints]
    with _signals_raise():
        session = open_dashboard_session(config, endpoints, [] if blimp_id is None else [blimp_id])
        try:
            link = DashboardLink(session, config.link, blimp_id, config.dashboard.operator)
            state = dashboard_state(config, tuple(endpoints), blimp_id, time.monotonic())
            state.set_viewer(not link.may_operate)
            if plain:
                return _run_plain(link, state, sys.stdout)
            return _run_live(link, state, FLEET if blimp_id is None else ONE_BLIMP, config.dashboard.refresh_hz)
        finally:
            session.close()


def dashboard_state(config, endpoints: tuple[str, ...], blimp_id: str | None, now: float) -> FleetDashboardState:
    """A dashboard's state at `now`: a fleet that discovers its blimps, or (`blimp_id`) the fleet of that one."""
    stale, prefix = config.dashboard.stale_after_s, config.link.key_prefix
    if blimp_id is None:
        return FleetDashboardState(now, stale, endpoints, prefix)
    return FleetDashboardState.of_one(blimp_id, now, stale, endpoints, prefix, config.blimp.name)


def spawn_dashboard(config, connect_endpoints: Sequence[str], blimp_id: str | None) -> multiprocessing.process.BaseProcess:
    """Start `run_dashboard` (of blimp `blimp_id`, or None: of the fleet) in a fresh interpreter (spawn: the caller
    may have a Zenoh session open) and return it.

    The child shares the caller's terminal (its keys are read from fd 0 or /dev/tty); the caller must not print
    to that terminal while it runs. It is a daemon process: when the caller exits, multiprocessing sends it
    SIGTERM and it restores the terminal. Its exit code is 0 after `q`, 2 when the lab's keys are missing.
    """
    context = multiprocessing.get_context("spawn")
    process = context.Process(target=_dashboard_process, name=f"dashboard-{blimp_id or 'fleet'}", daemon=True,
                              args=(config, [str(e) for e in connect_endpoints], blimp_id))
    process.start()
    return process


def _dashboard_process(config, endpoints: list[str], blimp_id: str | None) -> None:
    """A spawned dashboard's process: `run_dashboard`, its exit code the process's."""
    normal_scheduling()  # started by the real-time ground station: rendering must never compete with its tick
    try:
        code = run_dashboard(config, endpoints, blimp_id)
    except SecurityError as exc:
        print(f"dashboard: {exc}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:  # Ctrl-C reaches the whole foreground group; no traceback over the caller's screen
        code = 130
    sys.exit(code)


# ---------------------------------------------------------------------------------------------- feed and keys
def poll_telemetry(link: DashboardLink, state: FleetDashboardState, now: float) -> bool:
    """Take every waiting telemetry payload into `state` (undecodable ones are counted); True if any arrived."""
    arrived = link.payloads()
    for blimp_id, payload in arrived:
        link.know(blimp_id)  # its e-stop publisher exists from its first message on
        try:
            message = Telemetry.from_wire(payload)
        except Exception as exc:  # anything a sender can put on the key must end up counted, never raised
            state.on_bad(blimp_id, f"{type(exc).__name__}: {exc}"[:120], now)
            continue
        state.on_telemetry(blimp_id, message, now)
    return bool(arrived)


def handle_action(link: DashboardLink, state: FleetDashboardState, action: str, now: float) -> None:
    """What a key asks for: a selection, an e-stop of every blimp, or an e-stop or operator request (arm, disarm,
    reset, land) to the selected blimp; publish it and put a confirmation (or the failure) in the view."""
    if action in ("up", "down"):
        state.select(-1 if action == "up" else 1)
        return
    if action.startswith("select"):
        state.select_index(int(action.removeprefix("select")) - 1)
        return
    if action == "estop_all":
        _estop_all(link, state, now)
        return
    selected = state.selected_id
    if selected is None:
        state.note(f"{action}: no blimp seen yet", "warn", now)
        return
    try:
        sent = link.estop(selected) if action == "estop" else link.request(selected, action)
    except Exception as exc:  # a closed or broken session must not end the view the operator is watching
        state.note(f"{action.upper()} NOT SENT: {exc}", "alarm", now, selected)
        return
    label = "E-STOP" if action == "estop" else OPERATOR_LABELS.get(action, action.upper())
    level = "alarm" if action == "estop" else "info"
    note = f"{label} sent (seq {sent.seq}) on {sent.key}"
    if not sent.matched:
        note += " - no subscriber yet!"
        level = "alarm" if action == "estop" else "warn"
    state.note(note, level, now, selected)


def _estop_all(link: DashboardLink, state: FleetDashboardState, now: float) -> None:
    try:
        sent = link.estop_all()
    except Exception as exc:  # a broken session must not end the view
        state.note(f"ESTOP_ALL NOT SENT: {exc}", "alarm", now)
        return
    unheard = [s.key for s in sent if not s.matched]
    text = f"E-STOP ALL sent to {len(sent)} blimps" + (f" - no subscriber on {', '.join(unheard)}!" if unheard else "")
    state.note(text if sent else "E-STOP ALL: no blimp seen yet!", "alarm", now)


# ---------------------------------------------------------------------------------------------- the loops
def _run_live(link: DashboardLink, state: FleetDashboardState, screen: Screen, refresh_hz: float) -> int:
    period = 1.0 / refresh_hz
    console = Console()
    with Keyboard(dict(screen.keys)) as keyboard, Live(console=console, screen=True, auto_refresh=False,
                                                       redirect_stdout=False, redirect_stderr=False) as live:
        state.set_keyboard(keyboard.available)
        next_frame = time.monotonic()
        while True:
            now = time.monotonic()
            poll_telemetry(link, state, now)
            if now >= next_frame:
                live.update(_render(screen, state, now, console), refresh=True)
                next_frame = max(next_frame + period, now)  # after a long stall, no burst of catch-up frames
            actions = keyboard.wait(min(next_frame, now + TELEMETRY_POLL_S) - time.monotonic())
            for action in actions:
                if action == "quit":
                    return 0
                handle_action(link, state, action, time.monotonic())
            if actions:
                next_frame = time.monotonic()  # show the confirmation now, not at the next frame


def _render(screen: Screen, state: FleetDashboardState, now: float, console: Console) -> RenderableType:
    width, height = console.size
    try:
        return screen.draw(state, now, width, height)
    except Exception as exc:  # telemetry that decodes but breaks a panel: say so, keep the keys (the e-stop) working
        return Panel(Text(f"cannot render the telemetry: {type(exc).__name__}: {exc}\n"
                          f"keys still work: {screen.keys_left}"), border_style="red")


def _run_plain(link: DashboardLink, state: FleetDashboardState, out: TextIO) -> int:
    next_line = time.monotonic()
    while True:
        now = time.monotonic()
        poll_telemetry(link, state, now)
        if now >= next_line:
            next_line += PLAIN_INTERVAL_S
            out.write("".join(line + "\n" for line in plain_lines(state, now)))
            out.flush()
        time.sleep(TELEMETRY_POLL_S)


def plain_lines(state: FleetDashboardState, now: float) -> list[str]:
    """What the plain output prints each second: a line per blimp known, or what it is waiting for."""
    if not state.blimps:
        return [waiting_line(f"{state.key_prefix}/*/telemetry", state.waited_s(now))]
    return [_plain_line(blimp, now) for blimp in state.blimps.values()]


def _plain_line(state: DashboardState, now: float) -> str:
    if state.latest is None:
        return waiting_line(state.telemetry_key, state.waited_s(now))
    line = status_line(state.latest)
    if state.is_stale(now):
        line = f"[telemetry stale {state.age_s(now):.1f} s] {line}"
    if state.bad:
        line += f" | bad telemetry {state.bad}"
    return line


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
