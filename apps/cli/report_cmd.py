"""`blimp report RUN_DIR [-o DIR]`: a run as the thesis shows a flight - PNG figures and one HTML page
(index.html): altitude z against z_ref, Q against its reference, the disturbance estimates, the
commands and motors, the 3D path of Q with the waypoints, the arrival and failsafe tables.
`blimp report RUN_DIR RUN_DIR ... [-o DIR]`: several runs side by side (another gain, compensation
off, a lab flight against its simulation): per vehicle a table line each (outcome, arrivals, tracking
errors, time out of armed), the tracking errors over time and the paths drawn over one another.
`blimp report --scenarios [NAME ...] [-o DIR]`: the thesis figures of chapters 3 and 4 again, from the
in-process scenarios, with and without disturbance compensation, the differentiators of 3.3.4, and the
exact tracking of 4.2.1.1 beside the point-Q chain (`exact`).

A run is read from its sample logs ([recording] samples; state is needed, the others add their
figures), mission-<v>.json (the sequencer's arrivals and waypoints), launch.json, summary.json and
truth*.csv (the simulator's, drawn where present): the same on simulated and on real flights."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from apps.cli.common import CliError
from blimp_core.bus import rundir
from blimp_core.analysis import report, scenario_files, scenarios
from blimp_core.analysis import figures
from blimp_core.base import topics
from blimp_core.base.messages import attack_counts
from blimp_core.gnc.planar import Q_DISTANCE
from blimp_core.bus.rundir import SAMPLES_DIR, SampleLogError, cut_short, read_topic, sample_log_path
from apps.cli.runfiles import ReportError, read_json
from apps.cli.report_figures import from_above, save_figure, write_figure, draw_vehicle, pyplot, tracked


LOGS = (topics.STATE, topics.SETPOINT, topics.CMD_ALTITUDE, topics.CMD_PLANAR, topics.MOTORS, topics.FAILSAFE,
        topics.BATTERY)


def load_logs(run: Path, vehicle: str) -> dict[str, list]:
    """The decoded sample logs of one vehicle (a log not written is absent from the result)."""
    out = {}
    for rel in LOGS:
        if sample_log_path(run, vehicle, rel).exists():
            try:
                out[rel] = read_topic(run, vehicle, rel)
            except SampleLogError as err:
                raise ReportError(str(err)) from None
    if not out.get(topics.STATE):
        raise ReportError(f"{sample_log_path(run, vehicle, topics.STATE)}: no states of {vehicle} (the run needs "
                          f"[recording] samples with \"state\", the default since blimp report exists)")
    return out


def vehicles_of(run: Path) -> list[str]:
    """The vehicles with a state log, by name."""
    found = sorted(p.name.split(".")[0] for p in (run / SAMPLES_DIR).glob("*.state.msgpack"))
    if not found:
        raise ReportError(f"{run}: no sample logs of states in {run / SAMPLES_DIR} (a run of blimp sim or blimp "
                          f"launch with [recording] samples including \"state\")")
    return found


def read_truth(run: Path, vehicle: str, single: bool) -> dict[str, np.ndarray] | None:
    """The simulator's true pose of the vehicle (truth-<v>.csv when it flew several, else truth.csv)."""
    path = rundir.truth_path(run, vehicle, 2)
    if not path.exists():
        path = rundir.truth_path(run, vehicle, 1)
        if not (single and path.exists()):
            return None
    truth = {k: np.array(v) for k, v in rundir.read_truth(path).items()}
    truth["s"] = truth["x"] + Q_DISTANCE * np.cos(truth["psi"])
    truth["r"] = truth["y"] + Q_DISTANCE * np.sin(truth["psi"])
    return truth


def bad_progress(path: Path, err: Exception) -> ReportError:
    return ReportError(f"{path}: not a progress file of the sequencer ({type(err).__name__}: {err})")


def battery_fact(samples: list, t0: float) -> str:
    """The battery over the run in a line: filtered from first to last, per cell, when each level came."""
    first, last = samples[0], samples[-1]
    levels = [f"{b.level} at {b.since - t0:.1f} s" for a, b in zip(samples, samples[1:]) if b.level != a.level]
    return (f"{first.filtered:.2f} V -> {last.filtered:.2f} V filtered ({last.per_cell:.2f} V per cell of "
            f"{last.cells}){'; ' + ', '.join(levels) if levels else ', ok throughout'}")


def vehicle_section(plt, run: Path, out: Path, v: str, single: bool, summary: dict) -> report.Section:
    logs = load_logs(run, v)
    progress_path = rundir.progress_path(run, v)
    unread: list[str] = []
    progress = read_json(progress_path, unread)
    t0 = logs[topics.STATE][0].stamp  # simulated runs start at 0; real ones on the lab's clock
    transitions = report.failsafe_transitions(logs.get(topics.FAILSAFE, []), t0)
    truth = read_truth(run, v, single)
    sv = summary.get("vehicles", {}).get(v)
    states = logs[topics.STATE]
    flown = (f"{progress.get('mission', '?')}: {progress.get('state', '?')}"
             + (f" ({progress['message']})" if progress.get("message") else "")
             + (", completed" if progress.get("completed") and not progress.get("message", "").startswith("landed")
                else ", ended" if progress.get("completed") else "")
             + (f", flown last by {progress['flying']}" if progress.get("flying") else "")
             if progress else "no mission (no mission-<v>.json: not run by the sequencer)")
    facts = [("mission", flown),
             ("states", f"{len(states)} over {states[-1].stamp - t0:.1f} s, {sum(s.stale for s in states)} stale"),
             ("sample logs", ", ".join(sorted(logs)))]
    if logs.get(topics.BATTERY):
        facts.append(("battery", battery_fact(logs[topics.BATTERY], t0)))
    if progress.get("failsafes"):  # what the sequencer's guard did: a fence, a landing, a battery
        facts.append(("set-point failsafes", "; ".join(f"{what} at {t - t0:.1f} s" for t, what in progress["failsafes"])))
    missing = [rel for rel in LOGS if rel not in logs]
    notes = [f"Not recorded in this run, so not drawn: {', '.join(missing)} ([recording] samples)."] if missing else []
    for rel in logs:
        path = sample_log_path(run, v, rel)
        extra = cut_short(path)
        if extra:
            notes.append(f"{path.name}: read up to its last whole sample ({len(logs[rel])}); the {extra} bytes "
                         "after it are a sample cut short (a process stopped while writing it)")
    notes += unread
    try:
        arrivals = report.arrival_rows(progress, sv, t0)
        waypoints = report.mission_waypoints(progress)
    except (KeyError, TypeError, ValueError) as err:
        raise bad_progress(progress_path, err) from None
    tables = [
        report.Table("Arrivals", ("waypoint", "target (m)", "time (s)", "error measured (m)", "error true (m)",
                                  "yaw when left (rad)"),
                     [(a["waypoint"], a["target"], a["time"], a["error"], a["error_true"], a["yaw_when_left"])
                      for a in arrivals], empty="no waypoint reached"),
        report.Table("Failsafe transitions", ("time (s)", "from", "to", "triggers", "why"),
                     [(f["time"], f["from"], f["to"], f["triggers"], f["why"]) for f in transitions],
                     empty="none (armed throughout)"),
    ]
    series = tracked(logs, t0)
    if series[2] is not None:
        tables.insert(0, report.Table("Tracking while flying (cm)", ("error", "RMS", "largest"),
                                      report.tracking_rows(series[2])))
        sp = series[1]
        tables.insert(1, report.Table("Set-point modes (the near-point phases shaded on the figures)",
                                      ("mode", "time (s)", "entered"),
                                      report.time_in_modes(report.mode_spans(sp["t"], sp["mode"]))))
    not_armed = report.time_not_armed(transitions, states[-1].stamp - t0)
    facts.append(("failsafe", f"{len(transitions)} transitions, {not_armed:.2f} s out of armed"))
    figures = draw_vehicle(plt, out, v, logs, series, truth, waypoints, transitions, t0)
    return report.Section(f"Vehicle {v}", facts, tables, figures, notes)


def run_report(run_dir: str, out_dir: str | None) -> Path:
    """Write the report of a run; the page's path."""
    run = Path(run_dir)
    if not run.is_dir():
        raise ReportError(f"{run}: no such run directory")
    vehicles = vehicles_of(run)
    out = Path(out_dir) if out_dir else run / "report"
    out.mkdir(parents=True, exist_ok=True)
    plt = pyplot()
    recovered = recover_run(run)
    unread: list[str] = []
    launch, summary = read_json(run / rundir.LAUNCH, unread), read_json(run / rundir.SUMMARY, unread)
    facts = [("run", str(run)), ("deployment", launch.get("deployment", "-")), ("config", launch.get("config", "-")),
             ("overrides", " ".join(launch.get("overrides", [])) or "none")]
    if summary:
        what = f"experiment {summary['experiment']}" if "experiment" in summary else "mission"
        facts.append(("result", f"{what} completed" if summary.get("completed") else f"{what} NOT completed"))
        if summary.get("ended") not in (None, "completed"):  # interrupted, killed, failed: said with its code
            code = summary.get("exit_code")
            facts.append(("ended", f"{summary['ended']}" + (f" (exit {code})" if code is not None else "")))
    facts += [("recovered", line) for line in recovered]
    if "simulated_s" in summary:
        facts.append(("simulated", f"{summary['simulated_s']:.1f} s in {summary['wall_s']:.1f} s of wall time, "
                                   f"{summary['lockstep_timeouts']} lockstep timeouts"))
    sections = [vehicle_section(plt, run, out, v, len(vehicles) == 1, summary) for v in vehicles]
    if (run / rundir.EXPERIMENT_ROWS).exists():
        sections.insert(0, identification_section(plt, run, out))
    facts.append(("attacks", security_line(run)))
    facts += [("not read", line) for line in unread]
    page = out / "index.html"
    page.write_text(report.page(f"blimp report: {run.name}", facts, sections))
    return page


def recover_run(run: Path) -> list[str]:
    """A killed run made whole first (apps/cli/recover.py), each line also said on the terminal."""
    from apps.cli.recover import RecoverError, recover

    try:
        said = recover(run)
    except RecoverError:
        return []  # not a run of ours: reported as it is
    for line in said:
        print(f"blimp report: {line}")
    return said


def identification_section(plt, run: Path, out: Path) -> report.Section:
    """What `blimp identify` makes of an experiment's record: the parameters with their intervals, each
    run's fit and its held-out error, and the figure of measured against model (thesis Figure 2.7)."""
    from apps.cli.identify_cmd import EXPERIMENT_OF, IdentifyError, fit, plot, read_record, summary_tables

    try:
        rows, meta = read_record(run, 0)
    except IdentifyError as err:
        raise ReportError(str(err)) from None
    kind = {experiment: k for k, experiment in EXPERIMENT_OF.items()}.get(meta.get("kind"))
    if kind is None:
        raise ReportError(f"{run / 'experiment.json'}: kind {meta.get('kind')!r} is not an experiment of "
                          f"blimp identify ({', '.join(EXPERIMENT_OF.values())})")
    try:
        tables, text, r = fit(kind, rows, [meta])
    except (IdentifyError, ValueError) as err:
        return report.Section("Identification", notes=[f"The record does not fit: {err}"])
    facts = [("fitted", f"blimp identify {kind} {run}")]
    if kind == "altitude":
        facts.append(("the motors", r.structure()))
    notes = [line.strip() for line in text.splitlines() if "POORLY DETERMINED" in line]
    (figure,) = plot(kind, rows, r, out)
    return report.Section("Identification (thesis 2.6)", facts,
                          [report.Table(*t) for t in summary_tables(kind, r)],
                          [report.Figure(figure.name, f"{kind}: measured against the model, per run, with the residual")],
                          notes)


def security_line(run: Path) -> str:
    """What the run's nodes counted of attacks (their last health, health/*.json), e.g. "router:
    tls_refused 312, connection_flood 3"; "none seen" when nothing was counted."""
    seen = []
    for path in sorted((run / "health").glob("*.json")):
        health = read_json(path)
        counted = attack_counts(health.get("events", {}))
        if counted:
            seen.append(f"{health.get('node', path.stem)}: {', '.join(f'{name} {n}' for name, n in counted)}")
    return "; ".join(seen) or ("none seen (refused TLS links, radio handshakes, frames refused by the board, "
                               "samples of another run)")


def comparison_section(plt, runs: list[Path], out: Path, v: str) -> report.Section:
    """Vehicle v in each run: a line of the table each, the errors over time and the paths overlaid."""
    rows, flights, notes = [], [], []
    for i, run in enumerate(runs, 1):
        logs = load_logs(run, v)
        t0 = logs[topics.STATE][0].stamp
        st, _, err = tracked(logs, t0)
        transitions = report.failsafe_transitions(logs.get(topics.FAILSAFE, []), t0)
        rows.append(report.comparison_row(str(i), read_json(rundir.progress_path(run, v)), err, transitions,
                                          logs[topics.STATE][-1].stamp - t0))
        flights.append((f"run {i}", st, err))
        if err is None:
            notes.append(f"Run {i} recorded no set points of {v}: no tracking errors ([recording] samples).")
    table = report.Table(f"{v} in each run (tracking while flying)", report.COMPARISON_HEADER, rows)
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for label, _, err in flights:
        if err is not None:
            axes[0].plot(err["t"], 100 * err["z"], lw=0.9, label=label)
            axes[1].plot(err["t"], 100 * err["q"], lw=0.9, label=label)
    axes[0].set_ylabel("z - z_ref (cm)")
    axes[1].set_ylabel("|Q - Q_ref| (cm)")
    errors = out / f"{v}-errors.png"
    save_figure(plt, fig, axes, errors, f"{v}: tracking errors, run by run")
    fig, top = plt.subplots(figsize=(7, 6))
    for label, st, _ in flights:
        top.plot(st["s"], st["r"], lw=0.9, label=label)
    progress_path = rundir.progress_path(runs[0], v)
    try:
        waypoints = report.mission_waypoints(read_json(progress_path))
    except (KeyError, TypeError, ValueError) as err:
        raise bad_progress(progress_path, err) from None
    from_above(plt, top, waypoints)
    paths = out / f"{v}-paths.png"
    write_figure(plt, fig, paths, f"{v}: path of Q seen from above, run by run (waypoints of run 1)")
    figures = [report.Figure(errors.name, f"{v}: z - z_ref and the planar distance |Q - Q_ref| of each run"),
               report.Figure(paths.name, f"{v}: the path of Q of each run, from above")]
    return report.Section(f"Vehicle {v}", [], [table], figures, notes)


def compare_report(run_dirs: list[str], out_dir: str | None) -> Path:
    """Write the comparison of several runs (the vehicles that flew in all of them); the page's path."""
    runs = [Path(d) for d in run_dirs]
    for run in runs:
        if not run.is_dir():
            raise ReportError(f"{run}: no such run directory")
    if len({run.resolve() for run in runs}) < len(runs):
        raise ReportError("a run directory is given twice: compare different runs")
    flown = {run: vehicles_of(run) for run in runs}
    common = sorted(set.intersection(*(set(v) for v in flown.values())))
    if not common:
        raise ReportError("no vehicle flew in every run (" + "; ".join(f"{run}: {', '.join(v)}"
                                                                        for run, v in flown.items()) + ")")
    out = Path(out_dir or "runs/comparison")
    out.mkdir(parents=True, exist_ok=True)
    plt = pyplot()
    facts = []
    for i, run in enumerate(runs, 1):
        overrides = " ".join(read_json(run / rundir.LAUNCH).get("overrides", [])) or "none"
        facts.append((f"run {i}", f"{run} (overrides: {overrides})"))
    sections = [comparison_section(plt, runs, out, v) for v in common]
    page = out / "index.html"
    page.write_text(report.page(f"blimp report: {len(runs)} runs compared", facts, sections))
    return page


COMPARISON = "differentiators"  # 3.3.4, Figures 3.1-3.2: not a closed loop, drawn once
THESIS_FIGURES = {  # scenario: (thesis section, the figures it reproduces)
    "altitude-1": ("3.5.2, d_z = 5", "3.4-3.8"),
    "altitude-2": ("3.5.3, d_z 5 -> -10 at 100 s", "3.9-3.11"),
    "altitude-3": ("3.5.4, d_z = 2 + 8 sin 0.1t", "3.12-3.13"),
    "planar-1": ("4.5.2.1, wind steps at 50/100 s", "4.3-4.6"),
    "planar-2": ("4.5.2.2, switching sines", "4.7-4.9"),
    "planar-3": ("4.5.2.3, as 2 on the mismatched plant", "4.10-4.12"),
    "tracking": ("4.5.3, cubic to (-2, 2) m at 30 s", "4.13-4.14"),
}


def differentiator_section(out: Path) -> tuple[report.Table, report.Figure]:
    data = scenarios.differentiator_comparison()
    path = out / f"{COMPARISON}.png"
    scenarios.plot_differentiators(data, path, "3.3.4: HG, HOSM and HOMD on a noisy step response (25 dB SNR)")
    errors = scenarios.differentiator_errors(data)
    print("  differentiators: RMS velocity error " + ", ".join(f"{n} {100 * e[1]:.2f} cm/s" for n, e in errors.items()))
    table = report.Table("3.3.4: RMS error after 5 s of the three differentiators, same gains (5, 10, 5)",
                         ("differentiator", "altitude (cm)", "velocity (cm/s)"),
                         [(n, 100 * ez, 100 * ev) for n, (ez, ev) in errors.items()])
    return table, report.Figure(path.name, "3.3.4: altitude and velocity estimated by HG, HOSM and HOMD from the "
                                           "same noisy measurement (thesis Figures 3.1-3.2)")


EXACT = "exact"  # the dynamic-extension controller of 4.2.1.1 on the lemniscate, beside the point-Q chain


def exact_section(out: Path) -> tuple[report.Table, report.Figure]:
    """The exact controller's figures beside the point-Q chain's (docs/exact.md): the lemniscate at
    0.15 m/s on both plants, and with 4.5.3's disturbances."""
    from apps.cli.parallel import in_parallel
    from blimp_core.analysis import paths

    results = in_parallel(paths.fly_path, [(case, True) for case in paths.REPORT_CASES])
    path = out / f"{EXACT}.png"
    paths.plot_paths(results, path, "4.2.1.1: the lemniscate 2 m x 1 m at 0.15 m/s, the body centre")
    rows = []
    for r in results:
        c = r.case
        controller = "point Q" if c.controller == "q" else "exact"
        rows.append((c.plant + (", disturbed" if c.disturbed else ""), controller, 100 * r.rms, 100 * r.max,
                     r.heading_implied_rms, r.effort))
        print(f"  exact tracking, {rows[-1][0]}, {controller}: {100 * r.rms:.2f} cm RMS")
    table = report.Table("4.2.1.1: the body centre on the lemniscate at 0.15 m/s (blimp scenario --paths: every path)",
                         ("plant", "controller", "centre RMS (cm)", "max (cm)", "heading vs implied, RMS (rad)",
                          "effort (units)"), rows)
    return table, report.Figure(path.name, "4.2.1.1: the lemniscate flown by the point-Q chain and by the exact "
                                           "controller (the thesis's future work), in plan and the centre's error")


def scenario_report(names: list[str], out_dir: str | None) -> Path:
    """Run each scenario with and without compensation, draw both, write the page; its path."""
    from dataclasses import replace

    unknown = [n for n in names if n not in THESIS_FIGURES and n not in (COMPARISON, EXACT)]
    if unknown:
        raise ReportError(f"unknown scenario {', '.join(unknown)} for --scenarios (known: {COMPARISON}, "
                          f"{', '.join(THESIS_FIGURES)}, {EXACT})")
    names = names or [COMPARISON, *THESIS_FIGURES, EXACT]
    out = Path(out_dir or "runs/scenarios-report")
    out.mkdir(parents=True, exist_ok=True)
    pyplot()
    tables, rows_of_table, figures = [], [], []
    if COMPARISON in names:
        table, figure = differentiator_section(out)
        tables.append(table)
        figures.append(figure)
    for name in (n for n in names if n in THESIS_FIGURES):
        spec = scenario_files.NAMED[name]
        section, thesis = THESIS_FIGURES[name]
        results = []
        for comp in (True, False):
            rows, _ = scenario_files.run(replace(spec, compensation=comp))
            path = out / f"{name}{'' if comp else '-without'}.png"
            plot = scenarios.plot_altitude if isinstance(spec, scenarios.AltitudeScenario) else scenarios.plot_planar
            plot(rows, path, f"{name} ({'with' if comp else 'without'} disturbance compensation)")
            figures.append(report.Figure(path.name, f"{name}, {section}, {'with' if comp else 'without'} "
                                         f"disturbance compensation (thesis Figures {thesis})"))
            results.append(scenarios.settled_error(spec, rows))
        rows_of_table.append((name, section, thesis, 100 * results[0], 100 * results[1]))
        print(f"  {name}: {100 * results[0]:.2f} cm with compensation, {100 * results[1]:.2f} cm without")
    if rows_of_table:
        tables.append(report.Table("Largest error over the last 50 s (cm): |z - z_ref| for altitude, |Q - Q_ref| "
                                   "for planar", ("scenario", "thesis", "figures", "with compensation", "without"),
                                   rows_of_table))
    if EXACT in names:
        table, figure = exact_section(out)
        tables.append(table)
        figures.append(figure)
    section = report.Section("Chapters 3 and 4", tables=tables, figures=figures)
    page = out / "index.html"
    page.write_text(report.page("blimp report: the thesis's simulations", [("scenarios", ", ".join(names))], [section]))
    return page


# What a file of a run that blimp did not write so raises as it is read or used (a folder where a file
# was, wrong types deep in a map, a 20 MB CSV field, bytes that are no sample): the run is damaged
DAMAGE = (ValueError, TypeError, KeyError, AttributeError, IndexError, RecursionError, OverflowError, OSError)


def damaged(err: Exception, runs: list[str] | str) -> str:
    """The error line for a damaged run folder: the file read last (where it went wrong, or just before)."""
    where = rundir.read_last() or (runs if isinstance(runs, str) else " ".join(runs))
    what = str(err) if str(where) in str(err) else f"{type(err).__name__}: {err}"
    return (f"{where}: not as blimp writes it ({what[:300]}); the run folder is damaged (the file named is the "
            "one read last)")


def main(args) -> int:
    try:
        if args.scenarios is not None:
            if args.run_dir:
                raise ReportError("give a RUN_DIR or --scenarios, not both")
            page = scenario_report(args.scenarios, args.out)
        elif len(args.run_dir) > 1:
            page = compare_report(args.run_dir, args.out)
        elif args.run_dir:
            page = run_report(args.run_dir[0], args.out)
        else:
            raise ReportError("give a RUN_DIR (e.g. the runs/<time>-sim of blimp sim) or --scenarios")
    except (ReportError, scenarios.ScenarioError) as err:
        raise CliError(str(err)) from None
    except DAMAGE as err:
        raise CliError(damaged(err, args.run_dir)) from None
    print(f"report: {page} ({page.read_text().count('<img ')} figures); open it in a browser")
    return 0


if __name__ == "__main__":
    raise SystemExit("run it as: blimp report RUN_DIR | blimp report --scenarios")
