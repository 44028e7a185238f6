"""Figures of an identification: held-out segments as logged, as the nominal model and the fitted one predict them.

matplotlib on the Agg canvas only (no pyplot, no display), like the report's figures; it is the `plots` extra.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from groundstation.analysis.identify import IdentifyError, IdentifyResult

# (state index, label, factor to the plotted unit)
CHANNELS = ((6, "x (m)", 1.0), (7, "y (m)", 1.0), (8, "z (m)", 1.0), (9, "roll (deg)", 180 / math.pi),
            (10, "pitch (deg)", 180 / math.pi), (4, "pitch rate (deg/s)", 180 / math.pi))
MAX_SEGMENTS = 8


def write_plots(result: IdentifyResult, directory: Path) -> list[Path]:
    """`identify-heldout-<n>.png` per batch of held-out segments (MAX_SEGMENTS of them, one after the other: the
    --validate logs' first, as they judge the fit on logs it never saw)."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise IdentifyError("plots need matplotlib, which is not installed: pip install 'groundstation[plots]'") from exc
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for n, batch in enumerate(result.held_out):
        unseen = [i for i, r in enumerate(batch.refs) if r.log in result.validation_logs]
        shown = (unseen + [i for i in range(batch.size) if i not in unseen])[:MAX_SEGMENTS]
        observed = batch.observed[shown]
        before, after = result.predictions["before"][n][shown], result.predictions["after"][n][shown]
        count = len(shown)
        fig = Figure(figsize=(11, 9))
        FigureCanvasAgg(fig)
        axes = fig.subplots(len(CHANNELS), 1, sharex=True)
        t = np.arange(batch.ticks + 1) * batch.dt
        for ax, (col, label, k) in zip(axes, CHANNELS):
            for s in range(count):
                offset = s * (t[-1] + batch.dt)
                ax.plot(t + offset, observed[s, :, col] * k, color="black", lw=1.2, label="logged" if s == 0 else None)
                ax.plot(t + offset, before[s, :, col] * k, color="tab:red", ls="--", lw=1, label="nominal" if s == 0 else None)
                ax.plot(t + offset, after[s, :, col] * k, color="tab:blue", lw=1, label="fitted" if s == 0 else None)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[0].legend(loc="upper right", ncol=3)
        axes[-1].set_xlabel(f"time in held-out segments of {t[-1]:.1f} s, one after the other (s)")
        fig.suptitle(f"Held-out segments: {', '.join(sorted({batch.refs[i].log for i in shown}))}")
        path = directory / f"identify-heldout-{n + 1}.png"
        fig.savefig(path, dpi=90)
        written.append(path)
    return written
