"""The geofence on the hull, the landing, and the order of failsafes (blimp_core/gnc/fence.py, landing.py,
guard.py, failsafe.ORDER): the geometry against sampled hull surfaces, each guard act and each pair of
triggers that can conflict, and a push toward a wall flown on the 6-DOF plant."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from blimp_core.base import config as configmod
from blimp_core.gnc.failsafe import ORDER, TRIGGERS, Failsafe, FailsafeConfig, strongest
from blimp_core.gnc.fence import Fence, FenceError, Hull, fence_from_sections, polygon_walls
from blimp_core.gnc.guard import RETURN_CLEARANCE, Guard
from blimp_core.gnc.landing import STALL_TIME, Landing
from blimp_core.gnc.mission import MissionError, Volume, parse_mission
from blimp_core.gnc.sequencer import Sequencer
from blimp_core.gnc.planar import Q_DISTANCE, point_q
from blimp_core.models.params import V2_PHYSICAL

ROOT = Path(__file__).resolve().parents[1]
ROOM = Volume((-3.0, -3.0, 0.0), (3.0, 3.0, 3.5), 0.3)
A, B = V2_PHYSICAL.semi_axis_long, V2_PHYSICAL.semi_axis_short


def box_fence(hard_margin: float = 0.15) -> Fence:
    return fence_from_sections({"enabled": True, "polygon": [], "hull": [], "hard_margin": hard_margin},
                               {"volume_min": [-3.0, -3.0, 0.0], "volume_max": [3.0, 3.0, 3.5]}, V2_PHYSICAL)


def hull_points(centre, psi: float, n: int = 60) -> np.ndarray:
    """Points on the spheroid's surface: semi-axis A along the heading, B across and up."""
    u, v = np.meshgrid(np.linspace(0, np.pi, n), np.linspace(0, 2 * np.pi, n))
    body = np.stack([A * np.cos(u), B * np.sin(u) * np.cos(v), B * np.sin(u) * np.sin(v)], axis=-1).reshape(-1, 3)
    c, s = math.cos(psi), math.sin(psi)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return body @ rot.T + np.asarray(centre)


def brute_beyond(fence: Fence, centre, psi: float) -> float:
    pts = hull_points(centre, psi)
    return max(float(np.max(pts @ np.array([w.nx, w.ny, w.nz]) - w.d)) for w in fence.walls)


@pytest.mark.parametrize("psi", [0.0, 0.4, math.pi / 2, 2.5, -1.0])
def test_how_far_the_hull_is_beyond_the_walls_is_the_spheroid_s_own(psi):
    """beyond() against the largest n . p - d over points sampled on the hull's surface, near each wall."""
    fence = box_fence()
    for centre in [(2.6, 0.1, 1.5), (-2.7, 2.5, 1.0), (0.0, -2.9, 3.3), (0.0, 0.0, 1.5), (2.9, 2.9, 3.4)]:
        assert fence.beyond(centre, psi) == pytest.approx(brute_beyond(fence, centre, psi), abs=2e-3), centre


def test_a_clipped_set_point_fits_the_hull_at_every_heading_and_is_the_nearest():
    fence = box_fence()
    rng = np.random.default_rng(3)
    for q in rng.uniform([-4, -4, 0], [4, 4, 4.5], size=(200, 3)):
        clipped = fence.clip(tuple(q))
        for psi in np.linspace(-math.pi, math.pi, 25):
            assert fence.beyond_at_q(clipped, psi) <= 1e-9, (q, clipped, psi)
        assert fence.clip(clipped) == pytest.approx(clipped)  # idempotent
        limit = 3.0 - A - Q_DISTANCE  # a box: the clamp into the walls moved in by a + q, the ceiling by b
        assert clipped == pytest.approx((min(limit, max(-limit, q[0])), min(limit, max(-limit, q[1])),
                                         min(3.5 - B, q[2])))
    assert fence.clip((1.0, -0.5, 2.0)) == (1.0, -0.5, 2.0)  # inside: untouched


def test_a_polygon_fence_either_way_round_and_what_is_refused():
    square = [[-2, -2], [2, -2], [2, 2], [-2, 2]]
    walls = {(round(w.nx, 9), round(w.ny, 9), round(w.d, 9)) for w in polygon_walls(square)}
    assert walls == {(round(w.nx, 9), round(w.ny, 9), round(w.d, 9)) for w in polygon_walls(square[::-1])}
    assert walls == {(1.0, 0.0, 2.0), (-1.0, 0.0, 2.0), (0.0, 1.0, 2.0), (0.0, -1.0, 2.0)}  # outward, either way
    triangle = Fence((*polygon_walls([[0, 0], [4, 0], [0, 4]]),), Hull(A, B), 0.15)
    q = triangle.clip((3.0, 3.0, 1.0))  # beyond the hypotenuse: pulled back along its normal
    assert q[0] == pytest.approx(q[1]) and triangle.beyond_at_q(q, math.pi / 4) <= 1e-9
    assert sorted((round(x, 9) + 0.0, round(y, 9) + 0.0) for x, y in triangle.corners()) == [(0, 0), (0, 4), (4, 0)]
    with pytest.raises(FenceError, match="not convex"):
        polygon_walls([[0, 0], [4, 0], [1, 1], [0, 4]])
    with pytest.raises(FenceError, match="at least 3 corners"):
        polygon_walls([[0, 0], [1, 1]])
    with pytest.raises(FenceError, match="repeats"):
        polygon_walls([[0, 0], [0, 0], [1, 0], [0, 1]])
    with pytest.raises(FenceError, match="no room to fly"):
        fence_from_sections({"enabled": True, "polygon": [[0, 0], [1, 0], [1, 1], [0, 1]], "hull": [],
                             "hard_margin": 0.1}, {"volume_min": [0, 0, 0], "volume_max": [1, 1, 3]}, V2_PHYSICAL)
    with pytest.raises(FenceError, match="corner 2"):
        fence_from_sections({"enabled": True, "polygon": [[0, 0], [4, "x"], [0, 4]], "hull": [], "hard_margin": 0.1},
                            {"volume_min": [0, 0, 0], "volume_max": [4, 4, 3]}, V2_PHYSICAL)
    with pytest.raises(FenceError, match=r"hull \[0.2, 0.5\]"):
        fence_from_sections({"enabled": True, "polygon": [], "hull": [0.2, 0.5], "hard_margin": 0.1},
                            {"volume_min": [-3, -3, 0], "volume_max": [3, 3, 3]}, V2_PHYSICAL)


def test_a_deployment_names_its_fence_and_refuses_a_waypoint_that_puts_the_hull_in_a_wall(tmp_path):
    from blimp_core.gnc.chain import sequencer_stage

    mission = tmp_path / "near.toml"
    mission.write_text('[mission]\nname = "near"\n[[waypoint]]\nname = "N"\nposition = [2.6, 0.0, 1.5]\n')
    deployment = configmod.load(ROOT / "deploy" / "sim.toml", [f'sequencer.mission="{mission}"'])
    with pytest.raises(MissionError, match=r"waypoint N \[2.6, 0.0, 1.5\]: the hull would reach beyond the fence"
                                           r".*nearest point it fits at is \[2.42, 0.00, 1.50\]"):
        sequencer_stage(deployment)
    stage = sequencer_stage(configmod.load(ROOT / "deploy" / "sim.toml", [f'sequencer.mission="{mission}"',
                                                                          "fence.enabled=false"]))
    assert stage.guard.fence is None
    with pytest.raises(MissionError, match=r"\[fence\] polygon: not convex"):
        sequencer_stage(configmod.load(ROOT / "deploy" / "sim.toml", ["fence.polygon=[[0,0],[4,0],[1,1],[0,4]]"]))
    with pytest.raises(configmod.ConfigError, match=r"\[fence\] hard_action"):
        configmod.load(ROOT / "deploy" / "sim.toml", ['fence.hard_action="bounce"'])


# ---------------------------------------------------------------- the landing

def test_a_landing_descends_at_its_speed_and_ends_at_touchdown():
    landing = Landing(10.0, 2.0, (0.3, 0.0), floor=0.0, speed=0.1)
    assert landing.step(12.0, 1.85) == pytest.approx((1.8, -0.1)) and not landing.touched
    assert landing.step(40.0, 0.2) == (0.0, 0.0) and not landing.touched  # the reference down, the blimp not yet
    landing.step(41.0, 0.02)
    assert landing.touched


def test_a_landing_on_something_higher_ends_when_the_blimp_stops_going_down_and_not_while_it_climbs():
    climbing = Landing(0.0, 2.0, (0.0, 0.0), floor=0.0, speed=0.5)
    for k in range(1, 40):  # 0.1 s steps: still going up 4 s after the landing began, then down
        t = 0.1 * k
        climbing.step(t, 2.0 + 0.1 * t if t < 4.0 else 2.4 - 0.2 * (t - 4.0))
    assert not climbing.touched
    table = Landing(0.0, 2.0, (0.0, 0.0), floor=0.0, speed=0.5)
    t = 0.0
    while not table.touched and t < 20.0:  # resting on a table at 0.8 m once down there
        t += 0.1
        table.step(t, max(0.8, 2.0 - 0.5 * t))
    reference_down = 2.0 / 0.5
    assert table.touched and reference_down + STALL_TIME <= t <= reference_down + STALL_TIME + 0.2


# ---------------------------------------------------------------- the guard

MISSION = parse_mission({"mission": {"name": "m", "speed": 0.1},
                         "waypoint": [{"name": "A", "position": [1.0, 0.0, 1.5], "hold": 1e9}]}, ROOM)


def at_centre(x: float, y: float, z: float, psi: float = 0.0) -> tuple[float, float, float]:
    """Q of a hull whose centre is at (x, y, z) with heading psi."""
    return (*point_q(x, y, psi), z)


def flying_guard(hard_action: str = "land") -> Guard:
    seq = Sequencer(MISSION, ROOM)
    seq.start(0.0, (0.0, 0.0, 1.5))
    return Guard(seq, box_fence(), hard_action)


def test_a_hull_pushed_past_the_walls_is_flown_back_whatever_flew_then_the_mission_flies_again():
    guard = flying_guard()
    assert guard.step(1.0, at_centre(0.0, 0.0, 1.5), 0.0).mode == "position" and guard.flying == "mission"
    q_out = at_centre(3.0 - A + 0.05, 0.0, 1.5)  # the hull's nose 5 cm through the +x wall
    ref = guard.step(2.0, q_out, 0.0)
    assert guard.active == ("soft_fence",) and guard.flying == "fence"
    assert ref.mode == "position" and box_fence().beyond_at_q((ref.s, ref.r, ref.z), 0.0) <= -RETURN_CLEARANCE + 1e-9
    assert (ref.s_dot, ref.r_dot) == (0.0, 0.0)
    target = (ref.s, ref.r, ref.z)
    q_edge = at_centre(3.0 - A - RETURN_CLEARANCE / 2, 0.0, 1.5)  # inside, but not yet by the clearance
    ref = guard.step(3.0, q_edge, 0.0)
    assert guard.flying == "fence" and (ref.s, ref.r, ref.z) == target  # the point chosen at the onset
    ref = guard.step(4.0, at_centre(2.0, 0.0, 1.5), 0.0)
    assert guard.active == () and guard.flying == "mission" and ref.s < 2.0  # the mission's leg again
    assert [what for _, what in guard.events] == ["soft fence: returning inside", "back inside the fence"]


def test_an_operator_target_is_clipped_and_the_operator_is_who_flies():
    guard = flying_guard()
    guard.sequencer.goto(1.0, (0.0, 0.0, 1.5), (2.6, 0.0, 3.195))  # inside the volume, but the hull would not fit
    ref = guard.step(200.0, (0.0, 0.0, 1.5), 0.0)
    assert guard.flying == "operator" and (ref.s, ref.z) == pytest.approx((3.0 - A - Q_DISTANCE, 3.5 - B))


@pytest.mark.parametrize("action", ["land", "zero"])
def test_the_hard_fence_lands_inside_or_zeroes_and_stays_latched_until_arm(action):
    guard = flying_guard(action)
    q_far = at_centre(3.0 - A + 0.2, 0.0, 1.5)  # 20 cm through the wall: past the 15 cm hard fence
    ref = guard.step(2.0, q_far, 0.0)
    assert guard.latched == "hard_fence" and "hard_fence" in guard.active
    if action == "zero":
        assert ref.mode == "off" and guard.sequencer.state == "abort" and "hard fence" in guard.sequencer.message
    else:
        assert guard.sequencer.state == "land" and guard.flying == "fence"
        assert box_fence().beyond_at_q((ref.s, ref.r, 1.5), 0.0) < 0  # the landing's point is inside
        assert ref.z_dot == pytest.approx(-0.1)
    assert "latched by the hard fence" in guard.operator("goto") and guard.operator("estop") is None
    assert "still beyond the hard fence" in guard.arm(3.0, q_far, 0.0)
    assert guard.arm(4.0, at_centre(0.0, 0.0, 1.5), 0.0) is None and guard.latched is None
    assert guard.operator("start") is None


def test_a_low_battery_outside_the_soft_fence_lands_inside_the_fence():
    guard = flying_guard()
    q_out = at_centre(3.0 - A + 0.05, 0.0, 1.5)
    guard.step(1.0, q_out, 0.0)
    assert guard.flying == "fence"
    guard.battery = "low"
    ref = guard.step(2.0, q_out, 0.0)
    assert guard.sequencer.state == "land" and guard.flying == "battery" and "battery low" in guard.sequencer.message
    assert set(guard.active) == {"soft_fence", "battery_low"}
    assert box_fence().beyond_at_q((ref.s, ref.r, ref.z), 0.0) <= -RETURN_CLEARANCE + 1e-9  # landing inside
    t, z = 2.0, 1.5
    while guard.sequencer.state == "land":  # the landing's point holds while it goes down, never a return
        t, z = t + 1.0, max(0.0, z - 0.1)
        ref = guard.step(t, (ref.s, ref.r, z), 0.0)
        assert guard.flying in ("battery", "nobody")
    assert guard.sequencer.state == "done" and guard.sequencer.message == "landed (battery low)"


def test_a_critical_battery_lands_but_the_hard_fence_s_zero_wins_over_it():
    guard = flying_guard("zero")
    guard.battery = "critical"
    q_far = at_centre(3.0 - A + 0.2, 0.0, 1.5)
    ref = guard.step(1.0, q_far, 0.0)
    assert strongest(guard.active) == "hard_fence" and ref.mode == "off" and guard.sequencer.state == "abort"
    guard = flying_guard("zero")
    guard.battery = "critical"
    guard.step(1.0, at_centre(0.0, 0.0, 1.5), 0.0)
    assert guard.sequencer.state == "land" and guard.sequencer.message == "landing (battery critical)"


def test_an_estop_beats_every_trigger_of_the_motors_and_holds_through_their_clearing():
    machine = Failsafe(FailsafeConfig(hold_time=0.5))
    machine.on_command(0.0, pose_age=0.0)
    machine.on_node("estimator", alive=False)
    assert machine.step(0.01) == "hold"  # a node lost: the last command held first
    machine.estop()
    assert machine.step(0.02) == "latched"
    machine.on_node("estimator", alive=True)
    machine.on_command(0.03, pose_age=0.0)
    assert machine.step(0.04) == "latched"  # cleared triggers do not lift an estop
    machine.arm()
    assert machine.step(0.05) == "armed"


def test_the_order_is_one_table_in_the_docs_and_covers_every_trigger():
    names = [rule.trigger for rule in ORDER]
    assert set(TRIGGERS) <= set(names) and len(names) == len(set(names))
    assert names[0] == "estop" and names.index("hard_fence") < names.index("battery_critical") \
        < names.index("soft_fence") and names.index("battery_low") < names.index("soft_fence")
    assert all(names.index(t) < names.index("hard_fence") for t in TRIGGERS)  # the data's faults first
    assert strongest({"soft_fence", "battery_low"}) == "battery_low" and strongest(set()) is None
    readme = (ROOT / "docs" / "faults.md").read_text()
    table = re.findall(r"^\| (\d+) \| `(\w+)` \| ([^|]+) \| ([^|]+) \|$", readme, re.M)
    assert [(int(i), t, by.strip(), what.strip()) for i, t, by, what in table] == \
        [(i + 1, r.trigger, r.by, r.action) for i, r in enumerate(ORDER)]


# ---------------------------------------------------------------- on the 6-DOF plant

def wall_flight(tmp_path: Path, push: float, push_at: float, end: float):
    """Hold Q with the hull's nose 0.30 m from the +x wall (heading 0), pushed toward it with `push` N for
    0.5 s: the in-process flight (the 6-DOF plant, the whole chain) and the fence it flew by."""
    from apps.cli import inprocess
    from blimp_core.models.disturbances import parse_disturbances
    from blimp_core.models.params import vehicle_params

    q_x = 3.0 - 0.30 - A + Q_DISTANCE
    mission = tmp_path / "wall.toml"
    mission.write_text(f'[mission]\nname = "wall"\n[[waypoint]]\nname = "P"\nposition = [{q_x}, 0.0, 1.5]\n'
                       'threshold = 0.10\nhold = 1e9\nyaw = 0.0\n')
    deployment = configmod.load(inprocess.SIM_CONFIG, [f"sim.start=[{q_x - Q_DISTANCE}, 0.0, 1.5, 0.0]",
                                                       f'sequencer.mission="{mission}"', f"sim.duration={end}"])
    fence = fence_from_sections(deployment["fence"], deployment["flight"],
                                vehicle_params(deployment["vehicle"]).physical)
    force = parse_disturbances({"force_x": [{"type": "impulse", "time": push_at, "value": push, "duration": 0.5}]})
    flight = inprocess.fly(deployment, disturbances={"v1": force}, duration=end, stop_when_done=False)
    beyond = np.array([fence.beyond((r["x"], r["y"], r["z"]), r["psi"]) for r in flight.rows])
    t = np.array([r["t"] for r in flight.rows])
    return flight, beyond, t


def test_a_push_toward_a_wall_keeps_the_hull_inside_the_soft_fence(tmp_path):
    """The issue's goal: 0.1 N for 0.5 s toward the wall while holding 0.3 m from it, the hull never more
    than 10 cm beyond the soft fence, on the 6-DOF plant (measured: it comes to 0.24 m from it)."""
    flight, beyond, t = wall_flight(tmp_path, 0.1, 12.0, 30.0)
    assert beyond[(t > 10.0) & (t < 12.0)].max() == pytest.approx(-0.30, abs=0.02)  # held 0.3 m from it
    assert beyond[t >= 12.0].max() <= 0.10
    assert beyond[t >= 12.0].max() > beyond[(t > 10.0) & (t < 12.0)].max() + 0.02  # the push moved it
    assert flight.sequencer.state == "hold"


@pytest.mark.system
def test_a_push_through_the_wall_is_returned_then_landed_inside_by_the_hard_fence(tmp_path):
    """0.4 N for 0.5 s: beyond the motors' authority to stop before the wall; the soft fence's return
    takes over first, the hard fence lands the blimp (latched), and it comes down inside the fence."""
    flight, beyond, t = wall_flight(tmp_path, 0.4, 12.0, 45.0)
    assert beyond[t >= 12.0].max() > 0.15  # past the hard fence
    assert flight.sequencer.state == "done" and flight.sequencer.message == "landed (hard fence)"
    assert beyond[-1] < 0.0 and flight.rows[-1]["z"] < 0.05  # down, inside
