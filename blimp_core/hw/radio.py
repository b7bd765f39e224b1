"""The radio link's wire format: XBee API frames carrying our motor payload (firmware/PROTOCOL.md has
every byte both ways; Digi's XBee manuals the frames).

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


MAX_FRAME_DATA = 512  # longer length fields are noise: resynchronise on the next start byte


class FrameReader:
    """Splits a serial byte stream into whole API frames (raw, as on the wire: escaped in API 2),
    resynchronising on the start byte. A candidate whose checksum fails is not a frame (in API 1 a
    0x7E may sit inside data): the scan goes on from the byte after its start. Bytes that belong to
    no frame are counted in `discarded`."""

    def __init__(self, escaped: bool = False):
        self.escaped = escaped
        self.buffer = bytearray()
        self.discarded = 0

    def feed(self, data: bytes) -> list[bytes]:
        self.buffer += data
        frames = []
        while True:
            start = self.buffer.find(bytes((START,)))
            if start < 0:
                self.discarded += len(self.buffer)
                self.buffer.clear()
                return frames
            if start:
                self.discarded += start
                del self.buffer[:start]
            end = self._frame_end()
            if end is None:
                return frames  # incomplete: wait for more bytes
            if end < 0:  # broken frame: drop its start byte and look again
                self.discarded += 1
                del self.buffer[:1]
                continue
            raw = bytes(self.buffer[:end])
            try:
                parse_api_frame(raw, self.escaped)
            except FrameError:  # a start byte inside data (API 1) or a damaged frame: look again after it
                self.discarded += 1
                del self.buffer[:1]
                continue
            frames.append(raw)
            del self.buffer[:end]

    def _frame_end(self) -> int | None:
        """Index after the frame that starts at 0; None if incomplete, -1 if it cannot be a frame."""
        out = bytearray()
        i, n = 1, len(self.buffer)
        needed = None
        while needed is None or len(out) < needed:
            if i >= n:
                return None
            b = self.buffer[i]
            if b == START and self.escaped:
                return -1  # API 2 escapes 0x7E everywhere else: a new frame began inside this one
            if self.escaped and b == ESCAPE:
                if i + 1 >= n:
                    return None
                b = self.buffer[i + 1] ^ 0x20
                i += 1
            out.append(b)
            i += 1
            if needed is None and len(out) == 2:
                length = int.from_bytes(out, "big")
                if length == 0 or length > MAX_FRAME_DATA:
                    return -1
                needed = 2 + length + 1
        return i


AT_COMMAND, AT_COMMAND_QUEUE, AT_RESPONSE = 0x08, 0x09, 0x88


def transmit_status(frame_id: int, delivery: int = 0, retries: int = 0, escaped: bool = False) -> bytes:
    """A 0x8B Transmit Status: delivery 0x00 ok, 0x21 no (network) ACK, 0x24 address not found."""
    return api_frame(bytes((TRANSMIT_STATUS, frame_id, 0xFF, 0xFE, retries, delivery, 0)), escaped)


def parse_transmit_status(frame_data: bytes) -> tuple[int, int]:
    """(frame id, delivery status) of a 0x8B frame's data."""
    if len(frame_data) != 7 or frame_data[0] != TRANSMIT_STATUS:
        raise FrameError("frame: not a transmit status (0x8b, 7 bytes)")
    return frame_data[1], frame_data[5]


def at_response(frame_id: int, command: bytes, value: bytes = b"", status: int = 0, escaped: bool = False) -> bytes:
    """A 0x88 AT Command Response."""
    return api_frame(bytes((AT_RESPONSE, frame_id)) + command[:2] + bytes((status,)) + value, escaped)


TX64_REQUEST, TX16_REQUEST, TX_STATUS_802154, RX64, RX16 = 0x00, 0x01, 0x89, 0x80, 0x81
FAMILIES = ("digimesh", "802.15.4")  # the frame set: 0x10/0x8B/0x90, or the legacy 0x00/0x89/0x80


def tx64_request(payload: bytes, dest64: int = BROADCAST64, frame_id: int = 0, escaped: bool = False) -> bytes:
    """An 802.15.4 0x00 TX Request (64-bit destination): 00 | frame id | dest64 | options | RF data."""
    return api_frame(bytes((TX64_REQUEST, frame_id)) + dest64.to_bytes(8, "big") + b"\x00" + payload, escaped)


def transparent_envelope(payload: bytes) -> bytes:
    """In transparent mode (AP = 0) the module adds no framing: the payload goes in an envelope of the
    API frame's shape, unescaped (firmware/PROTOCOL.md 2.3)."""
    return api_frame(payload)


@dataclass(frozen=True)
class XBeeMode:
    """How the host talks to its XBee: the family's frame set and the API mode (0: transparent)."""

    family: str = "digimesh"
    api_mode: int = 1

    def __post_init__(self):
        if self.family not in FAMILIES or self.api_mode not in (0, 1, 2):
            raise ValueError(f"XBee family {self.family!r} / API mode {self.api_mode}: expected one of {FAMILIES} "
                             "and 0 (transparent), 1 or 2")

    @property
    def escaped(self) -> bool:
        return self.api_mode == 2

    @property
    def transparent(self) -> bool:
        return self.api_mode == 0

    def describe(self) -> str:
        frames = {"digimesh": "0x10/0x8B/0x90", "802.15.4": "0x00/0x89/0x80"}[self.family]
        return "transparent (AP = 0)" if self.transparent else f"{self.family} frames {frames}, AP = {self.api_mode}"

    def frame(self, payload: MotorPayload, dest64: int, frame_id: int = 0) -> bytes:
        """The bytes to write to the module for one command (frame id 0: no status; none in transparent mode)."""
        return self.wrap(payload.encode(), dest64, frame_id)

    def wrap(self, data: bytes, dest64: int, frame_id: int = 0) -> bytes:
        """RF data in this family's transmit request (or the transparent envelope)."""
        if self.transparent:
            return transparent_envelope(data)
        if self.family == "802.15.4":
            return tx64_request(data, dest64, frame_id, self.escaped)
        return transmit_request(data, dest64, frame_id, self.escaped)

    def delivery(self, frame_data: bytes) -> tuple[int, bool] | None:
        """(frame id, delivered) of a transmit status of this family, None if the frame is not one."""
        if frame_data[:1] == bytes((TRANSMIT_STATUS,)):
            frame_id, status = parse_transmit_status(frame_data)
            return frame_id, status == 0
        if frame_data[:1] == bytes((TX_STATUS_802154,)):  # 89 | frame id | status (0 success, 1 no ACK, ...)
            if len(frame_data) != 3:
                raise FrameError("frame: not an 802.15.4 transmit status (0x89, 3 bytes)")
            return frame_data[1], frame_data[2] == 0
        return None

    def bytes_per_frame(self, dest64: int) -> int:
        """The bytes one command takes on the serial line: the frame to dest64 with an ordinary payload,
        and in API 2 one escaped byte more for it (4 of 256 byte values are escaped: a 17-byte payload
        has 0.27 on average; the header's escapes are counted exactly)."""
        raw = self.frame(MotorPayload(0, False, False, (0, 0, 0, 0)), dest64, 1)
        return len(raw) + (1 if self.escaped else 0)


def receive_payload(frame_data: bytes) -> tuple[int | None, bytes] | None:
    """(source64 or None, RF data) of a receive frame of any family (0x90, 0x80, 0x81), else None."""
    kind = frame_data[0] if frame_data else None
    if kind == RECEIVE_PACKET and len(frame_data) >= 12:
        return int.from_bytes(frame_data[1:9], "big"), bytes(frame_data[12:])
    if kind == RX64 and len(frame_data) >= 11:
        return int.from_bytes(frame_data[1:9], "big"), bytes(frame_data[11:])
    if kind == RX16 and len(frame_data) >= 5:
        return None, bytes(frame_data[5:])
    return None


# Module identification (ATHV, ATVR), after Digi's product manuals; tests/test_xbee_family.py checks it
# against digi-xbee's XBeeProtocol.determine_protocol. Series 1 (HV 0x17, 0x18) runs the legacy
# 802.15.4 firmware (VR 10xx: only 0x00/0x01 out, 0x89, 0x80/0x81 in) or DigiMesh 2.4 (VR 8xxx); every
# later module (Series 2 / ZB, S2C, XBee3) speaks the 0x10 frame set, its 802.15.4 firmware included.
SERIES1 = {0x17: "XB24-A", 0x18: "XBP24-A"}
LATER = {0x19: "XB24-B", 0x1A: "XBP24-B", 0x1E: "XBP24-B", 0x21: "XBP24C (S2C)", 0x22: "XB24C (S2C)",
         0x2D: "XBP24C TH (S2C)", 0x2E: "XB24C TH (S2C)", 0x30: "XBee PRO SMT (S2C)", 0x41: "XBee 3 SMT",
         0x42: "XBee 3 TH", 0x43: "XBee 3"}


def identify_module(hv: bytes, vr: bytes) -> tuple[str, str] | None:
    """(family, what it is) of a module from its HV and VR answers, None when we do not know it."""
    if not hv:
        return None
    kind, firmware = hv[0], vr.hex().upper()
    if kind in SERIES1:
        if len(firmware) == 4 and firmware.startswith("8"):
            return "digimesh", f"{SERIES1[kind]} with DigiMesh 2.4 firmware {firmware}"
        return "802.15.4", f"{SERIES1[kind]} (Series 1) with 802.15.4 firmware {firmware}"
    if kind in LATER:
        protocol = {"1": "Zigbee", "2": "802.15.4", "3": "DigiMesh", "9": "DigiMesh"}.get(firmware[:1], "Zigbee")
        return "digimesh", f"{LATER[kind]} with {protocol} firmware {firmware}"
    return None


def serial_bytes_per_second(baud: int) -> float:
    """What a UART at `baud` carries in 8N1: ten bits a byte."""
    return baud / 10.0


def baud_check(mode: XBeeMode, dest64: int, rate: float, baud: int) -> tuple[str, str]:
    """("ok" | "warn" | "fail", a line saying so) for `rate` commands a second at `baud` (BD)."""
    need = mode.bytes_per_frame(dest64) * rate
    have = serial_bytes_per_second(baud)
    bd = {1200: 0, 2400: 1, 4800: 2, 9600: 3, 19200: 4, 38400: 5, 57600: 6, 115200: 7, 230400: 8}.get(baud, "?")
    line = (f"{rate:.0f} commands/s of {mode.bytes_per_frame(dest64)} bytes need {need:.0f} B/s; {baud} baud "
            f"(BD = {bd}) carries {have:.0f} B/s")
    if need > have:
        return "fail", line + f": at most {int(have // mode.bytes_per_frame(dest64))} a second"
    if need > 0.8 * have:
        return "warn", line + " (over 80 %: little room for the transmit statuses' timing)"
    return "ok", line
