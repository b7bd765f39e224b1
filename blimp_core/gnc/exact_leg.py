"""A mission leg flown by the exact controller of 4.2.1.1 ([mission] path = "exact"; the sequencer's).

The body centre goes straight from where it stands to where it stands with Q at the waypoint and the
hull along the leg (C* = W - q e(heading)), on a flat trajectory from rest to rest
(blimp_core/gnc/flat_trajectory.py) at 1.5 x the mission's speed: the peak of the cubic leg of the same
mean speed, so that the leg takes about as long. The trajectory starts heading along the leg, and the
exact law takes over with the surge being flown, so the hull is turned to the leg's heading first
(mode "turn": the yaw controller, thrust holding the centre), for a time set when the leg is planned
(the sequencer's legs are planned in time: the next one follows this one's end), and started sooner
once the hull is along the leg (the sequencer's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from blimp_core.gnc.exact import held_heading_reference
from blimp_core.gnc.flat_trajectory import FlatTrajectory, straight
from blimp_core.gnc.planar import Q_DISTANCE, point_q

SPEED_FACTOR = 1.5  # the cruise against the mission's (mean) speed
RAMP = 3.0  # s from rest to the cruise, and back
MIN_LENGTH = 0.2  # m of the centre's planar travel: a shorter leg stays a cubic of Q's reference
TURN_BASE, TURN_PER_RAD = 2.0, 4.0  # s of the turn to the leg's heading: the yaw controller's ~5 s a right angle
TURN_TOLERANCE = 0.1  # rad: a heading this close is not turned first


def turn_time(error: float) -> float:
    """s given to turn the hull by `error` rad before the trajectory starts (none within TURN_TOLERANCE)."""
    error = abs(math.atan2(math.sin(error), math.cos(error)))
    return 0.0 if error <= TURN_TOLERANCE else TURN_BASE + TURN_PER_RAD * error


@dataclass(frozen=True)
class ExactLeg:
    """The turn from t_turn to the trajectory's t0, then the trajectory to its t_end."""

    heading: float  # the leg's, rad
    centre: tuple[float, float]  # where the centre stands at the start
    t_turn: float
    trajectory: FlatTrajectory

    @staticmethod
    def plan(t: float, q_start, psi: float, target, speed: float) -> ExactLeg | None:
        """The leg from Q at q_start (its (s, r), with the hull at psi) to Q at `target` from t on; None when
        the centre would travel less than MIN_LENGTH (a climb, a point on the spot)."""
        centre = point_q(q_start[0], q_start[1], psi, -Q_DISTANCE)
        heading = math.atan2(target[1] - centre[1], target[0] - centre[0])
        end = point_q(target[0], target[1], heading, -Q_DISTANCE)
        if math.dist(centre, end) < MIN_LENGTH:
            return None
        heading = math.atan2(end[1] - centre[1], end[0] - centre[0])
        t0 = t + turn_time(heading - psi)
        return ExactLeg(heading, centre, t, FlatTrajectory(straight(centre, end), SPEED_FACTOR * speed, t0=t0,
                                                           ramp=RAMP))

    def started_at(self, t: float) -> ExactLeg:
        """The leg with its trajectory started at t (the turn done sooner than planned)."""
        return replace(self, trajectory=self.trajectory.starting_at(t))

    @property
    def t0(self) -> float:
        return self.trajectory.t0

    @property
    def t_end(self) -> float:
        return self.trajectory.t_end

    def planar(self, t: float) -> tuple[str, tuple[float, ...], object]:
        """(mode, Q's (s, r, s', r', s'', r''), flat sample or None) at t: the turn at the start (Q ahead of
        the standing centre along the leg), then the trajectory, Q ahead of it along the leg (for the
        guard and the logs: the planar channel flies the trajectory itself, with the heading it implies)."""
        if t < self.t0:
            s, r = point_q(self.centre[0], self.centre[1], self.heading, Q_DISTANCE)
            return "turn", (s, r, 0.0, 0.0, 0.0, 0.0), None
        flat = self.trajectory.sample(t)
        q = held_heading_reference(flat, self.heading, Q_DISTANCE)
        return "exact", (q.s, q.r, q.s_dot, q.r_dot, q.s_ddot, q.r_ddot), flat
