"""The board's report, back over the radio (firmware/PROTOCOL.md 4): one layout, version 4, a head, a
sections byte naming which sections follow (the range sensor's reading, the battery; a new field of the
board is a new section bit, not a new version), the CRC, and in a keyed board's session its MAC."""

from __future__ import annotations

import struct
from dataclasses import dataclass

from blimp_core.hw.siphash import mac
from blimp_core.hw.radio import FrameError, crc16_ccitt


TELEMETRY = struct.Struct(">BBIIIHBB")  # its head, before the sections; firmware/PROTOCOL.md 4
TELEMETRY_MAGIC, TELEMETRY_VERSION = 0x54, 4
SECTION_MAC = 0x80  # the sections byte: a MAC follows the CRC


# the sections a report may carry, in the order of their bits: (bit, name, layout); a new field of the
# board is a new row (and its bit in firmware/core/board.h), not a new version
SECTIONS = ((0x01, "range", struct.Struct(">HIIH")),  # the command's age ms, reading seq, its ms, its width us
            (0x02, "battery", struct.Struct(">H")))  # the battery's mV
MAC_LEN = 8  # bytes of SipHash-2-4 output (PROTOCOL.md 3.2)
NO_COMMAND_AGE = 0xFFFF


@dataclass(frozen=True)
class RangeField:
    """The range sensor's newest reading in a report (its range section)."""

    seq: int  # the board's count of readings
    board_ms: int  # when its ranging started, board time
    width_us: int  # its pulse, raw (0: none came)


@dataclass(frozen=True)
class Telemetry:
    """The board's report (firmware/PROTOCOL.md 4): 'T' | version 4 | board ms u32 | last seq u32 | accepted
    u32 | rejected u16 (saturating) | status (bit 0 link up, 1 armed, 2 estop, 3 a range reading) | sections
    | the sections named there, in bit order (SECTIONS) | CRC-16 | a MAC of the session (bit 7 of the
    sections: a board with a key, in a session)."""

    board_ms: int
    last_seq: int
    accepted: int
    rejected: int
    link_up: bool
    armed: bool
    estop: bool
    sections: int = 0  # the sections byte
    command_age_ms: int | None = None  # ms from the newest command's taking to this report (None: none yet)
    reading: RangeField | None = None  # None: no range sensor, or no reading yet
    battery_mv: int | None = None  # None: the board does not measure its battery (or not yet)
    authenticated: bool = False  # a MAC, verified for our session

    @property
    def has_range(self) -> bool:
        return bool(self.sections & 0x01)

    @classmethod
    def decode(cls, data: bytes, session: "HostSession | None" = None, verify: bool = True) -> "Telemetry":
        """FrameError names what is wrong; a report with a MAC needs the session whose MAC it carries
        (verify=False: read it unchecked, `authenticated` False: blimp doctor, which opens no session)."""
        version = data[1] if len(data) >= 2 and data[0] == TELEMETRY_MAGIC else None
        if version != TELEMETRY_VERSION:
            raise FrameError(f"telemetry: magic {data[:1].hex() or 'none'} version {version}, expected "
                             f"{TELEMETRY_MAGIC:#04x} version {TELEMETRY_VERSION}")
        if len(data) < TELEMETRY.size + 2:
            raise FrameError(f"telemetry: {len(data)} bytes, shorter than its head and CRC ({TELEMETRY.size + 2})")
        *_, sections = TELEMETRY.unpack(data[:TELEMETRY.size])
        known = SECTION_MAC | sum(bit for bit, _, _ in SECTIONS)
        if sections & ~known:
            raise FrameError(f"telemetry: unknown sections {sections & ~known:#04x} (their length is not known)")
        body = TELEMETRY.size + sum(layout.size for bit, _, layout in SECTIONS if sections & bit)
        size = body + 2 + (MAC_LEN if sections & SECTION_MAC else 0)
        if len(data) != size:
            raise FrameError(f"telemetry: {len(data)} bytes, expected {size} for sections {sections:#04x}")
        if crc16_ccitt(data[:body]) != int.from_bytes(data[body:body + 2], "big"):
            raise FrameError("telemetry: CRC mismatch")
        if sections & SECTION_MAC and verify:
            if session is None or session.session is None:
                raise FrameError("telemetry: authenticated (a MAC), but no session to check it with")
            if mac(session.key, data[:body + 2] + session.session.to_bytes(8, "big")) != data[body + 2:]:
                raise FrameError("telemetry: MAC does not verify for our session (forged, or another session)")
        _, _, board_ms, last_seq, accepted, rejected, status, _ = TELEMETRY.unpack(data[:TELEMETRY.size])
        if status & ~0x0F or (not sections & 0x01 and status & 0x08):
            raise FrameError(f"telemetry: unknown status bits {status:#04x}")
        fields: dict = {}
        at = TELEMETRY.size
        for bit, name, layout in SECTIONS:
            if sections & bit:
                fields[name] = layout.unpack(data[at:at + layout.size])
                at += layout.size
        age, reading, battery = None, None, None
        if "range" in fields:
            age_ms, seq, reading_ms, width = fields["range"]
            age = None if age_ms == NO_COMMAND_AGE else age_ms
            reading = RangeField(seq, reading_ms, width) if status & 0x08 else None
        if "battery" in fields:
            (battery,) = fields["battery"]
        return cls(board_ms, last_seq, accepted, rejected, bool(status & 1), bool(status & 2), bool(status & 4),
                   sections, age, reading, battery, bool(sections & SECTION_MAC) and verify)
