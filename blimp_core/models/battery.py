"""The simulated blimp's battery: a LiPo pack whose voltage sags under the motors' load and falls as it
discharges, and whose voltage sets the thrust the motors give.

    [sim] battery = {capacity = 0.9, charge = 1.0, cells = 0, resistance = 0.15, idle = 0.1, motor = 0.6}

capacity (Ah), charge at the start (0..1), cells (0: the vehicle's: the V2 2S, the prototype 1S),
internal resistance of the pack (ohm), the board's and radio's current (A), and one motor's current at
full duty (A; the current goes as the duty). The open-circuit voltage per cell follows a typical LiPo's
discharge curve (OCV below, by state of charge); the terminal voltage is OCV x cells - I R. A brushed
motor's speed goes as the voltage across it and a propeller's thrust as the square of its speed, so at
one duty the thrust goes as (V / V_full)^2, V_full the pack's voltage at full charge and no load: what
the motor constants of the model are for (blimp_core/models/params.py). An empty table: no pack (the
supply ideal, the thrust as the model's, and no battery for the board to measure).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# (state of charge, V per cell at no load): a LiPo's curve, flat from 80 % to 20 %, steep at the ends
OCV = ((0.0, 3.0), (0.05, 3.3), (0.1, 3.55), (0.2, 3.68), (0.4, 3.77), (0.6, 3.86), (0.8, 4.0), (0.95, 4.13),
       (1.0, 4.2))
CELLS = {"v2": 2, "prototype": 1}  # the V2's 7.4 V pack (thesis B.1.1); the Fio's 1S LiPo
FIELDS = {"capacity": (0.9, 0.001, 100.0), "charge": (1.0, 0.0, 1.0), "cells": (0, 0, 12),
          "resistance": (0.15, 0.0, 10.0), "idle": (0.1, 0.0, 10.0), "motor": (0.6, 0.0, 100.0)}


class PackError(ValueError):
    """A [sim] battery table that cannot be simulated (names the field)."""


def open_circuit(charge: float) -> float:
    """V per cell at no load, by state of charge (OCV, interpolated)."""
    charge = min(1.0, max(0.0, charge))
    for (c0, v0), (c1, v1) in zip(OCV, OCV[1:]):
        if charge <= c1:
            return v0 + (v1 - v0) * (charge - c0) / (c1 - c0)
    return OCV[-1][1]


@dataclass
class Pack:
    capacity: float  # Ah
    charge: float  # 0..1
    cells: int
    resistance: float  # ohm
    idle: float  # A
    motor: float  # A per motor at full duty
    voltage: float = 0.0  # V at its terminals, after the last step
    current: float = 0.0  # A

    def __post_init__(self):
        self.voltage = self.cells * open_circuit(self.charge)

    @property
    def full(self) -> float:
        """V at full charge and no load: the voltage the model's motor constants are for."""
        return self.cells * OCV[-1][1]

    def step(self, dt: float, duties) -> float:
        """dt s at these four duties (0..1): the charge drawn, the terminal voltage after."""
        self.current = self.idle + self.motor * sum(min(1.0, abs(d)) for d in duties)
        self.charge = max(0.0, self.charge - self.current * dt / 3600.0 / self.capacity)
        self.voltage = max(0.0, self.cells * open_circuit(self.charge) - self.current * self.resistance)
        return self.voltage

    @property
    def thrust_factor(self) -> float:
        """(V / V_full)^2: the share of the model's thrust the motors give at this voltage."""
        return (self.voltage / self.full) ** 2


def pack_from(table: dict, model: str, where: str = "[sim] battery") -> Pack | None:
    """The pack of a [sim] battery table (None: empty, no pack); PackError names a bad field."""
    if not table:
        return None
    values = {}
    for key, value in table.items():
        if key not in FIELDS:
            raise PackError(f"{where}: unknown field {key!r} (fields: {', '.join(FIELDS)})")
        default, lo, hi = FIELDS[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or not lo <= value <= hi or (key == "cells" and value != int(value)):
            raise PackError(f"{where} {key}: {value!r}, expected a number in [{lo:g}, {hi:g}]")
        values[key] = value
    get = {key: values.get(key, default) for key, (default, _, _) in FIELDS.items()}
    return Pack(float(get["capacity"]), float(get["charge"]), int(get["cells"]) or CELLS[model],
                float(get["resistance"]), float(get["idle"]), float(get["motor"]))
