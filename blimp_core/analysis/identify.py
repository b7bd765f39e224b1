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

The planar fits are blimp_core/analysis/identify_planar.py.

The step response and its fit: blimp_core/analysis/altitude_step.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from blimp_core.analysis.altitude_step import StepFit, rate_ramp, altitude_response, fit_altitude_step, fit_sd, \
    step_response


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
        ramp = rate_ramp(p[0], t)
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
    ramp = rate_ramp(a, t)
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
