"""The prototype's lab path (thesis chapter 3): the board's range readings in its telemetry, read back
from PROTOCOL.md's layout with separate code (struct, binascii's CRC-CCITT) and digi-xbee's frame
classes; the pulse as an altitude; the board's clock on the host's; altitude missions; and the
in-process twin of the path with the tolerance the EZ1's inch implies."""

from __future__ import annotations

import binascii
import struct
from dataclasses import replace

import numpy as np
import pytest
from digi.xbee.models.mode import OperatingMode
from digi.xbee.packets.common import TransmitPacket

from blimp_core.base import config

from blimp_core.hw import radio, radio_auth, siphash
from blimp_core.hw.telemetry import RangeField, Telemetry

from blimp_core.analysis import scenario_files, scenarios
from blimp_core.gnc.altitude import AltitudeGains
from blimp_core.gnc.flight import disturbance_scaled
from blimp_core.hw.board import Board
from blimp_core.gnc.mission import MissionError, Volume, parse_mission
from blimp_core.gnc.sequencer import Sequencer
from blimp_core.hw.rangefinder import BoardClock, pulse_width_us, reading_of

HOST = 0x0013A20040000001
KEY = bytes(range(16))
# the tolerance of the path: the in-process twin (the same readings, the same chain) settles within it;
# measured 0.040, 0.064, 0.113 m over the last 50 s of altitude-1, -2, -3 (README, the prototype)
SETTLED = 0.12
SCALE = 0.05  # [controllers] altitude_disturbance_scale of deploy/sim-prototype.toml and lab-prototype.toml


def protocol_report(board_ms: int, last_seq: int, accepted: int, rejected: int, status: int,
                    range_section: tuple[int, int, int, int] | None = None, battery_mv: int | None = None,
                    session: int | None = None) -> bytes:
    """A telemetry payload as PROTOCOL.md 4 lays it out, written here from its tables (not from the
    decoder): the head, the sections byte, the range section (age, seq, ms, width), the battery section
    (mV), the CRC, and the MAC when a session is given."""
    sections = (0x01 if range_section else 0) | (0x02 if battery_mv is not None else 0) | (0x80 if session else 0)
    body = struct.pack(">cBLLLHBB", b"T", 4, board_ms, last_seq, accepted, rejected, status, sections)
    if range_section:
        body += struct.pack(">HLLH", *range_section)
    if battery_mv is not None:
        body += struct.pack(">H", battery_mv)
    body += binascii.crc_hqx(body, 0xFFFF).to_bytes(2, "big")  # CRC-16/CCITT-FALSE
    if session:
        body += siphash.siphash24(KEY, body + session.to_bytes(8, "big")).to_bytes(8, "little")
    return body


def board_report(board: Board, t: float) -> bytes:
    """The RF data of the board's next transmit request, read with digi-xbee's 0x10 class."""
    raw = board.take_output(t)
    packet = TransmitPacket.create_packet(bytearray(raw), OperatingMode.API_MODE)
    assert packet.frame_id == 0 and str(packet.x64bit_dest_addr) == f"{HOST:016X}"
    return bytes(packet.rf_data)


def test_the_boards_range_report_is_protocol_mds_layout_and_decodes():
    board = Board(u_max=255, telemetry=True, ultrasonic=True, host64=HOST, telemetry_period=0.1)
    assert board.take_output(0.0) == b""  # nothing to report before a reading or a command
    board.range_reading(0.5, 294)  # 2 inches
    rf = board_report(board, 0.52)
    assert rf == protocol_report(520, 0, 0, 0, 0x08, (0xFFFF, 0, 500, 294))
    report = Telemetry.decode(rf)
    assert report.has_range and report.command_age_ms is None and not report.authenticated
    assert report.reading == RangeField(0, 500, 294) and report.battery_mv is None
    board.range_reading(0.6, 0)  # no pulse: reported too, counted lost by the board
    rf = board_report(board, 0.61)
    assert Telemetry.decode(rf).reading == RangeField(1, 600, 0)
    assert board.stats.readings == 2 and board.stats.readings_lost == 1
    for bit in range(8 * len(rf)):  # every single bit flip is refused, naming what is wrong
        bad = bytearray(rf)
        bad[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(radio.FrameError, match="telemetry: "):
            Telemetry.decode(bytes(bad))
    plain = Telemetry.decode(protocol_report(5, 6, 7, 0, 1))  # a board without the sensor (the V2's)
    assert (plain.board_ms, plain.last_seq, plain.link_up, plain.reading, plain.has_range) == (5, 6, True, None, False)
    with pytest.raises(radio.FrameError, match="status bits"):  # a reading flag without a range section
        Telemetry.decode(protocol_report(5, 6, 7, 0, 0x08))
    unknown = bytearray(protocol_report(5, 6, 7, 0, 1))
    unknown[17] = 0x04  # a section this host does not know: its length neither
    unknown[-2:] = binascii.crc_hqx(bytes(unknown[:-2]), 0xFFFF).to_bytes(2, "big")
    with pytest.raises(radio.FrameError, match="unknown sections 0x04"):
        Telemetry.decode(bytes(unknown))


def test_a_keyed_boards_reports_carry_the_sessions_mac_and_a_forgery_is_refused():
    from blimp_core.hw.xbee_link import receive_frame

    board = Board(u_max=255, telemetry=True, ultrasonic=True, host64=HOST, key=KEY, boot_id=7)
    host = radio_auth.HostSession(KEY)

    def to_board(rf: bytes) -> None:
        board.receive(0.0, receive_frame("digimesh", rf, HOST, 0xFFFE, False))

    board.range_reading(0.1, 1470)
    assert not Telemetry.decode(board_report(board, 0.1)).authenticated  # no session yet: open, not flown on
    to_board(host.start())
    to_board(host.answer(board_report(board, 0.2)))
    assert host.answer(board_report(board, 0.3)) is None and host.ready
    board.range_reading(0.4, 1470)
    rf = board_report(board, 0.4)
    assert rf == protocol_report(400, 0, 0, 0, 0x08, (0xFFFF, 1, 400, 1470), session=host.session)
    report = Telemetry.decode(rf, host)
    assert report.authenticated and report.reading.width_us == 1470
    with pytest.raises(radio.FrameError, match="no session to check it"):
        Telemetry.decode(rf)
    forged = protocol_report(400, 0, 0, 0, 0x08, (0xFFFF, 2, 400, 0))  # anyone can make an open report
    assert not Telemetry.decode(forged, host).authenticated  # decoded, but the bridge does not fly on it
    other = radio_auth.HostSession(bytes(16))
    other.session = host.session
    with pytest.raises(radio.FrameError, match="MAC does not verify"):
        Telemetry.decode(rf[:-8] + siphash.siphash24(bytes(16), rf[:-8] + host.session.to_bytes(8, "big"))
                               .to_bytes(8, "little"), host)


def test_a_keyed_v2_report_carries_its_battery_under_the_mac_and_a_forged_voltage_is_refused():
    """The V2 (no range sensor) with a key: every report in a session carries the MAC, the battery section
    under it; a voltage changed in flight, or a report made with another key, does not verify, and an open
    report's voltage is not authenticated (the radio bridge uses none of it)."""
    from blimp_core.hw.xbee_link import receive_frame

    board = Board(u_max=1000, telemetry=True, host64=HOST, key=KEY, boot_id=9)
    host = radio_auth.HostSession(KEY)
    board.battery_reading(7412)
    board.receive(0.0, receive_frame("digimesh", host.start(), HOST, 0xFFFE, False))
    board.receive(0.1, receive_frame("digimesh", host.answer(board_report(board, 0.1)), HOST, 0xFFFE, False))
    assert host.answer(board_report(board, 0.2)) is None and host.ready
    board.receive(0.3, receive_frame("digimesh", host.command(3, True, False, (0, 0, 0, 0)), HOST, 0xFFFE, False))
    rf = board_report(board, 0.3)
    assert rf == protocol_report(300, 3, 1, 0, 0x03, battery_mv=7412, session=host.session)
    report = Telemetry.decode(rf, host)
    assert report.authenticated and report.battery_mv == 7412 and not report.has_range
    forged = bytearray(rf)
    forged[18:20] = (8400).to_bytes(2, "big")  # a full pack, said by someone else
    forged[20:22] = binascii.crc_hqx(bytes(forged[:20]), 0xFFFF).to_bytes(2, "big")  # the CRC made good too
    with pytest.raises(radio.FrameError, match="MAC does not verify"):
        Telemetry.decode(bytes(forged), host)
    open_report = protocol_report(300, 3, 1, 0, 0x03, battery_mv=8400)
    assert not Telemetry.decode(open_report, host).authenticated


def test_a_pulse_becomes_an_altitude_or_a_reading_not_to_fly_on():
    assert reading_of(0).problem == "lost" and not reading_of(0).valid
    assert reading_of(255 * 147).problem == "out_of_range" and reading_of(73).problem == "out_of_range"  # 0 inches
    assert reading_of(254 * 147).valid and reading_of(254 * 147).inches == 254
    assert reading_of(147 * 79 + 73).inches == 79 and reading_of(147 * 79 + 74).inches == 80  # rounded
    assert reading_of(147 * 79, offset=0.1).z == pytest.approx(79 * 0.0254 + 0.1)
    assert pulse_width_us(0.0) == 6 * 147  # the EZ1's 6-inch minimum: a blimp on the floor reads 15 cm
    assert pulse_width_us(9.0) == 255 * 147  # no echo within 6.45 m: its limit, out of range
    for z in np.linspace(0.2, 6.4, 200):  # whole inches: within half an inch
        assert abs(reading_of(pulse_width_us(z)).z - z) <= 0.0127 + 1e-12


def test_the_boards_clock_is_mapped_with_the_round_trips_delay():
    clock = BoardClock(window=20)
    rng = np.random.default_rng(1)
    offset, one_way = 1000.0, 0.012  # the board booted 1000 s before the host's clock began
    for k in range(50):
        sent = 0.1 * k
        clock.sent(k, sent)
        taken = sent + one_way + rng.uniform(0.0, 0.005)  # queueing on the way up
        report = taken + rng.uniform(0.0, 0.1)  # the board reports when its next reading is due
        arrival = report + one_way + rng.uniform(0.0, 0.005)  # and down
        board_ms = round((report - offset) * 1000) % (1 << 32)
        clock.report(arrival, board_ms, k, round((report - taken) * 1000))
    assert clock.delay == pytest.approx(one_way, abs=0.004)
    reading_ms = round((4.0 - offset) * 1000) % (1 << 32)
    assert clock.host_time(reading_ms) == pytest.approx(4.0, abs=0.005)
    clock.sent(50, 10.0)
    clock.report(10.03, 80, 50, 10)  # the board rebooted: its time from 0 again, mapped afresh
    assert clock.delay == pytest.approx(0.01) and clock.host_time(80) == pytest.approx(10.02)
    fresh = BoardClock()
    fresh.report(5.0, 2000, None, None)  # no command yet: the delay taken as 0
    assert fresh.delay == 0.0 and fresh.host_time(2000) == 5.0


def test_altitude_missions_step_the_reference_and_name_what_is_wrong():
    volume = Volume((-3.0, -3.0, 0.0), (3.0, 3.0, 3.5), 0.3)
    mission = parse_mission({"mission": {"kind": "altitude"}, "setpoint": [{"z": 2.0, "hold": 5.0}]}, volume)
    assert mission.altitude_only and mission.steps and mission.waypoints[0].position == (0.0, 0.0, 2.0)
    seq = Sequencer(mission, volume)
    seq.start(0.0, (0.0, 0.0, 0.15))
    ref = seq.step(0.0, (0.0, 0.0, 0.15), 0.0)
    assert (ref.mode, ref.z, ref.z_dot, ref.z_ddot) == ("position", 2.0, 0.0, 0.0)  # a step, as in 3.5.2
    for k in range(1, 80):  # arrived and held: no yaw mode (nothing planar)
        ref = seq.step(0.1 * k, (0.0, 0.0, 1.98), 0.0)
        assert ref.mode == "position" or seq.completed
    assert seq.completed
    ramped = parse_mission({"mission": {"kind": "altitude", "speed": 0.1}, "setpoint": [{"z": 2.0}]}, volume)
    assert not ramped.steps
    for raw, message in (({"mission": {"kind": "altitude"}, "setpoint": [{"hold": 1.0}]}, "setpoint #1: needs z"),
                         ({"mission": {"kind": "altitude"}, "setpoint": [{"z": 3.4}]}, "z = 3.4 m is outside"),
                         ({"mission": {"kind": "altitude"}, "setpoint": [{"z": 1.0, "yaw": 1.0}]}, "unknown key 'yaw'"),
                         ({"mission": {"kind": "altitude", "takeoff_altitude": 1.0}, "setpoint": [{"z": 1.0}]},
                          "takeoff_altitude"),
                         ({"mission": {"kind": "altitude"}, "waypoint": [{"position": [0, 0, 1]}]}, "unknown table"),
                         ({"mission": {"kind": "lap"}, "waypoint": []}, "kind 'lap'")):
        with pytest.raises(MissionError, match=message):
            parse_mission(raw, volume, "m.toml")


def test_an_ultrasonic_deployment_runs_at_the_sensors_rate_or_says_which_key():
    assert config.load("deploy/sim-prototype.toml")["vehicle"]["sensing"] == "ultrasonic"
    assert config.load("deploy/lab-prototype.toml")["controllers"]["altitude_disturbance_scale"] == SCALE
    for sets, message in ((["controllers.rate=100"], r"\[controllers\] rate = 100: .* set it to 10"),
                          (["sim.rate=100"], r"\[sim\] rate = 100: .* set it to 10"),
                          (['sim.plant="6dof"'], r"\[sim\] plant"),
                          (["sim.delay=[0.6]"], r"\[sim\] delay"),
                          (['processes.planar={app="planar_controller"}'], r"\[processes.planar\]: .* leave out planar")):
        with pytest.raises(config.ConfigError, match=message):
            config.load("deploy/sim-prototype.toml", sets)
    from conftest import blimp_here

    waypoints = blimp_here("sim", "--config", "deploy/sim-prototype.toml", "--mission", "deploy/missions/waypoints.toml")
    assert waypoints.returncode == 2 and "measures altitude only: fly an altitude mission" in waypoints.stderr


@pytest.mark.parametrize("name", ["altitude-1", "altitude-2", "altitude-3"])
def test_the_paths_twin_settles_within_the_tolerance(name):
    """The lab path in one process: the EZ1's whole inches and the board's duty counts, the chain as the
    prototype's deployments set it (the multi-process path flies exactly this: test_prototype_flight)."""
    spec = replace(scenario_files.NAMED[name], sensor="ultrasonic", gains=disturbance_scaled(AltitudeGains(), SCALE))
    assert scenarios.settled_error(spec, scenarios.run_altitude(spec)) <= SETTLED


def test_the_thesis_disturbance_differentiator_does_not_hold_on_whole_inches():
    """The same chain with the thesis's d_z differentiator (scale 1) turns the inch into a d_z estimate
    chattering by +-120 and oscillates by metres: why the prototype's deployments slow it."""
    spec = replace(scenario_files.NAMED["altitude-1"], sensor="ultrasonic", gains=AltitudeGains())
    assert scenarios.settled_error(spec, scenarios.run_altitude(spec)) > 0.5
