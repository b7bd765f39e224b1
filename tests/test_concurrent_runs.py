"""Runs at once on one machine, as a user starts them: each flies its own flight, never another's.

Two runs whose nodes meet on one router and namespace would fly one "v1" with two simulators' poses. So
the port lock holds until the router's own process listens (a session in peer mode opens without any
router, so an open session proves nothing), each run has its own Zenoh namespace, and a sample of another
run (its attachment names the run) is counted, dropped and fails the run."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time

from blimp_core.bus import rundir
from conftest import ROOT, blimp, free_port, wait_for
from golden import GOLDEN, assert_same_flight

MISSION = GOLDEN / "short.toml"  # the flight recorded in tests/golden/short-flight.json
# s after the first: five at once, then one 0.1, 0.3 and 1.0 s later, inside the others' start-up
STARTS = (0.0, 0.0, 0.0, 0.0, 0.0, 0.1, 0.3, 1.0)


def _config(tmp_path, port: int):
    """deploy/sim.toml with its router on `port` (a user's stack on 7447 is not this test's), recording
    no Rerun file (tests/conftest.py's Isolation says why; the flights are held by their sample logs)."""
    config = tmp_path / "sim.toml"
    config.write_text((ROOT / "deploy" / "sim.toml").read_text().replace(
        'connect = ["tcp/127.0.0.1:7447"]', f'connect = ["tcp/127.0.0.1:{port}"]') + "\n[recording]\nenabled = false\n")
    return config


def _start(args: list[str], at: float, t0: float) -> subprocess.Popen:
    threading.Event().wait(max(0.0, t0 + at - time.monotonic()))  # the scenario's stagger, not a wait for a result
    return subprocess.Popen([sys.executable, "-m", "apps.cli.main", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def test_runs_started_together_each_fly_their_solo_flight(tmp_path):
    """Eight `blimp sim` of one deployment file: five at once, then 0.1, 0.3 and 1.0 s later. Every one
    completes with the flight it flies alone (tests/golden: truth.csv and every sample log byte for byte),
    on its own namespace (said on its start line) and its own router port (one on the file's, the others
    moved, each saying so); none took a sample of another; each of its processes stopped cleanly (exit 0). The first flies with every node following
    blimp/clock (time.data_driven = false): the same flight to the bit."""
    port = free_port()
    config = _config(tmp_path, port)
    t0 = time.monotonic()
    runs = [_start(["sim", "--config", str(config), "--mission", str(MISSION), "--out", str(tmp_path / f"run{i}"),
                    *(["--set", "time.data_driven=false"] if i == 0 else [])], at, t0)
            for i, at in enumerate(STARTS)]
    outputs = [run.communicate(timeout=500)[0] for run in runs]
    assert [run.returncode for run in runs] == [0] * len(STARTS), outputs
    namespaces, routers = [], []
    for i, out in enumerate(outputs):
        assert "mission completed" in out, out
        start = re.search(r"run directory \S+; namespace (run-[0-9a-f]{16}), router tcp/127\.0\.0\.1:(\d+)", out)
        assert start, out
        namespaces.append(start.group(1))
        routers.append(int(start.group(2)))
        run_dir = tmp_path / f"run{i}"
        summary = json.loads((run_dir / rundir.SUMMARY).read_text())
        assert summary["ended"] == "completed" and summary["foreign_samples"] == 0, summary
        # every process of every run stopped by its own close, within the launcher's bound (blimp_core/bus/stopping.py)
        assert {p["exit_code"] for p in summary["processes"].values()} == {0}, summary["processes"]
        assert json.loads((run_dir / rundir.LAUNCH).read_text())["namespace"] == start.group(1)
        assert_same_flight(run_dir, "short-flight")
    assert len(set(namespaces)) == len(STARTS), namespaces
    assert len(set(routers)) == len(STARTS) and routers.count(port) == 1, routers
    assert sum("is taken by" in out and "this run's router is on" in out for out in outputs) == len(STARTS) - 1
    for i, clocked in ((0, True), (1, False)):  # data-driven nodes took no clock sample; clocked ones did
        health = [json.loads(p.read_text()) for p in (tmp_path / f"run{i}" / "health").glob("*.json")]
        for node in ("estimator", "sequencer", "altitude", "planar", "radio"):
            figures = [h for h in health if h["node"] == node]
            assert figures, (i, node)
            assert all(("blimp/clock" in h["received"]) == (clocked or node == "radio") for h in figures), (i, node)


HELD = 4.0  # s the first run's router is held before it listens


def _waits_for_a_lock(pid: int) -> bool:
    """Whether process `pid` is blocked waiting for a file lock (/proc/locks lists each waiter with "->")."""
    return any(line.split()[1] == "->" and line.split()[5] == str(pid)
               for line in open("/proc/locks").read().splitlines() if len(line.split()) > 5)


def test_the_port_lock_holds_until_the_first_runs_router_listens(tmp_path):
    """The first run's router is held before it listens (its ACL file is a FIFO this test writes HELD s
    after the second run is seen waiting for the port lock, in /proc/locks): the second must still be
    waiting then, however soon the first's sessions opened, and then find the port taken and move.
    Both fly their solo flight; the first's router never met a taken port."""
    port = free_port()
    config = _config(tmp_path, port)
    acl = tmp_path / "acl.json5"
    os.mkfifo(acl)
    t0 = time.monotonic()
    first = _start(["sim", "--config", str(config), "--mission", str(MISSION), "--out", str(tmp_path / "first"),
                    "--set", f'router.acl="{acl}"'], 0.0, t0)
    wait_for(lambda: (tmp_path / "first" / "logs" / "router.log").exists(), 60, "the first run's router to start")
    second = _start(["sim", "--config", str(config), "--mission", str(MISSION), "--out", str(tmp_path / "second")],
                    0.0, t0)
    wait_for(lambda: _waits_for_a_lock(second.pid), 30, "the second run to wait for the port lock")
    threading.Event().wait(HELD)  # the first's router held back this long (its launcher's sessions open in ~1 s)
    assert _waits_for_a_lock(second.pid), "the port lock went before the first run's router listened"
    with open(acl, "w") as fifo:  # the first's router reads its ACL, then listens
        fifo.write('{ enabled: true, default_permission: "allow", rules: [], subjects: [], policies: [] }')
    outputs = [run.communicate(timeout=300)[0] for run in (first, second)]
    assert [first.returncode, second.returncode] == [0, 0], outputs
    assert f"tcp/127.0.0.1:{port} is taken by pid" in outputs[1], outputs[1]
    assert "Address already in use" not in (tmp_path / "first" / "logs" / "router.log").read_text()
    for name in ("first", "second"):
        assert_same_flight(tmp_path / name, "short-flight")


def test_a_router_that_never_listens_fails_the_run_naming_its_log(tmp_path):
    """A router that exits before it listens (here: an access-control file Zenoh refuses) ends the run at
    once, saying so and where its log is, not after the nodes waited for it."""
    acl = tmp_path / "acl.json5"
    acl.write_text('{ enabled: true, default_permission: "deny" }')  # Zenoh wants rules, subjects, policies
    config = _config(tmp_path, free_port())
    result = blimp("sim", "--config", str(config), "--mission", str(MISSION), "--out", str(tmp_path / "run"),
                   "--set", f'router.acl="{acl}"', timeout=120)
    assert result.returncode == 1, result.stdout + result.stderr
    assert re.search(r"router exited \(2\) before it listened on \d+: stopping the deployment; its log: \S+router\.log",
                     result.stdout), result.stdout
    log = (tmp_path / "run" / "logs" / "router.log").read_text()
    assert f"error: [router] acl: {acl}: Access control not enabled" in log and "Traceback" not in log, log


def test_two_launches_at_once_one_flies_and_the_other_stops_naming_its_router(tmp_path):
    """`blimp launch` keeps the router where its file says (the lab's nodes on other machines connect
    there): of two launches of one file 0.3 s apart, whichever takes the port lock first flies and the
    other waits for its router to listen and then stops before anything starts, naming that router's
    process; a third at once on a port of its own flies its solo flight beside it. Meanwhile `blimp
    status` of the file, finding two runs, asks which, and reaches the one chosen."""
    from apps.cli import runs
    from blimp_core.base import config as configmod

    port = free_port()
    config = _config(tmp_path, port)
    mission = ["--set", f'sequencer.mission="{MISSION}"', "--set", "sim.pace=0.5"]  # 18 s of wall: asked while flying
    t0 = time.monotonic()
    launches = {"a": _start(["launch", str(config), "--out", str(tmp_path / "a"), *mission], 0.0, t0)}
    other = _start(["launch", str(config), "--out", str(tmp_path / "other"), *mission, "--set",
                    f'zenoh.connect=["tcp/127.0.0.1:{free_port()}"]'], 0.0, t0)
    launches["b"] = _start(["launch", str(config), "--out", str(tmp_path / "b"), *mission], 0.3, t0)
    wait_for(lambda: any(p.poll() is not None for p in launches.values()), 120, "one of the two launches to stop")
    (loser,) = [name for name, p in launches.items() if p.poll() is not None]
    (winner,) = [name for name in launches if name != loser]
    out_loser = launches[loser].communicate(timeout=60)[0]
    assert launches[loser].returncode == 2, out_loser
    assert re.search(rf"the router's port tcp/127\.0\.0\.1:{port} is taken by pid \d+ \(\S+ -u -m apps\.router ",
                     out_loser), out_loser
    assert not (tmp_path / loser).exists()  # nothing started
    # the CLI finds a run of the file in this user's register: with two, it asks which (the loser may have
    # stopped before the third's router was up: wait for both to be listed)
    wait_for(lambda: len(runs.running(configmod.load(config))) == 2, 60, "both runs in the register")
    asked = blimp("status", "--config", str(config), timeout=60)
    assert asked.returncode == 2 and "2 runs of it are running here; choose one" in asked.stderr, asked.stderr
    namespace = json.loads((tmp_path / winner / rundir.LAUNCH).read_text())["namespace"]
    assert namespace.startswith("run-") and f"--set zenoh.namespace={namespace}" in asked.stderr
    said: list = []

    def seen() -> bool:  # its nodes may still be coming up: asked until the estimator is alive
        said.append(blimp("status", "--config", str(config), "--set", f'zenoh.namespace="{namespace}"', timeout=60))
        return said[-1].returncode == 0 and any(line.split()[:3] == ["v1", "estimator", "yes"]
                                                for line in said[-1].stdout.splitlines())

    wait_for(seen, 60, "blimp status to show the flying run's estimator alive", poll=0.2)
    header = said[-1].stdout.splitlines()[0]
    assert header == f"deployment sim: namespace {namespace}, router tcp/127.0.0.1:{port}", header
    for run, name in ((launches[winner], winner), (other, "other")):
        out = run.communicate(timeout=300)[0]
        assert run.returncode == 0, out
        assert_same_flight(tmp_path / name, "short-flight")


def test_a_run_fed_another_simulators_samples_fails_naming_them(tmp_path, iso):
    """A second simulator put on the first run's router and namespace on purpose (pinned, as only a
    user can): its poses and clock reach the run's nodes, which drop each (tagged with the other run's
    id) and count it; the run ends `failed` (exit 1) naming the nodes that took them, in its last line,
    summary.json and the nodes' health, though its own mission completed."""
    out_dir = iso.tmp / "run"
    run = subprocess.Popen([sys.executable, "-m", "apps.cli.main", "sim", "--mission", str(MISSION), "--out",
                            str(out_dir), *iso.sets()], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           text=True)
    wait_for(lambda: (out_dir / rundir.LAUNCH).exists(), 60, "the run to start")
    intruder_dir = iso.tmp / "intruder"
    (intruder_dir / "logs").mkdir(parents=True)
    env = {**os.environ, rundir.ENV_RUN_DIR: str(intruder_dir), rundir.ENV_RUN_ID: "an-intruding-simulator"}
    intruder = subprocess.Popen([sys.executable, "-m", "apps.plant_sim", "--config", "deploy/sim.toml", "--process",
                                 "sim", *iso.sets(f'sequencer.mission="{MISSION}"')], cwd=ROOT, env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        out = run.communicate(timeout=300)[0]
    finally:
        intruder.send_signal(signal.SIGTERM)
        intruder.wait(timeout=30)
    assert run.returncode == 1, out
    assert "mission NOT completed: samples of another run reached this run's nodes (v1/" in out, out
    summary = json.loads((out_dir / rundir.SUMMARY).read_text())
    assert summary["ended"] == "failed" and summary["foreign_samples"] > 0, summary
    assert summary["vehicles"]["v1"]["completed"], summary  # its own mission flew on: the failure is the intrusion
    assert any(node.endswith("/mocap") for node in summary["foreign_by_node"]), summary  # the poses
    logs = (out_dir / "logs" / "mocap.log").read_text()
    assert "put by a node of another run (an-intruding-simulator" in logs
    # and the report says it where it shows attacks
    reported = blimp("report", str(out_dir), timeout=120)
    assert reported.returncode == 0, reported.stderr
    assert re.search(r"mocap: [^;<]*foreign_samples \d+", (out_dir / "report" / "index.html").read_text())


def test_two_runs_through_the_labs_paths_at_once_each_fly_the_solo_flight(tmp_path):
    """The lab's simulated twin (`blimp sim --mocap natnet --radio serial`: poses through an emulated
    Motive, frames through an emulated XBee on a pseudo-terminal), twice 0.3 s apart: each emulated Motive
    on a port of its own (on one port, bound with SO_REUSEADDR, each would answer the other's bridge),
    and both flights the one flown alone afterwards, truth.csv byte for byte."""
    port = free_port()
    config = _config(tmp_path, port)
    lab = ["--mocap", "natnet", "--radio", "serial", "--config", str(config), "--mission", str(MISSION)]
    t0 = time.monotonic()
    runs = [_start(["sim", *lab, "--out", str(tmp_path / name)], at, t0) for name, at in (("a", 0.0), ("b", 0.3))]
    outputs = [run.communicate(timeout=300)[0] for run in runs]
    assert [run.returncode for run in runs] == [0, 0], outputs
    ports_used = {o for name in "ab" for o in json.loads((tmp_path / name / rundir.LAUNCH).read_text())["overrides"]
                  if o.startswith("mocap_bridge.command_port=")}
    assert len(ports_used) == 2, ports_used
    alone = blimp("sim", *lab, "--out", str(tmp_path / "alone"), timeout=300)
    assert alone.returncode == 0, alone.stdout + alone.stderr
    solo = (tmp_path / "alone" / "truth.csv").read_bytes()
    assert len(solo.splitlines()) > 500
    for name in "ab":
        assert (tmp_path / name / "truth.csv").read_bytes() == solo, name
