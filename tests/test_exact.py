"""The dynamic-extension controller of 4.2.1.1 and its flat trajectories (blimp_core/gnc/exact.py,
flat_trajectory.py): each equation against the model it was derived from, the flatness claim in the
model itself, and the controller flown on the 6-DOF plant against the point-Q chain."""

import math
import re

import numpy as np
import pytest

from blimp_core.gnc.differentiators import homd
from blimp_core.gnc.exact import (FlatSample, YawRateObserver, centre_derivatives, delta_exact, disturbance_exact,
                                  error_gains, exact_control, flat_inputs, held_heading_reference, point_q_reference,
                                  theta_exact)
from blimp_core.gnc.flat_trajectory import FlatTrajectory, lemniscate, straight, through
from blimp_core.gnc.flight import YawGains, world_planar_model
from blimp_core.gnc.planar import point_q
from blimp_core.models.nominal import PlanarPlant, PlanarState
from blimp_core.models.params import V2_PLANAR

MODEL = world_planar_model(V2_PLANAR)


def test_the_error_gains_place_the_poles():
    for poles in ((-1.2,) * 4, (-0.5, -1.0, -1.5, -2.0), (-1 + 0.5j, -1 - 0.5j, -2.0, -3.0)):
        K0, K1, K2, K3 = error_gains(poles)
        assert [1.0, K3, K2, K1, K0] == pytest.approx(np.poly(poles).real)  # numpy's polynomial of the roots
        assert sorted(np.roots([1.0, K3, K2, K1, K0]).real) == pytest.approx(sorted(np.real(poles)), abs=1e-3)


def _model_rates(state, u_ddot, v, d):
    """(4.1) with u, u' as states (the dynamic extension): the state's derivative."""
    x, y, psi, xd, yd, pd, u, ud = state
    b, m = MODEL.b(u), MODEL
    return np.array([xd, yd, pd, math.cos(psi) * b * u + m.a_x * xd + d[0],
                     math.sin(psi) * b * u + m.a_y * yd + d[1], m.b_psi * v + m.a_psi * pd + d[2], ud, u_ddot])


def test_theta_delta_and_d_are_the_fourth_derivative_of_the_model():
    """(4.3) against the model it comes from: x'' of (4.1) along a solution, differentiated twice
    numerically, is Theta [u'', v] + Delta + D, for random states, inputs and constant disturbances."""
    rng = np.random.default_rng(5)
    b = MODEL.b_pos
    for _ in range(20):
        state = np.array([0.0, 0.0, rng.uniform(-3, 3), *rng.uniform(-0.2, 0.2, 2), rng.uniform(-0.5, 0.5),
                          rng.uniform(30, 300), rng.uniform(-50, 50)])
        u_ddot, v = rng.uniform(-200, 200), rng.uniform(-800, 800)
        d = rng.uniform(-0.02, 0.02, 3)
        h = 1e-3

        def accel(s):
            return _model_rates(s, u_ddot, v, d)[3:5]
        states = {0: state}
        for sign in (1, -1):  # RK4 a step forward and back
            s = state.copy()
            k1 = _model_rates(s, u_ddot, v, d)
            k2 = _model_rates(s + sign * h / 2 * k1, u_ddot, v, d)
            k3 = _model_rates(s + sign * h / 2 * k2, u_ddot, v, d)
            k4 = _model_rates(s + sign * h * k3, u_ddot, v, d)
            states[sign] = s + sign * h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        fourth = (accel(states[1]) - 2 * accel(states[0]) + accel(states[-1])) / h**2
        _, _, psi, xd, yd, pd, u, ud = state
        _, _, x3, y3 = centre_derivatives(b, MODEL.a_x, MODEL.a_y, psi, pd, xd, yd, u, ud, d[0], d[1])
        (t11, t12), (t21, t22) = theta_exact(b, MODEL.b_psi, psi, u)
        dl = delta_exact(b, MODEL.a_x, MODEL.a_y, MODEL.a_psi, psi, pd, u, ud, x3, y3)
        D = disturbance_exact(b, psi, u, d[2])
        predicted = (t11 * u_ddot + t12 * v + dl[0] + D[0], t21 * u_ddot + t22 * v + dl[1] + D[1])
        assert predicted == pytest.approx(fourth, rel=1e-4, abs=1e-8)
        # and the law (4.4) inverts it: asked for a fourth derivative, it gets it
        want = tuple(rng.uniform(-0.01, 0.01, 2))
        zero = ((0.0, 0.0),) * 4
        asked = exact_control(((t11, t12), (t21, t22)), dl, D, want, zero, (0.0,) * 4)
        got = (t11 * asked[0] + t12 * asked[1] + dl[0] + D[0], t21 * asked[0] + t22 * asked[1] + dl[1] + D[1])
        assert got == pytest.approx(want, abs=1e-12)


def test_the_inputs_a_flat_trajectory_implies_fly_the_model_along_it_open_loop():
    """Flatness: the heading, thrust and spin flat_inputs gives, fed open loop to the model (4.1), keep the
    body centre on the lemniscate for 30 s of its cruise within 5 mm (a wrong psi'' or v drifts metres)."""
    trajectory = FlatTrajectory(lemniscate(2.0, 1.0), 0.15)
    t0, dt = 12.0, 0.01
    flat = trajectory.sample(t0)
    implied = flat_inputs(MODEL, flat, 0.0)
    plant = PlanarPlant(MODEL, state=PlanarState(flat.x[0], flat.y[0], implied.psi, flat.x[1], flat.y[1],
                                                 implied.psi_dot))
    worst = 0.0
    for k in range(3000):
        implied = flat_inputs(MODEL, trajectory.sample(t0 + (k + 0.5) * dt), 0.0)  # held over the step
        assert implied.thrust > 0
        plant.step(dt, implied.thrust / MODEL.b_pos, implied.v)
        there = trajectory.sample(t0 + (k + 1) * dt)
        worst = max(worst, math.hypot(plant.state.x - there.x[0], plant.state.y - there.y[0]))
    assert worst < 0.005, worst


def test_braking_harder_than_the_drag_reverses_the_thrust_not_the_heading():
    moving = FlatSample((0.0, 0.05, -0.5, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0, 0.0))  # x' > 0, braking hard
    implied = flat_inputs(MODEL, moving, 1.0)
    assert implied.psi == pytest.approx(0.0) and implied.thrust < 0
    assert flat_inputs(MODEL, FlatSample.at_rest(1.0, 2.0), 0.7).psi == 0.7  # at rest: the heading given


def test_a_flat_trajectory_rests_at_its_ends_keeps_its_derivatives_and_the_surge_off_the_singularity():
    for curve, speed in ((straight((0.0, 0.0), (2.0, 0.0)), 0.15), (lemniscate(2.0, 1.0), 0.1),
                         (through([(0.0, 0.0), (0.3, 0.0), (1.3, 0.0), (1.3, -1.0)]), 0.15)):
        trajectory = FlatTrajectory(curve, speed, t0=5.0)
        for t in (trajectory.t0, trajectory.t_end):
            end = trajectory.sample(t)
            assert max(map(abs, end.x[1:] + end.y[1:])) < 1e-6
        h = 1e-3
        for t in np.linspace(trajectory.t0 + 0.5, trajectory.t_end - 0.5, 40):
            a, b = trajectory.sample(t - h), trajectory.sample(t + h)
            here = trajectory.sample(t)
            for axis in ("x", "y"):
                before, after, now = getattr(a, axis), getattr(b, axis), getattr(here, axis)
                for n in range(4):  # each derivative is the rate of the one before
                    assert (after[n] - before[n]) / (2 * h) == pytest.approx(now[n + 1], abs=2e-4 + 1e-3 * abs(now[n + 1]))
        cruise = [trajectory.sample(t) for t in np.arange(trajectory.t0, trajectory.t_end, 0.1)
                  if math.hypot(trajectory.sample(t).x[1], trajectory.sample(t).y[1]) > 0.98 * speed]
        speeds = [math.hypot(f.x[1], f.y[1]) for f in cruise]
        assert max(speeds) == pytest.approx(speed, rel=0.02)
        thrusts = [flat_inputs(MODEL, f, 0.0).thrust / MODEL.b_pos for f in cruise]
        assert min(thrusts) > 20.0  # ExactGains.u_on: the exact law can fly all of the cruise (the ramp
        # down brakes harder than the drag in its second half: the point-Q law's)


def test_a_flat_trajectory_is_smooth_step_to_step_to_its_fourth_derivative():
    """(4.4) feeds the fourth derivative forward through Theta^-1, so its scatter from one 10 ms step to the next is spin:
    on the lemniscate at 0.15 m/s it changes by less than 3 % of its range a step (a piecewise-linear
    arc-length table made it jump by 0.15 m/s^4 a step, its range 1.4)."""
    trajectory = FlatTrajectory(lemniscate(2.0, 1.0), 0.15)
    samples = [trajectory.sample(t) for t in np.arange(0.5, trajectory.duration - 0.5, 0.01)]
    for axis in ("x", "y"):
        fourth = np.array([getattr(f, axis)[4] for f in samples])
        assert np.abs(np.diff(fourth)).max() < 0.03 * np.ptp(fourth), axis


def test_q_references_put_q_ahead_of_the_trajectory_along_the_heading():
    trajectory = FlatTrajectory(lemniscate(2.0, 1.0), 0.15)
    flat = trajectory.sample(20.0)
    implied = flat_inputs(MODEL, flat, 0.0)
    s, r, *_ = point_q_reference(flat, implied, 0.05)
    assert (s, r) == pytest.approx(point_q(flat.x[0], flat.y[0], implied.psi, 0.05))
    held = held_heading_reference(flat, 1.0, 0.05)  # the heading held: Q moves as the centre does
    assert (held.s, held.r) == pytest.approx(point_q(flat.x[0], flat.y[0], 1.0, 0.05))
    assert (held.s_dot, held.r_dot, held.s_ddot, held.r_ddot) == (flat.x[1], flat.y[1], flat.x[2], flat.y[2])


def test_the_yaw_rate_observer_follows_the_model_with_less_noise_than_the_differentiator():
    """On the yaw of (4.1) driven by a changing spin, with 1 mrad of heading noise: the observer's psi' is
    within 5 mrad/s RMS of the truth, a quarter of the error of the chain's HOMD on the same samples."""
    rng = np.random.default_rng(3)
    observer = YawRateObserver(MODEL)
    g = YawGains()
    diff = homd(g.disturbance_gains, g.alpha, unit_scale=g.unit_scale, max_substep=g.max_substep)
    psi, rate, dt = 0.3, 0.0, 0.01
    observer.seed(psi, rate)
    errors, homd_errors = [], []
    for k in range(3000):
        v = 300.0 * math.sin(0.4 * k * dt) + 150.0 * math.sin(1.3 * k * dt)
        for _ in range(10):  # the truth, finely
            rate += dt / 10 * (MODEL.a_psi * rate + MODEL.b_psi * v)
            psi += dt / 10 * rate
        measured = psi + rng.normal(0.0, 0.001)
        estimate = observer.step(dt, measured, 0.0)
        observer.applied(v)
        homd_rate = diff.step(dt, measured)[1]
        if k > 300:
            errors.append(estimate - rate)
            homd_errors.append(homd_rate - rate)
    rms = float(np.sqrt(np.mean(np.square(errors))))
    assert rms < 0.005 and rms < float(np.sqrt(np.mean(np.square(homd_errors)))) / 4, rms


@pytest.mark.system
def test_the_lemniscate_on_the_6dof_plant_is_tracked_within_2_cm_and_better_than_by_the_point_q_chain():
    from blimp_core.analysis.paths import PathCase, fly_path

    exact = fly_path(PathCase("lemniscate", 0.15, controller="exact", plant="6dof"))
    q_law = fly_path(PathCase("lemniscate", 0.15, controller="q", plant="6dof"))
    assert exact.rms <= 0.02, exact
    assert exact.rms < 0.6 * q_law.rms and exact.heading_implied_rms < q_law.heading_implied_rms, (exact, q_law)
    assert exact.exact_share > 0.6  # the cruise flown by the exact law, not its fallback
    assert exact.max_spin <= 2 * 1000  # within the motors (both opposed)


@pytest.mark.system
def test_a_straight_leg_against_the_tracking_disturbances_is_held_within_5_cm():
    """4.5.3's d_x, d_y, d_psi on the 6-DOF plant: the start held by the point-Q law (its compensation
    keeps the centre against the lateral push), the exact law from the cruise's surge on."""
    from blimp_core.analysis.paths import PathCase, fly_path

    disturbed = fly_path(PathCase("straight", 0.15, controller="exact", plant="6dof", disturbed=True))
    assert disturbed.rms <= 0.05 and disturbed.max <= 0.10, disturbed


def test_a_mission_says_how_its_legs_are_flown():
    from blimp_core.gnc.mission import MissionError, Volume, parse_mission

    room = Volume((-3.0, -3.0, 0.0), (3.0, 3.0, 3.5), 0.3)
    mission = parse_mission({"mission": {"name": "m", "path": "exact"},
                             "waypoint": [{"name": "A", "position": [1.0, 0.0, 1.5]},
                                          {"name": "B", "position": [1.0, 1.0, 1.5], "path": "q"}]}, room)
    assert [mission.path_to(w) for w in mission.waypoints] == ["exact", "q"]
    assert parse_mission({"waypoint": [{"position": [0.0, 0.0, 1.5]}]}, room).path == "q"  # the default
    for head, item, said in (({"path": "straight"}, {}, "[mission] path: 'straight': expected one of 'q', 'exact'"),
                             ({}, {"path": 1}, "waypoint A path: 1: expected one of 'q', 'exact'")):
        with pytest.raises(MissionError, match=re.escape(said)):
            parse_mission({"mission": {"name": "m", **head}, "waypoint": [{"name": "A", "position": [0.0, 0.0, 1.5], **item}]},
                          room)


def test_an_exact_leg_turns_first_then_flies_its_trajectory_to_rest_with_q_at_the_waypoint():
    """The sequencer's leg to B with path = "exact", the hull at 90 degrees to it: mode "turn" at the start
    (Q ahead of the standing centre along the leg), "exact" once the hull is along the leg (started then,
    not at the planned time), the trajectory's flat outputs in the reference, and at its end the centre
    where Q is at B along the leg; the climb's cubic timed to the trajectory."""
    from blimp_core.gnc.exact_leg import TURN_TOLERANCE, ExactLeg
    from blimp_core.gnc.mission import Volume, parse_mission
    from blimp_core.gnc.sequencer import Sequencer

    room = Volume((-3.0, -3.0, 0.0), (3.0, 3.0, 3.5), 0.3)
    mission = parse_mission({"mission": {"name": "m", "speed": 0.08, "path": "exact"},
                             "waypoint": [{"name": "B", "position": [1.0, 0.0, 2.0]}]}, room)
    seq = Sequencer(mission, room)
    seq.sees_heading(math.pi / 2)  # at the first state, before the start
    seq.start(0.0, (0.0, 0.05, 1.5))  # Q 5 cm ahead of the centre at the origin, the hull along +y
    planned, _ = seq._exact
    assert isinstance(planned, ExactLeg) and planned.heading == pytest.approx(0.0, abs=1e-9)
    turn = seq.step(1.0, (0.0, 0.05, 1.5), math.pi / 2)
    assert turn.mode == "turn" and turn.psi == pytest.approx(0.0, abs=1e-9) and turn.flat is None
    assert (turn.s, turn.r) == pytest.approx((0.05, 0.0))  # the centre (the origin) held where it stands
    turned_at = 4.0  # aligned before the planned start: the trajectory starts then
    assert planned.t0 > turned_at
    first = seq.step(turned_at, (0.05, 0.0, 1.5), 0.5 * TURN_TOLERANCE)
    assert first.mode == "exact" and seq._exact[0].t0 == turned_at
    end = seq._exact[0].t_end
    middle = seq.step((turned_at + end) / 2, (0.5, 0.0, 1.75), 0.0)
    assert middle.mode == "exact" and middle.flat.x[1] > 0.1  # at the cruise, 1.5 x the mission's 0.08 m/s
    assert 1.5 < middle.z < 2.0 and middle.z_dot > 0  # the climb along, timed to the trajectory
    last = seq._exact[0].trajectory.sample(end)
    assert (last.x[0] + 0.05, last.y[0]) == pytest.approx((1.0, 0.0))  # Q at B with the hull along the leg
    after = seq.step(end + 0.1, (1.0, 0.0, 2.0), 0.0)
    assert after.mode != "exact" and after.z == pytest.approx(2.0)


@pytest.mark.system
def test_the_waypoints_with_exact_legs_complete_in_one_process(monkeypatch):
    """deploy/missions/waypoints-exact.toml in the deployment's graph in one process: every waypoint
    reached in order, the four planar legs' cruise flown by the exact law (the set points carry the
    trajectory to the planar controller: its steps with the exact law flying, counted)."""
    from apps.cli.inprocess import fly
    from blimp_core.base import config as configmod
    from blimp_core.gnc.flight import PlanarChannel
    from conftest import ROOT

    flown = []
    exact = PlanarChannel._exact

    def counted(channel, *args):
        out = exact(channel, *args)
        flown.append(channel.exact_flying)
        return out
    monkeypatch.setattr(PlanarChannel, "_exact", counted)
    flight = fly(configmod.load(ROOT / "deploy" / "sim.toml",
                                [f'sequencer.mission="{ROOT / "deploy" / "missions" / "waypoints-exact.toml"}"']))
    assert flight.sequencer.completed and [a.waypoint for a in flight.sequencer.arrivals] == [f"W{i}" for i in range(1, 7)]
    assert all(a.error < 0.1 for a in flight.sequencer.arrivals)
    assert sum(flown) * 0.01 > 10.0, sum(flown)  # s of the exact law flying


def test_exact_legs_follow_one_another_with_the_centre_reference_continuous():
    """Two exact legs, the arrival at A coming inside its threshold while A's trajectory still runs: A's is
    flown on to its end (not cut to the cubic of Q), then the turn to B's heading, then B's; the centre's
    reference never jumps, Q ends at each waypoint."""
    from blimp_core.gnc.mission import Volume, parse_mission
    from blimp_core.gnc.planar import point_q
    from blimp_core.gnc.sequencer import Sequencer

    room = Volume((-3.0, -3.0, 0.0), (3.0, 3.0, 3.5), 0.3)
    mission = parse_mission({"mission": {"name": "m", "speed": 0.08, "path": "exact"},
                             "waypoint": [{"name": "A", "position": [1.0, 0.0, 1.5]},
                                          {"name": "B", "position": [1.0, 1.0, 1.5]}]}, room)
    seq = Sequencer(mission, room)
    q, psi = (0.05, 0.0, 1.5), 0.0
    seq.sees_heading(psi)
    seq.start(0.0, q)
    centres, modes = [], []
    for k in range(8000):
        t = k * 0.01
        ref = seq.step(t, q, psi)
        modes.append(ref.mode)
        if ref.flat is not None:  # the blimp on its trajectory, heading along it
            psi = math.atan2(ref.flat.y[1], ref.flat.x[1]) if math.hypot(ref.flat.x[1], ref.flat.y[1]) > 1e-3 else psi
            centres.append((ref.flat.x[0], ref.flat.y[0]))
            q = (*point_q(ref.flat.x[0], ref.flat.y[0], psi), ref.z)
        elif ref.mode == "turn":
            psi += 0.01 * math.copysign(min(0.3, abs(ref.psi - psi) / 0.01), ref.psi - psi)  # turning to it
            q = (*point_q(*point_q(ref.s, ref.r, ref.psi, -0.05), psi), ref.z)
        if seq.completed:
            break
    assert seq.completed and [a.waypoint for a in seq.arrivals] == ["A", "B"]
    runs = [m for i, m in enumerate(modes) if i == 0 or modes[i - 1] != m]
    assert runs[:3] == ["exact", "turn", "exact"], runs  # (then the station keeping at B)
    steps = np.hypot(*np.diff(np.array(centres), axis=0).T)
    assert steps.max() < 0.003  # 0.12 m/s at most: 1.2 mm a step, and no jump between the legs
    leg, _ = seq._exact
    assert point_q(*leg.trajectory.end, leg.heading) == pytest.approx((1.0, 1.0))  # B's: Q at B along the leg


@pytest.mark.system
def test_exact_legs_over_the_processes_fly_the_flight_of_one_process(tmp_path, iso):
    """Two exact legs (the second a right angle from the first) by `blimp sim` over the seven processes,
    the trajectory in each set point over Zenoh: its truth.csv byte for byte the flight of the same graph
    in one process."""
    from apps.cli.inprocess import fly
    from blimp_core.base import config as configmod
    from conftest import ROOT, blimp

    mission = tmp_path / "exact.toml"
    mission.write_text('[mission]\nname = "exact"\nspeed = 0.08\npath = "exact"\n'
                       '[[waypoint]]\nname = "A"\nposition = [0.6, 0.0, 1.8]\n'
                       '[[waypoint]]\nname = "B"\nposition = [0.6, 0.5, 1.8]\n')
    result = blimp("sim", "--mission", str(mission), "--out", str(tmp_path / "run"), *iso.sets(), timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    flight = fly(configmod.load(ROOT / "deploy" / "sim.toml", [f'sequencer.mission="{mission}"']))
    assert flight.sequencer.completed and [a.waypoint for a in flight.sequencer.arrivals] == ["A", "B"]
    assert (tmp_path / "run" / "truth.csv").read_bytes() == flight.truth_csv().encode()
