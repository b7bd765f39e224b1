"""The composed 3D controller of 5.5: the V2 altitude chain (tau_nom = 0), the planar chain on Q, a
yaw-hold controller for the alternation of 5.5, and the motor mixing (2.4.3, 5.2.4):
M2 = M4 = u_z, M3 = u_left = (u + v)/2, M1 = u_right = (u - v)/2.

It works in the world frame of the bus (z up, yaw counter-clockwise), where a positive spin
v = u_left - u_right turns the yaw negative: the planar and yaw chains are given b_psi < 0
(`world_planar_model`); everything else is the thesis's, unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from blimp_core.gnc.altitude import AltitudeController, AltitudeGains, DisturbanceFilter, disturbance_altitude
from blimp_core.gnc.differentiators import homd
from blimp_core.gnc.exact import CentreDisturbance, ExactController, ExactGains, YawRateObserver, flat_inputs, \
    held_heading_reference
from blimp_core.gnc.planar import Q_DISTANCE, PlanarController, PlanarGains, PlanarReference, applied_inputs, motor_split, \
    point_q, surge_command
from blimp_core.gnc.sequencer import Reference, wrap_angle
from blimp_core.models.params import AltitudeModel, PlanarModel

# V2 altitude gains. The thesis prints gains for the prototype only (3.36); for V2 they come from
# `blimp gains --vehicle v2 --controller-decay 0.2`: K_z = [1.785, 8.617] per cm, closed-loop poles
# -0.20 +- 0.19j in all four modes (the prototype's gains would be 5 times slower on V2's b_z).
V2_ALTITUDE_GAINS = AltitudeGains(K=(178.5, 861.7))


def with_altitude_gains(gains: AltitudeGains, given: dict) -> AltitudeGains:
    """`gains` with altitude_K (per m, per m/s) and altitude_L of `given` where it sets them (2 numbers each)."""
    for key, field_name in (("altitude_K", "K"), ("altitude_L", "L")):
        value = given.get(key)
        if value:
            if len(value) != 2:
                raise ValueError(f"{key}: expected 2 numbers, got {list(value)}")
            gains = replace(gains, **{field_name: tuple(value)})
    return gains


def gains_from_config(section: dict, model_name: str, sensing: str = "mocap",
                      file_gains: dict | None = None) -> tuple[AltitudeGains, PlanarGains]:
    """The controllers' gains (synthesised offline): a deployment's [controllers] altitude_K, altitude_L,
    else its parameter file's [gains] (`file_gains`: blimp gains --params, for the identified model), else
    the vehicle's by name; the d_z differentiator's speed from the altitude's noise (altitude_disturbance_scale
    0) for `sensing`."""
    by_name = V2_ALTITUDE_GAINS if model_name == "v2" else AltitudeGains()
    try:
        altitude = with_altitude_gains(with_altitude_gains(by_name, file_gains or {}), section)
    except ValueError as err:
        raise ValueError(f"[controllers] {err}") from None
    scale = section["altitude_disturbance_scale"] or disturbance_scale_for(
        section["altitude_noise"] or SENSING_NOISE[sensing], section["rate"])
    altitude = replace(disturbance_scaled(altitude, scale), window=section["altitude_window"],
                       feedforward=section["altitude_feedforward"])
    planar = replace(FLIGHT_PLANAR_GAINS, K_p=section["planar_Kp"], K_d=section["planar_Kd"])
    return altitude, planar


def time_scaled(gains: tuple[float, ...], factor: float) -> tuple[float, ...]:
    """Differentiator gains k_i factor^i: the same differentiator, `factor` times slower."""
    return tuple(k * factor ** (i + 1) for i, k in enumerate(gains))


def disturbance_scaled(gains: AltitudeGains, factor: float) -> AltitudeGains:
    """The altitude chain with its d_z differentiator on e_1 (3.27) time-scaled by `factor` ([controllers]
    altitude_disturbance_scale; below 1 for quantised altitude, docs/lab.md: the prototype)."""
    return replace(gains, disturbance_gains=time_scaled(gains.disturbance_gains, factor))


# The altitude's noise (m rms) when [controllers] altitude_noise is not given: the mocap's 1 mm; the EZ1's
# whole inches (quantisation: 2.54 cm / sqrt 12)
SENSING_NOISE = {"mocap": 0.001, "ultrasonic": 0.0254 / math.sqrt(12.0)}
NOISE_REFERENCE = (0.001, 100.0, 0.4)  # V2 on mocap, 1 mm at 100 Hz: f = 0.4 (of 1, 0.5, 0.3, 0.1: best at 0.3-0.5)


def disturbance_scale_for(noise: float, rate: float) -> float:
    """f for an altitude measured with `noise` m rms at `rate` Hz (docs/thesis.md: noise-aware altitude). d_z-hat
    (3.27) is built on the second derivative of e_1; on white noise of variance sigma^2 sampled at R
    (density sigma^2 / R) a differentiator of bandwidth f gives it a variance growing as f^5 sigma^2 / R,
    so f ~ (R / sigma^2)^(1/5) keeps d_z-hat's noise where it is at the reference; never above the
    thesis's 1 (noise-free: the thesis's gains)."""
    if noise <= 0.0:
        return 1.0
    sigma_ref, rate_ref, f_ref = NOISE_REFERENCE
    return min(1.0, f_ref * ((rate / rate_ref) * (sigma_ref / noise) ** 2) ** 0.2)


# Planar gains for flights on mocap data. The thesis's differentiator gains (50, 400, 200[, 10] on
# cm) were tuned on noise-free simulations; fed 1 mm of white position noise at 100 Hz they turn it
# into spin commands of +-600 (std), and a turn then saturates and spins the blimp away. Half the
# bandwidth (factor 0.5) brings that to +-225 and holds the point as well (2 cm on the 6-DOF plant).
FLIGHT_PLANAR_GAINS = PlanarGains(disturbance_gains=time_scaled((50.0, 400.0, 200.0, 10.0), 0.5),
                                  rate_gains=time_scaled((50.0, 400.0, 200.0), 0.5))


def world_planar_model(model: PlanarModel) -> PlanarModel:
    """The planar model as seen in the world frame (z up): the spin acts with -b_psi."""
    return replace(model, b_psi=-abs(model.b_psi))


def mix_motors(u_z: int, u_left: int, u_right: int) -> tuple[int, int, int, int]:
    """(M1, M2, M3, M4) = (u_right, u_z, u_left, u_z) (2.4.3, 5.2.4)."""
    return (u_right, u_z, u_left, u_z)


class YawUnwrapper:
    """Continuous yaw from angles in (-pi, pi] (mocap), for the differentiators."""

    def __init__(self):
        self.last: float | None = None
        self.turns = 0.0

    def __call__(self, yaw: float) -> float:
        if self.last is not None:
            jump = yaw - self.last
            if jump > math.pi:
                self.turns -= 2 * math.pi
            elif jump < -math.pi:
                self.turns += 2 * math.pi
        self.last = yaw
        return yaw + self.turns


def yaw_from_quaternion(qx: float, qy: float, qz: float, qw: float) -> float:
    """Yaw of the z-y'-x'' rotation given by a quaternion (x, y, z, w)."""
    return math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))


@dataclass(frozen=True)
class YawGains:
    K_p: float = 0.3
    K_d: float = 1.1  # poles -0.37, -0.73 for psi'' = v' (after the model's a_psi is cancelled)
    L: tuple[float, float] = (4.0, 4.0)  # filter poles near -2, as the planar filter's
    disturbance_gains: tuple[float, ...] = (50.0, 400.0, 200.0, 10.0)
    alpha: float = 5 / 6
    unit_scale: float = 100.0
    max_substep: float = 0.002


class YawController:
    """Yaw hold with disturbance compensation on psi'' = b_psi v + a_psi psi' + d_psi (4.1):
    a filter like (3.25) on the yaw, d_psi-hat as (3.27) (the disturbance enters without b, so b = 1
    there), and v = (psi_ref'' - K_p e - K_d e' - a_psi psi' - d_psi-hat) / b_psi."""

    def __init__(self, model: PlanarModel, gains: YawGains = YawGains()):
        self.model = model
        self.gains = gains
        # the filter of (3.25) for one mode: a = a_psi, and b_psi v as its input
        yaw_model = AltitudeModel(a=(model.a_psi,) * 4, b=(model.b_psi,) * 4, tau_nom=0.0, u_max=2 * model.u_max)
        self.filter = DisturbanceFilter(yaw_model, gains.L, gains.max_substep)
        self.diff = homd(gains.disturbance_gains, gains.alpha, unit_scale=gains.unit_scale,
                         max_substep=gains.max_substep)
        self.last_v = 0.0
        self.d_hat = 0.0

    def step(self, dt: float, psi: float, psi_dot: float, psi_ref: float,
             K: tuple[float, float] | None = None) -> float:
        """v for the heading psi_ref, with the gains (K_p, K_d) of `K` instead of the controller's own."""
        g, m = self.gains, self.model
        e1 = self.filter.step(dt, psi, self.last_v, 1)
        e, e_dot, e_ddot, _ = self.diff.step(dt, e1)
        self.d_hat = disturbance_altitude(e, e_dot, e_ddot, g.L[0], g.L[1], m.a_psi, 1.0)
        K_p, K_d = K or (g.K_p, g.K_d)
        error = wrap_angle(psi - psi_ref)
        v = (-K_p * error - K_d * psi_dot - m.a_psi * psi_dot - self.d_hat) / m.b_psi
        return v

    def applied(self, v: float) -> None:
        self.last_v = v


SPIN_LAG = 0.05  # s (PlanarChannel._smoothed)


@dataclass(frozen=True)
class ReturnGains:
    """The return to a point after a push (mode "return"). Measured on the push sweep (0.1 N for
    0.5 s from eight directions, docs/thesis.md): worst peak 22.2 cm, back within 10 cm by 9.3 s, the
    heading within 1.14 rad of where it was (the Q law alone: 15.7 cm, 8.5 s, 7.1 rad)."""

    K_p: float = 0.6  # the body centre's PD, per s^2 and per s: poles -0.7 +- 0.3j once the drag is cancelled
    K_d: float = 1.4
    max_offset: float = 1.4  # rad: the heading kept this close to the hold's (below pi / 2)
    reverse_beyond: float = 2.2  # rad: travel direction reversed when the demand is this far from it
    full_turn_demand: float = 0.02  # m/s^2: below it the turn toward the demand is scaled down
    yaw_K: tuple[float, float] = (3.0, 3.5)  # the turn toward the demand: poles -1.5, -2 (the hold's
    # 0.3, 1.1 take 5 s to turn, and the blimp drifts 40 cm meanwhile)


def centre_demand(model: PlanarModel, centre, centre_dot, target, K_p: float, K_d: float) -> tuple[float, float]:
    """The body centre's acceleration wanted to bring it to `target` (world frame): the PD
    -K_p e - K_d e' with the drag a_x of (4.1) cancelled (the models have a_y = a_x).
    No d-hat: its 3rd-order differentiator turns a push into a demand that flips the heading."""
    return tuple(-K_p * (c - t) - K_d * cd - model.a_x * cd for c, cd, t in zip(centre, centre_dot, target))


def return_heading(hold: float, demand, direction: int, gains: ReturnGains) -> tuple[float, int]:
    """The heading to push the demand along, travelling forward (direction 1) or in reverse (-1),
    kept within max_offset of the hold heading: a blimp can only push along its hull, so it turns
    toward the demand (or away, to push backwards), never further than the hold heading allows; the
    direction is reversed only when the demand is reverse_beyond from it (reversing costs a turn)."""
    bearing = math.atan2(demand[1], demand[0]) + (0.0 if direction == 1 else math.pi)
    offset = wrap_angle(bearing - hold)
    if abs(offset) > gains.reverse_beyond:
        direction, offset = -direction, wrap_angle(offset + math.pi)
    offset *= min(1.0, math.hypot(*demand) / gains.full_turn_demand)  # a small demand points anywhere
    return hold + max(-gains.max_offset, min(gains.max_offset, offset)), direction


def first_direction(hold: float, centre, target) -> int:
    """Forward (1) when the target is ahead of the hold heading, else reverse (-1)."""
    bearing = math.atan2(target[1] - centre[1], target[0] - centre[0])
    return 1 if abs(wrap_angle(bearing - hold)) <= math.pi / 2 else -1


@dataclass
class FlightOutput:
    motors: tuple[int, int, int, int]
    u_z: int
    u: float
    v: float
    s: float
    r: float
    d_z_hat: float
    d_s_hat: float
    d_r_hat: float
    d_psi_hat: float


class FreshChain:
    """A control chain flown only on states at most `max_age` s after their measurement: made at the
    first such state, dropped at an older one or after a gap of more than `max_age` between states
    (the estimator was restarted, the link was down), so it starts afresh (no stale observer or
    filter state) when measurements return. get() gives None when the state must not be flown on.
    Suspended (the failsafe has the motors at zero, or nothing reaches them), it gives None too and
    keeps no chain: one running meanwhile would integrate commands the blimp never got."""

    def __init__(self, make, max_age: float):
        self.make = make
        self.max_age = max_age
        self.chain = None
        self.last_stamp: float | None = None
        self.suspended = False

    def suspend(self, suspended: bool) -> None:
        self.suspended = suspended
        if suspended:
            self.chain = None

    def follows(self, failsafe_mode: str) -> None:
        """Suspended while the failsafe's motors are zero (zero, latched); a hold keeps the chain."""
        self.suspend(failsafe_mode in ("zero", "latched"))

    def get(self, age: float, stamp: float | None = None):
        gap = stamp is not None and self.last_stamp is not None and stamp - self.last_stamp > self.max_age
        if stamp is not None:
            self.last_stamp = stamp
        if age > self.max_age or self.suspended:
            self.chain = None
            return None
        if gap or self.chain is None:  # after a gap the state is good, the chain's memory is not
            self.chain = self.make()
        return self.chain


class AltitudeChannel:
    """The altitude controller process's core: the chain of chapter 3, motors off in mode "off"."""

    def __init__(self, model: AltitudeModel, period: float, gains: AltitudeGains = V2_ALTITUDE_GAINS):
        self.controller = AltitudeController(model, period, gains)

    def step(self, dt: float, z: float, ref: Reference):
        out = self.controller.step(dt, z, ref.z, ref.z_dot, ref.z_ddot)
        u_z = 0 if ref.mode == "off" else out.u_z
        self.controller.record_applied(u_z)
        return u_z, out


class PlanarChannel:
    """The planar controller process's core, by the reference mode: Q control (chapter 4, "position"), the
    yaw hold of 5.5 ("yaw"), the turn at a point ("turn"), the return after a push ("return"), the body
    centre along a flat trajectory (4.2.1.1, "exact"); returns the two horizontal motors (u_left,
    u_right), mixed in thrust, zero in mode "off"."""

    def __init__(self, model: PlanarModel, gains: PlanarGains = FLIGHT_PLANAR_GAINS, yaw_gains: YawGains = YawGains(),
                 return_gains: ReturnGains = ReturnGains(), spin_lag: float = SPIN_LAG,
                 exact_gains: ExactGains = ExactGains()):
        self.model = world_planar_model(model)
        self.planar = PlanarController(self.model, gains)
        self.yaw = YawController(self.model, yaw_gains)
        self.exact = ExactController(self.model, exact_gains)
        self.exact_flying = False  # the exact law has the motors (mode "exact" above its u_on)
        self.centre_disturbance: CentreDisturbance | None = None  # while in mode "exact"
        self.yaw_rate: YawRateObserver | None = None  # likewise
        self.held_heading = 0.0  # mode "exact" below u_on: the heading Q's reference is put ahead along
        self.return_gains = return_gains
        self.unwrap = YawUnwrapper()
        self.direction = 0  # of travel in mode "return": 1 forward, -1 reverse, 0 not returning
        self.spin_lag = spin_lag
        self.spin = 0.0  # the spin sent last, through the lag
        self.applied = (0.0, 0.0)  # the (u, v) the motors of the last step amount to (applied_inputs)
        self.felt = (0.0, 0.0)  # what they push with, through the model's motor_lag (the filters' input)

    def _smoothed(self, dt: float, u_left: int, u_right: int) -> tuple[int, int]:
        """The motors with their spin passed through a first-order lag of spin_lag s (the surge untouched):
        the Q law divides Q's sideways demand by q b_psi, so 1 mm of mocap noise made v jump by 145 rms from
        one step to the next; the filters are given what was sent, so their model stays right."""
        u, v = applied_inputs(self.model, u_left, u_right)
        self.spin += (v - self.spin) * dt / (self.spin_lag + dt)
        return motor_split(self.model, u, self.spin)

    def _through_motor_lag(self, dt: float, applied: tuple[float, float]) -> tuple[float, float]:
        """(u, v) through the motors' first-order lag (exact for commands held over dt); as sent without one."""
        lag = self.model.motor_lag
        if lag <= 0:
            return applied
        k = -math.expm1(-dt / lag)
        return tuple(f + (a - f) * k for f, a in zip(self.felt, applied))

    def step(self, dt: float, x: float, y: float, yaw: float, ref: Reference):
        psi = self.unwrap(yaw)
        if ref.mode == "exact":
            if self.centre_disturbance is None:  # the mode's first step
                self.held_heading = psi
            pref = held_heading_reference(ref.flat, self.held_heading, self.planar.gains.q)
        else:
            self.exact_flying, self.centre_disturbance, self.yaw_rate = False, None, None
            pref = PlanarReference(ref.s, ref.r, ref.s_dot, ref.r_dot, ref.s_ddot, ref.r_ddot)
        out = self.planar.step(dt, x, y, psi, pref)
        if ref.mode != "return":
            self.direction = 0
            v_yaw = self.yaw.step(dt, psi, out.psi_dot_hat, ref.psi)
        if ref.mode == "off":
            u_left = u_right = 0
            self.spin = 0.0
        elif ref.mode == "yaw":  # hold the heading on the spot (5.5): no thrust, the spin from the yaw controller
            u_left, u_right = motor_split(self.model, 0.0, v_yaw)
        elif ref.mode == "turn":  # align at a point: the spin from the yaw controller, and thrust that keeps the
            # centre, along its heading, where it stands with Q at the point and the heading wanted (a turn
            # with no thrust drifts out of the gate within a second)
            target = point_q(ref.s, ref.r, ref.psi, -Q_DISTANCE)
            g = self.planar.gains
            u = surge_command(self.model, psi, (x, y), self.planar.centre_rates, target, (out.d_s_hat, out.d_r_hat),
                              g.K_p, g.K_d)
            u_left, u_right = motor_split(self.model, u, v_yaw)
        elif ref.mode == "return":  # back to a point after a push (ref.psi the hold heading): turn toward the
            # centre's demand (or away, in reverse) and push along the hull
            g = self.return_gains
            target = point_q(ref.s, ref.r, ref.psi, -Q_DISTANCE)
            if self.direction == 0:
                self.direction = first_direction(ref.psi, (x, y), target)
            demand = centre_demand(self.model, (x, y), self.planar.centre_rates, target, g.K_p, g.K_d)
            heading, self.direction = return_heading(ref.psi, demand, self.direction, g)
            v_yaw = self.yaw.step(dt, psi, out.psi_dot_hat, heading, g.yaw_K)
            along = demand[0] * math.cos(psi) + demand[1] * math.sin(psi)
            u_left, u_right = motor_split(self.model, along / self.model.b(along), v_yaw)
        elif ref.mode == "exact":
            u_left, u_right = self._exact(dt, x, y, psi, out, ref)
        else:
            u_left, u_right = out.u_left, out.u_right
        if ref.mode != "off" and self.spin_lag > 0:
            u_left, u_right = self._smoothed(dt, u_left, u_right)
        self.applied = applied_inputs(self.model, u_left, u_right)
        u, v = self.felt = self._through_motor_lag(dt, self.applied)
        self.planar.record_applied(psi, u, v, out.psi_dot_hat)  # the filters see what was sent, as the motors push it
        self.yaw.applied(v)
        if self.exact_flying:
            self.exact.applied(self.applied[0])
        if self.centre_disturbance is not None:
            self.centre_disturbance.applied(psi, u)
            self.yaw_rate.applied(v)
        return u_left, u_right, out

    def _exact(self, dt: float, x: float, y: float, psi: float, out, ref: Reference) -> tuple[int, int]:
        """(4.4) on the body centre while the trajectory's surge is above u_on; below it, where Theta nears
        its singularity (from and to rest), the point-Q law on the trajectory with Q held ahead along the
        heading the hull had when the exact law last flew (held_heading_reference: no step in Q's error
        at the hand-over, and its disturbance compensation holds the centre at rest). The exact law takes
        over with the surge being flown."""
        if self.centre_disturbance is None:  # from the mode's first step: warm by the hand-over
            self.centre_disturbance = CentreDisturbance(self.model, self.planar.gains)
            self.yaw_rate = YawRateObserver(self.model)
            self.yaw_rate.seed(psi, out.psi_dot_hat)
        d_x, d_y = self.centre_disturbance.step(dt, x, y, psi)
        x_dot, y_dot = self.planar.centre_rates
        psi_dot = self.yaw_rate.step(dt, psi, self.yaw.d_hat)
        implied = flat_inputs(self.model, ref.flat, ref.psi)
        if implied.thrust < self.exact.gains.u_on * self.model.b_pos:  # braking harder than the drag too
            self.exact_flying = False
            return out.u_left, out.u_right
        if not self.exact_flying:
            self.exact.seed(self.applied[0], implied.thrust_dot / self.model.b_pos)
            self.exact_flying = True
        u, v = self.exact.step(dt, x, y, psi, x_dot, y_dot, psi_dot, (d_x, d_y, self.yaw.d_hat), ref.flat)
        self.held_heading = psi  # where the Q law takes over, Q ahead of the hull as it is then
        return motor_split(self.model, u, v)


class FlightController:
    """Altitude + planar channels and the mixing, in one process (scenarios, benchmarks); the
    multi-process stack runs the same two channels in two processes and mixes in the radio bridge."""

    def __init__(self, altitude_model: AltitudeModel, planar_model: PlanarModel, period: float,
                 altitude_gains: AltitudeGains = V2_ALTITUDE_GAINS, planar_gains: PlanarGains = FLIGHT_PLANAR_GAINS,
                 yaw_gains: YawGains = YawGains()):
        self.altitude = AltitudeChannel(altitude_model, period, altitude_gains)
        self.planar = PlanarChannel(planar_model, planar_gains, yaw_gains)

    def step(self, dt: float, x: float, y: float, z: float, yaw: float, ref: Reference) -> FlightOutput:
        u_z, alt = self.altitude.step(dt, z, ref)
        u_left, u_right, planar = self.planar.step(dt, x, y, yaw, ref)
        return FlightOutput(mix_motors(u_z, u_left, u_right), u_z, *self.planar.applied,
                            planar.s, planar.r, alt.d_z_hat, planar.d_s_hat, planar.d_r_hat, self.planar.yaw.d_hat)
