"""A put on a congested link waits `link.drop_wait_us` before it drops, once per link (real Zenoh sessions, 127.0.0.1).

A 16-blimp flight's log showed ticks whose 16 command puts took ~1.1 ms each (16 ms of one 10 ms tick), the commands
of that tick never reaching their bridges (the 16 links' transmit queues were full together), and Zenoh's drop
congestion control waits 1 ms (`wait_before_drop`, its default) for room before it drops, in the thread that puts.
It does so once per link (measured here: a link's first put on a full queue waits, the ones after it drop at once
until it drains). Here 16 bridge-like sessions in one stopped process take a flood of commands from one
station-like session: with Zenoh's 1 ms most links' onsets cost a millisecond; with ours (docs/link.md) none does.
Every receiver subscribes to every blimp's commands, so each put goes to all 16 links and they fill together (a
station's bridges each take only their own; the onset is the same on each link).

The onsets are counted where they happen, around the put that fills the links, not over the whole flood: the
flood's puts took 0.9-3.2 ms now and then long before any link was full (measured 2026-12-24: 1-6 a flood at
indices 129-18,541, with 0.1-0.4 ms of the thread's CPU, the links filling at ~23,500), in both runs alike, and
counted over the whole flood they failed 5 of 10 runs of this test on a slow phase of the developers' guest. They
are the fan-out's, not a congested link's: a put to 16 links wakes up to 16 transmit tasks, and in a station-like
pattern (16 puts every 8.33 ms, SCHED_FIFO, 20 s) 17 % of the puts took over 0.3 ms and 5 over 0.9 ms with every
receiver on every key, against 1 of 38,400 over 0.3 ms with each receiver on its own key, as a fleet's bridges are.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest
from free_ports import free_tcp_port

from firmware_bridge.shared.settings import LinkSettings

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]

LINKS = 16
RECEIVERS = """
import sys, time, zenoh
from firmware_bridge.shared.session import session_config
sessions = [zenoh.open(session_config(listen=[ep])) for ep in sys.argv[1:]]
subscribers = [s.declare_subscriber("blimp/*/cmd", lambda sample: None) for s in sessions]
print("up", flush=True)
time.sleep(120)
"""
# The station's side, in a process of its own with the station's scheduling (SCHED_FIFO where the kernel allows it,
# taken before the session starts its threads, as Station does): the flood's puts are then timed without the
# machine's other load in them (measured with a busy loop on each core: 80-250 slow puts either way at normal
# priority). It waits for "go" (the receivers stopped), floods for a second and at least FLOOD_PUTS puts, and
# prints the index of every slow put.
SENDER = """
import json, sys, time, zenoh
from firmware_bridge.shared.scheduling import apply_scheduling
from firmware_bridge.shared.session import session_config
from firmware_bridge.shared.settings import LinkSettings
from firmware_bridge.shared.typed_config import build
link = build(LinkSettings, json.loads(sys.argv[1]))
endpoints = sys.argv[3:]
realtime = apply_scheduling("auto", 50, who="sender").realtime
session = zenoh.open(session_config(connect=endpoints, link=link))
try:
    deadline = time.monotonic() + 10
    while len(list(session.info.peers_zid())) < len(endpoints) and time.monotonic() < deadline:
        time.sleep(0.05)
    pubs = [session.declare_publisher(f"blimp/{i:02d}/cmd", priority=zenoh.Priority.REAL_TIME, express=True,
                                      congestion_control=zenoh.CongestionControl.DROP) for i in range(len(endpoints))]
    print(len(list(session.info.peers_zid())), flush=True)
    sys.stdin.readline()
    payload, slow, puts = bytes(120), [], 0  # a command's size
    need, start = int(sys.argv[2]), time.monotonic()
    while (puts < need or time.monotonic() < start + 1.0) and time.monotonic() < start + 20.0:
        for pub in pubs:
            t0 = time.perf_counter_ns()
            pub.put(payload)
            if time.perf_counter_ns() - t0 >= 900_000:
                slow.append(puts)
            puts += 1
    print(json.dumps([slow, puts, realtime]), flush=True)
finally:
    session.close()
"""

# The links were full after 23,493-24,080 puts (measured: the control's onsets), ~3.5 MB of commands in each link's
# socket buffers. A second's flood was 68-185 thousand puts in quiet runs, but once 20,848: no link filled and the
# control failed. So the flood is sized in puts, about three fills, not only in time.
FLOOD_PUTS = 72_000
# The links fill within ~600 puts of each other (the control's onsets, measured at indices 23,499-24,100), so the
# onsets are the slow puts within 1,600 puts of the control's median slow put.
ONSET_SPAN = 1600


def slow_puts(drop_wait_us: int) -> tuple[list[int], int, bool]:
    """(the indices of the flood's puts that took >= 0.9 ms, puts, whether the sender ran SCHED_FIFO) to LINKS
    sessions of a process stopped before it."""
    endpoints = [f"tcp/127.0.0.1:{free_tcp_port()}" for _ in range(LINKS)]
    receivers = subprocess.Popen([sys.executable, "-c", RECEIVERS, *endpoints], stdout=subprocess.PIPE, text=True)
    sender = None
    try:
        assert receivers.stdout is not None and receivers.stdout.readline().strip() == "up"
        sender = subprocess.Popen([sys.executable, "-c", SENDER, json.dumps({"drop_wait_us": drop_wait_us}),
                                   str(FLOOD_PUTS), *endpoints], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert sender.stdin is not None and sender.stdout is not None
        assert sender.stdout.readline().strip() == str(LINKS), "the sender did not reach every receiver"
        receivers.send_signal(signal.SIGSTOP)  # nobody reads: every link's queue fills during the flood
        sender.stdin.write("go\n")
        sender.stdin.flush()
        slow, puts, realtime = json.loads(sender.stdout.readline())
        receivers.send_signal(signal.SIGCONT)
        assert puts >= FLOOD_PUTS, f"the flood offered only {puts} commands in 20 s"
        assert sender.wait(timeout=30) == 0
        return slow, puts, realtime
    finally:
        for proc in (sender, receivers):
            if proc is not None:
                proc.kill()
                proc.wait()


def onsets(slow: list[int], middle: int) -> int:
    """How many of the slow puts' indices are within ONSET_SPAN of the control's median slow put."""
    return sum(abs(i - middle) <= ONSET_SPAN for i in slow)


@pytest.mark.timeout(120, method="thread")
def test_a_congested_link_costs_the_putting_thread_far_less_than_zenohs_millisecond():
    ours = LinkSettings().drop_wait_us
    # The control: the links congested, and most onsets waited Zenoh's whole millisecond (an onset ends early when
    # the link frees a batch meanwhile): measured 10-15 of the 16 in quiet runs. With a busy loop on each core one
    # control of five had 0 (its slow puts: 829, 860, 15756-15758, 27983): a flood that shows no onsets cannot
    # tell a wait of 100 us from one of 1 ms, so it is run again, up to three floods.
    controls = []
    for _ in range(3):
        control_slow, _, _ = slow_puts(1000)  # Zenoh's own default
        middle = sorted(control_slow)[len(control_slow) // 2] if control_slow else -1
        controls.append(control_slow)
        if onsets(control_slow, middle) >= LINKS // 2:
            break
    else:
        pytest.fail(f"no control flood showed the links' onsets waiting 1 ms: {controls}")
    ours_slow, puts, realtime = slow_puts(ours)
    slow = onsets(ours_slow, middle)
    if realtime:  # as the station runs: measured 0 in 15 runs, 5 of them with a busy loop on each core
        assert slow <= 2, (ours_slow, middle, puts)
    else:  # where the kernel refuses SCHED_FIFO a 100 us wait is woken late now and then: measured 4 (quiet)
        assert slow < onsets(control_slow, middle) // 2, (ours_slow, middle, puts, control_slow)
    assert ours < 900
