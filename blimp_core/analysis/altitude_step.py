"""The altitude's step response and its fit (thesis 2.6.1): the step response (2.31) of the simplified
altitude model, with its delay tau, the motors' lag and the switch of a_z and b_z at the sign of z' and
u_z, fitted to one step of N by Levenberg-Marquardt (the thesis used MATLAB's nlinfit, the same
algorithm), tau fitted with a_z and b_z instead of read off by hand; the standard deviations of the
fitted values from the Jacobian (fit_sd)."""

from __future__ import annotations

import math
from dataclasses import dataclass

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


def rate_ramp(a: float, t: np.ndarray) -> np.ndarray:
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
