"""The doctor's NatNet checks: one small class per check, each with one method, `run(evidence) -> CheckResult`.

Each reads the `NatNetEvidence` of one short session of the project's own client (doctor/probes.py). A check whose
prerequisite failed (no server, no frames) is skipped and says which check to read first.
"""

from __future__ import annotations

import math

from firmware_bridge.shared.attitude import quat_to_euler
from groundstation.doctor.probes import NatNetEvidence
from groundstation.doctor.result import CheckResult, fail, ok, skip, warn
from groundstation.natnet.axes import UP_AXES, MotiveFrame

LATENCY_WARN_S = 0.020  # mid-exposure -> arrival: Motive's system latency plus the network (5-8 ms in a good lab)
LATENCY_FAIL_S = 0.050
RTT_WARN_S = 0.002  # echo round trip: the exposure times are uncertain by up to half of it
RATE_WARN_FRACTION = 0.9  # measured frame rate below this fraction of Motive's own FrameRate
LEVEL_DEG = 10.0  # a blimp flies level (the barrier keeps roll and pitch within 5 deg)
TILTED_DEG = 25.0  # beyond the supervisor's hard attitude limits (safety.max_roll_deg): it would abort at once


def _server(ev: NatNetEvidence) -> str:
    s = ev.settings
    return f"{s.server_address}:{s.command_port}"


class NatNetServerCheck:
    """The NatNet server answers on its command port (NAT_CONNECT -> NAT_SERVERINFO)."""

    name = "natnet.server"

    def run(self, ev: NatNetEvidence) -> CheckResult:
        if ev.bind_error:
            return fail(self.name, f"cannot open the client's sockets: {ev.bind_error}",
                        f"natnet.local_address ({ev.settings.local_address}) must be an address of this host; "
                        f"in multicast, data port {ev.settings.data_port} must be free for SO_REUSEADDR sharing")
        info = ev.server_info
        if info is None:
            if ev.refused:
                return fail(self.name, f"nothing listens at {_server(ev)} (ICMP port unreachable)",
                            "start Motive and enable streaming (Streaming pane: Enable), or fix natnet.server_address / "
                            "natnet.command_port")
            return fail(self.name, f"no answer from {_server(ev)} within {ev.duration_s:.1f} s",
                        "is the Motive PC on and streaming enabled? check natnet.server_address, that this host reaches "
                        "it (ping) and that no firewall drops UDP 1510/1511")
        app = ".".join(str(v) for v in info.app_version)
        return ok(self.name, f"{info.name} {app} at {_server(ev)}, NatNet {info.version}, "
                             f"{'multicast ' + info.multicast_group + ':' + str(info.data_port) if info.is_multicast else 'unicast'}")


class TransportCheck:
    """The client's transport (multicast group, data port, interface; or unicast) matches what Motive streams."""

    name = "natnet.transport"

    def run(self, ev: NatNetEvidence) -> CheckResult:
        info, s = ev.server_info, ev.settings
        if info is None:
            return skip(self.name, "no server info (see natnet.server)")
        if info.is_multicast and s.transport != "multicast":
            return fail(self.name, "Motive streams multicast, natnet.transport is unicast: no frames will arrive",
                        f"set natnet.transport: multicast (group {info.multicast_group}, data port {info.data_port}), "
                        "or Motive's Transmission Type to Unicast")
        if not info.is_multicast and s.transport == "multicast":
            return fail(self.name, "Motive streams unicast, natnet.transport is multicast: frames stop after Motive's "
                                   "unicast timeout (no keep-alives are sent)",
                        "set natnet.transport: unicast, or Motive's Transmission Type to Multicast")
        if info.is_multicast:
            if info.multicast_group != s.multicast_group:
                return fail(self.name, f"Motive streams to group {info.multicast_group}, the client joins {s.multicast_group}",
                            f"set natnet.multicast_group: {info.multicast_group}")
            if info.data_port != s.data_port:
                return fail(self.name, f"Motive streams to data port {info.data_port}, the client listens on {s.data_port}",
                            f"set natnet.data_port: {info.data_port}")
            return ok(self.name, f"multicast {s.multicast_group}:{s.data_port} joined on {s.local_address}")
        return ok(self.name, f"unicast from {s.server_address} to {s.local_address}")


class FramesCheck:
    """Frames arrive, decode, and come at Motive's frame rate."""

    name = "natnet.frames"

    def run(self, ev: NatNetEvidence) -> CheckResult:
        s = ev.settings
        if ev.server_info is None:
            return skip(self.name, "no server info (see natnet.server)")
        if ev.frames == 0:
            if s.transport == "multicast":
                return fail(self.name, f"Motive answers but no frame reached {s.multicast_group}:{s.data_port} on "
                                       f"{s.local_address} in {ev.duration_s:.1f} s",
                            "natnet.local_address must be this host's address on the network facing Motive (and Motive's "
                            "Local Interface that network, not Loopback); check the firewall for UDP "
                            f"{s.data_port} and IGMP snooping on the switch; or try unicast on both sides")
            return fail(self.name, f"Motive answers but sent no frame to {s.local_address} in {ev.duration_s:.1f} s",
                        "in Motive's Streaming pane: Enable, Rigid Bodies on, Local Interface the network facing this host")
        if ev.accepted == 0:
            return fail(self.name, f"{ev.frames} frames arrived, none decoded ({ev.malformed} malformed: {ev.last_error})",
                        "force the bitstream with natnet.version, or check what else sends to the data port")
        rate = ev.rate_hz
        expected = ev.server_frame_rate
        detail = f"{ev.accepted} frames, {rate:.0f} Hz over {ev.rate_window_s:.1f} s"
        if expected and expected > 0:
            detail += f" (Motive: {expected:.0f} Hz)"
        if ev.malformed or ev.missing:
            detail += f", {ev.malformed} malformed, {ev.missing} missing"
        if expected and expected > 0 and ev.rate_window_s >= 0.5 and rate < RATE_WARN_FRACTION * expected:
            return warn(self.name, detail, "frames are lost between Motive and this host: use a wired link, check "
                                           "natnet.receive_buffer_bytes against net.core.rmem_max and the CPU load")
        if ev.malformed > max(2, 0.01 * ev.frames):
            return warn(self.name, detail, "another program sends to the data port, or the bitstream changed: set natnet.version")
        return ok(self.name, detail)


class RigidBodyCheck:
    """The configured rigid body is in Motive's model definitions and tracked."""

    name = "natnet.rigid_body"

    def run(self, ev: NatNetEvidence) -> CheckResult:
        wanted = ev.settings.rigid_body
        defs = ev.model_definitions
        if ev.server_info is None:
            return skip(self.name, "no server info (see natnet.server)")
        by_id = str(wanted).strip().isdigit()
        if defs is None and not by_id:
            return fail(self.name, f"no model definitions within {ev.duration_s:.1f} s: rigid body {wanted!r} unresolved",
                        "the command channel answers but not NAT_REQUEST_MODELDEF: restart Motive's streaming")
        names = [f"{rb.name} ({rb.id})" for rb in defs.rigid_bodies] if defs is not None else []
        if ev.rigid_body_id is None or (defs is not None and defs.find_rigid_body(wanted) is None and not by_id):
            return fail(self.name, f"rigid body {wanted!r} is not among Motive's: {', '.join(names) or 'none'}",
                        "set natnet.rigid_body to the asset's name in Motive (or its id), or create the rigid body "
                        "(select the blimp's markers, right click, Rigid Body -> Create From Selected)")
        label = f"{ev.rigid_body_name or wanted} (id {ev.rigid_body_id})"
        if ev.sample is None:
            if ev.frames:
                return fail(self.name, f"{label} is defined but in none of {ev.accepted} frames",
                            "enable the asset in Motive's Assets pane and Rigid Bodies in the Streaming pane")
            return skip(self.name, f"{label} defined; no frames to look at (see natnet.frames)")
        if not ev.sample.tracking_valid:
            return fail(self.name, f"{label} is defined but not tracked (Motive repeats its last pose)",
                        "bring the blimp into the cameras' volume; check that its markers are seen and not occluded")
        err = ev.sample.mean_error
        return ok(self.name, f"{label} tracked, mean marker error {err * 1e3:.2f} mm")


class LatencyCheck:
    """Mid-exposure to arrival (Motive's latency plus the network), from the frames' own stamps."""

    name = "natnet.latency"

    def run(self, ev: NatNetEvidence) -> CheckResult:
        if ev.accepted == 0 or math.isnan(ev.total_latency_s):
            return skip(self.name, "no frames (see natnet.frames)")
        total, system, network = ev.total_latency_s, ev.system_latency_s, ev.network_latency_s
        detail = f"exposure -> arrival {total * 1e3:.1f} ms (Motive {system * 1e3:.1f} ms"
        detail += f", network {network * 1e3:.1f} ms)" if not math.isnan(network) else ", network unknown: clock not synced)"
        if total > LATENCY_FAIL_S:
            return fail(self.name, detail, "over 50 ms: the estimator's delay compensation cannot hide it; use a wired "
                                           "link and reduce Motive's processing (Edit mode off, fewer assets)")
        if total > LATENCY_WARN_S:
            return warn(self.name, detail, "over 20 ms: check for Wi-Fi between Motive and this host and Motive's CPU load")
        return ok(self.name, detail)


class ClockSyncCheck:
    """The echo clock sync converged with a short round trip (exposure times are good to rtt/2)."""

    name = "natnet.clock_sync"

    def run(self, ev: NatNetEvidence) -> CheckResult:
        if ev.server_info is None:
            return skip(self.name, "no server info (see natnet.server)")
        if not ev.clock_converged:
            return warn(self.name, f"not converged after {ev.clock_samples} echo exchanges in {ev.duration_s:.1f} s",
                        "echo requests go unanswered or are slow: check that the command channel is not filtered; "
                        "mocap samples are then timed by arrival")
        rtt = ev.clock_rtt_min_s
        detail = f"converged, {ev.clock_samples} exchanges, min round trip {rtt * 1e3:.2f} ms"
        if rtt > RTT_WARN_S:
            return warn(self.name, detail, "a round trip over 2 ms makes the exposure times uncertain by rtt/2: use a "
                                           "wired link to the Motive PC")
        return ok(self.name, detail)


class UpAxisCheck:
    """Motive's streamed up axis matches natnet.frame.up_axis: the tracked body, decoded as configured, sits above
    the floor and level; decoded with the other up axis it would not (or the other way round: then warn)."""

    name = "natnet.up_axis"

    def run(self, ev: NatNetEvidence) -> CheckResult:
        frame_settings = ev.settings.frame
        configured = getattr(frame_settings, "up_axis", "y")
        if ev.raw_position is None or ev.raw_orientation is None or not ev.raw_tracked:
            return skip(self.name, f"configured {configured}-up; no tracked body to look at (see natnet.rigid_body)")
        other = next(a for a in UP_AXES if a != configured)
        mine = _pose(MotiveFrame(frame_settings, configured), ev.raw_position, ev.raw_orientation)
        theirs = _pose(MotiveFrame(frame_settings, other), ev.raw_position, ev.raw_orientation)
        if mine is None or theirs is None:
            return skip(self.name, "degenerate quaternion")
        (h_mine, tilt_mine, p_mine), (h_other, tilt_other, p_other) = mine, theirs
        fix = (f"set natnet.frame.up_axis: {other}, or Motive's Streaming pane Up Axis to {configured.upper()} Up "
               "(natnet.md section 13)")
        clues = []
        if h_mine < -0.05 and h_other > 0.05:
            clues.append(f"its height sits on the {other} axis: {h_mine:+.2f} m as configured (below the floor), "
                         f"{h_other:+.2f} m as {other}-up")
        if tilt_mine > TILTED_DEG and tilt_other < LEVEL_DEG:
            clues.append(f"it reads tilted {tilt_mine:.0f} deg as configured, level ({tilt_other:.0f} deg) as {other}-up")
        fence = ev.geofence
        if fence is not None and not _inside(p_mine, fence) and _inside(p_other, fence):
            clues.append(f"it is outside the geofence as configured ({_fmt(p_mine)}), inside as {other}-up ({_fmt(p_other)})")
        if clues:
            return warn(self.name, f"configured {configured}-up, but the stream looks {other}-up: " + "; ".join(clues), fix)
        return ok(self.name, f"{configured}-up: the body is {h_mine:+.2f} m above Motive's floor, tilted {tilt_mine:.1f} deg")


def _inside(p, fence) -> bool:
    lo, hi = fence
    return all(a <= v <= b for v, a, b in zip(p, lo, hi))


def _fmt(p) -> str:
    return "(" + ", ".join(f"{v:.2f}" for v in p) + ")"


def _pose(frame: MotiveFrame, position, orientation) -> tuple[float, float, tuple[float, ...]] | None:
    """(height above Motive's floor in m, tilt in deg, NED position) of a wire pose decoded by `frame`."""
    q = frame.quaternion_to_ned(orientation)
    if q is None:
        return None
    phi, theta, _ = quat_to_euler(q)
    p = frame.position_to_ned(position)
    d = p[2] - frame.position_to_ned((0.0, 0.0, 0.0))[2]  # relative to Motive's floor
    return -d, math.degrees(max(abs(phi), abs(theta))), p


NATNET_CHECKS = (NatNetServerCheck(), TransportCheck(), FramesCheck(), RigidBodyCheck(), UpAxisCheck(), LatencyCheck(),
                 ClockSyncCheck())
NATNET_QUICK = (NatNetServerCheck(), TransportCheck(), FramesCheck(), RigidBodyCheck(), UpAxisCheck())
