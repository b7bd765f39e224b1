"""Clocks, fixed-rate schedules and deadline misses; and no wall-clock reads outside timing.py."""

from __future__ import annotations

import re
import threading

import pytest

from blimp_core.base.timing import FixedRate, RateLoop, SimClock, WallClock
from conftest import ROOT


def test_fixed_rate_counts_late_and_skipped_ticks():
    s = FixedRate(0.1, start=1.0)
    assert not s.due(0.99) and s.due(1.0)
    s.tick(1.01)  # on time (within half a period)
    assert s.misses == 0 and s.next_deadline == pytest.approx(1.1)
    s.tick(1.17)  # 70 ms late: a miss
    assert s.misses == 1 and s.next_deadline == pytest.approx(1.2)
    s.tick(1.52)  # deadlines 1.2, 1.3, 1.4, 1.5 passed: 3 whole periods skipped
    assert s.misses == 4 and s.next_deadline == pytest.approx(1.6)
    with pytest.raises(ValueError, match="period must be > 0"):
        FixedRate(0.0, start=0.0)


def test_sim_clock_advances_and_wakes_waiters():
    clock = SimClock()
    stop = threading.Event()
    assert not clock.started
    reached = []
    waiter = threading.Thread(target=lambda: reached.append(clock.wait_until(0.3, stop)))
    waiter.start()
    for k in range(1, 5):
        clock.advance(0.1 * k)
    waiter.join(5)
    assert reached == [True]
    clock.advance(0.2)  # an older sample (reordered) does not move time back
    assert clock.now() == pytest.approx(0.4)
    stop.set()
    assert clock.wait_until(99.0, stop) is False


def test_rate_loop_on_simulated_time_counts_misses():
    clock = SimClock()
    clock.advance(0.0)
    stop = threading.Event()
    loop = RateLoop(clock, 0.01, stop)
    ticks: list[float] = []
    woke = threading.Semaphore(0)

    def body():
        while len(ticks) < 3 and loop.sleep():
            ticks.append(clock.now())
            woke.release()

    thread = threading.Thread(target=body)
    thread.start()
    for t_sim in (0.01, 0.02, 0.05):  # the third tick comes two periods late
        clock.advance(t_sim)
        assert woke.acquire(timeout=5), f"no tick at {t_sim}"
    thread.join(5)
    assert ticks == pytest.approx([0.01, 0.02, 0.05])
    assert loop.misses == 2


def test_wall_clock_waits_and_stops():
    clock = WallClock()
    stop = threading.Event()
    t0 = clock.now()
    assert clock.wait_until(t0 + 0.02, stop)
    assert clock.now() >= t0 + 0.02
    stop.set()
    assert clock.wait_until(t0 + 60, stop) is False


WALL_READS = re.compile(r"time\.(time|monotonic|perf_counter|time_ns|monotonic_ns)\(|datetime\.(datetime\.)?now\(")


def test_nothing_else_reads_the_wall_clock():
    offenders = []
    for folder in ("blimp_core", "apps"):
        for path in (ROOT / folder).rglob("*.py"):
            if path == ROOT / "blimp_core" / "base" / "timing.py":
                continue
            for n, line in enumerate(path.read_text().splitlines(), 1):
                if WALL_READS.search(line):
                    offenders.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()}")
    assert offenders == []
