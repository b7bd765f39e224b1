"""The radio link's wire format: XBee API frames (NOTES-protocols.md) carrying our motor payload.

API frame: 7E | length (u16 BE, of the frame data) | frame data | checksum = 0xFF - (sum & 0xFF).
API mode 2 (AP=2) escapes 7E, 7D, 11, 13 after the start byte as 7D, b ^ 0x20.
Transmit Request (0x10): 10 | frame id | dest64 | dest16 (FFFE) | radius | options | RF data.
Receive Packet (0x90): 90 | src64 | src16 | options | RF data (what the board's XBee hands over).

RF data, 17 bytes, big-endian: 'B' | version 1 | seq u32 | flags u8 (bit 0 armed, bit 1 estop) |
M1..M4 int16 | CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) of the 15 bytes before it.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

START = 0x7E
ESCAPE = 0x7D
XON, XOFF = 0x11, 0x13
TRANSMIT_REQUEST = 0x10
RECEIVE_PACKET = 0x90
TRANSMIT_STATUS = 0x8B
MAGIC = 0x42
PAYLOAD_VERSION = 1
PAYLOAD = struct.Struct(">BBIB4h")
PAYLOAD_LEN = PAYLOAD.size + 2
BROADCAST64 = 0x000000000000FFFF
FLAG_ARMED, FLAG_ESTOP = 0x01, 0x02


class FrameError(ValueError):
    """A frame or payload that must not drive the motors; the reason names what was wrong."""


def crc16_ccitt(data: bytes) -> int:
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


@dataclass(frozen=True)
class MotorPayload:
    seq: int
    armed: bool
    estop: bool
    motors: tuple[int, int, int, int]  # M1..M4, command units

    def encode(self) -> bytes:
        if not 0 <= self.seq < 2**32:
            raise ValueError(f"seq {self.seq} does not fit in u32")
        if any(not -32768 <= m <= 32767 for m in self.motors):
            raise ValueError(f"motor commands {self.motors} do not fit in int16")
        flags = (FLAG_ARMED if self.armed else 0) | (FLAG_ESTOP if self.estop else 0)
        body = PAYLOAD.pack(MAGIC, PAYLOAD_VERSION, self.seq, flags, *self.motors)
        return body + struct.pack(">H", crc16_ccitt(body))

    @classmethod
    def decode(cls, data: bytes) -> "MotorPayload":
        if len(data) != PAYLOAD_LEN:
            raise FrameError(f"payload: {len(data)} bytes, expected {PAYLOAD_LEN}")
        body, (crc,) = data[:-2], struct.unpack(">H", data[-2:])
        if crc16_ccitt(body) != crc:
            raise FrameError("payload: CRC mismatch")
        magic, version, seq, flags, *motors = PAYLOAD.unpack(body)
        if magic != MAGIC:
            raise FrameError(f"payload: magic byte {magic:#04x}, expected {MAGIC:#04x}")
        if version != PAYLOAD_VERSION:
            raise FrameError(f"payload: version {version}, expected {PAYLOAD_VERSION}")
        if flags & ~(FLAG_ARMED | FLAG_ESTOP):
            raise FrameError(f"payload: unknown flag bits {flags:#04x}")
        return cls(seq, bool(flags & FLAG_ARMED), bool(flags & FLAG_ESTOP), tuple(motors))


def checksum(frame_data: bytes) -> int:
    return 0xFF - (sum(frame_data) & 0xFF)


def escape(raw: bytes) -> bytes:
    """API mode 2: escape everything after the start byte."""
    out = bytearray(raw[:1])
    for b in raw[1:]:
        if b in (START, ESCAPE, XON, XOFF):
            out += bytes((ESCAPE, b ^ 0x20))
        else:
            out.append(b)
    return bytes(out)


def unescape(raw: bytes) -> bytes:
    out = bytearray()
    it = iter(raw)
    for b in it:
        if b == ESCAPE:
            try:
                out.append(next(it) ^ 0x20)
            except StopIteration:
                raise FrameError("frame: ends in an escape byte") from None
        else:
            out.append(b)
    return bytes(out)


def api_frame(frame_data: bytes, escaped: bool = False) -> bytes:
    raw = bytes((START,)) + struct.pack(">H", len(frame_data)) + frame_data + bytes((checksum(frame_data),))
    return escape(raw) if escaped else raw


def parse_api_frame(raw: bytes, escaped: bool = False) -> bytes:
    """The frame data of one complete API frame (FrameError on any defect)."""
    if escaped:
        raw = unescape(raw)
    if len(raw) < 5:
        raise FrameError(f"frame: {len(raw)} bytes is too short")
    if raw[0] != START:
        raise FrameError(f"frame: starts with {raw[0]:#04x}, not 0x7e")
    (length,) = struct.unpack(">H", raw[1:3])
    if len(raw) != length + 4:
        raise FrameError(f"frame: length field {length} but {len(raw) - 4} bytes of frame data")
    data = raw[3:-1]
    if checksum(data) != raw[-1]:
        raise FrameError("frame: checksum mismatch")
    return data


def transmit_request(payload: bytes, dest64: int = BROADCAST64, frame_id: int = 0, escaped: bool = False) -> bytes:
    """A 0x10 Transmit Request carrying `payload` (frame id 0: no status reply)."""
    data = bytes((TRANSMIT_REQUEST, frame_id)) + dest64.to_bytes(8, "big") + b"\xff\xfe\x00\x00" + payload
    return api_frame(data, escaped)


def parse_transmit_request(frame_data: bytes) -> tuple[int, int, bytes]:
    """(frame id, dest64, RF data) of a 0x10 frame's data."""
    if not frame_data or frame_data[0] != TRANSMIT_REQUEST:
        kind = f"{frame_data[0]:#04x}" if frame_data else "empty"
        raise FrameError(f"frame: type {kind}, expected a transmit request (0x10)")
    if len(frame_data) < 14:
        raise FrameError("frame: transmit request shorter than its header")
    return frame_data[1], int.from_bytes(frame_data[2:10], "big"), bytes(frame_data[14:])


def motor_frame(payload: MotorPayload, dest64: int = BROADCAST64, frame_id: int = 0, escaped: bool = False) -> bytes:
    return transmit_request(payload.encode(), dest64, frame_id, escaped)


def parse_motor_frame(raw: bytes, escaped: bool = False) -> MotorPayload:
    _, _, data = parse_transmit_request(parse_api_frame(raw, escaped))
    return MotorPayload.decode(data)
