"""`blimp identify altitude|planar|yaw RUN_DIR... [-o params.toml] [--plots DIR]`: the fits of
blimp_core/analysis/identify.py on the experiment.csv of `blimp experiment` runs (simulated or real), written
as a parameter file the controllers load directly ([vehicle] params_file), with the fit quality in
its [fit] table, and a figure per fit (measured vs model, as thesis Figure 2.7)."""

from __future__ import annotations

import csv
import json
import tomllib
from dataclasses import replace
from pathlib import Path

from apps.cli.common import CliError
from blimp_core.bus import rundir
from blimp_core.analysis.experiments import COLUMNS
from blimp_core.analysis.figures import NoMatplotlib, pyplot
from blimp_core.analysis.identify import BEFORE, held_out_errors, held_out_predictions, identify_altitude, spread
from blimp_core.analysis.altitude_step import step_model
from blimp_core.analysis.identify_planar import held_out_planar, identify_planar

EXPERIMENT_OF = {"altitude": "altitude-steps", "planar": "forward", "yaw": "spin"}


class IdentifyError(ValueError):
    pass


def read_record(run_dir: Path, offset: int) -> tuple[list[dict], dict]:
    """experiment.csv as rows (numbers parsed; run ids moved by `offset` so several runs do not mix)."""
    path = run_dir / rundir.EXPERIMENT_ROWS
    if not path.exists():
        raise IdentifyError(f"{run_dir}: no experiment.csv (make one with: blimp experiment ... --out {run_dir})")
    plan = run_dir / rundir.EXPERIMENT_PLAN
    meta = json.loads(plan.read_text()) if plan.exists() else {}
    rows = []
    with open(path) as f:
        reader = csv.DictReader(f)
        if reader.fieldnames != list(COLUMNS):
            raise IdentifyError(f"{path}: expected the columns {', '.join(COLUMNS)}, got {reader.fieldnames}")
        for line, raw in enumerate(reader, start=2):
            try:
                row = {k: (raw[k] if k in ("phase", "kind") else float(raw[k])) for k in COLUMNS}
            except (TypeError, ValueError):
                raise IdentifyError(f"{path}:{line}: a value that is not a number") from None
            row["run"] = int(row["run"]) + offset if row["run"] >= 0 else -1
            rows.append(row)
    return rows, meta


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, str):
        return json.dumps(value)
    return repr(float(value)) if isinstance(value, float) else str(value)


WRITTEN = ("altitude", "planar", "gains", "fit")  # a controllers' parameter file's tables ([vehicle] params_file)


def write_params(path: Path, tables: dict[str, dict]) -> None:
    """Merge `tables` into the parameter file at `path` (kept: what other fits wrote). A file with other
    tables (a simulated blimp's [physical]) is refused, naming them: rewritten, they would be lost."""
    try:
        existing = tomllib.loads(path.read_text()) if path.exists() else {}
    except tomllib.TOMLDecodeError as err:
        raise IdentifyError(f"{path}: not TOML ({err}); write the fit to a new file") from None
    others = [name for name in existing if name not in WRITTEN or not isinstance(existing[name], dict)]
    if others:
        raise IdentifyError(f"{path}: has {', '.join(f'[{n}]' for n in others)}, which a controllers' parameter file "
                            "does not hold (a simulated blimp's [physical] goes in [sim] plant_params); write the "
                            "fit to another file")
    for name, table in tables.items():
        existing.setdefault(name, {}).update(table)
    lines = ["# identified by blimp identify (thesis 2.6); load it with [vehicle] params_file", ""]
    for name in WRITTEN:
        if name in existing:
            lines.append(f"[{name}]")
            lines += [f"{k} = {toml_value(v)}" for k, v in existing[name].items()]
            lines.append("")
    path.write_text("\n".join(lines))


def identify(kind: str, run_dirs: list[str], out: str | None, plots: str | None) -> int:
    try:
        rows, metas = [], []
        for i, d in enumerate(run_dirs):
            r, meta = read_record(Path(d), 1000 * i)
            rows += r
            metas.append(meta)
        tables, report, result = fit(kind, rows, metas)
    except (IdentifyError, ValueError) as err:
        raise CliError(str(err), 1) from None
    print(report)
    if out:
        try:
            write_params(Path(out), tables)
        except IdentifyError as err:
            raise CliError(str(err), 1) from None
        print(f"written: {out} (fly it with --set vehicle.params_file=\"{out}\")")
    if plots:
        made = plot(kind, rows, result, Path(plots))
        print(f"figures: {', '.join(str(p) for p in made)}" if made else "figures: matplotlib is not installed "
              "(pip install -e \".[plot]\")")
    return 0


def fit(kind: str, rows: list[dict], metas: list[dict]) -> tuple[dict[str, dict], str, object]:
    """The parameter-file tables for `kind`, a report of the fits, and the fits (for the figures)."""
    expected = EXPERIMENT_OF[kind]
    for meta in metas:
        if meta.get("kind") not in (None, expected):
            raise IdentifyError(f"identify {kind} needs `blimp experiment {expected}` runs, got a {meta['kind']} run")
    model = metas[0].get("model", "v2") if metas else "v2"
    if kind == "altitude":
        r = identify_altitude(rows)
        u_max = int(metas[0].get("u_max", 1000)) if metas else 1000
        period = float(metas[0].get("period", 0.01)) if metas else 0.01
        quality = {"altitude_runs": len(r.fits), "altitude_rms_m": max(f.rms for f in r.fits), "tau_fitted_s": r.tau,
                   "motors": "lag" if r.lag else "delay", "lag_evidence": round(r.lag_evidence(), 1),
                   "altitude_b_spread": max(spread([f.b for f in r.fits if f.n > 0]),
                                            spread([f.b for f in r.fits if f.n < 0]))}
        what = "lag" if r.lag else "tau"
        lines = [f"  N = {f.n:+6.0f}: a = {f.a:+.5f} +- {1.96 * f.sd[0]:.5f} 1/s, b = {f.b:.4e} +- {1.96 * f.sd[1]:.1e} "
                 f"m/s^2, {what} = {f.tau:.3f} +- {1.96 * f.sd[2]:.3f} s, rms {1000 * f.rms:.2f} mm ({f.samples} samples, "
                 f"condition {f.condition:.0f})" for f in r.fits]
        r = replace(r, held_out=tuple(held_out_predictions(rows, r)))  # once: the report's errors, the figure
        held_out = held_out_errors(r.held_out)
        predicted = [e for _, e in held_out if e is not None]
        if predicted:
            quality["altitude_heldout_rms_m"] = max(predicted)
        lines += ["  held out (each step predicted by the others' Table 2.1): " + ", ".join(
            f"N = {n:+.0f}: {'-' if e is None else f'{1000 * e:.1f} mm'}" for n, e in held_out)]
        half = r.intervals()
        values = {"a_up": r.a_up, "a_down": r.a_down, "b_pos": r.b_pos, "b_neg": r.b_neg, "tau": r.tau}
        quality.update({f"{name}_95": half[name] for name in half})
        table = [f"  {name:6} = {value:+.5g} +- {half[name]:.2g} (95 %)" for name, value in values.items()]
        structure = [f"  the motors: {r.structure()}" + (
            f"; tau_nom = the lag rounded to the control period (a lag delays a step's response by about its "
            f"time constant), [planar] motor_lag = {r.tau:.3f} s (the same motors)" if r.lag else "")]
        report = "\n".join([f"altitude (2.31), {len(r.fits)} steps (+-: 95 % intervals from each fit's Jacobian):"]
                           + lines + ["  Table 2.1 (the steps averaged by sign; +-: the larger of the fits' own "
                                      "errors and their scatter):"] + table + structure
                           + poorly_determined(values, half, r, period))
        tables = {"altitude": {"base": model, **r.model_table(u_max, period)}, "fit": quality}
        if r.lag:  # what the planar filters allow for (PlanarModel.motor_lag); the forward runs do not tell it
            tables["planar"] = {"base": model, "motor_lag": round(r.tau, 4)}
        return tables, report, r
    r = identify_planar(rows, "forward" if kind == "planar" else "spin")
    r = replace(r, held_out=tuple(held_out_planar(r)))  # once: the report's errors, the page's table
    held = r.held_out
    unit = "mm" if kind == "planar" else "mrad"  # of the errors, x 1000
    held_line = ("  held out (each run predicted with the parameter the others gave, its start fitted): " + ", ".join(
        f"{c.run.kind} {c.run.value:+.0f}{' decay' if c.decay else ''}: {'-' if e is None else f'{1000 * e:.2f} {unit}'}"
        for c, e in zip(r.curves, held)))
    gains = "\n".join(f"  {'u' if kind == 'planar' else 'v'} = {g.value:+6.0f}: {g.gain.value:.4e} +- "
                      f"{1.96 * g.gain.sd:.1e} (rms {1000 * g.gain.rms:.2f} {'mm' if kind == 'planar' else 'mrad'})"
                      for g in r.gains)
    decays = ", ".join(f"{d.value:+.4f} +- {1.96 * d.sd:.4f}" for d in r.decays)
    if kind == "planar":
        a_y = r.a if r.a_y is None else r.a_y
        table = {"base": "v2", "a_x": r.a, "a_y": a_y, "b_pos": r.b_pos, "b_neg": r.b_neg}
        if r.a_y is None:
            sway = ("a_y = a_x: no sideways runs in the record (an older forward experiment; blimp experiment forward "
                    "now ends with two)")
        else:
            sway = (f"a_y = {a_y:+.4f} +- {r.intervals()['a_y']:.4f} 1/s from {len(r.sways)} sideways runs "
                    f"({', '.join(f'{f.value:+.4f} +- {1.96 * f.sd:.4f}' for f in r.sways)})")
        report = (f"planar (2.32): a_x = {r.a:+.4f} 1/s (decays {decays}); {sway}; b(u >= 0) = {r.b_pos:.4e}, "
                  f"b(u < 0) = {r.b_neg:.4e} m/s^2 per unit\n{gains}\n{held_line}")
        quality = {"planar_runs": len(r.gains), "planar_b_spread": max(
            spread([g.gain.value for g in r.gains if g.value > 0]), spread([g.gain.value for g in r.gains if g.value < 0]))}
    else:
        b_psi = (r.b_pos + r.b_neg) / 2  # the two signs averaged, as (2.33)
        table = {"base": "v2", "a_psi": r.a, "b_psi": b_psi}
        report = (f"yaw (2.33): a_psi = {r.a:+.4f} 1/s (decays {decays}); b_psi = {b_psi:.4e} rad/s^2 per unit "
                  f"(v > 0: {r.b_pos:.4e}, v < 0: {r.b_neg:.4e})\n{gains}\n{held_line}")
        quality = {"yaw_runs": len(r.gains), "yaw_b_spread": spread([g.gain.value for g in r.gains])}
    predicted = [e for e in held if e is not None]
    if predicted:
        quality[f"{kind}_heldout_rms_{'m' if kind == 'planar' else 'rad'}"] = max(predicted)
    return {"planar": table, "fit": quality}, report, r


def summary_tables(kind: str, r) -> list[tuple[str, tuple[str, ...], list[tuple]]]:
    """The fits of fit() as tables (caption, header, rows) for the report page: the parameters with
    their 95 % intervals (Figure 2.7 and Table 2.1 of the thesis, with what they did not print), then
    each run's own fit and its held-out error."""
    if kind == "altitude":
        half = r.intervals()
        what = "lag" if r.lag else "tau"
        params = [("a (z' >= 0)", r.a_up, half["a_up"], "1/s"), ("a (z' < 0)", r.a_down, half["a_down"], "1/s"),
                  ("b (u >= 0)", r.b_pos, half["b_pos"], "m/s^2 per unit"),
                  ("b (u < 0)", r.b_neg, half["b_neg"], "m/s^2 per unit"),
                  (f"{what} ({'first-order motor lag' if r.lag else 'delay'})", r.tau, half["tau"], "s")]
        held = dict(enumerate(held_out_errors(r.held_out))) if r.held_out else {}
        runs = [(f"{f.n:+.0f}", f"{f.a:+.5f} +- {1.96 * f.sd[0]:.5f}", f"{f.b:.4e} +- {1.96 * f.sd[1]:.1e}",
                 f"{f.tau:.3f} +- {1.96 * f.sd[2]:.3f}", f"{1000 * f.rms:.2f}",
                 "-" if held.get(i, (0, None))[1] is None else f"{1000 * held[i][1]:.2f}") for i, f in enumerate(r.fits)]
        return [("Table 2.1, identified (+-: 95 % interval; the larger of the steps' own errors and their scatter)",
                 ("parameter", "value", "+- 95 %", "unit"), [(n, f"{v:+.5g}", f"{h:.2g}", u) for n, v, h, u in params]),
                ("Each step: its own fit (2.30) and its prediction by the other steps (cross-validation)",
                 ("N", "a (1/s)", "b (m/s^2)", f"{what} (s)", "fit rms (mm)", "held out rms (mm)"), runs)]
    unit = "mm" if kind == "planar" else "mrad"  # of the errors, x 1000
    held = r.held_out or (None,) * len(r.curves)
    half = r.intervals()
    if kind == "planar":
        params = [("a_x", r.a, half["a"], "1/s")]
        if r.a_y is not None:
            params.append(("a_y (sideways runs)", r.a_y, half["a_y"], "1/s"))
        params += [("b (u >= 0)", r.b_pos, half["b_pos"], "m/s^2 per unit"),
                   ("b (u < 0)", r.b_neg, half["b_neg"], "m/s^2 per unit")]
    else:
        params = [("a_psi", r.a, half["a"], "1/s"), ("b_psi (v > 0)", r.b_pos, half["b_pos"], "rad/s^2 per unit"),
                  ("b_psi (v < 0)", r.b_neg, half["b_neg"], "rad/s^2 per unit")]
    runs = [(c.run.kind, f"{c.run.value:+.0f}", "sideways decay (a_y)" if c.run.kind == "sway" else
             "free decay (a)" if c.decay else "constant (b)", f"{c.fit.value:+.4e} +- {1.96 * c.fit.sd:.1e}",
             f"{1000 * c.fit.rms:.2f}", "-" if e is None else f"{1000 * e:.2f}") for c, e in zip(r.curves, held)]
    return [(f"{'(2.32)' if kind == 'planar' else '(2.33)'}, identified (+-: 95 % interval)",
             ("parameter", "value", "+- 95 %", "unit"), [(n, f"{v:+.5g}", f"{h:.2g}", u) for n, v, h, u in params]),
            ("Each run: its own fit and its prediction with the others' parameter (cross-validation)",
             ("run", "command", "fitted", "value +- 95 %", f"fit rms ({unit})", f"held out rms ({unit})"), runs)]


POORLY = 0.10  # a 95 % interval wider than this share of the value: the parameter is poorly determined


def poorly_determined(values: dict[str, float], half: dict[str, float], r, period: float) -> list[str]:
    """What the altitude fit cannot tell, and which experiment would: a parameter is poorly determined
    when its 95 % interval is wider than POORLY of its value."""
    out = []
    for name, value in values.items():
        if value and half[name] > POORLY * abs(value):
            if name.startswith("a"):
                longest = max(f.samples for f in r.fits) * period
                fix = (f"steps longer against the time constant 1/|a| = {1 / abs(value):.0f} s (these are "
                       f"~{longest:.0f} s), or more of them")
            elif name.startswith("b"):
                fix = "more steps of that sign, or larger ones (--values)"
            else:
                fix = (f"larger steps (the {'lag' if r.lag else 'delay'} shows where a big step's response "
                       "starts)")
            out.append(f"  POORLY DETERMINED: {name} (+-{100 * half[name] / abs(value):.0f} %): {fix}")
    return out


def plot(kind: str, rows: list[dict], r, folder: Path) -> list[Path]:
    """Measured vs model per run (Figure 2.7 for the altitude steps), from the fits `r` of fit()."""
    try:
        plt = pyplot("the fit's figures")
    except NoMatplotlib:
        return []  # said by the caller
    from blimp_core.analysis.identify import column, recorded_runs

    folder.mkdir(parents=True, exist_ok=True)
    made = []
    if kind == "altitude":
        runs = recorded_runs(rows, "altitude")
        fig, axes = plt.subplots((len(runs) + 1) // 2, 2, figsize=(10, 2.8 * ((len(runs) + 1) // 2)), squeeze=False)
        for ax, run, f, (_, _, held) in zip(axes.flat, runs, r.fits, r.held_out):
            seg = run.before + run.rows
            t = column(seg, "t") - run.rows[0]["t"]  # 0 at the step
            z = column(seg, "z")
            model = step_model(f, t, column(seg, "u_z"))
            ax.plot(t, z - z[0], label="z measured")
            ax.plot(t, model - z[0], "--", label="z model (2.30), this step's fit")
            if held is not None:
                ax.plot(t, held - z[0], ":", label="z predicted by the other steps")
            residual = ax.twinx()
            residual.plot(t, 1000 * (z - model), color="grey", lw=0.5, alpha=0.6)
            residual.set_ylabel("measured - fit (mm)", fontsize=8, color="grey")
            ax.set_zorder(residual.get_zorder() + 1)  # the curves over the residual
            ax.patch.set_visible(False)
            ax.axvline(0.0, color="grey", linewidth=0.5)
            ax.set_xlim(-BEFORE, t[-1])
            ax.set_title(f"N = {f.n:+.0f}: a {f.a:+.4f} 1/s, b {f.b:.2e} m/s^2, tau {f.tau:.2f} s", fontsize=9)
            ax.set_xlabel("t from the step (s)")
            ax.set_ylabel("z - z(0) (m)")
            ax.legend(fontsize=7, loc="upper left")
        path = folder / "identify-altitude.png"
    else:
        fig = planar_figure(plt, kind, r)
        path = folder / f"identify-{kind}.png"
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    made.append(path)
    return made


def planar_figure(plt, kind: str, r):
    """Measured vs model for every fitted run of the forward or spin experiment (r.curves), and the
    residual beside it: the free decays against y'' = a y' with the a they gave, the constant runs
    against (2.32) / (2.33) with the b each gave (the thesis's Figure 2.7, for the plane)."""
    unit, small = ("m", "mm") if kind == "planar" else ("rad", "mrad")
    fig, axes = plt.subplots(len(r.curves), 2, figsize=(11, 2.2 * len(r.curves)), squeeze=False,
                             gridspec_kw={"width_ratios": (3, 1)})
    for (ax, res), c in zip(axes, r.curves):
        if c.run.kind == "sway":  # a push, a quarter turn, the heading held: the sway's decay was fitted
            what = (f"sideways: u = {c.run.value:+.0f}, then a quarter turn, held: a_y = {c.fit.value:+.4f} +- "
                    f"{1.96 * c.fit.sd:.4f} 1/s (a_x = {r.a:+.4f})")
        elif c.decay:  # a push and its free decay: the decay is what was fitted
            what = f"free decay after {c.run.value:+.0f}: a = {c.fit.value:+.4f} +- {1.96 * c.fit.sd:.4f} 1/s"
        else:
            symbol = "b" if kind == "planar" else "b_psi"
            what = (f"{'u' if kind == 'planar' else 'v'} = {c.run.value:+.0f}: {symbol} = {c.fit.value:.3e} +- "
                    f"{1.96 * c.fit.sd:.1e} {'m/s^2' if kind == 'planar' else 'rad/s^2'} per unit (a = {r.a:+.4f})")
        t0 = c.t - c.t[0]
        for name, measured, model in zip(c.names, c.measured, c.model):
            ax.plot(t0, measured, label=f"{name} measured")
            ax.plot(t0, model, "--", label=f"{name} model")
            res.plot(t0, 1000 * (measured - model), lw=0.8, label=name)
        ax.set_title(what, fontsize=9)
        ax.set_ylabel(f"{'/'.join(c.names)} ({unit})")
        ax.legend(fontsize=7, loc="best")
        res.set_ylabel(f"measured - model ({small})")
        res.legend(fontsize=7, loc="best")
        res.axhline(0.0, color="grey", lw=0.5)
        ax.grid(alpha=0.3)
        res.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t in the run (s)")
    fig.suptitle(f"{kind}: measured vs model per run ({len(r.curves)} runs; +-: 95 % intervals)")
    return fig
