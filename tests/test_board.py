"""The board's firmware core (firmware/core/board.c, built for this host, called through ctypes): fed
receive frames that digi-xbee's packet classes build from Digi's layouts (0x90, 0x80, 0x81, API 1 and
2), transparent envelopes built here from firmware/PROTOCOL.md, and byte streams of every kind of
damage; its telemetry read back with digi-xbee's transmit packet classes."""

from __future__ import annotations

import pytest
from digi.xbee.models.address import XBee16BitAddress, XBee64BitAddress
from digi.xbee.models.mode import OperatingMode
from digi.xbee.packets.base import XBeePacket
from digi.xbee.packets.common import ReceivePacket, TransmitPacket
from digi.xbee.packets.raw import RX16Packet, RX64Packet, TX64Packet
from conftest import examples
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from blimp_core.hw import radio
from blimp_core.hw.telemetry import Telemetry
from blimp_core.hw.board import Board, MotorDrive, drive_of
from blimp_core.hw.radio import MotorPayload
from blimp_core.hw.xbee_link import HOST16, HOST64, receive_frame

FORMS = [("digimesh", "api1"), ("digimesh", "api2"), ("802.15.4", "api1"), ("802.15.4", "api2"),
         ("802.15.4-16", "api1"), ("802.15.4-16", "api2"), ("transparent", "transparent")]
IDS = [f"{form}-{link}" for form, link in FORMS]


def board_for(form: str, link: str, **kw) -> Board:
    sixteen = form == "802.15.4-16"
    return Board(link=link, family="802.15.4" if form.startswith("802") else "digimesh",
                 host64=0 if sixteen else HOST64, host16=HOST16 if sixteen else 0xFFFE, **kw)


def digi_frame(form: str, link: str, rf: bytes, source64: int = HOST64, source16: int = HOST16) -> bytes:
    """The receive frame the blimp's XBee hands its UART, built by digi-xbee (transparent: PROTOCOL.md's
    envelope, by hand: 7E | length | payload | 0xFF - sum)."""
    if form == "transparent":
        return bytes((0x7E,)) + len(rf).to_bytes(2, "big") + rf + bytes((0xFF - (sum(rf) & 0xFF),))
    a64, a16 = XBee64BitAddress.from_hex_string(f"{source64:016X}"), XBee16BitAddress.from_hex_string(f"{source16:04X}")
    packet = {"digimesh": lambda: ReceivePacket(a64, XBee16BitAddress.UNKNOWN_ADDRESS, 0x01, bytearray(rf)),
              "802.15.4": lambda: RX64Packet(a64, 40, 0x00, bytearray(rf)),
              "802.15.4-16": lambda: RX16Packet(a16, 40, 0x00, bytearray(rf))}[form]()
    return bytes(packet.output(escaped=link == "api2"))


@pytest.mark.parametrize("form,link", FORMS, ids=IDS)
def test_receive_frames_built_by_digi_xbee_drive_the_motors_per_table_b1(form, link):
    board = board_for(form, link)
    payload = MotorPayload(7, True, False, (600, -400, 0, 1000))
    raw = digi_frame(form, link, payload.encode())
    assert raw == receive_frame(form, payload.encode(), HOST64, HOST16, link == "api2")  # the simulator's XBee
    assert board.receive(1.0, raw) and board.payload == payload and board.last_seq == 7
    assert board.drives(1.0) == (MotorDrive(600, 1, 0), MotorDrive(400, 0, 1), MotorDrive(0, 0, 0),
                                 MotorDrive(1000, 1, 0))  # Table B.1: 60 % forward, 40 % backward
    assert board.drives(1.0)[0].duty == 0.6 and board.motors(1.3) == (600.0, -400.0, 0.0, 1000.0)
    assert board.motors(1.301) == (0.0, 0.0, 0.0, 0.0)  # no valid frame for longer than the link timeout


@pytest.mark.parametrize("form,link", FORMS, ids=IDS)
def test_telemetry_goes_back_in_the_familys_transmit_frame(form, link):
    board = board_for(form, link, telemetry=True, telemetry_period=0.1)
    for k, t in enumerate((1.0, 1.01, 1.2), start=1):
        assert board.receive(t, digi_frame(form, link, MotorPayload(k, True, False, (1, 2, 3, 4)).encode()))
        out = board.take_output(t)
        if t == 1.01:
            assert out == b""  # at most one a telemetry period
            continue
        if form == "transparent":
            assert out[0] == 0x7E and int.from_bytes(out[1:3], "big") == len(out) - 4
            rf = out[3:-1]
        else:
            data = XBeePacket.unescape_data(bytearray(out)) if link == "api2" else bytearray(out)
            cls = TX64Packet if form.startswith("802") else TransmitPacket
            packet = cls.create_packet(data, OperatingMode.API_MODE)
            assert packet.frame_id == 0  # no transmit status wanted
            if form != "802.15.4-16":
                assert str(packet.x64bit_dest_addr) == f"{HOST64:016X}"
            rf = bytes(packet.rf_data)
        telemetry = Telemetry.decode(rf)
        assert (telemetry.board_ms, telemetry.last_seq, telemetry.accepted) == (round(t * 1000), k, k)
        assert telemetry.link_up and telemetry.armed and not telemetry.estop and telemetry.rejected == 0


@pytest.mark.parametrize("form,link", FORMS, ids=IDS)
def test_every_single_bit_flip_of_a_frame_is_refused(form, link):
    board = board_for(form, link)
    good = digi_frame(form, link, MotorPayload(1, True, False, (100, 200, 300, 400)).encode())
    t = 0.0
    for i in range(len(good) * 8):
        flipped = bytearray(good)
        flipped[i // 8] ^= 1 << (i % 8)
        t += 0.01  # apart, as frames come: a frame cut short by a flip ends at the pause
        board.feed(t, bytes(flipped))
        assert board.motors(t) == (0.0, 0.0, 0.0, 0.0), f"bit {i}"
    assert board.accepted == 0
    assert board.receive(t + 0.01, good)  # and the next good frame is taken


def test_what_the_board_refuses_and_why():
    board = Board(host64=HOST64)
    frame = lambda p, source=HOST64: digi_frame("digimesh", "api1", p.encode(), source)  # noqa: E731
    assert board.receive(1.0, frame(MotorPayload(5, True, False, (600, 0, 0, 0))))
    assert not board.receive(1.01, frame(MotorPayload(5, True, False, (1, 1, 1, 1))))  # replayed seq
    assert not board.receive(1.02, frame(MotorPayload(9, True, False, (1, 1, 1, 1)), HOST64 + 1))  # another XBee
    assert not board.receive(1.03, digi_frame("digimesh", "api1", b"not a motor payload"))
    assert not board.receive(1.04, bytes.fromhex("7e000a") + bytes(10) + b"\xff")  # type 0x00: not a receive frame
    assert board.rejected == {"stale seq": 1, "address": 1, "payload": 1, "type": 1}
    assert board.receive(1.05, frame(MotorPayload(6, True, True, (500, 500, 500, 500))))
    assert board.motors(1.05) == (0.0, 0.0, 0.0, 0.0)  # estop
    assert board.receive(1.06, frame(MotorPayload(7, False, False, (500, 500, 500, 500))))
    assert board.motors(1.06) == (0.0, 0.0, 0.0, 0.0)  # disarmed
    assert board.receive(1.07, frame(MotorPayload(7, False, False, (0, 0, 0, 0))))  # a disarm may repeat its seq
    modem_status = bytes.fromhex("7e00028a0075")  # the board's own XBee: ignored, not refused
    assert not board.receive(1.08, modem_status) and board.stats.ignored == 1 and board.rejected_total == 4
    assert drive_of(-255, 255) == MotorDrive(1000, 0, 1) and drive_of(51, 255) == MotorDrive(200, 1, 0)
    assert drive_of(2000, 1000) == MotorDrive(1000, 1, 0)  # saturated


def test_a_frame_cut_short_costs_only_itself():
    board = Board()
    good = [digi_frame("digimesh", "api1", MotorPayload(k, True, False, (k, 0, 0, 0)).encode()) for k in (1, 2)]
    board.feed(0.0, good[0][:-6])  # the rest never comes
    assert board.receive(0.01, good[1]) and board.last_seq == 2  # after a pause: the cut frame is dropped
    assert board.rejected["frame"] == 1


def _genuine(seq: int, motors) -> MotorPayload:
    return MotorPayload(seq, True, False, tuple(motors))


EVIL = (977, -977, 977, -977)  # motors no genuine command uses


def events():
    """What the board's UART may bring: genuine commands (seq rising), and frames that must drive nothing."""
    genuine = st.tuples(st.just("genuine"), st.lists(st.integers(-1000, 1000).filter(lambda m: abs(m) != 977),
                                                       min_size=4, max_size=4))
    return st.lists(st.one_of(
        genuine,
        st.tuples(st.just("noise"), st.binary(max_size=40)),
        st.tuples(st.just("cut"), st.integers(1, 28)),  # a genuine frame cut short
        st.tuples(st.just("repeat"), st.none()),  # the last genuine frame again
        st.tuples(st.just("other address"), st.none()),
        st.tuples(st.just("bad crc"), st.integers(0, 16)),
        st.tuples(st.just("old seq"), st.none()),
        st.tuples(st.just("flip"), st.integers(0, 8 * 30 - 1)),
    ), min_size=1, max_size=40)


@settings(max_examples=examples(150), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(FORMS), events(), st.booleans())
def test_no_byte_stream_turns_a_motor_it_should_not(form_link, stream, apart):
    """Whatever comes, the motors are zero or a genuine command the board was sent last (or earlier, within
    the link timeout); each genuine frame that comes apart from the others (a pause before it) is taken."""
    form, link = form_link
    board = board_for(form, link)
    seq, last_genuine, sent, t = 0, None, {}, 1.0
    for kind, arg in stream:
        t += 0.01 if apart else 0.0
        if kind == "genuine":
            seq += 1
            last_genuine = _genuine(seq, arg)
            sent[seq] = (t, last_genuine)
            raw = digi_frame(form, link, last_genuine.encode())
        elif kind == "noise":
            raw = arg
        elif kind == "cut":
            whole = digi_frame(form, link, _genuine(seq + 1000, EVIL).encode())
            raw = whole[:min(arg, len(whole) - 1)]
        elif kind == "repeat":
            raw = digi_frame(form, link, last_genuine.encode()) if last_genuine else b""
        elif kind == "other address":  # (transparent bytes carry no source: the session's MAC tells)
            raw = b"" if form == "transparent" else digi_frame(form, link, _genuine(seq + 1000, EVIL).encode(), HOST64 ^ 1, HOST16 ^ 1)
        elif kind == "bad crc":
            rf = bytearray(_genuine(seq + 1000, EVIL).encode())
            rf[arg] ^= 0x01 if arg < 15 else 0x80
            raw = digi_frame(form, link, bytes(rf))
        elif kind == "old seq":
            raw = digi_frame(form, link, _genuine(max(0, seq - 1), EVIL).encode()) if seq else b""
        else:
            good = bytearray(digi_frame(form, link, _genuine(seq + 1000, EVIL).encode()))
            good[(arg // 8) % len(good)] ^= 1 << (arg % 8)
            raw = bytes(good)
        taken = board.receive(t, raw)
        motors = board.motors(t)
        if motors != (0.0, 0.0, 0.0, 0.0):
            payload = board.payload
            assert payload.motors != EVIL and sent.get(payload.seq, (None, None))[1] == payload
            assert t - sent[payload.seq][0] <= 0.3 + 1e-9
            assert tuple(float(m) for m in payload.motors) == motors
        if kind == "genuine" and apart:
            assert taken and board.payload == last_genuine


def test_the_hosts_copies_of_the_c_structs_are_their_size_in_c():
    """blimp_core/hw/board.py's ctypes structs against sizeof in the compiled core: a field added in C and
    not here (or the other way round) would make every later field read wrong."""
    import ctypes

    from blimp_core.hw.board import STRUCTS, core

    lib = core()
    for function, struct in STRUCTS.items():
        assert getattr(lib, function)() == ctypes.sizeof(struct), struct.__name__
    assert set(STRUCTS) == {"bb_config_size", "bb_stats_size", "bb_command_size", "bb_drive_size"}


def test_a_measured_battery_is_in_every_report_after_it():
    board = Board(u_max=1000, telemetry=True, host64=HOST64)
    board.receive(0.0, receive_frame("digimesh", radio.MotorPayload(1, True, False, (0, 0, 0, 0)).encode(), HOST64,
                                     HOST16, False))
    first = Telemetry.decode(radio.parse_api_frame(board.take_output(0.0), False)[14:])
    assert first.battery_mv is None  # not measured yet: no battery section
    board.battery_reading(7395.4)
    board.receive(0.01, receive_frame("digimesh", radio.MotorPayload(2, True, False, (0, 0, 0, 0)).encode(), HOST64,
                                      HOST16, False))
    report = Telemetry.decode(radio.parse_api_frame(board.take_output(0.01), False)[14:])
    assert report.battery_mv == 7395 and report.sections == 0x02 and report.last_seq == 2
