"""The estimator's core: mocap poses -> pose, rates and the point Q (4.5), coasting over frames
without a valid measurement.

Rates come from HOMD differentiators (3.23) on x, y, z, the unwrapped yaw and Q = (s, r). A frame
without a valid pose (rejected by the mocap gate, or not tracked) is answered with the prediction
of a constant-rate model from the last measurement, marked stale, with its age; the differentiators
are not fed (a prediction is not a measurement). After `reset_after` s without a measurement the
filters restart at the next one, so no estimate is carried over a long gap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from blimp_core.gnc.differentiators import homd
from blimp_core.gnc.flight import YawUnwrapper, yaw_from_quaternion
from blimp_core.gnc.planar import point_q

CHANNELS = ("x", "y", "z", "psi", "s", "r")


@dataclass(frozen=True)
class Estimate:
    stamp: float
    x: float
    y: float
    z: float
    psi: float  # (-pi, pi]
    rates: dict  # channel -> rate
    s: float
    r: float
    stale: bool
    age: float  # s since the last measurement


def wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


class PoseEstimator:
    def __init__(self, gains=(25.0, 100.0, 25.0), reset_after: float = 0.5):
        self.gains = tuple(gains)
        self.reset_after = reset_after
        self.last: Estimate | None = None  # the last measured estimate
        self._start()

    def _start(self) -> None:
        self.diffs = {name: homd(self.gains, unit_scale=100.0, max_substep=0.002) for name in CHANNELS}
        self.unwrap = YawUnwrapper()
        self.last = None

    def step(self, stamp: float, pose: tuple | None) -> Estimate | None:
        """pose: (x, y, z, qx, qy, qz, qw) measured at `stamp`, or None; None back when nothing is
        known yet (no measurement so far, or none for reset_after s)."""
        if pose is None:
            return self.coast(stamp)
        if self.last is not None and stamp - self.last.stamp > self.reset_after:
            self._start()  # a long gap: begin afresh rather than from old filter state
        x, y, z, qx, qy, qz, qw = pose
        yaw = yaw_from_quaternion(qx, qy, qz, qw)
        s, r = point_q(x, y, yaw)
        dt = 0.0 if self.last is None else max(0.0, stamp - self.last.stamp)
        rates = {name: self.diffs[name].step(dt, value)[1]
                 for name, value in zip(CHANNELS, (x, y, z, self.unwrap(yaw), s, r))}
        self.last = Estimate(stamp, x, y, z, yaw, rates, s, r, False, 0.0)
        return self.last

    def coast(self, stamp: float) -> Estimate | None:
        m = self.last
        if m is None or stamp - m.stamp > self.reset_after:
            return None
        age = max(0.0, stamp - m.stamp)
        x, y, z, psi, s, r = (getattr(m, c) + m.rates[c] * age for c in CHANNELS)
        return Estimate(stamp, x, y, z, wrap(psi), m.rates, s, r, True, age)
