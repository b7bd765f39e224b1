"""The gamepad: its device reader against the kernel's documented record (written here from
Documentation/input/joydev/joystick-api.rst, not from the reader), the sticks' shaping, the guard's modes
and acts (takeover, assisted, manual, hand back, land, estop, a lost gamepad, the newest act flies), and a
scripted takeover flight: in one process, at a wall held by the fence, and over the processes alike."""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import numpy as np
import pytest

from blimp_core.base import config as configmod
from blimp_core.base.messages import Teleop
from blimp_core.gnc.guard import Guard
from blimp_core.gnc.mission import Volume, parse_mission
from blimp_core.gnc.sequencer import Sequencer
from blimp_core.gnc.teleop import LAYOUTS, Assisted, Sticks, TeleopConfig, manual_commands, shaped, sticks_of
from blimp_core.hw.joystick import GamepadLost, GamepadReader, ScriptedGamepad, ScriptEvent, parse_script

ROOT = Path(__file__).resolve().parents[1]
TELEOP = ROOT / "deploy" / "sim-teleop.toml"


def kernel_record(time_ms: int, value: int, type_: int, number: int) -> bytes:
    """struct js_event { __u32 time; __s16 value; __u8 type; __u8 number; } in the host's order, 8 bytes;
    JS_EVENT_BUTTON 0x01, JS_EVENT_AXIS 0x02, JS_EVENT_INIT 0x80 (joystick-api.rst)."""
    return struct.pack("@IhBB", time_ms, value, type_, number)


def test_the_reader_takes_the_kernels_records_whole_or_in_pieces_and_tells_an_unplug():
    assert len(kernel_record(0, 0, 1, 0)) == 8
    read_fd, write_fd = os.pipe()
    reader = GamepadReader(read_fd)
    os.write(write_fd, kernel_record(5, 0, 0x81, 3) + kernel_record(5, -32767, 0x82, 1))  # the state at open
    state = reader.poll()
    assert state.axis(1) == -1.0 and state.buttons[3] is False and state.take_pressed() == set()
    record = kernel_record(900, 1, 0x01, 7) + kernel_record(950, 0, 0x01, 7) + kernel_record(960, 16384, 0x02, 4)
    os.write(write_fd, record[:11])  # a record cut by the read: kept for the next
    state = reader.poll()
    assert state.buttons[7] is True and 4 not in state.axes
    os.write(write_fd, record[11:])
    state = reader.poll()
    assert state.take_pressed() == {7} and state.buttons[7] is False  # pressed and released between two looks
    assert state.axis(4) == pytest.approx(16384 / 32767) and state.events == 5
    assert reader.poll() is state  # nothing waiting: no wait either
    os.close(write_fd)
    with pytest.raises(GamepadLost):
        reader.poll()
    reader.close()


def test_a_scripted_gamepad_writes_the_kernels_records_at_their_times():
    script = ScriptedGamepad([ScriptEvent(1.0, "axis", 4, -1.0), ScriptEvent(2.0, "button", 7, 1),
                              ScriptEvent(3.0, "unplug")])
    raw_fd = os.dup(script.reader.fd)
    script.advance(1.5)
    assert os.read(raw_fd, 64) == kernel_record(1000, -32767, 0x02, 4)  # the bytes themselves
    script.advance(2.5)
    assert os.read(raw_fd, 64) == kernel_record(2000, 1, 0x01, 7)
    script.advance(3.0)
    assert os.read(raw_fd, 64) == b""  # closed: EOF, a device gone
    os.close(raw_fd)
    script.close()
    with pytest.raises(ValueError, match=r"\[teleop\] script\[1\]: an axis value is -1..1"):
        parse_script([[1.0, "axis", 1, 0.5], [2.0, "axis", 1, 3.0]])
    with pytest.raises(ValueError, match=r"script\[0\].*expected"):
        parse_script([["soon", "button", 1, 1]])


def test_the_sticks_dead_zone_expo_and_mode_2_mapping():
    assert shaped(0.09, 0.1, 0.3) == 0.0 and shaped(1.0, 0.1, 0.3) == pytest.approx(1.0)
    assert shaped(-1.0, 0.1, 0.0) == -1.0 and shaped(0.55, 0.1, 0.0) == pytest.approx(0.5)
    values = [shaped(x, 0.1, 0.5) for x in np.linspace(0, 1, 50)]
    assert values == sorted(values) and shaped(0.55, 0.1, 0.5) < 0.5  # expo: finer near the centre
    config = TeleopConfig.from_section(configmod.load(TELEOP)["teleop"])
    assert config.axes == {k: LAYOUTS["xbox"][k] for k in ("throttle", "yaw", "surge")}
    up_left_ahead = {1: -1.0, 0: -1.0, 4: -1.0}  # joydev: up and left are negative
    assert sticks_of(lambda n: up_left_ahead.get(n, 0.0), config) == Sticks(1.0, 1.0, 1.0)
    u_z, left, right = manual_commands(Sticks(1.0, 0.0, 1.0), config, 1000)
    assert (u_z, left, right) == (600, 600, 600)
    assert manual_commands(Sticks(0.0, -1.0, 0.0), config, 1000)[1:] == (600, -600)  # right: u_left - u_right > 0


ROOM = Volume((-3.0, -3.0, 0.0), (3.0, 3.0, 3.5), 0.3)
MISSION = parse_mission({"mission": {"name": "m", "speed": 0.1},
                         "waypoint": [{"name": "A", "position": [1.0, 0.0, 1.5]},
                                      {"name": "B", "position": [1.0, 1.0, 1.5], "hold": 1e9}]}, ROOM)
CONFIG = TeleopConfig({"throttle": 1, "yaw": 0, "surge": 4}, {"manual": 2, "handback": 7, "land": 3, "estop": 1})


def pad(connected=True, throttle=0.0, yaw=0.0, surge=0.0, **acts) -> Teleop:
    return Teleop(seq=0, stamp=0.0, state_seq=0, connected=connected, throttle=throttle, yaw=yaw, surge=surge,
                  manual=acts.get("manual", False), handback=acts.get("handback", False), land=acts.get("land", False),
                  estop=acts.get("estop", False))


def guarded() -> Guard:
    seq = Sequencer(MISSION, ROOM)
    seq.start(0.0, (0.0, 0.0, 1.5))
    return Guard(seq, teleop=CONFIG)


def test_a_stick_takes_over_at_that_state_flies_assisted_and_hands_back_to_the_waypoint():
    guard = guarded()
    q = (0.3, 0.0, 1.5)
    assert guard.step(1.0, q, 0.0, gamepad=pad()).mode == "position" and guard.flying == "mission"
    ref = guard.step(1.01, q, 0.0, gamepad=pad(surge=0.5))
    assert guard.pilot == "assisted" and guard.flying == "gamepad"
    assert ref.s_dot == pytest.approx(CONFIG.surge * 0.5) and ref.s > q[0]  # ahead along the heading at once
    ref = guard.step(1.02, q, 0.0, gamepad=pad(throttle=1.0, yaw=0.5))
    assert ref.mode == "turn" and ref.z_dot == pytest.approx(CONFIG.climb) and ref.psi > 0  # yaw alone: turn there
    held = guard.step(1.03, (0.31, 0.0, 1.5), 0.1, gamepad=pad())  # centred: held where it is
    assert (held.s, held.r, held.z) == (0.31, 0.0, 1.5) and guard.sequencer.message.startswith("holding (operator)")
    guard.step(1.04, (0.31, 0.0, 1.5), 0.1, gamepad=pad(handback=True))
    assert guard.pilot == "auto" and guard.sequencer.waypoint.name == "A" and guard.sequencer.state == "goto"


def test_the_newest_act_flies_a_still_stick_does_not_take_back_a_cli_request():
    guard = guarded()
    q = (0.3, 0.0, 1.5)
    guard.step(1.0, q, 0.0, gamepad=pad(surge=0.5))
    assert guard.pilot == "assisted"
    assert guard.operator("goto") is None and guard.pilot == "auto"  # the operator's CLI request, taken
    guard.sequencer.goto(1.0, q, (0.5, 0.5, 1.5))
    guard.step(1.01, q, 0.0, gamepad=pad(surge=0.5))  # the stick held where it was: not a new act
    assert guard.pilot == "auto" and guard.flying == "operator"
    guard.step(1.02, q, 0.0, gamepad=pad(surge=0.8))  # moved: a new act
    assert guard.pilot == "assisted"


def test_a_lost_gamepad_holds_where_the_blimp_is_and_in_auto_only_warns():
    guard = guarded()
    q = (0.3, 0.0, 1.5)
    guard.step(1.0, q, 0.0, gamepad=pad(connected=False))
    assert guard.pilot == "auto" and guard.flying == "mission" and guard.active == ("gamepad_lost",)
    assert guard.events[-1][1] == "gamepad lost: the mission flies on"
    guard.step(1.1, q, 0.0, gamepad=pad())
    guard.step(1.2, q, 0.0, gamepad=pad(surge=1.0))
    assert guard.pilot == "assisted"
    ref = guard.step(1.3, (0.4, 0.0, 1.5), 0.0, gamepad=pad(connected=False, surge=1.0))  # its last sticks: not flown
    assert guard.pilot == "assisted" and (ref.s, ref.s_dot) == (0.4, 0.0) and ref.mode in ("position", "turn")
    assert guard.events[-1][1] == "gamepad lost: holding where the blimp is"


def test_manual_gives_the_teleop_nodes_commands_and_land_and_estop_act_from_any_mode():
    guard = guarded()
    q = (0.3, 0.0, 1.5)
    assert guard.step(1.0, q, 0.0, gamepad=pad(manual=True)).mode == "manual" and guard.pilot == "manual"
    assert guard.step(1.01, q, 0.0, gamepad=pad(manual=True)).mode != "manual"  # pressed again: assisted
    guard.step(1.02, q, 0.0, gamepad=pad(land=True))
    assert guard.sequencer.state == "land" and guard.flying == "gamepad" and guard.pilot == "auto"
    guard.step(1.03, q, 0.0, gamepad=pad(estop=True))
    assert guard.sequencer.state == "abort" and guard.step(1.04, q, 0.0, gamepad=pad()).mode == "off"


def test_assisted_reference_moves_along_the_heading_it_turns():
    a = Assisted(0.0, 0.0, 1.0, 0.0)
    for _ in range(100):
        ref = a.step(0.01, Sticks(0.0, 1.0, 1.0), CONFIG)
    assert a.psi == pytest.approx(CONFIG.yaw_rate) and ref.psi == a.psi
    assert np.hypot(a.s, a.r) == pytest.approx(CONFIG.surge, rel=0.05) and a.r > 0  # a left curve


# ---------------------------------------------------------------- the scripted flights

def teleop_flight(sets: list[str]):
    """deploy/sim-teleop.toml in one process: the flight, the hull's worst beyond the fence, the sequencer node."""
    from apps.cli import inprocess
    from apps.sequencer import SequencerNode
    from blimp_core.gnc.fence import fence_from_sections
    from blimp_core.models.params import vehicle_params

    deployment = configmod.load(TELEOP, sets)
    fence = fence_from_sections(deployment["fence"], deployment["flight"], vehicle_params(deployment["vehicle"]).physical)
    graph = inprocess.InProcessGraph(deployment)
    node = graph.built(SequencerNode)
    worst, flying = [-9.0], []
    try:
        def answered(k: int) -> None:
            truth = graph.sim.vehicles[0].truth
            worst[0] = max(worst[0], fence.beyond(truth.position, truth.euler[2]))
            flying.append(node.stage.guard.flying)
        graph.run(deployment["sim"]["duration"], True, answered)
    finally:
        graph.close()
    return graph, node, worst[0], flying


@pytest.mark.system  # minutes of simulated flight
def test_a_scripted_pilot_takes_over_flies_at_the_wall_held_by_the_fence_and_hands_back():
    """The issue's flight: the right stick full ahead at 20 s takes over in that very step (its first event
    beyond the dead zone), the pilot flies at the +x wall in assisted, the hull is held within 10 cm of the
    soft fence, Start at 45 s hands back, and the mission completes every waypoint."""
    graph, node, worst, flying = teleop_flight([])
    acts = node.failsafes
    assert acts[0] == (pytest.approx(20.0), "gamepad takes over (assisted)")
    assert flying[1999] == "mission" and flying[2000] == "gamepad"  # step 2000: t = 20.00 s
    assert ("soft fence: returning inside" in [what for _, what in acts])  # the wall was reached
    assert worst <= 0.10
    assert any(what == "gamepad: back to the mission" and t == pytest.approx(45.0) for t, what in acts)
    seq = node.sequencer
    assert seq.completed and [a.waypoint for a in seq.arrivals] == [w.name for w in seq.mission.waypoints]


@pytest.mark.system  # minutes of simulated flight
def test_full_stick_at_a_wall_in_manual_is_stopped_by_the_fence_within_10_cm():
    script = ('teleop.script=[[5.0, "button", 2, 1], [5.1, "button", 2, 0], [6.0, "axis", 4, -1.0], '
              '[30.0, "axis", 4, 0.0], [31.0, "button", 7, 1], [31.1, "button", 7, 0]]')
    graph, node, worst, flying = teleop_flight([script])
    whats = [what for _, what in node.failsafes]
    assert whats[0] == "gamepad: manual" and "soft fence: manual ends, the gamepad flies assisted" in whats
    assert worst <= 0.10 and node.sequencer.completed


@pytest.mark.system
def test_the_takeover_flight_over_the_processes_is_the_one_in_one_process_and_says_who_flew(tmp_path):
    from apps.cli import inprocess
    from conftest import blimp

    out = tmp_path / "run"
    result = blimp("sim", "--config", str(TELEOP), "--out", str(out), timeout=400)
    assert result.returncode == 0, result.stdout + result.stderr
    flight = inprocess.fly(configmod.load(TELEOP))
    assert (out / "truth.csv").read_bytes().decode() == flight.truth_csv()
    progress = json.loads((out / "mission-v1.json").read_text())
    assert progress["failsafes"][0] == [pytest.approx(20.0), "gamepad takes over (assisted)"]
    assert progress["completed"]


@pytest.mark.system
def test_the_teleop_node_reads_its_device_answers_each_state_and_stops_at_once_on_sigterm(iso, tmp_path):
    """The node as a process on the wall clock, its device a FIFO the test writes the kernel's records into:
    each state answered by a teleop sample with the sticks as written; an unplug (the writer gone) said;
    SIGTERM ends it within a second (no thread of it is ever blocked in a read)."""
    import signal
    import subprocess
    import sys
    import time

    from blimp_core.base.messages import State
    from conftest import wait_for

    fifo = tmp_path / "js0"
    os.mkfifo(fifo)
    writer = os.open(fifo, os.O_RDWR)  # holds the FIFO open: the node's reads never see an end until it closes
    router = iso.router(TELEOP)
    session = iso.session(TELEOP)
    samples: list[Teleop] = []
    sub = session.declare_subscriber("blimp/v1/teleop", lambda s: samples.append(Teleop.decode(s.payload.to_bytes())))
    node = subprocess.Popen([sys.executable, "-m", "apps.teleop", "--config", str(TELEOP), "--process", "teleop",
                             *iso.sets('time.mode="wall"', f'teleop.device="{fifo}"', "teleop.script=[]",
                                       "recording.enabled=false")], cwd=ROOT, stderr=subprocess.PIPE, text=True)
    k = [0]

    def states(until) -> None:
        deadline = time.monotonic() + 20
        while not until() and time.monotonic() < deadline:
            k[0] += 1
            session.put("blimp/v1/state", State(seq=k[0], stamp=0.01 * k[0], pose_seq=k[0], x=0.0, y=0.0, z=1.5,
                                                psi=0.0, x_dot=0.0, y_dot=0.0, z_dot=0.0, psi_dot=0.0, s=0.05, r=0.0,
                                                s_dot=0.0, r_dot=0.0, stale=False, age=0.0).encode())
            time.sleep(0.01)

    try:
        states(lambda: any(s.connected for s in samples))
        os.write(writer, kernel_record(1, -32767, 0x02, 4) + kernel_record(2, 1, 0x01, 1))  # full ahead, B: estop
        states(lambda: any(s.surge == 1.0 and s.estop for s in samples))
        assert any(s.surge == 1.0 and s.estop for s in samples), samples[-3:]
        os.close(writer)
        writer = None
        states(lambda: not samples[-1].connected)
        assert not samples[-1].connected
        wait_for(lambda: all(s.state_seq >= 1 for s in samples), 1, "samples answering states")
        started = time.monotonic()
        node.send_signal(signal.SIGTERM)
        node.wait(timeout=10)
        stopped = time.monotonic() - started
    finally:
        if writer is not None:
            os.close(writer)
        if node.poll() is None:
            node.kill()
        sub.undeclare()
        session.close()
        router.close()
    assert node.returncode == 0 and stopped < 1.0, (node.returncode, stopped, node.stderr.read())


def test_doctor_lists_the_gamepads_and_reads_the_devices_sticks(tmp_path, monkeypatch):
    """check_gamepad on a FIFO standing for /dev/input/js0, the kernel's records in it: the sticks as
    shaped, the buttons pressed while it listens named by what they do."""
    import threading

    from apps.cli import doctor

    fifo = tmp_path / "js0"
    os.mkfifo(fifo)
    writer = os.open(fifo, os.O_RDWR)
    monkeypatch.setattr(doctor, "GAMEPAD_LISTEN", 0.3)
    deployment = configmod.load(TELEOP, [f'teleop.device="{fifo}"', "teleop.script=[]"])
    os.write(writer, kernel_record(1, 32767, 0x02, 0) + kernel_record(2, 1, 0x01, 3) + kernel_record(3, 0, 0x01, 3))
    try:
        checks = doctor.check_gamepad(deployment)
    finally:
        os.close(writer)
    lines = [c.line() for c in checks]
    assert lines[-1].startswith(f"ok    gamepad: {fifo} (xbox): throttle +0.00, yaw -1.00, surge +0.00")
    assert lines[-1].endswith("pressed in 0.3 s: land")  # Y on an Xbox pad
    missing = doctor.check_gamepad(configmod.load(TELEOP, ['teleop.device="/dev/input/js-none"', "teleop.script=[]"]))
    assert missing[-1].line().startswith("WARN  gamepad: /dev/input/js-none: No such file or directory")
    assert doctor.check_gamepad(configmod.load(ROOT / "deploy" / "sim.toml")) == []  # no teleop node: nothing


def test_no_stick_takes_over_a_latched_fence_or_a_critical_battery_but_one_takes_over_a_low_batterys_landing():
    q = (0.3, 0.0, 1.5)
    guard = guarded()
    guard.latched = "hard_fence"
    guard.step(1.0, q, 0.0, gamepad=pad(surge=1.0))
    assert guard.pilot == "auto"
    guard = guarded()
    guard.battery = "critical"
    guard.step(1.0, q, 0.0, gamepad=pad())
    assert guard.sequencer.state == "land"
    guard.step(1.1, q, 0.0, gamepad=pad(surge=1.0, manual=True))
    assert guard.pilot == "auto" and guard.sequencer.state == "land" and guard.flying == "battery"
    guard = guarded()
    guard.battery = "low"
    guard.step(1.0, q, 0.0, gamepad=pad())
    assert guard.sequencer.state == "land"
    guard.step(1.1, q, 0.0, gamepad=pad(surge=1.0))  # the pilot's act, newer than the low battery's landing
    assert guard.pilot == "assisted" and guard.flying == "gamepad" and guard.sequencer.state == "hold"


def test_a_gamepad_lost_during_a_batterys_landing_leaves_the_landing_alone():
    guard = guarded()
    q = (0.3, 0.0, 1.5)
    guard.step(1.0, q, 0.0, gamepad=pad(surge=1.0))
    assert guard.pilot == "assisted"
    guard.battery = "low"
    guard.step(1.1, q, 0.0, gamepad=pad(surge=1.0))
    assert guard.sequencer.state == "land" and guard.pilot == "auto"  # the landing outranks the pilot
    guard.step(1.2, q, 0.0, gamepad=pad(connected=False))
    assert guard.sequencer.state == "land" and guard.flying == "battery"
    assert set(guard.active) == {"battery_low", "gamepad_lost"}
