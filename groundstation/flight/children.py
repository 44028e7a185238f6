"""The processes `groundstation fly` starts: the lab emulator, a bridge per blimp attached to its ptys, the dashboard.

With N blimps (a fleet: `groundstation.fleet.fleet_members`)::

    children.start_emulator(config, endpoints, members=members)   # a LabInfo: .blimps[i] has blimp i's ptys, rigid body
    children.start_bridges(config_path, endpoints)                 # one `firmware-bridge` per blimp, as on N Pis

Each bridge is its own process named `bridge-<id>` (its output in `<flight>.bridge-<id>.log`), started with
`--id <id>` so that it serves that blimp's keys (blimp/<id>/cmd, .../imu, ...) and nothing else; one of them
dying leaves the others flying. One blimp is a fleet of one: its bridge is `bridge-<id>` too. With
`emulator.bridges: hub` (auto: above 4 blimps) every blimp's bridge runs in one process instead, `bridge-hub`
(groundstation/emulator/bridge_hub.py: the same Bridge code, one instance and one Zenoh session per blimp).

Every child is started with multiprocessing's *spawn* context (a fresh interpreter; a forked copy of a process
that has a Zenoh session hangs in zenoh.open). Each child's stdout and stderr go to its own file next to the
flight log, so the ground station's terminal holds only the dashboard or the status line, and nothing a child
prints can ever block the control loop's process. `stop_all()` stops them in order (bridge first: it sends
zeros on SIGTERM) and kills what does not exit in time; it is safe to call more than once and on every path.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from groundstation.emulator.lab_info import LabBlimp, LabInfo
from groundstation.realtime.child_output import redirect_output

SPAWN = multiprocessing.get_context("spawn")


def _emulator_entry(config, control, zenoh_connect, output: str | None, packets: str | None, members=None) -> None:
    redirect_output(output)
    from groundstation.emulator.lab import lab_process_main

    lab_process_main(config, control, zenoh_connect, packets, members)


def _exit_with_parent() -> None:
    """SIGTERM ourselves when the parent dies (SIGKILL gives us no other notice); the child shuts down cleanly."""
    import threading

    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.1)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _bridge_entry(argv: list[str], output: str | None, netns: str | None = None) -> None:
    redirect_output(output)
    if netns is not None:  # the emulated Wi-Fi (emulator.link.impairment): the bridge sits behind its veth
        from groundstation.emulator.link_net import enter_namespace

        enter_namespace(netns)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group; fly stops the bridge itself
    # In the emulated lab the bridge belongs to this flight: orphaned (fly was killed), it still zeroes the fans on
    # its own (the ground station's liveliness token is gone) and then exits instead of running on forever.
    _exit_with_parent()
    from firmware_bridge.main import main

    raise SystemExit(main(argv))


def _bridge_hub_entry(config_path: str, blimps: list, connect: list[str], output: str | None,
                      netns: str | None = None) -> None:
    """The hub process (emulator.bridges: hub): every blimp's bridge in one interpreter, until SIGTERM."""
    redirect_output(output)
    if netns is not None:  # the emulated Wi-Fi: the hub, and so every bridge's session, sits behind the veth
        from groundstation.emulator.link_net import enter_namespace

        enter_namespace(netns)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import logging
    import threading

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s bridge-hub %(levelname)s %(message)s")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda _signum, _frame: stop.set())
    _exit_with_parent()
    from groundstation.emulator.bridge_hub import serve_hub

    raise SystemExit(serve_hub(Path(config_path), blimps, connect, stop, listen=_bridge_listen(connect)))


def _bridge_listen(connect: Sequence[str]) -> list[str]:
    """A listener on 127.0.0.1 of the link's scheme: nothing connects to it; it keeps the bridge off the LAN."""
    scheme = connect[0].split("/", 1)[0] if connect else "tcp"
    return [f"{scheme}/127.0.0.1:0"]


HUB = "bridge-hub"  # the hub's process name (emulator.bridges: hub), its key in pids(), its output file


@dataclass
class Children:
    """The running children of one flight."""

    output_dir: Path
    label: str
    emulator: Any = None
    emulator_control: Any = None
    emulator_info: LabInfo | None = None
    emulator_stats: dict = field(default_factory=dict)  # what the emulator said when it stopped
    bridges: dict[str, Any] = field(default_factory=dict)  # process name ("bridge-<id>") -> process
    dashboard: Any = None
    link: Any = None  # the emulated Wi-Fi (emulator/link_proc.EmulatedLink), when emulator.link.impairment is set
    link_stats: dict = field(default_factory=dict)  # what the link process said when it stopped

    def _output(self, name: str) -> str:
        return str(self.output_dir / f"{self.label}.{name}.log")

    # ------------------------------------------------------------------------------------------- start
    def start_emulator(self, config, zenoh_connect: list[str], timeout_s: float = 30.0, members=None) -> LabInfo:
        """Start the lab emulator; returns its ready info (`LabEmulator.ready_info`: the NatNet endpoint, and per
        blimp its ptys and rigid body). `members`: the fleet (default: the configuration's one blimp)."""
        parent_end, child_end = SPAWN.Pipe(duplex=True)
        self.emulator = SPAWN.Process(target=_emulator_entry, name="lab-emulator", daemon=False,
                                      args=(config, child_end, zenoh_connect, self._output("emulator"),
                                            str(self.output_dir / f"{self.label}.motor.csv"), members))
        self.emulator.start()
        child_end.close()
        self.emulator_control = parent_end
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if parent_end.poll(0.05):
                msg = parent_end.recv()
                if "ready" in msg:
                    info: LabInfo = msg["ready"]
                    self.emulator_info = info
                    return info
            if not self.emulator.is_alive():
                break
        raise RuntimeError(f"the lab emulator did not start (see {self._output('emulator')})")

    def start_link(self, scheme: str, station_port: int) -> str:
        """The emulated Wi-Fi's process for a `link` made (its namespace created) by the caller and adopted here, so
        that it stops after the bridges; returns the endpoint the bridges connect to."""
        assert self.link is not None, "adopt the EmulatedLink first (children.link = ...)"
        return str(self.link.start(scheme, station_port, output=self._output("link")))

    def start_bridge(self, config_path: Path, motor_port: str, imu_port: str, connect: list[str], *,
                     blimp_id: str | None = None, name: str | None = None) -> Any:
        """`firmware-bridge` attached to the emulator's pseudo-terminals, connecting to the ground station (with the
        link's security of `config_path`: its own certificate and the command secret on a secured link).

        `blimp_id` overrides blimp.id of the config file (`--id`: the keys it serves); `name` is the process's
        name, its key in pids() and its output file `<flight>.<name>.log` (default `bridge-<id>`, or `bridge` when
        the config file's blimp serves). Returns the process."""
        name = name or (f"bridge-{blimp_id}" if blimp_id is not None else "bridge")
        if name in self.bridges:
            raise ValueError(f"a bridge named {name!r} is already running")
        argv = ["--config", str(config_path), "--motor-port", motor_port, "--imu-port", imu_port, "--log-level", "WARNING"]
        if blimp_id is not None:
            argv += ["--id", blimp_id]
        for endpoint in connect:
            argv += ["--connect", endpoint]
        argv += ["--listen", *_bridge_listen(connect)]
        netns = self.link.network.path if self.link is not None else None
        proc = SPAWN.Process(target=_bridge_entry, name=name, daemon=False, args=(argv, self._output(name), netns))
        proc.start()
        self.bridges[name] = proc
        return proc

    def start_bridges(self, config_path: Path, connect: list[str],
                      blimps: Sequence[LabBlimp] | None = None, *, hub: bool = False) -> dict[str, Any]:
        """One bridge per blimp of the emulator (`blimps`: default the started emulator's), each with its blimp's
        id and ptys, named `bridge-<id>` (one blimp too); with `hub`, all of them in one process named
        `bridge-hub` (emulator.bridges). Returns name -> process."""
        if blimps is None:
            blimps = self.emulator_info.blimps if self.emulator_info is not None else ()
        if not blimps:
            raise RuntimeError("no blimps to start bridges for: start the emulator first")
        if hub:
            return {HUB: self.start_bridge_hub(config_path, connect, blimps)}
        started = {}
        for b in blimps:
            name = f"bridge-{b.id}"
            started[name] = self.start_bridge(config_path, b.motor_port, b.imu_port, connect, blimp_id=b.id, name=name)
        return started

    def start_bridge_hub(self, config_path: Path, connect: list[str], blimps: Sequence[LabBlimp]) -> Any:
        """Every blimp's bridge in one process (`groundstation.emulator.bridge_hub`), each with its own id, ptys,
        Zenoh session and nonce; named `bridge-hub`. Returns the process."""
        from groundstation.emulator.bridge_hub import HubBlimp

        if HUB in self.bridges:
            raise ValueError("the bridge hub is already running")
        served = [HubBlimp(b.id, b.motor_port, b.imu_port) for b in blimps]
        netns = self.link.network.path if self.link is not None else None
        proc = SPAWN.Process(target=_bridge_hub_entry, name=HUB, daemon=False,
                             args=(str(config_path), served, list(connect), self._output(HUB), netns))
        proc.start()
        self.bridges[HUB] = proc
        return proc

    def adopt_dashboard(self, process: Any) -> None:
        """A dashboard process started by the caller (it renders; the flight never imports it): stopped with the rest."""
        self.dashboard = process

    # ------------------------------------------------------------------------------------------- talk
    def flight_started(self, t0: float) -> None:
        """Tell the emulator when the flight started (its scripted faults count from there)."""
        if self.emulator_control is not None:
            try:
                self.emulator_control.send({"flight_start": t0})
            except (OSError, EOFError):
                pass
        if self.link is not None:  # its bursts and blackouts count from there too
            self.link.flight_started(t0)

    def pids(self) -> dict[str, int | None]:
        """Process name -> pid: "emulator", "dashboard", and each bridge by its name ("bridge-<id>")."""
        out: dict[str, int | None] = {"emulator": self.emulator.pid if self.emulator is not None else None}
        out.update({name: p.pid for name, p in self.bridges.items()})
        if self.link is not None and self.link.process is not None:
            out["link"] = self.link.process.pid
        out["dashboard"] = self.dashboard.pid if self.dashboard is not None else None
        return out

    # ------------------------------------------------------------------------------------------- stop
    def stop_all(self, timeout_s: float = 5.0) -> dict[str, int | None]:
        """Stop every child (the bridges, then the emulator, then the dashboard); returns their exit codes.

        The bridges get SIGTERM together (each sends zeros as it goes) and are then waited for, so N bridges take
        about as long as one. The emulator is asked to stop on its pipe; what it answers is kept in emulator_stats.
        """
        codes: dict[str, int | None] = {}
        bridges = list(self.bridges.items())
        for _, proc in bridges:
            if proc.is_alive():
                proc.terminate()
        for name, proc in bridges:
            codes[name] = self._finish(proc, timeout_s)
        self.bridges = {}
        if self.link is not None:  # after the bridges (their last zeros crossed it), before the emulator
            self.link_stats = self.link.stop(timeout_s)
        if self.emulator is not None:
            proc = self.emulator
            if proc.is_alive() and self.emulator_control is not None:
                try:
                    self.emulator_control.send({"stop": True})
                except (OSError, EOFError):
                    proc.terminate()
                self._collect_emulator_stats(proc, timeout_s)
            elif proc.is_alive():
                proc.terminate()
            codes["emulator"] = self._finish(proc, timeout_s)
            self.emulator = None
        if self.dashboard is not None:
            proc = self.dashboard
            if proc.is_alive():
                proc.terminate()
            codes["dashboard"] = self._finish(proc, timeout_s)
            self.dashboard = None
        if self.emulator_control is not None:
            self.emulator_control.close()
            self.emulator_control = None
        return codes

    def _collect_emulator_stats(self, proc: Any, timeout_s: float) -> None:
        """Read the emulator's {"stopped": stats} (it sends it just before exiting)."""
        deadline = time.monotonic() + timeout_s
        control = self.emulator_control
        while time.monotonic() < deadline:
            try:
                if control.poll(0.05):
                    msg = control.recv()
                    if "stopped" in msg:
                        self.emulator_stats = msg["stopped"]
                        return
                elif not proc.is_alive():
                    return
            except (OSError, EOFError):
                return

    @staticmethod
    def _finish(proc: Any, timeout_s: float) -> int | None:
        proc.join(timeout_s)
        if proc.is_alive():
            proc.kill()
            proc.join(2.0)
        return proc.exitcode
