"""Disturbances as data: each channel is a sum of terms, written in TOML and shared by every
scenario and by the plant simulator.

    [disturbance]
    d_z = [{type="constant", value=5.0}, {type="step", time=100.0, value=-15.0}]
    d_x = [{type="sine", amplitude=0.08, omega=0.1, phase=0.0}, {type="noise", std=0.03, seed=1}]
    force_x = [{type="impulse", time=50.0, value=0.4, duration=0.5}]

Terms: constant(value); step(time, value): adds value from `time` on; sine(amplitude, omega, phase);
noise(std, seed, period=0.01): white Gaussian, held over `period`, the same sequence for the same
seed whatever the query pattern; impulse(time, value, duration): value during [time, time+duration).
Any term may carry `start` and/or `end` (s): it acts only on [start, end), for piecewise signals.
Channels of the nominal plants: d_z (command units), d_x, d_y (m/s^2), d_psi (rad/s^2). Channels of the
6-DOF plant (world frame, z up): force_x, force_y, force_z (N), torque_z (N m), buoyancy (N of lift in
excess of neutral; negative: heavier than air).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

NOMINAL_CHANNELS = ("d_z", "d_x", "d_y", "d_psi")
PLANT_CHANNELS = ("force_x", "force_y", "force_z", "torque_z", "buoyancy")
CHANNELS = NOMINAL_CHANNELS + PLANT_CHANNELS


class DisturbanceError(ValueError):
    """A disturbance description that cannot be used (names the channel, term and field)."""


WINDOW = {"start": -math.inf, "end": math.inf}  # optional on every term

TERM_FIELDS: dict[str, dict[str, Any]] = {
    # field -> default (None: required)
    "constant": {"value": None},
    "step": {"time": None, "value": None},
    "sine": {"amplitude": None, "omega": None, "phase": 0.0},
    "noise": {"std": None, "seed": 0, "period": 0.01},
    "impulse": {"time": None, "value": None, "duration": None},
}


@dataclass
class Term:
    type: str
    params: dict[str, float]
    _noise: np.ndarray | None = field(default=None, repr=False)
    _rng: np.random.Generator | None = field(default=None, repr=False)

    def value(self, t: float) -> float:
        p = self.params
        if not p["start"] <= t < p["end"]:
            return 0.0
        if self.type == "constant":
            return p["value"]
        if self.type == "step":
            return p["value"] if t >= p["time"] else 0.0
        if self.type == "sine":
            return p["amplitude"] * math.sin(p["omega"] * t + p["phase"])
        if self.type == "impulse":
            return p["value"] if p["time"] <= t < p["time"] + p["duration"] else 0.0
        return self._noise_at(t)

    def _noise_at(self, t: float) -> float:
        k = max(0, int(math.floor(t / self.params["period"] + 1e-9)))
        if self._rng is None:
            self._rng = np.random.default_rng(int(self.params["seed"]))
            self._noise = np.empty(0)
        while k >= len(self._noise):  # extend the one sequence in order: deterministic for a seed
            self._noise = np.concatenate([self._noise, self._rng.standard_normal(4096)])
        return float(self.params["std"] * self._noise[k])


@dataclass
class Signal:
    """A sum of terms; value(t) is the disturbance at time t (0 when there are no terms)."""

    terms: list[Term] = field(default_factory=list)

    def value(self, t: float) -> float:
        return sum(term.value(t) for term in self.terms) if self.terms else 0.0

    def __bool__(self) -> bool:
        return bool(self.terms)


def parse_terms(items: Any, where: str) -> Signal:
    if not isinstance(items, list):
        raise DisturbanceError(f"{where}: expected a list of terms like [{{type=\"constant\", value=1.0}}]")
    terms = []
    for i, item in enumerate(items):
        label = f"{where}[{i}]"
        if not isinstance(item, dict) or "type" not in item:
            raise DisturbanceError(f"{label}: each term is a table with a type")
        kind = item["type"]
        if kind not in TERM_FIELDS:
            raise DisturbanceError(f"{label}: unknown type {kind!r} (known: {', '.join(TERM_FIELDS)})")
        spec = TERM_FIELDS[kind]
        params = {}
        for key, value in item.items():
            if key == "type":
                continue
            if key not in spec and key not in WINDOW:
                raise DisturbanceError(f"{label}: {kind} has no field {key!r} "
                                       f"(fields: {', '.join([*spec, *WINDOW])})")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise DisturbanceError(f"{label} {key}: expected a finite number, got {value!r}")
            params[key] = float(value)
        for key, default in {**spec, **WINDOW}.items():
            if key not in params:
                if default is None:
                    raise DisturbanceError(f"{label}: {kind} needs {key!r}")
                params[key] = float(default)
        if kind == "noise" and (params["std"] < 0 or params["period"] <= 0):
            raise DisturbanceError(f"{label}: noise needs std >= 0 and period > 0")
        if kind == "impulse" and params["duration"] <= 0:
            raise DisturbanceError(f"{label} duration: must be > 0")
        terms.append(Term(kind, params))
    return Signal(terms)


@dataclass
class Disturbances:
    """All channels of a scenario; a channel not given is zero."""

    channels: dict[str, Signal] = field(default_factory=dict)

    def value(self, channel: str, t: float) -> float:
        signal = self.channels.get(channel)
        return signal.value(t) if signal else 0.0

    def __contains__(self, channel: str) -> bool:
        return bool(self.channels.get(channel))


def parse_disturbances(table: Any, where: str = "disturbance") -> Disturbances:
    """{"d_z": [terms...], ...} -> Disturbances (DisturbanceError names the channel and the term)."""
    if table is None:
        return Disturbances()
    if not isinstance(table, dict):
        raise DisturbanceError(f"{where}: expected a table of channels ({', '.join(CHANNELS)})")
    channels = {}
    for name, items in table.items():
        if name not in CHANNELS:
            raise DisturbanceError(f"{where}: unknown channel {name!r} (known: {', '.join(CHANNELS)})")
        channels[name] = parse_terms(items, f"{where}.{name}")
    return Disturbances(channels)
