"""What a dashboard knows: one `DashboardState` per blimp, which one is selected, the peaks, the notices.

Every dashboard holds one: a fleet dashboard discovers its blimps from their telemetry (any
`<prefix>/<id>/telemetry`), so it sees every blimp of every station on the Zenoh network without being told their
ids; a one-blimp dashboard is a fleet of that one blimp, known from the start (`FleetDashboardState.of_one`).
Pure like DashboardState: every method takes `now` (the dashboard's monotonic seconds).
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
    name: str = "blimp"  # the blimps' human-readable name (config blimp.name), for a one-blimp view's titles
    blimps: dict[str, DashboardState] = field(default_factory=dict)
    peaks: dict[str, Peaks] = field(default_factory=dict)
    selected: int = 0
    keyboard: bool = True
    viewer: bool = False  # a viewer's dashboard: arm, disarm, reset and land are unavailable (operators only)
    bad: int = 0  # payloads on a telemetry key that were not telemetry
    last_bad_error: str | None = None
    _fleet_notices: DashboardState | None = None

    def __post_init__(self) -> None:
        # The fleet-wide notices ("E-STOP ALL sent") live in a DashboardState of their own; a blimp's, in its own.
        self._fleet_notices = DashboardState(f"{self.key_prefix}/*/telemetry", self.started, self.stale_after_s)

    @classmethod
    def of_one(cls, blimp_id: str, started: float, stale_after_s: float, endpoints: tuple[str, ...] = (),
               key_prefix: str = "blimp", name: str = "blimp") -> FleetDashboardState:
        """The state of a one-blimp dashboard: a fleet of blimp `blimp_id`, selected and waiting from `started`."""
        state = cls(started, stale_after_s, endpoints, key_prefix, name)
        state.blimp(blimp_id, started)
        return state

    # ------------------------------------------------------------------ feed
    def blimp(self, blimp_id: str, now: float) -> DashboardState:
        """The state of blimp `blimp_id` (created when first seen)."""
        state = self.blimps.get(blimp_id)
        if state is None:
            selected_id = self.selected_id
            state = self.blimps[blimp_id] = DashboardState(f"{self.key_prefix}/{blimp_id}/telemetry", now,
                                                           self.stale_after_s, self.endpoints, self.name)
            state.keyboard = self.keyboard
            state.viewer = self.viewer
            self.peaks[blimp_id] = Peaks()
            self.blimps = dict(sorted(self.blimps.items()))
            if selected_id is not None:  # the selection stays on the blimp it was on
                self.selected = self.ids.index(selected_id)
        return state

    def on_telemetry(self, blimp_id: str, message: Telemetry, now: float) -> None:
        self.blimp(blimp_id, now).on_telemetry(message, now)
        self.peaks[blimp_id].add(message)

    def on_bad(self, blimp_id: str, error: str, now: float) -> None:
        """A payload on `blimp_id`'s telemetry key that is not telemetry: counted for the fleet, and for the blimp
        if it is known (an unknown blimp is not discovered by garbage)."""
        self.bad += 1
        self.last_bad_error = f"{blimp_id}: {error}"
        blimp = self.blimps.get(blimp_id)
        if blimp is not None:
            blimp.on_bad(error, now)

    def set_viewer(self, viewer: bool) -> None:
        """A viewer's dashboard (arm, disarm, reset, land unavailable: operators only), for the fleet and every blimp."""
        self.viewer = viewer
        for blimp in self.blimps.values():
            blimp.viewer = viewer

    def set_keyboard(self, available: bool) -> None:
        """Whether keys can be read (the views say so instead of listing them), for the fleet and every blimp."""
        self.keyboard = available
        for blimp in self.blimps.values():
            blimp.keyboard = available

    # ------------------------------------------------------------------ selection
    @property
    def ids(self) -> list[str]:
        return list(self.blimps)

    @property
    def selected_id(self) -> str | None:
        ids = self.ids
        return ids[min(self.selected, len(ids) - 1)] if ids else None

    @property
    def selected_blimp(self) -> DashboardState | None:
        """The selected blimp's state (a one-blimp dashboard's: its blimp's), None before any blimp is known."""
        selected_id = self.selected_id
        return None if selected_id is None else self.blimps[selected_id]

    def select(self, step: int) -> None:
        """Move the selection by `step` (wrapping)."""
        if self.blimps:
            self.selected = (self.selected + step) % len(self.blimps)

    def select_index(self, index: int) -> None:
        """Select the `index`-th blimp (0-based) if there is one."""
        if 0 <= index < len(self.blimps):
            self.selected = index

    # ------------------------------------------------------------------ notices
    def note(self, text: str, level: str, now: float, blimp_id: str | None = None) -> None:
        """Show `text` for a while: about blimp `blimp_id` (in its own notices, which its detail view shows), or
        about the fleet."""
        assert self._fleet_notices is not None
        blimp = self.blimps.get(blimp_id) if blimp_id is not None else None
        (blimp or self._fleet_notices).note(text, level, now)

    def notices(self, now: float) -> list[Notice]:
        """Every notice still on screen, the fleet's and each blimp's, newest last."""
        assert self._fleet_notices is not None
        shown = self._fleet_notices.notices(now)
        for blimp in self.blimps.values():
            shown.extend(blimp.notices(now))
        return sorted(shown, key=lambda n: n.at)

    def waited_s(self, now: float) -> float:
        return max(0.0, now - self.started)
