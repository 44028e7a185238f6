"""The rich renderables of the dashboard: one function from (state, now, terminal size) to a screen.

Everything here is a pure function of its arguments, so tests render it into a recording Console. Panels are
plain `Text` lines in fixed-height boxes (cheap to render, predictable to lay out); `build_view` picks which ones
fit: on 80x24 all of them in two columns, on a narrower terminal one column with the most important first, on a
tiny one just the plain status line. The header (safety state) and the footer (keys and confirmations such as
"E-STOP sent") are always shown.
"""

from __future__ import annotations

from collections.abc import Sequence

from rich.console import Group, RenderableType
from rich.layout import Layout
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from groundstation.dashboard.fields import MISSING, fmt, fmt_age, fmt_vector, padded, top_counts
from groundstation.dashboard.model import DashboardState, Notice
from groundstation.dashboard.status import status_line
from groundstation.records import Telemetry

PANEL_HEIGHT = 7  # five lines of content in a border
HEADER_HEIGHT = 2
FOOTER_HEIGHT = 2
TWO_COLUMNS_MIN_WIDTH = 76  # below this each panel gets the full width
TINY_WIDTH = 40
KEYS_HELP = "[a] arm  [d] disarm  [space] E-STOP  [r] reset  [q] quit view"
VIEWER_KEYS_HELP = "[space] E-STOP  [q] quit view  (viewer: arm/disarm/reset unavailable, operators only)"

STATE_STYLES = {
    "disarmed": "bold white on grey30",
    "armed": "bold black on yellow",
    "flying": "bold black on green",
    "landing": "bold black on cyan",
    "aborted": "bold white on red",
}
NOTICE_STYLES = {"info": "bold green", "warn": "bold yellow", "alarm": "bold white on red"}


def build_view(state: DashboardState, now: float, width: int, height: int) -> RenderableType:
    """The whole screen for a `width` x `height` terminal."""
    footer = _footer(state, now)
    if state.latest is None:
        return _waiting_view(state, now, footer)
    telemetry = state.latest
    if width < TINY_WIDTH or height < HEADER_HEIGHT + FOOTER_HEIGHT + PANEL_HEIGHT:
        return _tiny_view(state, telemetry, now, height, footer)
    body = height - HEADER_HEIGHT - FOOTER_HEIGHT
    if width >= TWO_COLUMNS_MIN_WIDTH:
        half = width // 2 - 4  # content width of a half-width panel (border and padding)
        rows = [
            [tracking_panel(telemetry), attitude_panel(telemetry, half)],
            [link_panel(telemetry, state), deadline_panel(telemetry)],
        ]
    else:
        rows = [
            [attitude_panel(telemetry, width - 4)],
            [tracking_panel(telemetry)],
            [link_panel(telemetry, state)],
            [deadline_panel(telemetry)],
        ]
    layout = Layout()
    regions = [Layout(_header(state, telemetry, now), size=HEADER_HEIGHT)]
    for row in rows:
        if body < PANEL_HEIGHT:
            break
        region = Layout(size=PANEL_HEIGHT)
        region.split_row(*(Layout(panel) for panel in row))
        regions.append(region)
        body -= PANEL_HEIGHT
    if body >= 3:
        regions.append(Layout(events_panel(telemetry, body - 2), size=body))
        body = 0
    if body > 0:
        regions.append(Layout(Text(" "), size=body))  # not empty text: Layout would draw its placeholder box
    regions.append(Layout(footer, size=FOOTER_HEIGHT))
    layout.split_column(*regions)
    return layout


# ---------------------------------------------------------------------------------------------- screens
def _waiting_view(state: DashboardState, now: float, footer: RenderableType) -> RenderableType:
    lines = Text()
    lines.append(f"waiting for telemetry from {state.telemetry_key}...\n", style="bold")
    lines.append(f"waited {fmt_age(state.waited_s(now))}")
    if state.endpoints:
        lines.append(f"  (connecting to {', '.join(state.endpoints)})", style="dim")
    if state.bad:
        lines.append(f"\n{state.bad} undecodable payloads on that key: {state.last_bad_error}", style="yellow")
    return Group(Panel(lines, title=f"{state.name} dashboard", border_style="blue"), footer)


def _tiny_view(state: DashboardState, t: Telemetry, now: float, height: int, footer: RenderableType) -> RenderableType:
    # The plain status line (it starts with the safety state) wrapped into what is left; the footer stays pinned
    # at the bottom because confirmations such as "E-STOP sent" must never be cropped away.
    regions = []
    if height >= HEADER_HEIGHT + FOOTER_HEIGHT + 4:
        regions.append(Layout(_header(state, t, now), size=HEADER_HEIGHT))
    regions.append(Layout(Text(status_line(t)), ratio=1))
    regions.append(Layout(footer, size=FOOTER_HEIGHT))
    layout = Layout()
    layout.split_column(*regions)
    return layout


def _header(state: DashboardState, t: Telemetry, now: float) -> RenderableType:
    safety_state = t.safety.state or "unknown"
    left = Text()
    left.append(f"{state.name} {t.blimp or '?'} ", style="bold")
    left.append(f" {safety_state.upper()} ", style=STATE_STYLES.get(safety_state, "bold"))
    armed = t.safety.armed
    if armed is not None:
        left.append("  armed" if armed else "  not armed", style="yellow" if armed else "dim")
    if t.safety.estop_latched:
        left.append("  E-STOP LATCHED", style="bold white on red")
    if t.rta is not None and t.rta.mode is not None:
        backup = t.rta.mode == "backup"
        left.append(f"  RTA {t.rta.mode.upper() if backup else t.rta.mode} {fmt(t.rta.margin_m, '.2f', ' m')}",
                    style="bold black on yellow" if backup else "dim")
    right = Text(justify="right")
    age = state.age_s(now) or 0.0
    if state.is_stale(now):
        right.append(f" telemetry stale ({fmt_age(age)}) ", style="bold white on red")
    else:
        right.append(f"telemetry {fmt(state.rate_hz(), '.0f', ' Hz')}", style="dim")
    p = t.flight_plan
    plan = Text(no_wrap=True, overflow="ellipsis")
    plan.append(f"{p.controller or MISSING}  {p.trajectory or MISSING}")
    if p.speed is not None:
        plan.append(f" x{p.speed:g}")
    plan.append(f"  {p.phase or MISSING} {fmt(p.t_flight, '.1f')} / {fmt(p.duration, '.1f')} s")
    if t.safety.reason:
        plan.append(f"  reason: {t.safety.reason}", style="yellow")
    if t.flight:
        plan.append(f"  flight {t.flight}", style="dim")
    grid = Table.grid(expand=True, padding=(0, 1, 0, 0))
    grid.add_column(ratio=1, no_wrap=True, overflow="ellipsis")
    grid.add_column(justify="right", no_wrap=True)
    grid.add_row(left, right)
    warning = t.link.health.warning  # the station's link-health warnings (flight/link_health.py), or None
    grid.add_row(plan, Text(f" link: {warning} ", style="bold black on yellow") if warning else "")
    return grid


def _footer(state: DashboardState, now: float) -> RenderableType:
    return footer(state.notices(now), state.bad, VIEWER_KEYS_HELP if state.viewer else KEYS_HELP, state.keyboard)


def footer(notices: Sequence[Notice], bad: int, help_text: str, keyboard: bool) -> RenderableType:
    """The newest notice (and the bad-telemetry count, if any) over the keys' help: one blimp's view and the fleet's."""
    notice_line = Text(no_wrap=True, overflow="ellipsis")
    if notices:
        newest = notices[-1]
        notice_line.append(f" {newest.text} ", style=NOTICE_STYLES.get(newest.level, "bold"))
    if bad:
        notice_line.append(f"  bad telemetry {bad}", style="yellow")
    keys = Text(help_text if keyboard else "keys disabled: no terminal to read them from",
                style="dim", no_wrap=True, overflow="ellipsis")
    return Group(notice_line, keys)


# ---------------------------------------------------------------------------------------------- panels
def tracking_panel(t: Telemetry) -> Panel:
    """Position and yaw against the reference, with the errors."""
    position = padded(t.state.position if t.state else None)
    euler = padded(t.state.euler_deg if t.state else None)
    reference = padded(t.reference.position if t.reference else None)
    error = padded(t.error.position if t.error else None)
    blank = f"{MISSING:>9}"
    lines = Text(no_wrap=True, overflow="crop")
    lines.append(f"{'':6}{'actual':>9}{'ref':>9}{'error':>9}\n", style="dim")
    for axis, now_v, ref_v, err_v in zip(("x m", "y m", "z m"), position, reference, error):
        lines.append(f"{axis:6}{fmt(now_v, '+9.3f', missing=blank)}{fmt(ref_v, '+9.3f', missing=blank)}"
                     f"{fmt(err_v, '+9.3f', missing=blank)}\n")
    lines.append(f"{'yaw °':6}{fmt(euler[2], '+9.1f', missing=blank)}"
                 f"{fmt(t.reference.yaw_deg if t.reference else None, '+9.1f', missing=blank)}"
                 f"{fmt(t.error.yaw_deg if t.error else None, '+9.1f', missing=blank)}")
    valid = t.state.valid if t.state else None
    title = f"tracking  |e| {fmt(t.error.distance if t.error else None, '.3f', ' m')}"
    if t.state is None:
        title = "tracking  (no state yet)"
    elif valid is False:
        title += "  INVALID"
    return Panel(lines, title=title, title_align="left", border_style="red" if valid is False else "blue",
                 height=PANEL_HEIGHT, padding=(0, 1))


def attitude_panel(t: Telemetry, content_width: int) -> Panel:
    """Roll and pitch as bars against the CBF limits, the CBF's status and how often it acts."""
    euler = padded(t.state.euler_deg if t.state else None)
    cbf = t.cbf
    limits = padded(cbf.limits_deg if cbf else None, 2)
    bar_width = max(9, content_width - 18)
    lines = Text(no_wrap=True, overflow="crop")
    for name, value, limit in (("roll", euler[0], limits[0]), ("pitch", euler[1], limits[1])):
        lines.append(f"{name:5} {fmt(value, '+5.1f', missing=f'{MISSING:>5}')} ")
        lines.append_text(attitude_bar(value, limit, bar_width))
        lines.append(f" ±{fmt(limit, '.1f')}\n")
    active_names = ", ".join(cbf.active) if cbf and cbf.active else "none"
    lines.append(f"CBF {(cbf.status if cbf else None) or MISSING}  active: ")
    lines.append(active_names + "\n", style="bold yellow" if active_names != "none" else "")
    fraction = cbf.active_fraction if cbf else None
    lines.append(f"acts {fmt(None if fraction is None else 100 * fraction, '.0f', '%')} of ticks  ")
    lines.append(top_counts(cbf.counts if cbf else {}) + "\n", style="dim")
    u = t.command.u if t.command else None
    lines.append(f"u {fmt_vector(u, '+.3f') if u else MISSING}")
    return Panel(lines, title="attitude / CBF", title_align="left", border_style="blue", height=PANEL_HEIGHT,
                 padding=(0, 1))


def link_panel(t: Telemetry, state: DashboardState) -> Panel:
    """Mocap rate and latency, IMU rate, bridge liveliness, command age and rejected packets."""
    mocap, imu, bridge = t.link.mocap, t.link.imu, t.link.bridge
    lines = Text(no_wrap=True, overflow="crop")
    lines.append(f"mocap  {fmt(mocap.rate_hz, '.0f', ' Hz')}  lat {fmt(mocap.latency_ms, '.1f', ' ms')}"
                 f"  age {fmt(mocap.age_ms, '.0f', ' ms')}\n")
    tracked = mocap.tracking_valid
    lines.append("       ")
    lines.append("tracked" if tracked else "NOT TRACKED" if tracked is False else MISSING,
                 style="" if tracked else "bold red")
    lines.append(f"  bad {fmt(mocap.malformed, '.0f')}  lost {fmt(mocap.missing, '.0f')}\n")
    lines.append(f"imu    {fmt(imu.rate_hz, '.0f', ' Hz')}  age {fmt(imu.age_ms, '.0f', ' ms')}  {imu.source or ''}\n")
    alive = bridge.alive
    lines.append("bridge ")
    lines.append("alive" if alive else "DOWN" if alive is False else MISSING, style="green" if alive else "bold red")
    lines.append(f"  {bridge.state or ''}  cmd {fmt(bridge.cmd_age_ms, '.0f', ' ms')}\n")
    rejected = bridge.rejected_total
    lines.append(f"rejected {rejected}", style="yellow" if rejected else "")
    lines.append(f" {top_counts(bridge.rejected, 2)}  trips {fmt(bridge.failsafe_trips, '.0f')}")
    border = "red" if alive is False or tracked is False else "blue"
    return Panel(lines, title="link", title_align="left", border_style=border, height=PANEL_HEIGHT, padding=(0, 1))


def deadline_panel(t: Telemetry) -> Panel:
    """The control loop's deadline monitor: release lateness, compute time, sample age, misses."""
    timing = t.timing
    lines = Text(no_wrap=True, overflow="crop")
    lines.append(f"loop {fmt(timing.rate_hz, '.0f', ' Hz')}  ticks {fmt(timing.ticks, '.0f')}\n")
    for label, stats in (("late", timing.lateness_ms), ("compute", timing.compute_ms), ("age", timing.sample_age_ms)):
        lines.append(f"{label:8}p50 {fmt(stats.p50, '.2f')} p99 {fmt(stats.p99, '.2f')} max {fmt(stats.max, '.1f')}\n")
    missed = timing.missed
    lines.append(f"missed {fmt(missed, '.0f')}", style="bold red" if missed else "")
    lines.append(f"  streak {fmt(timing.streak, '.0f')}  (ms)")
    return Panel(lines, title="deadlines", title_align="left", border_style="red" if missed else "blue",
                 height=PANEL_HEIGHT, padding=(0, 1))


def events_panel(t: Telemetry, rows: int) -> Panel:
    """The last `rows` safety events, newest last, timed relative to the telemetry's own clock."""
    lines = Text(no_wrap=True, overflow="ellipsis")
    shown = list(t.safety.events[-rows:]) if rows > 0 else []
    for i, event in enumerate(shown):
        ago = f"{event.t - t.t:+8.1f} s" if event.t is not None and t.t is not None else f"{MISSING:>10}"
        event_state = event.state or MISSING
        lines.append(f"{ago}  ")
        lines.append(f"{event_state:9}", style=STATE_STYLES.get(event_state, ""))
        lines.append(f" {event.reason or ''}" + ("\n" if i < len(shown) - 1 else ""))
    if not shown:
        lines.append("no safety events yet", style="dim")
    return Panel(lines, title="safety events", title_align="left", border_style="blue", padding=(0, 1))


# ---------------------------------------------------------------------------------------------- pieces
def attitude_bar(value: float | None, limit: float | None, width: int) -> Text:
    """A horizontal bar from -2·limit to +2·limit: `|` marks ±limit, the fill runs from 0 to `value`.

    Green inside 80 % of the limit, yellow up to it, red beyond (clipped at the ends, shown with `<`/`>`).
    """
    width = max(5, width | 1)  # odd, so zero has its own cell
    if limit is None or limit <= 0:
        return Text("·" * width, style="dim")
    span = 2.0 * limit
    center = width // 2

    def cell(v: float) -> int:
        return max(0, min(width - 1, center + round(v / span * center)))

    chars = ["─"] * width
    chars[center] = "┼"
    for edge in (-limit, limit):
        chars[cell(edge)] = "│"
    bar = Text()
    if value is None:
        bar.append("".join(chars), style="dim")
        return bar
    end = cell(value)
    low, high = sorted((center, end))
    ratio = abs(value) / limit
    style = "green" if ratio <= 0.8 else "yellow" if ratio <= 1.0 else "bold red"
    for i, ch in enumerate(chars):
        if (low <= i <= high and i != center) or (i == center and end == center):
            filled = "█"
            if value < -span and i == 0:
                filled = "<"
            elif value > span and i == width - 1:
                filled = ">"
            bar.append(filled, style=style)
        else:
            bar.append(ch, style="dim")
    return bar
