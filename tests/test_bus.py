"""The node layer in one process over real Zenoh sessions (a router and two peers): typed outputs,
latest-value and queued inputs, rejection counting, health queries, simulated-time timers."""

from __future__ import annotations

import threading

import pytest

from blimp_core.base import messages as m
from blimp_core.base import topics
from blimp_core.bus.node import Node
from conftest import wait_for

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def network(iso):
    dep = iso.deployment("deploy/demo.toml", "recording.enabled=false")
    router = iso.router("deploy/demo.toml")
    yield iso, dep
    router.close()


def run_in_thread(node: Node) -> threading.Thread:
    t = threading.Thread(target=node.run, daemon=True)
    t.start()
    return t


def pose(seq: int, z: float = 1.0) -> m.Pose:
    return m.Pose(seq=seq, stamp=0.01 * seq, x=0.0, y=0.0, z=z, qx=0.0, qy=0.0, qz=0.0, qw=1.0, valid=True)


def test_latest_queue_handler_and_rejections(network):
    iso, dep = network
    sender, receiver = Node("sender", dep), Node("receiver", dep)
    handled: list[m.Pose] = []
    latest = receiver.subscribe(topics.POSE, handled.append, queue_len=3)
    threads = [run_in_thread(receiver)]
    out = sender.publisher(topics.POSE)
    try:
        wait_for(lambda: out.matching, 10, "the receiver's subscription")
        for k in range(5):
            out.put(pose(k, z=1.0 + k))
        sender.session.put("blimp/v1/pose", b"\x00garbage")
        wait_for(lambda: len(handled) == 5 and receiver.rejected.get("blimp/v1/pose") == 1, 10, "5 poses, 1 reject")
        assert latest.latest == pose(4, z=5.0)
        assert latest.age(receiver.clock.now()) < 5.0
        assert [p.seq for p in latest.drain()] == [2, 3, 4]  # bounded queue keeps the newest
        assert latest.drain() == []
        replies = [r.ok for r in sender.session.get("blimp/v1/health/receiver", timeout=2.0) if r.ok]
        health = m.Health.decode(replies[0].payload.to_bytes())
        assert health.node == "receiver" and health.received["blimp/v1/pose"] == 5
        assert health.rejected["blimp/v1/pose"] == 1
        with pytest.raises(TypeError, match="publishes Pose, not Clock"):
            out.put(m.Clock(seq=0, stamp=0.0, step=0, dt=0.01))
    finally:
        receiver.finish()
        for t in threads:
            t.join(5)
        receiver.close()
        sender.close()


def test_timers_run_on_simulated_time(network):
    iso, dep = network
    dep_sim = iso.deployment("deploy/demo.toml", "recording.enabled=false", "time.mode=sim")
    node = Node("ticker", dep_sim)
    owner = Node("owner", dep)
    ticks: list[float] = []
    node.every(0.5, lambda: ticks.append(node.clock.now()))
    thread = run_in_thread(node)
    clock = owner.publisher(topics.CLOCK, reliable=True)
    try:
        wait_for(lambda: clock.matching, 10, "the ticker's clock subscription")
        for k in range(1, 41):  # 4 s of simulated time in 0.1 s steps, as fast as we can send
            clock.put(m.Clock(seq=k, stamp=0.1 * k, step=k, dt=0.1))
        wait_for(lambda: node.clock.now() == pytest.approx(4.0), 10, "simulated time to reach 4 s")
        wait_for(lambda: len(ticks) >= 7, 10, "timer ticks")
        assert ticks == pytest.approx([0.6, 1.1, 1.6, 2.1, 2.6, 3.1, 3.6][:len(ticks)], abs=0.051)
    finally:
        node.finish()
        thread.join(5)
        node.close()
        owner.close()


def test_a_timer_not_counted_misses_ticks_but_not_the_nodes_deadlines(network):
    iso, dep = network
    node = Node("ticker", iso.deployment("deploy/demo.toml", "recording.enabled=false", "time.mode=sim"))
    owner = Node("owner", dep)
    node.every(0.1, lambda: None)  # a control step
    node.every(0.1, lambda: None, counted=False)  # a housekeeping tick (the radio bridge's failsafe step)
    (_, _, counted, _, _), (_, _, uncounted, _, _) = node._timers
    thread = run_in_thread(node)
    clock = owner.publisher(topics.CLOCK, reliable=True)
    try:
        wait_for(lambda: clock.matching, 10, "the ticker's clock subscription")
        clock.put(m.Clock(seq=1, stamp=0.1, step=1, dt=0.1))
        clock.put(m.Clock(seq=2, stamp=1.0, step=2, dt=0.9))  # 0.9 s in one step: both timers miss ticks
        wait_for(lambda: all(h[0] is not None and h[0].misses > 0 for h in (counted, uncounted)), 10,
                 "both timers behind")
        assert node.deadline_misses == counted[0].misses == uncounted[0].misses
    finally:
        node.finish()
        thread.join(5)
        node.close()
        owner.close()


def test_a_clock_follower_takes_no_sample_before_its_first_clock_sample(network):
    """A node on simulated time started mid-run reads its clock as 0 until a tick comes: what arrives
    before is counted and dropped (the radio bridge would have aged a command by it); the owner of
    the clock is not held back."""
    iso, _ = network
    sim = iso.deployment("deploy/demo.toml", "recording.enabled=false", "time.mode=sim")
    follower, owner = Node("follower", sim), Node("owner", sim)
    clock = owner.publisher(topics.CLOCK, reliable=True)
    followed, owned = [], []
    follower.subscribe(topics.POSE, lambda p: followed.append((p.seq, follower.clock.now())))
    owner.subscribe(topics.DEMO_ECHO, owned.append)
    threads = [run_in_thread(follower), run_in_thread(owner)]
    sender = Node("sender", sim)
    try:
        out, echo = sender.publisher(topics.POSE), sender.publisher(topics.DEMO_ECHO)
        wait_for(lambda: out.matching and echo.matching and clock.matching, 10, "the subscriptions")
        out.put(pose(1))
        echo.put(pose(1))
        wait_for(lambda: follower.events["inputs_before_clock"] == 1 and owned, 10, "the samples before a tick")
        clock.put(m.Clock(seq=1, stamp=48.0, step=1, dt=0.01))
        wait_for(lambda: follower.clock.now() == 48.0, 10, "the first tick")
        out.put(pose(2))
        wait_for(lambda: followed, 10, "the sample after it")
        assert followed == [(2, 48.0)] and follower.received["blimp/v1/pose"] == 2
        assert [p.seq for p in owned] == [1] and owner.events["inputs_before_clock"] == 0
    finally:
        for node in (follower, owner):
            node.finish()
        for t in threads:
            t.join(5)
        for node in (follower, owner, sender):
            node.close()


def test_a_data_driven_node_takes_its_time_from_the_stamps_it_handles(network):
    """A node that does not follow blimp/clock gets no clock sample, hands its inputs
    on at once (nothing of it ages by a clock), reads the newest stamp it handled as its time, and may
    have no timer on simulated time."""
    iso, _ = network
    sim = iso.deployment("deploy/demo.toml", "recording.enabled=false", "time.mode=sim")
    driven, owner = Node("driven", sim, follows_clock=False), Node("owner", sim)
    with pytest.raises(ValueError, match="a timer on simulated time needs blimp/clock"):
        driven.every(0.1, lambda: None)
    clock = owner.publisher(topics.CLOCK, reliable=True)
    seen = []
    driven.subscribe(topics.POSE, lambda p: seen.append((p.seq, driven.clock.now())))
    threads = [run_in_thread(driven), run_in_thread(owner)]
    try:
        out = owner.publisher(topics.POSE)
        wait_for(lambda: out.matching, 10, "the pose subscription")
        clock.put(m.Clock(seq=1, stamp=48.0, step=1, dt=0.01))
        out.put(pose(3))
        out.put(pose(2))  # reordered: the time does not go back
        wait_for(lambda: len(seen) == 2, 10, "both poses")
        assert seen == [(3, 0.03), (2, 0.03)] and driven.events["inputs_before_clock"] == 0
        assert "blimp/clock" not in driven.received
    finally:
        for node in (driven, owner):
            node.finish()
        for t in threads:
            t.join(5)
        for node in (driven, owner):
            node.close()


def test_recorder_keeps_scalars_to_its_rate(tmp_path):
    from rerun.chunk import RrdReader

    from blimp_core.bus.recording import Recorder

    rec = Recorder("node", "v1", tmp_path, "rec-id", scalar_rate=100.0)
    for k in range(1000):  # 1 s of a 1 kHz loop
        rec.scalars(0.001 * k, **{"altitude/z": float(k)})
        rec.scalars(0.001 * k, **{"altitude/u": 1.0}) if k % 2 else None
    rec.close()
    rows = {}
    for chunk in RrdReader(str(rec.path)).stream().to_chunks():
        rows[str(chunk.entity_path)] = rows.get(str(chunk.entity_path), 0) + chunk.num_rows
    assert rows["/v1/altitude/z"] == 100 and rows["/v1/altitude/u"] == 100  # each series on its own


def test_tracing_writes_every_output_with_its_frame(network, tmp_path, monkeypatch):
    import json

    iso, dep = network
    monkeypatch.setenv("BLIMP_TRACE", "1")
    monkeypatch.setenv("BLIMP_RUN_DIR", str(tmp_path))
    node = Node("tracer", dep, record=False)
    poses = node.publisher(topics.POSE)
    for k in range(5):
        poses.put(pose(k))
        node.trace("handoff", k)
    node.close()
    (trace,) = (tmp_path / "trace").glob("tracer.*.json")
    events = json.loads(trace.read_text())["events"]
    assert [(e, k) for _, e, k in events] == [(e, k) for k in range(5) for e in ("pose", "handoff")]
    assert all(a[0] <= b[0] for a, b in zip(events, events[1:]))  # one monotonic clock


def test_a_killed_process_loses_none_of_its_logged_samples(tmp_path):
    """[recording] samples: what a process logged before a SIGKILL is all in the file (the supervision
    flight kills every node; replay and report read what they left)."""
    import signal
    import subprocess
    import sys

    from blimp_core.bus.rundir import read_sample_log

    path = tmp_path / "v1.pose.msgpack"
    script = ("import sys, time\nfrom blimp_core.base import messages as m\nfrom blimp_core.bus.rundir import SampleLog\n"
              f"log = SampleLog(__import__('pathlib').Path({str(path)!r}))\n"
              "for k in range(20):\n"
              "    log.write(m.Pose(seq=k, stamp=0.01 * k, x=0.0, y=0.0, z=1.0, qx=0.0, qy=0.0, qz=0.0, qw=1.0,"
              " valid=True).encode())\n"
              "print('written', flush=True)\ntime.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "written"
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        proc.kill()
    assert [m.Pose.decode(p).seq for p in read_sample_log(path)] == list(range(20))


def test_an_answered_input_is_answered_again_the_same_and_logged_once(network, tmp_path, monkeypatch):
    iso, dep = network
    monkeypatch.setenv("BLIMP_RUN_DIR", str(tmp_path))
    from blimp_core.bus.rundir import read_sample_log, sample_log_path

    node = Node("stage", dep, record=False)
    got = []
    listener = node.session.declare_subscriber("blimp/v1/pose", lambda s: got.append(s.payload.to_bytes()))
    out = node.publisher(topics.POSE)
    wait_for(lambda: out.matching, 10, "the listener")
    assert not out.repeat(7)  # nothing answered yet
    out.put(pose(1), answers=7)
    assert out.repeat(7) and not out.repeat(6) and out.repeats == 1
    wait_for(lambda: len(got) == 2, 10, "the answer and its repeat")
    assert got[0] == got[1] == pose(1).encode()
    node.close()
    del listener
    assert len(read_sample_log(sample_log_path(tmp_path, "v1", "pose"))) == 1
