"""The fleet dashboard's screen: one line per blimp, the selected blimp's detail, the keys.

A pure function of (state, now, terminal size), like the one-blimp view. On 80x24, 8 blimps fit with a six-line
detail of the selected one; with more blimps than rows the table scrolls to keep the selection visible, and the
detail shrinks before the table does. Per blimp: state, tracking error, peak |roll| / |pitch| while flying, the
CBF's share of ticks, mocap rate and bridge, deadline misses; stale telemetry shows in red.
"""

from __future__ import annotations

from rich.console import Group, RenderableType
from rich.panel import Panel
from rich.text import Text

from groundstation.dashboard.fields import MISSING, fmt, fmt_age, fmt_vector, item
from groundstation.dashboard.fleet_model import FleetDashboardState
from groundstation.dashboard.model import DashboardState
from groundstation.dashboard.view import STATE_STYLES, footer
from groundstation.records import Telemetry

FLEET_KEYS_HELP = "[↑↓/1-9] select  [space] E-STOP ALL  [x] e-stop selected  [a/d/r/l] arm/disarm/reset/land  [q] quit"
FLEET_VIEWER_KEYS_HELP = ("[↑↓/1-9] select  [space] E-STOP ALL  [x] e-stop selected  [q] quit  "
                          "(viewer: arm/disarm/reset/land unavailable, operators only)")
COLUMNS = f"  {'id':<6}{'state':<9}{'err m':>7}{'peak r/p °':>12}{'cbf':>6}{'mocap':>7}{'bridge':>8}{'miss':>6}"
DETAIL_MIN = 3


def build_fleet_view(state: FleetDashboardState, now: float, width: int, height: int) -> RenderableType:
    """The whole screen for a `width` x `height` terminal."""
    footer = _footer(state, now)
    if not state.blimps:
        lines = Text(f"waiting for telemetry from {state.key_prefix}/*/telemetry... {fmt_age(state.waited_s(now))}",
                     style="bold")
        if state.endpoints:
            lines.append(f"\n(connecting to {', '.join(state.endpoints)})", style="dim")
        return Group(Panel(lines, title="fleet dashboard", border_style="blue"), footer)
    header = _header(state, now)
    rows_available = max(1, height - 2 - 2 - 3 - (DETAIL_MIN + 2))  # header, footer, table border+title line
    table = _table(state, now, rows_available, width)
    detail_rows = max(DETAIL_MIN, height - 2 - 2 - (len(table.plain.splitlines()) + 2) - 2)
    detail = _detail(state, now, detail_rows)
    return Group(header, Panel(table, title="fleet", title_align="left", border_style="blue", padding=(0, 1)),
                 detail, footer)


def _header(state: FleetDashboardState, now: float) -> Text:
    counts: dict[str, int] = {}
    for blimp in state.blimps.values():
        s = (blimp.latest.safety.state if blimp.latest else None) or "unknown"
        counts[s] = counts.get(s, 0) + 1
    line = Text(no_wrap=True, overflow="ellipsis")
    line.append(f"fleet: {len(state.blimps)} blimps ", style="bold")
    for name in ("flying", "landing", "armed", "disarmed", "aborted", "unknown"):
        if counts.get(name):
            line.append(f" {counts[name]} {name} ", style=STATE_STYLES.get(name, "bold"))
            line.append(" ")
    stale = [i for i, b in state.blimps.items() if b.is_stale(now)]
    second = Text(no_wrap=True, overflow="ellipsis")
    if stale:
        second.append(f" telemetry stale: {', '.join(stale)} ", style="bold white on red")
    else:
        second.append("telemetry live from every blimp", style="dim")
    if state.bad:
        second.append(f"  bad telemetry {state.bad}", style="yellow")
    return Text.assemble(line, "\n", second)


def _table(state: FleetDashboardState, now: float, rows: int, width: int) -> Text:
    ids = state.ids
    selected = min(state.selected, len(ids) - 1)
    if len(ids) > rows:
        rows = max(1, rows - 1)  # the "(a-b of n)" line
    first = 0 if len(ids) <= rows else min(max(0, selected - rows // 2), len(ids) - rows)
    lines = Text(no_wrap=True, overflow="crop")
    lines.append(COLUMNS, style="dim")
    for index in range(first, min(len(ids), first + rows)):
        blimp_id = ids[index]
        lines.append("\n")
        _row(lines, blimp_id, state.blimps[blimp_id], state, now, index == selected)
    if len(ids) > rows:
        lines.append(f"\n  ({first + 1}-{min(len(ids), first + rows)} of {len(ids)})", style="dim")
    return lines


def _row(lines: Text, blimp_id: str, blimp: DashboardState, state: FleetDashboardState, now: float,
         selected: bool) -> None:
    t = blimp.latest
    lines.append("> " if selected else "  ", style="bold")
    lines.append(f"{blimp_id:<6}", style="bold reverse" if selected else "bold")
    if t is None:
        lines.append("waiting", style="dim")
        return
    safety = t.safety.state or "unknown"
    lines.append(f"{safety:<9}", style=STATE_STYLES.get(safety, ""))
    lines.append(fmt(t.error.distance if t.error else None, "7.3f", missing=f"{MISSING:>7}"))
    peaks = state.peaks.get(blimp_id)
    peak = f"{fmt(peaks.roll_deg if peaks else None, '.1f')}/{fmt(peaks.pitch_deg if peaks else None, '.1f')}"
    limit = item(t.cbf.limits_deg, 0) if t.cbf else None
    worst = max((v for v in (peaks.roll_deg, peaks.pitch_deg) if v is not None), default=None) if peaks else None
    lines.append(f"{peak:>12}", style="bold red" if limit and worst and worst > limit else "")
    fraction = t.cbf.active_fraction if t.cbf else None
    lines.append(fmt(None if fraction is None else 100 * fraction, "5.0f", "%", missing=f"{MISSING:>6}"))
    mocap = t.link.mocap
    lines.append(fmt(mocap.rate_hz, "5.0f", "Hz", missing=f"{MISSING:>7}"),
                 style="bold red" if mocap.tracking_valid is False else "")
    alive = t.link.bridge.alive
    lines.append(f"{'up' if alive else 'DOWN' if alive is False else MISSING:>8}", style="" if alive else "bold red")
    missed = t.timing.missed
    lines.append(fmt(missed, "6.0f", missing=f"{MISSING:>6}"), style="bold red" if missed else "")
    if blimp.is_stale(now):
        lines.append(f"  stale {fmt_age(blimp.age_s(now) or 0.0)}", style="bold white on red")


def _detail(state: FleetDashboardState, now: float, rows: int) -> Panel:
    blimp_id = state.selected_id
    assert blimp_id is not None
    t: Telemetry | None = state.blimps[blimp_id].latest
    lines = Text(no_wrap=True, overflow="ellipsis")
    if t is None:
        lines.append("no telemetry yet", style="dim")
        return Panel(lines, title=f"blimp {blimp_id}", title_align="left", border_style="blue", padding=(0, 1))
    p = t.flight_plan
    content = [
        f"{p.controller or MISSING} {p.trajectory or MISSING} {p.phase or MISSING} "
        f"{fmt(p.t_flight, '.1f')}/{fmt(p.duration, '.1f')} s   {t.safety.reason or ''}",
        f"pos {fmt_vector(t.state.position if t.state else None, '+.2f')}  ref "
        f"{fmt_vector(t.reference.position if t.reference else None, '+.2f')}  |e| "
        f"{fmt(t.error.distance if t.error else None, '.3f', ' m')}",
        f"roll {fmt(item(t.state.euler_deg if t.state else None, 0), '+.1f')}  pitch "
        f"{fmt(item(t.state.euler_deg if t.state else None, 1), '+.1f')}  limits "
        f"{fmt(item(t.cbf.limits_deg if t.cbf else None, 0), '.1f')}°  CBF {(t.cbf.status if t.cbf else None) or MISSING}"
        f"  active {', '.join(t.cbf.active) if t.cbf and t.cbf.active else 'none'}",
        f"mocap {fmt(t.link.mocap.rate_hz, '.0f', ' Hz')} lat {fmt(t.link.mocap.latency_ms, '.1f', ' ms')}  imu "
        f"{fmt(t.link.imu.rate_hz, '.0f', ' Hz')}  cmd age {fmt(t.link.bridge.cmd_age_ms, '.0f', ' ms')}  rejected "
        f"{t.link.bridge.rejected_total}",
        f"late p99 {fmt(t.timing.lateness_ms.p99, '.2f')} ms  compute p99 {fmt(t.timing.compute_ms.p99, '.2f')} ms  "
        f"missed {fmt(t.timing.missed, '.0f')}  streak {fmt(t.timing.streak, '.0f')}",
    ]
    events = [f"event: {e.state or MISSING} {e.reason or ''}" for e in t.safety.events[-max(0, rows - len(content)):]]
    shown = (content + events)[:rows]
    lines.append("\n".join(shown))
    safety = t.safety.state or "unknown"
    return Panel(lines, title=f"blimp {blimp_id}  {safety.upper()}", title_align="left",
                 border_style="red" if safety == "aborted" else "blue", padding=(0, 1), height=rows + 2)


def _footer(state: FleetDashboardState, now: float) -> RenderableType:
    # The fleet's bad-telemetry count is on its header line, not under the notice.
    return footer(state.notices(now), 0, FLEET_VIEWER_KEYS_HELP if state.viewer else FLEET_KEYS_HELP, state.keyboard)
