"""Replay: a short `blimp sim` flight's recorded poses through the chain again
(`blimp replay`): no command differs for unchanged code and config; a changed gain gives a reported,
non-zero difference; a run without sample logs is refused saying what is missing."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace

import pytest

from apps.cli.inprocess import run_flight
from blimp_core.base.messages import Pose
from blimp_core.bus.rundir import read_sample_log, sample_log_path
from blimp_core.analysis.scenario_files import NAMED
from conftest import Isolation, blimp

pytestmark = pytest.mark.timeout(300)


def fly_short(tmp, name: str, *extra: str):
    mission = tmp / "short.toml"
    mission.write_text('[mission]\nname = "short"\nspeed = 0.1\n[[waypoint]]\nname = "A"\n'
                       'position = [0.3, 0.1, 1.7]\nthreshold = 0.1\nhold = 5.0\n')
    run = tmp / name
    result = blimp("sim", "--mission", str(mission), "--out", str(run), *Isolation(tmp).sets(*extra), timeout=240)
    assert result.returncode == 0, result.stdout + result.stderr
    return run


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """Flown with nearly every step sent again (resend_after 1 ms, the least it takes, against 0.25 s:
    a step's answer comes through seven processes, several ms here): the repeats must change nothing, in
    the flight (test_steps_sent_again_change_nothing) or in its logs (the replays)."""
    # (the blimp's XBee an 802.15.4 module giving the board 0x81 frames: the board changes nothing either)
    return fly_short(tmp_path_factory.mktemp("replay"), "run", "sim.resend_after=0.001", 'sim.board_xbee="802.15.4-16"')


def test_steps_sent_again_change_nothing(flown):
    """A step whose answer is late is sent again ([sim] resend_after; at start-up a subscription routed
    late loses the first pose): every stage answers a repeat as before without stepping, the board
    takes the answer once. The flight equals, step for step, the same flight composed in one process."""
    figures = json.loads((flown / "sim.json").read_text())
    assert len(figures["resent_steps"]) > 100 and figures["repeats_dropped"] > 0  # it did happen, often
    assert figures["lockstep_timeouts"] == 0 and figures["vehicles"]["v1"]["frames_rejected"] == 0
    rows, _ = run_flight(replace(NAMED["waypoints"], mission=str(flown.parent / "short.toml")))
    with open(flown / "truth.csv") as f:
        truth = [[float(v) for v in row] for row in list(csv.reader(f))[1:]]
    assert len(truth) > 500 and abs(len(rows) - len(truth)) <= 1  # done at the same step, give or take its report
    assert max(math.dist((r["x"], r["y"], r["z"]), row[1:4]) for r, row in zip(rows, truth)) < 0.001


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


def test_a_stage_that_began_one_pose_late_is_replayed_from_there():
    """A process routed after the first sample went out answers from the second: replay starts that
    stage where its recorded outputs start, and then recomputes exactly what flew."""
    import math

    from apps.cli.replay_cmd import replay
    from blimp_core.base import config
    from blimp_core.gnc.chain import Starts, difference

    deployment = config.load("deploy/sim.toml", [])
    poses = [Pose(seq=k, stamp=0.01 * k, x=0.02 * math.sin(0.03 * k), y=0.01 * k / 300, z=1.5 + 0.002 * k / 30,
                  qx=0.0, qy=0.0, qz=0.0, qw=1.0, valid=True) for k in range(300)]

    flew = replay(deployment, poses[1:], [])  # the estimator's subscription missed pose 0
    assert len(flew) == 299
    recorded_alt, recorded_planar = [a for a, _ in flew.values()], [p for _, p in flew.values()]
    late = Starts(estimator=1, sequencer=1, altitude=1, planar=1)
    assert difference(recorded_alt, recorded_planar, replay(deployment, poses, [], late)).differing == 0
    from_zero = difference(recorded_alt, recorded_planar, replay(deployment, poses, []))
    assert from_zero.differing > 0 and from_zero.missing == 1  # what the replay said before it knew the starts


def test_a_run_without_sample_logs_is_refused(flown, tmp_path):
    (tmp_path / "launch.json").write_text((flown / "launch.json").read_text())
    result = blimp("replay", str(tmp_path))
    assert result.returncode == 1 and "no sample log of pose" in result.stderr
    result = blimp("replay", str(tmp_path / "nowhere"))
    assert result.returncode == 2 and "not a run directory" in result.stderr
