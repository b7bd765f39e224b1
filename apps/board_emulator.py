"""The blimp's radio end on a serial line: what the host's XBee module and, through it, the STM32
board (blimp_core/firmware.py) do, on a pseudo-terminal pair, so the radio bridge and digi-xbee's
XBeeDevice can be run end to end without a radio.

On the slave side of the pty (linked at `link_path`, which is what the radio bridge opens):
- AT commands (0x08, 0x09) get AT responses (0x88) like a DigiMesh XBee (AP answers the API mode);
  replies wait REPLY_DELAY first, since digi-xbee 1.5.0 misses a reply that comes before it waits.
- Transmit requests (0x10) go to the firmware emulator (rejected and counted, or accepted), and get a
  transmit status (0x8B) when their frame id is not 0: delivered, as a radio in range would say.
  Bytes that make no whole, checksummed frame are counted by the reader (`reader.discarded`).
- With telemetry on, every accepted motor frame is answered by a receive packet (0x90) from the
  board carrying 'T', the last seq accepted, and the accepted / rejected counts.
`unplug()` closes the pty and removes the link (a USB radio pulled out); `plug()` makes a new one.
"""

from __future__ import annotations

import os
import struct
import tty
from pathlib import Path

from blimp_core import radio
from blimp_core.firmware import Firmware
from blimp_core.timing import elapsed

REPLY_DELAY = 0.005  # wall s
HOST64 = 0x0013A20040A1B2C3  # the host's XBee module (SH, SL)
BOARD64 = 0x0013A20040B1A2C3  # the board's XBee, the source of telemetry
HARDWARE_VERSION = b"\x17\x41"  # XB24-Axx-xx ...
FIRMWARE_VERSION = b"\x80\x75"  # ... with DigiMesh firmware: 0x10 / 0x8B / 0x90 frames


class BoardEmulator:
    def __init__(self, firmware: Firmware, link_path: str | os.PathLike, telemetry: bool = False):
        self.firmware = firmware
        self.link_path = Path(link_path)
        self.telemetry = telemetry
        self.escaped = firmware.escaped
        self.reader = radio.FrameReader(self.escaped)
        self.master: int | None = None
        self.slave: int | None = None
        self.replies: list[tuple[float, bytes]] = []
        self.at_commands = 0
        self.plug()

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
        data = radio.parse_api_frame(raw, self.escaped)  # whole and checksummed: the reader saw to it
        kind = data[0]
        if kind in (radio.AT_COMMAND, radio.AT_COMMAND_QUEUE) and len(data) >= 4:
            self.at_commands += 1
            command = bytes(data[2:4])
            self._reply(radio.at_response(data[1], command, self._at_value(command), escaped=self.escaped))
            return 0
        ok = self.firmware.receive(t, raw)
        if kind == radio.TRANSMIT_REQUEST and len(data) > 1 and data[1]:
            self._reply(radio.transmit_status(data[1], 0, escaped=self.escaped))
        if ok and self.telemetry:
            fw = self.firmware
            self._reply(radio.receive_packet(BOARD64, radio.TELEMETRY.pack(
                ord("T"), fw.last_seq, fw.accepted, min(fw.rejected_total, 0xFFFF)), self.escaped))
        return int(ok)

    def _at_value(self, command: bytes) -> bytes:
        return {
            b"AP": bytes((2 if self.escaped else 1,)),
            b"HV": HARDWARE_VERSION,
            b"VR": FIRMWARE_VERSION,
            b"SH": struct.pack(">I", HOST64 >> 32),
            b"SL": struct.pack(">I", HOST64 & 0xFFFFFFFF),
            b"NI": b"BLIMP",
            b"CE": b"\x00",
        }.get(command, b"\x00")  # SS (sleep status) and the rest: zero
