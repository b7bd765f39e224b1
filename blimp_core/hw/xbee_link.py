"""The radio between the host's XBee and the blimp's, emulated: what the two modules do with a frame.

The host writes a transmit request to its module (0x10 on DigiMesh/Zigbee/XBee3, 0x00 TX64 or 0x01
TX16 on 802.15.4); the module refuses a frame that is not whole and checksummed or not a transmit
request, and the board's module takes only what is addressed to it (its 64-bit address, its 16-bit
MY, or broadcast). The board's module hands its UART the receive frame of its family (0x90, 0x80
RX64 or 0x81 RX16) in its own API mode, or, in transparent mode (AP = 0), the RF data itself in the
payload's own envelope (7E | length | data | checksum, unescaped). What the board writes back (its
telemetry transmit request, or a transparent envelope) reaches the host's module, which hands the
host a receive frame of its family. Layouts: Digi's XBee/XBee-PRO 802.15.4 and DigiMesh manuals, as
the radio module says (blimp_core/hw/radio.py).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

from blimp_core.hw import radio, radio_auth

HOST64 = 0x0013A20040A1B2C3  # the host's XBee (SH, SL), as the emulated modules report it
BOARD64 = 0x0013A20040B1A2C3  # the board's XBee
HOST16, BOARD16 = 0x0001, 0x0002  # their MY (802.15.4 16-bit addresses)
BOARD_FORMS = ("digimesh", "802.15.4", "802.15.4-16", "transparent")  # what the board's module hands its UART
TX64, TX16, RX64, RX16 = 0x00, 0x01, 0x80, 0x81


def parse_transmit(frame_data: bytes) -> tuple[int | None, int | None, bytes]:
    """(dest64, dest16, RF data) of a transmit request: 0x10, 0x00 (TX64) or 0x01 (TX16)."""
    kind = frame_data[0] if frame_data else None
    if kind == radio.TRANSMIT_REQUEST and len(frame_data) >= 14:  # 10 | id | dest64 | dest16 | radius | options
        return int.from_bytes(frame_data[2:10], "big"), None, bytes(frame_data[14:])
    if kind == TX64 and len(frame_data) >= 11:  # 00 | id | dest64 | options
        return int.from_bytes(frame_data[2:10], "big"), None, bytes(frame_data[11:])
    if kind == TX16 and len(frame_data) >= 5:  # 01 | id | dest16 | options
        return None, int.from_bytes(frame_data[2:4], "big"), bytes(frame_data[5:])
    raise radio.FrameError(f"frame: type {'empty' if kind is None else f'{kind:#04x}'} is not a transmit request "
                           "(0x10, 0x00, 0x01) or is shorter than its header")


def command_of(raw: bytes) -> radio.MotorPayload | None:
    """The command in a frame the host wrote: a transmit request of any family in API 1 or 2, or a
    transparent envelope (its data starts with the payload's magic byte, which no frame type has). An
    authenticated command is read as it stands (its MAC is the board's to check)."""
    for escaped in (False, True):
        try:
            data = radio.parse_api_frame(raw, escaped)
            rf = data if data[:1] == bytes((radio.MAGIC,)) else parse_transmit(data)[2]
        except radio.FrameError:
            continue
        if radio_auth.AuthCommand.seq_of(rf) is not None:
            _, _, _, _, seq, flags, *motors = radio_auth.AUTH_COMMAND.unpack(rf[:23])
            return radio.MotorPayload(seq, bool(flags & radio.FLAG_ARMED), bool(flags & radio.FLAG_ESTOP),
                                      tuple(motors))
        try:
            return radio.MotorPayload.decode(rf)
        except radio.FrameError:
            continue
    return None


def handshake_of(raw: bytes) -> bool:
    """Is this a frame the host wrote to open a session (its RF data a PROBE or HELLO, PROTOCOL.md 3.2)?"""
    opening = (bytes((radio_auth.PROBE_MAGIC,)), bytes((radio_auth.HELLO_MAGIC,)))  # (no frame type has these bytes)
    for escaped in (False, True):
        try:
            data = radio.parse_api_frame(raw, escaped)
            rf = data if data[:1] in opening else parse_transmit(data)[2]  # a transparent envelope, or a request
        except radio.FrameError:
            continue
        return rf[:1] in opening
    return False


def receive_frame(form: str, rf: bytes, source64: int, source16: int, escaped: bool) -> bytes:
    """What a module of `form` hands its UART for RF data from source64 / source16 (acknowledged)."""
    if form == "digimesh":  # 90 | src64 | src16 (FFFE: DigiMesh has none) | options
        data = bytes((radio.RECEIVE_PACKET,)) + source64.to_bytes(8, "big") + b"\xff\xfe\x01"
    elif form == "802.15.4":  # 80 | src64 | rssi | options
        data = bytes((RX64,)) + source64.to_bytes(8, "big") + b"\x28\x00"
    elif form == "802.15.4-16":  # 81 | src16 | rssi | options
        data = bytes((RX16,)) + source16.to_bytes(2, "big") + b"\x28\x00"
    elif form == "transparent":
        return radio.api_frame(rf)  # the payload's own envelope; the module adds nothing
    else:
        raise ValueError(f"board form {form!r}: expected one of {', '.join(BOARD_FORMS)}")
    return radio.api_frame(data + rf, escaped)


@dataclass
class XBeeLink:
    """Host module -> air -> board module, and back."""

    host_escaped: bool = False  # the host module's AP = 2
    host_family: str = "digimesh"  # what its module hands the host: 0x90, or 0x80 (802.15.4)
    host_transparent: bool = False  # its AP = 0: the bytes the host writes go on the air as they are
    board_form: str = "digimesh"
    board_escaped: bool = False  # the board module's AP = 2 (not in transparent mode)
    host64: int = HOST64
    board64: int = BOARD64
    refused: Counter = field(default_factory=Counter)  # frames the modules did not send on, by reason
    last_refusal: str = ""

    def __post_init__(self):
        if self.board_form not in BOARD_FORMS:
            raise ValueError(f"board form {self.board_form!r}: expected one of {', '.join(BOARD_FORMS)}")
        self.host_reader = radio.FrameReader(self.board_escaped and self.board_form != "transparent")

    @property
    def refused_total(self) -> int:
        return sum(self.refused.values())

    def _refuse(self, reason: str, why: str) -> None:
        self.refused[reason] += 1
        self.last_refusal = why

    def to_board(self, raw: bytes, count: bool = True) -> bytes | None:
        """The bytes the board's UART gets for one frame the host wrote, or None (refused or not for it;
        count=False: not counted, for a look ahead at a frame that will be sent later)."""
        if self.host_transparent:  # the module sends what it is given (to its DH/DL: the blimp)
            return raw if self.board_form == "transparent" else receive_frame(
                self.board_form, raw, self.host64, HOST16, self.board_escaped)
        try:
            dest64, dest16, rf = parse_transmit(radio.parse_api_frame(raw, self.host_escaped))
        except radio.FrameError as err:
            if count:
                self._refuse("frame", str(err))
            return None
        if dest64 is not None and dest64 not in (self.board64, radio.BROADCAST64):
            if count:
                self._refuse("address", f"address: frame for {dest64:016X}, the board's XBee is {self.board64:016X}")
            return None
        if dest16 is not None and dest16 not in (BOARD16, 0xFFFF):
            if count:
                self._refuse("address", f"address: frame for MY {dest16:04X}, the board's XBee is {BOARD16:04X}")
            return None
        return receive_frame(self.board_form, rf, self.host64, HOST16, self.board_escaped)

    def to_host(self, written: bytes) -> list[bytes]:
        """What the host's module hands the host for what the board wrote to its module: receive frames
        of the host's family and API mode, or the bytes as they are in transparent mode."""
        out = []
        for raw in self.host_reader.feed(written):
            data = radio.parse_api_frame(raw, self.board_escaped and self.board_form != "transparent")
            rf = bytes(raw) if self.board_form == "transparent" else parse_transmit(data)[2]
            form = "transparent" if self.host_transparent else self.host_family
            out.append(rf if form == "transparent" else receive_frame(form, rf, self.board64, BOARD16,
                                                                      self.host_escaped))
        return out
