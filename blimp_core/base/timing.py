"""The one timing layer: clocks, fixed-rate schedules, deadline misses.

Nothing else in blimp_core/ or apps/ reads the wall clock (a test enforces it). Real mode uses the
monotonic wall clock; sim mode follows `blimp/clock`, published by the simulator, so every node
agrees on time and a lockstep run is deterministic. Waiting is always a blocking wait with a
timeout (never a spin: a spinning thread holds the GIL and starves Zenoh's callback threads).
"""

from __future__ import annotations

import datetime
import math
import threading
import time
from typing import Protocol


class TimeSource(Protocol):
    """What nodes read time from."""

    def now(self) -> float: ...

    def wait_until(self, t: float, stop: threading.Event) -> bool:
        """Block until now() >= t; False if `stop` was set first."""
        ...


class WallClock:
    """Monotonic wall time in seconds (not the calendar: it never jumps)."""

    def now(self) -> float:
        return time.monotonic()

    def wait_until(self, t: float, stop: threading.Event) -> bool:
        while True:
            remaining = t - time.monotonic()
            if remaining <= 0:
                return True
            if stop.wait(remaining):
                return False


class SimClock:
    """Simulated time: advanced by `blimp/clock` samples; now() is the latest simulated time.

    A node advances it in its own loop, tick by tick, so its handlers and timers see every step;
    other threads may block in wait_until.
    """

    def __init__(self) -> None:
        self._t = 0.0
        self._started = False
        self._cond = threading.Condition()

    @property
    def started(self) -> bool:
        """True once a clock sample has arrived."""
        return self._started

    def advance(self, t: float) -> None:
        """Move to time t (later samples only: a reordered older clock sample is ignored)."""
        with self._cond:
            if self._started and t <= self._t:
                return
            self._t = t
            self._started = True
            self._cond.notify_all()

    def now(self) -> float:
        return self._t

    def wait_until(self, t: float, stop: threading.Event, poll: float = 0.1) -> bool:
        with self._cond:
            while not (self._started and self._t >= t):
                if stop.is_set():
                    return False
                self._cond.wait(poll)  # the poll only bounds how late a stop is seen
        return True


class FixedRate:
    """Deadlines every `period` seconds from `start`, with a deadline-miss counter.

    A tick served more than `tolerance` x period after its deadline is a miss, and so is every
    whole period that passed without a tick; the schedule then skips ahead (no catch-up burst).
    """

    def __init__(self, period: float, start: float, tolerance: float = 0.5):
        if not period > 0:
            raise ValueError(f"period must be > 0, got {period}")
        self.period = period
        self.tolerance = tolerance
        self.next_deadline = start
        self.misses = 0
        self.ticks = 0

    def due(self, now: float) -> bool:
        return now >= self.next_deadline

    def tick(self, now: float) -> None:
        """Record that the tick due at next_deadline is being served at `now`."""
        late = now - self.next_deadline
        skipped = max(0, math.floor(late / self.period))
        if skipped or late > self.tolerance * self.period:
            self.misses += max(1, skipped)
        self.next_deadline += (skipped + 1) * self.period
        self.ticks += 1


class RateLoop:
    """A fixed-rate loop: `while loop.sleep(): ...` runs the body once per period."""

    def __init__(self, clock: TimeSource, period: float, stop: threading.Event):
        self.clock = clock
        self.stop = stop
        self.schedule = FixedRate(period, clock.now() + period)

    @property
    def misses(self) -> int:
        return self.schedule.misses

    def sleep(self) -> bool:
        """Wait for the next deadline; False when the loop must end."""
        if not self.clock.wait_until(self.schedule.next_deadline, self.stop):
            return False
        self.schedule.tick(self.clock.now())
        return True


def calendar_stamp() -> str:
    """Local calendar time for names a person reads (run directories), never for control."""
    return datetime.datetime.now().strftime("%Y%m%d-%H%M%S")


def epoch_seconds() -> float:
    """Calendar time as seconds since 1970 (UTC), for dates on the calendar (a certificate's expiry)."""
    return time.time()


def elapsed() -> float:
    """Monotonic seconds for measuring durations (benchmarks, wall duration of a run)."""
    return time.perf_counter()
