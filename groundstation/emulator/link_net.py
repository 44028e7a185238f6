"""The emulated Wi-Fi: the bridges' own network namespace, its veth pair to the station, and the kernel's drops.

`LinkNetwork.create()` (in `fly`, before the flight, or in a test) makes a namespace `gtlink-<pid>-<n>` with a veth
pair: the station's end in this namespace (198.18.x.y/30, the benchmarking range), the bridges' end in theirs, and
an nftables table on the bridges' end: ingress (station -> bridge) and egress (bridge -> station) each drop IPv4
packets at random (`numgen random`: the kernel drops them after TCP sent them, so TCP retransmits as it would on
Wi-Fi), and two empty `outage` chains that the link process (link_proc.py) fills with a drop-everything rule for a
burst or a blackout. Delay and jitter are netem's where the kernel has it (`tc qdisc ... netem` on both ends),
else the link process's relay's. Nothing outside the namespace is touched but the station's end of the veth and its
/30 route, both deleted with the namespace. `close()` deletes them; a namespace of a run whose pid is gone is
deleted when the next one is made.

What it needs: root or CAP_NET_ADMIN, `ip` (iproute2) and `nft` with libnftables (the Debian package `nftables`);
`missing()` names what is not there, and `create()` raises `LinkUnavailable` with that text.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import itertools
import os
import shutil
import subprocess
from dataclasses import dataclass

from groundstation.impairment.spec import Impairment

PREFIX = "gtlink-"
TABLE = "gtlink"
CLONE_NEWNET = 0x40000000
CAP_NET_ADMIN = 12
_instances = itertools.count()


class LinkUnavailable(RuntimeError):
    """The impairment cannot be set up here: the message names what is missing and how to get it."""


def _cap_net_admin() -> bool:
    if os.geteuid() == 0:
        return True
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> CAP_NET_ADMIN & 1)
    except OSError:
        pass
    return False


def libnftables_path() -> str | None:
    return ctypes.util.find_library("nftables")


def missing() -> list[str]:
    """What the impairment needs and this machine lacks (empty: it can run)."""
    out = []
    if not _cap_net_admin():
        out.append("root or CAP_NET_ADMIN (network namespaces and nftables rules)")
    if shutil.which("ip") is None:
        out.append("the `ip` command (iproute2)")
    if shutil.which("nft") is None or libnftables_path() is None:
        out.append("nftables (`nft` and libnftables: apt-get install nftables)")
    return out


def _run(*argv: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(list(argv), check=check, capture_output=True, text=True, timeout=20)


def enter_namespace(path: str) -> None:
    """Move this (single-threaded, just started) process into the network namespace at `path`
    (/run/netns/<name>). os.setns is Python 3.12's; this is the same call through libc."""
    libc = ctypes.CDLL(None, use_errno=True)
    fd = os.open(path, os.O_RDONLY)
    try:
        if libc.setns(fd, CLONE_NEWNET) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f"setns({path}): {os.strerror(err)}")
    finally:
        os.close(fd)


def remove_stale() -> None:
    """Delete gtlink-<pid>-* namespaces whose pid is gone (a killed run's)."""
    for line in _run("ip", "netns", "list", check=False).stdout.splitlines():
        name = line.split()[0] if line.split() else ""
        pid = name[len(PREFIX):].split("-", 1)[0] if name.startswith(PREFIX) else ""
        if not pid.isdigit():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            _run("ip", "netns", "del", name, check=False)
        except PermissionError:
            pass


def nft_rules(impairment: Impairment, device: str) -> str:
    """The nftables table of the bridges' namespace: random loss each way, and the empty outage chains."""
    drop = ""
    if impairment.loss > 0:
        drop = f"    meta protocol ip numgen random mod 1000000 < {round(impairment.loss * 1e6)} counter drop\n"
    chains = []
    for chain, hook in (("in", "ingress"), ("out", "egress")):
        chains.append(f"  chain outage_{chain} {{\n    type filter hook {hook} device \"{device}\" priority -10; "
                      f"policy accept;\n  }}\n")
        chains.append(f"  chain loss_{chain} {{\n    type filter hook {hook} device \"{device}\" priority 0; "
                      f"policy accept;\n{drop}  }}\n")
    return f"table netdev {TABLE} {{\n{''.join(chains)}}}\n"


@dataclass
class LinkNetwork:
    """One namespace for the bridges and its veth pair to the station (see the module docstring)."""

    impairment: Impairment
    name: str = ""
    host_device: str = ""
    ns_device: str = ""
    host_address: str = ""
    ns_address: str = ""
    netem: bool = False  # delay and jitter by the kernel's netem (else the link process's relay)
    created: bool = False

    @property
    def path(self) -> str:
        return f"/run/netns/{self.name}"

    def create(self) -> LinkNetwork:
        lacking = missing()
        if lacking:
            raise LinkUnavailable("emulator.link.impairment needs " + "; ".join(lacking))
        remove_stale()
        n = next(_instances)
        pid = os.getpid()
        self.name = f"{PREFIX}{pid}-{n}"
        tag = f"{pid % 100000}{n}"[-9:]
        self.host_device, self.ns_device = f"gl{tag}h", f"gl{tag}n"
        try:
            _run("ip", "netns", "add", self.name)
            self.created = True
            _run("ip", "link", "add", self.host_device, "type", "veth", "peer", "name", self.ns_device, "netns", self.name)
            self._address(pid * 8 + n)
            _run("ip", "link", "set", self.host_device, "up")
            _run("ip", "-n", self.name, "link", "set", self.ns_device, "up")
            _run("ip", "-n", self.name, "link", "set", "lo", "up")
            self._load_rules()
            self.netem = self.impairment.needs_relay and self._try_netem()
        except subprocess.CalledProcessError as exc:
            self.close()
            raise LinkUnavailable(f"emulator.link.impairment: {' '.join(exc.cmd)} failed: {exc.stderr.strip()}") from None
        return self

    def _address(self, seed: int) -> None:
        """A free /30 of 198.18.0.0/15 for the pair (tried from one chosen by the pid: parallel runs differ)."""
        for k in range(64):
            index = (seed + k) % 32768  # 2^15 /30s in a /15
            prefix = f"198.{18 + (index >> 14)}.{(index >> 6) & 255}."
            low = (index & 63) << 2
            host, ns = f"{prefix}{low + 1}", f"{prefix}{low + 2}"
            if _run("ip", "addr", "add", f"{host}/30", "dev", self.host_device, check=False).returncode == 0:
                self.host_address, self.ns_address = host, ns
                _run("ip", "-n", self.name, "addr", "add", f"{ns}/30", "dev", self.ns_device)
                return
        raise LinkUnavailable("emulator.link.impairment: no free /30 in 198.18.0.0/15 for the veth pair")

    def _load_rules(self) -> None:
        subprocess.run(["ip", "netns", "exec", self.name, "nft", "-f", "-"], input=nft_rules(self.impairment, self.ns_device),
                       check=True, capture_output=True, text=True, timeout=20)

    def _try_netem(self) -> bool:
        """netem delay + jitter on both ends' egress, where the kernel has netem (this VM's has not)."""
        imp = self.impairment
        args = ["netem", "delay", f"{imp.delay_s * 1e3:g}ms", f"{imp.jitter_s * 1e3:g}ms"]
        first = _run("ip", "netns", "exec", self.name, "tc", "qdisc", "add", "dev", self.ns_device, "root", *args,
                     check=False)
        if first.returncode != 0:
            return False
        _run("tc", "qdisc", "add", "dev", self.host_device, "root", *args)
        return True

    def close(self) -> None:
        """Delete the namespace (and so both veth ends, the nft table and the route); safe to call again."""
        if self.created:
            _run("ip", "netns", "del", self.name, check=False)
            _run("ip", "link", "del", self.host_device, check=False)  # gone with its peer; a no-op then
            self.created = False

    def counters(self) -> dict[str, int]:
        """Packets the kernel dropped at random, each way ({"in": n, "out": n}; station -> bridge is in)."""
        return parse_counters(_run("ip", "netns", "exec", self.name, "nft", "list", "table", "netdev", TABLE,
                                   check=False).stdout)


def parse_counters(listing: str) -> dict[str, int]:
    """The random-loss chains' drop counters from `nft list table netdev gtlink` ({"in": n, "out": n})."""
    out = {}
    chain = ""
    for raw in listing.splitlines():
        text = raw.strip()
        if text.startswith("chain "):
            chain = text.split()[1]
        elif "counter packets" in text and chain.startswith("loss_"):
            out[chain[5:]] = int(text.split("counter packets")[1].split()[0])
    return out
