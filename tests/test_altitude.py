"""The altitude chain of chapter 3: equations, gains, and the thesis's simulations 3.5.2-3.5.4."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from blimp_core.gnc import gains

from blimp_core.models import params
from blimp_core.gnc.altitude import (AltitudeController, CommandQuantizer, SmithPredictor, control_law, disturbance_altitude,
                                 mode_matrices, saturate)
from blimp_core.gnc.differentiators import (HomogeneousDifferentiator, high_gain, homd, homogeneous_exponents, hosm,
                                            signed_power)
from blimp_core.analysis.scenarios import differentiator_comparison, differentiator_errors, read_csv, run_altitude, \
    write_csv
from blimp_core.analysis.scenario_files import NAMED
from conftest import blimp, blimp_here


# ---------------------------------------------------------------- differentiators


def test_exponents_and_signed_power():
    assert homogeneous_exponents(3, 5 / 6) == pytest.approx([5 / 6, 2 / 3, 1 / 2])
    assert homogeneous_exponents(3, 2 / 3)[-1] == pytest.approx(0.0)  # HOSM: the last one is a sign
    assert signed_power(-8.0, 1 / 3) == pytest.approx(-2.0) and signed_power(-3.0, 0.0) == -1.0
    with pytest.raises(ValueError, match="HOMD needs alpha"):
        homd((1, 2, 3), alpha=0.5)


@pytest.mark.parametrize("make", [high_gain, hosm, homd], ids=["HG", "HOSM", "HOMD"])
@pytest.mark.parametrize("rate", [10.0, 100.0])
def test_differentiators_are_stable_and_exact_on_a_parabola(make, rate):
    """Thesis gains (5, 10, 5), the signal in m and the gains in cm, sampled at 10 and 100 Hz."""
    d = make((5.0, 10.0, 5.0), unit_scale=100.0)
    T = 1.0 / rate
    for k in range(int(40 * rate) + 1):
        t = k * T
        est = d.step(T, 0.01 * t * t + 0.2 * t + 1.0)  # 1 cm/s^2 of curvature
    assert est[0] == pytest.approx(0.01 * t * t + 0.2 * t + 1.0, abs=2e-3)
    assert est[1] == pytest.approx(0.02 * t + 0.2, abs=5e-3)
    assert est[2] == pytest.approx(0.02, abs=5e-3)


def euler_3_23(gains, alpha, scale, samples):
    """(3.23) stepped as the module's docstring says (Euler sub-steps of at most 1 ms, the sample line
    interpolated), written here from the equation: the reference for the module's unrolled loop."""
    n = len(gains)
    p = [i * alpha - (i - 1) for i in range(1, n + 1)]
    x, last, out = None, 0.0, []
    for dt, y in samples:
        y = y * scale
        if x is None:
            x, last = [y] + [0.0] * (n - 1), y
            out.append(tuple(v / scale for v in x))
            continue
        m = max(1, math.ceil(dt / 0.001 - 1e-9))
        for j in range(m):
            e = x[0] - (last + (y - last) * (j / m))
            power = [0.0 if e == 0.0 else math.copysign(abs(e) ** a, e) if a != 0.0 else math.copysign(1.0, e)
                     for a in p]
            dx = [-gains[i] * power[i] + (x[i + 1] if i + 1 < n else 0.0) for i in range(n)]
            x = [x[i] + (dt / m) * dx[i] for i in range(n)]
        last = y
        out.append(tuple(v / scale for v in x))
    return out


@pytest.mark.parametrize("kind", ["HG", "HOSM", "HOMD"])
@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_the_differentiator_is_3_23_to_the_bit(kind, n):
    """The module's loops (three and four states written out, the chains' cases, and any other n) give exactly
    what (3.23) stepped from its definition gives: noise, exact zeros of the error, uneven periods."""
    gains = (5.0, 10.0, 5.0, 2.0, 1.0)[:n]
    alpha = {"HG": 1.0, "HOSM": (n - 1) / n, "HOMD": 5 / 6}[kind]
    rng = np.random.default_rng(n)
    samples = [(float(rng.choice([0.01, 0.1, 0.0105])), 0.0 if k % 97 == 0 else float(rng.normal(0, 0.05)))
               for k in range(400)]
    d = HomogeneousDifferentiator(gains, alpha, unit_scale=100.0)
    assert [d.step(dt, y) for dt, y in samples] == euler_3_23(gains, alpha, 100.0, samples)


def test_same_answer_whatever_unit_the_signal_is_in():
    metres = homd((10.0, 40.0, 80.0, 10.0), unit_scale=100.0)
    centimetres = homd((10.0, 40.0, 80.0, 10.0), unit_scale=1.0)
    rng = np.random.default_rng(1)
    for k in range(500):
        y = 0.3 * math.sin(0.01 * k) + 0.002 * rng.normal()
        a, b = metres.step(0.01, y), centimetres.step(0.01, 100 * y)
    assert np.allclose(np.array(a) * 100, b, rtol=1e-9, atol=1e-9)
    unscaled = homd((10.0, 40.0, 80.0, 10.0), unit_scale=1.0)
    for k in range(500):
        c = unscaled.step(0.01, 0.3 * math.sin(0.01 * k))
    assert not np.allclose(np.array(c), np.array(a), rtol=1e-3)  # alpha < 1: the unit matters


def test_differentiator_comparison_of_3_3_4(capsys):
    """3.3.4: the nominal model's step response at 100 Hz, measured with white noise at 25 dB SNR,
    through HG, HOSM and HOMD with the same gains (5, 10, 5) (the thesis does not give its own).

    The thesis reports that HG has the largest altitude error (holds here) and that the three
    estimate the velocity alike with HOSM fluctuating most. Here HOSM fluctuates least and has the
    smallest velocity error, HG the largest: with the (3.23) form of HOSM (not Levant's recursive
    (3.13)) and cm-tuned gains, the sign term integrates the noise away. HOMD lies between the two on
    both, which is the thesis's reason for choosing it (finite time, ISS, less chattering than HG).
    """
    data = differentiator_comparison(seed=0)
    rms = differentiator_errors(data, after=5.0)
    noise_std = float(data["noise_std"])
    with capsys.disabled():
        print("\n3.3.4 differentiator comparison, RMS error after 5 s (noise std %.1f cm):" % (100 * noise_std))
        for name, (ez, ev) in rms.items():
            print(f"  {name:5s} z {100 * ez:6.2f} cm   z_dot {100 * ev:6.2f} cm/s")
    assert rms["HG"][0] > max(rms["HOSM"][0], rms["HOMD"][0])  # the thesis's ranking for z
    assert rms["HOSM"][1] < rms["HOMD"][1] < rms["HG"][1]  # differs from the thesis, see the docstring


# ---------------------------------------------------------------- equations


def test_disturbance_estimate_3_27_by_hand():
    assert disturbance_altitude(0.01, 0.02, 0.03, 0.653, 1.059, -0.3, 0.0006) == pytest.approx(
        (0.03 + (0.653 + 0.3) * 0.02 + (1.059 + 0.3 * 0.653) * 0.01) / 0.0006)


def test_control_law_and_saturation():
    assert control_law(np.array([2.1, 0.05]), np.array([2.0, 0.0]), (33.2, 154.0), 3.0) == pytest.approx(
        -(33.2 * 0.1 + 154.0 * 0.05) - 3.0)
    assert saturate(300.4, 255) == 255 and saturate(-12.6, 255) == -13 and isinstance(saturate(1.2, 255), int)


def test_quantized_commands_average_to_the_computed_command():
    quantize = CommandQuantizer(255)
    out = [quantize(-5.4) for _ in range(1000)]
    assert all(isinstance(u, int) for u in out) and set(out) == {-5, -6}
    assert np.mean(out) == pytest.approx(-5.4, abs=1e-3)  # rounding alone would give -5: a dead band
    assert [quantize(400.0) for _ in range(3)] == [255, 255, 255] and quantize.residue == 0.0


def test_smith_predictor_is_exact_for_held_commands_and_a_linear_disturbance():
    model = params.PROTOTYPE_ALTITUDE
    T = 0.1
    predictor = SmithPredictor(model, T)
    assert predictor.steps == 6
    sigma = 3
    A, B = mode_matrices(model, sigma)
    commands = [40, -20, 10, 0, 55, 30]  # u_(k-1) ... u_(k-6)
    c0, c1 = 2.0, -0.5  # d(t + s) = c0 + c1 s
    x0 = np.array([1.5, 0.1])
    predicted = predictor.predict(x0, sigma, commands, c0, c1)
    # integrate X' = A X + B (u(t + s - tau) + d(t + s)) over [0, tau] with fine RK4 steps
    x, h = x0.copy(), 1e-4
    for i in range(int(round(0.6 / h))):
        s = i * h
        u = commands[5 - int((s + h / 2) // T)]  # held over the sub-step; the oldest command acts first

        def f(xx, ss):
            return A @ xx + B * (u + c0 + c1 * ss)
        k1 = f(x, s)
        k2 = f(x + h / 2 * k1, s + h / 2)
        k3 = f(x + h / 2 * k2, s + h / 2)
        k4 = f(x + h * k3, s + h)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert predicted == pytest.approx(x, abs=1e-9)
    with pytest.raises(ValueError, match="not a whole number of control periods"):
        SmithPredictor(model, 0.07)


def test_v2_controller_has_no_prediction():
    ctrl = AltitudeController(params.V2_ALTITUDE, 0.01)
    assert ctrl.predictor.steps == 0 and ctrl.predictor.tau == 0.0
    out = ctrl.step(0.01, 1.0, 1.0)
    assert out.z_pred == pytest.approx(out.z_hat) and out.u_z == 0


# ---------------------------------------------------------------- gains


@pytest.mark.parametrize("vehicle", ["prototype", "v2"])
def test_lmi_solutions_satisfy_their_inequalities_in_every_mode(vehicle):
    model = params.ALTITUDE_SETS[vehicle]
    filt = gains.synthesize_filter_gain(model)
    ctrl = gains.synthesize_controller_gain(model)
    for result in (filt, ctrl):
        assert result.holds
        assert np.all(np.linalg.eigvalsh(result.P) > 0) and max(result.max_eigenvalues) < 0
        assert all(np.all(p.real < 0) for p in result.poles)
    # what a designer means: the asked decay, and gains that do not saturate on a 2 m error
    assert all(np.all(p.real <= -0.05 + 1e-6) for p in ctrl.poles)
    assert 200 * ctrl.gain[0] < model.u_max


def test_the_thesis_printed_gains_pass_the_same_check():
    model = params.PROTOTYPE_ALTITUDE
    assert gains.check_filter(model, *gains.THESIS_FILTER).holds  # (3.30)
    assert gains.check_controller(model, *gains.THESIS_CONTROLLER).holds  # (3.36)
    assert not gains.check_controller(model, *gains.THESIS_CONTROLLER[:1], [-0.332, 1.540]).holds


def test_blimp_gains_command():
    result = blimp("gains", "--vehicle", "prototype", timeout=120)
    assert result.returncode == 0, result.stderr
    assert "thesis (3.36): holds" in result.stdout and "controller K_z" in result.stdout


# ---------------------------------------------------------------- scenarios, from the CSV


def scenario_csv(tmp_path, name, **changes):
    path = tmp_path / f"{name}-{'-'.join(f'{k}{v}' for k, v in changes.items())}.csv"
    write_csv(run_altitude(replace(NAMED[name], **changes)), path)
    return read_csv(path)


def max_error(data, since):
    sel = data["t"] >= since
    return float(np.max(np.abs(data["z"][sel] - data["z_ref"][sel])))


def test_altitude_1_static_error(tmp_path):
    comp = scenario_csv(tmp_path, "altitude-1")
    nocomp = scenario_csv(tmp_path, "altitude-1", compensation=False)
    assert max_error(comp, 150.0) < 0.01
    tail = nocomp["t"] >= 150.0
    static = float(np.mean(np.abs(nocomp["z"][tail] - nocomp["z_ref"][tail])))
    assert 0.12 < static < 0.20  # the thesis: about 15 cm
    assert np.mean(comp["sigma_hat"] == comp["sigma"]) >= 0.95
    assert set(np.unique(comp["u_z"])) <= set(range(-255, 256))


def test_altitude_2_recovers_from_the_step(tmp_path):
    data = scenario_csv(tmp_path, "altitude-2")
    err = np.abs(data["z"] - data["z_ref"])
    after = data["t"] > 100.0
    assert np.max(err[after]) > 0.01  # the step did push it off
    outside = data["t"][after & (err >= 0.01)]
    assert outside.max() < 150.0  # back within 1 cm before t = 150 s, for good
    assert max_error(data, 150.0) < 0.01


def test_altitude_3_time_varying_disturbance(tmp_path):
    comp = max_error(scenario_csv(tmp_path, "altitude-3"), 100.0)
    nocomp = max_error(scenario_csv(tmp_path, "altitude-3", compensation=False), 100.0)
    integral = max_error(scenario_csv(tmp_path, "altitude-3", controller="integral"), 100.0)
    assert comp < 0.08
    assert comp * 2.5 <= nocomp
    assert comp < integral


def test_scenario_command_writes_csv_and_plot(tmp_path):
    csv_path, png = tmp_path / "a1.csv", tmp_path / "a1.png"
    result = blimp("scenario", "altitude-1", "--csv", str(csv_path), "--plot", str(png), timeout=120)
    assert result.returncode == 0, result.stderr
    header = csv_path.read_text().splitlines()[0]
    assert header == "t,z,z_ref,z_dot_hat,sigma,sigma_hat,d_z,d_z_hat,d_z_pred,u_z"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_scenario_file_and_its_errors(tmp_path):
    good = tmp_path / "mine.toml"
    good.write_text('[scenario]\nvehicle = "v2"\nplant = "v2"\nrate = 100.0\nduration = 20.0\nz0 = 1.0\n'
                    'z_ref = 1.5\n[disturbance]\nd_z = [{type = "constant", value = 10.0}]\n')
    result = blimp_here("scenario", "--file", str(good))
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("mine: 2001 steps")
    bad = tmp_path / "bad.toml"
    bad.write_text('[scenario]\nrte = 10.0\n')
    result = blimp_here("scenario", "--file", str(bad))
    assert result.returncode == 2 and "[scenario] unknown key 'rte'" in result.stderr
    bad.write_text('[scenario]\n[disturbance]\nd_z = [{type = "sin"}]\n')
    result = blimp_here("scenario", "--file", str(bad))
    assert result.returncode == 2 and "disturbance.d_z[0]: unknown type 'sin'" in result.stderr


def test_disturbance_predictor_running_sums_equal_the_direct_fit_over_hours():
    from collections import deque

    from blimp_core.gnc.altitude import DisturbancePredictor

    rng = np.random.default_rng(5)
    predictor, times, values = DisturbancePredictor(1.0), deque(), deque()
    worst = 0.0
    for k in range(30_000):  # 1 kHz, starting 3 h into a flight: large t, many rebuilds
        t = 10_800.0 + 0.001 * k
        d = 0.3 * math.sin(t) + 0.01 * rng.normal()
        predictor.add(t, d)
        times.append(t)
        values.append(d)
        while times[0] < t - 1.0 - 1e-9:
            times.popleft()
            values.popleft()
        if k % 499 == 1:
            ts, ds = np.array(times) - t, np.array(values)
            c1 = ((ts - ts.mean()) * (ds - ds.mean())).sum() / ((ts - ts.mean()) ** 2).sum()
            c0 = ds.mean() - c1 * ts.mean()
            worst = max(worst, *np.abs(np.subtract(predictor.line(t), (c0, c1))))
    assert worst < 1e-9


# ---------------------------------------------------------------- noise-aware compensation

EZ1 = 0.0254 / math.sqrt(12.0)  # the EZ1's whole inches as noise


def settled_rms(rows) -> float:
    return math.sqrt(np.mean([(r["z"] - r["z_ref"]) ** 2 for r in rows if r["t"] >= 50.0]))


def test_the_differentiator_speed_follows_the_noise_and_the_rate():
    """f ~ (rate / sigma^2)^(1/5) from V2 on mocap (1 mm at 100 Hz: 0.4); noise-free, the thesis's f = 1."""
    from blimp_core.base import config
    from blimp_core.gnc.flight import disturbance_scale_for, gains_from_config

    assert disturbance_scale_for(0.001, 100.0) == pytest.approx(0.4)
    assert disturbance_scale_for(0.01, 10.0) == pytest.approx(0.4 * (0.1 * 0.01) ** 0.2)  # 0.100
    assert disturbance_scale_for(0.0, 10.0) == 1.0 and disturbance_scale_for(1e-6, 100.0) == 1.0
    assert disturbance_scale_for(0.01, 100.0) < disturbance_scale_for(0.001, 100.0)  # noisier: slower
    assert disturbance_scale_for(0.001, 10.0) < disturbance_scale_for(0.001, 100.0)  # sparser: slower
    section = config.load("deploy/sim.toml")["controllers"]  # altitude_disturbance_scale 0: from the noise
    auto, _ = gains_from_config(section, "v2")
    explicit, _ = gains_from_config({**section, "altitude_disturbance_scale": 0.4}, "v2")
    assert auto == explicit
    ultrasonic, _ = gains_from_config({**section, "rate": 10.0}, "prototype", "ultrasonic")
    assert ultrasonic.disturbance_gains == pytest.approx(
        gains_from_config({**section, "rate": 10.0, "altitude_disturbance_scale": disturbance_scale_for(EZ1, 10.0)},
                          "prototype")[0].disturbance_gains)


@pytest.mark.parametrize("name, noise, sensor", [("altitude-1", 0.01, "ideal"), ("altitude-2", 0.01, "ideal"),
                                                 ("altitude-3", 0.01, "ideal"), ("altitude-1", 0.0, "ultrasonic"),
                                                 ("altitude-v2", 0.01, "ideal"), ("altitude-v2", 0.001, "ideal")])
@pytest.mark.parametrize("disturbed", [True, False])
def test_compensation_never_hurts_at_the_noise_configured(name, noise, sensor, disturbed):
    """With 1 cm of white noise the thesis's compensation (f = 1) made the error worse than none
    (3.5.2's d_z = 5: 24.5 cm rms against 14.6). The d_z differentiator's speed chosen from the noise and the
    rate (disturbance_scale_for), compensation is better wherever there is a disturbance (the prototype's
    plant differs from its model, so there is one even at d_z = 0: 4.7 against 10.5 cm). V2's plant is its
    model: at d_z = 0 there is nothing to compensate and it costs d-hat's own noise (0.5 mm at 1 cm)."""
    from blimp_core.gnc.altitude import AltitudeGains
    from blimp_core.models.disturbances import Disturbances
    from blimp_core.gnc.flight import SENSING_NOISE, V2_ALTITUDE_GAINS, disturbance_scale_for, disturbance_scaled

    gains = V2_ALTITUDE_GAINS if NAMED[name].vehicle == "v2" else AltitudeGains()  # as gains_from_config
    spec = replace(NAMED[name], noise_std=noise, sensor=sensor, gains=gains)
    if not disturbed:
        spec = replace(spec, disturbances=Disturbances())
    f = disturbance_scale_for(math.hypot(noise, SENSING_NOISE["ultrasonic"] if sensor == "ultrasonic" else 0.0), spec.rate)
    with_compensation = settled_rms(run_altitude(replace(spec, gains=disturbance_scaled(gains, f))))
    without = settled_rms(run_altitude(replace(spec, compensation=False)))
    if disturbed or spec.plant != spec.vehicle:
        assert with_compensation < without
    else:
        assert with_compensation <= without + 0.001


def test_the_noisy_altitude_scenario_file():
    """scenarios/altitude-noise.toml: 3.5.3's disturbance, 1 cm of noise, f "auto" (0.10): 4.2 cm rms
    against 23.8 without compensation and 20.4 with the thesis's f = 1."""
    from blimp_core.gnc.altitude import AltitudeGains
    from blimp_core.analysis.scenario_files import load_scenario_file

    spec = load_scenario_file("scenarios/altitude-noise.toml")
    assert spec.noise_std == 0.01
    auto = settled_rms(run_altitude(spec))
    assert auto < 0.5 * settled_rms(run_altitude(replace(spec, gains=AltitudeGains())))
    assert auto < 0.5 * settled_rms(run_altitude(replace(spec, compensation=False)))


def test_gains_synthesised_for_an_identified_model_go_into_its_file_and_the_controllers_fly_them(tmp_path):
    """`blimp gains --params FILE` solves 3.4's LMIs for the file's [altitude] (what blimp identify
    wrote) and writes [gains]; the controllers take them from [vehicle] params_file ([controllers] altitude_K
    still overrides, the vehicle's by name is the fallback). A blimp whose vertical motors are 20 % weaker gets
    a larger K_z than V2's for the same decay."""
    from blimp_core.base import config
    from blimp_core.gnc.flight import V2_ALTITUDE_GAINS, gains_from_config

    weaker = tmp_path / "weaker.toml"
    b = [round(0.8 * v, 8) for v in params.V2_ALTITUDE.b]
    weaker.write_text(f'[altitude]\nbase = "v2"\nb = {b}\n\n[fit]\naltitude_rms = 0.001\n')
    result = blimp("gains", "--params", str(weaker), "--controller-decay", "0.2", timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"written: [gains] in {weaker}" in result.stdout
    loaded = params.load_param_file(weaker)
    assert loaded["altitude"].b == pytest.approx(tuple(b)) and "altitude_rms = 0.001" in weaker.read_text()
    K, L = loaded["gains"]["altitude_K"], loaded["gains"]["altitude_L"]
    expected = gains.synthesize_controller_gain(loaded["altitude"], decay=0.2)
    assert K == pytest.approx(tuple(100 * expected.gain), rel=1e-4) and len(L) == 2
    assert K[0] > V2_ALTITUDE_GAINS.K[0]  # weaker motors, more command per cm
    section = config.load("deploy/sim.toml")["controllers"]
    flown, _ = gains_from_config(section, "v2", file_gains=params.vehicle_params(
        {"model": "v2", "params_file": str(weaker)}).gains)
    assert flown.K == K and flown.L == L
    overridden, _ = gains_from_config({**section, "altitude_K": [1.0, 2.0]}, "v2", file_gains=loaded["gains"])
    assert overridden.K == (1.0, 2.0) and overridden.L == L
    assert gains_from_config(section, "v2")[0].K == V2_ALTITUDE_GAINS.K  # no file: by name
    # a file without an altitude model, or with a bad [gains], is refused naming it
    (tmp_path / "planar.toml").write_text('[planar]\nbase = "v2"\n')
    result = blimp("gains", "--params", str(tmp_path / "planar.toml"))
    assert result.returncode == 2 and "no [altitude] table" in result.stderr
    (tmp_path / "bad.toml").write_text('[gains]\naltitude_K = [1.0]\n')
    with pytest.raises(params.ParamError, match=r"bad.toml: \[gains\] altitude_K: expected 2 numbers"):
        params.load_param_file(tmp_path / "bad.toml")


# ---------------------------------------------------------------- a moving reference, the decay's rule


def _climb_errors(model, feedforward: bool, tau: float = 0.0) -> np.ndarray:
    """|z - z_ref| over the second half of a cubic climb of 1.2 m in 15 s (4.19) flown by the chain on
    the nominal plant (3.1) with the model's own delay, after 10 s at rest (the chain's start settled), no
    noise: the lag of a moving reference."""
    from blimp_core.gnc.planar import CubicTrajectory
    from blimp_core.models.nominal import AltitudePlant

    model = replace(model, tau_nom=tau)
    period = 0.01
    ctrl = AltitudeController(model, period, replace(gains_for(model), feedforward=feedforward))
    plant = AltitudePlant(model, z0=1.5)
    leg = CubicTrajectory(10.0, 25.0, 1.5, 2.7)
    errors = []
    for k in range(int(25.0 / period)):
        t = k * period
        z_ref, z_dot_ref, z_ddot_ref = leg.sample(t)
        out = ctrl.step(period, plant.z, z_ref, z_dot_ref, z_ddot_ref)
        plant.step(period, out.u_z)
        if t >= 17.5:
            errors.append(abs(plant.z - leg.sample(t + period)[0]))
    return np.array(errors)


def gains_for(model):
    from blimp_core.gnc.flight import V2_ALTITUDE_GAINS

    return V2_ALTITUDE_GAINS if model.u_max == 1000 else replace(V2_ALTITUDE_GAINS, K=(33.2, 154.0))


@pytest.mark.parametrize("tau", [0.0, 0.3])
def test_a_moving_reference_is_tracked_through_the_model(tau):
    """(3.32) with u_ref = (z_ref'' - a z_ref') / b, against the reference at t + tau_nom where the
    prediction (3.31) is: a climb at up to 12 cm/s on the model's own plant is followed within 1 cm (8 mm:
    d_z-hat (3.27) lags the climb's acceleration; with a 0.3 s delay 2 cm, the set point carrying no jerk
    to take z_ref'' to t + tau); without it the V2's chain lags by 19 cm (a climb needs the command
    (z_ref'' - a z_ref') / b, which only the error would otherwise make)."""
    followed = _climb_errors(params.V2_ALTITUDE, True, tau)
    lagging = _climb_errors(params.V2_ALTITUDE, False, tau)
    assert followed.max() < (0.01 if tau == 0 else 0.025), followed.max()
    assert lagging.max() > 0.15 and lagging.max() > 7 * followed.max(), lagging.max()


def test_the_reference_command_is_in_the_references_own_mode():
    """u_ref of a climb uses b_up and the drag of a rising motion; a steady descent needs a push down
    against the drag (b_down, (3.3) mode 4), a braked one a force up while moving down (mode 2)."""
    from blimp_core.gnc.altitude import reference_command

    m = params.V2_ALTITUDE
    assert reference_command(m, 0.1, 0.0) == pytest.approx(-m.a[0] * 0.1 / m.b[0])
    down, braked = reference_command(m, -0.1, 0.0), reference_command(m, -0.1, 0.02)
    assert down == pytest.approx(-m.a[3] * -0.1 / m.b[3]) and down < 0
    assert braked == pytest.approx((0.02 - m.a[1] * -0.1) / m.b[1]) and braked > 0
    assert reference_command(m, 0.0, 0.0) == 0.0


def test_the_decay_rule_gives_the_fastest_loop_whose_step_fits_half_the_range():
    """The rule (gains.choose_controller_decay): the largest decay, in steps of 0.01, for which (3.35)
    holds in all four modes and a 1 m step asks at most half of u_max; the next step up breaks it. The
    V2: 0.31 (its shipped gains were solved at 0.2, their step asks 178.5 of 1000)."""
    for model in (params.V2_ALTITUDE, params.PROTOTYPE_ALTITUDE):
        choice = gains.choose_controller_decay(model)
        assert choice.result.holds and choice.step_peak <= model.u_max / 2
        assert all(np.all(p.real <= -choice.decay + 1e-6) for p in choice.result.poles)
        above = gains.synthesize_controller_gain(model, decay=choice.decay + gains.DECAY_GRID)
        assert not above.holds or gains.step_peak_command(model, above.gain) > model.u_max / 2
    assert gains.choose_controller_decay(params.V2_ALTITUDE).decay == pytest.approx(0.31)
    assert gains.step_peak_command(params.V2_ALTITUDE, (1.785, 8.617)) == pytest.approx(178.5, abs=0.05)
    tiny = replace(params.V2_ALTITUDE, u_max=1)
    with pytest.raises(RuntimeError, match="no decay of at least 0.01 1/s keeps a 1 m step within"):
        gains.choose_controller_decay(tiny)


def test_blimp_gains_says_the_decay_it_chose_and_writes_it(tmp_path):
    """Without --controller-decay the rule chooses; the output says the decay, why, the poles and the
    step's peak; the file's [gains] has the decay flown."""
    path = tmp_path / "v2.toml"
    path.write_text('[altitude]\nbase = "v2"\n')
    result = blimp_here("gains", "--params", str(path))
    assert result.returncode == 0, result.stdout + result.stderr
    assert "decay 0.31 1/s by the rule" in result.stdout and "peak 467 of 500" in result.stdout
    assert "controller K_z, LMI (3.35) with decay 0.31" in result.stdout and "poles -0." in result.stdout
    assert params.load_param_file(path)["gains"]["controller_decay"] == pytest.approx(0.31)
    given = blimp_here("gains", "--vehicle", "v2", "--controller-decay", "0.2")
    assert "decay 0.2 1/s as given: a 1 m step of the reference asks 178 of u_max 1000" in given.stdout
