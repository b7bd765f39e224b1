"""The host's XBee on a serial port (pyserial), in API mode 1 or 2: frames out, frames in (transmit
status, receive packets) handed to a callback from a reader thread, and reopened when the port
disappears and comes back (a USB radio pulled out and plugged in again).

Byte-compatible with digi-xbee's packet classes (tests/test_hardware_radio.py checks both ways);
pyserial directly rather than digi-xbee's XBeeDevice because the bridge sends one frame per control
step without waiting for its status (XBeeDevice.send_data blocks until the 0x8B comes back), and
tracks the statuses itself.
"""

from __future__ import annotations

import errno
import os
import threading
from pathlib import Path
from typing import Callable

import serial

from blimp_core.hw import radio
from blimp_core.base.timing import elapsed


class SerialLink:
    def __init__(self, port: str, baud: int = 115200, escaped: bool = False,
                 on_frame: Callable[[bytes], None] = lambda data: None,
                 on_state: Callable[[bool, str], None] = lambda up, why: None, retry_period: float = 0.2,
                 on_error: Callable[[str], None] = lambda why: None):
        self.port_name = port
        self.baud = baud
        self.escaped = escaped
        self.on_frame = on_frame  # frame data (unescaped, checksum checked) of each frame received
        self.on_state = on_state  # (up, reason) when the port opens or is lost
        self.on_error = on_error  # why the port does not open, each time the reason changes
        self.last_failure = ""
        self.open_failures = 0
        self.retry_period = retry_period
        self.port: serial.Serial | None = None
        self.lock = threading.Lock()
        self.stop_event = threading.Event()
        self.reader = radio.FrameReader(escaped)
        self.losses = 0
        self.thread = threading.Thread(target=self._run, name="serial", daemon=True)

    @property
    def up(self) -> bool:
        return self.port is not None

    def start(self) -> "SerialLink":
        self.thread.start()
        return self

    def stop(self) -> None:
        self.stop_event.set()
        self.thread.join(2.0)
        self._close()

    def send(self, raw: bytes) -> bool:
        """Write one frame; False (and the link reported lost) when the port is not there."""
        with self.lock:
            port = self.port
        if port is None:
            return False
        try:
            port.write(raw)
            return True
        except (serial.SerialException, OSError) as err:
            self._lost(f"write failed: {err}")
            return False

    # ------------------------------------------------------------ the reader thread

    def _open(self) -> bool:
        try:  # exclusive: a second program on the port would steal half the bytes
            port = serial.Serial(self.port_name, self.baud, timeout=0.05, write_timeout=0.5, exclusive=True)
        except (serial.SerialException, OSError) as err:
            why = open_failure(self.port_name, err)
            if why != self.last_failure:  # once per change of reason, not every retry
                self.last_failure = why
                self.on_error(why)
            self.open_failures += 1
            return False
        self.last_failure = ""
        with self.lock:
            self.port = port
        self.reader = radio.FrameReader(self.escaped)
        self.on_state(True, f"{self.port_name} open at {self.baud} baud")
        return True

    def _close(self) -> None:
        with self.lock:
            port, self.port = self.port, None
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass

    def _lost(self, why: str) -> None:
        with self.lock:
            was_up = self.port is not None
        self._close()
        if was_up:
            self.losses += 1
            self.on_state(False, f"{self.port_name}: {why}")

    def _run(self) -> None:
        next_try = 0.0
        while not self.stop_event.is_set():
            with self.lock:
                port = self.port
            if port is None:
                if elapsed() >= next_try and not self._open():
                    next_try = elapsed() + self.retry_period
                self.stop_event.wait(0.02)
                continue
            try:
                data = port.read(port.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError) as err:  # TypeError: closed under us
                self._lost(f"read failed: {err}")
                continue
            for raw in self.reader.feed(data):  # whole frames, checksums checked (damaged bytes: reader.discarded)
                self.on_frame(radio.parse_api_frame(raw, self.escaped))


def holders(port: str) -> list[str]:
    """'pid (command)' of each process that has `port` open, where /proc says (Linux)."""
    try:
        target = os.path.realpath(port)
    except OSError:
        return []
    found = []
    for proc in Path("/proc").glob("[0-9]*"):
        if proc.name == str(os.getpid()):
            continue
        try:
            if any(os.path.realpath(fd) == target for fd in (proc / "fd").iterdir()):
                found.append(f"{proc.name} ({(proc / 'comm').read_text().strip()})")
        except OSError:  # gone, or not ours to read
            continue
    return found


def open_failure(port: str, err: Exception) -> str:
    """Why `port` does not open, and what to do, in one line."""
    code = getattr(err, "errno", None)
    text = str(err)
    if code == errno.ENOENT or not os.path.exists(port):
        return (f"{port} does not exist: plug the XBee in, find it with ls /dev/serial/by-id/ /dev/ttyUSB*, and "
                "set [radio_bridge] serial_port")
    if code in (errno.EACCES, errno.EPERM) or "Permission denied" in text:
        return (f"{port}: permission denied: add this user to the dialout group (sudo usermod -aG dialout $USER, "
                "then log in again)")
    if code == errno.EBUSY or "exclusively lock" in text or "busy" in text.lower():
        who = holders(port)
        return f"{port} is busy: held by {', '.join(who) if who else 'another program'}; close it (XCTU, a terminal)"
    return f"{port} does not open: {text}"
