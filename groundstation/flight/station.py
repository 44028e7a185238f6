"""The one place where a flight's station is built: the composition root of `groundstation fly`.

`Station(config, options, ...)` is an async context manager. Entering it builds, in this order, everything a flight
needs around it, for one blimp or N alike (a blimp is a fleet of one): the throw-away lab PKI (an emulated,
secured flight) or the check of the lab's keys (a real one), the process's real-time scheduling (before any
thread starts), one Zenoh session for every blimp this station flies and each blimp's link on it, each blimp's
flight log, the lab emulator and a bridge per blimp (`--emulator`), the viewers (handed in by the command layer:
the flight layer never imports a view), and the run-info file. Leaving it closes the logs, the links and the
session, stops every child and viewer and removes the PKI, on every path (an error while entering included).

    async with Station(config, options, dashboard=..., viewers=[...]) as station:
        outcome = await station.flight(status).run()
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

from firmware_bridge.shared.scheduling import SchedulingResult, apply_scheduling
from groundstation.config import STATION_FAULTS, SystemConfig
from groundstation.control.faults import SimFault
from groundstation.fleet import FleetMember, member_config, member_trajectory, shard_members
from groundstation.flight.children import Children
from groundstation.flight.flight import Flight, Seat
from groundstation.flight.interfaces import StatusOutput
from groundstation.flight.pilot import FlightPlan, TrajectoryFactory
from groundstation.realtime.blas_threads import single_threaded_blas
from groundstation.records import ControllerKind, FleetSection, TrajectoryKind

Viewer = Any
"""A viewer's process (multiprocessing): stopped with terminate() and join()."""
ViewerFactory = Callable[[SystemConfig, list[str], Sequence[FleetMember]], Viewer]
"""(config, the station's endpoints, the blimps) -> a started viewer process."""


@dataclass(frozen=True)
class StationOptions:
    """What a flight's station is built from (`fly`'s command line, typed)."""

    members: tuple[FleetMember, ...]
    controller: ControllerKind
    trajectory: TrajectoryKind
    speed: float
    rate_hz: float
    gamma: float | None = None
    stay: bool = False  # keep the session after landing or an abort (reset and re-arm)
    emulator: bool = False  # start the lab emulator and a bridge per blimp on its ptys (127.0.0.1 only)
    log_path: Path | None = None  # None: a new file in log.directory
    run_info: Path | None = None  # write the children's pids, endpoints and log paths here (JSON)

    @property
    def plan(self) -> FlightPlan:
        return FlightPlan(self.controller, self.trajectory, self.speed, self.rate_hz, self.gamma, stay=self.stay)


def log_paths(log_path: Path, members: Sequence[FleetMember]) -> dict[str, Path]:
    """Each blimp's log: `<stem>-<id>.mcap` beside `log_path`; one blimp's is `log_path` itself (as it always was)."""
    if len(members) == 1:
        return {members[0].id: log_path}
    return {m.id: log_path.with_name(f"{log_path.stem}-{m.id}{log_path.suffix}") for m in members}


def fleet_section(member: FleetMember, members: Sequence[FleetMember], paths: dict[str, Path]) -> FleetSection | None:
    """A member's place in its fleet, for its log's metadata; None for one blimp (its log is a single blimp's, which
    reports read as such)."""
    if len(members) == 1:
        return None
    return FleetSection(member.id, member.index, tuple(m.id for m in members), member.slot, member.rigid_body,
                        {i: p.name for i, p in paths.items()})


def bridges_config(config: SystemConfig, members: Sequence[FleetMember]) -> SystemConfig:
    """The configuration the emulated bridges read. A fleet's N bridges share this machine's cores with the station
    (in a lab each has its own Pi): they run just below the station's SCHED_FIFO priority, not above it as one
    bridge does, or every frame's tick would wait for N bridges' work (measured with 3 blimps: per-blimp
    arrival -> publish p99 7.0 / 8.9 / 11.0 ms above the station, 4.3 / 5.9 / 7.4 ms below it; docs/fleet.md)."""
    if len(members) == 1:
        return config
    from firmware_bridge.shared.typed_config import with_updates

    station = config.loop.realtime_priority or 50
    return with_updates(config, {"bridge": {"realtime_priority": max(1, min(config.bridge.realtime_priority, station - 5))}})


def trajectory_factory(config: SystemConfig, plan: FlightPlan, member: FleetMember,
                       members: Sequence[FleetMember]) -> TrajectoryFactory:
    """What one blimp flies from the pose captured at arming (one blimp: the plan's trajectory from there).

    The formation's centre is taken as the member's own start minus its slot: the blimps were placed in formation
    (the emulator starts blimp i at emulator.start_ned + its slot), and each member then needs nothing of the
    others' poses to build its reference (a swap's goal is a few cm off if a blimp stood a few cm off its slot)."""
    import numpy as np

    def factory(start, yaw):
        centre = np.asarray(start, dtype=float) - np.asarray(member.slot, dtype=float)
        return member_trajectory(config, plan.trajectory, member, members, centre, yaw, plan.speed, start=start)

    return factory


class Station:
    """Everything around one flight (see the module docstring). Its parts are set once entered."""

    def __init__(self, config: SystemConfig, options: StationOptions, *, dashboard: ViewerFactory | None = None,
                 viewers: Sequence[ViewerFactory] = ()) -> None:
        self.config = config
        self.options = options
        self.fleet = list(options.members)  # the whole fleet; fleet.shard: this station flies `members` of it
        self.members, self.remote = shard_members(config, self.fleet)
        if not self.members:
            raise ValueError(f'fleet.shard "{config.fleet.shard}" names no blimp of this fleet')
        self.share: Any = None  # fleet.shard: the other stations' blimps' states in, ours out (FleetShare)
        self.plan = options.plan
        self._dashboard_factory = dashboard
        self._viewer_factories = list(viewers)
        self._pki = contextlib.ExitStack()
        self.pki_dir: Path | None = None
        self.scheduling: SchedulingResult | None = None
        self.session: Any = None
        self.endpoints: list[str] = []
        self.links: list[Any] = []
        self.logs: list[Any] = []
        self.log_writer: Any = None  # a fleet's one writer process for all its logs (log.writer: shared), a SharedWriter
        self.viewers: list[Viewer] = []
        self.log_path = Path()
        self.log_paths: dict[str, Path] = {}
        self.children: Children | None = None
        self.natnet = config.natnet
        self.wifi: Any = None  # the emulated Wi-Fi to the bridges (emulator.link.impairment), an EmulatedLink
        self.wifi_locator = ""  # the station's listener on the Wi-Fi's veth

    # ------------------------------------------------------------------------------------------- building
    async def __aenter__(self) -> Station:
        try:
            self._secure()
            lc = self.config.loop
            # Before the Zenoh session starts its threads (they inherit it); children choose their own.
            self.scheduling = apply_scheduling(lc.realtime, lc.realtime_priority or 50, lc.cpu_affinity, who="ground station")
            single_threaded_blas()  # no BLAS worker for the tick to wait on (and none in the children)
            self._open_link()
            self._open_logs()
            if self.options.emulator:
                self._start_lab()
            self._start_viewers()
            self._write_run_info()
        except BaseException:
            await self._close()
            raise
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        await self._close()

    def _secure(self) -> None:
        """An emulated, secured flight gets a throw-away lab PKI (removed when the station closes: after every child
        has stopped); a real flight checks the lab's keys, every blimp's command secret among them, before anything
        starts: no keys (or one that others can read), no flight. An emulated flight's dashboard is its operator's:
        the person at this terminal (`operator-local`) may arm."""
        from firmware_bridge.shared.typed_config import with_updates
        from groundstation.flight.link import GroundLink
        from groundstation.security.pki import LOCAL_OPERATOR

        if self.options.emulator and self.config.link.security == "tls":
            from groundstation.security.pki import ephemeral_pki

            pki = self._pki.enter_context(ephemeral_pki([m.id for m in self.members], link=self.config.link, emulator=True))
            link = pki.overlay_data(self.config.link)["link"]
            self.config = with_updates(self.config, {"link": {"tls": link["tls"], "operators": link["operators"]},
                                                     "dashboard": {"operator": LOCAL_OPERATOR}})
            self.pki_dir = pki.directory
        elif self.options.emulator:
            if self.config.dashboard.operator is None:
                self.config = with_updates(self.config, {"dashboard": {"operator": LOCAL_OPERATOR}})
        else:
            GroundLink.check(self.config, blimps=[m.id for m in self.members])

    def _open_link(self) -> None:
        """One session for every blimp this station flies (its ACL covers exactly those); each blimp's link declares
        its keys on it."""
        from firmware_bridge.shared.session import own_locators
        from groundstation.flight.link import GroundLink, open_station_session

        config, members = self.config, self.members
        if self.options.emulator:
            scheme = config.emulator.link.transport if config.link.security == "tls" else "tcp"
            listen, connect = [f"{scheme}/127.0.0.1:0"], []
            if config.emulator.link.impairment is not None:
                self.wifi = self._make_wifi()
                listen.append(f"{scheme}/{self.wifi.network.host_address}:0")
        else:
            listen = list(config.link.groundstation.listen)
            connect = list(dict.fromkeys([*config.link.groundstation.connect, *(e for m in members for e in m.connect)]))
        remote = [m.id for m in self.remote]
        self.session = open_station_session(config, [m.id for m in members], listen, connect, admin=True,
                                            neighbours=remote)
        for m in members:
            self.links.append(GroundLink(member_config(config, m), session=self.session).open())
        if remote:
            from groundstation.flight.fleet_share import FleetShare

            self.share = FleetShare(config, self.session, [m.id for m in members], remote)
        self.endpoints = own_locators(self.session)
        if self.wifi is not None:  # the bridges' way in; everyone else stays on 127.0.0.1
            host = f"/{self.wifi.network.host_address}:"
            self.wifi_locator = next(e for e in self.endpoints if host in e)
            self.endpoints = [e for e in self.endpoints if host not in e]

    def _make_wifi(self) -> Any:
        """The bridges' namespace with the impairment (raises LinkUnavailable naming what this machine lacks)."""
        from groundstation.emulator.link_proc import EmulatedLink
        from groundstation.impairment.spec import parse_impairment

        settings = self.config.emulator.link
        assert settings.impairment is not None
        return EmulatedLink(parse_impairment(settings.impairment), settings.seed).create()

    def _open_logs(self) -> None:
        """Opened before any child starts: FlightLog refuses an existing path (a log is never overwritten), and a
        flight whose children fail to start still leaves its logs. A fleet's logs share one writer process
        (`log.writer`: shared; docs/flightlog.md), each still its own file and pipe."""
        from groundstation.logs.flightlog import FlightLog, flight_metadata, new_log_path
        from groundstation.logs.shared_writer import SharedWriter

        o, config = self.options, self.config
        self.log_path = o.log_path or new_log_path(config.log.directory, f"{o.trajectory}-{o.controller}")
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.log_paths = log_paths(self.log_path, self.members)
        self.children = Children(self.log_path.parent, self.log_path.stem)
        realtime = self.scheduling.realtime if self.scheduling is not None else False
        if config.log.shares_writer(len(self.members)):
            self.log_writer = SharedWriter.start()
        for m in self.members:
            meta = flight_metadata(member_config(config, m), controller=o.controller, trajectory=o.trajectory,
                                   rate_hz=o.rate_hz, source="emulator" if o.emulator else "lab", same_clock=o.emulator,
                                   speed=o.speed, gamma=o.gamma, endpoints=self.endpoints, realtime=realtime,
                                   fleet=fleet_section(m, self.members, self.log_paths))
            self.logs.append(FlightLog.open(config.log, meta, path=self.log_paths[m.id], writer=self.log_writer))

    def _start_lab(self) -> None:
        """The lab emulator, then a bridge per blimp on its ptys; the mocap client is pointed at its NatNet server."""
        import yaml

        from firmware_bridge.shared.typed_config import to_plain

        assert self.children is not None
        config_path = self.log_path.with_suffix(".config.yaml")
        config_path.write_text(yaml.safe_dump(to_plain(bridges_config(self.config, self.members)), sort_keys=False))
        info = self.children.start_emulator(self.config, self.endpoints, members=self.members)
        n = info.natnet
        self.natnet = dataclasses.replace(self.natnet, server_address="127.0.0.1", local_address="127.0.0.1",
                                          command_port=n.command_port, data_port=n.data_port, transport=n.transport,
                                          multicast_group=n.multicast_group)
        bridge_endpoints = self.endpoints
        if self.wifi is not None:
            self.children.link = self.wifi
            scheme, _, port = self.wifi_locator.partition("/")
            bridge_endpoints = [self.children.start_link(scheme, int(port.rsplit(":", 1)[1]))]
        self.children.start_bridges(config_path, bridge_endpoints,
                                    hub=self.config.emulator.bridges_in_hub(len(self.members)))

    def _start_viewers(self) -> None:
        assert self.children is not None
        if self._dashboard_factory is not None:
            self.children.adopt_dashboard(self._dashboard_factory(self.config, self.endpoints, self.members))
        for factory in self._viewer_factories:
            self.viewers.append(factory(self.config, self.endpoints, self.members))

    def _write_run_info(self) -> None:
        if self.options.run_info is None:
            return
        assert self.children is not None
        self.options.run_info.write_text(json.dumps({
            "pid": os.getpid(), "children": self.children.pids(), "endpoints": self.endpoints, "log": str(self.log_path),
            "logs": {i: str(p) for i, p in self.log_paths.items()},
            "log_writers": sorted({log.writer_pid for log in self.logs}), "link_security": self.config.link.security,
            "pki": None if self.pki_dir is None else str(self.pki_dir)}))

    # ------------------------------------------------------------------------------------------- the flight
    def member_config(self, member: FleetMember) -> SystemConfig:
        return member_config(self.config, member)

    def flight(self, status: StatusOutput | None = None) -> Flight:
        """The flight of every blimp, on the station's links and logs and one mocap client for all rigid bodies."""
        from groundstation.natnet.client import NatNetClient

        seats = [Seat(self.member_config(m), link, log, trajectory_factory(self.config, self.plan, m, self.fleet),
                      self._controller_faults(m.id))
                 for m, link, log in zip(self.members, self.links, self.logs)]
        mocap = NatNetClient(self.natnet, rigid_bodies=[m.rigid_body for m in self.members])
        on_start = self.children.flight_started if self.children is not None else None
        return Flight(self.config, self.plan, mocap=mocap, seats=seats, status=status, on_flight_start=on_start,
                      remote=self.share)

    def _controller_faults(self, blimp: str) -> tuple[SimFault, ...]:
        """An emulated flight's controller faults (`emulator.faults`) that hit this blimp."""
        if not self.options.emulator:
            return ()
        return tuple(SimFault(f.kind, f.start_s, f.duration_s) for f in self.config.emulator.faults  # type: ignore[arg-type]
                     if f.kind in STATION_FAULTS and f.blimp in (None, blimp))

    # ------------------------------------------------------------------------------------------- closing
    async def _close(self) -> None:
        """Every part that was built, in this order: logs, links, children (bridges first), viewers, session, PKI.

        The children and viewers go before the session: a bridge, emulator or viewer whose peer (this session's
        listener) is gone keeps trying to reconnect, and over quic/ (UDP: no refusal comes back) its own close then
        waits out the attempt, 5 s a child until `stop_all` kills it (measured: a one-blimp flight's end 0.8 s over
        tls/, 10.8 s over quic/ with the session closed first)."""
        loop = asyncio.get_running_loop()
        try:
            for log in self.logs:
                await loop.run_in_executor(None, log.close)
            if self.log_writer is not None:  # every log it served is finalised: it ends at once
                await loop.run_in_executor(None, self.log_writer.close)
            for link in self.links:
                link.close()
            if self.share is not None:
                print(self.share.summary(), file=sys.stderr, flush=True)  # stdout may be --json's
                self.share.close()
            if self.children is not None:
                self.children.stop_all()
            for viewer in self.viewers:
                viewer.terminate()
                viewer.join(5)
            if self.session is not None:
                self.session.close()
            if self.wifi is not None:
                self.wifi.close()  # its process stopped with the children; now the namespace
        finally:
            self.logs, self.links, self.session, self.viewers, self.share = [], [], None, [], None
            self.log_writer = None
            self._pki.close()
