"""The radio frame codec against digi-xbee's packet classes (the board's side: tests/test_board.py)."""

from __future__ import annotations

import pytest
from digi.xbee.models.address import XBee16BitAddress, XBee64BitAddress
from digi.xbee.models.mode import OperatingMode
from digi.xbee.packets.base import XBeePacket
from digi.xbee.packets.common import TransmitPacket
from hypothesis import given, settings
from hypothesis import strategies as st

from blimp_core.hw import radio
from blimp_core.hw.radio import FrameError, MotorPayload, motor_frame, parse_motor_frame

DEST = 0x0013A20040A1B2C3  # a Digi address: always contains a byte API mode 2 escapes


@pytest.mark.parametrize("escaped", [False, True], ids=["API1", "API2"])
def test_our_frames_parse_with_digi_xbee(escaped):
    payload = MotorPayload(123456, True, False, (250, -1000, 1000, -7))
    raw = motor_frame(payload, DEST, frame_id=5, escaped=escaped)
    data = XBeePacket.unescape_data(bytearray(raw)) if escaped else bytearray(raw)
    mode = OperatingMode.ESCAPED_API_MODE if escaped else OperatingMode.API_MODE
    packet = TransmitPacket.create_packet(data, mode)
    assert str(packet.x64bit_dest_addr) == "0013A20040A1B2C3" and packet.frame_id == 5
    assert bytes(packet.rf_data) == payload.encode()
    assert bytes(packet.output(escaped=escaped)) == raw


@pytest.mark.parametrize("escaped", [False, True], ids=["API1", "API2"])
def test_digi_xbee_frames_parse_with_ours(escaped):
    payload = MotorPayload(9, False, True, (1, 2, 3, 4))
    packet = TransmitPacket(0, XBee64BitAddress.from_hex_string("0013A20040A1B2C3"), XBee16BitAddress.UNKNOWN_ADDRESS,
                            0, 0, rf_data=bytearray(payload.encode()))
    raw = bytes(packet.output(escaped=escaped))
    assert parse_motor_frame(raw, escaped) == payload


@given(st.binary(min_size=1, max_size=60))
@settings(max_examples=300)
def test_any_bytes_are_a_payload_or_a_frame_error(raw):
    try:
        parse_motor_frame(raw)
    except FrameError as err:
        assert str(err).startswith(("frame:", "payload:"))


def test_int16_overflow_is_refused_when_encoding():
    with pytest.raises(ValueError, match="int16"):
        MotorPayload(1, True, False, (40000, 0, 0, 0)).encode()


def test_checksum_and_escaping_by_hand():
    frame = radio.api_frame(b"\x10\x01")
    assert frame == b"\x7e\x00\x02\x10\x01\xee"  # 0xFF - (0x10 + 0x01)
    assert radio.escape(b"\x7e\x7e\x7d\x11\x13\x01") == b"\x7e\x7d\x5e\x7d\x5d\x7d\x31\x7d\x33\x01"
    assert radio.unescape(radio.escape(b"\x7e\x13\x7e")) == b"\x7e\x13\x7e"
    assert radio.crc16_ccitt(b"123456789") == 0x29B1  # the standard check value of CRC-16/CCITT-FALSE
