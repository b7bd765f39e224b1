"""Multi-process: `blimp sim` flies the thesis's waypoints through the seven real processes over real
Zenoh in lockstep; the run is checked from truth.csv, summary.json and the recording; it is
deterministic and equal, step for step, to the same flight composed in one process; two vehicles fly
at once without crosstalk."""

from __future__ import annotations

import csv
from dataclasses import replace
import json
import math
import re

import pytest

from apps.cli.inprocess import run_flight
from blimp_core.bus import recording
from blimp_core.gnc.mission import Volume, load_mission
from blimp_core.analysis.scenario_files import MISSIONS, NAMED
from conftest import blimp
from golden import GOLDEN, assert_same_flight

pytestmark = pytest.mark.timeout(600)
ROOM = Volume((-3.0, -3.0, 0.0), (3.0, 3.0, 3.5), 0.3)


def fly(iso, run: str, *extra: str, timeout: float = 400, report: bool = False):
    out = iso.tmp / run
    result = blimp("sim", "--out", str(out), *(["--report"] if report else []), *iso.sets(*extra), timeout=timeout)
    return result, out


def truth(path):
    with open(path) as f:
        return [tuple(float(v) for v in row) for row in list(csv.reader(f))[1:]]


@pytest.fixture(scope="module")
def waypoints_run(tmp_path_factory):
    from conftest import Isolation

    iso = Isolation(tmp_path_factory.mktemp("sim"), recorded=True)
    result, out = fly(iso, "run1", report=True)
    return iso, result, out


def test_the_graph_is_the_one_its_nodes_declared_and_the_readme_draws(waypoints_run):
    """`blimp graph RUN` draws what the run's nodes declared as they came up (every link of
    the chain, the operator's requests, the clock to the nodes that follow it); the README's picture is
    that output, so it shows the graph as it is."""
    from apps.cli.graph_cmd import mermaid
    from blimp_core.bus.rundir import read_graph
    from conftest import ROOT

    _, _, out = waypoints_run
    drawn = blimp("graph", str(out))
    assert drawn.returncode == 0 and drawn.stdout == mermaid(read_graph(out)), drawn.stderr
    for edge in ("v1_mocap -->|pose| v1_estimator", "v1_estimator -->|state| v1_sequencer",
                 "v1_sequencer -->|setpoint| v1_altitude", "v1_altitude -->|cmd/altitude| v1_radio",
                 "v1_planar -->|cmd/planar| v1_radio", "v1_radio -->|radio/frame| v1_sim",
                 "v1_sim -->|blimp/clock| v1_radio", "operator -.->|mission/command| v1_sequencer"):
        assert edge in drawn.stdout, edge
    assert "v1_sim -->|blimp/clock| v1_estimator" not in drawn.stdout  # data-driven: no clock
    assert f"```mermaid\n{drawn.stdout}```" in (ROOT / "README.md").read_text()


def test_blimp_sim_flies_the_waypoints(waypoints_run):
    iso, result, out = waypoints_run
    assert result.returncode == 0, result.stdout + result.stderr
    assert "mission completed" in result.stdout and "open it with: rerun" in result.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and summary["lockstep_timeouts"] == 0 and summary["rejected_samples"] == 0
    v1 = summary["vehicles"]["v1"]
    assert v1["frames_rejected"] == 0 and v1["frames_accepted"] >= summary["steps"]
    mission = load_mission(MISSIONS / "waypoints.toml", ROOM)
    assert [a["waypoint"] for a in v1["arrivals"]] == [w.name for w in mission.waypoints]
    rows = truth(out / "truth.csv")
    times = [r[0] for r in rows]
    for arrival, wp in zip(v1["arrivals"], mission.waypoints):  # Q from the TRUE pose, at arrival
        k = min(range(len(times)), key=lambda i: abs(times[i] - arrival["time"]))
        t, x, y, z, psi = rows[k][:5]
        q = (x + 0.05 * math.cos(psi), y + 0.05 * math.sin(psi), z)
        assert math.dist(q, wp.position) <= wp.threshold, wp.name
    assert times[-1] <= 64.0  # the mission done (aligned at W6, the reference at rest there) by 64 s (63.4)
    paths = recording.entity_paths(out / "recording.rrd")
    for expected in ("/v1/altitude/z", "/v1/altitude/z_ref", "/v1/altitude/d_z_hat", "/v1/planar/s",
                     "/v1/planar/s_ref", "/v1/planar/d_s_hat", "/v1/motors/M1", "/v1/motors/M4", "/v1/truth/path",
                     "/v1/mission/waypoints",
                     # The bodies in 3D (true and estimated, each with its hull and Q), the
                     # true x, y, psi, the planar commands, the modes
                     "/v1/truth/body", "/v1/truth/body/hull", "/v1/truth/body/q", "/v1/estimate/body",
                     "/v1/estimate/body/hull", "/v1/truth/x", "/v1/truth/y", "/v1/truth/psi", "/v1/planar/u",
                     "/v1/planar/v_spin", "/v1/mode"):
        assert expected in paths, expected
    assert (out / "blueprint.rbl").exists() and (out / "logs" / "sim.log").exists()
    from rerun.chunk import RrdReader

    # compacted: the processes' ~50-row chunks merged (1950 chunks for 34 entities, the viewer's
    # "unoptimized" warning); now a chunk or two per entity
    chunks = list(RrdReader(str(out / "recording.rrd")).stream().to_chunks())
    assert len(chunks) <= 2 * len(paths), (len(chunks), len(paths))


def test_report_of_the_run_opens_in_headless_chromium_with_every_figure(waypoints_run):
    from browser import png_size, rendered

    iso, result, out = waypoints_run  # flown with blimp sim --report
    assert result.returncode == 0
    folder = out / "report"
    assert f"report: {folder / 'index.html'}" in result.stdout
    mission = load_mission(MISSIONS / "waypoints.toml", ROOM)
    progress = json.loads((out / "mission-v1.json").read_text())  # the waypoints the path figure draws
    assert [(w["name"], tuple(w["position"])) for w in progress["waypoints"]] == \
        [(w.name, w.position) for w in mission.waypoints]
    pngs = sorted(p.name for p in folder.glob("*.png"))
    assert pngs == [f"v1-{f}.png" for f in ("altitude", "commands", "disturbances", "path", "planar")]
    seen = rendered(folder / "index.html")
    assert seen["title"] == f"blimp report: {out.name}" and seen["tables"] >= 3  # facts, vehicle facts, arrivals
    assert sorted(i["src"] for i in seen["images"]) == pngs
    for image in seen["images"]:  # drawn, at the size of the file (0 x 0: Chromium could not decode it)
        assert image["complete"] and (image["width"], image["height"]) == png_size(folder / image["src"]), image
    page = (folder / "index.html").read_text()
    for w in mission.waypoints:  # the arrival table, one row per waypoint
        assert f"<tr><td>{w.name}</td>" in page, w.name
    assert "mission completed" in page and "none (armed throughout)" in page
    tracking = re.findall(r"<tr><td>(altitude|planar) [^<]*</td><td>([\d.]+)</td><td>([\d.]+)</td></tr>", page)
    assert [t[0] for t in tracking] == ["altitude", "planar"]
    for _, rms_cm, largest_cm in tracking:  # the legs are flown within a few cm, never 30 cm off
        assert 0.0 < float(rms_cm) <= float(largest_cm) < 30.0
    # the near-point phases: the time per set-point mode (W6's alignment among them: the blimp arrives
    # heading along its leg, so it is short), shaded on the figures
    modes = dict(re.findall(r"<tr><td>(off|position|turn|return|yaw)</td><td>([\d.]+)</td><td>\d+</td></tr>", page))
    assert "position" in modes and 0.0 < float(modes.get("turn", 0)) + float(modes.get("return", 0)) < 10.0


def test_the_flight_equals_the_in_process_flight(waypoints_run):
    """The waypoints over the seven processes are the waypoints scenario flown by the same graph of nodes
    in one process (apps/cli/inprocess.py), to the bit (its whole truth.csv byte for byte is
    test_the_graph_in_one_process_flies_the_flight_of_the_processes; that the same seed gives the same
    flight is tests/test_concurrent_runs.py: eight flights at once, each the recorded one)."""
    iso, result, out = waypoints_run
    assert result.returncode == 0
    rows, _ = run_flight(NAMED["waypoints"])
    first = truth(out / "truth.csv")
    assert len(rows) == len(first) and all((r["x"], r["y"], r["z"]) == tuple(row[1:4]) for r, row in zip(rows, first))


def test_two_vehicles_fly_their_own_missions(tmp_path, iso):
    missions = {}
    for vehicle, name, points in (("v1", "one", ((0.3, -0.3, 1.8), (0.6, -0.3, 2.0))),
                                  ("v2", "two", ((0.3, 2.0, 1.8), (0.8, 2.0, 2.1)))):
        missions[vehicle] = tmp_path / f"{name}.toml"
        missions[vehicle].write_text(f'[mission]\nname = "{name}"\nspeed = 0.08\n' + "".join(
            f'[[waypoint]]\nname = "{name}{i}"\nposition = {list(p)}\n' for i, p in enumerate(points, 1)))
    config = tmp_path / "fleet.toml"
    text = (MISSIONS.parent / "sim.toml").read_text().replace('vehicles = ["v1"]', 'vehicles = ["v1", "v2"]')
    for name, app in (("mocap", "mocap_bridge"), ("estimator", "estimator"), ("sequencer", "sequencer"),
                      ("altitude", "altitude_controller"), ("planar", "planar_controller"), ("radio", "radio_bridge")):
        text += f'\n[processes.{name}-2]\napp = "{app}"\nvehicle = "v2"\n'
        if name == "sequencer":
            text += f'args = ["--set", "sequencer.mission=\\"{missions["v2"]}\\""]\n'
    config.write_text(text.replace('mission = "deploy/missions/waypoints.toml"', f'mission = "{missions["v1"]}"'))
    result = blimp("sim", "--config", str(config), "--out", str(tmp_path / "run"), *iso.sets(), timeout=500)
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert [a["waypoint"] for a in summary["vehicles"]["v1"]["arrivals"]] == ["one1", "one2"]
    assert [a["waypoint"] for a in summary["vehicles"]["v2"]["arrivals"]] == ["two1", "two2"]
    assert summary["rejected_samples"] == 0 and summary["lockstep_timeouts"] == 0
    v1 = truth(tmp_path / "run" / "truth-v1.csv")
    solo, _ = run_flight(replace(NAMED["waypoints"], mission=str(missions["v1"])))
    # no crosstalk: v1 flies exactly as it does alone, although v2 shares the network and the simulator
    assert len(solo) > 500  # 9.8 s of flight compared step for step
    assert max(math.dist((r["x"], r["y"], r["z"]), row[1:4]) for r, row in zip(solo, v1)) < 0.001
    # the report has a section per vehicle, each with its own arrivals and figures
    report = blimp("report", str(tmp_path / "run"), timeout=120)
    assert report.returncode == 0, report.stdout + report.stderr
    page = (tmp_path / "run" / "report" / "index.html").read_text()
    assert "Vehicle v1" in page and "Vehicle v2" in page and "<td>one2</td>" in page and "<td>two2</td>" in page
    assert {p.name for p in (tmp_path / "run" / "report").glob("v2-*.png")} == \
        {f"v2-{f}.png" for f in ("altitude", "commands", "disturbances", "path", "planar")}


def test_bad_mission_is_refused_before_anything_starts(tmp_path, iso):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[waypoint]]\nname = "X"\nposition = [0.0, 0.0, 9.0]\n')
    result = blimp("sim", "--mission", str(bad), "--out", str(tmp_path / "run"), *iso.sets(), timeout=60)
    assert result.returncode == 2
    assert "waypoint X: z = 9 m is outside the flight volume" in result.stderr
    assert not (tmp_path / "run").exists()


def test_operator_commands_and_status_on_a_running_stack(iso):
    """Each blimp mission / blimp fault is a request the acting node answers; the CLI
    prints the answer, exits 1 on a refusal or on no answer (it printed "sent" and exited 0 whatever
    happened). Through hold (where Q is), goto, a refused goto, start (on to the waypoint interrupted),
    load (and a refused load), a fault, land, abort; blimp status lists every node."""
    import os
    import signal
    import subprocess
    import sys
    import threading

    from blimp_core.base import messages as m
    from conftest import ROOT, wait_for

    out = open(iso.tmp / "launch.out", "w")
    launcher = subprocess.Popen([sys.executable, "-m", "apps.cli.main", "launch", "deploy/sim.toml", "--out",
                                 str(iso.tmp / "run"), *iso.sets('sequencer.mission="deploy/missions/hold.toml"')],
                                cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
    session = iso.session("deploy/sim.toml")
    lock = threading.Lock()
    seen: dict = {}

    def on_status(s):
        st = m.MissionStatus.decode(s.payload.to_bytes())
        with lock:
            seen["status"] = st

    def on_motors(s):
        with lock:
            seen["motors"] = m.Motors.decode(s.payload.to_bytes())

    subs = [session.declare_subscriber("blimp/v1/mission/status", on_status),
            session.declare_subscriber("blimp/v1/motors", on_motors)]

    def status():
        with lock:
            return seen.get("status")

    def ask(*args, rc=0):
        result = blimp(*args, "--config", "deploy/sim.toml", *iso.sets(), timeout=60)
        assert result.returncode == rc, (args, result.stdout, result.stderr)
        return result

    patrol = iso.tmp / "patrol.toml"
    patrol.write_text('[mission]\nname = "square"\n[[waypoint]]\nname = "A"\nposition = [0.2, 0.2, 2.5]\n'
                      '[[waypoint]]\nname = "B"\nposition = [0.8, 0.2, 2.5]\n')
    outside = iso.tmp / "outside.toml"
    outside.write_text('[mission]\nname = "far"\n[[waypoint]]\nname = "X"\nposition = [0.2, 0.2, 9.0]\n')
    try:
        wait_for(lambda: status() is not None and status().state in ("goto", "hold"), 90, "the hold mission")
        rows = {}
        nodes = ("router", "sim", "mocap", "estimator", "sequencer", "altitude", "planar", "radio")

        def every_node_alive() -> bool:  # one status call may miss a liveliness token on a busy machine
            rows.clear()
            rows.update(_status_rows(iso))
            return all(rows.get(n, {}).get("alive") == "yes" for n in nodes)

        wait_for(every_node_alive, 30, "every node alive in blimp status", poll=0.5)
        assert all(rows[n]["alive"] == "yes" for n in nodes), rows
        held = ask("mission", "hold")
        assert held.stdout.startswith("sequencer: holding (operator) at ("), held.stdout
        wait_for(lambda: status().state == "hold" and status().waypoint == -1, 30,  # a hold point, not P
                 "the operator's hold")
        went = ask("mission", "goto", "1.0", "0.5", "2.0")
        assert "sequencer: goto (operator) to (1.00, 0.50, 2.00), " in went.stdout and " m from Q" in went.stdout
        wait_for(lambda: status().state == "goto" and status().target == (1.0, 0.5, 2.0), 30, "the goto")
        bad = ask("mission", "goto", "0", "0", "9", rc=1)
        assert "error: sequencer refused goto: goto (0.0, 0.0, 9.0)" in bad.stderr and "outside" in bad.stderr
        assert status().target == (1.0, 0.5, 2.0)  # refused: nothing changed
        resumed = ask("mission", "start")  # on to P, the waypoint the hold interrupted
        assert "sequencer: mission 'hold': goto P (1/1) to (0.60, -0.50, 3.00)" in resumed.stdout, resumed.stdout
        loaded = ask("mission", "load", "--file", str(patrol))
        assert "sequencer: mission 'square': goto A (1/2) to (0.20, 0.20, 2.50)" in loaded.stdout, loaded.stdout
        refused = ask("mission", "load", "--file", str(outside), rc=1)
        assert "error: sequencer refused load" in refused.stderr and "outside" in refused.stderr, refused.stderr
        fault = ask("fault", "mocap-dropout", "--duration", "0.5")
        assert fault.stdout.startswith("sim: mocap_dropout on v1 for 0.5 s of simulated time"), fault.stdout
        ask("mission", "land")
        wait_for(lambda: status().state == "land", 30, "landing")
        # a node that does not answer (stopped): said, and exit 1, not "sent"
        pid = m.Health.decode([r.ok for r in session.get("blimp/v1/health/sequencer", timeout=2.0)
                               if r.ok][0].payload.to_bytes()).pid
        os.kill(pid, signal.SIGSTOP)
        try:
            silent = ask("mission", "hold", "--timeout", "1", rc=1)
        finally:
            os.kill(pid, signal.SIGCONT)
        assert "error: no answer to hold from sequencer within 1 s" in silent.stderr, silent.stderr
        aborted = ask("mission", "abort")
        assert "sequencer: mission aborted: motors off" in aborted.stdout, aborted.stdout
        wait_for(lambda: status().state == "abort", 30, "the abort")
        wait_for(lambda: seen.get("motors") is not None and seen["motors"].commands == (0, 0, 0, 0)
                 and not seen["motors"].armed, 30, "motors off after the abort")
        stopped = ask("mission", "estop")  # both act on it, both say so
        assert "sequencer: mission aborted" in stopped.stdout and "radio: estop: motors zero" in stopped.stdout
    finally:
        del subs
        session.close()
        launcher.send_signal(signal.SIGTERM)
        launcher.wait(timeout=60)


def _status_rows(iso) -> dict:
    result = blimp("status", "--config", "deploy/sim.toml", *iso.sets(), timeout=30)
    if result.returncode != 0:
        return {}
    lines = result.stdout.strip().splitlines()[1:]  # after the line of the run's namespace
    header = lines[0].split()
    return {r["node"]: r for r in (dict(zip(header, line.split())) for line in lines[1:])}


def test_free_running_on_the_nominal_plant(tmp_path, iso):
    """sim-realtime.toml paces to the wall clock instead of lockstep; [sim] plant = "nominal" flies the
    nominal models (3.1), (4.1) instead of the 6-DOF model."""
    tiny = tmp_path / "tiny.toml"
    tiny.write_text('[mission]\nname = "tiny"\nspeed = 0.08\n[[waypoint]]\nname = "A"\nposition = [0.2, 0.0, 1.7]\n')
    result = blimp("sim", "--config", "deploy/sim-realtime.toml", "--mission", str(tiny), "--out",
                   str(tmp_path / "run"), *iso.sets("sim.plant=nominal", "sim.speed=2.0"), timeout=200)
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["completed"] and [a["waypoint"] for a in summary["vehicles"]["v1"]["arrivals"]] == ["A"]
    assert summary["vehicles"]["v1"]["arrivals"][0]["error_true"] <= 0.10
    assert summary["wall_s"] >= summary["simulated_s"] / 2.0 * 0.9  # paced: not faster than asked
    rows = truth(tmp_path / "run" / "truth.csv")
    assert all(abs(b[0] - a[0] - 0.01) < 1e-6 for a, b in zip(rows, rows[1:]))


def test_a_taken_router_port_stops_the_launch_before_anything_starts(tmp_path):
    """A second stack's nodes joined the first's router (only one can bind its port) and two
    plants flew one "v1". A deployment whose router port is taken stops at once, naming who holds it and
    how to choose another; `blimp sim` too when the port is pinned with --set."""
    import os
    import socket

    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        pin = f'zenoh.connect=["tcp/127.0.0.1:{port}"]'
        for command in (["launch", "deploy/sim.toml"], ["sim"]):
            out = tmp_path / command[0]
            result = blimp(*command, "--out", str(out), "--set", pin, timeout=60)
            assert result.returncode == 2, result.stdout + result.stderr
            assert f"the router's port tcp/127.0.0.1:{port} is taken by pid {os.getpid()}" in result.stderr
            assert "choose another port: --set 'zenoh.connect=[\"tcp/127.0.0.1:" in result.stderr
            assert not out.exists()  # nothing started, no run directory


@pytest.mark.parametrize("config, composed", [
    ("sim-composed", {"chain": ["estimator", "sequencer", "altitude", "planar"]}),
    ("sim-compact", {"stack": ["mocap", "estimator", "sequencer", "altitude", "planar", "radio"]})])
def test_composed_nodes_fly_the_flight_recorded_before(config, composed, iso):
    """The middle of the chain (or every node between the simulator and the
    board) in one process, its nodes' samples to each other in-process: the flight recorded before
    the refactors, truth.csv and every sample log byte for byte; each node still its own on
    Zenoh (its health figures, its token), in the one process the launcher started for them."""
    run = iso.tmp / config
    result = blimp("sim", "--config", f"deploy/{config}.toml", "--mission", str(GOLDEN / "short.toml"), "--out", str(run),
                   *iso.sets(), timeout=300)
    assert result.returncode == 0 and "mission completed" in result.stdout, result.stdout + result.stderr
    assert_same_flight(run, "short-flight")
    (process, nodes), = composed.items()
    started = {p.stem for p in (run / "logs").glob("*.log")}
    assert process in started and not started & set(nodes), started  # one process for them, none of their own
    health = [json.loads(p.read_text()) for p in (run / "health").glob("*.json")]
    pids = {h["node"]: h["pid"] for h in health}
    assert set(nodes) <= set(pids) and len({pids[n] for n in nodes}) == 1  # each node's figures, one process
    assert all(sum(h["received"].values()) > 500 for h in health if h["node"] in nodes)


def test_a_pipelined_flight_over_the_processes_is_the_one_in_one_process(iso):
    """`blimp sim --set sim.loop_delay=0.03`: the simulator runs three steps ahead of
    the chain's answers while the chain works, each frame driving the motors three steps after its pose;
    the flight is the same whatever the timing: truth.csv byte for byte the flight of the same graph in
    one process, which has no timing at all."""
    from apps.cli.inprocess import fly
    from blimp_core.base import config as configmod
    from conftest import ROOT

    run = iso.tmp / "pipelined"
    result = blimp("sim", "--mission", str(GOLDEN / "short.toml"), "--out", str(run), *iso.sets("sim.loop_delay=0.03"),
                   timeout=300)
    assert result.returncode == 0 and "mission completed" in result.stdout, result.stdout + result.stderr
    assert json.loads((run / "sim.json").read_text())["loop_delay_steps"] == 3
    flight = fly(configmod.load(ROOT / "deploy" / "sim.toml",
                                ["sim.loop_delay=0.03", f'sequencer.mission="{GOLDEN / "short.toml"}"']))
    assert (run / "truth.csv").read_bytes().decode() == flight.truth_csv()


def test_the_live_view_in_a_browser_gets_the_flight_with_the_layout(iso_recorded):
    """Blimp sim --web serves Rerun's web viewer with this project's layout and the
    live stream, and prints its URL; headless Chromium opens that URL while the flight runs, and the
    viewer's own API (save_recording, save_blueprint of its WebHandle) shows the flight's entities and
    the layout arriving. The latency of the live view is printed (bench/web_view.py measures it)."""
    iso = iso_recorded
    import signal
    import subprocess
    import sys
    import time

    import pyarrow.compute as pc
    from rerun.chunk import RrdReader

    from browser import VIEWER_BLUEPRINT, DevTools, viewer_recording
    from conftest import ROOT, wait_for

    # A hold longer than the wait for the viewer: the flight is live whatever the machine's load, and the
    # test ends it by Ctrl-C once the viewer has shown it (at real time, not a flight's length every run).
    mission = iso.tmp / "up.toml"
    mission.write_text('[mission]\nname = "up"\n[[waypoint]]\nname = "U"\nposition = [0.05, 0.0, 1.8]\n'
                       'threshold = 0.1\nhold = 90.0\n')
    sim = subprocess.Popen([sys.executable, "-m", "apps.cli.main", "sim", "--web", "--mission", str(mission), "--out",
                            str(iso.tmp / "run"), *iso.sets()], cwd=ROOT, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    lines = []
    while not any(line.startswith("live view: http") for line in lines):
        line = sim.stdout.readline()
        assert line, "".join(lines)  # ended without a URL
        lines.append(line)
    url = lines[-1].split()[2]
    assert url.startswith("http://127.0.0.1:") and "?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A" in url, url
    page = DevTools(url, width=960, height=600)  # fewer pixels for SwiftShader to render on a busy machine
    wanted = {"/v1/altitude/z", "/v1/altitude/z_ref", "/v1/planar/u", "/v1/truth/body", "/v1/truth/body/hull",
              "/v1/estimate/body", "/v1/mission/waypoints", "/v1/mode"}
    held: dict = {}

    def viewer_has_the_flight() -> bool:
        data = viewer_recording(page)
        if data is None:
            return False
        (iso.tmp / "viewer.rrd").write_bytes(data)
        try:
            held["chunks"] = list(RrdReader(str(iso.tmp / "viewer.rrd")).stream().to_chunks())
        except ValueError:  # the viewer's store not yet a recording's (its first messages)
            return False
        held["at"] = time.time()
        return wanted <= {str(c.entity_path) for c in held["chunks"]}

    try:
        wait_for(viewer_has_the_flight, 60, "the flight's entities in the web viewer", poll=1.0)
        assert sim.poll() is None  # live: the flight still runs
        newest = max(pc.max(c.to_record_batch().column("log_time")).value / 1e9 for c in held["chunks"]
                     if str(c.entity_path) == "/v1/altitude/z")
        print(f"live view latency: {held['at'] - newest:.2f} s (the newest z the viewer holds, by its log time)")
        layout = viewer_recording(page, VIEWER_BLUEPRINT)
        assert layout is not None
        (iso.tmp / "layout.rbl").write_bytes(layout)
        names = set()
        reader = RrdReader(str(iso.tmp / "layout.rbl"))
        for chunk in reader.stream(store=reader.blueprints()[0]).to_chunks():
            batch = chunk.to_record_batch()
            if "ViewBlueprint:display_name" in batch.schema.names:
                names.update(batch.column("ViewBlueprint:display_name").flatten().to_pylist())
        assert {"v1: z, z_ref, true z (m)", "v1: u, v (command units)"} <= names, names  # ours, not Rerun's guess
        sim.send_signal(signal.SIGINT)
        out, _ = sim.communicate(timeout=60)
    finally:
        page.close()
        if sim.poll() is None:
            sim.kill()
            sim.communicate()
    assert sim.returncode == 130 and "mission interrupted (Ctrl-C)" in out, "".join(lines) + out
    import socket

    web_port = int(url.split("/")[2].split(":")[1])
    with pytest.raises(OSError):  # the viewer's server ended with the run (its wrapper and the binary)
        socket.create_connection(("127.0.0.1", web_port), timeout=1.0).close()


def _sim_until(iso, run: str, t: float, **popen):
    """`blimp sim` started, read until its progress passes simulated t (its output so far, the process)."""
    import subprocess
    import sys

    from conftest import ROOT

    sim = subprocess.Popen([sys.executable, "-m", "apps.cli.main", "sim", "--out", str(iso.tmp / run), *iso.sets()],
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **popen)
    lines = []
    while True:
        line = sim.stdout.readline()
        assert line, "".join(lines)
        lines.append(line)
        found = re.match(r"t = +([0-9.]+) s", line)
        if found and float(found.group(1)) >= t:
            return sim, lines


def test_an_interrupted_run_says_so_and_a_killed_one_is_made_whole(iso_recorded):
    """After Ctrl-C blimp sim said "mission NOT completed (launcher exit 0)" and
    exited 1; after a SIGKILL of blimp sim there was no recording.rrd and no summary.json, and nothing
    said the per-process files could be merged. Now Ctrl-C says "interrupted" with its exit code (130,
    as a shell has it) and the summary says so; a killed run is made whole by the next blimp report
    (or blimp recover): its summary written from what the processes left, the recordings merged."""
    iso = iso_recorded
    import signal

    from conftest import wait_for

    sim, lines = _sim_until(iso, "ctrl-c", 3.0)
    sim.send_signal(signal.SIGINT)
    out, _ = sim.communicate(timeout=60)
    out = "".join(lines) + out
    assert sim.returncode == 130, out
    assert "mission interrupted (Ctrl-C): the processes stopped and closed their files" in out and "exit 130" in out
    summary = json.loads((iso.tmp / "ctrl-c" / "summary.json").read_text())
    assert summary["ended"] == "interrupted" and summary["exit_code"] == 130 and not summary["completed"]
    assert (iso.tmp / "ctrl-c" / "recording.rrd").exists()

    run = iso.tmp / "killed"
    sim, lines = _sim_until(iso, "killed", 3.1)  # the progress line has one decimal: "3.1" is past step 305
    sim.kill()  # blimp sim itself, SIGKILL: its processes get SIGTERM from the kernel (PR_SET_PDEATHSIG)
    sim.communicate(timeout=60)
    def closed() -> bool:  # the seven processes whose files the report merges (the router's health is not
        # among them: once in some twenty CI runs its file was missing after 120 s, see the issue note)
        nodes = {p.name.split(".")[0] for p in (run / "health").glob("*.json")}
        return nodes >= {"sim", "mocap", "estimator", "sequencer", "altitude", "planar", "radio"} and \
            (run / "sim.json").exists()

    try:
        wait_for(closed, 120, "every process of the killed run closing its files")
    except AssertionError as err:  # say which (a CI run once waited 60 s in vain here; alone it takes 1 s)
        logs = {p.name: p.read_text()[-600:] for p in (run / "logs").glob("*.log")}
        raise AssertionError(f"{err}: health of {sorted(p.name for p in (run / 'health').glob('*.json'))}, "
                             f"sim.json {'written' if (run / 'sim.json').exists() else 'missing'}; logs {logs}") from None
    assert not (run / "summary.json").exists() and not (run / "recording.rrd").exists()  # as a killed run leaves it
    report = blimp("report", str(run), timeout=120)
    assert report.returncode == 0, report.stderr
    assert "blimp report: the run was killed before its end (no summary.json): summary.json written" in report.stdout
    assert "blimp report: merged the 7 per-process recordings into" in report.stdout, report.stdout
    summary = json.loads((run / "summary.json").read_text())
    assert summary["ended"] == "killed" and summary["recovered"] and summary["steps"] >= 300
    assert {"/v1/altitude/z", "/v1/truth/body"} <= recording.entity_paths(run / "recording.rrd")
    page = (run / "report" / "index.html").read_text()
    assert "killed" in page and "merged the 7 per-process recordings" in page
    again = blimp("recover", str(run), timeout=60)
    assert again.returncode == 0 and "nothing to recover" in again.stdout, again.stdout
