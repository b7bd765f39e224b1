"""The battery's monitor: the board's measured voltage -> filtered, per cell, and a level (ok, low, critical)
that the sequencer's guard acts on (blimp_core/gnc/guard.py: a landing).

The voltage is filtered first-order (time constant `filter`): the motors' PWM and their steps of current
move a LiPo's terminal voltage by tenths of a volt for a moment (its internal resistance), which is load,
not charge. A level is reached once the filtered voltage per cell has stayed below its threshold for
`hold` s (Crazyswarm2 users asked for ~3 s: IMRCLab/crazyswarm2#696), and kept: the voltage of a pack
that has landed recovers as its load goes, which says nothing about its charge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from blimp_core.models.battery import CELLS

LEVELS = ("ok", "low", "critical")


@dataclass(frozen=True)
class BatteryConfig:
    cells: int = 2
    low: float = 3.5  # V per cell, under load
    critical: float = 3.3
    hold: float = 3.0  # s below a threshold before its level
    filter: float = 1.0  # s, the low-pass's time constant

    @classmethod
    def from_section(cls, section: dict, model: str) -> "BatteryConfig":
        """From a deployment's [battery] section (cells 0: the vehicle model's)."""
        return cls(section["cells"] or CELLS[model], section["low"], section["critical"], section["hold"],
                   section["filter"])


@dataclass(frozen=True)
class BatteryReading:
    voltage: float  # V, as measured
    filtered: float  # V
    per_cell: float  # V
    level: str  # LEVELS
    since: float | None  # when the level was reached (None: ok)


@dataclass
class BatteryMonitor:
    """step(t, volts) -> BatteryReading."""

    config: BatteryConfig
    level: str = "ok"
    since: float | None = None
    _filtered: float | None = None
    _at: float = 0.0
    _below: dict | None = None  # level -> when the filtered voltage went below its threshold

    def step(self, t: float, volts: float) -> BatteryReading:
        c = self.config
        if self._filtered is None or t <= self._at:
            self._filtered = volts if self._filtered is None else self._filtered
        else:
            self._filtered += (volts - self._filtered) * (1.0 - math.exp(-(t - self._at) / c.filter))
        self._at = t
        per_cell = self._filtered / c.cells
        below = self._below if self._below is not None else {}
        for level, threshold in (("low", c.low), ("critical", c.critical)):
            if per_cell < threshold:
                below.setdefault(level, t)
            else:
                below.pop(level, None)
        self._below = below
        for level in ("critical", "low"):  # the worst level held long enough, never back
            if LEVELS.index(level) > LEVELS.index(self.level) and level in below and t - below[level] >= c.hold:
                self.level, self.since = level, t
                break
        return BatteryReading(volts, self._filtered, per_cell, self.level, self.since)
