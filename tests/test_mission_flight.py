"""Missions, the sequencer, and the composed 3D flights of 5.5 on the 6-DOF plant (from the CSV)."""

from __future__ import annotations

from dataclasses import replace

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apps.cli.inprocess import run_flight
from blimp_core.gnc.flight import FreshChain, YawUnwrapper, mix_motors, yaw_from_quaternion
from blimp_core.gnc.mission import MissionError, Volume, load_mission, parse_mission
from blimp_core.gnc.sequencer import Sequencer
from blimp_core.analysis.scenarios import read_csv, write_csv
from blimp_core.analysis.scenario_files import FLIGHT_COLUMNS, MISSIONS, NAMED, load_scenario_file
from blimp_core.models.sixdof import quaternion_from_euler
from conftest import ROOT, blimp

ROOM = Volume((-3.0, -3.0, 0.0), (3.0, 3.0, 3.5), 0.3)


def mission_text(waypoints: str) -> dict:
    import tomllib

    return tomllib.loads('[mission]\nname = "m"\n' + waypoints)


@pytest.mark.parametrize("waypoints, message", [
    ('[[waypoint]]\nname = "A"\nposition = [1.0, 2.0]\n', "waypoint A: position needs 3 coordinates [s, r, z] in m, got 2"),
    ('[[waypoint]]\nname = "B"\n', "waypoint B: position needs 3 coordinates [s, r, z] in m, got nothing"),
    ('[[waypoint]]\nname = "C"\nposition = [0, 0, 1]\nthreshold = 0\n', "waypoint C: threshold must be > 0"),
    ('[[waypoint]]\nname = "D"\nposition = [0, 0, 3.4]\n', "waypoint D: z = 3.4 m is outside the flight volume [0.3, 3.2]"),
    ('[[waypoint]]\nname = "E"\nposition = [0, "x", 1]\n', "waypoint E position: expected a number"),
    ('[[waypoint]]\nname = "F"\nposition = [0, 0, 1]\nhieght = 2\n', "waypoint F: unknown key 'hieght'"),
    ('', "needs at least one [[waypoint]]"),
])
def test_bad_missions_are_refused_naming_the_waypoint(waypoints, message):
    with pytest.raises(MissionError) as info:
        parse_mission(mission_text(waypoints), ROOM)
    assert message in str(info.value)


def test_shipped_missions_load():
    for name in ("waypoints", "waypoints-exact", "hold", "patrol"):
        mission = load_mission(MISSIONS / f"{name}.toml", ROOM)
        assert mission.waypoints
    wps = load_mission(MISSIONS / "waypoints.toml", ROOM).waypoints
    assert [w.name for w in wps] == ["W1", "W2", "W3", "W4", "W5", "W6"]
    assert wps[1].position == (0.30, 0.0, 3.10) and all(w.threshold == 0.10 for w in wps)


@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-1, 5)), min_size=1, max_size=30))
@settings(max_examples=60, deadline=None)
def test_no_set_point_outside_the_volume(positions):
    """Whatever the blimp does (here: wherever it is measured), and whatever an operator asks,
    the sequencer's references stay inside the flight volume."""
    seq = Sequencer(load_mission(MISSIONS / "patrol.toml", ROOM), ROOM)
    seq.start(0.0, ROOM.clamp(positions[0]))
    for k, q in enumerate(positions):
        t = 3.0 * k
        ref = seq.step(t, q, 0.0)
        if ref.mode != "off":
            assert ROOM.problem((ref.s, ref.r, ref.z)) is None, (ref, q)
        if k % 7 == 3:
            target = (q[0], q[1], q[2])
            if ROOM.problem(target):
                with pytest.raises(MissionError, match="outside the flight volume"):
                    seq.goto(t, ROOM.clamp(q), target)
            else:
                seq.goto(t, ROOM.clamp(q), target)


def test_sequencer_states_and_operator_commands():
    seq = Sequencer(load_mission(MISSIONS / "waypoints.toml", ROOM), ROOM)
    assert seq.step(0.0, (0, 0, 1.5), 0.0).mode == "off" and seq.state == "idle"
    seq.start(0.0, (0.05, 0.0, 1.5))
    assert seq.state == "goto" and seq.waypoint.name == "W1"
    ref = seq.step(100.0, (0.30, 0.0, 1.80), 0.0)  # arrived at W1 (no yaw): hold 0 s, then W2
    assert seq.arrivals[0].waypoint == "W1" and seq.waypoint.name == "W2" and ref.mode == "position"
    seq.hold_here(101.0, (0.3, 0.0, 2.0))
    assert seq.state == "hold"
    seq.land(102.0, (0.3, 0.0, 2.0))
    ref = seq.step(103.0, (0.3, 0.0, 2.0), 0.0)  # down at [flight] land_speed, fed forward
    assert (ref.s, ref.r, ref.z, ref.z_dot) == pytest.approx((0.3, 0.0, 1.9, -0.1))
    assert seq.step(200.0, (0.3, 0.0, 1.0), 0.0).z == 0.0  # to the floor, then held there
    assert seq.step(201.0, (0.3, 0.0, 0.02), 0.0).mode == "off" and seq.state == "done"  # touchdown: motors off
    seq.abort()
    assert seq.step(202.0, (0.3, 0.0, 0.33), 0.0).mode == "off"


def test_the_operators_hold_holds_where_the_blimp_is_and_start_carries_on():
    """`blimp mission hold` during the flight to W2 flew on to W3 four seconds later (the hold kept
    the mission's waypoint, whose 0 s hold had passed) and overwrote W1's left_at. Now: held where Q was,
    as long as it takes; start goes on to W2; an operator goto and start the same; a hold with nothing
    flying is refused, naming why."""
    seq = Sequencer(load_mission(MISSIONS / "waypoints.toml", ROOM), ROOM)
    with pytest.raises(MissionError, match="not started"):
        seq.hold_here(0.0, (0.0, 0.0, 1.5))
    seq.start(0.0, (0.05, 0.0, 1.5))
    seq.step(100.0, (0.30, 0.0, 1.80), 0.0)  # W1 reached and left: flying to W2
    left = seq.arrivals[0].left_at
    here = (0.31, 0.01, 2.2)
    seq.hold_here(101.0, here)
    for k in range(1, 200):  # 100 s later, still held there, W1 untouched, no new arrival
        ref = seq.step(101.0 + 0.5 * k, here, 0.2, (0.0, 0.0))
        assert seq.state == "hold" and seq.waypoint is None and (ref.s, ref.r, ref.z) == here, (k, ref)
    assert [a.waypoint for a in seq.arrivals] == ["W1"] and seq.arrivals[0].left_at == left
    assert seq.target == here and "holding (operator)" in seq.message
    seq.carry_on(200.0, here)  # start: on to W2, as before the hold
    assert seq.state == "goto" and seq.waypoint.name == "W2" and seq.target == seq.waypoint.position
    seq.step(300.0, (0.30, 0.0, 3.10), 0.0)  # W2 reached
    assert [a.waypoint for a in seq.arrivals] == ["W1", "W2"]
    # a hold after arriving (aligning at W3): carry_on flies to W3 again, its first arrival kept
    seq.step(400.0, (1.30, 0.0, 3.10), 1.0)
    assert seq.state == "align_yaw" and seq.arrivals[-1].waypoint == "W3"
    first = seq.arrivals[-1].time
    seq.hold_here(401.0, (1.25, 0.0, 3.1))
    seq.carry_on(402.0, (1.25, 0.0, 3.1))
    assert seq.waypoint.name == "W3"
    seq.step(450.0, (1.30, 0.0, 3.10), 1.0)
    assert [a.waypoint for a in seq.arrivals] == ["W1", "W2", "W3"] and seq.arrivals[-1].time == first
    # an operator goto, then start: on to the waypoint it interrupted
    seq.goto(460.0, (1.3, 0.0, 3.1), (0.5, 0.5, 2.0))
    assert seq.waypoint is None and seq.target == (0.5, 0.5, 2.0) and "goto (0.50, 0.50, 2.00)" in seq.message
    seq.carry_on(470.0, (0.5, 0.5, 2.0))
    assert seq.waypoint.name == "W3"
    seq.abort()
    with pytest.raises(MissionError, match="aborted"):
        seq.hold_here(480.0, (0.5, 0.5, 2.0))


def test_a_restarted_sequencer_resumes_from_its_arrivals():
    first = Sequencer(load_mission(MISSIONS / "waypoints.toml", ROOM), ROOM)
    first.start(0.0, (0.05, 0.0, 1.5))
    first.step(100.0, (0.30, 0.0, 1.80), 0.0)  # W1 reached and left: flying to W2
    assert first.waypoint.name == "W2" and first.arrivals[0].left_at == 100.0
    again = Sequencer(first.mission, ROOM)
    again.resume(120.0, (0.4, 0.1, 1.9), list(first.arrivals), completed=False)
    assert again.state == "goto" and again.waypoint.name == "W2" and [a.waypoint for a in again.arrivals] == ["W1"]
    assert again.target == again.waypoint.position
    # reached but not yet left (holding, aligning): that waypoint is flown to again, its arrival dropped
    held = Sequencer(first.mission, ROOM)
    held.resume(0.0, (0.0, 0.0, 1.5), [*first.arrivals, type(first.arrivals[0])("W2", 130.0, 0.05)], False)
    assert held.waypoint.name == "W2" and len(held.arrivals) == 1
    done = Sequencer(first.mission, ROOM)
    done.resume(0.0, (0.0, 0.0, 1.5), list(first.arrivals), completed=True)
    assert done.completed and done.step(1.0, (0.0, 0.0, 1.5), 0.0).mode == "position"
    fresh = Sequencer(first.mission, ROOM)
    fresh.resume(0.0, (0.05, 0.0, 1.5), [], completed=False)  # nothing reached: the mission from its start
    assert fresh.waypoint.name == "W1"


def test_progress_file_read_back_by_a_restarted_sequencer(tmp_path):
    import json

    from apps.sequencer import earlier_progress

    seq = Sequencer(load_mission(MISSIONS / "waypoints.toml", ROOM), ROOM)
    path = tmp_path / "mission-v1.json"
    arrival = {"waypoint": "W1", "time": 5.0, "error": 0.09, "left_at": 5.0, "yaw_when_left": 0.0,
               "target": [0.3, 0.0, 1.8]}
    path.write_text(json.dumps({"mission": "waypoints", "state": "goto", "completed": False, "arrivals": [arrival],
                                "waypoints": []}))
    arrivals, completed = earlier_progress(path, seq)
    assert [a.waypoint for a in arrivals] == ["W1"] and arrivals[0].target == (0.3, 0.0, 1.8) and not completed
    # never started (an operator's start pending), another mission, no file: nothing to carry on
    path.write_text(json.dumps({"mission": "waypoints", "state": "idle", "completed": False, "arrivals": []}))
    assert earlier_progress(path, seq) is None
    path.write_text(json.dumps({"mission": "patrol", "state": "goto", "completed": False, "arrivals": []}))
    assert earlier_progress(path, seq) is None and earlier_progress(tmp_path / "none.json", seq) is None
    path.write_text("{")
    with pytest.raises(SystemExit, match="not a progress file"):
        earlier_progress(path, seq)


def test_fresh_chain_restarts_after_a_gap_and_while_suspended():
    made = []
    chain = FreshChain(lambda: made.append(object()) or made[-1], max_age=0.25)
    a = chain.get(0.0, 1.0)
    assert chain.get(0.2, 1.2) is a  # a young prediction: the same chain
    assert chain.get(0.3, 1.3) is None  # too old: not flown on
    b = chain.get(0.0, 1.31)
    assert b is not a
    assert chain.get(0.0, 2.0) is not b and len(made) == 3  # 0.69 s without a state: afresh
    chain.follows("hold")
    assert chain.get(0.0, 2.01) is made[-1]  # a hold keeps the chain
    chain.follows("zero")
    assert chain.get(0.0, 2.02) is None and chain.chain is None
    chain.follows("armed")
    assert chain.get(0.0, 2.03) is made[-1] and len(made) == 4


def test_mixing_and_yaw_helpers():
    assert mix_motors(120, 300, -50) == (-50, 120, 300, 120)  # (M1 = u_right, M2 = u_z, M3 = u_left, M4 = u_z)
    assert yaw_from_quaternion(*quaternion_from_euler(0.1, -0.05, 2.5)) == pytest.approx(2.5)
    unwrap = YawUnwrapper()
    assert [round(unwrap(a), 3) for a in (3.0, -3.1, -2.9, 3.1)] == [3.0, 3.183, 3.383, 3.1]


PUSH_SWEEP = ROOT / "scenarios/push-sweep.toml"


@pytest.fixture(scope="module")
def flown():
    """The waypoints in-process (the stack's own nodes in one process), held on for 85 s: the waypoints
    flight is this one up to the step the mission is done (the flight stops there, and a flight depends
    only on its past)."""
    rows, seq = run_flight(replace(NAMED["waypoints"], stop_when_done=False, duration=85.0))
    last = len(load_mission(MISSIONS / "waypoints.toml", ROOM).waypoints) - 1
    flying_last = next(i for i, r in enumerate(rows) if r["waypoint"] == last)
    end = next(i for i in range(flying_last, len(rows)) if rows[i]["waypoint"] == -1)  # done: no waypoint
    return {"held": (rows, seq), "waypoints": (rows[:end + 1], seq)}


@pytest.fixture(scope="module")
def flown_long():
    """The 150 s hold of 5.5 and the square of turns, at once on both cores."""
    from apps.cli.parallel import call, in_parallel

    flights = {"hold": NAMED["hold"], "turns": load_scenario_file(ROOT / "scenarios/turns.toml")}
    return dict(zip(flights, in_parallel(call, [(run_flight, spec) for spec in flights.values()])))


@pytest.fixture(scope="module")
def pushed():
    """The push sweep's eight directions (scenarios/push-sweep.toml), one flight each, at once on both cores."""
    from apps.cli.inprocess import push_flight
    from apps.cli.parallel import call, in_parallel

    sweep = load_scenario_file(PUSH_SWEEP)
    return in_parallel(call, [(push_flight, sweep, 360.0 * i / sweep.push_directions)
                              for i in range(sweep.push_directions)])


def flight_csv(tmp_path, flown, name):
    rows, seq = flown[name]
    path = tmp_path / f"{name}.csv"
    write_csv(rows, path, FLIGHT_COLUMNS)
    return read_csv(path), seq


def test_waypoints_flight(tmp_path, flown):
    """5.5: from rest at (0, 0, 1.50) m, W1..W6 in order with a 10 cm threshold, on the 6-DOF plant
    with 1 mm mocap noise; Q checked from the true pose (the CSV's s, r, z)."""
    data, seq = flight_csv(tmp_path, flown, "waypoints")
    mission = load_mission(MISSIONS / "waypoints.toml", ROOM)
    assert seq.completed
    assert [a.waypoint for a in seq.arrivals] == ["W1", "W2", "W3", "W4", "W5", "W6"]
    for arrival, wp in zip(seq.arrivals, mission.waypoints):
        k = int(np.searchsorted(data["t"], arrival.time))
        true_q = (data["s"][k], data["r"][k], data["z"][k])
        assert math.dist(true_q, wp.position) <= wp.threshold, wp.name
        if wp.yaw is not None:
            assert abs(math.remainder(arrival.yaw_when_left - wp.yaw, 2 * math.pi)) <= mission.yaw_tolerance
    assert seq.arrivals[-1].time < 120.0
    assert list(np.unique(data["waypoint"][data["waypoint"] >= 0]).astype(int)) == [0, 1, 2, 3, 4, 5]
    # The W6 alignment took 24.8 s (the turn cut off at every wander of Q, with no thrust) and
    # the mission 80.6 s; gated on the body centre, with thrust holding it, 3.8 s and 59.7 s
    # done once the reference has come to rest at W6 (continuous to the end): 63.4 s
    w6 = seq.arrivals[-1]
    assert w6.left_at - w6.time <= 5.0 and data["t"][-1] <= 64.0
    # the spin command's step-to-step change (rms) was 145 (1 mm of mocap noise through the Q law's division
    # by q b_psi); with the motors mixed in thrust and the spin's 0.05 s lag, 33; the goal: 3x lower
    assert np.sqrt(np.mean(np.diff(data["v"]) ** 2)) <= 145.1 / 3


def test_the_waypoints_are_tracked_while_the_reference_moves(flown):
    """The altitude follows the moving reference (the set point's rate and acceleration fed through the
    model, altitude.reference_command; the legs continuous with their rate): |z - z_ref| of the true
    altitude RMS <= 2 cm and largest <= 5 cm over the waypoints (without either: 7.7 and 14.4 cm), the
    planar |Q - Q_ref| largest no worse than its 8.5 cm."""
    rows, seq = flown["waypoints"]
    flying = [r for r in rows if not r["stale"] and not math.isnan(r["z_ref"])]
    z = np.array([r["z"] - r["z_ref"] for r in flying])
    q = np.array([math.hypot(r["s"] - r["s_ref"], r["r"] - r["r_ref"]) for r in flying])
    assert seq.completed and len(flying) > 0.95 * len(rows)
    assert np.sqrt(np.mean(z ** 2)) <= 0.02 and np.max(np.abs(z)) <= 0.05, (np.sqrt(np.mean(z ** 2)), np.abs(z).max())
    assert np.max(q) <= 0.085, np.max(q)


def test_each_leg_starts_where_the_reference_came_to_rest():
    """An arrival inside the threshold while the reference still moves: the sequencer goes on to the next
    waypoint, and the reference flies its leg on to rest at the waypoint, then the next leg from there, so
    its position and rate are continuous (a leg from the measured Q at rest would drop the rate from
    ~8 cm/s to 0 at each arrival)."""
    mission = parse_mission(mission_text('speed = 0.08\n[[waypoint]]\nname = "A"\nposition = [0.0, 0.0, 2.0]\n'
                                         '[[waypoint]]\nname = "B"\nposition = [1.0, 0.0, 2.5]\n'), ROOM)
    seq = Sequencer(mission, ROOM)
    seq.start(0.0, (0.0, 0.0, 1.0))
    refs, q = [], (0.0, 0.0, 1.0)
    for k in range(6000):
        t = k * 0.01
        ref = seq.step(t, q, 0.0)
        refs.append((t, ref.z, ref.z_dot, ref.s_dot))
        q = (ref.s, ref.r, ref.z - 0.05 * ref.z_dot / 0.08)  # 5 cm behind on the climb: arrives early
        if seq.completed:
            break
    assert [a.waypoint for a in seq.arrivals] == ["A", "B"] and seq.completed
    refs = np.array(refs)
    assert np.max(np.abs(np.diff(refs[:, 1]))) < 0.002  # no jump of the position (1.5 mm per step at most)
    assert np.max(np.abs(np.diff(refs[:, 2]))) < 0.001 and np.max(np.abs(np.diff(refs[:, 3]))) < 0.001
    assert seq.arrivals[0].left_at < 12.5  # left A early; the reference reached A at its leg's end, 12.5 s
    at_end = refs[np.searchsorted(refs[:, 0], 12.5)]
    assert at_end[1] == pytest.approx(2.0, abs=1e-6) and abs(at_end[2]) < 1e-3


def test_the_heading_is_held_once_the_mission_is_done(flown):
    """The mission done, the last point held with its heading (W6's yaw): it drifted 1 rad in 20 s; now it
    stays within 0.12 rad of the yaw for 20 s (left within the alignment's tolerance, 0.1, it swings
    0.02 further before it turns back) and closes on it."""
    rows, seq = flown["held"]
    done = next(a.left_at for a in seq.arrivals if a.waypoint == "W6")
    psi = np.array([r["psi"] for r in rows if done <= r["t"] <= done + 20.0])
    assert seq.completed and np.max(np.abs(psi + 1.5708)) <= 0.12 and abs(psi[-1] + 1.5708) < 0.05


@pytest.mark.system  # minutes of simulated flight
def test_hold_flight_with_buoyancy_and_pushes(tmp_path, flown_long):
    """5.5 first test: hold (0.60, -0.50, 3.00) m, lighter than air, pushed at 50 s and 110 s."""
    data, _ = flight_csv(tmp_path, flown_long, "hold")
    t = data["t"]
    err = np.sqrt((data["s"] - 0.6) ** 2 + (data["r"] + 0.5) ** 2 + (data["z"] - 3.0) ** 2)
    assert t[np.argmax(err < 0.10)] <= 20.0
    assert np.all(err[(t >= 20.0) & (t < 50.0)] < 0.10)
    for push in (50.0, 110.0):  # pushed off (or not), and back within 10 cm for good within 20 s
        outside = t[(t > push) & (t < push + 40.0) & (err >= 0.10)]
        assert outside.size == 0 or outside.max() < push + 20.0, push
    assert np.all(np.abs(data["z"][t >= 30.0] - 3.0) < 0.05)  # altitude held against the excess lift
    assert np.mean(data["u_z"][t >= 30.0]) < 0  # pushing down: the buoyancy excess is compensated


def test_scenario_command_flies_a_3d_scenario(tmp_path):
    result = blimp("scenario", "waypoints", "--csv", str(tmp_path / "w.csv"), timeout=180)
    assert result.returncode == 0, result.stderr
    assert "waypoints visited [1, 2, 3, 4, 5, 6]" in result.stdout
    assert (tmp_path / "w.csv").read_text().splitlines()[0] == ",".join(FLIGHT_COLUMNS)


def test_flight_and_planar_scenario_files(tmp_path):
    flight = tmp_path / "short.toml"
    flight.write_text('[scenario]\nkind = "flight"\nmission = "hold.toml"\nstart = [0.5, -0.5, 2.9, 0.0]\n'
                      'duration = 15.0\n[disturbance]\nbuoyancy = [{type = "constant", value = 0.005}]\n')
    result = blimp("scenario", "--file", str(flight), timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("short: 15.0 s simulated; waypoints visited [1]")
    planar = tmp_path / "p.toml"
    planar.write_text('[scenario]\nkind = "planar"\ntarget = [1.0, -1.0]\nduration = 120.0\n'
                      '[disturbance]\nd_x = [{type = "constant", value = 0.01}]\n')
    result = blimp("scenario", "--file", str(planar), timeout=120)
    assert result.returncode == 0, result.stderr
    worst_cm = float(result.stdout.split("last 50 s: ")[1].split(" cm")[0])
    assert worst_cm < 5.0
    planar.write_text('[scenario]\nkind = "planar"\nz_ref = 1.0\n')
    result = blimp("scenario", "--file", str(planar), timeout=60)
    assert result.returncode == 2 and "unknown key 'z_ref' for kind 'planar'" in result.stderr


def test_flight_volume_from_the_deployment():
    from blimp_core.base import config

    dep = config.load(ROOT / "deploy/demo.toml", ["flight.volume_max=[2.0, 2.0, 2.5]"])
    room = Volume.from_section(dep["flight"])
    assert room.problem((0.0, 0.0, 2.3)) and room.problem((0.0, 0.0, 2.1)) is None
    with pytest.raises(MissionError, match="min < max"):
        Volume.from_section({"volume_min": [0, 0, 3], "volume_max": [1, 1, 2], "margin": 0.1})


def test_controller_gains_come_from_the_deployment():
    from blimp_core.base import config
    from blimp_core.gnc.flight import V2_ALTITUDE_GAINS, disturbance_scaled, gains_from_config

    dep = config.load(ROOT / "deploy/sim.toml")
    altitude, planar = gains_from_config(dep["controllers"], "v2")
    # the d_z differentiator's speed from the mocap's 1 mm at 100 Hz (noise-aware altitude): 0.4
    assert altitude == disturbance_scaled(V2_ALTITUDE_GAINS, 0.4) and (planar.K_p, planar.K_d) == (0.1, 0.7)
    dep = config.load(ROOT / "deploy/sim.toml", ["controllers.altitude_K=[33.2, 154.0]", "controllers.planar_Kp=0.2"])
    altitude, planar = gains_from_config(dep["controllers"], "v2")
    assert altitude.K == (33.2, 154.0) and planar.K_p == 0.2
    proto, _ = gains_from_config(config.load(ROOT / "deploy/sim.toml")["controllers"], "prototype")
    assert proto.K == (33.2, 154.0)  # the thesis's (3.36), per m


def test_the_push_sweep_scenario_file(tmp_path):
    """scenarios/push-sweep.toml: 8 directions of 0.1 N for 0.5 s at 50 s on `hold` (with its excess lift);
    `blimp scenario --file` prints one row per direction and the worst (here a copy with 2 directions,
    pushed at 10 s of a 12 s flight: what is printed is under test, the recovery is the test above)."""
    spec = load_scenario_file(PUSH_SWEEP)
    assert (spec.push, spec.push_time, spec.push_duration, spec.push_directions) == (0.1, 50.0, 0.5, 8)
    assert spec.mission == "hold.toml" and "buoyancy" in spec.disturbances
    two = tmp_path / "push-sweep.toml"
    two.write_text(PUSH_SWEEP.read_text().replace("push_directions = 8", "push_directions = 2")
                   .replace("duration = 100.0", "duration = 12.0").replace("push_time = 50.0", "push_time = 10.0"))
    result = blimp("scenario", "--file", str(two), timeout=120)
    assert result.returncode == 0, result.stderr
    rows = [line.split() for line in result.stdout.splitlines() if line.strip()[:1].isdigit()]
    assert [float(r[0]) for r in rows] == [0.0, 180.0] and "worst" in result.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text(PUSH_SWEEP.read_text().replace("push_directions = 8", "push_directions = 0.5"))
    result = blimp("scenario", "--file", str(bad))
    assert result.returncode == 2 and "push_directions" in result.stderr


@pytest.mark.system  # eight flights of 60 s: minutes of CPU, not the fast tier's
def test_a_push_from_any_direction_is_recovered_within_25_cm_and_10_s(pushed):
    """The push sweep (scenarios/push-sweep.toml): 0.5 s of push from eight directions, one flight each
    (`blimp scenario --file` flies them so too). With the motors mixed in thrust and the return mode:
    worst peak 22.2 cm (goal 25), back within 10 cm for good by 9.3 s (goal 10), the heading within
    1.14 rad of where it was (goal < pi/2)."""
    results = pushed
    assert [r.degrees for r in results] == [45.0 * i for i in range(8)]
    missed = [r for r in results if not (r.peak <= 0.25 and r.back_after <= 10.0 and r.heading_excursion < math.pi / 2)]
    assert missed == [], missed


@pytest.mark.system  # minutes of simulated flight
def test_a_square_with_a_90_degree_turn_at_each_corner(flown_long):
    """scenarios/turns.toml (deploy/missions/turns.toml): each corner reached heading along its leg and
    turned by 90 degrees to the next. With Q brought back to W (the Q law) the centre stood 7 cm from C*,
    outside the turn's gate for good (stuck at A); brought back to C* each turn takes 1.8-2.3 s, but B's
    5.1 s: it arrives with the reference still 8 cm short and moving, and the return turns it past the
    heading and back."""
    rows, seq = flown_long["turns"]
    mission = load_mission(MISSIONS / "turns.toml", ROOM)
    assert seq.completed and [a.waypoint for a in seq.arrivals] == ["A", "B", "C", "D"]
    for arrival, wp in zip(seq.arrivals, mission.waypoints):
        assert arrival.left_at - arrival.time <= 5.5, wp.name
        assert abs(math.remainder(arrival.yaw_when_left - wp.yaw, 2 * math.pi)) <= mission.yaw_tolerance
    assert rows[-1]["t"] <= 45.0


@pytest.mark.system  # minutes of simulated flight
def test_the_quiet_hold_wanders_under_2_cm(flown_long):
    """Holding P before the first push (30-50 s), Q's rms distance from P was 3.9 cm (5.5's
    alternation: the yaw hold, without thrust, took over within 3 cm and let Q sit there); the Q law
    holding the point (its heading free, a push answered by a return) keeps it at 0.87 cm (the hold
    flight's first 50 s: the flight is deterministic, so they are those of a 50 s flight)."""
    rows, _ = flown_long["hold"]
    quiet = [math.hypot(r["s"] - 0.6, r["r"] + 0.5) for r in rows if 30.0 <= r["t"] <= 50.0]
    assert math.sqrt(np.mean(np.square(quiet))) <= 0.02


def test_an_experiment_is_given_the_time_it_needs():
    """[sim] duration (300 s) ended a heavier blimp's altitude steps before their last brake, and
    the V2's forward experiment took 297 of its 300 s; `blimp experiment` now gives the simulation a bound
    from the experiment's own runs (the first leg home, then each run with braking, leg and settle)."""
    from blimp_core.analysis.experiments import MAX_WAIT, RUN_OVERHEAD, plan, time_needed

    for kind in ("altitude-steps", "forward", "spin"):
        runs = plan(kind, u_max=1000)
        needed = time_needed(runs, settle=8.0)
        assert needed == RUN_OVERHEAD + sum(RUN_OVERHEAD + 8.0 + r.duration + r.coast for r in runs)
        assert needed > 300.0 + len(runs) * MAX_WAIT, kind  # room beyond what the V2 used (297 s of 300)
    assert time_needed(plan("altitude-steps", [300, -300]), settle=8.0) == 224.0


@pytest.mark.parametrize("name", ["short-waypoints", "altitude-1", "tracking"])
def test_the_flight_is_the_one_recorded_before_the_refactors(name, tmp_path):
    """The in-process flights (the 6-DOF plant under the whole chain, the altitude scenario of
    Figure 3.10, the planar tracking of Chapter 4) byte for byte as tests/golden recorded them before
    the refactors of the node graph (tests/golden.py)."""
    from golden import GOLDEN, assert_same_rows

    from apps.cli.inprocess import run_scenario as run

    spec = replace(NAMED["waypoints"], mission=str(GOLDEN / "short.toml")) if name == "short-waypoints" else NAMED[name]
    rows, columns = run(spec)
    write_csv(rows, tmp_path / "rows.csv", columns)
    assert len(rows) > 500
    assert_same_rows((tmp_path / "rows.csv").read_text(), f"in-process-{name}")


def test_the_graph_in_one_process_flies_the_flight_of_the_processes():
    """The deployment's graph of nodes in one process (apps/cli/inprocess.py: the simulator and the
    chain's own nodes on the in-process bus) flies the flight the seven processes flew when
    tests/golden/short-flight.json was recorded: truth.csv byte for byte (every pose answered within its step:
    fly raises otherwise)."""
    from golden import GOLDEN, assert_same_truth

    from apps.cli.inprocess import fly
    from blimp_core.base import config as configmod

    deployment = configmod.load(ROOT / "deploy" / "sim.toml", [f'sequencer.mission="{GOLDEN / "short.toml"}"'])
    flight = fly(deployment)
    assert flight.sequencer.completed
    assert len(flight.rows) > 500 and flight.simulator.figures.steps == len(flight.rows)
    assert_same_truth(flight.truth_csv(), "short-flight")


def test_a_pipelined_flight_drives_each_command_three_steps_later_and_completes_the_waypoints():
    """[sim] loop_delay = 0.03 (the V2's OptiTrack-radio loop, thesis 3.5) in one process:
    the frame answering pose k drives the motors at step k + 3 (the vertical motors M2, M4 of each truth
    row are the u_z the chain answered three steps before), the first three steps drive nothing, the
    waypoints complete with the delay unmodelled."""
    from apps.cli.inprocess import fly
    from blimp_core.base import config as configmod

    flight = fly(configmod.load(ROOT / "deploy" / "sim.toml", ["sim.loop_delay=0.03"]))
    assert flight.sequencer.completed and [a.waypoint for a in flight.sequencer.arrivals] == [f"W{i}" for i in range(1, 7)]
    assert flight.simulator.figures.loop_delay_steps == 3
    truth = flight.simulator.truth_rows(flight.simulator.vehicles[0])
    assert all(float(m) == 0.0 for row in truth[:3] for m in row[5:])
    driven = [(float(row[6]), float(row[8])) for row in truth[3:]]
    answered = [(r["u_z"], r["u_z"]) for r in flight.rows[:-3]]
    assert len(driven) == len(answered) and sum(d == a for d, a in zip(driven, answered)) >= 0.99 * len(driven)
    now = [(r["u_z"], r["u_z"]) for r in flight.rows[3:]]  # strict lockstep's pairing: not this flight's
    assert sum(d == a for d, a in zip(driven, now)) < 0.5 * len(driven)


def test_a_pipelined_deployment_says_what_it_needs():
    """loop_delay is a whole number of steps, in lockstep, with poses and frames on the bus."""
    from blimp_core.base import config as configmod

    for sets, said in ((["sim.loop_delay=0.025"], "whole number of steps"),
                       (["sim.loop_delay=0.03", "sim.lockstep=false"], "free-running"),
                       (["sim.loop_delay=0.03", 'sim.mocap="natnet"'], 'mocap = "zenoh"')):
        with pytest.raises(configmod.ConfigError, match=said):
            configmod.load(ROOT / "deploy" / "sim.toml", sets)
