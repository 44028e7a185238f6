"""What the fleet dashboard knows: one `DashboardState` per blimp seen, which one is selected, the peaks.

Blimps are discovered from their telemetry (any `<prefix>/<id>/telemetry`), so one dashboard sees every blimp of
every station on the Zenoh network without being told their ids. Pure like DashboardState: every method takes
`now` (the dashboard's monotonic seconds).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from groundstation.dashboard.fields import item
from groundstation.dashboard.model import DashboardState, Notice
from groundstation.records import SafetyState, Telemetry


@dataclass
class Peaks:
    """The largest |roll| and |pitch| a blimp showed while flying or landing (degrees), over what was received."""

    roll_deg: float | None = None
    pitch_deg: float | None = None

    def add(self, telemetry: Telemetry) -> None:
        if telemetry.safety.state not in (SafetyState.FLYING, SafetyState.LANDING) or telemetry.state is None:
            return
        euler = telemetry.state.euler_deg
        for attr, index in (("roll_deg", 0), ("pitch_deg", 1)):
            value = item(euler, index)
            if value is not None:
                old = getattr(self, attr)
                setattr(self, attr, abs(value) if old is None else max(old, abs(value)))


@dataclass
class FleetDashboardState:
    """Every blimp seen, in id order, and the operator's selection and notices."""

    started: float
    stale_after_s: float
    endpoints: tuple[str, ...] = ()
    key_prefix: str = "blimp"
    blimps: dict[str, DashboardState] = field(default_factory=dict)
    peaks: dict[str, Peaks] = field(default_factory=dict)
    selected: int = 0
    keyboard: bool = True
    viewer: bool = False  # a viewer's dashboard: arm, disarm, reset and land are unavailable (operators only)
    bad: int = 0  # payloads on a telemetry key that were not telemetry
    last_bad_error: str | None = None
    _fleet_notices: DashboardState | None = None

    def __post_init__(self) -> None:
        # The fleet-wide notices ("E-STOP ALL sent") live in a DashboardState of their own.
        self._fleet_notices = DashboardState(f"{self.key_prefix}/*/telemetry", self.started, self.stale_after_s)

    # ------------------------------------------------------------------ feed
    def blimp(self, blimp_id: str, now: float) -> DashboardState:
        """The state of blimp `blimp_id` (created when first seen)."""
        state = self.blimps.get(blimp_id)
        if state is None:
            selected_id = self.selected_id
            state = self.blimps[blimp_id] = DashboardState(f"{self.key_prefix}/{blimp_id}/telemetry", now,
                                                           self.stale_after_s, self.endpoints)
            self.peaks[blimp_id] = Peaks()
            self.blimps = dict(sorted(self.blimps.items()))
            if selected_id is not None:  # the selection stays on the blimp it was on
                self.selected = self.ids.index(selected_id)
        return state

    def on_telemetry(self, blimp_id: str, message: Telemetry, now: float) -> None:
        self.blimp(blimp_id, now).on_telemetry(message, now)
        self.peaks[blimp_id].add(message)

    def on_bad(self, blimp_id: str, error: str, now: float) -> None:
        self.bad += 1
        self.last_bad_error = f"{blimp_id}: {error}"

    # ------------------------------------------------------------------ selection
    @property
    def ids(self) -> list[str]:
        return list(self.blimps)

    @property
    def selected_id(self) -> str | None:
        ids = self.ids
        return ids[min(self.selected, len(ids) - 1)] if ids else None

    def select(self, step: int) -> None:
        """Move the selection by `step` (wrapping)."""
        if self.blimps:
            self.selected = (self.selected + step) % len(self.blimps)

    def select_index(self, index: int) -> None:
        """Select the `index`-th blimp (0-based) if there is one."""
        if 0 <= index < len(self.blimps):
            self.selected = index

    # ------------------------------------------------------------------ notices
    def note(self, text: str, level: str, now: float) -> None:
        assert self._fleet_notices is not None
        self._fleet_notices.note(text, level, now)

    def notices(self, now: float) -> list[Notice]:
        assert self._fleet_notices is not None
        return self._fleet_notices.notices(now)

    def waited_s(self, now: float) -> float:
        return max(0.0, now - self.started)
