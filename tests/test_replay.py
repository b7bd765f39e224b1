"""Replay (issue 9, item 3): a short `blimp sim` flight's recorded poses through the chain again
(`blimp replay`): no command differs for unchanged code and config; a changed gain gives a reported,
non-zero difference; a run without sample logs is refused saying what is missing."""

from __future__ import annotations

import json

import pytest

from blimp_core.messages import Pose
from blimp_core.recording import read_sample_log, sample_log_path
from conftest import Isolation, blimp

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("replay")
    mission = tmp / "short.toml"
    mission.write_text('[mission]\nname = "short"\nspeed = 0.1\n[[waypoint]]\nname = "A"\n'
                       'position = [0.3, 0.1, 1.7]\nthreshold = 0.1\nhold = 5.0\n')
    run = tmp / "run"
    result = blimp("sim", "--mission", str(mission), "--out", str(run), *Isolation(tmp).sets(), timeout=240)
    assert result.returncode == 0, result.stdout + result.stderr
    return run


def test_the_flight_wrote_its_sample_logs(flown):
    poses = [Pose.decode(p) for p in read_sample_log(sample_log_path(flown, "v1", "pose"))]
    sim = json.loads((flown / "sim.json").read_text())
    assert len(poses) >= sim["steps"] - 1  # every frame's pose, as the estimator got it
    assert [p.seq for p in poses] == sorted({p.seq for p in poses})


def test_an_unchanged_replay_gives_the_same_commands(flown, tmp_path):
    out = tmp_path / "same.json"
    result = blimp("replay", str(flown), "--json", str(out))
    assert result.returncode == 0, result.stdout + result.stderr
    diff = json.loads(out.read_text())
    assert diff["compared"] > 500 and diff["differing"] == 0 and diff["missing"] == 0
    assert "identical" in result.stdout


def test_a_changed_gain_is_reported(flown, tmp_path):
    out = tmp_path / "changed.json"
    result = blimp("replay", str(flown), "--set", "controllers.planar_Kp=0.2", "--json", str(out))
    assert result.returncode == 0, result.stdout + result.stderr
    diff = json.loads(out.read_text())
    assert diff["differing"] > 0 and diff["max_u"] > 0 and diff["first_differing"] is not None
    assert "largest differences" in result.stdout and "controllers.planar_Kp=0.2" in result.stdout


def test_a_run_without_sample_logs_is_refused(flown, tmp_path):
    (tmp_path / "launch.json").write_text((flown / "launch.json").read_text())
    result = blimp("replay", str(tmp_path))
    assert result.returncode == 1 and "no sample log of pose" in result.stderr
    result = blimp("replay", str(tmp_path / "nowhere"))
    assert result.returncode == 2 and "not a run directory" in result.stderr
