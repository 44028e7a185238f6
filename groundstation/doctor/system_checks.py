"""The doctor's host checks: real-time permissions, load, CPU frequency governor, idle-state wake-up latency, the
process's scheduling (affinity, GIL switch interval, threads). One small class per check with
one method; each reads the host itself (the /proc and /sys paths are parameters, so tests can hand in their own)."""

from __future__ import annotations

import os
import resource
from collections.abc import Mapping
from pathlib import Path

from groundstation.doctor.result import CheckResult, fail, ok, skip, warn

CAP_SYS_NICE = 23
LOAD_WARN_PER_CORE = 0.8
DEEP_IDLE_US = 50  # an idle state slower than this to leave is worth holding /dev/cpu_dma_latency against


def effective_capabilities(status_path: str | Path = "/proc/self/status") -> int | None:
    """The process's effective capability bits (CapEff), or None where /proc does not say."""
    try:
        for line in Path(status_path).read_text().splitlines():
            if line.startswith("CapEff:"):
                return int(line.split()[1], 16)
    except (OSError, ValueError, IndexError):
        return None
    return None


class RealtimeCheck:
    """SCHED_FIFO is available at loop.realtime_priority (root, CAP_SYS_NICE, or RLIMIT_RTPRIO high enough)."""

    name = "system.realtime"

    def __init__(self, priority: int | None, status_path: str | Path = "/proc/self/status",
                 rt_runtime_path: str | Path = "/proc/sys/kernel/sched_rt_runtime_us") -> None:
        self.priority, self.status_path, self.rt_runtime_path = priority, status_path, rt_runtime_path

    def run(self) -> CheckResult:
        if not hasattr(os, "sched_setscheduler"):
            return skip(self.name, "SCHED_FIFO does not exist on this platform")
        wanted = self.priority or 1
        root = os.geteuid() == 0
        caps = effective_capabilities(self.status_path)
        cap = caps is not None and bool(caps >> CAP_SYS_NICE & 1)
        soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
        limit = "unlimited" if soft == resource.RLIM_INFINITY else str(soft)
        allowed = root or cap or soft == resource.RLIM_INFINITY or soft >= wanted
        why = "root" if root else "CAP_SYS_NICE" if cap else f"RLIMIT_RTPRIO {limit}"
        try:
            runtime = int(Path(self.rt_runtime_path).read_text())
        except (OSError, ValueError):
            runtime = None
        throttle = "" if runtime is None else (" (no real-time throttling)" if runtime < 0
                                               else f", real-time throttling leaves others {100 - runtime / 1e4:.0f} %")
        configured = f"loop.realtime_priority {self.priority}" if self.priority else "loop.realtime_priority null"
        if allowed:
            return ok(self.name, f"SCHED_FIFO {wanted} allowed ({why}); {configured}{throttle}")
        fix = ("run as root, or give the user a real-time limit (/etc/security/limits.d: '@realtime - rtprio 50'; "
               "systemd: LimitRTPRIO=50 or AmbientCapabilities=CAP_SYS_NICE)")
        if self.priority:
            return fail(self.name, f"{configured}, but SCHED_FIFO is not allowed (RLIMIT_RTPRIO {limit}, no "
                                   "CAP_SYS_NICE): the loop would run under the normal scheduler", fix)
        return warn(self.name, f"SCHED_FIFO not allowed (RLIMIT_RTPRIO {limit}, no CAP_SYS_NICE); {configured}",
                    fix + "; on a busy host it keeps the tail lateness sub-millisecond (docs/timing.md)")


class LoadCheck:
    """The host's 1-minute load per core (a busy host delays the control tick)."""

    name = "system.load"

    def run(self) -> CheckResult:
        try:
            one, five, _ = os.getloadavg()
        except OSError:
            return skip(self.name, "no load average on this platform")
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        detail = f"load {one:.2f} / {five:.2f} (1 / 5 min) on {cores} cores"
        if one / cores > LOAD_WARN_PER_CORE:
            return warn(self.name, detail, "other work competes with the control loop: stop it, or set "
                                           "loop.realtime_priority (see system.realtime)")
        return ok(self.name, detail)


class GovernorCheck:
    """The CPU frequency governor (scaling_governor) is `performance`: ondemand/powersave add wake-up latency."""

    name = "system.governor"

    def __init__(self, cpu_root: str | Path = "/sys/devices/system/cpu") -> None:
        self.cpu_root = Path(cpu_root)

    def run(self) -> CheckResult:
        governors: dict[str, str] = {}
        for path in sorted(self.cpu_root.glob("cpu[0-9]*/cpufreq/scaling_governor")):
            try:
                governors[path.parent.parent.name] = path.read_text().strip()
            except OSError:
                continue
        if not governors:
            return ok(self.name, "no cpufreq governor exposed (fixed frequency, or a VM)")
        kinds = sorted(set(governors.values()))
        detail = ", ".join(f"{k} on {sum(1 for g in governors.values() if g == k)} cpus" for k in kinds)
        if kinds != ["performance"]:
            return warn(self.name, detail, "sudo cpupower frequency-set -g performance (or echo performance > "
                                           f"{self.cpu_root}/cpu*/cpufreq/scaling_governor)")
        return ok(self.name, detail)


class WakeupCheck:
    """How long an idle CPU takes to wake (cpuidle states' exit latencies), and whether the station could hold
    /dev/cpu_dma_latency to keep the CPUs out of the deep ones during a flight (docs/timing.md: OS knobs)."""

    name = "system.wakeup"

    def __init__(self, cpu_root: str | Path = "/sys/devices/system/cpu", dma_path: str | Path = "/dev/cpu_dma_latency",
                 deep_us: int = DEEP_IDLE_US) -> None:
        self.cpu_root, self.dma_path, self.deep_us = Path(cpu_root), Path(dma_path), deep_us

    def run(self) -> CheckResult:
        states = []
        for state in sorted((self.cpu_root / "cpu0" / "cpuidle").glob("state[0-9]*")):
            try:
                states.append(((state / "name").read_text().strip(), int((state / "latency").read_text())))
            except (OSError, ValueError):
                continue
        try:
            driver = (self.cpu_root / "cpuidle" / "current_driver").read_text().strip()
        except OSError:
            driver = "none"
        holdable = self.dma_path.exists() and os.access(self.dma_path, os.W_OK)
        listed = ", ".join(f"{n} {lat} us" for n, lat in states) or "no idle states exposed"
        detail = (f"cpuidle {driver}: {listed}; {self.dma_path} "
                  f"{'writable (the station may hold it)' if holdable else 'not writable'}")
        deepest = max((lat for _, lat in states), default=0)
        if deepest > self.deep_us and not holdable:
            return warn(self.name, detail, f"idle states up to {deepest} us delay the tick's wake-up: run the station "
                                           f"with write access to {self.dma_path} (root, or a udev rule for its group)")
        return ok(self.name, detail)


class SchedulingCheck:
    """What the station's process runs with: CPUs it may use, the GIL switch interval, its Python threads (every
    thread besides the loop's can hold the GIL up to one switch interval while the tick waits), and BLAS's threads
    (the station runs BLAS on its own thread: groundstation/realtime/blas_threads.py; a user's OPENBLAS_NUM_THREADS
    above 1 gives back the worker a tick can wait for behind real-time work)."""

    name = "system.scheduling"

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        self.environ = os.environ if environ is None else environ

    def run(self) -> CheckResult:
        import sys
        import threading

        import numpy  # noqa: F401  (the BLAS the station loads with it, to report)

        from groundstation.realtime.blas_threads import blas_limit, loaded_blas

        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        threads = [t.name for t in threading.enumerate() if t is not threading.main_thread()]
        libraries = ", ".join(f"{name} {version} ({n} threads here)" for name, version, n in loaded_blas()) or "none loaded"
        limit = blas_limit(self.environ)
        detail = (f"CPUs {','.join(map(str, cpus)) or 'unknown'} of {os.cpu_count()}; GIL switch interval "
                  f"{sys.getswitchinterval() * 1e3:g} ms; Python threads besides the loop: "
                  f"{', '.join(threads) if threads else 'none'}; BLAS {libraries}, the station's on {limit} thread"
                  f"{'s' if limit > 1 else ''}")
        if limit > 1:
            return warn(self.name, detail, f"OPENBLAS_NUM_THREADS={self.environ['OPENBLAS_NUM_THREADS']} gives the "
                                           "station a BLAS worker under the normal scheduler, which a tick can wait "
                                           "for behind real-time work (682 ms measured: docs/timing.md): unset it")
        return ok(self.name, detail)
