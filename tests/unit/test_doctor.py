"""`groundstation doctor`: each check on made-up evidence (every level and its fix), the endpoint, certificate and
host checks, the JSON form. The doctor for real (against the Motive emulator, a Zenoh stand-in, the CLI and `fly`)
is in tests/e2e/test_doctor_live.py."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import socket
import threading
from pathlib import Path

from doctor_fakes import status
from free_ports import free_port

from firmware_bridge.shared import wire
from groundstation.config import SystemConfig
from groundstation.doctor.link_checks import BridgeCheck, CertificatesCheck, EndpointsCheck, parse_endpoint
from groundstation.doctor.natnet_checks import (
    ClockSyncCheck,
    FramesCheck,
    LatencyCheck,
    NatNetServerCheck,
    RigidBodyCheck,
    TransportCheck,
    UpAxisCheck,
)
from groundstation.doctor.probes import NatNetEvidence, ZenohEvidence
from groundstation.doctor.result import CheckResult, Level, to_json
from groundstation.doctor.system_checks import GovernorCheck, LoadCheck, RealtimeCheck
from groundstation.natnet.axes import MotiveFrame
from groundstation.natnet.messages import ServerInfo
from groundstation.natnet.modeldef import ModelDefinitions, RigidBodyDescription
from groundstation.natnet.samples import MocapSample
from groundstation.rotations import euler_to_quat

REPO = Path(__file__).resolve().parents[2]
CONFIG = SystemConfig()


def evidence(**changes) -> NatNetEvidence:
    """A healthy session's evidence; `changes` break it."""
    ev = NatNetEvidence(CONFIG.natnet, duration_s=1.2, server_info=ServerInfo(), frames=140, accepted=140,
                        model_definitions=ModelDefinitions((RigidBodyDescription("blimp", 1),)), rigid_body_id=1,
                        rigid_body_name="blimp", rate_hz=119.0, rate_window_s=1.0, server_frame_rate=120.0,
                        system_latency_s=0.0055, network_latency_s=0.0002, total_latency_s=0.0057, clock_converged=True,
                        clock_rtt_min_s=0.00015, clock_samples=9,
                        sample=MocapSample(10, 1, 0.0, 0.0, 0.0, (0.0, 0.0, -1.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                           True, 0.0003, True, 0.1),
                        raw_position=(0.0, 1.0, 0.0), raw_orientation=(0.0, 0.0, 0.0, 1.0), raw_tracked=True,
                        geofence=((-3.0, -3.0, -3.0), (3.0, 3.0, -0.1)))
    for k, v in changes.items():
        setattr(ev, k, v)
    return ev


# ------------------------------------------------------------------------------------------ made-up evidence
def test_a_healthy_session_passes_every_natnet_check():
    ev = evidence()
    for check in (NatNetServerCheck(), TransportCheck(), FramesCheck(), RigidBodyCheck(), UpAxisCheck(), LatencyCheck(),
                  ClockSyncCheck()):
        r = check.run(ev)
        assert r.level == Level.OK, r.line()
        assert r.ok and r.name == check.name and r.detail


def test_natnet_failures_each_say_what_and_how_to_fix():
    cases = [
        (NatNetServerCheck(), evidence(server_info=None, refused=True), "nothing listens", "start Motive"),
        (NatNetServerCheck(), evidence(server_info=None), "no answer", "firewall"),
        (NatNetServerCheck(), evidence(bind_error="OSError: [Errno 99]"), "cannot open", "local_address"),
        (TransportCheck(), evidence(server_info=ServerInfo(is_multicast=False)), "streams unicast", "transport: unicast"),
        (TransportCheck(), evidence(server_info=ServerInfo(multicast_group="239.1.2.3")), "group 239.1.2.3",
         "multicast_group: 239.1.2.3"),
        (TransportCheck(), evidence(server_info=ServerInfo(data_port=1600)), "data port 1600", "data_port: 1600"),
        (FramesCheck(), evidence(frames=0, accepted=0), "no frame reached", "Local Interface"),
        (FramesCheck(), evidence(accepted=0, malformed=140), "none decoded", "natnet.version"),
        (RigidBodyCheck(), evidence(model_definitions=ModelDefinitions((RigidBodyDescription("wand", 3),)),
                                    rigid_body_id=None), "not among Motive's: wand (3)", "natnet.rigid_body"),
        (RigidBodyCheck(), evidence(sample=dataclasses.replace(evidence().sample, tracking_valid=False)), "not tracked",
         "occluded"),
        (LatencyCheck(), evidence(total_latency_s=0.08), "80.0 ms", "wired"),
    ]
    for check, ev, seen, fix in cases:
        r = check.run(ev)
        assert r.level == Level.FAIL and not r.ok, r.line()
        assert seen in r.detail and fix in r.fix, r.line()
        assert "-> fix:" in r.line()


def test_warnings_and_skips():
    assert FramesCheck().run(evidence(rate_hz=80.0)).level == Level.WARN  # 80 of Motive's 120 Hz
    assert LatencyCheck().run(evidence(total_latency_s=0.03)).level == Level.WARN
    assert ClockSyncCheck().run(evidence(clock_converged=False)).level == Level.WARN
    assert ClockSyncCheck().run(evidence(clock_rtt_min_s=0.004)).level == Level.WARN
    silent = evidence(server_info=None, frames=0, accepted=0, sample=None, total_latency_s=math.nan, raw_position=None)
    for check in (TransportCheck(), FramesCheck(), RigidBodyCheck(), LatencyCheck(), ClockSyncCheck(), UpAxisCheck()):
        r = check.run(silent)
        assert r.level == Level.SKIP and r.ok and "see natnet." in r.detail, r.line()


def test_up_axis_warns_when_the_height_sits_on_the_other_axis():
    # The same truth (0.5 m north, 1 m up, yawed 30 deg) streamed Z-up, read by a client configured Y-up (and back).
    q = tuple(euler_to_quat(0.0, 0.0, math.radians(30)))
    for stream, configured in (("z", "y"), ("y", "z")):
        f = MotiveFrame(CONFIG.natnet.frame, stream)
        raw_p, raw_q = f.position_to_motive((0.5, 0.2, -1.0)), f.quaternion_to_motive(q)
        settings = dataclasses.replace(CONFIG.natnet, frame=dataclasses.replace(CONFIG.natnet.frame, up_axis=configured))
        r = UpAxisCheck().run(evidence(settings=settings, raw_position=raw_p, raw_orientation=raw_q))
        assert r.level == Level.WARN, r.line()
        assert f"looks {stream}-up" in r.detail and f"up_axis: {stream}" in r.fix
        right = dataclasses.replace(CONFIG.natnet, frame=dataclasses.replace(CONFIG.natnet.frame, up_axis=stream))
        assert UpAxisCheck().run(evidence(settings=right, raw_position=raw_p, raw_orientation=raw_q)).level == Level.OK


def test_bridge_check_levels():
    good = ZenohEvidence(connect=("tcp/127.0.0.1:7447",), bridge_alive=True, status=status(), waited_s=0.2)
    assert BridgeCheck().run(good).level == Level.OK
    r = BridgeCheck().run(ZenohEvidence(connect=("tcp/127.0.0.1:7447",), waited_s=2.0))
    assert r.level == Level.FAIL and "no bridge for blimp 01" in r.detail and "systemctl status" in r.fix
    r = BridgeCheck().run(dataclasses.replace(good, status=status(flags=wire.STATUS_FLAG_IMU_OK)))
    assert r.level == Level.FAIL and "motor port CLOSED" in r.detail and "dialout" in r.fix
    no_imu = dataclasses.replace(good, status=status(flags=wire.STATUS_FLAG_MOTOR_OPEN))
    assert BridgeCheck().run(no_imu).level == Level.FAIL
    assert BridgeCheck(imu_required=False).run(no_imu).level == Level.WARN  # flies on mocap-derived rates
    assert BridgeCheck().run(ZenohEvidence(open_error="ZError: bad endpoint")).level == Level.FAIL


def test_endpoints_check_connects_and_binds_on_loopback():
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        up = f"tcp/127.0.0.1:{server.getsockname()[1]}"
        down = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
        assert EndpointsCheck([up], [f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"]).run().level == Level.OK
        r = EndpointsCheck([up, down]).run()
        assert r.level == Level.FAIL and f"{down}: connection refused" in r.detail and "answers" in r.detail
        r = EndpointsCheck([up], [up]).run()  # our listen port is taken (another ground station)
        assert r.level == Level.FAIL and "already in use" in r.detail
    assert EndpointsCheck([]).run().level == Level.FAIL
    assert parse_endpoint("tcp/[::1]:7447#iface=lo") == ("tcp", "::1", 7447)
    assert parse_endpoint("serial/dev/ttyUSB0") is None


def test_a_quic_endpoint_is_probed_over_udp_not_by_a_tcp_connect():
    """quic/: nothing on the UDP port is refused (ICMP port unreachable), a silent one times out naming the UDP
    fallback, a UDP port that answers something else is not taken for QUIC, and our own listen port is bound as UDP
    (a real Zenoh QUIC listener answers: tests/e2e/test_doctor_quic.py)."""
    closed = f"quic/127.0.0.1:{free_port(socket.SOCK_DGRAM)}"
    r = EndpointsCheck([closed]).run()
    assert r.level == Level.FAIL and "connection refused (nothing on that UDP port)" in r.detail
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        quiet = f"quic/127.0.0.1:{silent.getsockname()[1]}"
        r = EndpointsCheck([quiet]).run()
        assert r.level == Level.FAIL and "no answer in" in r.detail and "drops UDP" in r.fix and "tls/" in r.fix
        r = EndpointsCheck([], [quiet]).run()  # held as UDP: our listen port is taken
        assert "already in use" in r.detail
        with socket.socket() as tcp_only:  # a TCP listener on the same number does not make the UDP port taken
            tcp_only.bind(("127.0.0.1", 0))
            assert "free" in EndpointsCheck([], [f"quic/127.0.0.1:{tcp_only.getsockname()[1]}"]).run().detail
    echo = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    echo.bind(("127.0.0.1", 0))
    thread = threading.Thread(target=lambda: echo.sendto(b"hello", echo.recvfrom(2048)[1]), daemon=True)
    thread.start()
    try:
        r = EndpointsCheck([f"quic/127.0.0.1:{echo.getsockname()[1]}"]).run()
        assert r.level == Level.FAIL and "not a QUIC version negotiation" in r.detail
    finally:
        thread.join(2.0)
        echo.close()


def test_certificates_check_the_lab_files_on_a_secured_link_and_skip_on_an_insecure_one(tmp_path):
    import yaml

    from firmware_bridge.shared.settings import LinkSettings
    from firmware_bridge.shared.typed_config import build
    from groundstation.security.pki import LabPki

    insecure = dataclasses.replace(CONFIG.link, security="insecure")
    r = CertificatesCheck(insecure).run()
    assert r.level == Level.SKIP and "insecure" in r.detail and r.ok
    pki = LabPki(tmp_path / "pki")
    pki.init(["01"])
    link = build(LinkSettings, yaml.safe_load(pki.overlay.read_text())["link"])
    r = CertificatesCheck(link, blimps=["01"]).run()
    assert r.level == Level.OK and "groundstation certificate valid" in r.detail and "01" in r.detail, r.line()
    r = CertificatesCheck(link, blimps=["07"]).run()  # no secret for a blimp the lab never made
    assert r.level == Level.FAIL and "command secret" in r.detail and "groundstation pki" in r.fix
    key = pki.path("groundstation", ".key")
    key.chmod(0o644)
    r = CertificatesCheck(link).run()  # the station and the bridge refuse to start with it (docs/security.md)
    assert r.level == Level.FAIL and str(key) in r.detail and "chmod 600" in r.detail, r.line()
    assert "link.tls.allow_readable_keys" in r.detail
    allowed = dataclasses.replace(link, tls=dataclasses.replace(link.tls, allow_readable_keys=True))
    r = CertificatesCheck(allowed).run()  # allowed explicitly: it starts, the doctor still names the file
    assert r.level == Level.WARN and str(key) in r.detail and "chmod 600" in r.fix, r.line()
    key.chmod(0o600)
    missing = dataclasses.replace(link, tls=dataclasses.replace(link.tls, certificate=str(tmp_path / "none-{role}.pem")))
    r = CertificatesCheck(missing).run()
    assert r.level == Level.FAIL and "none-groundstation.pem" in r.detail


def test_host_checks(tmp_path):
    status_file = tmp_path / "status"
    status_file.write_text("Name:\tx\nCapEff:\t0000000000000000\n")
    r = RealtimeCheck(None, status_path=status_file).run()
    assert r.level in (Level.OK, Level.WARN) and "SCHED_FIFO" in r.detail
    if os.geteuid() != 0:
        import resource

        if resource.getrlimit(resource.RLIMIT_RTPRIO)[0] < 50:
            assert RealtimeCheck(50, status_path=status_file).run().level == Level.FAIL
    status_file.write_text(f"CapEff:\t{1 << 23:016x}\n")  # CAP_SYS_NICE
    assert RealtimeCheck(50, status_path=status_file).run().level == Level.OK
    assert LoadCheck().run().level in (Level.OK, Level.WARN)
    for cpu, gov in (("cpu0", "performance"), ("cpu1", "powersave")):
        (tmp_path / cpu / "cpufreq").mkdir(parents=True)
        (tmp_path / cpu / "cpufreq" / "scaling_governor").write_text(gov + "\n")
    r = GovernorCheck(tmp_path).run()
    assert r.level == Level.WARN and "powersave on 1 cpus" in r.detail and "cpupower" in r.fix
    assert GovernorCheck(tmp_path / "none").run().level == Level.OK


def test_json_form():
    out = json.loads(to_json([CheckResult("a", Level.OK, "fine"), CheckResult("b", Level.FAIL, "broken", "mend it")]))
    assert out["ok"] is False
    assert out["checks"][1] == {"name": "b", "ok": False, "level": "fail", "detail": "broken", "fix": "mend it"}


def test_wakeup_check_lists_idle_states_and_warns_on_deep_ones_it_cannot_hold_off(tmp_path):
    from groundstation.doctor.system_checks import WakeupCheck

    for i, (name, latency) in enumerate((("POLL", 0), ("C6", 400))):
        state = tmp_path / "cpu0" / "cpuidle" / f"state{i}"
        state.mkdir(parents=True)
        (state / "name").write_text(name + "\n")
        (state / "latency").write_text(f"{latency}\n")
    (tmp_path / "cpuidle").mkdir()
    (tmp_path / "cpuidle" / "current_driver").write_text("intel_idle\n")
    missing = tmp_path / "no_dma_latency"
    r = WakeupCheck(tmp_path, missing).run()
    assert r.level == Level.WARN and "C6 400 us" in r.detail and "intel_idle" in r.detail and str(missing) in r.fix
    writable = tmp_path / "dma"
    writable.write_bytes(b"")
    assert WakeupCheck(tmp_path, writable).run().level == Level.OK  # the station can hold the deep state off
    assert WakeupCheck(tmp_path, missing, deep_us=500).run().level == Level.OK  # shallow enough


def test_scheduling_check_reports_cpus_switch_interval_and_threads():
    import sys
    import threading

    from groundstation.doctor.system_checks import SchedulingCheck

    stop = threading.Event()
    worker = threading.Thread(target=stop.wait, name="a-worker", daemon=True)
    worker.start()
    try:
        r = SchedulingCheck(environ={}).run()
    finally:
        stop.set()
        worker.join()
    assert r.level == Level.OK and "a-worker" in r.detail
    assert f"{sys.getswitchinterval() * 1e3:g} ms" in r.detail
    assert "the station's on 1 thread" in r.detail


def test_scheduling_check_reports_blas_and_warns_of_a_user_set_worker():
    from groundstation.doctor.system_checks import SchedulingCheck

    quiet = SchedulingCheck(environ={}).run()
    assert quiet.level == Level.OK and "BLAS " in quiet.detail and "none loaded" not in quiet.detail
    assert "threads here" in quiet.detail and "the station's on 1 thread" in quiet.detail
    worker = SchedulingCheck(environ={"OPENBLAS_NUM_THREADS": "2"}).run()
    assert worker.level == Level.WARN and "the station's on 2 threads" in worker.detail
    assert "OPENBLAS_NUM_THREADS=2" in worker.fix
    assert SchedulingCheck(environ={"OPENBLAS_NUM_THREADS": "many"}).run().level == Level.OK  # unreadable: 1, as the station


def test_link_probe_judges_the_downlink_by_the_link_health_thresholds():
    from groundstation.doctor.link_checks import LinkProbeCheck

    check = LinkProbeCheck(imu_rate_hz=100.0, status_rate_hz=5.0, min_ratio=0.9, max_gap_ms=150.0)
    steady = [i * 0.01 for i in range(101)]
    good = check.run(ZenohEvidence(imu_arrivals=steady, status_arrivals=[0.0, 0.2, 0.4, 0.6, 0.8, 1.0]))
    assert good.level == Level.OK and "IMU 100 Hz of 100" in good.detail and "status 5.0 Hz" in good.detail
    holed = steady[:40] + steady[63:]  # 0.39 -> 0.63 s: a 240 ms silence
    gap = check.run(ZenohEvidence(imu_arrivals=holed))
    assert gap.level == Level.WARN and "longest silence 240 ms" in gap.detail
    slow = check.run(ZenohEvidence(imu_arrivals=steady[::2]))  # 50 Hz
    assert slow.level == Level.WARN and "IMU 50 Hz" in slow.detail
    assert check.run(ZenohEvidence(imu_arrivals=steady[:5])).level == Level.SKIP
