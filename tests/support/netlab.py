"""Machines for the router tests: network namespaces joined to a router's namespace by veth pairs, and the processes
of a lab (router, bridges on emulated gondolas, stand-in stations and dashboards) in them or on 127.0.0.1.

Namespaces are `gtmab-<pid>-<name>` (the test process's pid: parallel runs never collide), each with one veth pair
to the router's namespace `gtmab-<pid>-r` and a /30 of its own (10.77.<i>.1 the router's side, 10.77.<i>.2 the
machine's). The router's namespace does not forward IP (a new namespace never does), so two machines can reach each
other only through the router *process*: whatever gets from a station to a bridge crossed two veth pairs and Zenoh's
router. Nothing outside the namespaces is touched. `NetLab.close()` deletes them (which deletes their veths); stale
ones of crashed runs (their pid gone) are deleted when a new NetLab starts.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PREFIX = "gtmab-"
ROUTER_PORT = 7447


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], check=check, capture_output=True, text=True, timeout=20)


def remove_stale_namespaces() -> list[str]:
    """Delete gtmab-<pid>-* namespaces whose pid is not a running process (a crashed or killed test run)."""
    removed = []
    listing = ip("netns", "list", check=False).stdout
    for line in listing.splitlines():
        name = line.split()[0] if line.split() else ""
        if not name.startswith(PREFIX):
            continue
        pid_text = name[len(PREFIX):].split("-", 1)[0]
        if not pid_text.isdigit():
            continue
        try:
            os.kill(int(pid_text), 0)
            continue  # its run is still going
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        ip("netns", "del", name, check=False)
        removed.append(name)
    return removed


class NetLab:
    """The router's namespace and one namespace per machine, each on its own veth pair to the router's."""

    def __init__(self, machines: Sequence[str]) -> None:
        self.tag = f"{PREFIX}{os.getpid()}"
        self.router_ns = f"{self.tag}-r"
        self.machines = list(machines)
        self.created: list[str] = []
        self.index = {name: i + 1 for i, name in enumerate(self.machines)}

    # ------------------------------------------------------------------------------------------ names
    def ns(self, machine: str) -> str:
        return self.router_ns if machine == "r" else f"{self.tag}-{machine}"

    def router_address(self, machine: str) -> str:
        """The router's address on `machine`'s link (the only one `machine` can reach)."""
        return f"10.77.{self.index[machine]}.1"

    def address(self, machine: str) -> str:
        return f"10.77.{self.index[machine]}.2"

    def veths(self, machine: str) -> tuple[str, str]:
        """(the router's end, the machine's end): at most 15 characters."""
        i = self.index[machine]
        pid = os.getpid() % 100000
        return f"gt{pid}r{i}", f"gt{pid}m{i}"

    def router_endpoint(self, machine: str) -> str:
        return f"tls/{self.router_address(machine)}:{ROUTER_PORT}"

    # ------------------------------------------------------------------------------------------ life cycle
    def create(self) -> None:
        """Make the namespaces and links; raises `subprocess.CalledProcessError` when `ip netns add` is refused."""
        remove_stale_namespaces()
        ip("netns", "add", self.router_ns)
        self.created.append(self.router_ns)
        ip("-n", self.router_ns, "link", "set", "lo", "up")
        for machine in self.machines:
            ns = self.ns(machine)
            ip("netns", "add", ns)
            self.created.append(ns)
            ip("-n", ns, "link", "set", "lo", "up")
            r_end, m_end = self.veths(machine)
            ip("link", "add", r_end, "netns", self.router_ns, "type", "veth", "peer", "name", m_end, "netns", ns)
            ip("-n", self.router_ns, "addr", "add", f"{self.router_address(machine)}/30", "dev", r_end)
            ip("-n", ns, "addr", "add", f"{self.address(machine)}/30", "dev", m_end)
            ip("-n", self.router_ns, "link", "set", r_end, "up")
            ip("-n", ns, "link", "set", m_end, "up")

    def close(self) -> None:
        for ns in reversed(self.created):
            ip("netns", "del", ns, check=False)
        self.created.clear()

    # ------------------------------------------------------------------------------------------ use
    def prefix(self, machine: str | None) -> list[str]:
        """The command prefix that runs a program on `machine` (None: here, in the test's own namespace)."""
        return [] if machine is None else ["ip", "netns", "exec", self.ns(machine)]

    def counters(self, machine: str) -> dict[str, int]:
        """Bytes and packets through the router's end of `machine`'s veth (`ip -s link`)."""
        r_end, _ = self.veths(machine)
        stats = json.loads(ip("-n", self.router_ns, "-s", "-j", "link", "show", "dev", r_end).stdout)[0]["stats64"]
        return {"rx_bytes": stats["rx"]["bytes"], "tx_bytes": stats["tx"]["bytes"],
                "rx_packets": stats["rx"]["packets"], "tx_packets": stats["tx"]["packets"]}

    def can_connect(self, machine: str, address: str, port: int) -> str:
        """Try a TCP connection from `machine` to address:port: "connected", or the error (e.g. unreachable)."""
        code = ("import socket,sys\ns=socket.socket()\ns.settimeout(2)\n"
                "try:\n    s.connect((sys.argv[1], int(sys.argv[2])));print('connected')\n"
                "except OSError as e:\n    print(e.strerror or e)\n")
        out = subprocess.run([*self.prefix(machine), sys.executable, "-c", code, address, str(port)],
                             capture_output=True, text=True, timeout=20)
        return out.stdout.strip()


class Lines:
    """Reads a child's stdout on a thread so a test can wait for a line with a timeout."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.q: queue.Queue[str] = queue.Queue()
        self.all: list[str] = []
        threading.Thread(target=self._pump, args=(proc,), daemon=True).start()

    def _pump(self, proc: subprocess.Popen) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            self.all.append(line)
            self.q.put(line)

    def wait_for(self, prefix: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no line starting with {prefix!r} within {timeout} s; got {self.all!r}")
            try:
                line = self.q.get(timeout=left)
            except queue.Empty:
                continue
            if line.startswith(prefix):
                return line

    def last(self, prefix: str) -> str | None:
        return next((line for line in reversed(self.all) if line.startswith(prefix)), None)


class Child:
    """One process of the lab (stdout read line by line, stderr in a file); `stop()` SIGTERMs it, then kills."""

    def __init__(self, name: str, argv: list[str], log_dir: Path) -> None:
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        with open(self.log_path, "w") as err:  # the child keeps its own copy of the descriptor
            self.proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=err, text=True)
        self.out = Lines(self.proc)

    def log(self) -> str:
        return self.log_path.read_text()

    def wait_for(self, prefix: str, timeout: float) -> str:
        try:
            return self.out.wait_for(prefix, timeout)
        except AssertionError as exc:
            raise AssertionError(f"{self.name}: {exc}\n--- its stderr:\n{self.log()[-3000:]}") from None

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 15.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        time.sleep(0.05)  # the reader thread takes the last lines
        return self.proc.returncode

    def kill(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(5)


def router_argv(overlay: Path, listen: str | Sequence[str], blimps: Sequence[str]) -> list[str]:
    endpoints = [listen] if isinstance(listen, str) else list(listen)
    return [sys.executable, "-m", "groundstation", "router", "--config", str(overlay),
            *(a for e in endpoints for a in ("--listen", e)), "--blimps", ",".join(blimps)]


def bridge_argv(overlay: Path, blimp_id: str, connect: str, motor: str, imu: str) -> list[str]:
    """A bridge that is only a client of the router (it listens nowhere)."""
    return [sys.executable, "-m", "firmware_bridge.main", "--config", str(overlay), "--id", blimp_id,
            "--motor-port", motor, "--imu-port", imu, "--connect", connect, "--set", "link.bridge.listen=[]",
            "--stats-on-exit", "--set", "bridge.imu_reset_gpio=null", "--log-level", "INFO"]


def station_argv(overlay: Path, blimp_id: str, connect: str, wrench: Sequence[float], *extra: str) -> list[str]:
    return [sys.executable, str(REPO / "tests" / "support" / "gs_standin.py"), "--connect", json.dumps([connect]), "--link",
            str(overlay), "--id", blimp_id, "--wrench", *map(str, wrench), *extra]


def fleet_dashboard_argv(overlay: Path, connect: str, duration: float) -> list[str]:
    return [sys.executable, str(REPO / "tests" / "support" / "fleet_dashboard_standin.py"), "--connect", json.dumps([connect]),
            "--link", str(overlay), "--duration", str(duration)]
