"""The waypoint sequencer (thesis 5.5), as a pure state machine: a mission (blimp_core/gnc/mission.py)
flown as references for the controllers.

States: idle -> (takeoff) -> goto -> [align_yaw] -> hold -> goto ... -> done (holding the last
point and a heading); land (-> done, motors off); abort (motors off).
In goto the planar chain regulates Q ("position"); in align_yaw the yaw controller turns the blimp
about its centre, thrust holding the centre ("turn"), and the blimp is brought back ("return") when
the centre drifts out of the threshold; holding a point (hold, and once done: _station) the Q law
holds Q, "turn" keeps a heading where one is held, and "return" brings the blimp back after a push.
A leg of [mission] path = "exact" turns the hull along it ("turn") and then flies the body centre's flat
trajectory ("exact", blimp_core/gnc/exact_leg.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from blimp_core.base.messages import MissionState
from blimp_core.gnc.exact import FlatSample
from blimp_core.gnc.exact_leg import TURN_TOLERANCE, ExactLeg
from blimp_core.gnc.landing import Landing
from blimp_core.gnc.planar import Q_DISTANCE, CubicTrajectory, point_q
from blimp_core.gnc.mission import Mission, MissionError, Volume, Waypoint

RETURN_LOOKAHEAD = 1.0  # s: a hold returns when Q is heading out of 0.6 of the threshold within this (_station)
RETURN_RANGE = 4.0  # thresholds: farther than this from the point the Q law flies back (its legs, chapter 4)


def centre_error(q, psi: float, target, psi_target: float) -> float:
    """How far the body centre is, in the plane, from where it stands when Q is at `target` with the
    heading psi_target: |C - C*|, C = Q - q e(psi), C* = target - q e(psi_target) ((4.5) backwards)."""
    cx, cy = point_q(q[0], q[1], psi, -Q_DISTANCE)
    tx, ty = point_q(target[0], target[1], psi_target, -Q_DISTANCE)
    return math.hypot(cx - tx, cy - ty)


def wrap_angle(a: float) -> float:
    """a in (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


@dataclass
class Reference:
    """What the sequencer asks of the controllers at one step."""

    mode: str  # off | position | yaw | turn | return | exact
    s: float = 0.0
    r: float = 0.0
    z: float = 0.0
    s_dot: float = 0.0
    r_dot: float = 0.0
    z_dot: float = 0.0
    s_ddot: float = 0.0
    r_ddot: float = 0.0
    z_ddot: float = 0.0
    psi: float = 0.0
    flat: FlatSample | None = None  # mode "exact": the body centre's trajectory (s, r...: Q on it, not flown in this mode)


@dataclass
class Arrival:
    waypoint: str
    time: float
    error: float  # m, distance of Q at arrival
    left_at: float | None = None  # s, when the sequencer moved on (after alignment and hold)
    yaw_when_left: float | None = None
    target: tuple[float, float, float] | None = None


OPERATOR_HOLD_THRESHOLD = 0.10  # m: the station keeping of an operator's hold (as a waypoint's default)


@dataclass
class Sequencer:
    """The mission state machine: step(t, s, r, z, psi) -> Reference."""

    mission: Mission
    volume: Volume
    min_leg_time: float = 4.0
    land_speed: float = 0.1  # m/s ([flight] land_speed)
    touchdown: float = 0.0  # m above the volume's floor where the body centre rests ([flight] touchdown)
    state: MissionState = MissionState.IDLE
    index: int = 0
    arrivals: list[Arrival] = field(default_factory=list)
    _legs: tuple | None = None
    _finishing: tuple | None = None  # the legs flown on to their end before _legs start (_leg's follow)
    _hold_since: float | None = None
    _hold_heading: float | None = None  # held at a point (a hold, and once the mission is done)
    _returning: bool = False  # to the point after a push (_station)
    _target: tuple[float, float, float] | None = None
    _yaw_target: float | None = None
    _operator_hold: bool = False  # holding where the operator said (hold_here), not at a mission waypoint
    _paused_at: int | None = None  # the mission waypoint an operator's hold or goto interrupted (carry_on)
    _landing: Landing | None = None
    _exact: tuple | None = None  # (ExactLeg, its legs): [mission] path = "exact"'s, while _legs are those
    _exact_finishing: tuple | None = None  # likewise the one of _finishing
    _psi: float = 0.0  # the heading at the last step (an exact leg starts from the hull's)
    message: str = ""

    @property
    def completed(self) -> bool:
        return self.state == MissionState.DONE

    @property
    def waypoint(self) -> Waypoint | None:
        if self._operator_hold:
            return None
        flying_to_a_waypoint = self.state in (MissionState.GOTO, MissionState.ALIGN_YAW, MissionState.HOLD)
        if flying_to_a_waypoint and self.index < len(self.mission.waypoints):
            return self.mission.waypoints[self.index]
        return None

    def held_for(self, t: float) -> float:
        """s the sequencer has been holding its waypoint at time t (0 when not holding)."""
        return t - self._hold_since if self.state == MissionState.HOLD and self._hold_since is not None else 0.0

    @property
    def target(self) -> tuple[float, float, float] | None:
        """Where the sequencer is taking Q now (a waypoint, an operator's goto, the landing spot)."""
        return self._target if self.state not in (MissionState.IDLE, MissionState.ABORT) else None

    def load(self, mission: Mission) -> None:
        """A new mission on this state machine (blimp mission load): everything afresh but the volume and
        the landing's speed and touchdown (the stage and the guard hold this object)."""
        self.__dict__.update(Sequencer(mission, self.volume, self.min_leg_time, self.land_speed,
                                       self.touchdown).__dict__)

    def start(self, t: float, q: tuple[float, float, float]) -> None:
        if self.mission.takeoff_altitude is not None and q[2] < self.mission.takeoff_altitude:
            self.state = MissionState.TAKEOFF
            self._leg(t, q, self.volume.clamp((q[0], q[1], self.mission.takeoff_altitude)))
        else:
            self._go(t, q, 0)

    def resume(self, t: float, q: tuple[float, float, float], arrivals: list[Arrival], completed: bool) -> None:
        """Carry on after a restart of the sequencer, from the arrivals it had written: the waypoints
        left are done; the one it was at or flying to is flown to again, from where Q is now."""
        left = [a for a in arrivals if a.left_at is not None]
        self.arrivals = left
        if completed:
            self.arrivals = list(arrivals)
            self.state, self.message = MissionState.DONE, "mission completed"
            self._legs, self._target = None, self.mission.waypoints[-1].position
        elif not left:
            self.start(t, q)
        else:
            self._go(t, q, len(left) % len(self.mission.waypoints))

    def _leg(self, t: float, q, target, follow: bool = False, path: str = "q") -> None:
        """A cubic leg to `target`: from Q now, or (`follow`: the mission's next waypoint) on from where the
        leg being flown comes to rest, once it has, so that the reference is continuous with its rate.
        An arrival comes inside the threshold while the reference still moves; a leg from the measured Q
        at rest would drop the reference's rate to zero there, and the blimp's momentum carry it 7 cm past.
        path "exact": the planar part an ExactLeg (its turn, then its trajectory), the cubics (z, and Q's
        once it ends) timed to its trajectory."""
        if self.mission.steps:  # the reference jumps there (the thesis's step tests)
            self._legs, self._finishing, self._target = None, None, tuple(target)
            return
        self._finishing = None
        if follow and self._legs is not None:
            q, start = self._target, max(t, self._legs[0].t_f)
            self._finishing = self._legs if t < start else None
        else:
            start = t
        self._exact_finishing = self._exact if self._finishing is not None else None
        duration = max(self.min_leg_time, math.dist(q, target) / self.mission.speed)
        exact = ExactLeg.plan(start, q, self._psi, target, self.mission.speed) if path == "exact" else None
        if exact is not None:
            start, duration = exact.t0, exact.t_end - exact.t0
        self._legs = tuple(CubicTrajectory(start, start + duration, a, b) for a, b in zip(q, target))
        self._exact = (exact, self._legs) if exact is not None else None
        self._target = tuple(target)

    def _last_leg_flown(self, t: float) -> bool:
        """Before the mission is done, the reference has come to rest at its last point (the legs before
        it are flown on to rest by the next leg's start, _leg)."""
        last = self.index + 1 >= len(self.mission.waypoints) and not self.mission.loop
        return not last or self._legs is None or t >= self._legs[0].t_f

    def _go(self, t: float, q, index: int, follow: bool = False) -> None:
        self.index = index
        self.state = MissionState.GOTO
        self._hold_since = None
        self._yaw_target = self._hold_heading = None
        self._returning = False
        self._operator_hold, self._paused_at = False, None
        waypoint = self.mission.waypoints[index]
        self._leg(t, q, waypoint.position, follow, self.mission.path_to(waypoint))

    def _pause(self) -> None:
        """The operator takes over: remember the mission waypoint being flown to (or held at) for carry_on."""
        flying_to_a_waypoint = self.state in (MissionState.GOTO, MissionState.ALIGN_YAW, MissionState.HOLD)
        if flying_to_a_waypoint and self.index < len(self.mission.waypoints) and not self._operator_hold:
            self._paused_at = self.index

    def hold_here(self, t: float, q) -> None:
        """The operator's hold: Q kept where it is now, with the heading it has, until carry_on, a goto, a
        landing or an abort (not the mission's waypoint: its hold time may have passed, and the next step
        would fly on to the waypoint after it)."""
        if self.state in (MissionState.IDLE, MissionState.ABORT) or \
                (self.state == MissionState.DONE and self._target is None):
            what = {MissionState.IDLE: "not started",
                    MissionState.ABORT: "aborted (motors off)"}.get(self.state, "landed")
            raise MissionError(f"hold: the mission is {what}, nothing to hold (blimp mission start)")
        self._pause()
        self.state, self._operator_hold = MissionState.HOLD, True
        self._legs, self._target, self._hold_since = None, tuple(self.volume.clamp(q)), None
        self._yaw_target = self._hold_heading = None
        self._returning = False
        self.message = "holding (operator) at ({:.2f}, {:.2f}, {:.2f})".format(*self._target)

    def carry_on(self, t: float, q) -> None:
        """The operator's start: after a hold or a goto, on to the mission waypoint they interrupted (its
        arrival, if it had one, kept); otherwise the mission from its start."""
        if self._paused_at is None:
            self.start(t, q)
            return
        self._go(t, q, self._paused_at)

    def goto(self, t: float, q, target) -> None:
        problem = self.volume.problem(target)
        if problem:
            raise MissionError(f"goto {tuple(target)}: {problem}")
        self._pause()
        self.state, self._operator_hold = MissionState.GOTO, False
        self.index = len(self.mission.waypoints)  # an operator target is not a mission waypoint
        self._leg(t, q, target)
        self.message = "goto ({:.2f}, {:.2f}, {:.2f}) (operator)".format(*target)

    def land(self, t: float, q, why: str = "operator", point=None) -> None:
        """Land at Q's (s, r) (or `point`): a descent at land_speed from where the blimp is to the floor,
        then motors off (blimp_core/gnc/landing.py). A landing under way goes on (the first one's point)."""
        if self.state == MissionState.LAND:
            return
        self._pause()
        self.state, self._operator_hold = MissionState.LAND, False
        s, r = point if point is not None else q[:2]
        self._landing = Landing(t, q[2], (s, r), self.volume.lo[2] + self.touchdown, self.land_speed, why)
        self._legs, self._target = None, (s, r, self._landing.floor)
        self.message = f"landing ({why})"

    @property
    def operator_flies(self) -> bool:
        """What is flown is the operator's (a hold or a goto they asked for), not the mission's."""
        return self._operator_hold or (self.state == MissionState.GOTO and self.index >= len(self.mission.waypoints))

    @property
    def landing(self) -> Landing | None:
        """The landing being flown (state "land"), else None."""
        return self._landing if self.state == MissionState.LAND else None

    def abort(self, why: str = "") -> None:
        self.state, self._operator_hold = MissionState.ABORT, False
        self.message = f"aborted: motors off ({why})" if why else "aborted: motors off"

    def _reference(self, t: float, mode: str, psi: float) -> Reference:
        if mode == "position":
            exact = self._exact_reference(t)
            if exact is not None:
                return exact
        if self._legs is None:
            s, r, z = self._target
            return Reference(mode, s, r, z, psi=psi)
        legs = self._finishing if self._finishing is not None and t < self._legs[0].t_i else self._legs
        (s, sd, sdd), (r, rd, rdd), (z, zd, zdd) = (leg.sample(t) for leg in legs)
        return Reference(mode, s, r, z, sd, rd, zd, sdd, rdd, zdd, psi)

    def sees_heading(self, psi: float) -> None:
        """The hull's heading now: where an exact leg planned before the next step starts from (a start
        or a resume at the first state)."""
        self._psi = psi

    def _exact_reference(self, t: float) -> Reference | None:
        """An exact leg's reference at t (its turn, its trajectory), if one is flown then: the current leg's
        from its turn on (started at once when the hull is along it), else the one still finishing."""
        current = self._exact if self._exact is not None and self._exact[1] is self._legs else None
        if current is not None and current[0].t_turn <= t < current[0].t_end:
            leg = current[0]
            if t < leg.t0 and abs(wrap_angle(self._psi - leg.heading)) <= TURN_TOLERANCE:  # turned: go now
                leg = leg.started_at(t)
                self._legs = tuple(CubicTrajectory(t, leg.t_end, c.p_i, c.p_f) for c in self._legs)
                self._exact = (leg, self._legs)
            legs = self._legs
        else:
            before = self._exact_finishing
            if before is None or before[1] is not self._finishing or self._legs is None or \
                    not (t < self._legs[0].t_i and before[0].t_turn <= t < before[0].t_end):
                return None
            leg, legs = before
        kind, (s, r, sd, rd, sdd, rdd), flat = leg.planar(t)
        z, zd, zdd = legs[2].sample(t)
        return Reference(kind, s, r, z, sd, rd, zd, sdd, rdd, zdd, leg.heading, flat=flat)

    def step(self, t: float, q: tuple[float, float, float], psi: float, q_rate: tuple[float, float] = (0.0, 0.0)) -> Reference:
        """Advance the state machine with Q = (s, r, z), the yaw and Q's planar rates (s', r'); return the reference."""
        self.sees_heading(psi)
        if self.state in (MissionState.IDLE, MissionState.ABORT):
            return Reference("off")
        if self.state == MissionState.DONE:  # completed: keep holding the last point and a heading; landed: motors off
            if self._target is None:
                return Reference("off")
            if self.mission.altitude_only:
                return self._reference(t, "position", psi)
            last = self.mission.waypoints[-1]
            if self._hold_heading is None:  # the last point's yaw, or the heading the mission ended with
                self._hold_heading = last.yaw if last.yaw is not None else psi
            return self._station(t, q, q_rate, psi, self._target, last.threshold, keep_heading=True)
        if self.state == MissionState.LAND:
            z_ref, rate = self._landing.step(t, q[2])
            if self._landing.touched:
                self.state, self.message = MissionState.DONE, f"landed ({self._landing.why})"
                self._legs, self._target = None, None
                return Reference("off")
            return Reference("position", *self._landing.point, z_ref, z_dot=rate, psi=psi)
        if self.state == MissionState.TAKEOFF:
            if abs(q[2] - self._target[2]) < 0.1 and t >= self._legs[2].t_f:
                self._go(t, q, 0, follow=True)
            return self._reference(t, "position", psi)
        if self._operator_hold:  # where the operator said, with the heading the blimp had then
            if self.mission.altitude_only:
                return self._reference(t, "position", psi)
            if self._hold_heading is None:
                self._hold_heading = psi
            return self._station(t, q, q_rate, psi, self._target, OPERATOR_HOLD_THRESHOLD, keep_heading=True)
        if self.index >= len(self.mission.waypoints):  # an operator goto: hold there once arrived
            return self._reference(t, "position", psi)
        wp = self.mission.waypoints[self.index]
        distance = math.dist(q, wp.position)
        arrived = distance <= wp.threshold - self.mission.arrival_margin
        if self.state == MissionState.GOTO and arrived:
            again = self.arrivals and self.arrivals[-1].waypoint == wp.name and self.arrivals[-1].left_at is None
            if not again:  # (again: reached before an operator's hold or goto; its first arrival stands)
                self.arrivals.append(Arrival(wp.name, t, distance, target=wp.position))
            self.state = MissionState.ALIGN_YAW if wp.yaw is not None else MissionState.HOLD
            self._hold_since = None
        if self.state == MissionState.ALIGN_YAW:
            # 5.5: turn with the yaw controller inside the threshold, and bring the blimp back when it drifts
            # out (_alternate_turn). The gate is on the body centre against where it stands when Q is at the
            # point with the heading wanted (C* = W - q e(psi*)): a turn about the centre does not move it,
            # the altitude does not enter it; Q's own distance would swing by 2 q sin(dpsi / 2) through the
            # turn (7 cm for 90 degrees). Back is to C* ("return", the centre's PD), not Q to W (the Q law):
            # with Q at W before a 90-degree turn the centre stands 7 cm from C*, outside the gate for good
            centre = centre_error(q, psi, wp.position, wp.yaw)
            if abs(wrap_angle(psi - wp.yaw)) <= self.mission.yaw_tolerance and centre <= wp.threshold:
                self.state = MissionState.HOLD
                self._yaw_target = None
            else:
                self._alternate_turn(centre, wp.threshold, wp.yaw)
                return self._reference(t, "turn" if self._yaw_target is not None else "return", wp.yaw)
        if self.state == MissionState.HOLD:
            if self._hold_since is None:
                self._hold_since = t
            if t - self._hold_since >= wp.hold and self._last_leg_flown(t):
                return self._next(t, q, psi)
            if self.mission.altitude_only:  # nothing planar to hold
                return self._reference(t, "position", psi)
            if wp.yaw is not None:
                self._hold_heading = wp.yaw  # else _station follows the Q law's
            return self._station(t, q, q_rate, psi, wp.position, wp.threshold, keep_heading=wp.yaw is not None)
        return self._reference(t, "position", psi)

    def _station(self, t: float, q, q_rate, psi: float, target, threshold: float, keep_heading: bool) -> Reference:
        """Keep Q at `target` (a hold, and once done), and the heading _hold_heading if keep_heading.

        The Q law (position) holds a point best (0.9 cm rms quiet) but leaves the heading free, and a
        push makes it spin the hull round Q (7 rad, answering Q's sideways drift with the weak sideways
        authority of q b_psi). So, beyond 0.6 of the threshold from C* (where the body centre stands with
        Q at the point and the hold heading), or heading there within RETURN_LOOKAHEAD (Q's rate: the Q
        law spins within the first second of a push), the blimp returns (mode "return": it turns toward
        the push back, never more than 1.4 rad from the hold heading) until it and Q are within 0.3 of
        it; farther than RETURN_RANGE thresholds the Q law flies back. A heading kept is taken by the yaw
        controller with thrust holding the centre (mode "turn", as 5.5 alternates near the point) once
        the centre is within 0.1 of the threshold (0.5 while the heading is off by more than the
        tolerance), until a return. A heading not kept follows the Q law's until a push."""
        if not keep_heading and not self._returning:
            self._hold_heading = psi  # C* is then where the centre is with Q at the point: |C - C*| = |Q - W|
        heading = self._hold_heading
        centre = centre_error(q, psi, target, heading)
        ahead = centre_error((q[0] + q_rate[0] * RETURN_LOOKAHEAD, q[1] + q_rate[1] * RETURN_LOOKAHEAD), psi, target, heading)
        if self._returning and (max(centre, ahead, math.dist(q[:2], target[:2])) < 0.3 * threshold
                                or centre > RETURN_RANGE * threshold):
            self._returning = False
        elif not self._returning and 0.6 * threshold < max(centre, ahead) and centre <= RETURN_RANGE * threshold:
            self._returning, self._yaw_target = True, None
        if self._returning:
            return self._reference(t, "return", heading)
        if keep_heading:
            aligned = abs(wrap_angle(psi - heading)) <= self.mission.yaw_tolerance
            if self._yaw_target is None and centre < (0.1 if aligned else 0.5) * threshold:
                self._yaw_target = heading  # held until a return
            if self._yaw_target is not None:
                return self._reference(t, "turn", heading)
        return self._reference(t, "position", psi)

    def _alternate_turn(self, distance: float, threshold: float, yaw: float) -> None:
        """The alignment's turn (mode "turn") on within half the threshold, off beyond it; `distance` is
        the body centre's from C* (centre_error). The yaw controller turns in ~5 s (poles -0.37, -0.73)
        while the surge loop holds the centre along its heading, so the centre wanders a few cm meanwhile:
        the thesis's 0.3 in / 0.6 out cut the turn off at every wander (W6 took 24.8 s to align so, 3.8 s
        with half in and the whole threshold out)."""
        if self._yaw_target is None and distance < 0.5 * threshold:
            self._yaw_target = yaw
        elif self._yaw_target is not None and distance > threshold:
            self._yaw_target = None

    def _next(self, t: float, q, psi: float) -> Reference:
        if self.arrivals:
            self.arrivals[-1].left_at, self.arrivals[-1].yaw_when_left = t, psi
        nxt = self.index + 1
        if nxt >= len(self.mission.waypoints):
            if not self.mission.loop:  # the reference at rest at the last point (_last_leg_flown)
                self.state, self.message = MissionState.DONE, "mission completed"
                self._target = self.mission.waypoints[-1].position
                return self._reference(t, "position", psi)
            nxt = 0
        self._go(t, q, nxt, follow=True)
        return self._reference(t, "position", psi)
