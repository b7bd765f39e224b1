"""Multi-process: `blimp sim` flies the thesis's waypoints through the seven real processes over real
Zenoh in lockstep; the run is checked from truth.csv, summary.json and the recording; it is
deterministic and equal, step for step, to the same flight composed in one process; two vehicles fly
at once without crosstalk."""

from __future__ import annotations

import csv
import json
import math

import pytest

from blimp_core import recording
from blimp_core.mission import Volume, load_mission
from blimp_core.scenarios import MISSIONS, NAMED, run_flight
from conftest import blimp

pytestmark = pytest.mark.timeout(600)
ROOM = Volume((-3.0, -3.0, 0.0), (3.0, 3.0, 3.5), 0.3)


def fly(iso, run: str, *extra: str, timeout: float = 400):
    out = iso.tmp / run
    result = blimp("sim", "--out", str(out), *iso.sets(*extra), timeout=timeout)
    return result, out


def truth(path):
    with open(path) as f:
        return [tuple(float(v) for v in row) for row in list(csv.reader(f))[1:]]


@pytest.fixture(scope="module")
def waypoints_run(tmp_path_factory):
    from conftest import Isolation

    iso = Isolation(tmp_path_factory.mktemp("sim"))
    result, out = fly(iso, "run1")
    return iso, result, out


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
        t, x, y, z, psi = rows[k]
        q = (x + 0.05 * math.cos(psi), y + 0.05 * math.sin(psi), z)
        assert math.dist(q, wp.position) <= wp.threshold, wp.name
    paths = recording.entity_paths(out / "recording.rrd")
    for expected in ("/v1/altitude/z", "/v1/altitude/z_ref", "/v1/altitude/d_z_hat", "/v1/planar/s",
                     "/v1/planar/s_ref", "/v1/planar/d_s_hat", "/v1/motors/M1", "/v1/motors/M4", "/v1/truth/path",
                     "/v1/mission/waypoints"):
        assert expected in paths, expected
    assert (out / "blueprint.rbl").exists() and (out / "logs" / "sim.log").exists()


def test_same_seed_same_flight_and_equal_to_the_in_process_flight(waypoints_run):
    iso, result, out = waypoints_run
    assert result.returncode == 0
    again, out2 = fly(iso, "run2")
    assert again.returncode == 0, again.stdout + again.stderr
    first, second = truth(out / "truth.csv"), truth(out2 / "truth.csv")
    assert first == second
    rows, _ = run_flight(NAMED["waypoints"])
    assert len(rows) == len(first)
    worst = max(math.dist((r["x"], r["y"], r["z"]), row[1:4]) for r, row in zip(rows, first))
    assert worst < 0.001


def test_two_vehicles_fly_their_own_missions(tmp_path, iso):
    mission2 = tmp_path / "short.toml"
    mission2.write_text('[mission]\nname = "short"\nspeed = 0.08\n'
                        '[[waypoint]]\nname = "A"\nposition = [0.3, 2.0, 1.8]\n'
                        '[[waypoint]]\nname = "B"\nposition = [0.8, 2.0, 2.1]\n')
    config = tmp_path / "two.toml"
    text = (MISSIONS.parent / "sim.toml").read_text().replace('vehicles = ["v1"]', 'vehicles = ["v1", "v2"]')
    for name, app in (("mocap", "mocap_bridge"), ("estimator", "estimator"), ("sequencer", "sequencer"),
                      ("altitude", "altitude_controller"), ("planar", "planar_controller"), ("radio", "radio_bridge")):
        text += f'\n[processes.{name}-2]\napp = "{app}"\nvehicle = "v2"\n'
        if name == "sequencer":
            text += f'args = ["--set", "sequencer.mission=\\"{mission2}\\""]\n'
    config.write_text(text.replace('mission = "deploy/missions/waypoints.toml"',
                                   f'mission = "{MISSIONS / "waypoints.toml"}"'))
    result = blimp("sim", "--config", str(config), "--out", str(tmp_path / "run"), *iso.sets(), timeout=500)
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert [a["waypoint"] for a in summary["vehicles"]["v1"]["arrivals"]] == ["W1", "W2", "W3", "W4", "W5", "W6"]
    assert [a["waypoint"] for a in summary["vehicles"]["v2"]["arrivals"]] == ["A", "B"]
    assert summary["rejected_samples"] == 0 and summary["lockstep_timeouts"] == 0
    v1 = truth(tmp_path / "run" / "truth-v1.csv")
    solo, _ = run_flight(NAMED["waypoints"])
    # no crosstalk: v1 flies exactly as it does alone, although v2 shares the network and the simulator
    assert max(math.dist((r["x"], r["y"], r["z"]), row[1:4]) for r, row in zip(solo, v1)) < 0.001


def test_bad_mission_is_refused_before_anything_starts(tmp_path, iso):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[waypoint]]\nname = "X"\nposition = [0.0, 0.0, 9.0]\n')
    result = blimp("sim", "--mission", str(bad), "--out", str(tmp_path / "run"), *iso.sets(), timeout=60)
    assert result.returncode == 2
    assert "waypoint X: z = 9 m is outside the flight volume" in result.stderr
    assert not (tmp_path / "run").exists()
