"""Simulated sensors (2.5): an OptiTrack-like pose source and the prototype's ultrasonic range finder.

Both are pure and seeded: the same seed and the same truth sequence give the same measurements.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from blimp_core.models.sixdof import TrueState, quaternion_from_euler


@dataclass(frozen=True)
class MocapMeasurement:
    stamp: float  # camera time of the frame (s): when the pose was true, not when it arrives
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]  # x, y, z, w
    valid: bool  # False: the body was not tracked (dropout)


@dataclass(frozen=True)
class Dropout:
    start: float
    duration: float


@dataclass(frozen=True)
class Burst:
    """A window of simulated time in which a fault has a value (a latency spike's delay in s, a
    share of false detections)."""

    start: float
    duration: float
    value: float

    def at(self, t: float) -> float:
        return self.value if self.start <= t < self.start + self.duration else 0.0


class MocapSensor:
    """Poses at `rate` Hz with position noise (1 mm std by default), yaw noise, a delivery latency,
    scheduled dropouts and false detections: with probability `outlier_rate` a frame's position is
    displaced by `outlier_distance` in a random direction (reflections on the balloon, 5.4.1.1).
    Latency spikes delay the frames captured in their window (delivery stays in order, so the
    frames after a spike come in a burst, as over a congested link); outlier bursts raise the rate
    of false detections for a while. Both lists may grow during a run (faults injected at run time)."""

    def __init__(self, rate: float = 100.0, noise_std: float = 0.001, yaw_noise_std: float = 0.001,
                 latency: float = 0.0, dropouts: tuple[Dropout, ...] = (), outlier_rate: float = 0.0,
                 outlier_distance: float = 0.5, seed: int = 0, latency_spikes: tuple[Burst, ...] = (),
                 outlier_bursts: tuple[Burst, ...] = ()):
        self.period = 1.0 / rate
        self.noise_std = noise_std
        self.yaw_noise_std = yaw_noise_std
        self.latency = latency
        self.dropouts = list(dropouts)
        self.outlier_rate = outlier_rate
        self.outlier_distance = outlier_distance
        self.latency_spikes = list(latency_spikes)
        self.outlier_bursts = list(outlier_bursts)
        self.rng = np.random.default_rng(seed)
        self._next_frame = 0.0
        self._in_flight: deque[tuple[float, MocapMeasurement]] = deque()

    def _dropped(self, t: float) -> bool:
        return any(d.start <= t < d.start + d.duration for d in self.dropouts)

    def _measure(self, truth: TrueState) -> MocapMeasurement:
        noise = self.rng.normal(0.0, self.noise_std, 3)
        yaw_noise = self.rng.normal(0.0, self.yaw_noise_std)
        position = [p + n for p, n in zip(truth.position, noise)]
        outlier_rate = max([self.outlier_rate] + [b.at(truth.t) for b in self.outlier_bursts])
        if outlier_rate and self.rng.random() < outlier_rate:
            direction = self.rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            position = [p + self.outlier_distance * d for p, d in zip(position, direction)]
        roll, pitch, yaw = truth.euler
        valid = not self._dropped(truth.t)
        quaternion = quaternion_from_euler(roll, pitch, yaw + yaw_noise) if valid else (0.0, 0.0, 0.0, 1.0)
        return MocapMeasurement(stamp=truth.t, position=tuple(position), quaternion=quaternion, valid=valid)

    def sample(self, truth: TrueState) -> list[MocapMeasurement]:
        """Call once per plant step with the truth at truth.t; returns the frames delivered by then."""
        if truth.t + 1e-9 >= self._next_frame:
            self._next_frame = (math.floor(truth.t / self.period + 1e-9) + 1) * self.period  # frames on a grid
            spike = max([0.0] + [b.at(truth.t) for b in self.latency_spikes])
            self._in_flight.append((truth.t + self.latency + spike, self._measure(truth)))
        out = []
        while self._in_flight and self._in_flight[0][0] <= truth.t + 1e-9:
            out.append(self._in_flight.popleft()[1])
        return out


class UltrasonicSensor:
    """LV-MaxSonar-EZ1 pointing down (2.5): 10 Hz, 1 inch (2.54 cm) resolution, 0 to 6.45 m, and
    false detections (a random reading in range) with probability `false_rate`."""

    RESOLUTION = 0.0254
    MAX_RANGE = 6.45

    def __init__(self, rate: float = 10.0, false_rate: float = 0.0, seed: int = 0):
        self.period = 1.0 / rate
        self.false_rate = false_rate
        self.rng = np.random.default_rng(seed)
        self._next = 0.0

    def sample(self, t: float, altitude: float) -> float | None:
        """The reading (m) when a measurement is due at time t, else None."""
        if t + 1e-9 < self._next:
            return None
        self._next += self.period
        if self.false_rate and self.rng.random() < self.false_rate:
            return round(self.rng.uniform(0.0, self.MAX_RANGE) / self.RESOLUTION) * self.RESOLUTION
        clipped = min(max(altitude, 0.0), self.MAX_RANGE)
        return round(clipped / self.RESOLUTION) * self.RESOLUTION
