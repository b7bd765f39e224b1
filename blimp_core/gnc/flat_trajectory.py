"""Flat trajectories of the body centre for the exact controller (blimp_core/gnc/exact.py): x(t), y(t)
with four continuous derivatives, from rest to rest along a path at a cruise speed.

In (4.1) the body centre is a flat output: the heading and both inputs follow from x, y and their
derivatives (exact.flat_inputs). So a path is flown with the heading it implies: psi = atan2(y'' - a y',
x'' - a x'), along the tangent at a steady speed (a < 0 is the drag the thrust answers) and turned
toward the path's inside by the centripetal part. The surge is b u = |(x'' - a x', y'' - a y')|, at
least |a| V minus the path's acceleration: at 0.15 m/s and the V2's a = -0.24 /s that is 0.036 m/s^2
(u = 44), and the trajectory's accelerations stay well below it (a ramp of `ramp` s takes
V / ramp ~ 0.02 m/s^2 at most), so u stays off the singularity of (4.3) while moving. It must reach
zero at rest: the ramps are where the chain hands over to and from its low-speed law (the
chain's point-Q law).

Construction: the path's arc length tabulated, a speed profile along it (a ramp up, the cruise, the
same ramp down; the ramp's speed is the smootherstep h(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7,
whose first three derivatives are zero at its ends, so the position has four continuous derivatives),
the curve's parameter at each distance from a quintic spline of its arc length, the position sampled in
time and interpolated by a spline of degree 7 with zero rates (1st to 3rd) at both ends, whose
derivatives are the trajectory's.
"""

from __future__ import annotations

import copy
import math
from typing import Callable, Sequence

import numpy as np

from blimp_core.gnc.exact import FlatSample

Curve = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]  # sigma in [0, 1] -> (x, y)


def ramp_distance(t: np.ndarray, ramp: float, speed: float) -> np.ndarray:
    """Distance covered t s into a ramp from rest to `speed` of `ramp` s (the integral of speed h(t / ramp),
    h the smootherstep), then at `speed`."""
    tau = np.clip(t / ramp, 0.0, 1.0)
    integral = tau**5 * (7 - 14 * tau + 10 * tau**2 - 2.5 * tau**3)  # of h from 0 to tau
    return speed * ramp * integral + speed * np.maximum(t - ramp, 0.0)


def lemniscate(width: float, height: float, centre: tuple[float, float] = (0.0, 0.0)) -> Curve:
    """The lemniscate of Gerono, width x height, once round from its crossing at `centre`."""
    cx, cy = centre

    def curve(sigma: np.ndarray):
        theta = 2 * math.pi * sigma
        return cx + width / 2 * np.sin(theta), cy + height / 2 * np.sin(2 * theta)
    return curve


def straight(start: tuple[float, float], end: tuple[float, float]) -> Curve:
    def curve(sigma: np.ndarray):
        return start[0] + (end[0] - start[0]) * sigma, start[1] + (end[1] - start[1]) * sigma
    return curve


def through(points: Sequence[tuple[float, float]]) -> Curve:
    """A smooth curve through the points in order (a quintic spline in chord length: four continuous
    derivatives, which the time spline needs of it)."""
    from scipy.interpolate import make_interp_spline

    pts = np.asarray(points, dtype=float)
    if len(pts) < 2:
        raise ValueError("a path needs at least two points")
    chord = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    if np.any(np.diff(chord) <= 0):
        raise ValueError("a path's consecutive points must differ")
    if len(pts) < 6:  # a quintic needs six points: the straight legs between them, densified
        sigma = np.linspace(0.0, chord[-1], 6)
        pts = np.column_stack([np.interp(sigma, chord, pts[:, 0]), np.interp(sigma, chord, pts[:, 1])])
        chord = sigma
    spline = make_interp_spline(chord / chord[-1], pts, k=5)

    def curve(sigma: np.ndarray):
        p = spline(sigma)
        return p[..., 0], p[..., 1]
    return curve


class FlatTrajectory:
    """The body centre's trajectory along a curve at `speed` (m/s), starting at t0, from rest to rest;
    sample(t) gives the flat outputs and their four derivatives (at rest before and after)."""

    def __init__(self, curve: Curve, speed: float, t0: float = 0.0, ramp: float = 8.0, period: float = 0.05):
        if speed <= 0 or ramp <= 0:
            raise ValueError(f"a flat trajectory needs speed > 0 and ramp > 0, got {speed}, {ramp}")
        from scipy.interpolate import make_interp_spline

        # the arc length as a smooth function of the curve's parameter (the trapezoid rule on |curve'|), and
        # its inverse a quintic spline: a piecewise-linear inverse put a kink in the position every table
        # step, which the time spline's fourth derivative turned into jitter of +-0.15 m/s^4 a step
        sigma = np.linspace(0.0, 1.0, 4001)
        xs, ys = curve(sigma)
        rate = np.hypot(np.gradient(xs, sigma, edge_order=2), np.gradient(ys, sigma, edge_order=2))
        arc = np.concatenate([[0.0], np.cumsum((rate[1:] + rate[:-1]) / 2 * np.diff(sigma))])
        self.length = float(arc[-1])
        if self.length <= 0:
            raise ValueError("a flat trajectory's path has no length")
        self.speed = min(speed, self.length / ramp)  # a short path: ramps up and straight down again
        self.ramp = ramp
        cruise = (self.length - self.speed * ramp) / self.speed
        self.duration = 2 * ramp + cruise
        self.t0 = t0
        n = int(math.ceil(self.duration / period))
        t = np.linspace(0.0, self.duration, n + 1)
        covered = np.where(t <= self.duration / 2, ramp_distance(t, ramp, self.speed),
                           self.length - ramp_distance(self.duration - t, ramp, self.speed))
        parameter = make_interp_spline(arc, sigma, k=5)
        px, py = curve(np.clip(parameter(covered), 0.0, 1.0))
        rest = ([(1, 0.0), (2, 0.0), (3, 0.0)], [(1, 0.0), (2, 0.0), (3, 0.0)])
        self._x = make_interp_spline(t, px, k=7, bc_type=rest)
        self._y = make_interp_spline(t, py, k=7, bc_type=rest)
        self._dx = [self._x.derivative(i) for i in range(1, 5)]
        self._dy = [self._y.derivative(i) for i in range(1, 5)]
        self.start_heading = math.atan2(ys[1] - ys[0], xs[1] - xs[0])  # the tangent it leaves along
        self.start = (float(px[0]), float(py[0]))
        self.end = (float(px[-1]), float(py[-1]))

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration

    def starting_at(self, t0: float) -> FlatTrajectory:
        """The same trajectory started at t0 instead."""
        moved = copy.copy(self)
        moved.t0 = t0
        return moved

    def sample(self, t: float) -> FlatSample:
        tau = t - self.t0
        if tau <= 0.0:
            return FlatSample.at_rest(*self.start)
        if tau >= self.duration:
            return FlatSample.at_rest(*self.end)
        return FlatSample((float(self._x(tau)), *(float(d(tau)) for d in self._dx)),
                          (float(self._y(tau)), *(float(d(tau)) for d in self._dy)))
