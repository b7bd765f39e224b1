"""A gamepad through the Linux joystick API (/dev/input/jsN), and a scripted one in the same bytes.

Why the joystick API and not evdev (/dev/input/eventN): joydev hands every gamepad's axes already scaled
to -32767..32767 and numbers its axes and buttons 0, 1, 2, ... in a fixed order per driver, so a mapping
of the common layouts ([teleop] layout) holds without reading each device's ranges (EVIOCGABS) or its key
codes; it is one 8-byte record per event, read with read(2) and nothing else (no ioctl), so a scripted
gamepad is the same records through a pipe; and ROS's joy_linux reads it too. What it loses (force
feedback, raw ranges) a blimp's pilot does not need.

The record (the kernel's Documentation/input/joydev/joystick-api.rst):

    struct js_event {
        __u32 time;     /* event timestamp in milliseconds */
        __s16 value;    /* value */
        __u8 type;      /* event type */
        __u8 number;    /* axis/button number */
    };

in the host's byte order; type JS_EVENT_BUTTON 0x01 (value 1 pressed, 0 released), JS_EVENT_AXIS 0x02
(value -32767..32767), or'ed with JS_EVENT_INIT 0x80 for the state the driver reports when the device is
opened. Reads are whole records; a device unplugged fails its read with ENODEV.
"""

from __future__ import annotations

import errno
import os
import struct
from dataclasses import dataclass, field

JS_EVENT = struct.Struct("=IhBB")  # time ms, value, type, number: host byte order, no padding
JS_EVENT_BUTTON, JS_EVENT_AXIS, JS_EVENT_INIT = 0x01, 0x02, 0x80
AXIS_MAX = 32767


class GamepadLost(Exception):
    """The device went away (unplugged, its wireless link dropped, the script ended)."""


@dataclass(frozen=True)
class JsEvent:
    time_ms: int
    value: int
    type: int  # JS_EVENT_BUTTON or JS_EVENT_AXIS (the INIT bit kept)
    number: int

    @property
    def kind(self) -> int:
        return self.type & ~JS_EVENT_INIT


def event_bytes(event: JsEvent) -> bytes:
    """The record the kernel writes for this event."""
    return JS_EVENT.pack(event.time_ms & 0xFFFFFFFF, event.value, event.type, event.number)


@dataclass
class GamepadState:
    """The sticks and buttons as the events so far leave them; `pressed` the buttons pressed since the
    last take_pressed() (a press is an act, even when released before it was looked at)."""

    axes: dict[int, int] = field(default_factory=dict)
    buttons: dict[int, bool] = field(default_factory=dict)
    pressed: set[int] = field(default_factory=set)
    events: int = 0
    malformed: int = 0  # records of an unknown type

    def apply(self, event: JsEvent) -> None:
        self.events += 1
        if event.kind == JS_EVENT_AXIS:
            self.axes[event.number] = max(-AXIS_MAX, min(AXIS_MAX, event.value))
        elif event.kind == JS_EVENT_BUTTON:
            down = event.value != 0
            if down and not self.buttons.get(event.number) and not event.type & JS_EVENT_INIT:
                self.pressed.add(event.number)
            self.buttons[event.number] = down
        else:
            self.malformed += 1

    def axis(self, number: int) -> float:
        """-1..1."""
        return self.axes.get(number, 0) / AXIS_MAX

    def take_pressed(self) -> set[int]:
        out, self.pressed = self.pressed, set()
        return out


class GamepadReader:
    """Reads the records waiting on a file descriptor (non-blocking: the node reads them at each state
    and never waits) into a GamepadState."""

    def __init__(self, fd: int):
        self.fd = fd
        os.set_blocking(fd, False)
        self.state = GamepadState()
        self._partial = b""

    def poll(self) -> GamepadState:
        """Every record now waiting applied; GamepadLost when the device is gone."""
        while True:
            try:
                data = os.read(self.fd, JS_EVENT.size * 64)
            except BlockingIOError:
                return self.state
            except OSError as err:
                if err.errno in (errno.ENODEV, errno.EIO, errno.EBADF):
                    raise GamepadLost(os.strerror(err.errno)) from None
                raise
            if not data:  # EOF: the script's end, a pipe closed
                raise GamepadLost("end of the device's stream")
            data = self._partial + data
            whole = len(data) - len(data) % JS_EVENT.size
            for offset in range(0, whole, JS_EVENT.size):
                self.state.apply(JsEvent(*JS_EVENT.unpack_from(data, offset)))
            self._partial = data[whole:]

    def close(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


def open_device(path: str) -> GamepadReader:
    """The gamepad at `path` (/dev/input/js0), read non-blocking; OSError if it cannot be opened."""
    return GamepadReader(os.open(path, os.O_RDONLY | os.O_NONBLOCK))


@dataclass(frozen=True)
class ScriptEvent:
    """One line of a scripted gamepad: at simulated time t, axis or button `number` takes `value` (an axis
    -1..1, a button 0/1), or the gamepad is unplugged."""

    t: float
    kind: str  # "axis" | "button" | "unplug"
    number: int = 0
    value: float = 0.0


class ScriptedGamepad:
    """A timeline of events played into a pipe in the kernel's records as simulated time passes
    (advance), read back by a GamepadReader as a device would be: a takeover flight is deterministic."""

    def __init__(self, events: list[ScriptEvent]):
        self.events = sorted(events, key=lambda e: e.t)
        read_fd, self.write_fd = os.pipe()
        self.reader = GamepadReader(read_fd)
        self.next = 0

    def advance(self, t: float) -> None:
        """Every event at or before t written, as the kernel would (an unplug closes the stream)."""
        while self.next < len(self.events) and self.events[self.next].t <= t + 1e-9 and self.write_fd is not None:
            e = self.events[self.next]
            self.next += 1
            if e.kind == "unplug":
                os.close(self.write_fd)
                self.write_fd = None
                break
            kind = JS_EVENT_AXIS if e.kind == "axis" else JS_EVENT_BUTTON
            value = round(max(-1.0, min(1.0, e.value)) * AXIS_MAX) if e.kind == "axis" else int(bool(e.value))
            os.write(self.write_fd, event_bytes(JsEvent(round(e.t * 1000), value, kind, e.number)))

    def close(self) -> None:
        if self.write_fd is not None:
            os.close(self.write_fd)
            self.write_fd = None
        self.reader.close()


def parse_script(items, where: str = "[teleop] script") -> list[ScriptEvent]:
    """[[t, "axis", number, value], [t, "button", number, 0|1], [t, "unplug"], ...] -> events; ValueError
    naming the item."""
    out = []
    for i, item in enumerate(items):
        label = f"{where}[{i}]"
        if not isinstance(item, list) or not item or isinstance(item[0], bool) or not isinstance(item[0], (int, float)):
            raise ValueError(f"{label}: {item!r}: expected [t, \"axis\"|\"button\", number, value] or [t, \"unplug\"]")
        if len(item) == 2 and item[1] == "unplug":
            out.append(ScriptEvent(float(item[0]), "unplug"))
            continue
        if len(item) != 4 or item[1] not in ("axis", "button") or not isinstance(item[2], int) or isinstance(item[2], bool) \
                or not 0 <= item[2] < 256 or isinstance(item[3], bool) or not isinstance(item[3], (int, float)):
            raise ValueError(f"{label}: {item!r}: expected [t, \"axis\"|\"button\", number 0-255, value]")
        if item[1] == "axis" and not -1.0 <= item[3] <= 1.0:
            raise ValueError(f"{label}: an axis value is -1..1, got {item[3]!r}")
        out.append(ScriptEvent(float(item[0]), item[1], item[2], float(item[3])))
    return out
