"""PNG figures of a FlightReport: the 3-D path (the paper's Fig. 2), roll and pitch against the CBF limits
(Fig. 3) and latency histograms. matplotlib is imported here only, on the Agg canvas (no pyplot, no display,
no global backend switch), so the rest of the ground station never needs it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.analysis.report import FlightReport, ReportError, build_report
from groundstation.analysis.report_latency import SIMULATED_CLOCK_NOTE


def write_plots(report: FlightReport | str | Path, directory: str | Path) -> list[Path]:
    """Write the report's figures as PNGs into `directory` (created if needed); returns the files written.

    `<log stem>-path.png`: the 3-D path against the reference (the paper's Fig. 2) with a top view;
    `<log stem>-attitude.png`: roll and pitch against the +-CBF limits, CBF-engaged spans shaded (Fig. 3);
    `<log stem>-latency.png`: a histogram per latency stage with data. Needs matplotlib (the `plots` extra).
    Only figures the report has data for are drawn.
    """
    if not isinstance(report, FlightReport):
        report = build_report(report)
    directory = Path(directory)
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise ReportError("plots need matplotlib, which is not installed: pip install 'groundstation[plots]'") from exc
    directory.mkdir(parents=True, exist_ok=True)
    stem = Path(report.log.path).stem
    written = []
    for suffix, draw in (("path", _path_figure), ("attitude", _attitude_figure), ("latency", _latency_figure)):
        fig = draw(Figure, report)
        if fig is None:
            continue
        FigureCanvasAgg(fig)
        out = directory / f"{stem}-{suffix}.png"
        fig.savefig(out, dpi=110)
        written.append(out)
    return written


def _title(report: FlightReport) -> str:
    log = report.log
    speed = f" x{log.speed:g}" if log.speed is not None else ""
    rate = f", {log.rate_hz:g} Hz" if log.rate_hz is not None else ""
    return f"{log.controller or '?'} on {log.trajectory or '?'}{speed}{rate} ({log.source or 'unknown source'}): {Path(log.path).name}"


def _enu(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """NED drawn as east, north, up: a right-handed view, seen as from above the room."""
    return p[:, 1], p[:, 0], -p[:, 2]


def _path_figure(Figure: Any, report: FlightReport) -> Any | None:
    s = report.series
    flown = np.isfinite(s.position).all(axis=1)
    has_ref = np.isfinite(s.position_ref).all(axis=1)
    if not flown.any():
        return None
    fig = Figure(figsize=(15, 5.2), layout="constrained")
    # Constrained layout does not see the 3-D axes' z label: keep room for it between the panels.
    fig.get_layout_engine().set(wspace=0.1)
    fig.suptitle(_title(report))
    grid = fig.add_gridspec(1, 3, width_ratios=(1.35, 1, 1))
    ref_pts, pos_pts = s.position_ref[has_ref], s.position[flown]
    _path_3d(fig.add_subplot(grid[0], projection="3d"), ref_pts, pos_pts)
    _top_view(fig.add_subplot(grid[1]), ref_pts, pos_pts, s.position_truth)
    _position_error(fig.add_subplot(grid[2]), report, flown & has_ref)
    return fig


def _path_3d(ax3: Any, ref_pts: np.ndarray, pos_pts: np.ndarray) -> None:
    from matplotlib.ticker import MaxNLocator

    ax3.plot(*_enu(ref_pts), "k--", lw=1.2, label="reference")
    ax3.plot(*_enu(pos_pts), color="tab:blue", lw=1.2, label="flown (estimate)")
    ax3.scatter(*_enu(pos_pts[:1]), color="tab:green", s=25, label="start")
    ax3.scatter(*_enu(pos_pts[-1:]), color="tab:red", marker="s", s=25, label="end")
    ax3.set_xlabel("east  y [m]")
    ax3.set_ylabel("north  x [m]")
    ax3.set_zlabel("up  -z [m]", labelpad=8)
    both = np.vstack([ref_pts, pos_pts])
    ax3.set_box_aspect([max(float(np.ptp(c)), 0.05) for c in _enu(both)])
    for axis in (ax3.xaxis, ax3.yaxis, ax3.zaxis):  # a narrow box side gets as many ticks as a wide one otherwise
        axis.set_major_locator(MaxNLocator(5))
    ax3.legend(loc="upper left", fontsize=8)
    ax3.set_title("3-D path")


def _top_view(top: Any, ref_pts: np.ndarray, pos_pts: np.ndarray, position_truth: np.ndarray | None) -> None:
    top.plot(ref_pts[:, 1], ref_pts[:, 0], "k--", lw=1.2, label="reference")
    top.plot(pos_pts[:, 1], pos_pts[:, 0], color="tab:blue", lw=1.2, label="flown (estimate)")
    if position_truth is not None:
        truth = position_truth[np.isfinite(position_truth).all(axis=1)]
        top.plot(truth[:, 1], truth[:, 0], color="tab:orange", lw=0.8, alpha=0.8, label="true (simulated)")
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("east  y [m]")
    top.set_ylabel("north  x [m]")
    top.set_title("top view")
    top.grid(alpha=0.3)
    top.legend(fontsize=8)


def _position_error(err: Any, report: FlightReport, rows: np.ndarray) -> None:
    s = report.series
    distance = np.linalg.norm(s.position_ref[rows] - s.position[rows], axis=1)
    err.plot(s.t[rows], distance, color="tab:blue", lw=1.0)
    _shade_not_flying(err, s.t, s.flying)
    m = report.tracking.flying or report.tracking.all_rows
    if m is not None:
        err.axhline(m.mean_position_error_m, color="k", ls=":", lw=1,
                    label=f"mean {m.mean_position_error_m:.3f} m, RMS {m.rms_position_error_m:.3f} m")
        err.legend(fontsize=8, loc="upper right")
    err.set_xlabel("flight time [s]")
    err.set_ylabel("|p_ref - p| [m]")
    err.set_title("position error")
    err.grid(alpha=0.3)


def _attitude_figure(Figure: Any, report: FlightReport) -> Any | None:
    s = report.series
    if not (np.isfinite(s.roll).any() or np.isfinite(s.pitch).any()):
        return None
    c = report.cbf
    fig = Figure(figsize=(12, 6.8), layout="constrained")
    fig.suptitle(_title(report))
    axes = fig.subplots(2, 1, sharex=True)
    unenforced = "" if c.enforced else f" (not enforced by {report.log.controller or 'this controller'})"
    for ax, angle, limit, name, row, peak in (
        (axes[0], s.roll, c.phi_limit_deg, "roll phi", "cbf_phi", _peak(report, "peak_roll_deg")),
        (axes[1], s.pitch, c.theta_limit_deg, "pitch theta", "cbf_theta", _peak(report, "peak_pitch_deg")),
    ):
        degrees = np.degrees(angle)
        ax.plot(s.t, degrees, color="tab:blue", lw=0.9, label="estimate")
        if limit is not None:
            ax.axhline(limit, color="tab:red", ls="--", lw=1.2, label=f"CBF limit +-{limit:g} deg{unenforced}")
            ax.axhline(-limit, color="tab:red", ls="--", lw=1.2)
            largest = float(np.nanmax(np.abs(degrees))) if np.isfinite(degrees).any() else 0.0
            bound = max(limit * 1.25, largest * 1.1)
            ax.set_ylim(-bound, bound)
        _shade_cbf(ax, s, row)
        _shade_not_flying(ax, s.t, s.flying)
        _mark_events(ax, report)
        ax.set_ylabel(f"{name} [deg]")
        if peak is not None:
            ax.set_title(f"{name}: peak {peak:.2f} deg while flying", fontsize=10)
        ax.grid(alpha=0.3)
    handles: dict[str, Any] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, handle)
    fig.legend(handles.values(), handles.keys(), loc="outside lower center", ncols=len(handles), fontsize=8)
    axes[1].set_xlabel("flight time [s]")
    return fig


def _shade_cbf(ax: Any, s: Any, row: str) -> None:
    """Shade where this axis' barrier row was active; without row data, where the filter was engaged at all."""
    if s.cbf_rows:
        active = s.cbf_rows.get(row)
        if active is not None and active.any():
            _shade(ax, s.t, active, color="tab:orange", alpha=0.35, label=f"{row} active")
    elif s.cbf_engaged.any():
        _shade(ax, s.t, s.cbf_engaged, color="tab:orange", alpha=0.25, label="CBF filter engaged (active rows not logged)")


def _shade(ax: Any, t: np.ndarray, mask: np.ndarray, **style: Any) -> None:
    """One full-height span per run of ticks where `mask` holds, each tick widened to its own period, so that
    a single active tick still shows."""
    if not len(t) or not mask.any():
        return
    half = 0.5 * float(np.median(np.diff(t))) if len(t) > 1 else 0.005
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    spans = [(t[a] - half, t[b - 1] - t[a] + 2 * half) for a, b in zip(edges[::2], edges[1::2])]
    ax.broken_barh(spans, (0, 1), transform=ax.get_xaxis_transform(), lw=0, **style)


def _peak(report: FlightReport, key: str) -> float | None:
    m = report.tracking.flying
    return None if m is None else getattr(m, key)


def _shade_not_flying(ax: Any, t: np.ndarray, flying: np.ndarray) -> None:
    """Grey where the supervisor was not in "flying" (armed before take-off, landing, aborted)."""
    if len(t) and not flying.all():
        _shade(ax, t, ~flying, color="0.5", alpha=0.15, label="not flying")


def _mark_events(ax: Any, report: FlightReport) -> None:
    """A dotted line per safety event; its label only where it does not run into the previous label."""
    times = [e.t_s for e in report.safety.events if math.isfinite(e.t_s)]
    span = (max(times) - min(times)) if times else 0.0
    span = max(span, float(np.nanmax(report.series.t) - np.nanmin(report.series.t)) if len(report.series.t) else 0.0)
    last_label = -math.inf
    for event in report.safety.events:
        if not math.isfinite(event.t_s):
            continue
        ax.axvline(event.t_s, color="0.3", ls=":", lw=1)
        if event.t_s - last_label < 0.02 * span:
            continue
        last_label = event.t_s
        ax.text(event.t_s, 0.03, f" {event.state or event.kind}", transform=ax.get_xaxis_transform(), fontsize=7,
                va="bottom", ha="right", color="0.3", rotation=90)


def _latency_figure(Figure: Any, report: FlightReport) -> Any | None:
    # A simulated clock's stages (lock-step: every lateness 0) measure nothing: left out of the figure.
    stages = [stage for stage in report.latency if stage.stats is not None and stage.name in report.series.latency_ms
              and stage.note != SIMULATED_CLOCK_NOTE]
    if not stages:
        return None
    cols = min(3, len(stages))
    rows = math.ceil(len(stages) / cols)
    fig = Figure(figsize=(max(5 * cols, 8), 3.3 * rows + 0.8), layout="constrained")
    fig.suptitle(f"latency per stage [ms]\n{_title(report)}")
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    for ax, stage in zip(axes, stages):
        values = report.series.latency_ms[stage.name]
        st = stage.stats
        assert st is not None  # the stages kept above all have stats
        low, high = float(values.min()), float(values.max())
        if low > 0 and high > 50 * max(st.p50_ms, 1e-9):
            # A tail 50x beyond the median (a stall) would squeeze the body into one bin: log-spaced bins.
            ax.hist(values, bins=np.geomspace(low, high, 61), color="tab:blue", alpha=0.8)
            ax.set_xscale("log")
        elif high > low:
            ax.hist(values, bins=np.linspace(low, high, 61), color="tab:blue", alpha=0.8)
        else:  # one value: a bar of width 1 % of it (or 1 us) would be invisible as a histogram; say it instead
            width = max(abs(low) * 0.01, 1e-3)
            ax.bar([low], [len(values)], width=width, color="tab:blue", alpha=0.8)
            ax.text(0.5, 0.5, f"all {len(values)} samples {low:.3f} ms", transform=ax.transAxes, ha="center",
                    bbox={"facecolor": "white", "alpha": 0.8, "lw": 0})
        ax.set_yscale("log")
        for value, style, name in ((st.p50_ms, "-", "p50"), (st.p99_ms, "--", "p99"), (st.p999_ms, "-.", "p99.9"),
                                   (st.max_ms, ":", "max")):
            ax.axvline(value, color="tab:red", ls=style, lw=1, label=f"{name} {value:.3f}")
        ax.set_title(f"{stage.label} ({st.count} samples)" + (f"\n{stage.note}" if stage.note else ""), fontsize=10)
        ax.set_xlabel("ms")
        ax.set_ylabel("samples")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    for ax in axes[len(stages):]:
        ax.set_visible(False)
    return fig
