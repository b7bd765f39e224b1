"""Nominal plants of chapters 3 and 4: the switched, delayed altitude model (3.1)-(3.3) and the planar
model (4.1), with disturbances, integrated with RK4 sub-steps. Used to reproduce the thesis's
simulations ("real system" blocks) and by the plant simulator when the config asks for them."""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, replace

from blimp_core.models.disturbances import Disturbances
from blimp_core.models.params import AltitudeModel, DelaySpec, PlanarModel
from blimp_core.models.sixdof import TrueState


REST_VELOCITY = 1e-6  # m/s: below this a velocity is numerical noise around rest, i.e. z' = 0


def switching_signal(u_z: float, z_dot: float) -> int:
    """sigma of (3.3): 1: u >= 0, z' >= 0; 2: u >= 0, z' < 0; 3: u < 0, z' >= 0; 4: u < 0, z' < 0.

    A z' of -1e-13 at rest is integration noise, not a descent: it counts as z' = 0 (the z' >= 0 modes),
    so the plant and the estimate (3.24) agree on a blimp at rest.
    """
    moving_down = z_dot < -REST_VELOCITY
    if u_z >= 0:
        return 2 if moving_down else 1
    return 4 if moving_down else 3


def altitude_acceleration(model: AltitudeModel, z_dot: float, u_delayed: float, d_z: float) -> float:
    """z'' = a_sigma z' + b_sigma (u_z(t - tau) + d_z) (3.1), sigma from (3.3)."""
    sigma = switching_signal(u_delayed, z_dot)
    return model.a[sigma - 1] * z_dot + model.b[sigma - 1] * (u_delayed + d_z)


class CommandHistory:
    """Commands with the time they were issued; value_at(t) is the command in force at t (zero-order
    hold; 0 before the first command). Keeps only what a delay of up to `horizon` s can reach."""

    def __init__(self, horizon: float):
        self.horizon = horizon
        self.times: list[float] = []
        self.values: list[float] = []

    def record(self, t: float, value: float) -> None:
        self.times.append(t)
        self.values.append(value)
        cut = bisect_right(self.times, t - self.horizon) - 1  # keep the one in force at t - horizon
        if cut > 0:
            del self.times[:cut]
            del self.values[:cut]

    def value_at(self, t: float) -> float:
        i = bisect_right(self.times, t + 1e-12) - 1
        return self.values[i] if i >= 0 else 0.0


class AltitudePlant:
    """The altitude "real system" of 3.5: (3.1) with a possibly time-varying delay tau(t).

    step(dt, u_z) applies u_z from the current time (it reaches the dynamics tau later) and integrates
    to t + dt. With `floor` set, the blimp rests on the floor instead of going through it.
    """

    def __init__(self, model: AltitudeModel, delay: DelaySpec | None = None,
                 disturbances: Disturbances | None = None, z0: float = 0.0, z_dot0: float = 0.0,
                 floor: float | None = 0.0, substeps: int = 10):
        self.model = model
        self.delay = delay or DelaySpec(model.tau_nom)
        self.disturbances = disturbances or Disturbances()
        self.t = 0.0
        self.z = z0
        self.z_dot = z_dot0
        self.floor = floor
        self.substeps = substeps
        self.history = CommandHistory(horizon=self.delay.max + 1.0)

    def input_at(self, t: float) -> float:
        """u_z(t - tau(t)): the command acting on the dynamics at time t."""
        return self.history.value_at(t - self.delay.at(t))

    @property
    def sigma(self) -> int:
        return switching_signal(self.input_at(self.t), self.z_dot)

    @property
    def d_z(self) -> float:
        return self.disturbances.value("d_z", self.t)

    def _accel(self, t: float, z_dot: float, u_delayed: float) -> float:
        return altitude_acceleration(self.model, z_dot, u_delayed, self.disturbances.value("d_z", t))

    def step(self, dt: float, u_z: float) -> tuple[float, float]:
        self.history.record(self.t, u_z)
        h = dt / self.substeps
        z, v = self.z, self.z_dot
        for i in range(self.substeps):
            t = self.t + i * h
            # the delayed input is held over each sub-step, read at its midpoint: a switch of the
            # delayed command lands on a sub-step boundary, never inside an RK4 stage
            u = self.input_at(t + 0.5 * h)
            k1z, k1v = v, self._accel(t, v, u)
            k2z, k2v = v + 0.5 * h * k1v, self._accel(t + 0.5 * h, v + 0.5 * h * k1v, u)
            k3z, k3v = v + 0.5 * h * k2v, self._accel(t + 0.5 * h, v + 0.5 * h * k2v, u)
            k4z, k4v = v + h * k3v, self._accel(t + h, v + h * k3v, u)
            z += h / 6 * (k1z + 2 * k2z + 2 * k3z + k4z)
            v += h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
            if self.floor is not None and z < self.floor:
                z, v = self.floor, max(v, 0.0)
        self.z, self.z_dot, self.t = z, v, self.t + dt
        return self.z, self.z_dot


def kappa_1(a_x: float, a_y: float, psi: float) -> float:
    """kappa_1 = a_x c^2 + a_y s^2 (2.29)."""
    return a_x * math.cos(psi) ** 2 + a_y * math.sin(psi) ** 2


def kappa_2(a_x: float, a_y: float, psi: float) -> float:
    """kappa_2 = a_y c^2 + a_x s^2 (2.29)."""
    return a_y * math.cos(psi) ** 2 + a_x * math.sin(psi) ** 2


def kappa_3(a_x: float, a_y: float, psi: float) -> float:
    """kappa_3 = (a_x - a_y) c s (2.29)."""
    return (a_x - a_y) * math.cos(psi) * math.sin(psi)


def planar_accelerations(model: PlanarModel, psi: float, x_dot: float, y_dot: float, psi_dot: float,
                         u: float, v: float, d_x: float, d_y: float, d_psi: float) -> tuple[float, float, float]:
    """(x'', y'', psi'') of (4.1)."""
    bu = model.b(u) * u
    k1, k2, k3 = kappa_1(model.a_x, model.a_y, psi), kappa_2(model.a_x, model.a_y, psi), kappa_3(model.a_x, model.a_y, psi)
    x_ddot = math.cos(psi) * bu + k1 * x_dot + k3 * y_dot + d_x
    y_ddot = math.sin(psi) * bu + k2 * y_dot + k3 * x_dot + d_y
    psi_ddot = model.b_psi * v + model.a_psi * psi_dot + d_psi
    return x_ddot, y_ddot, psi_ddot


@dataclass
class PlanarState:
    x: float = 0.0
    y: float = 0.0
    psi: float = 0.0
    x_dot: float = 0.0
    y_dot: float = 0.0
    psi_dot: float = 0.0


class PlanarPlant:
    """The planar "real system" of 4.5: (4.1), inputs u, v held over each step."""

    def __init__(self, model: PlanarModel, disturbances: Disturbances | None = None,
                 state: PlanarState | None = None, substeps: int = 4):
        self.model = model
        self.disturbances = disturbances or Disturbances()
        self.state = state or PlanarState()
        self.t = 0.0
        self.substeps = substeps

    def disturbance(self, t: float) -> tuple[float, float, float]:
        d = self.disturbances
        return d.value("d_x", t), d.value("d_y", t), d.value("d_psi", t)

    def _deriv(self, t, s, u, v):
        x, y, psi, xd, yd, pd = s
        xa, ya, pa = planar_accelerations(self.model, psi, xd, yd, pd, u, v, *self.disturbance(t))
        return (xd, yd, pd, xa, ya, pa)

    def step(self, dt: float, u: float, v: float) -> PlanarState:
        st = self.state
        s = (st.x, st.y, st.psi, st.x_dot, st.y_dot, st.psi_dot)
        h = dt / self.substeps
        t = self.t
        for _ in range(self.substeps):
            k1 = self._deriv(t, s, u, v)
            k2 = self._deriv(t + h / 2, tuple(a + h / 2 * b for a, b in zip(s, k1)), u, v)
            k3 = self._deriv(t + h / 2, tuple(a + h / 2 * b for a, b in zip(s, k2)), u, v)
            k4 = self._deriv(t + h, tuple(a + h * b for a, b in zip(s, k3)), u, v)
            s = tuple(a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4))
            t += h
        self.t += dt
        self.state = PlanarState(*s)
        return self.state


class NominalPlant3D:
    """The nominal models as a plant that takes the four motor commands, for the simulator's
    `plant = "nominal"`: altitude (3.1) with u_z = M2 (= M4), planar (4.1) with u = M1 + M3 and
    v = M3 - M1 (u_left on M3). World frame (z up, yaw counter-clockwise): the spin acts with -b_psi.
    step(dt, motors) returns a TrueState like the 6-DOF plant's (level attitude, body rates = yaw rate)."""

    def __init__(self, altitude: AltitudeModel, planar: PlanarModel, disturbances: Disturbances | None = None,
                 position=(0.0, 0.0, 1.5), yaw: float = 0.0):
        self.altitude = AltitudePlant(altitude, disturbances=disturbances, z0=position[2])
        self.planar = PlanarPlant(replace(planar, b_psi=-abs(planar.b_psi)), disturbances,
                                  PlanarState(x=position[0], y=position[1], psi=yaw))
        self.t = 0.0
        self.motors = (0.0, 0.0, 0.0, 0.0)

    def step(self, dt: float, motors):
        m1, m2, m3, _ = motors
        self.altitude.step(dt, m2)
        self.planar.step(dt, m1 + m3, m3 - m1)
        self.t += dt
        self.motors = tuple(float(m) for m in motors)
        return self.truth()

    def truth(self) -> TrueState:
        st = self.planar.state
        return TrueState(t=self.t, position=(st.x, st.y, self.altitude.z), euler=(0.0, 0.0, st.psi),
                     velocity=(st.x_dot, st.y_dot, self.altitude.z_dot), angular_velocity=(0.0, 0.0, st.psi_dot),
                     motors=self.motors)


class AltitudeOnlyPlant:
    """The prototype as the simulator's `plant = "altitude"`: (3.1) with u_z = M2 (= M4) and the delay
    tau(t), nothing planar (the prototype has no planar model, 2.6.1: it stays where it was put).
    step(dt, motors) returns a TrueState like the other plants' (level, still in x and y)."""

    def __init__(self, model: AltitudeModel, delay: DelaySpec | None = None, disturbances: Disturbances | None = None,
                 position=(0.0, 0.0, 0.0), yaw: float = 0.0):
        self.altitude = AltitudePlant(model, delay, disturbances, z0=position[2])
        self.x, self.y, self.yaw = position[0], position[1], yaw
        self.t = 0.0
        self.motors = (0.0, 0.0, 0.0, 0.0)

    def step(self, dt: float, motors):
        self.altitude.step(dt, motors[1])
        self.t += dt
        self.motors = tuple(float(m) for m in motors)
        return self.truth()

    def truth(self) -> TrueState:
        return TrueState(t=self.t, position=(self.x, self.y, self.altitude.z), euler=(0.0, 0.0, self.yaw),
                     velocity=(0.0, 0.0, self.altitude.z_dot), angular_velocity=(0.0, 0.0, 0.0), motors=self.motors)
