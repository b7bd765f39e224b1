"""Parameter identification of thesis 2.6 from experiment records (blimp_core/analysis/experiments.py).

Altitude (2.6.1): each step of N is fitted with the step response (2.31) by Levenberg-Marquardt (the
thesis used MATLAB's nlinfit, the same algorithm), the delay tau fitted with a_z and b_z instead of
read off by hand. A step up (N >= 0, z' >= 0) gives a_z for z' >= 0 and b_z for u_z >= 0; a step
down the other two: the four values of Table 2.1.

Planar (2.6.2), with a_x = a_y: the free decay y'' = a y' gives a, runs at constant u give b(sign u)
from x'' = cos(psi) b u + a x' (and y with sin psi), a free spin gives a_psi, spins at constant v
give b_psi. The thesis fitted these equations by least squares on HOMD derivatives; here they are
fitted through their solutions, as 2.6.1 does for the altitude: y = y0 + y'0 (e^{at} - 1)/a
(+ c b u (e^{at} - 1 - at)/a^2), by Levenberg-Marquardt for a, by linear least squares for b.
Why: on the 6-DOF V2 plant (tests/test_identify.py) least squares on HOMD derivatives of the same
records came out 6.6 % (a_x) and 9.7 % (a_psi) too large, the closed-form fits 1.6 % and 3.5 %
(what the plant's small quadratic damping adds to its linear part): the HOMD (gains of 3.3.4)
overestimates a derivative's amplitude by 1-5 % at these slow, small signals, and a ratio of two
such estimates compounds it.

Everything is pure: arrays in, dataclasses out (the `blimp identify` command reads and writes files).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares


def step_response(t: np.ndarray, z0: float, n: float, a: float, b: float, tau: float) -> np.ndarray:
    """(2.31) z(t) = z(0) + N (b/a^2 e^{a(t - tau)} - b/a^2 - b/a (t - tau)), z(0) until tau.

    Written N b (e^{as} - 1 - as)/a^2 with s = t - tau, and its series where a s is small, so the
    fit can cross a = 0 smoothly (a slow blimp's step is nearly a parabola)."""
    s = np.maximum(np.asarray(t, float) - tau, 0.0)
    x = a * s
    small = np.abs(x) < 1e-3
    with np.errstate(divide="ignore", invalid="ignore"):
        exact = (np.expm1(x) - x) / (a * a) if a != 0 else np.zeros_like(s)
    series = s * s * (0.5 + x / 6.0 + x * x / 24.0)
    return z0 + n * b * np.where(small, series, exact)


def _ramp(a: float, t: np.ndarray) -> np.ndarray:
    """(e^{at} - 1)/a: the displacement of a unit initial rate under y'' = a y'."""
    return t.copy() if a == 0 else np.expm1(a * t) / a


TAU_STARTS = (0.05, 0.6)  # s: where the delay's search starts (the V2's ~0, the prototype's 0.6)


@dataclass(frozen=True)
class StepFit:
    n: float  # the step's command
    a: float  # 1/s
    b: float  # m/s^2 per command unit
    tau: float  # s
    rms: float  # m, residual
    samples: int
    z0: float = 0.0  # m, z at the record's start
    v0: float = 0.0  # m/s, z' there
    other: tuple[float, float] | None = None  # (a, b) of the opposite mode, as fitted with
    sd: tuple[float, float, float] = (math.nan, math.nan, math.nan)  # standard errors of a, b, tau (fit_sd)
    condition: float = math.nan  # of the fit's scaled Jacobian (informative; not comparable across records)
    lag: bool = False  # tau is the motors' first-order lag, not a delay (altitude_response)
    cost: float = math.nan  # m^2, the sum of the squared residuals over the fitted samples


def fit_sd(jacobian: np.ndarray, residual: np.ndarray) -> tuple[np.ndarray, float]:
    """Standard errors of a least-squares fit's parameters from its Jacobian J at the solution: the
    covariance s^2 (J^T J)^-1 with s^2 = |r|^2 / (m - p) (the residual variance), and the condition
    number of J. A parameter whose error the others can take up (a slow a_z against b_z on short
    steps) shows as a large interval; one the record does not depend on at all, as an infinite one."""
    m, p = jacobian.shape
    s2 = float(residual @ residual) / max(m - p, 1)
    cov = s2 * np.linalg.pinv(jacobian.T @ jacobian)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    norms = np.linalg.norm(jacobian, axis=0)
    sd[norms <= 1e-12 * norms.max()] = math.inf  # the record does not depend on it at all: not determined
    return sd, float(np.linalg.cond(jacobian))


def _phi(a: float, h: float) -> tuple[float, float]:
    """(e^{ah} - 1)/a and (e^{ah} - 1 - ah)/a^2, with their series where a h is small."""
    x = a * h
    if abs(x) < 1e-6:
        return h * (1 + x / 2), h * h * (0.5 + x / 6)
    e = math.expm1(x)
    return e / a, (e - x) / (a * a)


def altitude_response(t: np.ndarray, u: np.ndarray, z0: float, v0: float, a: tuple[float, float],
                      b: tuple[float, float], tau: float, lag: bool = False) -> np.ndarray:
    """(2.30) with c_z = 0, z'' = a_sigma z' + b_sigma u(t - tau): a = (a for z' >= 0, for z' < 0),
    b = (b for u >= 0, for u < 0) as in Table 2.1; integrated exactly over the recorded commands u[k]
    (held from t[k] to t[k+1]; before t[0], u[0]) from z(t0) = z0, z'(t0) = v0. For u = N from rest
    this is (2.31). lag: tau is instead the time constant of a first-order lag of the motors (the
    6-DOF plant's motor_lag), z'' = a z' + b w, w' = (u - w)/tau (altitude_response_lagged)."""
    if lag:
        return altitude_response_lagged(t, u, z0, v0, a, b, tau)
    steps = np.diff(np.asarray(t, float))
    if _evenly_spaced(steps):
        return _delayed_uniform(float(steps[0]), np.asarray(u, float), z0, v0, a, b, tau)
    n = len(t)
    z = np.empty(n)
    z[0], pos, vel = z0, z0, v0
    breaks = np.asarray(t, float) + tau  # the delayed input changes at t[k] + tau, to u[k]
    j = -1  # the last break passed: the input in force is u[max(j, 0)]
    for k in range(n - 1):
        t0, t1 = t[k], t[k + 1]
        while j + 1 < n and breaks[j + 1] <= t0:
            j += 1
        c0 = t0
        while True:
            c1 = min(t1, breaks[j + 1]) if j + 1 < n else t1
            uk = u[max(j, 0)]
            ak = a[0] if vel >= 0 else a[1]
            bk = b[0] if uk >= 0 else b[1]
            ramp, push = _phi(ak, c1 - c0)
            pos += ramp * vel + bk * uk * push
            vel += ak * ramp * vel + ramp * bk * uk
            if c1 >= t1:
                break
            c0, j = c1, j + 1
        z[k + 1] = pos
    return z


def _evenly_spaced(h: np.ndarray) -> bool:
    """Samples h apart all alike (to 1e-9 of it): the integrations can run as recursive filters."""
    return bool(len(h)) and bool(np.all(np.abs(h - h[0]) <= 1e-9 * h[0]))


def _switched(grow: tuple[float, float], ramp: tuple[float, float], gains: list[tuple[np.ndarray, np.ndarray]],
              z0: float, v0: float) -> np.ndarray:
    """z of a record integrated sample by sample as z' and z go: z'_{k+1} = grow z'_k + gv[k],
    z_{k+1} = z_k + ramp z'_k + gp[k], with (grow, ramp, (gv, gp)) of the mode z' has at the sample's
    start (0: z' >= 0, 1: z' < 0). Linear between switches of the mode: each stretch is one recursive
    filter (scipy's lfilter) and a sum, from where the mode last changed (a few times in a record)."""
    from scipy.signal import lfilter

    n = len(gains[0][0]) + 1
    z = np.empty(n)
    vel = np.empty(n)
    z[0], vel[0] = z0, v0
    k = 0
    while k < n - 1:
        mode = 0 if vel[k] >= 0 else 1
        gv, gp = gains[mode][0][k:], gains[mode][1][k:]
        v, _ = lfilter([1.0], [1.0, -grow[mode]], gv, zi=[grow[mode] * vel[k]])
        vel[k + 1:] = v
        z[k + 1:] = z[k] + np.cumsum(ramp[mode] * vel[k:-1] + gp)
        wrong = np.nonzero((vel[k + 1:-1] >= 0) != (mode == 0))[0]  # a later sample starts in the other mode
        if not len(wrong):
            break
        k = k + 1 + int(wrong[0])
    return z


def _delayed_uniform(h: float, u: np.ndarray, z0: float, v0: float, a: tuple[float, float],
                     b: tuple[float, float], tau: float) -> np.ndarray:
    """altitude_response's delay for samples h apart (the fits call it thousands of times): with
    tau = m h + f, sample k holds u[k - m - 1] for f s, then u[k - m]; both parts of a sample in the
    mode its start is in."""
    m = int(math.floor(tau / h + 1e-9))
    f = tau - m * h
    if f < 1e-9 * h:
        f = 0.0
    n = len(u)
    index = np.arange(n - 1)
    older, newer = (u[np.maximum(index - m - back, 0)] for back in (1, 0))  # each sample's two inputs
    older, newer = (np.where(x >= 0, b[0], b[1]) * x for x in (older, newer))  # b(sign u) u
    grow, ramp, gains = [], [], []
    for ak in a:
        ramp_f, push_f = _phi(ak, f)
        ramp_g, push_g = _phi(ak, h - f)
        ramp_h, _ = _phi(ak, h)
        grow.append(ak * ramp_h)
        ramp.append(ramp_h)
        gains.append(((ak * ramp_g + 1.0) * ramp_f * older + ramp_g * newer,
                      (push_f + ramp_g * ramp_f) * older + push_g * newer))
    return _switched(tuple(1.0 + g for g in grow), tuple(ramp), gains, z0, v0)


def altitude_response_lagged(t: np.ndarray, u: np.ndarray, z0: float, v0: float, a: tuple[float, float],
                             b: tuple[float, float], lag: float) -> np.ndarray:
    """(2.30) with the motors' first-order lag in place of the delay: z'' = a_sigma z' + b w,
    w' = (u - w)/lag, b by the sign of w, integrated exactly over each sample (u held; w from u[0]):
    w(s) = u + (w0 - u) e^{-s/lag}, and z, z' by the variation of constants."""
    from scipy.signal import lfilter

    t, u = np.asarray(t, float), np.asarray(u, float)
    h = np.diff(t)
    c = 1.0 / max(lag, 1e-6)
    decay = np.exp(-c * h)
    fade = (1.0 - decay) / c  # integral of e^{-cs} over each sample
    uniform = _evenly_spaced(h)
    if uniform:  # w_{k+1} = u_k + (w_k - u_k) decay: one filter
        w = np.concatenate([[u[0]], lfilter([1.0 - decay[0]], [1.0, -decay[0]], u[:-1], zi=[decay[0] * u[0]])[0]])
    else:
        w = np.empty(len(t))
        w[0] = u[0]
        for k in range(len(t) - 1):
            w[k + 1] = u[k] + (w[k] - u[k]) * decay[k]
    gap = w[:-1] - u[:-1]  # w - u at each sample's start, fading as e^{-cs}: its share through e^{a(h - s)}
    bk = np.where(w[:-1] >= 0, b[0], b[1])
    if not uniform:  # the sample-varying factors: the loop
        return _lagged_loop(h, u, z0, v0, a, bk, gap, c, decay, fade)
    grow, ramp, gains = [], [], []
    for ak in a:
        x = ak * h
        small = np.abs(x) < 1e-6
        with np.errstate(divide="ignore", invalid="ignore"):
            e = np.expm1(x)
            r = np.where(small, h * (1 + x / 2), e / ak)
            push = np.where(small, h * h * (0.5 + x / 6), (e - x) / (ak * ak))
        to_vel = (ak * r + 1.0 - decay) / (ak + c)  # (e^{ah} - e^{-ch})/(a + c)
        to_pos = (r - fade) / (ak + c)
        grow.append(1.0 + ak * r[0])
        ramp.append(r[0])
        gains.append((bk * (u[:-1] * r + gap * to_vel), bk * (u[:-1] * push + gap * to_pos)))
    return _switched(tuple(grow), tuple(ramp), gains, z0, v0)


def _lagged_loop(h, u, z0, v0, a, bk, gap, c, decay, fade) -> np.ndarray:
    """altitude_response_lagged for samples not evenly spaced, one at a time."""
    n = len(u)
    z = np.empty(n)
    z[0], pos, vel = z0, z0, v0
    for k in range(n - 1):
        ak = a[0] if vel >= 0 else a[1]
        ramp, push = _phi(ak, h[k])
        to_vel = (ak * ramp + 1.0 - decay[k]) / (ak + c)
        to_pos = (ramp - fade[k]) / (ak + c)
        pos += ramp * vel + bk[k] * (u[k] * push + gap[k] * to_pos)
        vel += ak * ramp * vel + bk[k] * (u[k] * ramp + gap[k] * to_vel)
        z[k + 1] = pos
    return z


def fit_altitude_step(t: np.ndarray, z: np.ndarray, u: np.ndarray, n: float,
                      other: tuple[float, float] | None = None, unfitted: float = 0.0, lag: bool = False) -> StepFit:
    """Fit one step by Levenberg-Marquardt (the thesis: MATLAB's nlinfit): a and b of the step's
    mode (z' and u of N's sign) and tau, with z and z' at the record's start: the record (a second
    before the step, in closed loop, then the step of N) against (2.30) driven by the commands it
    recorded. A step from rest is (2.31); a real blimp is never quite still when the step begins,
    and a free initial rate would trade against tau ((t - tau)^2 = t^2 - 2 tau t + ...), the
    recorded commands before the step do not. `other` = (a, b) of the opposite mode, for the part
    of the record in it (None: the same as the step's). The first `unfitted` s are integrated but
    not fitted: the commands from before the record act in them, through the delay. lag: the same
    with a first-order lag of the motors in place of the delay (tau its time constant)."""
    t = np.asarray(t, float) - float(t[0])
    z, u = np.asarray(z, float), np.asarray(u, float)
    if len(t) < 20 or n == 0:
        raise ValueError(f"a step fit needs a non-zero N and at least 20 samples (N = {n}, {len(t)} samples)")
    z0 = float(np.mean(z[:3]))
    v0 = float(np.polyfit(t[:50], z[:50], 1)[0]) if len(t) > 50 else 0.0
    b0 = 5e-4
    scale = np.array([0.01, 0.01, 0.1, b0, 0.1])  # z0, z'0, a, b, tau
    up = n > 0
    fitted = t >= unfitted

    def residual(p):
        z_0, v_0, a, b, tau = p * scale
        a_other, b_other = other if other is not None else (a, b)
        a_pair = (a, a_other) if up else (a_other, a)
        b_pair = (b, b_other) if up else (b_other, b)
        return (altitude_response(t, u, z_0, v_0, a_pair, b_pair, abs(tau), lag) - z)[fitted]

    # from several delays, each first held while the rest settles (from a poor a and b the free
    # delay runs off to 0), then free; the best
    fits = []
    for tau0 in TAU_STARTS:
        held = least_squares(lambda p: residual(np.append(p, tau0 / scale[4])), np.array([z0, v0, -0.05, b0]) / scale[:4],
                             method="lm", xtol=1e-8, ftol=1e-8, max_nfev=200)
        fits.append(least_squares(residual, np.append(held.x, tau0 / scale[4]), method="lm", xtol=1e-10,
                                  ftol=1e-10, max_nfev=600))
    fit = min(fits, key=lambda f: f.cost)
    z_0, v_0, a, b, tau = fit.x * scale
    sd, condition = fit_sd(fit.jac, fit.fun)
    sd = sd * scale
    return StepFit(float(n), float(a), float(b), float(abs(tau)), float(np.sqrt(np.mean(fit.fun**2))), len(t),
                   float(z_0), float(v_0), other, (float(sd[2]), float(sd[3]), float(sd[4])), condition, lag,
                   float(fit.fun @ fit.fun))


def step_model(fit: StepFit, t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The fitted (2.30) over a record (t, u): what a figure of the fit shows beside the measured z."""
    t = np.asarray(t, float) - float(t[0])
    a_other, b_other = fit.other if fit.other is not None else (fit.a, fit.b)
    a_pair = (fit.a, a_other) if fit.n > 0 else (a_other, fit.a)
    b_pair = (fit.b, b_other) if fit.n > 0 else (b_other, fit.b)
    return altitude_response(t, np.asarray(u, float), fit.z0, fit.v0, a_pair, b_pair, fit.tau, fit.lag)


@dataclass(frozen=True)
class LinearFit:
    value: float
    rms: float  # of the position residual (m or rad)
    samples: int
    sd: float = math.nan  # standard error of value (fit_sd)


def fit_decay(t: np.ndarray, *series: np.ndarray) -> tuple[LinearFit, list[np.ndarray]]:
    """a of y'' = a y' (2.6.2, free decay; several series, e.g. x and y, share a): Levenberg-Marquardt
    on y = y0 + y'0 (e^{at} - 1)/a, each series with its own y0 and y'0; and each series' fitted curve."""
    t = np.asarray(t, float) - float(t[0])
    ys = [np.asarray(y, float) for y in series]
    rates = [float((y[min(len(y) - 1, 20)] - y[0]) / max(t[min(len(t) - 1, 20)], 1e-6)) for y in ys]
    x0 = np.array([-0.1] + [v for y, r in zip(ys, rates) for v in (y[0], r)])

    def residual(p):
        ramp = _ramp(p[0], t)
        return np.concatenate([p[1 + 2 * i] + p[2 + 2 * i] * ramp - y for i, y in enumerate(ys)])

    fit = least_squares(residual, x0, method="lm", xtol=1e-12, ftol=1e-12, max_nfev=2000)
    sd, _ = fit_sd(fit.jac, fit.fun)
    curves = np.split(fit.fun, len(ys))
    return (LinearFit(float(fit.x[0]), float(np.sqrt(np.mean(fit.fun**2))), len(fit.fun), float(sd[0])),
            [y + c for y, c in zip(ys, curves)])


def fit_gain(t: np.ndarray, a: float, command: float,
             pairs: list[tuple[np.ndarray, float]]) -> tuple[LinearFit, list[np.ndarray]]:
    """b of y'' = c b command + a y' at a constant command from the record's start, for each (y, c)
    pair (2.6.2: (x, cos psi) and (y, sin psi) for b(sign u); (psi, -1) for b_psi in the world frame,
    where a positive spin turns clockwise): linear least squares on y = y0 + y'0 (e^{at} - 1)/a +
    c b command (e^{at} - 1 - at)/a^2, each series with its own y0 and y'0; and each series' fitted curve."""
    t = np.asarray(t, float) - float(t[0])
    ramp = _ramp(a, t)
    push = step_response(t, 0.0, 1.0, a, 1.0, 0.0)  # (e^{at} - 1 - at)/a^2
    columns, target = [], []
    for i, (y, c) in enumerate(pairs):
        block = np.zeros((len(t), 1 + 2 * len(pairs)))
        block[:, 0] = c * command * push
        block[:, 1 + 2 * i] = 1.0
        block[:, 2 + 2 * i] = ramp
        columns.append(block)
        target.append(np.asarray(y, float))
    A, y = np.vstack(columns), np.concatenate(target)
    if not np.any(A[:, 0]):
        raise ValueError("a gain fit needs a non-zero command (and, for b, a heading that projects on x or y)")
    p, *_ = np.linalg.lstsq(A, y, rcond=None)
    sd, _ = fit_sd(A, A @ p - y)  # linear: the Jacobian is A
    return (LinearFit(float(p[0]), float(np.sqrt(np.mean((A @ p - y) ** 2))), len(y), float(sd[0])),
            np.split(A @ p, len(pairs)))


def fit_sway(t: np.ndarray, x: np.ndarray, y: np.ndarray, psi: np.ndarray,
             a_x: float) -> tuple[LinearFit, list[np.ndarray]]:
    """a_y of (2.32)'s sway, v'' = a_y v' (the hull held near one heading, no thrust): the hull's surge
    u0 e^{a_x t} (a_x of the free decays) and sway v0 e^{a_y t}, carried into the world by the measured
    heading psi(t), integrated: p0 + int R(psi) (u, v) dt. Levenberg-Marquardt for a_y, x0, y0, u0, v0;
    and the x and y curves. (The hull's turn is not in it: what a turn does to the speed through the
    apparent masses, m'_x != m'_y, is not in (2.32); the runs fit from when the heading is held.)"""
    t = np.asarray(t, float) - float(t[0])
    x, y = np.asarray(x, float), np.asarray(y, float)
    c, s = np.cos(np.asarray(psi, float)), np.sin(np.asarray(psi, float))
    dt = np.diff(t)
    k = min(len(t) - 1, 20)
    vx, vy = (x[k] - x[0]) / max(t[k], 1e-6), (y[k] - y[0]) / max(t[k], 1e-6)

    def integral(rate):  # of rate over t from 0, by trapezoids
        return np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * dt)])

    def residual(p):
        a_y, x0, y0, u0, v0 = p
        surge, sway = u0 * np.exp(a_x * t), v0 * np.exp(a_y * t)
        return np.concatenate([x0 + integral(c * surge - s * sway) - x, y0 + integral(s * surge + c * sway) - y])

    start = np.array([a_x, x[0], y[0], c[0] * vx + s[0] * vy, -s[0] * vx + c[0] * vy])
    fit = least_squares(residual, start, method="lm", xtol=1e-12, ftol=1e-12, max_nfev=2000)
    sd, _ = fit_sd(fit.jac, fit.fun)
    curves = np.split(fit.fun, 2)
    return (LinearFit(float(fit.x[0]), float(np.sqrt(np.mean(fit.fun**2))), len(fit.fun), float(sd[0])),
            [x + curves[0], y + curves[1]])


SWAY_HELD = 0.15  # rad: a sway run's decay is fitted from when the heading is this close to the one held


def mean_interval(values: list[float], sds: list[float]) -> float:
    """The standard error of the mean of several fits of one parameter: the larger of what their own
    errors give (sqrt(sum sd^2) / n) and what their scatter says (std / sqrt n): runs that disagree
    by more than each fit's error say the model leaves something out."""
    n = len(values)
    own = math.sqrt(sum(sd * sd for sd in sds)) / n
    scatter = float(np.std(values, ddof=1)) / math.sqrt(n) if n > 1 else math.inf
    return max(own, scatter)


def spread(values: list[float]) -> float:
    """Relative spread (max - min) / |mean| across runs, as the thesis shows in Tables 2.3 and 2.4."""
    mean = sum(values) / len(values)
    return (max(values) - min(values)) / abs(mean) if mean else math.inf


# ---------------------------------------------------------------- from experiment records

# s of closed-loop record kept before each step (where the blimp was going when it began), of which
# the last FITTED_BEFORE are fitted: the commands of the rest act in them through the delay
BEFORE, FITTED_BEFORE = 2.0, 1.0


@dataclass(frozen=True)
class RecordedRun:
    """One run of an experiment record: its rows, and the rows of the second before it."""

    kind: str
    value: float
    rows: list[dict]
    before: list[dict]


def recorded_runs(rows: list[dict], kind: str) -> list[RecordedRun]:
    """The runs of `kind` in a record (blimp_core/analysis/experiments.py COLUMNS), in order, each with the
    BEFORE s of rows that precede it."""
    runs, by_index = [], {}
    for i, row in enumerate(rows):
        if row["run"] >= 0 and row["kind"] == kind:
            by_index.setdefault(row["run"], []).append(i)
    for index, positions in sorted(by_index.items()):
        first = positions[0]
        before = [r for r in rows[max(0, first - 1000):first] if rows[first]["t"] - r["t"] <= BEFORE]
        runs.append(RecordedRun(kind, rows[first]["value"], [rows[i] for i in positions], before))
    return runs


def column(rows: list[dict], name: str) -> np.ndarray:
    return np.array([float(r[name]) for r in rows])


@dataclass(frozen=True)
class AltitudeResult:
    """Table 2.1 from the steps: a for z' >= 0 and < 0, b for u_z >= 0 and < 0, the delay."""

    a_up: float
    a_down: float
    b_pos: float
    b_neg: float
    tau: float
    fits: tuple[StepFit, ...]
    held_out: tuple = ()  # held_out_predictions of the record, when asked for (blimp identify)
    lag: bool = False  # tau is the motors' first-order lag (the structure the steps support), not a delay
    costs: tuple[float, float] = (math.nan, math.nan)  # m^2 over every step: the delay's and the lag's fits

    def lag_evidence(self) -> float:
        """How much better the lag structure explains the steps than the delay (negative: worse), in units
        of the residual variance: (cost_delay - cost_lag) / s^2, with s^2 the better fit's cost per degree
        of freedom. Both have as many parameters, so this is the difference of their AIC (2 x the log
        likelihood ratio for Gaussian noise): beyond LAG_EVIDENCE the data support one structure."""
        samples = sum(f.cost / f.rms**2 for f in self.fits if f.rms > 0)
        s2 = min(self.costs) / max(samples - 5 * len(self.fits), 1)
        return (self.costs[0] - self.costs[1]) / s2

    def structure(self) -> str:
        """What the steps say of the motors: a lag, a delay, or that they cannot tell the two apart."""
        evidence = self.lag_evidence()
        if math.isnan(evidence):
            return "delay (2.30; the lag structure was not fitted)"
        rms = [math.sqrt(c / sum(f.cost / f.rms**2 for f in self.fits)) for c in self.costs]
        if abs(evidence) <= LAG_EVIDENCE:
            return (f"a delay and a lag fit alike (rms {1000 * rms[0]:.3f} and {1000 * rms[1]:.3f} mm, evidence "
                    f"{evidence:+.0f}, |.| <= {LAG_EVIDENCE:g}): the delay of (2.30) kept")
        better = "a first-order motor lag" if evidence > 0 else "a pure delay"
        return (f"{better} (rms {1000 * rms[1 if evidence > 0 else 0]:.3f} mm against {1000 * rms[0 if evidence > 0 else 1]:.3f}"
                f" mm for the other structure; evidence {evidence:+.0f}, beyond {LAG_EVIDENCE:g})")

    def intervals(self) -> dict[str, float]:
        """Half-widths of the 95 % intervals (1.96 standard errors, mean_interval) of a_up, a_down, b_pos,
        b_neg and tau."""
        up, down = [f for f in self.fits if f.n > 0], [f for f in self.fits if f.n < 0]
        return {name: 1.96 * mean_interval([getattr(f, attr) for f in fits], [f.sd[i] for f in fits])
                for name, attr, i, fits in (("a_up", "a", 0, up), ("a_down", "a", 0, down), ("b_pos", "b", 1, up),
                                            ("b_neg", "b", 1, down), ("tau", "tau", 2, self.fits))}

    def model_table(self, u_max: int, period: float) -> dict:
        """[altitude] of a parameter file, in the sigma order of blimp_core/models/params.py; the delay to
        a whole number of control periods (the predictor of (3.24) runs on those)."""
        return {"a": [self.a_up, self.a_down, self.a_up, self.a_down],
                "b": [self.b_pos, self.b_pos, self.b_neg, self.b_neg],
                "tau_nom": round(round(self.tau / period) * period, 9), "u_max": u_max}


def altitude_segments(rows: list[dict]) -> list[tuple[float, list[dict]]]:
    """Each altitude step of a record as (N, its rows with the BEFORE s that precede it)."""
    segments = [(run.value, run.before + run.rows) for run in recorded_runs(rows, "altitude")]
    if not any(n > 0 for n, _ in segments) or not any(n < 0 for n, _ in segments):
        raise ValueError(f"the altitude fit needs steps of both signs (got N = {[n for n, _ in segments]})")
    return segments


LAG_EVIDENCE = 10.0  # AIC difference beyond which the steps tell a motor lag from a delay


def table_2_1(fits: list[StepFit]) -> AltitudeResult:
    """The step fits averaged by sign as the thesis does; the delay weighted by N^2 (a big step shows
    where the delay ends far more sharply)."""
    mean = lambda xs: float(sum(xs) / len(xs))  # noqa: E731
    up, down = [f for f in fits if f.n > 0], [f for f in fits if f.n < 0]
    tau = sum(f.n**2 * f.tau for f in fits) / sum(f.n**2 for f in fits)
    return AltitudeResult(mean([f.a for f in up]), mean([f.a for f in down]), mean([f.b for f in up]),
                          mean([f.b for f in down]), float(tau), tuple(fits), lag=all(f.lag for f in fits))


def identify_altitude(rows: list[dict]) -> AltitudeResult:
    """Every step of the record fitted (fit_altitude_step), then Table 2.1 (table_2_1); with both
    structures of the motors, a delay (2.30) and a first-order lag: the lag's result where the steps
    support it (AltitudeResult.lag_evidence beyond LAG_EVIDENCE), else the delay's, as the thesis."""
    segments = altitude_segments(rows)

    def fit_all(other_of, lag):
        return [fit_altitude_step(column(seg, "t"), column(seg, "z"), column(seg, "u_z"), n, other_of(n),
                                  unfitted=BEFORE - FITTED_BEFORE, lag=lag) for n, seg in segments]

    def two_passes(lag):  # the second time the part of each record in the other mode (the closed-loop
        # second before a step often moves the other way) is driven by that mode's values from the first
        first = table_2_1(fit_all(lambda n: None, lag))
        return table_2_1(fit_all(lambda n: (first.a_down, first.b_neg) if n > 0 else (first.a_up, first.b_pos), lag))

    delay, lagged = two_passes(False), two_passes(True)
    costs = (sum(f.cost for f in delay.fits), sum(f.cost for f in lagged.fits))
    delay = replace(delay, costs=costs)
    return replace(lagged, costs=costs) if delay.lag_evidence() > LAG_EVIDENCE else delay


def held_out_predictions(rows: list[dict], result: AltitudeResult) -> list[tuple[float, list[dict], np.ndarray | None]]:
    """Cross-validation: each step as (N, its rows, its z predicted by Table 2.1 from the *other* steps:
    (2.30) driven by its recorded commands, from the z and z' that model fits to the BEFORE s before
    the step); None where no other step of its sign is left to predict it with. (A start rate taken from
    half a second of 1 mm noise alone is off by ~5 mm/s: 5 cm after a 14 s step.)"""
    out = []
    for k, (n, seg) in enumerate(altitude_segments(rows)):
        others = [f for i, f in enumerate(result.fits) if i != k]
        if not any(f.n * n > 0 for f in others):
            out.append((n, seg, None))
            continue
        model = table_2_1(others)
        t, z, u = column(seg, "t"), column(seg, "z"), column(seg, "u_z")
        t = t - t[0]
        before = t < BEFORE - 1e-9

        def predicted(start):
            return altitude_response(t, u, start[0], start[1], (model.a_up, model.a_down), (model.b_pos, model.b_neg),
                                     model.tau, result.lag)

        v0 = float(np.polyfit(t[:50], z[:50], 1)[0]) if len(t) > 50 else 0.0
        start = least_squares(lambda p: (predicted(p) - z)[before], np.array([float(np.mean(z[:3])), v0]),
                              method="lm").x
        out.append((n, seg, predicted(start)))
    return out


def held_out_errors(predictions: list[tuple[float, list[dict], np.ndarray | None]]) -> list[tuple[float, float | None]]:
    """(N, rms in m of its held-out prediction over the part a fit uses, or None) per step."""
    out = []
    for n, seg, predicted in predictions:
        t, z = column(seg, "t"), column(seg, "z")
        used = t - t[0] >= BEFORE - FITTED_BEFORE
        out.append((n, None if predicted is None else float(np.sqrt(np.mean((predicted - z)[used] ** 2)))))
    return out


@dataclass(frozen=True)
class GainFit:
    value: float  # the command of the run
    gain: LinearFit


@dataclass(frozen=True)
class RunCurves:
    """What one run's fit was made on and what it gives back: the series of `names` measured and
    their model curves over t (the figures draw these, they do not fit again)."""

    run: RecordedRun
    decay: bool  # a free decay (fit: a), else a constant run (fit: b)
    t: np.ndarray
    names: tuple[str, ...]
    measured: tuple[np.ndarray, ...]
    model: tuple[np.ndarray, ...]
    fit: LinearFit
    factors: tuple[float, ...] = ()  # a constant run's c of each series (fit_gain)
    heading: np.ndarray | None = None  # a sideways run's measured heading (fit_sway)


@dataclass(frozen=True)
class PlanarResult:
    """(2.32) from the forward experiment: a_x = a_y and b(sign u); or (2.33) from the spin one."""

    a: float
    b_pos: float
    b_neg: float
    decays: tuple[LinearFit, ...]
    gains: tuple[GainFit, ...]
    curves: tuple[RunCurves, ...] = ()  # every fitted run, in the record's order
    sways: tuple[LinearFit, ...] = ()  # a_y from each sideways run (forward records with sway runs)
    held_out: tuple = ()  # held_out_planar of the result, when asked for (blimp identify)

    def intervals(self) -> dict[str, float]:
        """Half-widths of the 95 % intervals (mean_interval) of a, a_y (with sideways runs), b_pos and b_neg."""
        def half(fits: list[LinearFit]) -> float:
            return 1.96 * mean_interval([f.value for f in fits], [f.sd for f in fits])

        out = {"a": half(list(self.decays)), "b_pos": half([g.gain for g in self.gains if g.value > 0]),
               "b_neg": half([g.gain for g in self.gains if g.value < 0])}
        if self.sways:
            out["a_y"] = half(list(self.sways))
        return out

    @property
    def a_y(self) -> float | None:
        """The sway's a_y, the sideways runs averaged; None without them (then a_y = a_x, as the thesis)."""
        return float(np.mean([f.value for f in self.sways])) if self.sways else None


def identify_planar(rows: list[dict], kind: str = "forward") -> PlanarResult:
    """forward: a from the free decays (x and y), then b(sign u) from the constant-u runs with the
    heading they started on; spin: a_psi from the free spin decays, b_psi from the constant-v runs
    (b_pos and b_neg then say how close the two signs are, Table 2.4)."""
    runs = recorded_runs(rows, kind)
    decays, gains, curves = [], [], {}
    for i, run in enumerate(runs):
        coast = [r for r in run.rows if r["phase"] == "coast"]
        if len(coast) > 100:
            t, names = column(coast, "t"), ("x", "y") if kind == "forward" else ("psi",)
            measured = tuple(column(coast, n) for n in names)
            fit, model = fit_decay(t, *measured)
            decays.append(fit)
            curves[i] = RunCurves(run, True, t, names, measured, tuple(model), fit)
    if not decays:
        raise ValueError(f"the {kind} fit needs a free decay (a run with a coast) in the record")
    a = float(sum(d.value for d in decays) / len(decays))
    for i, run in enumerate(runs):
        if any(r["phase"] == "coast" for r in run.rows):
            continue
        t, psi = column(run.rows, "t"), column(run.rows, "psi")
        if kind == "forward":
            heading = float(np.mean(psi[:20]))
            names, factors = ("x", "y"), (math.cos(heading), math.sin(heading))
        else:
            names, factors = ("psi",), (-1.0,)  # world frame: a positive spin turns clockwise
        measured = tuple(column(run.rows, n) for n in names)
        fit, model = fit_gain(t, a, run.value, list(zip(measured, factors)))
        gains.append(GainFit(run.value, fit))
        curves[i] = RunCurves(run, False, t, names, measured, tuple(model), fit, factors)
    pos = [g.gain.value for g in gains if g.value > 0]
    neg = [g.gain.value for g in gains if g.value < 0]
    if not pos or not neg:
        raise ValueError(f"the {kind} fit needs constant runs of both signs (got {[g.value for g in gains]})")
    sways = []
    if kind == "forward":
        for run in recorded_runs(rows, "sway"):
            coast = [r for r in run.rows if r["phase"] == "coast"]
            if len(coast) < 200:
                continue  # cut short by a wall
            held = float(np.mean(column(coast[-100:], "psi")))
            start = next(i for i, r in enumerate(coast) if abs(r["psi"] - held) < SWAY_HELD)
            part = coast[start:]
            if len(part) < 200:
                continue
            t = column(part, "t")
            measured = (column(part, "x"), column(part, "y"))
            heading = column(part, "psi")
            fit, model = fit_sway(t, *measured, heading, a)
            sways.append(fit)
            curves[len(runs) + len(sways)] = RunCurves(run, True, t, ("x", "y"), measured, tuple(model), fit,
                                                       heading=heading)
    return PlanarResult(a, float(np.mean(pos)), float(np.mean(neg)), tuple(decays), tuple(gains),
                        tuple(curves[i] for i in sorted(curves)), tuple(sways))


def held_out_planar(result: PlanarResult) -> list[float | None]:
    """Cross-validation of the planar fits: each run of result.curves predicted with the parameter the
    *other* runs of its kind gave (a free decay with the others' a, a constant run with the b of the
    others of its sign, a sideways run with the other's a_y), only its initial position and rate fitted;
    the rms of the prediction (m or rad) per run, None where no other run is left to predict it with."""
    def others(c, same) -> list[float]:
        return [d.fit.value for d in result.curves if d is not c and same(d)]

    def rest_fitted(columns: list[np.ndarray], targets: list[np.ndarray]) -> float:
        """rms of the targets less the best sum of each series' own columns (its start and rate)."""
        out = []
        for cols, y in zip(columns, targets):
            A = np.column_stack(cols)
            p, *_ = np.linalg.lstsq(A, y, rcond=None)
            out.append(A @ p - y)
        return float(np.sqrt(np.mean(np.concatenate(out) ** 2)))

    errors = []
    for c in result.curves:
        t = c.t - c.t[0]
        ones = np.ones_like(t)
        if c.run.kind == "sway":
            values = others(c, lambda d: d.run.kind == "sway")
            if not values:
                errors.append(None)
                continue
            a_y = float(np.mean(values))
            cs, sn = np.cos(c.heading), np.sin(c.heading)
            dt = np.diff(t)

            def integral(rate):
                return np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * dt)])

            surge, sway = np.exp(result.a * t), np.exp(a_y * t)
            zeros = np.zeros_like(t)
            A = np.vstack([np.column_stack([ones, zeros, integral(cs * surge), integral(-sn * sway)]),
                           np.column_stack([zeros, ones, integral(sn * surge), integral(cs * sway)])])
            errors.append(rest_fitted([[A[:, k] for k in range(4)]], [np.concatenate(c.measured)]))
        elif c.decay:
            values = others(c, lambda d: d.decay and d.run.kind != "sway")
            if not values:
                errors.append(None)
                continue
            ramp = _ramp(float(np.mean(values)), t)
            errors.append(rest_fitted([[ones, ramp]] * len(c.measured), list(c.measured)))
        else:
            values = others(c, lambda d: not d.decay and d.run.value * c.run.value > 0)
            if not values:
                errors.append(None)
                continue
            b, push, ramp = float(np.mean(values)), step_response(t, 0.0, 1.0, result.a, 1.0, 0.0), _ramp(result.a, t)
            errors.append(rest_fitted([[ones, ramp]] * len(c.measured),
                                      [y - f * b * c.run.value * push for y, f in zip(c.measured, c.factors)]))
    return errors
