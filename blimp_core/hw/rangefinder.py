"""The prototype's altitude sensor: the LV-MaxSonar-EZ1 pointing down (thesis 2.5), read by the board.

The board sends each reading raw, as the width of the sensor's pulse (147 us per inch; 0 when no pulse
came, firmware/PROTOCOL.md 4.2); here it becomes an altitude, or a reading that must not be flown on:
lost (no pulse), out of range (0 or 255 inches, the sensor's limits: nothing closer than its minimum,
no echo). `BoardClock` maps the board's milliseconds onto the host's clock.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

US_PER_INCH = 147  # the EZ1's pulse-width scale (MaxBotix datasheet)
INCH = 0.0254  # m
MAX_INCHES = 255  # the sensor's limits: 0 and 255 are not ranges
MIN_INCHES = 6  # anything closer reads 6 inches (datasheet): a blimp on the floor reads 15 cm
RATE = 10.0  # Hz, readings (the board triggers one every 100 ms)


def pulse_width_us(altitude: float) -> int:
    """The pulse the EZ1 gives for a floor `altitude` m below it: whole inches (its resolution), 6 at the
    least, 255 (no echo) beyond its 6.45 m, 147 us each (what the simulated board's hardware layer times)."""
    inches = min(MAX_INCHES, max(MIN_INCHES, round(altitude / INCH)))
    return inches * US_PER_INCH


@dataclass(frozen=True)
class Reading:
    width_us: int
    inches: int
    z: float  # m (0 when not valid)
    problem: str  # "" | "lost" | "out_of_range"

    @property
    def valid(self) -> bool:
        return not self.problem


def reading_of(width_us: int, offset: float = 0.0) -> Reading:
    """A pulse width as an altitude: inches = round(width / 147), z = inches x 2.54 cm + offset."""
    if width_us == 0:
        return Reading(0, 0, 0.0, "lost")
    inches = (width_us + US_PER_INCH // 2) // US_PER_INCH
    if inches <= 0 or inches >= MAX_INCHES:
        return Reading(width_us, inches, 0.0, "out_of_range")
    return Reading(width_us, inches, inches * INCH + offset, "")


class BoardClock:
    """Board milliseconds onto the host's clock, NTP's way with the command and telemetry frames: command
    `seq` left the host at sent(seq); a report saying the board took it `age_ms` before reporting, and
    arriving at `arrival`, gives a round trip rtt = arrival - sent - age (both radio legs, without the
    board's wait), a one-way delay rtt / 2 and an offset arrival - rtt / 2 - board time. The report of
    the smallest round trip among the last `window` is the best one (least queueing); its offset maps,
    its rtt / 2 is the delay reported. Before any round trip (no command yet) the delay is taken as 0.

    fixed=True (simulated time: the simulator runs the board's core on its own clock) maps board time
    as it is, and still measures the delay."""

    def __init__(self, window: int = 20, fixed: bool = False):
        self.samples: deque[tuple[float, float]] = deque(maxlen=window)  # (rtt, offset)
        self.sent_at: dict[int, float] = {}
        self.fixed = fixed
        self.offset: float | None = None
        self.delay = 0.0
        self._last_ms: int | None = None
        self._wraps = 0

    def sent(self, seq: int, t: float) -> None:
        self.sent_at[seq] = t
        if len(self.sent_at) > 256:  # only the recent ones can be reported back
            for old in sorted(self.sent_at)[:128]:
                del self.sent_at[old]

    def board_seconds(self, board_ms: int) -> float:
        """Board time in s, unwrapped (its u32 of ms wraps after 49.7 days); going back otherwise, the
        board rebooted: its clock is mapped afresh."""
        if self._last_ms is not None and board_ms < self._last_ms:
            if self._last_ms - board_ms > 1 << 31:
                self._wraps += 1
            else:
                self.samples.clear()
                self.offset, self.delay, self._wraps = None, 0.0, 0
        self._last_ms = board_ms
        return (board_ms + (self._wraps << 32)) / 1000.0

    def report(self, arrival: float, board_ms: int, last_seq: int | None, age_ms: int | None) -> None:
        """A telemetry report: its board time, and the command it says was newest (seq, ms ago) or None."""
        board = self.board_seconds(board_ms)
        if age_ms is not None and last_seq in self.sent_at:
            rtt = max(0.0, arrival - self.sent_at[last_seq] - age_ms / 1000.0)
            self.samples.append((rtt, arrival - rtt / 2 - board))
        if self.samples:
            rtt, offset = min(self.samples)
            self.delay = rtt / 2
            self.offset = offset
        elif self.offset is None:
            self.offset = arrival - board
        if self.fixed:
            self.offset = 0.0

    def host_time(self, board_ms: int) -> float:
        """A board time (ms, of the latest reports' era) on the host's clock."""
        base = self._wraps - (1 if self._last_ms is not None and board_ms > self._last_ms + (1 << 31) else 0)
        return (board_ms + (base << 32)) / 1000.0 + (self.offset or 0.0)
