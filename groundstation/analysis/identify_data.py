"""Flight logs as identification data: the logged states and commands on a uniform tick grid.

Two sources (docs/identification.md):
- our flight logs (MCAP, groundstation.logs.reader): the tick records while the fans may run, with the state the
  controller saw (the estimator's) and the command it sent (the runtime assurance's choice: the nominal
  controller's or the backup's, whichever reached the fans);
- the paper's CSV logs (groundstation.logs.paper_csv), repaired as reference/gt-mab.md section 6 says: the Euler
  angles are scipy's intrinsic 'XYZ' angles (rebuilt as R and taken again as the model's Z-Y-X angles), the logged
  body velocities and rates are lagged and rotated with the wrong convention (rebuilt from central differences of
  the position and of R: v = R^T p_dot, S(w) = R^T R_dot), and the tick period is the metadata's dT.

In both, identify rebuilds the body velocities and rates it compares with the model from the logged pose by a symmetric
(Savitzky-Golay) differentiator over `identify.derivative_half_window_s` either side (at the paper's 20 Hz and
0.05 s: central differences). Ours would otherwise be the estimator's, which lag the pose: its velocity (a Kalman
filter on mocap) by ~50 ms, its rates (the gyro, sampled and sent) by ~10 ms; an output-error fit reads a lag as
dynamics (in the lab test it moved the roll damping by -10 to -13 %). The pose itself is mocap's, not lagged.

What the fans produced from a command is the actuator model's business (groundstation.analysis.identify_actuators);
here `source` says which one applies: ours (the bridge's mixer, motor packet and fan tables) or the paper's
open-blimp host code, which clipped each axis.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from groundstation.records import ACTIVE_STATES, TickRecord

Source = Literal["mcap", "paper_csv"]
# A tick interval this much longer than the log's median is a gap (no derivative window, no segment spans it).
GAP_FACTOR = 1.5


class IdentifyDataError(ValueError):
    """A log that cannot be used for identification (names the file and why)."""


@dataclass(frozen=True)
class FlightData:
    """One log on its tick grid: times t (N,), states x (N, 12) in the model's order and convention, commands u (N, 4)."""

    name: str
    source: Source
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray

    @property
    def dt(self) -> float:
        """The median tick period (s)."""
        return float(np.median(np.diff(self.t)))

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) > 1 else 0.0


def load_flight_data(path: str | Path) -> FlightData:
    """An MCAP flight log or a paper CSV log (told apart by the file's first bytes), as FlightData."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            head = handle.read(8)
    except OSError as exc:
        raise IdentifyDataError(f"{path}: cannot open: {exc.strerror}") from exc
    if head.startswith(b"\x89MCAP"):
        return load_mcap(path)
    return load_paper_csv(path)


def load_mcap(path: Path) -> FlightData:
    """The ticks of one of our flight logs while the fans may run (armed, flying, landing) with a valid state."""
    from groundstation.logs.format import FlightLogError
    from groundstation.logs.reader import read_records

    times, states, commands = [], [], []
    try:
        for t_record, tick in read_records(path, [TickRecord]):
            assert isinstance(tick, TickRecord)
            if tick.state is None or tick.u is None or tick.valid is False or len(tick.state) != 12 or len(tick.u) != 4:
                continue
            if tick.safety is not None and tick.safety not in ACTIVE_STATES:
                continue
            times.append(float(tick.t_start if tick.t_start is not None else t_record))
            states.append(tick.state)
            commands.append(tick.u)
    except FlightLogError as exc:
        raise IdentifyDataError(str(exc)) from exc
    if len(times) < 3:
        raise IdentifyDataError(f"{path}: {len(times)} usable tick records (a flight log with the fans running is needed)")
    t = np.asarray(times)
    return FlightData(path.name, "mcap", t - t[0], np.asarray(states, dtype=float), np.asarray(commands, dtype=float))


def _tick_period(metadata: list[str], path: Path) -> float:
    """dT from the metadata column's second cell (the paper's layout), checked to be a plausible period."""
    try:
        dt = float(metadata[1])
    except (IndexError, ValueError):
        raise IdentifyDataError(f"{path}: the metadata column has no tick period dT in its second cell") from None
    if not 0.001 <= dt <= 1.0:
        raise IdentifyDataError(f"{path}: metadata dT = {dt!r} s is not a tick period (expected 0.001..1 s)")
    return dt


def rebuild_attitude(phi: np.ndarray, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """(N, 3) rotation matrices body -> NED from the paper's intrinsic 'XYZ' angles (gt-mab.md section 6)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("XYZ", np.column_stack([phi, theta, psi])).as_matrix()


def body_velocities(p: np.ndarray, r: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(v, w) in the body frame from positions p (N, 3) and attitudes r (N, 3, 3) by central differences
    (one-sided at the ends): v = R^T p_dot and S(w) = R^T R_dot (its skew part)."""
    return _body_frame(r, np.gradient(p, dt, axis=0), np.gradient(r, dt, axis=0))


def rebuild_velocities(data: FlightData, half_window_s: float) -> FlightData:
    """data with its body velocities and rates rebuilt from its positions and attitudes: v = R^T p_dot and
    S(w) = R^T R_dot, the derivatives from a quadratic Savitzky-Golay fit over `half_window_s` either side of each
    tick (at least one tick), separately on each stretch between gaps (a stretch of fewer than 3 ticks keeps its
    logged values)."""
    from scipy.signal import savgol_filter

    from groundstation.model import rotation

    dt = data.dt
    half = max(1, round(half_window_s / dt))
    x = data.x.copy()
    breaks = np.flatnonzero(np.diff(data.t) > GAP_FACTOR * dt) + 1
    for lo, hi in itertools.pairwise([0, *breaks.tolist(), len(data.t)]):
        n = hi - lo
        if n < 3:
            continue
        window = min(2 * half + 1, n if n % 2 else n - 1)
        r = np.array([rotation(e) for e in x[lo:hi, 9:12]])
        p_dot = savgol_filter(x[lo:hi, 6:9], window, 2, deriv=1, delta=dt, axis=0)
        r_dot = savgol_filter(r, window, 2, deriv=1, delta=dt, axis=0)
        x[lo:hi, 0:3], x[lo:hi, 3:6] = _body_frame(r, p_dot, r_dot)
    return FlightData(data.name, data.source, data.t, x, data.u)


def _body_frame(r: np.ndarray, p_dot: np.ndarray, r_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(v, w) in the body frame from the NED p_dot and R_dot: v = R^T p_dot, w from the skew part of R^T R_dot."""
    v = np.einsum("nji,nj->ni", r, p_dot)
    s = np.einsum("nji,njk->nik", r, r_dot)
    w = 0.5 * np.column_stack([s[:, 2, 1] - s[:, 1, 2], s[:, 0, 2] - s[:, 2, 0], s[:, 1, 0] - s[:, 0, 1]])
    return v, w


def load_paper_csv(path: Path) -> FlightData:
    """A paper CSV log with its attitude, velocities and rates rebuilt in the model's conventions."""
    from scipy.spatial.transform import Rotation

    from groundstation.logs.paper_csv import PaperCsvError, read_paper_csv

    needed = ("x", "y", "z", "phi", "theta", "psi", "fx", "fy", "fz", "tauz", "metadata")
    try:
        log = read_paper_csv(path, required=needed)
    except PaperCsvError as exc:
        raise IdentifyDataError(str(exc)) from exc
    dt = _tick_period(log.metadata, path)
    c = log.columns
    if log.rows < 10:
        raise IdentifyDataError(f"{path}: {log.rows} rows (too few to identify anything)")
    r = rebuild_attitude(c["phi"], c["theta"], c["psi"])
    zyx = Rotation.from_matrix(r).as_euler("ZYX")  # (psi, theta, phi)
    euler = np.column_stack([zyx[:, 2], zyx[:, 1], np.unwrap(zyx[:, 0])])
    p = np.column_stack([c["x"], c["y"], c["z"]])
    v, w = body_velocities(p, r, dt)
    x = np.column_stack([v, w, p, euler])
    u = np.column_stack([c["fx"], c["fy"], c["fz"], c["tauz"]])
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
        raise IdentifyDataError(f"{path}: non-finite states or commands")
    t = np.arange(log.rows) * dt
    return FlightData(path.name, "paper_csv", t, x, u)
