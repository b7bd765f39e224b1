"""The blimp's board in the loop: the firmware's portable C core (firmware/core/board.c), compiled for
this host and called through ctypes. It is the board of every simulated flight and of the emulated
XBee on a pseudo-terminal, so the code a lab flashes is the code the simulations fly.

The shared library is built on first use with the machine's C compiler (`cc`, or $CC), into
firmware/build/host/ under a name made from the sources' hash (a changed source builds anew; several
processes starting at once each write a temporary file and rename it, so none reads a half-written
library). Times are the board's milliseconds: round(t * 1000) of the caller's seconds.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from blimp_core.hw.radio import MotorPayload

FIRMWARE_DIR = Path(__file__).resolve().parents[2] / "firmware"
CORE_SOURCES = (FIRMWARE_DIR / "core" / "board.c", FIRMWARE_DIR / "core" / "board.h")
CFLAGS = ("-std=c11", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Werror",
          "-shared", "-fPIC")
PWM_RESOLUTION = 1000  # BB_PWM_RESOLUTION: duty counts of a full PWM period
LINKS = {"transparent": 0, "api1": 1, "api2": 2}  # what the board's XBee UART carries (AP 0, 1, 2)
FAMILIES = {"digimesh": 0, "802.15.4": 1}  # its family: the transmit frame its telemetry goes in
REJECT_REASONS = ("frame", "type", "address", "payload", "stale seq", "unauthenticated", "mac", "session",
                  "replay")  # enum bb_reject, in order


class BoardBuildError(RuntimeError):
    """The host build of the firmware core could not be made; the message says what to install or fix."""


class _Config(ctypes.Structure):
    _fields_ = [("link", ctypes.c_uint8), ("family", ctypes.c_uint8), ("u_max", ctypes.c_int16),
                ("link_timeout_ms", ctypes.c_uint16), ("telemetry_period_ms", ctypes.c_uint16),
                ("telemetry", ctypes.c_bool), ("host64", ctypes.c_uint64), ("host16", ctypes.c_uint16),
                ("auth", ctypes.c_bool), ("key", ctypes.c_uint8 * 16), ("boot_id", ctypes.c_uint32),
                ("ultrasonic", ctypes.c_bool)]


class _Drive(ctypes.Structure):
    _fields_ = [("counts", ctypes.c_uint16), ("in1", ctypes.c_uint8), ("in2", ctypes.c_uint8)]


class _Command(ctypes.Structure):
    _fields_ = [("seq", ctypes.c_uint32), ("flags", ctypes.c_uint8), ("motors", ctypes.c_int16 * 4)]


class _Stats(ctypes.Structure):
    _fields_ = [("accepted", ctypes.c_uint32), ("rejected", ctypes.c_uint32 * len(REJECT_REASONS)),
                ("ignored", ctypes.c_uint32), ("discarded", ctypes.c_uint32), ("telemetry_sent", ctypes.c_uint32),
                ("sessions", ctypes.c_uint32), ("readings", ctypes.c_uint32), ("readings_lost", ctypes.c_uint32)]


# each ctypes copy of a C struct, with the core's function that gives the C size (a test holds them equal)
STRUCTS = {"bb_config_size": _Config, "bb_stats_size": _Stats, "bb_command_size": _Command, "bb_drive_size": _Drive}


def library_path() -> Path:
    """The host build of the core, made now if it is not there yet."""
    digest = hashlib.sha256()
    for part in (*CFLAGS, *(p.read_bytes() for p in CORE_SOURCES)):
        digest.update(part.encode() if isinstance(part, str) else part)
    out = FIRMWARE_DIR / "build" / "host" / f"libblimpboard-{digest.hexdigest()[:16]}.so"
    if out.exists():
        return out
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise BoardBuildError("no C compiler to build the board's firmware core for this host: "
                              "install one (Debian: apt-get install gcc) or set CC")
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, suffix=".so.tmp")
    os.close(fd)
    try:
        done = subprocess.run([cc, *CFLAGS, "-o", tmp, str(CORE_SOURCES[0])], capture_output=True, text=True)
        if done.returncode != 0:
            raise BoardBuildError(f"building the firmware core with {cc} failed:\n{done.stderr.strip()}")
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


_lib = None


def core() -> ctypes.CDLL:
    global _lib
    if _lib is None:
        lib = ctypes.CDLL(str(library_path()))
        lib.bb_board_size.restype = ctypes.c_size_t
        lib.bb_init.argtypes = (ctypes.c_void_p, ctypes.POINTER(_Config))
        lib.bb_feed_bytes.argtypes = (ctypes.c_void_p, ctypes.c_uint32, ctypes.c_char_p, ctypes.c_size_t)
        lib.bb_feed_bytes.restype = ctypes.c_size_t
        lib.bb_drives.argtypes = (ctypes.c_void_p, ctypes.c_uint32, ctypes.POINTER(_Drive))
        lib.bb_take_output.argtypes = (ctypes.c_void_p, ctypes.c_uint32, ctypes.c_char_p, ctypes.c_size_t)
        lib.bb_take_output.restype = ctypes.c_size_t
        lib.bb_link_up.argtypes = (ctypes.c_void_p, ctypes.c_uint32)
        lib.bb_link_up.restype = ctypes.c_bool
        lib.bb_last_command.argtypes = (ctypes.c_void_p, ctypes.POINTER(_Command))
        lib.bb_last_command.restype = ctypes.c_bool
        lib.bb_newest_seq.argtypes = (ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint32))
        lib.bb_newest_seq.restype = ctypes.c_bool
        lib.bb_get_stats.argtypes = (ctypes.c_void_p,)
        lib.bb_get_stats.restype = ctypes.POINTER(_Stats)
        lib.bb_drive_of.argtypes = (ctypes.c_int16, ctypes.c_int16)
        lib.bb_drive_of.restype = _Drive
        lib.bb_crc16.argtypes = (ctypes.c_char_p, ctypes.c_size_t)
        lib.bb_crc16.restype = ctypes.c_uint16
        lib.bb_siphash24.argtypes = (ctypes.c_char_p, ctypes.c_char_p, ctypes.c_size_t)
        lib.bb_siphash24.restype = ctypes.c_uint64
        lib.bb_session_tag.argtypes = (ctypes.c_void_p,)
        lib.bb_session_tag.restype = ctypes.c_uint32
        lib.bb_range_reading.argtypes = (ctypes.c_void_p, ctypes.c_uint32, ctypes.c_uint16)
        lib.bb_range_reading.restype = None
        lib.bb_battery_reading.argtypes = (ctypes.c_void_p, ctypes.c_uint16)
        lib.bb_battery_reading.restype = None
        for name in ("bb_config_size", "bb_stats_size", "bb_command_size", "bb_drive_size"):
            getattr(lib, name).restype = ctypes.c_size_t
        _lib = lib
    return _lib


@dataclass(frozen=True)
class MotorDrive:
    """One full bridge of Table B.1: INH gets `counts` of PWM_RESOLUTION, IN1/IN2 the direction."""

    counts: int
    in1: int
    in2: int

    @property
    def duty(self) -> float:
        return self.counts / PWM_RESOLUTION

    def command(self, u_max: int) -> float:
        """What the motor sees, in command units: (IN1 - IN2) x duty x u_max (exact for u_max = resolution)."""
        return (self.in1 - self.in2) * self.counts * u_max / PWM_RESOLUTION


def drive_of(command: int, u_max: int) -> MotorDrive:
    """Table B.1, as the core computes it: the duty in timer counts and the direction pair."""
    d = core().bb_drive_of(command, u_max)
    return MotorDrive(d.counts, d.in1, d.in2)


def siphash24(key: bytes, data: bytes) -> int:
    """The core's SipHash-2-4 (for the tests: checked against the reference implementation)."""
    return core().bb_siphash24(key, data, len(data))


def millis(t: float) -> int:
    return round(t * 1000) & 0xFFFFFFFF


class Board:
    """One board running the firmware core; fed what its XBee's UART gives it."""

    def __init__(self, u_max: int = 1000, link_timeout: float = 0.3, link: str = "api1", family: str = "digimesh",
                 host64: int = 0, host16: int = 0xFFFE, telemetry: bool = False, telemetry_period: float = 0.0,
                 key: bytes | None = None, boot_id: int = 0, ultrasonic: bool = False):
        """key: this blimp's 16-byte radio key; with one, only authenticated commands of a session are
        taken (firmware/PROTOCOL.md 3.2). boot_id: never the same twice for one key (the boards count
        their boots), so no session repeats. ultrasonic: the prototype's range sensor is read (range_reading),
        and each report carries its range section (with a key and a session, every report its MAC)."""
        if link not in LINKS or family not in FAMILIES:
            raise ValueError(f"board link {link!r} / family {family!r}: expected one of {sorted(LINKS)} / "
                             f"{sorted(FAMILIES)}")
        self.lib = core()
        self.u_max = u_max
        self.link = link
        if key is not None and len(key) != 16:
            raise ValueError(f"the radio key has {len(key)} bytes, SipHash-2-4 takes 16")
        self.config = _Config(LINKS[link], FAMILIES[family], u_max, round(link_timeout * 1000),
                              round(telemetry_period * 1000), telemetry, host64, host16, key is not None,
                              (ctypes.c_uint8 * 16)(*(key or bytes(16))), boot_id & 0xFFFFFFFF, ultrasonic)
        self.state = ctypes.create_string_buffer(self.lib.bb_board_size())
        self.lib.bb_init(self.state, ctypes.byref(self.config))

    @property
    def escaped(self) -> bool:
        return self.link == "api2"

    def feed(self, t: float, data: bytes) -> int:
        """Bytes from the XBee's UART at time t; the number of commands they completed and were taken."""
        return self.lib.bb_feed_bytes(self.state, millis(t), data, len(data))

    def receive(self, t: float, data: bytes) -> bool:
        """One frame's bytes at time t; True if they completed a command that was taken."""
        return self.feed(t, data) > 0

    def would_take(self, t: float, data: bytes) -> bool:
        """Whether receive(t, data) would take a command, the board left as it is (a copy of the core's
        state, which holds no pointers, is fed instead)."""
        scratch = ctypes.create_string_buffer(self.state.raw, len(self.state.raw))
        return self.lib.bb_feed_bytes(scratch, millis(t), data, len(data)) > 0

    def range_reading(self, t: float, width_us: int) -> None:
        """The range sensor's pulse, `width_us` long (0: none came), for the ranging started at time t:
        what the Fio's hardware layer hands the core (firmware/avr/main.c)."""
        self.lib.bb_range_reading(self.state, millis(t), max(0, min(0xFFFF, int(width_us))))

    def battery_reading(self, millivolts: float) -> None:
        """The battery's voltage as the board's ADC and divider measured it (firmware/avr/main.c,
        stm32f103/main.c): in every report from then on."""
        self.lib.bb_battery_reading(self.state, max(0, min(0xFFFF, round(millivolts))))

    def take_output(self, t: float) -> bytes:
        """What the board writes to its XBee's UART now (a telemetry frame), or b""."""
        buf = ctypes.create_string_buffer(128)
        n = self.lib.bb_take_output(self.state, millis(t), buf, len(buf))
        return buf.raw[:n]

    def drives(self, t: float) -> tuple[MotorDrive, ...]:
        out = (_Drive * 4)()
        self.lib.bb_drives(self.state, millis(t), out)
        return tuple(MotorDrive(d.counts, d.in1, d.in2) for d in out)

    def motors(self, t: float) -> tuple[float, float, float, float]:
        """What the four motors get at time t, in command units."""
        return tuple(d.command(self.u_max) for d in self.drives(t))

    def link_up(self, t: float) -> bool:
        return self.lib.bb_link_up(self.state, millis(t))

    @property
    def payload(self) -> MotorPayload | None:
        """The last command taken."""
        c = _Command()
        if not self.lib.bb_last_command(self.state, ctypes.byref(c)):
            return None
        return MotorPayload(c.seq, bool(c.flags & 1), bool(c.flags & 2), tuple(c.motors))

    @property
    def stats(self) -> _Stats:
        return self.lib.bb_get_stats(self.state).contents

    @property
    def last_seq(self) -> int | None:
        """The newest seq taken (None before the first command)."""
        seq = ctypes.c_uint32()
        return seq.value if self.lib.bb_newest_seq(self.state, ctypes.byref(seq)) else None

    @property
    def accepted(self) -> int:
        return self.stats.accepted

    @property
    def rejected(self) -> Counter:
        """Frames refused, by reason (REJECT_REASONS)."""
        return Counter({name: n for name, n in zip(REJECT_REASONS, self.stats.rejected) if n})

    @property
    def rejected_total(self) -> int:
        return sum(self.stats.rejected)

    @property
    def session_tag(self) -> int:
        """The low 32 bits of the board's current session (0 without one)."""
        return self.lib.bb_session_tag(self.state)

    @property
    def discarded(self) -> int:
        """Bytes that belonged to no frame."""
        return self.stats.discarded
