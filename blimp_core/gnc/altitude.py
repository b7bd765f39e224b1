"""The altitude controller of chapter 3: observer (3.24), filter (3.25), disturbance estimate (3.27)
with its polynomial prediction, Smith predictor (3.31) and control law (3.32); and the integral
controller of 3.2.1 as the baseline. tau_nom = 0 gives the V2 controller (Remark 3.1).

Units: SI (m, s) and command units. The thesis's gains are per cm: K_z (per cm) x 100 per m; the
filter gain L is in 1/s and 1/s^2, unit-free; the differentiators take the unit they were tuned in
(`unit_scale` = 100: cm). Commands are saturated to the vehicle's range and made integers by `CommandQuantizer`.

Order of one step at t_k: the observer and the filter advance over [t_(k-1), t_k] with the input that
acted there (u_(k-1-N), N = tau_nom / T), then e_1 = y - y_fil is differentiated, d_z is estimated and
fitted, the state is predicted to t_k + tau_nom, and u_k is computed (against the reference at t_k + tau_nom,
with the command that moves the nominal model along it) and remembered.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from blimp_core.gnc.differentiators import homd
from blimp_core.models.nominal import switching_signal
from blimp_core.models.params import AltitudeModel

CM_PER_M = 100.0


@dataclass(frozen=True)
class AltitudeGains:
    """Gains of the chain, SI. Defaults: the thesis's printed values (3.30), (3.36) and 3.5.1."""

    K: tuple[float, float] = (0.332 * CM_PER_M, 1.540 * CM_PER_M)  # (3.36), per m and per m/s
    L: tuple[float, float] = (0.653, 1.059)  # (3.30)
    observer_gains: tuple[float, ...] = (5.0, 10.0, 5.0)  # 3.5.1, 2nd-order HOMD on z
    disturbance_gains: tuple[float, ...] = (10.0, 40.0, 80.0, 10.0)  # 3.5.1, 3rd-order HOMD on e_1
    alpha: float = 5 / 6
    unit_scale: float = CM_PER_M  # the differentiator gains were tuned in cm
    window: float = 6.0  # s, sliding window of the disturbance polynomial (3.5.1)
    max_substep: float = 0.004  # s, differentiator and filter sub-steps (1 ms gives the same flights)
    feedforward: bool = True  # the reference's rate and acceleration through the model (reference_command)


def estimated_switching_signal(u_z: float, z_dot_hat: float) -> int:
    """sigma-hat of (3.24): the rule (3.3) applied to the command and the estimated velocity."""
    return switching_signal(u_z, z_dot_hat)


def disturbance_altitude(e1: float, e1_dot: float, e1_ddot: float, l1: float, l2: float, a: float, b: float) -> float:
    """d_z-hat = (e1'' + (l1 - a) e1' + (l2 - a l1) e1) / b (3.27)."""
    return (e1_ddot + (l1 - a) * e1_dot + (l2 - a * l1) * e1) / b


def mode_matrices(model: AltitudeModel, sigma: int) -> tuple[np.ndarray, np.ndarray]:
    """A_z_sigma, B_z_sigma of (3.2)."""
    return (np.array([[0.0, 1.0], [0.0, model.a[sigma - 1]]]), np.array([0.0, model.b[sigma - 1]]))


class AltitudeObserver:
    """(3.24): z-hat, z-dot-hat from the 2nd-order HOMD, and sigma-hat."""

    def __init__(self, gains: AltitudeGains):
        self.diff = homd(gains.observer_gains, gains.alpha, unit_scale=gains.unit_scale,
                         max_substep=gains.max_substep)
        self.z_hat = 0.0
        self.z_dot_hat = 0.0

    def step(self, dt: float, y: float) -> tuple[float, float]:
        self.z_hat, self.z_dot_hat, _ = self.diff.step(dt, y)
        return self.z_hat, self.z_dot_hat


class DisturbanceFilter:
    """The filter (3.25): X_fil' = A X_fil + B u(t - tau_nom) + L (y - y_fil), mode sigma-hat."""

    def __init__(self, model: AltitudeModel, L: tuple[float, float], max_substep: float):
        self.model = model
        self.l1, self.l2 = L
        self.max_substep = max_substep
        self.x: list[float] | None = None

    def step(self, dt: float, y_held: float, u_delayed: float, sigma_hat: int) -> float:
        """Advance over dt with the sample y held; returns e_1 = y - y_fil at the end."""
        if self.x is None:
            self.x = [y_held, 0.0]
            return 0.0
        a, b = self.model.a[sigma_hat - 1], self.model.b[sigma_hat - 1]
        n = max(1, math.ceil(dt / self.max_substep - 1e-9))
        h = dt / n
        x1, x2 = self.x
        for _ in range(n):  # RK4: the filter is linear and smooth
            def f(s1, s2):
                e = y_held - s1
                return s2 + self.l1 * e, a * s2 + b * u_delayed + self.l2 * e
            k1 = f(x1, x2)
            k2 = f(x1 + h / 2 * k1[0], x2 + h / 2 * k1[1])
            k3 = f(x1 + h / 2 * k2[0], x2 + h / 2 * k2[1])
            k4 = f(x1 + h * k3[0], x2 + h * k3[1])
            x1 += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            x2 += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        self.x = [x1, x2]
        return y_held - x1


class DisturbancePredictor:
    """First-order time polynomial fitted on a sliding window of d_z-hat (3.4.2), evaluated ahead.

    The least-squares line comes from running sums over the window (O(1) a step, whatever the rate:
    the sums over the whole window made a 1 kHz controller spend most of its time here). The sums
    are rebuilt from the window every REBUILD samples, about a fresh origin, so neither rounding
    drift nor the size of t (hours of flight) erodes the fit."""

    REBUILD = 1000

    def __init__(self, window: float):
        self.window = window
        self.times: deque[float] = deque()
        self.values: deque[float] = deque()
        self._rebuild(0.0)

    def _rebuild(self, origin: float) -> None:
        self.origin = origin
        ts = [t - origin for t in self.times]
        self.s1, self.s2 = sum(ts), sum(x * x for x in ts)
        self.sd, self.std = sum(self.values), sum(x * d for x, d in zip(ts, self.values))
        self.since_rebuild = 0

    def add(self, t: float, d: float) -> None:
        if self.since_rebuild >= self.REBUILD or not self.times:
            self.times.append(t)
            self.values.append(d)
            self._drop_old(t)
            self._rebuild(self.times[0])
            return
        self.times.append(t)
        self.values.append(d)
        x = t - self.origin
        self.s1 += x
        self.s2 += x * x
        self.sd += d
        self.std += x * d
        self.since_rebuild += 1
        self._drop_old(t)

    def _drop_old(self, t: float) -> None:
        while self.times and self.times[0] < t - self.window - 1e-9:
            x, d = self.times.popleft() - self.origin, self.values.popleft()
            self.s1 -= x
            self.s2 -= x * x
            self.sd -= d
            self.std -= x * d

    def line(self, t: float) -> tuple[float, float]:
        """(c0, c1): the fit is c0 + c1 (t' - t)."""
        n = len(self.times)
        if n < 2:
            return (self.values[-1] if self.values else 0.0), 0.0
        tm, dm = self.s1 / n, self.sd / n
        var = self.s2 - self.s1 * tm
        c1 = (self.std - self.s1 * dm) / var if var > 1e-12 * max(1.0, self.s2) else 0.0
        return dm - c1 * (tm - (t - self.origin)), c1


class SmithPredictor:
    """(3.31), exact for commands held over each control period T (tau_nom = N T):

    X(t + tau) = e^(A tau) X(t) + sum_i e^(A (i-1) T) Gamma u_(k-i) + G0 c0 + G1 c1,
    Gamma = int_0^T e^(A s) ds B, G0 = int_0^tau e^(A r) B dr, G1 = int_0^tau e^(A r) B (tau - r) dr,
    for the disturbance line d(t + tau - r) = c0 + c1 (tau - r). One set of matrices per mode.
    """

    def __init__(self, model: AltitudeModel, period: float):
        self.tau = model.tau_nom
        self.steps = round(self.tau / period)
        if abs(self.steps * period - self.tau) > 1e-9:
            raise ValueError(f"tau_nom = {self.tau} s is not a whole number of control periods of {period} s")
        from scipy.linalg import expm  # here, not with the module: 0.15 s of the start of every process

        self.modes = {}
        for sigma in (1, 2, 3, 4):
            A, B = mode_matrices(model, sigma)
            gamma = _input_integrals(A, B, period)[0]
            phi = expm(A * period)
            weights = []
            power = np.eye(2)
            for _ in range(self.steps):
                weights.append(power @ gamma)
                power = phi @ power
            g0, g1 = _input_integrals(A, B, self.tau)
            self.modes[sigma] = (expm(A * self.tau), weights, g0, g1)

    def predict(self, x_hat: np.ndarray, sigma: int, past_commands: list[float], c0: float, c1: float) -> np.ndarray:
        """past_commands[i-1] = u_(k-i), the most recent first (only the last N are used)."""
        phi_tau, weights, g0, g1 = self.modes[sigma]
        x = phi_tau @ x_hat + g0 * c0 + g1 * c1
        for w, u in zip(weights, past_commands):
            x = x + w * u
        return x


def _input_integrals(A: np.ndarray, B: np.ndarray, horizon: float) -> tuple[np.ndarray, np.ndarray]:
    """int_0^h e^(A r) B dr and int_0^h e^(A r) B (h - r) dr, by one block matrix exponential (Van Loan)."""
    from scipy.linalg import expm  # (as in SmithPredictor: only where a predictor is made)

    n = A.shape[0]
    big = np.zeros((n + 2, n + 2))
    big[:n, :n] = A
    big[:n, n] = B
    big[n, n + 1] = 1.0
    E = expm(big * horizon)
    return E[:n, n], E[:n, n + 1]


def control_law(x_pred: np.ndarray, x_ref: np.ndarray, K: tuple[float, float], d_pred: float,
                u_ref: float = 0.0) -> float:
    """u_z = -K (X-hat(t + tau) - X_ref) - d_z-hat(t + tau) (3.32), plus u_ref, the command the nominal
    model needs to follow a moving reference (reference_command)."""
    return -(K[0] * (x_pred[0] - x_ref[0]) + K[1] * (x_pred[1] - x_ref[1])) - d_pred + u_ref


def reference_command(model: AltitudeModel, z_dot_ref: float, z_ddot_ref: float) -> float:
    """u_ref for which the reference is a motion of the nominal model, X_ref' = A X_ref + B u_ref (3.2),
    in the reference's own mode (3.3): (z_ref'' - a z_ref') / b. With it (3.32) acts on X - X_ref,
    whose dynamics are those of the regulation problem (3.33)-(3.35); without it a climb at z_ref' lags
    by a z_ref' / (b K_1)."""
    a = model.a[switching_signal(0.0, z_dot_ref) - 1]  # a depends on the motion's sign only
    force = z_ddot_ref - a * z_dot_ref
    sigma = switching_signal(force, z_dot_ref)  # b > 0: u_ref has the sign of the force
    return force / model.b[sigma - 1]


def reference_ahead(z_ref: float, z_dot_ref: float, z_ddot_ref: float, tau: float) -> np.ndarray:
    """X_ref(t + tau), the reference where the prediction (3.31) is: its second-order Taylor polynomial."""
    return np.array([z_ref + z_dot_ref * tau + z_ddot_ref * tau * tau / 2, z_dot_ref + z_ddot_ref * tau])


def saturate(u: float, u_max: int) -> int:
    """The integer command the motors get: rounded, clipped to [-u_max, u_max]."""
    return int(max(-u_max, min(u_max, round(u))))


class CommandQuantizer:
    """Integer commands whose average is the computed command (first-order error feedback).

    Plain rounding makes every altitude with |K_1 e| < 0.5 an equilibrium once u = -d exactly:
    a dead band of 0.5 / 0.332 = 1.5 cm for the prototype. Carrying the rounding residue to the next
    step keeps the commands integers (as the motors take them) and lets the slow plant (tau ~ 3 s)
    see their mean. The residue is dropped when saturated, so it never winds up.
    """

    def __init__(self, u_max: int):
        self.u_max = u_max
        self.residue = 0.0

    def __call__(self, u: float) -> int:
        wanted = u + self.residue
        out = saturate(wanted, self.u_max)
        self.residue = wanted - out if abs(wanted) <= self.u_max else 0.0
        return out


@dataclass
class AltitudeOutput:
    u_z: int
    z_hat: float
    z_dot_hat: float
    sigma_hat: int
    d_z_hat: float
    d_z_pred: float
    z_pred: float
    z_dot_pred: float


class AltitudeController:
    """The predictor-based controller with disturbance compensation (3.24)-(3.32).

    compensation=False drops d_z-hat from (3.31) and (3.32) (the thesis's "without compensation");
    the estimate is still computed, for comparison.
    """

    def __init__(self, model: AltitudeModel, period: float, gains: AltitudeGains = AltitudeGains(),
                 compensation: bool = True):
        self.model = model
        self.period = period
        self.gains = gains
        self.compensation = compensation
        self.observer = AltitudeObserver(gains)
        self.filter = DisturbanceFilter(model, gains.L, gains.max_substep)
        self.e1_diff = homd(gains.disturbance_gains, gains.alpha, unit_scale=gains.unit_scale,
                            max_substep=gains.max_substep)
        self.fit = DisturbancePredictor(gains.window)
        self.predictor = SmithPredictor(model, period)
        self.t = 0.0
        self.started = False
        n = self.predictor.steps
        self.commands: deque[int] = deque([0] * (n + 1), maxlen=n + 1)  # u_(k-1), u_(k-2), ... most recent first
        self.sigma_hat = 1
        self.quantize = CommandQuantizer(model.u_max)

    @property
    def delayed_command(self) -> int:
        """u(t - tau_nom) over the interval just ended: u_(k-1-N)."""
        return self.commands[-1]

    def step(self, dt: float, z_measured: float, z_ref: float, z_dot_ref: float = 0.0,
             z_ddot_ref: float = 0.0) -> AltitudeOutput:
        if self.started:
            self.t += dt
        self.started = True
        u_delayed = self.delayed_command
        z_hat, z_dot_hat = self.observer.step(dt, z_measured)
        e1 = self.filter.step(dt, z_measured, u_delayed, self.sigma_hat)
        e1_, e1_dot, e1_ddot, _ = self.e1_diff.step(dt, e1)
        self.sigma_hat = estimated_switching_signal(u_delayed, z_dot_hat)
        a, b = self.model.a[self.sigma_hat - 1], self.model.b[self.sigma_hat - 1]
        d_hat = disturbance_altitude(e1_, e1_dot, e1_ddot, self.gains.L[0], self.gains.L[1], a, b)
        self.fit.add(self.t, d_hat)
        c0, c1 = self.fit.line(self.t)
        tau = self.predictor.tau
        d_pred = c0 + c1 * tau
        use = 1.0 if self.compensation else 0.0
        past = list(self.commands)[:self.predictor.steps]
        x_pred = self.predictor.predict(np.array([z_hat, z_dot_hat]), self.sigma_hat, past, use * c0, use * c1)
        x_ref = reference_ahead(z_ref, z_dot_ref, z_ddot_ref, tau)
        u_ref = reference_command(self.model, x_ref[1], z_ddot_ref) if self.gains.feedforward else 0.0
        u = control_law(x_pred, x_ref, self.gains.K, use * d_pred, u_ref)
        u_z = self.quantize(u)
        self.commands.appendleft(u_z)
        return AltitudeOutput(u_z, z_hat, z_dot_hat, self.sigma_hat, d_hat, d_pred, float(x_pred[0]), float(x_pred[1]))

    def record_applied(self, u_z: int) -> None:
        """The command actually sent (0 when the motors are off): the history of (3.25) and (3.31)."""
        if u_z != self.commands[0]:
            self.commands[0] = u_z
            self.quantize.residue = 0.0


@dataclass
class IntegralController:
    """The baseline of 3.2.1: u_z = -K_P e - K_D e' - K_I int e (gains per m; thesis-style defaults).

    The thesis gives no numbers; defaults: K_P, K_D of (3.36) and K_I = 0.02 per cm s, which keeps
    (3.5) Hurwitz in all four prototype modes (third-order Routh condition).
    """

    model: AltitudeModel
    period: float
    K_P: float = 0.332 * CM_PER_M
    K_D: float = 1.540 * CM_PER_M
    K_I: float = 0.02 * CM_PER_M
    gains: AltitudeGains = field(default_factory=AltitudeGains)
    integral: float = 0.0

    def __post_init__(self):
        self.observer = AltitudeObserver(self.gains)
        self.sigma_hat = 1
        self.last_u = 0

    def step(self, dt: float, z_measured: float, z_ref: float, z_dot_ref: float = 0.0) -> AltitudeOutput:
        z_hat, z_dot_hat = self.observer.step(dt, z_measured)
        e = z_hat - z_ref
        self.integral += e * dt
        u = -(self.K_P * e + self.K_D * (z_dot_hat - z_dot_ref) + self.K_I * self.integral)
        u_z = saturate(u, self.model.u_max)
        if u_z != round(u):  # anti-windup: do not integrate while saturated
            self.integral -= e * dt
        self.sigma_hat = estimated_switching_signal(self.last_u, z_dot_hat)
        self.last_u = u_z
        return AltitudeOutput(u_z, z_hat, z_dot_hat, self.sigma_hat, 0.0, 0.0, z_hat, z_dot_hat)
