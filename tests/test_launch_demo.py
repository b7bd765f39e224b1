"""Multi-process: the launcher runs deploy/demo.toml over real Zenoh; samples round-trip intact; a
SIGKILLed process is restarted and the gap is visible; malformed samples on every subscribed key
are counted as rejected and never passed on; nothing is left running after the stop."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading

import msgpack
import pytest
import zenoh

from blimp_core.base import messages as m
from blimp_core.bus import recording
from conftest import ROOT, blimp, wait_for

pytestmark = pytest.mark.timeout(180)


class Probe:
    """A real Zenoh peer on the test's network: records poses, echoes and liveliness events."""

    def __init__(self, session: zenoh.Session):
        self.session = session
        self.lock = threading.Lock()
        self.poses: dict[int, m.Pose] = {}
        self.echoes: list[m.Pose] = []
        self.bad_echoes = 0
        self.alive_events: list[tuple[str, str]] = []
        self.subs = [
            session.declare_subscriber("blimp/v1/pose", self._on_pose),
            session.declare_subscriber("blimp/v1/demo/echo", self._on_echo),
            session.liveliness().declare_subscriber("blimp/v1/alive/*", self._on_alive, history=True),
        ]

    def _on_pose(self, s):
        try:
            pose = m.Pose.decode(s.payload.to_bytes())
        except m.DecodeError:
            return
        with self.lock:
            self.poses[pose.seq] = pose

    def _on_echo(self, s):
        try:
            echo = m.Pose.decode(s.payload.to_bytes())
        except m.DecodeError:
            with self.lock:
                self.bad_echoes += 1
            return
        with self.lock:
            self.echoes.append(echo)

    def _on_alive(self, s):
        with self.lock:
            self.alive_events.append((str(s.kind), str(s.key_expr).rsplit("/", 1)[-1]))

    def health(self, node: str) -> m.Health:
        replies = list(self.session.get(f"blimp/v1/health/{node}", timeout=2.0))
        oks = [r.ok for r in replies if r.ok is not None]
        assert oks, f"no health reply from {node}"
        return m.Health.decode(oks[0].payload.to_bytes())

    def n_echoes(self) -> int:
        with self.lock:
            return len(self.echoes)

    def events(self, node: str) -> list[str]:
        with self.lock:
            return [kind for kind, name in self.alive_events if name == node]


def start_launcher(iso, *extra: str) -> subprocess.Popen:
    out = open(iso.tmp / "launcher.out", "w")
    return subprocess.Popen([sys.executable, "-m", "apps.cli.main", "launch", "deploy/demo.toml",
                             "--out", str(iso.tmp / "run"), *iso.sets(*extra)],
                            cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)


def launcher_output(iso) -> str:
    return (iso.tmp / "launcher.out").read_text()


def status_rows(iso) -> dict[str, dict]:
    result = blimp("status", "--config", "deploy/demo.toml", *iso.sets(), timeout=30)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()[1:]  # after the line of the run's namespace
    header = lines[0].split()
    rows = [dict(zip(header, line.split())) for line in lines[1:]]
    return {r["node"]: r for r in rows}


GARBAGE = [
    b"",
    b"\xc1\xff\x00",  # not msgpack
    msgpack.packb([1, 2, 3]),
    msgpack.packb({"v": 99, "seq": 1}),
    msgpack.packb({**m.Pose(seq=1, stamp=1.0, x=0, y=0, z=0, qx=0, qy=0, qz=0, qw=1, valid=True).to_map(),
                   "x": float("nan")}),
    msgpack.packb({**m.Pose(seq=1, stamp=1.0, x=0, y=0, z=0, qx=0, qy=0, qz=0, qw=1, valid=True).to_map(),
                   "qw": 3.0}),
    os.urandom(64),
]


def test_demo_round_trip_restart_rejects_and_clean_stop(iso_recorded):
    iso = iso_recorded
    launcher = start_launcher(iso, "demo_source.duration=0", "launcher.backoff_initial=4.0")
    session = iso.session()
    probe = Probe(session)
    try:
        wait_for(lambda: probe.n_echoes() >= 50, 60, "50 echoed poses")
        with probe.lock:
            echoes = list(probe.echoes)
            poses = dict(probe.poses)
        matched = [e for e in echoes if e.seq in poses]
        assert len(matched) >= 45
        for echo in matched:  # every field, the stamp included, comes back as it was sent
            assert echo == poses[echo.seq]

        pids = {name: probe.health(name).pid for name in ("echo", "source")}
        os.kill(pids["echo"], signal.SIGKILL)
        wait_for(lambda: "SampleKind.DELETE" in probe.events("echo"), 10, "echo's liveliness token to go")
        # while echo waits out its backoff (4 s): blimp status says it down and the source alive. Asked
        # until it does: the launcher's session, through which it asks, has its own view of the tokens, and
        # once, with the suite on two workers, one answer lacked the source's token while echo was down
        gaps: list[dict] = []
        wait_for(lambda: gaps.append(status_rows(iso)) or gaps[-1]["source"]["alive"] == "yes"
                 or gaps[-1]["echo"]["state"] != "backoff", 10, "blimp status to show the source alive", poll=0.2)
        gap = gaps[-1]
        assert gap["echo"]["alive"] == "no" and gap["echo"]["state"] == "backoff", gaps
        assert gap["source"]["alive"] == "yes", gaps
        wait_for(lambda: probe.events("echo").count("SampleKind.PUT") >= 2, 30, "echo to come back")
        # the probe's session saw the new token; the launcher's session (through which blimp status asks)
        # learns of it through the router a moment later or sooner: each session's view is its own
        rows: list[dict] = []
        wait_for(lambda: rows.append(status_rows(iso)) or rows[-1]["echo"]["alive"] == "yes", 30,
                 "blimp status to show echo alive again", poll=0.2)
        back = rows[-1]
        assert back["echo"]["alive"] == "yes" and back["echo"]["state"] == "running"
        assert back["echo"]["restarts"] == "1" and int(back["echo"]["pid"]) != pids["echo"]
        assert "echo died (signal 9); restart 1/5" in launcher_output(iso)
        n = probe.n_echoes()
        wait_for(lambda: probe.n_echoes() >= n + 20, 30, "round trips after the restart")

        # malformed samples on every key a node subscribes to: counted, dropped, nodes keep running
        before = {name: probe.health(name) for name in ("echo", "source")}
        for payload in GARBAGE:
            session.put("blimp/v1/pose", payload)
            session.put("blimp/v1/demo/echo", payload)
        key_of = {"echo": "blimp/v1/pose", "source": "blimp/v1/demo/echo"}

        def rejected(name):
            return probe.health(name).rejected.get(key_of[name], 0) - before[name].rejected.get(key_of[name], 0)

        wait_for(lambda: rejected("echo") == len(GARBAGE) and rejected("source") == len(GARBAGE), 10,
                 "every malformed sample to be counted")
        # the echo forwarded none of them: the only bad samples on demo/echo are the ones we put there
        assert probe.bad_echoes == len(GARBAGE)
        n = probe.n_echoes()
        wait_for(lambda: probe.n_echoes() >= n + 20, 30, "round trips after the garbage")
        all_pids = [int(r["pid"]) for r in status_rows(iso).values()] + [pids["echo"]]
    finally:
        session.close()
        launcher.send_signal(signal.SIGTERM)
        code = launcher.wait(timeout=60)
    assert code == 0, launcher_output(iso)
    for pid in all_pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    run = iso.tmp / "run"
    assert {"/v1/demo/z", "/v1/demo/echo_z", "/v1/demo/round_trip_ms"} <= recording.entity_paths(run / "recording.rrd")
    assert "rejected sample #1 on blimp/v1/pose: Pose.payload" in (run / "logs" / "echo.log").read_text()


def test_demo_in_simulated_time_ends_by_itself(iso):
    """time.mode=sim: the source owns time and publishes blimp/clock; the echo's clock follows it;
    a malformed clock sample is rejected; the main process finishing stops the deployment (exit 0)."""
    launcher = start_launcher(iso, "time.mode=sim", "demo_source.duration=20", "demo_source.sim_speed=4")
    session = iso.session()
    probe = Probe(session)
    try:
        wait_for(lambda: probe.n_echoes() >= 20, 60, "20 echoed poses")
        session.put("blimp/clock", b"\x93\x01\x02")
        wait_for(lambda: probe.health("echo").rejected.get("blimp/clock", 0) == 1, 10, "the bad clock sample")
        health = probe.health("echo")
        with probe.lock:
            latest = max(p.stamp for p in probe.poses.values())
        assert 0 < health.clock <= latest + 1.0  # the echo's clock is simulated time, not the wall
        assert health.received.get("blimp/clock", 0) > 0
        with probe.lock:
            echoes = list(probe.echoes)
        # stamps are the simulated steps k * 0.02 s (seq k-1), whatever the wall clock did
        assert all(e.stamp == pytest.approx((e.seq + 1) * 0.02, abs=1e-9) for e in echoes)
    finally:
        session.close()
    code = launcher.wait(timeout=60)
    assert code == 0, launcher_output(iso)
    assert "source finished: stopping the deployment" in launcher_output(iso)
    assert "1000 poses sent, 1000 came back intact, 0 mismatched, 0 lost" in launcher_output(iso)


def test_required_process_failing_for_good_stops_with_an_error(iso):
    launcher = start_launcher(iso, 'processes.echo.args=["--no-such-flag"]', "launcher.max_restarts=2",
                              "launcher.backoff_initial=0.1")
    code = launcher.wait(timeout=60)
    out = launcher_output(iso)
    assert code == 1, out
    assert "echo died (code 2); restart 2/2" in out
    assert "echo is required: stopping the deployment" in out


def test_status_without_a_stack_says_what_to_do(iso):
    result = blimp("status", "--config", "deploy/demo.toml", *iso.sets(), timeout=30)
    assert result.returncode == 1
    assert "is a deployment running? start one with: blimp launch" in result.stderr
