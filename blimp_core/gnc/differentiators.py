"""Differentiators of 3.3 in the common form (3.23), of any number of states n:

    x_i' = -k_i [x_1 - y]^(i alpha - (i - 1)) + x_(i+1),   x_n' = -k_n [x_1 - y]^(n alpha - (n - 1))

HG: alpha = 1 (linear); HOSM: alpha = (n - 1)/n (Levant's exponents, the last one a sign);
HOMD: alpha in ((n - 1)/n, 1), 5/6 in the thesis. x_1 estimates y, x_2 its derivative, and so on.

Discretisation: explicit Euler sub-steps of at most `max_substep` seconds between samples, the
measurement interpolated linearly from the previous sample to the new one (both known when the step
runs, so it is causal; holding the new sample instead would lag a ramp by half a period, 5 cm at
10 Hz and 1 m/s). The non-smooth right-hand side near e = 0 rules out higher-order schemes; with
1 ms sub-steps the thesis gains are stable at 10 Hz and at 100 Hz.

Units: homogeneous differentiators (alpha < 1) are not scale-invariant, and the thesis gains were
tuned on centimetres. `unit_scale` is how many of the tuning unit make one unit of the input
(100 for gains tuned in cm and inputs in m): the input is scaled in, the estimates scaled back, so
the answer is the same whatever unit the caller uses for its own signals.
"""

from __future__ import annotations

import math
from typing import Sequence


def signed_power(x: float, a: float) -> float:
    """[x]^a = |x|^a sign(x) (3.18); a = 0 gives sign(x)."""
    if x == 0.0:
        return 0.0
    return math.copysign(abs(x) ** a, x) if a != 0.0 else math.copysign(1.0, x)


def homogeneous_exponents(n: int, alpha: float) -> list[float]:
    """alpha_i = i alpha - (i - 1), i = 1..n (3.19)."""
    return [i * alpha - (i - 1) for i in range(1, n + 1)]


class HomogeneousDifferentiator:
    """(3.23) with n = len(gains) states; step(dt, y) returns (x_1, ..., x_n) in the caller's units."""

    def __init__(self, gains: Sequence[float], alpha: float, unit_scale: float = 1.0, max_substep: float = 0.001):
        n = len(gains)
        if n < 2:
            raise ValueError("a differentiator needs at least two gains")
        if not (n - 1) / n - 1e-12 <= alpha <= 1.0:
            raise ValueError(f"alpha must be in [(n-1)/n, 1] = [{(n - 1) / n:.3f}, 1], got {alpha}")
        if any(k <= 0 for k in gains):
            raise ValueError(f"gains must be positive, got {list(gains)}")
        self.gains = tuple(float(k) for k in gains)
        self.alpha = alpha
        self.exponents = homogeneous_exponents(n, alpha)
        self.scale = unit_scale
        self.max_substep = max_substep
        self.x: list[float] | None = None  # internal state, in the tuning unit
        self.last_y = 0.0  # previous sample, in the tuning unit

    def reset(self, y: float) -> None:
        """Start at y with zero derivatives (avoids the transient of starting from 0)."""
        self.x = [y * self.scale] + [0.0] * (len(self.gains) - 1)
        self.last_y = y * self.scale

    def step(self, dt: float, y: float) -> tuple[float, ...]:
        """Advance by dt to the new sample y (the interval just ended); return the estimates."""
        if self.x is None:
            self.reset(y)
            return self.estimates()
        y0, y1 = self.last_y, y * self.scale
        self.last_y = y1
        n_sub = max(1, math.ceil(dt / self.max_substep - 1e-9))
        h = dt / n_sub
        x, k, p = self.x, self.gains, self.exponents
        n = len(x)
        if n in (3, 4):  # the chains' cases, written out: the same operations in the same order (the same bits)
            (self._step3 if n == 3 else self._step4)(h, n_sub, y0, y1)
            return self.estimates()
        for j in range(n_sub):
            e = x[0] - (y0 + (y1 - y0) * (j / n_sub))  # the sample line at the sub-step's start
            # all derivatives from the same state (explicit Euler)
            dx = [-k[i] * signed_power(e, p[i]) + (x[i + 1] if i + 1 < n else 0.0) for i in range(n)]
            for i in range(n):
                x[i] += h * dx[i]
        return self.estimates()

    def _step3(self, h: float, n_sub: int, y0: float, y1: float) -> None:
        """step's loop for three states, unrolled (the general loop's list building was most of its time)."""
        copysign = math.copysign
        x0, x1, x2 = self.x
        nk0, nk1, nk2 = (-k for k in self.gains)
        p0, p1, p2 = self.exponents
        rise = y1 - y0
        for j in range(n_sub):
            e = x0 - (y0 + rise * (j / n_sub))
            if e == 0.0:
                s0 = s1 = s2 = 0.0
            else:  # signed_power(e, p_i), (3.18)
                a = abs(e)
                s0 = copysign(a ** p0, e) if p0 != 0.0 else copysign(1.0, e)
                s1 = copysign(a ** p1, e) if p1 != 0.0 else copysign(1.0, e)
                s2 = copysign(a ** p2, e) if p2 != 0.0 else copysign(1.0, e)
            d0, d1, d2 = nk0 * s0 + x1, nk1 * s1 + x2, nk2 * s2 + 0.0
            x0 += h * d0
            x1 += h * d1
            x2 += h * d2
        self.x[:] = (x0, x1, x2)

    def _step4(self, h: float, n_sub: int, y0: float, y1: float) -> None:
        """step's loop for four states, unrolled."""
        copysign = math.copysign
        x0, x1, x2, x3 = self.x
        nk0, nk1, nk2, nk3 = (-k for k in self.gains)
        p0, p1, p2, p3 = self.exponents
        rise = y1 - y0
        for j in range(n_sub):
            e = x0 - (y0 + rise * (j / n_sub))
            if e == 0.0:
                s0 = s1 = s2 = s3 = 0.0
            else:  # signed_power(e, p_i), (3.18)
                a = abs(e)
                s0 = copysign(a ** p0, e) if p0 != 0.0 else copysign(1.0, e)
                s1 = copysign(a ** p1, e) if p1 != 0.0 else copysign(1.0, e)
                s2 = copysign(a ** p2, e) if p2 != 0.0 else copysign(1.0, e)
                s3 = copysign(a ** p3, e) if p3 != 0.0 else copysign(1.0, e)
            d0, d1, d2, d3 = nk0 * s0 + x1, nk1 * s1 + x2, nk2 * s2 + x3, nk3 * s3 + 0.0
            x0 += h * d0
            x1 += h * d1
            x2 += h * d2
            x3 += h * d3
        self.x[:] = (x0, x1, x2, x3)

    def estimates(self) -> tuple[float, ...]:
        assert self.x is not None
        return tuple(v / self.scale for v in self.x)


def high_gain(gains: Sequence[float], **kw) -> HomogeneousDifferentiator:
    """HG differentiator: (3.23) with alpha = 1."""
    return HomogeneousDifferentiator(gains, 1.0, **kw)


def hosm(gains: Sequence[float], **kw) -> HomogeneousDifferentiator:
    """HOSM differentiator (Levant's exponents): (3.23) with alpha = (n - 1)/n."""
    n = len(gains)
    return HomogeneousDifferentiator(gains, (n - 1) / n, **kw)


def homd(gains: Sequence[float], alpha: float = 5 / 6, **kw) -> HomogeneousDifferentiator:
    """HOMD differentiator: (3.23) with alpha in ((n-1)/n, 1), 5/6 in the thesis."""
    n = len(gains)
    if not (n - 1) / n < alpha < 1:
        raise ValueError(f"HOMD needs alpha in (({n}-1)/{n}, 1), got {alpha}")
    return HomogeneousDifferentiator(gains, alpha, **kw)
