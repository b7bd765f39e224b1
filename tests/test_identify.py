"""Parameter identification (issue 9, thesis 2.6): the experiments of blimp_core/experiments.py flown
on simulated blimps, fitted by blimp_core/identify.py, against the parameters the plants really have.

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

from apps.identify_cmd import read_record, write_params
from blimp_core.altitude import AltitudeGains
from blimp_core.experiments import Experiment, plan, run_experiment
from blimp_core.identify import altitude_response, identify_altitude, identify_planar, step_response
from blimp_core.nominal import NominalPlant3D
from blimp_core.params import PROTOTYPE_ALTITUDE, V2_ALTITUDE, V2_PHYSICAL, V2_PLANAR, load_param_file
from blimp_core.scenarios import NAMED, default_volume, run_flight
from blimp_core.sixdof import SixDofPlant, equivalent_nominal
from conftest import blimp

pytestmark = pytest.mark.timeout(600)

HOME = (0.05, 0.0, 1.7)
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


def v2_experiment(kind: str, seed: int = 0) -> list[dict]:
    plant = SixDofPlant(V2_PHYSICAL, position=(0.0, 0.0, HOME[2]), yaw=0.0, floor=0.0)
    experiment = Experiment(plan(kind), HOME, default_volume(), V2_ALTITUDE, V2_PLANAR, SAMPLE)
    rows = run_experiment(experiment, plant, seed=seed)
    assert experiment.completed
    return rows


@pytest.fixture(scope="module")
def v2_steps():
    return v2_experiment("altitude-steps")


@pytest.fixture(scope="module")
def v2_forward():
    return v2_experiment("forward")


@pytest.fixture(scope="module")
def v2_identified(tmp_path_factory, v2_steps, v2_forward):
    altitude = identify_altitude(v2_steps)
    forward = identify_planar(v2_forward, "forward")
    spin = identify_planar(v2_experiment("spin"), "spin")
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
    """Cross-validation (issue 22): each of the six steps predicted by Table 2.1 fitted on the other five,
    from its measured start: within 1 cm (the fits themselves match to the 1 mm of noise; what the
    prediction adds is the measured initial rate and the other steps' a, b); the true values lie in the
    95 % intervals of Table 2.1 (a the V2's plant's linear part: its quadratic damping lies outside the model)."""
    from blimp_core.identify import held_out_errors, held_out_predictions

    altitude, _, _, _ = v2_identified
    held_out = held_out_errors(held_out_predictions(v2_steps, altitude))
    assert [n for n, _ in held_out] == [f.n for f in altitude.fits]
    assert all(e is not None and e < 0.01 for _, e in held_out), held_out
    half = altitude.intervals()
    assert abs(altitude.b_pos - TRUE.b_z_up) <= half["b_pos"] + 0.01 * TRUE.b_z_up
    assert all(0 < half[k] < math.inf for k in half)


def test_the_planar_figure_shows_every_run_measured_against_its_model(tmp_path, v2_forward, v2_identified):
    """Issue 22: the planar and yaw figures were bar charts of per-run gains; now every run's measured
    position against its model with the residual beside it, labelled, with units and intervals."""
    from apps.identify_cmd import fit, plot

    _, forward, _, _ = v2_identified
    tables, report, r = fit("planar", v2_forward, [{"kind": "forward"}])
    assert "+-" in report and tables["planar"]["a_x"] == pytest.approx(forward.a)
    (path,) = plot("planar", v2_forward, r, tmp_path)
    assert path.name == "identify-planar.png" and path.stat().st_size > 50_000  # six runs, two panels each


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


def test_prototype_delay_and_asymmetric_motors_are_recovered():
    plant = NominalPlant3D(PROTOTYPE_ALTITUDE, V2_PLANAR, position=(0.0, 0.0, HOME[2]))
    runs = tuple(r for r in plan("altitude-steps", u_max=255) if abs(r.value) >= 70)  # 70 and 100 of 255
    experiment = Experiment(runs, HOME, default_volume(), PROTOTYPE_ALTITUDE, V2_PLANAR, SAMPLE,
                            altitude_gains=AltitudeGains())
    result = identify_altitude(run_experiment(experiment, plant, seed=3))
    a_up, a_down = PROTOTYPE_ALTITUDE.a[0], PROTOTYPE_ALTITUDE.a[1]  # z' >= 0, z' < 0 (sigma 1, 2)
    b_pos, b_neg = PROTOTYPE_ALTITUDE.b[0], PROTOTYPE_ALTITUDE.b[2]  # u >= 0, u < 0 (sigma 1, 3)
    assert close(result.a_up, a_up) and close(result.a_down, a_down)
    assert close(result.b_pos, b_pos) and close(result.b_neg, b_neg)
    assert close(result.tau, PROTOTYPE_ALTITUDE.tau_nom) and abs(result.tau - 0.6) <= SAMPLE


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
    missing = blimp("identify", "yaw", str(tmp_path / "nowhere"))
    assert missing.returncode == 1 and "no experiment.csv" in missing.stderr
    # the report of an experiment: no sequencer, so no set points; what is missing is said, the rest drawn
    report = blimp("report", str(run))
    assert report.returncode == 0, report.stdout + report.stderr
    page = (run / "report" / "index.html").read_text()
    assert "experiment altitude-steps completed" in page and "so not drawn: setpoint" in page
    assert len(list((run / "report").glob("v1-*.png"))) == 5


def test_a_record_with_one_sign_only_is_refused():
    rows = [{"t": 0.01 * k, "run": 0, "phase": "run", "kind": "altitude", "value": 50.0, "x": 0.0, "y": 0.0,
             "z": 1.0 + 1e-4 * k, "psi": 0.0, "u_z": 50.0, "u": 0.0, "v": 0.0} for k in range(300)]
    with pytest.raises(ValueError, match="steps of both signs"):
        identify_altitude(rows)


def test_each_fit_says_how_well_it_determines_its_parameters():
    """Issue 22: a_z came out +18 % while every fit matched its record to 1 mm: the intervals show it.
    Steps simulated by (2.31) with 1 mm of noise: the true values lie in the 95 % intervals; a step short
    against the time constant determines a much worse than a long one, and `blimp identify` says so."""
    from apps.identify_cmd import poorly_determined
    from blimp_core.identify import AltitudeResult, fit_altitude_step, step_response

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
