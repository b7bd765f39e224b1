"""Each node's glue run by the harness (blimp_core/bus/harness.py): its own build against given inputs,
on an in-process bus, in milliseconds. What the processes' tests show over Zenoh in tens of
seconds, shown here for each node on its own: every pose answered by one state, a re-sent input
answered again without stepping, pairs joined by their seq in either order, requests answered, and
the chain of estimator -> sequencer -> controllers -> radio bridge passing samples along."""

from __future__ import annotations

import json
import math

import pytest

from apps import altitude_controller, estimator, planar_controller, radio_bridge, sequencer
from blimp_core.base import config, topics
from blimp_core.bus.harness import LocalGraph, Member, NodeHarness
from blimp_core.bus.local_bus import matches
from blimp_core.base.messages import MissionCommand, Pose
from conftest import ROOT

SIM = ROOT / "deploy" / "sim.toml"


@pytest.fixture
def deployment():
    return config.load(SIM)


def pose(seq: int, z: float = 1.5, x: float = 0.0) -> Pose:
    return Pose(seq=seq, stamp=seq * 0.01, x=x, y=0.0, z=z, qx=0.0, qy=0.0, qz=0.0, qw=1.0, valid=True)


def test_key_expressions_match_as_zenohs_do():
    assert matches("blimp/*/alive/*", "blimp/v1/alive/estimator")
    assert not matches("blimp/*/alive/*", "blimp/v1/alive")
    assert matches("**", "blimp/v1/pose") and matches("blimp/**", "blimp/clock")
    assert not matches("blimp/v1/pose", "blimp/v2/pose")


def test_the_estimator_answers_every_pose_with_one_state_and_a_resent_one_again(deployment):
    h = NodeHarness(estimator.build, deployment, "estimator", follows_clock=False)
    for k in range(5):
        h.put(topics.POSE, pose(k, z=1.5 + 0.01 * k))
    states = h.outputs(topics.STATE)
    assert [s.pose_seq for s in states] == [0, 1, 2, 3, 4]
    assert [s.seq for s in states] == [0, 1, 2, 3, 4]  # the bus numbers them
    assert states[-1].z == pytest.approx(1.54) and not states[-1].stale
    assert h.node.clock.now() == pytest.approx(0.04)  # data-driven: its time is the newest stamp
    h.put(topics.POSE, pose(4, z=1.54))  # the simulator re-sent step 4: the same answer, not a new estimate
    again = h.outputs(topics.STATE)[-1]
    assert len(h.outputs(topics.STATE)) == 6 and again == states[-1]
    h.put(topics.POSE, b"\x93not a pose")  # rejected, counted, nothing published
    assert h.node.rejected[topics.key("v1", topics.POSE)] == 1 and len(h.outputs(topics.STATE)) == 6
    h.close()


def test_the_chain_passes_samples_node_to_node(deployment):
    """estimator -> sequencer -> altitude and planar controllers -> radio bridge, each in its own
    harness, the outputs of one the inputs of the next: a radio frame for the pose."""
    nodes = {name: NodeHarness(app.build, deployment, name, follows_clock=follows)
             for name, app, follows in (("estimator", estimator, False), ("sequencer", sequencer, False),
                                        ("altitude", altitude_controller, False),
                                        ("planar", planar_controller, False), ("radio", radio_bridge, True))}
    nodes["radio"].tick(0.0)
    for k in range(3):
        nodes["estimator"].put(topics.POSE, pose(k))
        state = nodes["estimator"].outputs(topics.STATE)[-1]
        for name in ("sequencer", "altitude", "planar", "radio"):
            nodes[name].put(topics.STATE, state)
        setpoint = nodes["sequencer"].outputs(topics.SETPOINT)[-1]
        assert setpoint.state_seq == k
        nodes["planar"].put(topics.SETPOINT, setpoint)
        nodes["altitude"].put(topics.SETPOINT, setpoint)  # the pair's second half, after the state
        altitude, planar = nodes["altitude"].outputs(topics.CMD_ALTITUDE)[-1], nodes["planar"].outputs(topics.CMD_PLANAR)[-1]
        assert altitude.state_seq == planar.state_seq == k
        nodes["radio"].put(topics.CMD_PLANAR, planar)  # in the other order: the pair waits for its other half
        assert len(nodes["radio"].raw(topics.RADIO_FRAME)) == k
        nodes["radio"].put(topics.CMD_ALTITUDE, altitude)
        assert len(nodes["radio"].raw(topics.RADIO_FRAME)) == k + 1
        nodes["radio"].tick(0.01 * (k + 1))
    motors = nodes["radio"].outputs(topics.MOTORS)
    assert [m.state_seq for m in motors] == [0, 1, 2] and all(m.armed for m in motors)
    status = nodes["sequencer"].outputs(topics.MISSION_STATUS)[-1]
    assert (status.state, status.waypoint, status.message) == ("goto", 0, "W1")
    for h in nodes.values():
        h.close()


def test_one_graph_settles_whatever_the_order_of_its_nodes(deployment):
    """The whole chain as one LocalGraph, listed against the flow (the radio bridge first, the
    estimator last): a pose put is answered by its radio frame before put returns (a node's output to
    one listed before it is handled in the next round of the same settle, not at the next input)."""
    order = [("radio", radio_bridge), ("planar", planar_controller), ("altitude", altitude_controller),
             ("sequencer", sequencer), ("estimator", estimator)]
    graph = LocalGraph(deployment, [Member(name, app.build, getattr(app, "FOLLOWS_CLOCK", True)) for name, app in order])
    graph.tick(0.0)
    for k in range(3):
        graph.put(topics.POSE, pose(k))
        frames = graph.raw(topics.RADIO_FRAME)
        assert len(frames) == k + 1, (k, len(frames))
        graph.tick(0.01 * (k + 1))
    assert [m.state_seq for m in graph.outputs(topics.MOTORS)] == [0, 1, 2]
    graph.close()


def test_the_sequencer_answers_the_operator(deployment):
    h = NodeHarness(sequencer.build, deployment, "sequencer", follows_clock=False)
    h.put(topics.STATE, _state_at(deployment, 1.5))
    (held,) = h.ask(topics.MISSION_COMMAND, MissionCommand(seq=0, stamp=0.0, command="hold"))
    assert held.accepted and held.node == "sequencer" and "hold" in held.text
    (far,) = h.ask(topics.MISSION_COMMAND, MissionCommand(seq=1, stamp=0.0, command="goto", target=(10.0, 10.0, 10.0)))
    assert not far.accepted and "outside" in far.text
    (arm,) = h.ask(topics.MISSION_COMMAND, MissionCommand(seq=2, stamp=0.0, command="arm"))  # the bridge's motors;
    assert arm.accepted and arm.text == "no set-point failsafe latched"  # here: the guard's latch
    (goto,) = h.ask(topics.MISSION_COMMAND, MissionCommand(seq=3, stamp=0.0, command="goto", target=(1.0, 0.5, 2.0)))
    assert goto.accepted and "(1.00, 0.50, 2.00)" in goto.text
    assert h.outputs(topics.MISSION_STATUS)[-1].state == "goto"
    assert h.node.rejected[topics.key("v1", topics.MISSION_COMMAND)] == 1  # the refused goto, counted
    h.close()


def _state_at(deployment, z: float):
    h = NodeHarness(estimator.build, deployment, "estimator", follows_clock=False)
    h.put(topics.POSE, pose(0, z=z))
    (state,) = h.outputs(topics.STATE)
    h.close()
    assert math.isclose(state.z, z)
    return state


def test_a_resent_pair_gets_the_same_command_without_stepping_the_chain(deployment):
    """The altitude controller's state + set point pair, joined by the pose's seq in either order; the
    simulator's re-sent step (the same state and set point again) answered by the command it had."""
    state = _state_at(deployment, 1.5)
    seq = NodeHarness(sequencer.build, deployment, "sequencer", follows_clock=False)
    seq.put(topics.STATE, state)
    (setpoint,) = seq.outputs(topics.SETPOINT)
    h = NodeHarness(altitude_controller.build, deployment, "altitude", follows_clock=False)
    h.put(topics.SETPOINT, setpoint)  # the set point first: the pair waits for its state
    assert h.outputs(topics.CMD_ALTITUDE) == []
    h.put(topics.STATE, state)
    (command,) = h.outputs(topics.CMD_ALTITUDE)
    assert command.state_seq == state.pose_seq and command.seq == 0
    stepped = h.node._publishers[-1].repeats
    h.put(topics.STATE, state)
    h.put(topics.SETPOINT, setpoint)
    again = h.outputs(topics.CMD_ALTITUDE)
    assert again == [command, command] and h.node._publishers[-1].repeats == stepped + 1
    seq.close()
    h.close()


def test_the_sequencer_writes_its_progress_and_a_restarted_one_carries_on(deployment, tmp_path, monkeypatch):
    """The sequencer's progress file (<run>/mission-<v>.json) from the first state on; a sequencer the
    launcher restarted (BLIMP_RESTARTS > 0) reads it back and flies on from the waypoint after the last
    arrival, as its process does after a SIGKILL (test_supervision), here in milliseconds."""
    from blimp_core.bus.rundir import ENV_RESTARTS, ENV_RUN_DIR

    monkeypatch.setenv(ENV_RUN_DIR, str(tmp_path))
    state = _state_at(deployment, 1.5)
    first = NodeHarness(sequencer.build, deployment, "sequencer", follows_clock=False)
    first.put(topics.STATE, state)
    saved = json.loads((tmp_path / "mission-v1.json").read_text())
    assert (saved["mission"], saved["state"], saved["arrivals"]) == ("waypoints", "goto", [])
    first.close()
    saved["arrivals"] = [{"waypoint": "W1", "time": 12.0, "error": 0.05, "left_at": 15.0}]
    (tmp_path / "mission-v1.json").write_text(json.dumps(saved))
    monkeypatch.setenv(ENV_RESTARTS, "1")
    again = NodeHarness(sequencer.build, deployment, "sequencer", follows_clock=False)
    again.put(topics.STATE, state)
    status = again.outputs(topics.MISSION_STATUS)[-1]
    assert (status.state, status.waypoint, status.message) == ("goto", 1, "W2")
    again.close()


def test_the_radio_bridge_answers_each_pair_with_one_frame_and_the_operator_stops_it(deployment):
    """The radio bridge's glue (apps/radio_bridge.py RadioBridge): every command pair answered by one
    frame and its Motors sample, mixed (M2 = M4 = u_z, M3 = (u + v)/2, M1 = (u - v)/2); the operator's
    estop answered and the motors zero from the next pair on; arm answered, the commands flown again."""
    from blimp_core.base.messages import AltitudeCommand, PlanarCommand

    h = NodeHarness(radio_bridge.build, deployment, "radio")

    def pair(k: int) -> None:
        t = 0.01 * (k + 1)
        h.tick(t)
        h.put(topics.CMD_ALTITUDE, AltitudeCommand(seq=k, stamp=t, state_seq=k, u_z=300.0, z_hat=1.5, z_dot_hat=0.0,
                                                   d_z_hat=0.0, d_z_pred=0.0, sigma_hat=1, state_age=0.0))
        h.put(topics.CMD_PLANAR, PlanarCommand(seq=k, stamp=t, state_seq=k, mode="position", u=200.0, v_spin=100.0,
                                               d_s_hat=0.0, d_r_hat=0.0, d_psi_hat=0.0, state_age=0.0))

    h.tick(0.0)
    pair(0)
    (flown,) = h.outputs(topics.MOTORS)
    assert flown.armed and flown.commands == (50, 300, 150, 300) and len(h.raw(topics.RADIO_FRAME)) == 1
    (stop,) = h.ask(topics.MISSION_COMMAND, MissionCommand(seq=0, stamp=0.0, command="estop"))
    assert stop.accepted and stop.node == "radio" and "estop" in stop.text
    pair(1)
    assert h.outputs(topics.MOTORS)[-1].commands == (0, 0, 0, 0) and not h.outputs(topics.MOTORS)[-1].armed
    (armed,) = h.ask(topics.MISSION_COMMAND, MissionCommand(seq=1, stamp=0.0, command="arm"))
    assert armed.accepted and "armed" in armed.text
    pair(2)
    assert h.outputs(topics.MOTORS)[-1].commands == (50, 300, 150, 300)
    assert [m.state_seq for m in h.outputs(topics.MOTORS)][-3:] == [0, 1, 2]
    assert len(h.raw(topics.RADIO_FRAME)) >= 3  # one per pair (and the disarmed ones of the stop)
    h.close()


def test_the_simulator_steps_on_the_frame_that_answers_its_pose(deployment):
    """The simulator's glue (apps/sim/simulator.py): step k publishes the clock, the truth and the pose
    of seq k; it is answered once a radio frame for that seq has come; the board takes the frame and
    drives the motors for the step; a frame that comes again for a re-sent pose is dropped, not taken
    twice; the truth rows are the steps flown."""
    from apps.sim.simulator import Simulator
    from blimp_core.base.messages import Clock, Truth
    from blimp_core.hw.radio import MotorPayload, transmit_request

    harness = NodeHarness(lambda node, _: Simulator(node, node.deployment["sim"]), deployment, "sim",
                          follows_clock=False)
    sim = harness.built["sim"]
    bridge = deployment["radio_bridge"]

    def frame(seq: int, motors=(120, -40, 30, -40)) -> bytes:
        return transmit_request(MotorPayload(seq, True, False, motors).encode(), int(bridge["dest64"], 16),
                                frame_id=1 + seq % 255, escaped=bridge["api_mode"] == 2)

    sim.publish(0)
    harness.settle()
    (clock,), (truth,), (mocap,) = (harness.outputs(t) for t in (topics.CLOCK, topics.SIM_TRUTH, topics.SIM_MOCAP))
    assert isinstance(clock, Clock) and clock.step == 0 and isinstance(truth, Truth) and truth.seq == 0
    assert mocap.seq == 0 and abs(mocap.z - 1.5) < 0.01  # the start, as measured
    assert not sim.answered(0)
    harness.put(topics.RADIO_FRAME, frame(0))
    assert sim.answered(0)
    sim.apply(0)
    assert [float(m) for m in sim.vehicles[0].rows[0][5:]] == [120, -40, 30, -40] and sim.figures.steps == 1
    sim.publish(1)
    harness.settle()
    sim.resend(1, 0.05)  # its answer late: the pose again, and the chain answers twice
    assert harness.outputs(topics.SIM_MOCAP)[-1].seq == 1 and sim.figures.resent_steps == [1]
    harness.put(topics.RADIO_FRAME, frame(1, (200, 0, 0, 0)))
    harness.put(topics.RADIO_FRAME, frame(1, (200, 0, 0, 0)))
    sim.apply(1)
    assert sim.figures.repeats_dropped == 1 and sim.vehicles[0].firmware.accepted == 2
    assert [float(m) for m in sim.vehicles[0].rows[1][5:]] == [200, 0, 0, 0]
    assert len(sim.truth_rows(sim.vehicles[0])) == 2 and not sim.completed()
    sim.publish(2)
    harness.settle()
    harness.put(topics.RADIO_FRAME, frame(2))
    harness.put(topics.RADIO_FRAME, frame(10**6, (0, 0, 0, 0)))  # no pose of that seq went out: not held back
    sim.apply(2)
    assert sim.vehicles[0].frames == [] and sim.vehicles[0].firmware.payload.seq == 10**6
    harness.close()
