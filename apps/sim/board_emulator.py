"""The blimp's radio end on a serial line: the host's XBee module, the radio, the blimp's XBee and
its board (the firmware's C core, blimp_core/hw/board.py), on a pseudo-terminal pair, so the radio bridge
and digi-xbee's XBeeDevice can be run end to end without a radio.

On the slave side of the pty (linked at `link_path`, which is what the radio bridge opens):
- AT commands (0x08, 0x09) get AT responses (0x88) like a Series 1 XBee with DigiMesh or 802.15.4
  firmware (link.host_family: HV, VR; AP answers the API mode); replies wait REPLY_DELAY first, since
  digi-xbee 1.5.0 misses a reply that comes before it waits. In transparent mode (AP = 0) there are no
  AT frames: the bytes go on the air as they are.
- Transmit requests go over the emulated radio (blimp_core/hw/xbee_link.py) to the board's UART as the
  receive frame of the blimp's XBee; each gets a transmit status (0x8B; 0x89 on 802.15.4) when its
  frame id is not 0: delivered, as a radio in range would say, or no ACK (0x21; 1 on 802.15.4) when
  no blimp's XBee has the address it names. An 802.15.4 module drops a 0x10. Bytes
  that make no whole, checksummed frame are counted by the reader (`reader.discarded`).
- What the board writes back (its telemetry, when its core is configured to send it) reaches the host
  as a receive packet (0x90) from the blimp's XBee.
`unplug()` closes the pty and removes the link (a USB radio pulled out); `plug()` makes a new one.

A fleet through one host XBee: `add_board` puts another blimp (its XBee at its own 64-bit
address, its board) in range of the same host module; each transmit request reaches the board it is
addressed to (a broadcast every board), and what every board sends back comes to the host from its
own address.
"""

from __future__ import annotations

import os
import struct
import tty
from dataclasses import dataclass
from pathlib import Path

from blimp_core.hw import radio
from blimp_core.hw.board import Board
from blimp_core.base.timing import elapsed
from blimp_core.hw.xbee_link import HOST64, XBeeLink, parse_transmit

REPLY_DELAY = 0.005  # wall s
HARDWARE_VERSION = b"\x17\x41"  # XB24-Axx-xx (Series 1) ...
FIRMWARE_VERSION = {"digimesh": b"\x80\x75",  # ... with DigiMesh 2.4 firmware: 0x10 / 0x8B / 0x90 frames
                    "802.15.4": b"\x10\xef"}  # ... with the legacy 802.15.4 firmware: 0x00 / 0x89 / 0x80


@dataclass
class Blimp:
    """A blimp in range of the host's module: the radio to its XBee, its board, and what it refused."""

    firmware: Board
    link: XBeeLink
    not_taken: int = 0  # transmit requests that reached the board and drove nothing


class BoardEmulator:
    def __init__(self, firmware: Board, link: XBeeLink, link_path: str | os.PathLike):
        """`firmware`: the board behind the blimp's XBee, anything with receive(t, uart_bytes) -> taken
        and take_output(t) -> bytes (the C core in-process, or a serial line to a real or simulated MCU)."""
        self.blimps = [Blimp(firmware, link)]
        self.link_path = Path(link_path)
        self.escaped = link.host_escaped
        self.unaddressed = 0  # transmit requests for an address no blimp in range has
        self.dropped = 0  # frames the emulated module does not know (0x10 on a Series 1 802.15.4 module)
        self.reader = radio.FrameReader(self.escaped)
        self.master: int | None = None
        self.slave: int | None = None
        self.replies: list[tuple[float, bytes]] = []
        self.at_commands = 0
        self.plug()

    def add_board(self, firmware: Board, link: XBeeLink) -> None:
        """Another blimp in range of the same host module (its XBee at link.board64)."""
        self.blimps.append(Blimp(firmware, link))

    @property
    def firmware(self) -> Board:  # the first blimp's (one blimp: the only one)
        return self.blimps[0].firmware

    @property
    def link(self) -> XBeeLink:
        return self.blimps[0].link

    @property
    def not_taken(self) -> int:
        return sum(b.not_taken for b in self.blimps)

    def not_taken_by(self, firmware: Board) -> int:
        """What one blimp's board refused of what reached it."""
        return next(b.not_taken for b in self.blimps if b.firmware is firmware)

    # ------------------------------------------------------------ the cable

    def plug(self) -> None:
        if self.master is not None:
            return
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # the line carries bytes, not text
        os.set_blocking(self.master, False)
        tmp = self.link_path.with_name(self.link_path.name + ".new")
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(os.ttyname(self.slave))
        os.replace(tmp, self.link_path)  # atomic: a bridge never sees a half-made link
        self.reader = radio.FrameReader(self.escaped)

    def unplug(self) -> None:
        if self.master is None:
            return
        self.link_path.unlink(missing_ok=True)
        for fd in (self.master, self.slave):
            os.close(fd)
        self.master = self.slave = None
        self.replies.clear()

    @property
    def plugged(self) -> bool:
        return self.master is not None

    def close(self) -> None:
        self.unplug()

    # ------------------------------------------------------------ the bytes

    def poll(self, t: float) -> int:
        """Handle what has arrived by firmware time t and send due replies; the frames accepted."""
        if self.master is None:
            return 0
        accepted = 0
        while True:
            try:
                data = os.read(self.master, 4096)
            except BlockingIOError:
                break
            except OSError:  # EIO: nobody has the slave open (yet): nothing to read
                break
            if not data:
                break
            for raw in self.reader.feed(data):
                accepted += self._handle(t, raw)
        for blimp in self.blimps:  # what each board sent back, from its XBee's address
            for reply in blimp.link.to_host(blimp.firmware.take_output(t)):
                self._reply(reply)
        self.flush()
        return accepted

    def flush(self) -> None:
        now = elapsed()
        due = [r for r in self.replies if r[0] <= now]
        self.replies = [r for r in self.replies if r[0] > now]
        for _, raw in due:
            try:
                os.write(self.master, raw)
            except OSError:
                pass  # the far end is gone; it will not miss the reply

    def _reply(self, raw: bytes) -> None:
        self.replies.append((elapsed() + REPLY_DELAY, raw))

    def _handle(self, t: float, raw: bytes) -> int:
        if self.link.host_transparent:  # AP = 0: no AT frames, no statuses, the bytes go on the air
            return self._to_board(t, raw)
        data = radio.parse_api_frame(raw, self.escaped)  # whole and checksummed: the reader saw to it
        kind = data[0]
        if kind in (radio.AT_COMMAND, radio.AT_COMMAND_QUEUE) and len(data) >= 4:
            self.at_commands += 1
            command = bytes(data[2:4])
            self._reply(radio.at_response(data[1], command, self._at_value(command), escaped=self.escaped))
            return 0
        legacy = self.link.host_family == "802.15.4"
        if legacy and kind == radio.TRANSMIT_REQUEST:  # a Series 1 802.15.4 module does not know 0x10
            self.dropped += 1
            return 0
        if len(data) > 1 and data[1] and kind in (radio.TRANSMIT_REQUEST, radio.TX64_REQUEST, radio.TX16_REQUEST):
            # delivered when a blimp in range has the address; else no ACK (802.15.4: 1; DigiMesh: 0x21)
            acked = self._in_range(data)
            self._reply(radio.api_frame(bytes((radio.TX_STATUS_802154, data[1], 0 if acked else 1)), self.escaped)
                        if legacy else radio.transmit_status(data[1], 0 if acked else 0x21, escaped=self.escaped))
        return self._to_board(t, raw)

    def _to_board(self, t: float, raw: bytes) -> int:
        taken = 0
        for blimp in self._addressed(raw):
            uart = blimp.link.to_board(raw)
            if uart is None:
                continue
            ok = blimp.firmware.receive(t, uart)
            blimp.not_taken += not ok
            taken += ok
        return taken

    def _in_range(self, frame_data: bytes) -> bool:
        """Does a blimp's XBee answer this transmit request's address (a broadcast, or a 16-bit MY, any)?"""
        try:
            dest64, _, _ = parse_transmit(frame_data)
        except radio.FrameError:
            return False
        return dest64 is None or dest64 == radio.BROADCAST64 or any(b.link.board64 == dest64 for b in self.blimps)

    def _addressed(self, raw: bytes) -> list[Blimp]:
        """The blimps a frame reaches: the one its 64-bit address names (a broadcast, or a 16-bit address,
        every one); one blimp in range: it (its module refuses a frame not for it, and counts why)."""
        if len(self.blimps) == 1 or self.link.host_transparent:
            return self.blimps
        try:
            dest64, _, _ = parse_transmit(radio.parse_api_frame(raw, self.escaped))
        except radio.FrameError:
            return self.blimps[:1]  # the first module refuses it, and counts why
        if dest64 is None or dest64 == radio.BROADCAST64:
            return self.blimps
        chosen = [b for b in self.blimps if b.link.board64 == dest64]
        self.unaddressed += not chosen
        return chosen

    def _at_value(self, command: bytes) -> bytes:
        return {
            b"AP": bytes((2 if self.escaped else 1,)),
            b"HV": HARDWARE_VERSION,
            b"VR": FIRMWARE_VERSION[self.link.host_family],
            b"SH": struct.pack(">I", HOST64 >> 32),
            b"SL": struct.pack(">I", HOST64 & 0xFFFFFFFF),
            b"NI": b"BLIMP",
            b"CE": b"\x00",
        }.get(command, b"\x00")  # SS (sleep status) and the rest: zero
