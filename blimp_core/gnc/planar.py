"""The planar controller of chapter 4 on the point Q: coordinates (4.5), the input map Theta (4.8) and
its inverse (4.9), Delta (4.10), the filter (4.13), the disturbance estimates (4.16), Delta_c and the
control law (4.18) of Theorem 4.2; and the cubic time polynomials (4.19).

Units: SI. q = 0.05 m. Disturbances in m/s^2 (the thesis's cm/s^2 x 0.01). K_p, K_d and L are
unit-free; the differentiators were tuned on cm (unit_scale = 100; yaw is scaled alike).

Yaw sign: the equations are written for psi'' = b_psi v + ... (4.1). In a frame where a positive
spin v = u_left - u_right turns the yaw negative (the world frame of the bus, z up), give the chain
a model with b_psi < 0; nothing else changes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from blimp_core.gnc.differentiators import homd
from blimp_core.models.nominal import kappa_1, kappa_2, kappa_3
from blimp_core.models.params import PlanarModel

Q_DISTANCE = 0.05  # m (4.5.1)


def point_q(x: float, y: float, psi: float, q: float = Q_DISTANCE) -> tuple[float, float]:
    """(s, r) = (x + q cos psi, y + q sin psi) (4.5)."""
    return x + q * math.cos(psi), y + q * math.sin(psi)


def theta_matrix(psi: float, q: float, b_psi: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """Theta = [[c, -q s b_psi], [s, q c b_psi]] of (4.8); invertible iff q b_psi != 0 (Remark 4.1)."""
    c, s = math.cos(psi), math.sin(psi)
    return ((c, -q * s * b_psi), (s, q * c * b_psi))


def virtual_input(model: PlanarModel, psi: float, u: float, v: float, q: float = Q_DISTANCE) -> tuple[float, float]:
    """U = Theta [b(u) u, v] (4.8)."""
    (t11, t12), (t21, t22) = theta_matrix(psi, q, model.b_psi)
    u_prime = model.b(u) * u
    return t11 * u_prime + t12 * v, t21 * u_prime + t22 * v


def inputs_from_virtual(model: PlanarModel, psi: float, U: tuple[float, float],
                        q: float = Q_DISTANCE) -> tuple[float, float]:
    """(u, v) from U: [u', v] = Theta^-1 U, then u = u' / b(u) (4.9) (b > 0, so sign(u) = sign(u'))."""
    if q == 0.0:
        raise ValueError("q = 0 makes Theta singular (Remark 4.1): the point Q must be off the centre")
    c, s = math.cos(psi), math.sin(psi)
    u_prime = c * U[0] + s * U[1]  # Theta^-1 = [[c, s], [-s / (q b_psi), c / (q b_psi)]]
    v = (-s * U[0] + c * U[1]) / (q * model.b_psi)
    return u_prime / model.b(u_prime), v


def delta(model: PlanarModel, psi: float, psi_dot: float, q: float = Q_DISTANCE) -> tuple[float, float]:
    """Delta of (4.10)."""
    c, s = math.cos(psi), math.sin(psi)
    k1, k2, k3 = (kappa_1(model.a_x, model.a_y, psi), kappa_2(model.a_x, model.a_y, psi),
                  kappa_3(model.a_x, model.a_y, psi))
    a = model.a_psi
    d1 = k1 * q * s * psi_dot - k3 * q * c * psi_dot - q * c * psi_dot**2 - q * s * a * psi_dot
    d2 = -k2 * q * c * psi_dot + k3 * q * s * psi_dot - q * s * psi_dot**2 + q * c * a * psi_dot
    return d1, d2


def delta_c(model: PlanarModel, psi: float, x_dot: float, y_dot: float, psi_dot: float,
            q: float = Q_DISTANCE) -> tuple[float, float]:
    """Delta_c of Theorem 4.2."""
    c, s = math.cos(psi), math.sin(psi)
    k1, k2, k3 = (kappa_1(model.a_x, model.a_y, psi), kappa_2(model.a_x, model.a_y, psi),
                  kappa_3(model.a_x, model.a_y, psi))
    a = model.a_psi
    return (k1 * x_dot + k3 * y_dot + (-q * c * psi_dot - q * s * a) * psi_dot,
            k3 * x_dot + k2 * y_dot + (-q * s * psi_dot + q * c * a) * psi_dot)


def disturbance_planar(e1: float, e1_dot: float, e1_ddot: float, e3: float, e3_dot: float, e3_ddot: float,
                       L, k1: float, k2: float, k3: float) -> tuple[float, float]:
    """(d_s-hat, d_r-hat) of (4.16); L is 4x2 (rows l_i1, l_i2)."""
    (l11, l12), (l21, l22), (l31, l32), (l41, l42) = L
    d_s = (e1_ddot + (l11 - k1) * e1_dot + (l21 - k1 * l11 - k3 * l31) * e1
           + (l12 - k3) * e3_dot + (l22 - k1 * l12 - k3 * l32) * e3)
    d_r = (e3_ddot + (l32 - k2) * e3_dot + (l42 - k2 * l32 - k3 * l12) * e3
           + (l31 - k3) * e1_dot + (l41 - k2 * l31 - k3 * l11) * e1)
    return d_s, d_r


def planar_control(dc: tuple[float, float], d_hat: tuple[float, float], e: tuple[float, float],
                   e_dot: tuple[float, float], ref_ddot: tuple[float, float], K_p: float, K_d: float) -> tuple[float, float]:
    """U = -Delta_c - d-hat - K_p e - K_d e' + ref'' (4.18)."""
    return tuple(-dc[i] - d_hat[i] - K_p * e[i] - K_d * e_dot[i] + ref_ddot[i] for i in range(2))


def surge_command(model: PlanarModel, psi: float, centre: tuple[float, float], centre_dot: tuple[float, float],
                  target: tuple[float, float], d_hat: tuple[float, float], K_p: float, K_d: float) -> float:
    """The thrust u that holds the body centre along its heading while it turns (near a point): the
    along-heading part of (4.1), e'' = b(u) u + a_x e' + d, regulated to `target` as (4.18) does Q:
    b(u) u = -K_p e - K_d e' - a_x e' - d_hat, all projected on e(psi)."""
    c, s = math.cos(psi), math.sin(psi)
    e = (centre[0] - target[0]) * c + (centre[1] - target[1]) * s
    e_dot = centre_dot[0] * c + centre_dot[1] * s
    accel = -K_p * e - K_d * e_dot - model.a_x * e_dot - (d_hat[0] * c + d_hat[1] * s)
    return accel / model.b(accel)


def motor_split(model: PlanarModel, u: float, v: float) -> tuple[int, int]:
    """(u_left, u_right) for the surge u and the spin v, mixed in thrust: each motor pushes b(u_i) u_i
    ((2.32) per motor), the surge is their sum b(u) u and the spin their difference, b-bar v with
    b-bar = (b_pos + b_neg) / 2 (b_psi is per unit of v with one motor forward and one reverse).

    Why not u_left, u_right = (u +- v) / 2 in commands: a motor pushes harder forward than back
    (b_pos / b_neg = 1.56 on V2), so a pure spin of v = 2000 would push the hull forward by 0.1 N,
    a force the model does not have; the Q law then answers Q's drift with more spin (the pirouettes
    after a push). Both motors scaled down together when one would pass u_max: the thrusts scale
    alike, so the demanded acceleration keeps its direction, only slower (a clipped spin winds the yaw up).
    """
    spin = v * (model.b_pos + model.b_neg) / 2
    surge = model.b(u) * u
    left, right = (surge + spin) / 2, (surge - spin) / 2
    u_left, u_right = left / model.b(left), right / model.b(right)
    worst = max(abs(u_left), abs(u_right))
    if worst > model.u_max:
        u_left, u_right = u_left * model.u_max / worst, u_right * model.u_max / worst

    def clip(x: float) -> int:
        return int(max(-model.u_max, min(model.u_max, round(x))))
    return clip(u_left), clip(u_right)


def applied_inputs(model: PlanarModel, u_left: int, u_right: int) -> tuple[float, float]:
    """The (u, v) that two motor commands amount to in the model (4.1), motor_split backwards:
    b(u) u = b(u_l) u_l + b(u_r) u_r and b-bar v = b(u_l) u_l - b(u_r) u_r."""
    left, right = model.b(u_left) * u_left, model.b(u_right) * u_right
    surge = left + right
    return surge / model.b(surge), (left - right) / ((model.b_pos + model.b_neg) / 2)


@dataclass
class CubicTrajectory:
    """(4.19): from p_i at t_i to p_f at t_f at rest at both ends; sample(t) -> (p, p', p'')."""

    t_i: float
    t_f: float
    p_i: float
    p_f: float

    def sample(self, t: float) -> tuple[float, float, float]:
        if t < self.t_i:  # at rest before and after; the acceleration jumps at both ends
            return self.p_i, 0.0, 0.0
        if t > self.t_f:
            return self.p_f, 0.0, 0.0
        T = self.t_f - self.t_i
        tau = (t - self.t_i) / T
        dp = self.p_f - self.p_i
        return (self.p_i + dp * tau * tau * (3 - 2 * tau), dp * 6 * tau * (1 - tau) / T,
                dp * (6 - 12 * tau) / (T * T))


@dataclass(frozen=True)
class PlanarGains:
    """Gains of 4.5.1 (SI)."""

    K_p: float = 0.1
    K_d: float = 0.7
    L: tuple = ((3.76, 0.0), (3.0976, 0.0), (0.0, 3.76), (0.0, 3.0976))  # filter poles at -2
    disturbance_gains: tuple[float, ...] = (50.0, 400.0, 200.0, 10.0)  # 3rd-order HOMD on e_1, e_3
    rate_gains: tuple[float, ...] = (50.0, 400.0, 200.0)  # 2nd-order HOMD for s, r, x, y, psi rates
    alpha: float = 5 / 6
    unit_scale: float = 100.0
    max_substep: float = 0.002
    q: float = Q_DISTANCE


class PlanarFilter:
    """(4.13): X_fil' = A X_fil + B (U + Delta) + L (y - C X_fil), X = [s, s', r, r']."""

    def __init__(self, model: PlanarModel, L, max_substep: float, interpolate: bool = False):
        self.model = model
        self.L = L
        self.max_substep = max_substep
        # interpolate: the measurement taken linearly from the last sample to the new one across the
        # step (as the differentiators do); held at the new one, the filter sees a moving point half a
        # period early and d-hat takes it for a disturbance (-0.0036 m/s^2 at 0.15 m/s, 100 Hz: 3 cm of
        # lead in the point-Q chain's legs, whose flights and gains are the held filter's)
        self.interpolate = interpolate
        self.x: list[float] | None = None
        self.last = (0.0, 0.0)

    def step(self, dt: float, s: float, r: float, psi: float, forcing: tuple[float, float]) -> tuple[float, float]:
        """Advance with U + Delta = forcing held; returns (e_1, e_3) = (s - s_fil, r - r_fil)."""
        if self.x is None:
            self.x = [s, 0.0, r, 0.0]
            self.last = (s, r)
            return 0.0, 0.0
        m = self.model
        k1, k2, k3 = kappa_1(m.a_x, m.a_y, psi), kappa_2(m.a_x, m.a_y, psi), kappa_3(m.a_x, m.a_y, psi)
        (l11, l12), (l21, l22), (l31, l32), (l41, l42) = self.L
        n = max(1, math.ceil(dt / self.max_substep - 1e-9))
        h = dt / n
        x = self.x
        s0, r0 = self.last if self.interpolate else (s, r)
        self.last = (s, r)
        for i in range(n):
            f = i / n  # the measurement at the sub-step's start, where explicit Euler takes its slope
            e1, e3 = s0 + (s - s0) * f - x[0], r0 + (r - r0) * f - x[2]
            dx = (x[1] + l11 * e1 + l12 * e3,
                  k1 * x[1] + k3 * x[3] + forcing[0] + l21 * e1 + l22 * e3,
                  x[3] + l31 * e1 + l32 * e3,
                  k3 * x[1] + k2 * x[3] + forcing[1] + l41 * e1 + l42 * e3)
            x = [xi + h * di for xi, di in zip(x, dx)]
        self.x = x
        return s - x[0], r - x[2]


@dataclass
class PlanarOutput:
    u: float
    v: float
    u_left: int
    u_right: int
    s: float
    r: float
    d_s_hat: float
    d_r_hat: float
    psi_dot_hat: float


@dataclass
class PlanarReference:
    s: float
    r: float
    s_dot: float = 0.0
    r_dot: float = 0.0
    s_ddot: float = 0.0
    r_ddot: float = 0.0


class PlanarController:
    """Theorem 4.2 with the estimator of 4.3; compensation=False drops d-hat from (4.18)."""

    def __init__(self, model: PlanarModel, gains: PlanarGains = PlanarGains(), compensation: bool = True):
        if gains.q == 0.0:
            raise ValueError("q = 0 makes Theta singular (Remark 4.1): the point Q must be off the centre")
        self.model = model
        self.gains = gains
        self.compensation = compensation
        g = gains

        def rate_diff():
            return homd(g.rate_gains, g.alpha, unit_scale=g.unit_scale, max_substep=g.max_substep)

        self.diff_x, self.diff_y, self.diff_psi = rate_diff(), rate_diff(), rate_diff()
        self.diff_s, self.diff_r = rate_diff(), rate_diff()
        self.diff_e1 = homd(g.disturbance_gains, g.alpha, unit_scale=g.unit_scale, max_substep=g.max_substep)
        self.diff_e3 = homd(g.disturbance_gains, g.alpha, unit_scale=g.unit_scale, max_substep=g.max_substep)
        self.filter = PlanarFilter(model, g.L, g.max_substep)
        self.applied_forcing = (0.0, 0.0)  # U + Delta of the commands actually sent, for the filter
        self.centre_rates = (0.0, 0.0)  # x', y' of the body centre, as estimated at the last step

    def step(self, dt: float, x: float, y: float, psi: float, ref: PlanarReference) -> PlanarOutput:
        m, g = self.model, self.gains
        s, r = point_q(x, y, psi, g.q)
        x_dot = self.diff_x.step(dt, x)[1]
        y_dot = self.diff_y.step(dt, y)[1]
        self.centre_rates = (x_dot, y_dot)
        psi_dot = self.diff_psi.step(dt, psi)[1]
        s_dot = self.diff_s.step(dt, s)[1]
        r_dot = self.diff_r.step(dt, r)[1]
        e1, e3 = self.filter.step(dt, s, r, psi, self.applied_forcing)
        _, e1d, e1dd, _ = self.diff_e1.step(dt, e1)
        _, e3d, e3dd, _ = self.diff_e3.step(dt, e3)
        k1, k2, k3 = kappa_1(m.a_x, m.a_y, psi), kappa_2(m.a_x, m.a_y, psi), kappa_3(m.a_x, m.a_y, psi)
        d_hat = disturbance_planar(e1, e1d, e1dd, e3, e3d, e3dd, g.L, k1, k2, k3)
        use = d_hat if self.compensation else (0.0, 0.0)
        U = planar_control(delta_c(m, psi, x_dot, y_dot, psi_dot, g.q), use, (s - ref.s, r - ref.r),
                           (s_dot - ref.s_dot, r_dot - ref.r_dot), (ref.s_ddot, ref.r_ddot), g.K_p, g.K_d)
        u, v = inputs_from_virtual(m, psi, U, g.q)
        u_left, u_right = motor_split(m, u, v)
        u_applied, v_applied = applied_inputs(m, u_left, u_right)
        self.record_applied(psi, u_applied, v_applied, psi_dot)
        return PlanarOutput(u_applied, v_applied, u_left, u_right, s, r, d_hat[0], d_hat[1], psi_dot)

    def record_applied(self, psi: float, u: float, v: float, psi_dot: float) -> None:
        """The inputs actually sent (after saturation, or from another controller): what the filter
        (4.13) integrates over the next period, as U + Delta."""
        m, g = self.model, self.gains
        U = virtual_input(m, psi, u, v, g.q)
        dl = delta(m, psi, psi_dot, g.q)
        self.applied_forcing = (U[0] + dl[0], U[1] + dl[1])
