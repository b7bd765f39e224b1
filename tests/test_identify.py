"""Parameter identification: the experiments of blimp_core/analysis/experiments.py flown
on simulated blimps, fitted by blimp_core/analysis/identify.py, against the parameters the plants really have.

- V2 on the 6-DOF plant: altitude steps, forward runs and spins recover the nominal parameters the
  physical set implies (sixdof.equivalent_nominal) within 10 %, the delay within one sample of the
  plant's (its motors' first-order lag, 0.05 s); the controllers flown with the identified file
  complete waypoints.toml.
- The prototype's nominal altitude plant with its 0.6 s delay and asymmetric motors: tau_nom and
  the four a/b values of Table 2.1 within 10 %.
- The whole path over the processes: `blimp experiment altitude-steps` on the simulated stack, then
  `blimp identify altitude` writes a parameter file the controllers load.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apps.cli.identify_cmd import read_record, write_params
from apps.cli.inprocess import experiment_rows, run_flight
from apps.cli.parallel import in_parallel
from blimp_core.analysis.experiments import plan
from blimp_core.analysis.identify import LAG_EVIDENCE, identify_altitude
from blimp_core.analysis.altitude_step import altitude_response, step_response
from blimp_core.analysis.identify_planar import identify_planar
from blimp_core.models.params import PROTOTYPE_ALTITUDE, V2_PHYSICAL, load_param_file
from blimp_core.analysis.scenario_files import NAMED
from blimp_core.models.sixdof import equivalent_nominal
from conftest import ROOT, blimp

pytestmark = pytest.mark.timeout(600)

SAMPLE = 0.01  # s, at 100 Hz
TRUE = equivalent_nominal(V2_PHYSICAL)


def close(value: float, truth: float, tolerance: float = 0.10) -> bool:
    return abs(value - truth) <= tolerance * abs(truth)


@settings(max_examples=25, deadline=None)
@given(a=st.floats(-0.5, -0.01), b=st.floats(1e-4, 2e-3), tau=st.floats(0.0, 0.8), n=st.integers(-300, 300))
def test_the_integrated_model_is_2_31_for_a_step_from_rest(a, b, tau, n):
    t = np.arange(400) * 0.01
    u = np.where(np.arange(400) >= 1, float(n), 0.0)  # at rest, then the step of N at t = 0.01
    expected = step_response(t, 1.0, n, a, b, tau + 0.01)
    assert np.allclose(altitude_response(t, u, 1.0, 0.0, (a, a), (b, b), tau), expected, atol=1e-9)


SIM = str(ROOT / "deploy" / "sim.toml")
KINDS = ("altitude-steps", "forward", "spin")


HEAVY = "deploy/plants/v2-heavy.toml"  # a blimp that is not the V2
V2_PLANAR_FILE = ROOT / "tests" / "data" / "v2-planar.toml"  # [planar] base = "v2"
PROTOTYPE_STEPS = [r.value for r in plan("altitude-steps", u_max=255) if abs(r.value) >= 70]  # 70 and 100 of 255
FLOWN = {  # every experiment of this module: its sets on deploy/sim.toml
    **{("v2", kind): [] for kind in KINDS},
    **{("heavy", kind): [f'sim.plant_params="{ROOT / HEAVY}"'] for kind in KINDS},
    # the prototype's altitude model on the nominal plant, measured by mocap, its planar motion the V2's
    ("prototype", "altitude-steps"): ['vehicle.model="prototype"', f'vehicle.params_file="{V2_PLANAR_FILE}"',
                                      'sim.plant="nominal"', f'sim.plant_params="{V2_PLANAR_FILE}"',
                                      f"experiment.values={PROTOTYPE_STEPS}", "sim.seed=3"],
}
# the order they are handed to the two workers: the longest first, so that neither core waits at the end
# (measured one by one: prototype 20 s, V2 forward 18, heavy forward 16, the altitude steps 14, spins 10-13)
EXPERIMENT_ORDER = [("prototype", "altitude-steps"), ("v2", "forward"), ("heavy", "altitude-steps"), ("heavy", "forward"),
                ("v2", "altitude-steps"), ("v2", "spin"), ("heavy", "spin")]


@pytest.fixture(scope="module")
def flown():
    """Every experiment of the module flown by the stack's own nodes (the experiment node, estimator,
    mocap and radio bridges, the simulator and the board's core) in one process each, all at once on
    every core (apps/cli/inprocess.py): the rows `blimp experiment KIND --set ...` on deploy/sim.toml
    writes over the processes, to the bit."""
    assert sorted(EXPERIMENT_ORDER) == sorted(FLOWN)
    rows = in_parallel(experiment_rows, [(SIM, key[1], FLOWN[key]) for key in EXPERIMENT_ORDER])
    return dict(zip(EXPERIMENT_ORDER, rows))


@pytest.fixture(scope="module")
def v2_runs(flown):
    return {kind: flown["v2", kind] for kind in KINDS}


@pytest.fixture(scope="module")
def v2_steps(v2_runs):
    return v2_runs["altitude-steps"]


@pytest.fixture(scope="module")
def v2_forward(v2_runs):
    return v2_runs["forward"]


@pytest.fixture(scope="module")
def v2_identified(tmp_path_factory, v2_runs, v2_steps, v2_forward):
    altitude = identify_altitude(v2_steps)
    forward = identify_planar(v2_forward, "forward")
    spin = identify_planar(v2_runs["spin"], "spin")
    path = tmp_path_factory.mktemp("identified") / "v2.toml"
    write_params(path, {"altitude": {"base": "v2", **altitude.model_table(1000, SAMPLE)}})
    write_params(path, {"planar": {"base": "v2", "a_x": forward.a, "a_y": forward.a, "b_pos": forward.b_pos,
                                   "b_neg": forward.b_neg}})
    write_params(path, {"planar": {"a_psi": spin.a, "b_psi": (spin.b_pos + spin.b_neg) / 2}})
    return altitude, forward, spin, path


def test_v2_altitude_parameters_and_delay_are_recovered(v2_identified):
    altitude, _, _, _ = v2_identified
    assert close(altitude.a_up, TRUE.a_z) and close(altitude.a_down, TRUE.a_z)
    assert close(altitude.b_pos, TRUE.b_z_up) and close(altitude.b_neg, TRUE.b_z_down)
    assert abs(altitude.tau - V2_PHYSICAL.motor_lag) <= SAMPLE  # the lag of the motors acts as a delay
    assert all(f.rms < 0.002 for f in altitude.fits)  # the model explains every step to the mocap noise


def test_each_step_is_predicted_by_the_others(v2_steps, v2_identified):
    """Cross-validation: each of the six steps predicted by Table 2.1 fitted on the other five,
    from its measured start: within 1 cm (the fits themselves match to the 1 mm of noise; what the
    prediction adds is the measured initial rate and the other steps' a, b); the true values lie in the
    95 % intervals of Table 2.1 (a the V2's plant's linear part: its quadratic damping lies outside the model)."""
    from blimp_core.analysis.identify import held_out_errors, held_out_predictions

    altitude, _, _, _ = v2_identified
    held_out = held_out_errors(held_out_predictions(v2_steps, altitude))
    assert [n for n, _ in held_out] == [f.n for f in altitude.fits]
    assert all(e is not None and e < 0.01 for _, e in held_out), held_out
    half = altitude.intervals()
    assert abs(altitude.b_pos - TRUE.b_z_up) <= half["b_pos"] + 0.01 * TRUE.b_z_up
    assert all(0 < half[k] < math.inf for k in half)


def test_the_planar_figure_shows_every_run_measured_against_its_model(tmp_path, v2_forward, v2_identified):
    """The planar and yaw figures were bar charts of per-run gains; now every run's measured
    position against its model with the residual beside it, labelled, with units and intervals."""
    from apps.cli.identify_cmd import fit, plot

    _, forward, _, _ = v2_identified
    tables, report, r = fit("planar", v2_forward, [{"kind": "forward"}])
    assert "+-" in report and tables["planar"]["a_x"] == pytest.approx(forward.a)
    (path,) = plot("planar", v2_forward, r, tmp_path)
    assert path.name == "identify-planar.png" and path.stat().st_size > 50_000  # eight runs, two panels each
    # cross-validation: each run predicted with the others' parameter, about as well as by its own fit
    from blimp_core.analysis.identify_planar import held_out_planar

    held = held_out_planar(r)
    assert len(held) == len(r.curves) == 8 and all(e is not None for e in held)
    assert all(e <= 2 * c.fit.rms + 0.002 for c, e in zip(r.curves, held)), list(zip(held, r.curves))
    assert "held out" in report and tables["fit"]["planar_heldout_rms_m"] == max(held)
    assert r.a_y is not None and close(r.a_y, TRUE.a_y, 0.05)  # the V2's sway, from its two sideways runs


def test_v2_planar_and_yaw_parameters_are_recovered(v2_identified):
    _, forward, spin, _ = v2_identified
    assert close(forward.a, TRUE.a_x) and close(forward.b_pos, TRUE.b_pos) and close(forward.b_neg, TRUE.b_neg)
    assert close(spin.a, TRUE.a_psi)
    assert close(spin.b_pos, TRUE.b_psi) and close(spin.b_neg, TRUE.b_psi)


def test_the_identified_file_loads_and_flies_the_waypoints(v2_identified):
    altitude, forward, spin, path = v2_identified
    loaded = load_param_file(path)
    assert loaded["altitude"].a[0] == pytest.approx(altitude.a_up)
    assert loaded["altitude"].tau_nom == pytest.approx(round(altitude.tau / SAMPLE) * SAMPLE)
    assert loaded["planar"].b_neg == pytest.approx(forward.b_neg) and loaded["planar"].a_psi == pytest.approx(spin.a)
    from dataclasses import replace

    rows, sequencer = run_flight(replace(NAMED["waypoints"], params_file=str(path), duration=200.0))
    assert sequencer.completed, f"stopped at {sequencer.state} {sequencer.index}"
    assert [a.waypoint for a in sequencer.arrivals] == [f"W{i}" for i in range(1, 7)]


def test_prototype_delay_and_asymmetric_motors_are_recovered(flown):
    """The prototype's altitude model (Table 2.1: its 0.6 s delay, asymmetric motors) on the nominal plant,
    measured by mocap, its planar motion the V2's (held still by the V2's planar model meanwhile)."""
    result = identify_altitude(flown["prototype", "altitude-steps"])
    a_up, a_down = PROTOTYPE_ALTITUDE.a[0], PROTOTYPE_ALTITUDE.a[1]  # z' >= 0, z' < 0 (sigma 1, 2)
    b_pos, b_neg = PROTOTYPE_ALTITUDE.b[0], PROTOTYPE_ALTITUDE.b[2]  # u >= 0, u < 0 (sigma 1, 3)
    assert close(result.a_up, a_up) and close(result.a_down, a_down)
    assert close(result.b_pos, b_pos) and close(result.b_neg, b_neg)
    assert close(result.tau, PROTOTYPE_ALTITUDE.tau_nom) and abs(result.tau - 0.6) <= SAMPLE
    assert not result.lag and result.lag_evidence() < -LAG_EVIDENCE  # a pure delay, and the steps say so


def test_the_experiment_and_the_fit_over_the_processes(tmp_path):
    """`blimp experiment` on the simulated stack (two big steps, to keep the run short), then `blimp
    identify`: the parameter file it writes; b and the delay from two steps are as good as from six,
    a (slow on the V2: 28 s against 5 s steps) is looser."""
    from conftest import Isolation

    iso = Isolation(tmp_path)
    run = tmp_path / "alt"
    done = blimp("experiment", "altitude-steps", "--values", "300", "-300", "--out", str(run), *iso.sets(),
                 timeout=400)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "experiment completed" in done.stdout and "blimp identify altitude" in done.stdout
    assert "2 runs, up to 224 s of simulated time" in done.stdout  # 60 + 2 x (60 + 8 + 14): its own bound
    rows, meta = read_record(run, 0)
    assert meta["kind"] == "altitude-steps" and {r["phase"] for r in rows} >= {"run", "brake", "position"}
    out = tmp_path / "params.toml"
    fitted = blimp("identify", "altitude", str(run), "-o", str(out), "--plots", str(tmp_path / "figures"), "--gains",
                   "--controller-decay", "0.2", timeout=120)
    assert fitted.returncode == 0, fitted.stdout + fitted.stderr
    model = load_param_file(out)["altitude"]
    # --gains: 3.4's LMIs solved for the identified model, written beside it (the controllers fly them)
    assert f"written: [gains] in {out}" in fitted.stdout and load_param_file(out)["gains"]["controller_decay"] == 0.2
    assert blimp("identify", "altitude", str(run), "--gains").returncode == 2  # where to? needs -o
    assert close(model.b[0], TRUE.b_z_up) and close(model.b[2], TRUE.b_z_down)
    assert abs(model.tau_nom - V2_PHYSICAL.motor_lag) <= SAMPLE + 1e-9  # rounded to the control period
    assert close(model.a[0], TRUE.a_z, 0.2) and close(model.a[1], TRUE.a_z, 0.2)
    assert (tmp_path / "figures" / "identify-altitude.png").stat().st_size > 10_000
    wrong = blimp("identify", "planar", str(run))  # an altitude record is not a forward one
    assert wrong.returncode == 1 and "needs `blimp experiment forward` runs" in wrong.stderr
    one_sign = blimp("experiment", "altitude-steps", "--values", "300", "100", "--out", str(tmp_path / "bad"), *iso.sets())
    assert one_sign.returncode == 2 and "steps of both signs are needed" in one_sign.stderr
    assert not (tmp_path / "bad").exists()  # refused before anything started
    missing = blimp("identify", "yaw", str(tmp_path / "nowhere"))
    assert missing.returncode == 1 and "no experiment.csv" in missing.stderr
    # the report of an experiment: no sequencer, so no set points; what is missing is said, the rest drawn
    report = blimp("report", str(run))
    assert report.returncode == 0, report.stdout + report.stderr
    page = (run / "report" / "index.html").read_text()
    assert "experiment altitude-steps completed" in page and "so not drawn: setpoint" in page
    assert len(list((run / "report").glob("v1-*.png"))) == 5
    # The page of the identification: Table 2.1 with intervals, each step's fit and its held-out
    # error, the figure of measured against model; rendered by a browser
    assert "Identification (thesis 2.6)" in page and "+- 95 %" in page and "held out rms (mm)" in page
    assert page.count("<tr><td>+300</td>") == 1 and page.count("<tr><td>-300</td>") == 1
    assert "the motors" in page and "blimp identify altitude" in page
    from browser import png_size, rendered

    seen = rendered(run / "report" / "index.html")
    assert "identify-altitude.png" in [i["src"] for i in seen["images"]] and seen["tables"] >= 4
    for image in seen["images"]:
        assert image["complete"] and (image["width"], image["height"]) == png_size(run / "report" / image["src"]), image


def synthetic_steps(n_values, lag: bool, tau: float, seed: int = 0) -> list[dict]:
    """Experiment rows of altitude steps simulated by (2.30) (lag: a first-order motor lag of tau instead
    of its delay), each with 2 s at rest before it, with 1 mm of noise."""
    rng = np.random.default_rng(seed)
    rows, t0 = [], 0.0
    a, b = (-0.05, -0.04), (5e-4, 7e-4)
    for k, n in enumerate(n_values):
        t = np.arange(0.0, 16.0, SAMPLE)
        u = np.where(t < 2.0 - 1e-9, 0.0, n)
        z = altitude_response(t, u, 1.7, 0.0, a, b, tau, lag) + rng.normal(0.0, 0.001, t.size)
        for ti, ui, zi in zip(t, u, z):
            step = ti >= 2.0 - 1e-9
            rows.append({"t": t0 + ti, "run": k if step else -1, "phase": "run" if step else "brake",
                         "kind": "altitude" if step else "", "value": n if step else 0.0, "x": 0.0, "y": 0.0,
                         "z": zi, "psi": 0.0, "u_z": ui, "u": 0.0, "v": 0.0})
        t0 += 20.0
    return rows


def test_a_motor_lag_is_told_from_a_delay():
    """A 0.12 s first-order motor lag was reported as a 0.15 s delay. Steps simulated with a lag
    come out as a lag (its time constant within 10 ms), steps with a delay as a delay; the model written
    says which (tau_nom the lag rounded to the period)."""
    lagged = identify_altitude(synthetic_steps([300, -300], lag=True, tau=0.12))
    assert lagged.lag and lagged.lag_evidence() > LAG_EVIDENCE and abs(lagged.tau - 0.12) < 0.01
    assert "a first-order motor lag" in lagged.structure()
    assert lagged.model_table(1000, SAMPLE)["tau_nom"] == pytest.approx(0.12)
    delayed = identify_altitude(synthetic_steps([300, -300], lag=False, tau=0.12))
    assert not delayed.lag and delayed.lag_evidence() < -LAG_EVIDENCE and abs(delayed.tau - 0.12) < 0.01
    assert "a pure delay" in delayed.structure()


def test_sway_is_told_apart_from_surge():
    """A_y was forced equal to a_x. A hull held near one heading while its speed, mostly across it,
    decays with a_y (and its surge with a_x): fit_sway recovers a_y within its 95 % interval."""
    from blimp_core.analysis.identify import fit_sway

    rng = np.random.default_rng(2)
    t = np.arange(0.0, 8.0, SAMPLE)
    a_x, a_y = -0.28, -0.18
    psi = 1.2 + 0.05 * np.sin(0.8 * t)  # the yaw controller's wobble about the held heading
    surge, sway = 0.03 * np.exp(a_x * t), 0.12 * np.exp(a_y * t)
    vx, vy = np.cos(psi) * surge - np.sin(psi) * sway, np.sin(psi) * surge + np.cos(psi) * sway
    x = 0.5 + np.concatenate([[0.0], np.cumsum(0.5 * (vx[1:] + vx[:-1]) * SAMPLE)]) + rng.normal(0, 0.001, t.size)
    y = -0.2 + np.concatenate([[0.0], np.cumsum(0.5 * (vy[1:] + vy[:-1]) * SAMPLE)]) + rng.normal(0, 0.001, t.size)
    fit, (x_model, y_model) = fit_sway(t, x, y, psi, a_x)
    assert abs(fit.value - a_y) <= 1.96 * fit.sd and 1.96 * fit.sd < 0.05 * abs(a_y)
    assert fit.rms < 0.0015 and np.sqrt(np.mean((x_model - x) ** 2)) < 0.0015


def test_a_record_with_one_sign_only_is_refused():
    rows = [{"t": 0.01 * k, "run": 0, "phase": "run", "kind": "altitude", "value": 50.0, "x": 0.0, "y": 0.0,
             "z": 1.0 + 1e-4 * k, "psi": 0.0, "u_z": 50.0, "u": 0.0, "v": 0.0} for k in range(300)]
    with pytest.raises(ValueError, match="steps of both signs"):
        identify_altitude(rows)
    with pytest.raises(ValueError, match="steps of both signs are needed"):  # said before the experiment flies
        plan("altitude-steps", [300, 100])


def test_each_fit_says_how_well_it_determines_its_parameters():
    """A_z came out +18 % while every fit matched its record to 1 mm: the intervals show it.
    Steps simulated by (2.31) with 1 mm of noise: the true values lie in the 95 % intervals; a step short
    against the time constant determines a much worse than a long one, and `blimp identify` says so."""
    from apps.cli.identify_cmd import poorly_determined
    from blimp_core.analysis.identify import AltitudeResult
    from blimp_core.analysis.altitude_step import fit_altitude_step, step_response

    rng = np.random.default_rng(1)
    a, b, tau = -0.05, 8e-4, 0.05

    def fitted(seconds: float, n: float):  # a second at rest (u = 0), then the step
        t = np.arange(0.0, 1.0 + seconds, SAMPLE)
        z = step_response(t - 1.0, 1.5, n, a, b, tau) + rng.normal(0.0, 0.001, t.size)
        return fit_altitude_step(t, z, np.where(t < 1.0 - 1e-9, 0.0, n), n)

    long, short = fitted(40.0, 300.0), fitted(5.0, 300.0)
    for fit in (long, short):
        assert abs(fit.a - a) <= 1.96 * fit.sd[0] + 1e-9 and abs(fit.b - b) <= 1.96 * fit.sd[1]
        assert abs(fit.tau - tau) <= max(1.96 * fit.sd[2], SAMPLE)
    assert short.sd[0] > 5 * long.sd[0]
    down = fitted(5.0, -300.0)
    result = AltitudeResult(short.a, down.a, short.b, down.b, tau, (short, down))
    half = result.intervals()
    assert half["a_up"] > 0.1 * abs(short.a)  # two short steps: a is not determined
    said = poorly_determined({"a_up": result.a_up, "b_pos": result.b_pos}, half, result, SAMPLE)
    assert any("POORLY DETERMINED: a_up" in line and "time constant 1/|a| = 20 s" in line for line in said)


def identify_into(path, runs: dict) -> None:
    """`blimp identify` of each experiment run into one file, the altitude with --gains (the decay by the
    rule, gains.choose_controller_decay: what a lab gets without choosing one)."""
    for kind, experiment in (("altitude", "altitude-steps"), ("planar", "forward"), ("yaw", "spin")):
        done = blimp("identify", kind, str(runs[experiment]), "-o", str(path),
                     *(["--gains"] if kind == "altitude" else []), timeout=300)
        assert done.returncode == 0, done.stdout + done.stderr
        if kind == "altitude":
            assert "the motors: a first-order motor lag" in done.stdout, done.stdout


def assert_the_heavier_blimp_identified(path) -> None:
    """Every parameter of the file within 5 % of what the heavier plant implies (equivalent_nominal)."""
    physical = load_param_file(HEAVY)["physical"]
    true = equivalent_nominal(physical)
    loaded = load_param_file(path)
    altitude, planar = loaded["altitude"], loaded["planar"]
    found = {"a_z up": (altitude.a[0], true.a_z), "a_z down": (altitude.a[1], true.a_z),
             "b_z up": (altitude.b[0], true.b_z_up), "b_z down": (altitude.b[2], true.b_z_down),
             "a_x": (planar.a_x, true.a_x), "a_y": (planar.a_y, true.a_y), "b+": (planar.b_pos, true.b_pos),
             "b-": (planar.b_neg, true.b_neg), "a_psi": (planar.a_psi, true.a_psi), "b_psi": (planar.b_psi, true.b_psi),
             "motor lag": (planar.motor_lag, physical.motor_lag)}
    off = {name: (value - want) / want for name, (value, want) in found.items()}
    assert all(abs(e) <= 0.05 for e in off.values()), ", ".join(f"{k} {100 * e:+.1f} %" for k, e in off.items())
    assert abs(altitude.tau_nom - physical.motor_lag) <= SAMPLE + 1e-9
    from blimp_core.gnc.gains import choose_controller_decay

    assert loaded["gains"]["controller_decay"] == choose_controller_decay(altitude).decay


def exact_file(path) -> None:
    """The heavier blimp's exact models, with gains solved for them as for the identified ones."""
    physical = load_param_file(HEAVY)["physical"]
    true = equivalent_nominal(physical)
    write_params(path, {"altitude": {"base": "v2", "a": [true.a_z] * 4, "b": [true.b_z_up, true.b_z_up, true.b_z_down,
                                                                               true.b_z_down], "tau_nom": 0.12},
                        "planar": {"base": "v2", "a_x": true.a_x, "a_y": true.a_y, "b_pos": true.b_pos,
                                   "b_neg": true.b_neg, "a_psi": true.a_psi, "b_psi": true.b_psi,
                                   "motor_lag": physical.motor_lag}})
    assert blimp("gains", "--params", str(path), timeout=120).returncode == 0


def assert_flown_better(v2: tuple[float, float], mine: tuple[float, float], best: tuple[float, float]) -> None:
    """(z rms, Q rms) of the waypoints: identified below the V2's models and gains, within 20 % of exact."""
    print(f"waypoints on v2-heavy, z / Q rms (cm): V2's {100 * v2[0]:.2f} / {100 * v2[1]:.2f}, identified "
          f"{100 * mine[0]:.2f} / {100 * mine[1]:.2f}, exact {100 * best[0]:.2f} / {100 * best[1]:.2f}")
    assert mine[0] < v2[0] and mine[1] < v2[1]
    assert mine[0] <= 1.2 * best[0] and mine[1] <= 1.2 * best[1]


HOLD_Z = 3.0  # m: the hold mission's point P


def hold_figures(t: np.ndarray, z: np.ndarray) -> tuple[float, float]:
    """The hold mission from 1.5 m: the time to come within 5 cm of P's altitude, and the z RMS about
    it from 40 s on."""
    near = np.abs(z - HOLD_Z) <= 0.05
    assert near.any()
    return float(t[np.argmax(near)]), float(np.sqrt(np.mean((z[t >= 40.0] - HOLD_Z) ** 2)))


def assert_the_identified_hold_no_worse(v2: tuple[float, float], mine: tuple[float, float]) -> None:
    print(f"hold on v2-heavy: within 5 cm at {v2[0]:.1f} s with the V2's, {mine[0]:.1f} s identified; z rms from "
          f"40 s {100 * v2[1]:.2f} / {100 * mine[1]:.2f} cm")
    assert mine[0] <= v2[0] and mine[1] <= v2[1]


def test_a_different_blimp_identified_and_flown_with_its_own_gains(tmp_path, flown):
    """From a new blimp to a tuned flight: deploy/plants/v2-heavy.toml (30 % more volume and
    mass, 50 % more surge and vertical drag, motors 20 % weaker, a 0.12 s motor lag) flies the three
    experiments (the V2's models and gains, as a lab starts); `blimp identify` with --gains (3.4's LMIs at
    the decay of the rule) writes one file; every parameter lies within 5 % of what the plant implies
    (equivalent_nominal), the lag is told from a delay; the waypoints flown with that file have a lower
    z and Q rms than with the V2's models and gains, complete no later, and are within 20 % of the exact
    models with gains solved for them the same way; the hold mission from 1.5 m to P at 3.0 m comes
    within 5 cm no later and holds with no larger z rms from 40 s on. In-process (the flights equal the processes', test_sim_flight); the
    same over the processes: the long test below (~5 min, outside the CI's budget: scripts/test -m long)."""
    import csv
    import json
    from dataclasses import replace

    from blimp_core.analysis.experiments import COLUMNS

    runs = {}
    for kind in KINDS:
        rows = flown["heavy", kind]
        runs[kind] = tmp_path / kind  # as apps/experiment.py writes a run
        runs[kind].mkdir()
        (runs[kind] / "experiment.json").write_text(json.dumps({"kind": kind, "model": "v2", "u_max": 1000,
                                                                "period": SAMPLE}))
        with open(runs[kind] / "experiment.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=COLUMNS)
            writer.writeheader()
            writer.writerows(rows)
    identified, exact = tmp_path / "heavy.toml", tmp_path / "exact.toml"
    identify_into(identified, runs)
    assert_the_heavier_blimp_identified(identified)
    exact_file(exact)

    def rms(flight) -> tuple[float, float]:
        rows, sequencer = flight
        assert sequencer.completed
        z = [r["z"] - r["z_ref"] for r in rows if not math.isnan(r["z_ref"])]
        q = [math.hypot(r["s"] - r["s_ref"], r["r"] - r["r_ref"]) for r in rows if not math.isnan(r["s_ref"])]
        return float(np.sqrt(np.mean(np.square(z)))), float(np.sqrt(np.mean(np.square(q))))

    hold = replace(NAMED["hold"], start=(0.0, 0.0, 1.5, 0.0), duration=80.0, disturbances={}, plant_params=HEAVY)
    flights = in_parallel(run_flight, [(replace(NAMED["waypoints"], params_file=params_file, plant_params=HEAVY,
                                                duration=200.0),) for params_file in ("", str(identified), str(exact))]
                          + [(replace(hold, params_file=params_file),) for params_file in ("", str(identified))])
    assert_flown_better(*(rms(flight) for flight in flights[:3]))
    done = [flight[0][-1]["t"] for flight in flights[:2]]
    print(f"waypoints on v2-heavy done at {done[0]:.1f} s with the V2's, {done[1]:.1f} s identified")
    assert done[1] <= done[0]
    held = [(np.array([r["t"] for r in rows]), np.array([r["z"] for r in rows])) for rows, _ in flights[3:]]
    assert_the_identified_hold_no_worse(hold_figures(*held[0]), hold_figures(*held[1]))


@pytest.mark.long
@pytest.mark.timeout(1500)
def test_the_different_blimp_identified_and_flown_over_the_processes(tmp_path):
    """The in-process twin above as a lab types it, every step over the simulated stack's processes:
    `blimp experiment altitude-steps|forward|spin` on the heavier blimp ([sim] plant_params), `blimp
    identify` into one file with --gains (the decay by the rule), `blimp gains` for the exact models, three
    `blimp sim` of the waypoints and two of the hold mission (80 s: a hold never completes, so each ends
    by the duration, saying so); the figures from their sample logs (state against set point, as `blimp
    report`). ~8 min: outside the suite, run it with `scripts/test -m long`."""
    from apps.cli.report_cmd import load_logs
    from apps.cli.report_figures import tracked
    from blimp_core.analysis.report import rms
    from conftest import ROOT, Isolation

    iso = Isolation(tmp_path)
    plant = f'sim.plant_params="{ROOT / HEAVY}"'
    runs = {}
    for kind in ("altitude-steps", "forward", "spin"):
        runs[kind] = tmp_path / kind
        done = blimp("experiment", kind, "--out", str(runs[kind]), *iso.sets(plant), timeout=900)
        assert done.returncode == 0 and "experiment completed" in done.stdout, done.stdout + done.stderr
    identified, exact = tmp_path / "heavy.toml", tmp_path / "exact.toml"
    identify_into(identified, runs)
    assert_the_heavier_blimp_identified(identified)
    exact_file(exact)

    def chosen(params_file) -> list[str]:
        return [f'vehicle.params_file="{params_file}"'] if params_file else []

    def flown(params_file) -> tuple[float, float, float]:
        out = tmp_path / f"fly-{params_file.stem if params_file else 'v2'}"
        done = blimp("sim", "--out", str(out), *iso.sets(plant, *chosen(params_file)), timeout=600)
        assert done.returncode == 0 and "mission completed" in done.stdout, done.stdout + done.stderr
        logs = load_logs(out, "v1")
        _, _, err = tracked(logs, logs["state"][0].stamp)
        return rms(err["z"]), rms(err["q"]), logs["state"][-1].stamp - logs["state"][0].stamp

    def held(params_file) -> tuple[float, float]:
        out = tmp_path / f"hold-{params_file.stem if params_file else 'v2'}"
        done = blimp("sim", "--out", str(out), "--mission", "deploy/missions/hold.toml",
                     *iso.sets(plant, "sim.duration=80", *chosen(params_file)), timeout=600)
        assert "the mission did not complete within 80 s" in done.stdout, done.stdout + done.stderr
        states = [s for s in load_logs(out, "v1")["state"] if not s.stale]
        t = np.array([s.stamp for s in states])
        return hold_figures(t - t[0], np.array([s.z for s in states]))

    v2, mine, best = flown(None), flown(identified), flown(exact)
    assert_flown_better(v2[:2], mine[:2], best[:2])
    print(f"waypoints on v2-heavy over the processes done at {v2[2]:.1f} s with the V2's, {mine[2]:.1f} s identified")
    assert mine[2] <= v2[2]
    assert_the_identified_hold_no_worse(held(None), held(identified))
