"""A landing: a controlled descent at a set speed to the floor at one point, touchdown detected, then the
motors off. The operator's `blimp mission land`, the hard fence and the battery all land this way (the
sequencer's state "land"; the guard keeps the point inside the fence).

The reference falls at `speed` from where the blimp is (z_ref = z_0 - speed (t - t_0), z_ref' = -speed fed
forward) down to the floor's touchdown height and stays there. Touchdown is the measured body centre
within TOUCH_TOLERANCE of that height, or, once the reference has reached the floor, the blimp no longer
going down (not STALL_DROP lower for STALL_TIME) while the reference is STALL_GAP below it: it rests on
the floor higher than configured, or on something else, and pressing on would only wind up the altitude
chain's disturbance estimate. (Only once the reference is down: a blimp still climbing when the landing
began is not "stalled" while the chain turns it round.)
"""

from __future__ import annotations

from dataclasses import dataclass

TOUCH_TOLERANCE = 0.03  # m above the touchdown height: landed
STALL_TIME = 3.0  # s without going STALL_DROP lower, the reference down and below: landed where it rests
STALL_DROP = 0.01  # m
STALL_GAP = 0.05  # m: the reference this far below the blimp for a stall to count


@dataclass
class Landing:
    """step(t, z) -> (z_ref, z_ref'); `touched` once the blimp is down. `point` is Q's (s, r) kept meanwhile."""

    t0: float
    z0: float
    point: tuple[float, float]
    floor: float  # the touchdown height of the body centre, m
    speed: float  # m/s
    why: str = "operator"
    touched: bool = False
    _lowest: float | None = None
    _lowest_at: float = 0.0

    def reference(self, t: float) -> tuple[float, float]:
        """z_ref = max(floor, z_0 - speed (t - t_0)), and its rate."""
        z = self.z0 - self.speed * max(0.0, t - self.t0)
        return (self.floor, 0.0) if z <= self.floor else (z, -self.speed)

    def step(self, t: float, z: float) -> tuple[float, float]:
        """The reference at t, after checking touchdown on the measured z."""
        z_ref, rate = self.reference(t)
        pressing = rate == 0.0 and z_ref < z - STALL_GAP
        if not pressing:
            self._lowest = None
        elif self._lowest is None or z < self._lowest - STALL_DROP:
            self._lowest, self._lowest_at = z, t
        stalled = pressing and t - self._lowest_at >= STALL_TIME
        if z <= self.floor + TOUCH_TOLERANCE or stalled:
            self.touched = True
        return z_ref, rate
