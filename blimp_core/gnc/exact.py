"""The dynamic-extension controller of 4.2.1.1: the body centre (x, y) itself tracked, not the point Q.

(4.1) with kappa_1 = kappa_2 = a_x = a_y and kappa_3 = 0 (the case the thesis treats, and the models'
a_x = a_y) is differentiated twice more, (4.2), and written as (4.3): [x'''', y''''] = Theta [u'', v] +
Delta + D. The controller (4.4) makes the error dynamics e'''' = -K_0 e - K_1 e' - K_2 e'' - K_3 e''',
with u'' as its input: u is a state of the controller, integrated twice from u''.

Which derivatives come from where: x', y' from the chain's HOMD differentiators (as the Q law's), psi'
from an observer of the yaw model (YawRateObserver);
x'', y'', x''', y''' from the model (4.1) and its derivative with the controller's own u, u' and the
disturbance estimates, never by differentiating the mocap three times (1 mm of noise at 100 Hz
would be metres per s^3). The disturbances are d_x-hat, d_y-hat of the body centre (CentreDisturbance:
(4.13) and (4.16) with q = 0) and the yaw controller's d_psi-hat; they are "small, bounded and smooth"
(4.1), so D keeps their d_psi term and drops d_x'', d_y'' (and d' in x''').

The singularity: det Theta = b^2 b_psi u, zero at u = 0 (a removable one: the flat trajectory keeps u
away from it while moving, flat_inputs); the controller is not used below `ExactGains.u_on`, where the
point-Q law flies (the chain's hand-over, blimp_core/gnc/flight.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from blimp_core.gnc.differentiators import homd
from blimp_core.gnc.planar import PlanarFilter, PlanarGains, PlanarReference, disturbance_planar
from blimp_core.models.nominal import kappa_1, kappa_2, kappa_3
from blimp_core.models.params import PlanarModel


@dataclass(frozen=True)
class FlatSample:
    """The flat outputs at one instant: the body centre and its first four derivatives (world frame, m)."""

    x: tuple[float, float, float, float, float]  # x, x', x'', x''', x''''
    y: tuple[float, float, float, float, float]

    @staticmethod
    def at_rest(x: float, y: float) -> FlatSample:
        return FlatSample((x, 0.0, 0.0, 0.0, 0.0), (y, 0.0, 0.0, 0.0, 0.0))


@dataclass(frozen=True)
class FlatInputs:
    """What the flat outputs imply in the model (4.1) without disturbance: the heading, its rates, the
    surge b u and its rate, and the spin v (flat_inputs)."""

    psi: float
    psi_dot: float
    psi_ddot: float
    thrust: float  # b(u) u, m/s^2 (< 0 when braking harder than the drag)
    thrust_dot: float
    v: float


def error_gains(poles: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """(K_0, K_1, K_2, K_3) of (4.4) placing e'''' + K_3 e''' + K_2 e'' + K_1 e' + K_0 e = 0 at `poles`
    (real parts < 0): the coefficients of prod (s - p_i)."""
    coefficients = [1.0]
    for p in poles:
        coefficients = [c - p * prev for c, prev in zip(coefficients + [0.0], [0.0] + coefficients)]
    k3, k2, k1, k0 = (c.real if isinstance(c, complex) else c for c in coefficients[1:])
    return k0, k1, k2, k3


def theta_exact(b: float, b_psi: float, psi: float, u: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """Theta = [[c b, -s b b_psi u], [s b, c b b_psi u]] of (4.3); det = b^2 b_psi u."""
    c, s = math.cos(psi), math.sin(psi)
    return ((c * b, -s * b * b_psi * u), (s * b, c * b * b_psi * u))


def delta_exact(b: float, a_x: float, a_y: float, a_psi: float, psi: float, psi_dot: float, u: float,
                u_dot: float, x_3: float, y_3: float) -> tuple[float, float]:
    """Delta of (4.3): the known terms of (4.2), x''' and y''' among them."""
    c, s = math.cos(psi), math.sin(psi)
    turn = psi_dot * (2 * u_dot + a_psi * u)
    return (-c * psi_dot**2 * b * u - s * b * turn + a_x * x_3,
            -s * psi_dot**2 * b * u + c * b * turn + a_y * y_3)


def disturbance_exact(b: float, psi: float, u: float, d_psi: float, d_x_ddot: float = 0.0,
                      d_y_ddot: float = 0.0) -> tuple[float, float]:
    """D = [d_x'' - s b u d_psi, d_y'' + c b u d_psi] of (4.3)."""
    return d_x_ddot - math.sin(psi) * b * u * d_psi, d_y_ddot + math.cos(psi) * b * u * d_psi


def exact_control(theta, delta: tuple[float, float], D: tuple[float, float], ref_4: tuple[float, float],
                  errors: tuple[tuple[float, float], ...], K: tuple[float, float, float, float]) -> tuple[float, float]:
    """[u'', v] = Theta^-1 (-Delta - D + ref'''' - K_0 e - K_1 e' - K_2 e'' - K_3 e''') (4.4);
    errors = (e, e', e'', e''') of the two axes."""
    w = [-delta[i] - D[i] + ref_4[i] - sum(k * err[i] for k, err in zip(K, errors)) for i in range(2)]
    (t11, t12), (t21, t22) = theta
    det = t11 * t22 - t12 * t21
    return (t22 * w[0] - t12 * w[1]) / det, (-t21 * w[0] + t11 * w[1]) / det


def centre_derivatives(b: float, a_x: float, a_y: float, psi: float, psi_dot: float, x_dot: float, y_dot: float,
                       u: float, u_dot: float, d_x: float, d_y: float) -> tuple[float, float, float, float]:
    """(x'', y'', x''', y''') from (4.1) (kappa case) and its first derivative, with d' taken as 0."""
    c, s = math.cos(psi), math.sin(psi)
    x_2 = c * b * u + a_x * x_dot + d_x
    y_2 = s * b * u + a_y * y_dot + d_y
    x_3 = -s * psi_dot * b * u + c * b * u_dot + a_x * x_2
    y_3 = c * psi_dot * b * u + s * b * u_dot + a_y * y_2
    return x_2, y_2, x_3, y_3


def flat_inputs(model: PlanarModel, ref: FlatSample, heading_at_rest: float) -> FlatInputs:
    """The heading and inputs a trajectory of the body centre implies in (4.1) (kappa case, no d):
    b u [c, s] = [x'' - a_x x', y'' - a_y y'] = [X, Y], so psi = atan2(Y, X) and b u = |(X, Y)|, or the
    opposite heading with b u = -|(X, Y)|: the branch whose heading points along the motion (braking
    harder than the drag reverses the thrust, not the hull); psi' and psi'' by differentiating (the same
    on both branches), v = (psi'' - a_psi psi') / b_psi (4.1). At rest (X = Y = 0) the trajectory does not
    define a heading: `heading_at_rest` is given, with zero rates; it also picks the branch when still."""
    X = ref.x[2] - model.a_x * ref.x[1]
    Y = ref.y[2] - model.a_y * ref.y[1]
    X1 = ref.x[3] - model.a_x * ref.x[2]
    Y1 = ref.y[3] - model.a_y * ref.y[2]
    X2 = ref.x[4] - model.a_x * ref.x[3]
    Y2 = ref.y[4] - model.a_y * ref.y[3]
    n2 = X * X + Y * Y
    if n2 < 1e-14:
        return FlatInputs(heading_at_rest, 0.0, 0.0, 0.0, 0.0, 0.0)
    n = math.sqrt(n2)
    cross, dot = X * Y1 - Y * X1, X * X1 + Y * Y1
    psi_dot = cross / n2
    psi_ddot = (X * Y2 - Y * X2) / n2 - 2 * cross * dot / (n2 * n2)
    moving = math.hypot(ref.x[1], ref.y[1]) > 1e-6
    along = (ref.x[1], ref.y[1]) if moving else (math.cos(heading_at_rest), math.sin(heading_at_rest))
    sign = 1.0 if X * along[0] + Y * along[1] >= 0 else -1.0
    return FlatInputs(math.atan2(sign * Y, sign * X), psi_dot, psi_ddot, sign * n, sign * dot / n,
                      (psi_ddot - model.a_psi * psi_dot) / model.b_psi)


@dataclass(frozen=True)
class ExactGains:
    """The error poles, the hand-over and the clips (SI, command units). Poles at -1.2 (four) were the
    best of -0.8 ... -2.0 on the lemniscate of docs/exact.md: slower ones lag the path's tight ends
    (0.25 m of radius), faster ones turn mocap noise into spin, v = Theta^-1 (...) dividing the sideways
    demand by b b_psi u (4e-5 at the 0.15 m/s cruise)."""

    poles: tuple[float, float, float, float] = (-1.2, -1.2, -1.2, -1.2)
    u_on: float = 20.0  # command units of surge: the exact law flies above it (Theta off its singularity)
    u_ddot_max: float = 5000.0  # units/s^2: u'' clipped (a hand-over's first steps)
    v_max: float = 1500.0  # units: the spin asked, clipped (2 u_max is both motors opposed)


class CentreDisturbance:
    """d_x-hat, d_y-hat of the body centre in the thesis's manner: the filter (4.13) and the estimates
    (4.16) with q = 0 (Q at the centre: Delta = 0 and U = b u [c, s]), its measurement interpolated
    across each step (PlanarFilter), the HOMD of the Q chain on e_1, e_3."""

    def __init__(self, model: PlanarModel, gains: PlanarGains, smoothing: float = 0.5):
        self.model = model
        self.gains = gains
        self.smoothing = smoothing  # s: a first-order lag on the estimates: they enter (4.4) through e'' (via
        # x'', y''), whose gain K_2 over b b_psi u turned the HOMD's step-to-step scatter into spin
        self.smoothed: tuple[float, float] | None = None
        self.filter = PlanarFilter(model, gains.L, gains.max_substep, interpolate=True)
        self.diff_e1 = homd(gains.disturbance_gains, gains.alpha, unit_scale=gains.unit_scale,
                            max_substep=gains.max_substep)
        self.diff_e3 = homd(gains.disturbance_gains, gains.alpha, unit_scale=gains.unit_scale,
                            max_substep=gains.max_substep)
        self.forcing = (0.0, 0.0)

    def step(self, dt: float, x: float, y: float, psi: float) -> tuple[float, float]:
        m = self.model
        e1, e3 = self.filter.step(dt, x, y, psi, self.forcing)
        _, e1d, e1dd, _ = self.diff_e1.step(dt, e1)
        _, e3d, e3dd, _ = self.diff_e3.step(dt, e3)
        d = disturbance_planar(e1, e1d, e1dd, e3, e3d, e3dd, self.gains.L, kappa_1(m.a_x, m.a_y, psi),
                               kappa_2(m.a_x, m.a_y, psi), kappa_3(m.a_x, m.a_y, psi))
        if self.smoothed is None or self.smoothing <= 0:
            self.smoothed = d
        else:
            k = dt / (self.smoothing + dt)
            self.smoothed = tuple(old + (new - old) * k for old, new in zip(self.smoothed, d))
        return self.smoothed

    def applied(self, psi: float, u: float) -> None:
        """The surge sent: the filter's input over the next step."""
        thrust = self.model.b(u) * u
        self.forcing = (math.cos(psi) * thrust, math.sin(psi) * thrust)


def observer_gains(a: float, pole: float) -> tuple[float, float]:
    """(l_1, l_2) of the observer p^' = w^ + l_1 (p - p^), w^' = a w^ + f + l_2 (p - p^) placing its error
    dynamics, s^2 + (l_1 - a) s + (l_2 - a l_1), at a double pole `pole` (< 0)."""
    l_1 = -2.0 * pole + a
    return l_1, pole * pole + a * l_1


class YawRateObserver:
    """psi' for the exact law from the yaw model of (4.1), psi'' = a_psi psi' + b_psi v + d_psi, driven by
    the spin sent and corrected by the measured heading (a Luenberger observer), not by differentiating
    it: (4.4)'s spin is its sideways demand over b b_psi u, and the HOMD's psi' of 1 mrad of yaw noise
    made it chatter by hundreds of units a step. Its rate's noise is that of a filter at `pole`; a wrong
    d_psi-hat biases it by l_1 d / pole^2. (x', y' stay the HOMD's: on the 6-DOF plant the hull's sway
    makes a model of the centre's velocity the worse estimate.)"""

    SUBSTEPS = 4  # Euler steps per sample: l_1 h stays below 0.05 at 100 Hz

    def __init__(self, model: PlanarModel, pole: float = -6.0):
        self.model = model
        self.l = observer_gains(model.a_psi, pole)
        self.psi = 0.0
        self.rate = 0.0
        self.forcing = 0.0  # b_psi v: the spin sent, over the next step

    def seed(self, psi: float, rate: float) -> None:
        self.psi, self.rate = psi, rate

    def step(self, dt: float, psi: float, d_psi: float) -> float:
        (l_1, l_2), a = self.l, self.model.a_psi
        h = dt / self.SUBSTEPS
        for _ in range(self.SUBSTEPS):
            e = psi - self.psi
            rate_dot = a * self.rate + self.forcing + d_psi + l_2 * e
            self.psi, self.rate = self.psi + h * (self.rate + l_1 * e), self.rate + h * rate_dot
        return self.rate

    def applied(self, v: float) -> None:
        self.forcing = self.model.b_psi * v


class ExactController:
    """(4.4) with u, u' as its states: step(dt, ...) gives the surge u and spin v to send."""

    def __init__(self, model: PlanarModel, gains: ExactGains = ExactGains()):
        self.model = model
        self.gains = gains
        self.K = error_gains(gains.poles)
        self.u = 0.0
        self.u_dot = 0.0
        self.u_ddot_asked = 0.0  # by (4.4) at the last step, before the clip

    def seed(self, u: float, u_dot: float) -> None:
        """Take over with the surge being flown (the hand-over from the Q law): no step in u."""
        self.u, self.u_dot = u, u_dot

    def applied(self, u: float) -> None:
        """The surge the motors were given (after saturation): the state follows it (no wind-up)."""
        self.u = u

    def step(self, dt: float, x: float, y: float, psi: float, x_dot: float, y_dot: float, psi_dot: float,
             d: tuple[float, float, float], ref: FlatSample) -> tuple[float, float]:
        m, g = self.model, self.gains
        u = max(self.u, g.u_on)  # Theta kept off its singularity
        b = m.b(u)
        x_2, y_2, x_3, y_3 = centre_derivatives(b, m.a_x, m.a_y, psi, psi_dot, x_dot, y_dot, u, self.u_dot, d[0], d[1])
        errors = ((x - ref.x[0], y - ref.y[0]), (x_dot - ref.x[1], y_dot - ref.y[1]),
                  (x_2 - ref.x[2], y_2 - ref.y[2]), (x_3 - ref.x[3], y_3 - ref.y[3]))
        u_ddot, v = exact_control(theta_exact(b, m.b_psi, psi, u),
                                  delta_exact(b, m.a_x, m.a_y, m.a_psi, psi, psi_dot, u, self.u_dot, x_3, y_3),
                                  disturbance_exact(b, psi, u, d[2]), (ref.x[4], ref.y[4]), errors, self.K)
        self.u_ddot_asked = u_ddot
        u_ddot = max(-g.u_ddot_max, min(g.u_ddot_max, u_ddot))
        self.u_dot += u_ddot * dt
        self.u += self.u_dot * dt
        return self.u, max(-g.v_max, min(g.v_max, v))


def held_heading_reference(flat: FlatSample, heading: float, q: float) -> PlanarReference:
    """Q's reference for a body-centre trajectory with the heading held: Q = centre + q e(heading), (4.5)
    with psi constant, so its rates are the centre's (the exact mode's point-Q law, a mission's exact leg)."""
    c, s = math.cos(heading), math.sin(heading)
    return PlanarReference(flat.x[0] + q * c, flat.y[0] + q * s, flat.x[1], flat.y[1], flat.x[2], flat.y[2])


def point_q_reference(ref: FlatSample, implied: FlatInputs, q: float) -> tuple[float, ...]:
    """Q's reference (s, r, s', r', s'', r'') for a body-centre trajectory flown with the heading it
    implies: (4.5) and its two derivatives. How the point-Q chain is given the same trajectory as the
    exact law (blimp_core/analysis/paths.py)."""
    c, s = math.cos(implied.psi), math.sin(implied.psi)
    w, w_dot = implied.psi_dot, implied.psi_ddot
    return (ref.x[0] + q * c, ref.y[0] + q * s,
            ref.x[1] - q * s * w, ref.y[1] + q * c * w,
            ref.x[2] - q * c * w * w - q * s * w_dot, ref.y[2] - q * s * w * w + q * c * w_dot)
