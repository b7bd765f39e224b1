"""Planar identification of thesis 2.6.2 from experiment records, with a_x = a_y: the free decay
y'' = a y' gives a, runs at constant u give b(sign u) from x'' = cos(psi) b u + a x' (and y with
sin psi), a free spin gives a_psi, spins at constant v give b_psi, each fitted through its solution
(blimp_core/analysis/identify.py says why, and fits the altitude)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from blimp_core.analysis.altitude_step import rate_ramp, step_response
from blimp_core.analysis.identify import LinearFit, RecordedRun, SWAY_HELD, column, fit_decay, fit_gain, fit_sway, \
    mean_interval, recorded_runs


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
            ramp = rate_ramp(float(np.mean(values)), t)
            errors.append(rest_fitted([[ones, ramp]] * len(c.measured), list(c.measured)))
        else:
            values = others(c, lambda d: not d.decay and d.run.value * c.run.value > 0)
            if not values:
                errors.append(None)
                continue
            b, push, ramp = float(np.mean(values)), step_response(t, 0.0, 1.0, result.a, 1.0, 0.0), rate_ramp(result.a, t)
            errors.append(rest_fitted([[ones, ramp]] * len(c.measured),
                                      [y - f * b * c.run.value * push for y, f in zip(c.measured, c.factors)]))
    return errors
