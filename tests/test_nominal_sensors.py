"""Nominal plants (3.1)/(4.1), disturbances as data, simulated sensors, parameter files."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from blimp_core.models import params as P
from blimp_core.models.disturbances import DisturbanceError, parse_disturbances
from blimp_core.models.nominal import (AltitudePlant, PlanarPlant, PlanarState, kappa_1, kappa_2, kappa_3,
                                planar_accelerations, switching_signal)
from blimp_core.models.sensors import Dropout, MocapSensor, UltrasonicSensor
from blimp_core.models.sixdof import SixDofPlant


def test_switching_rule_3_3():
    assert [switching_signal(u, zd) for u, zd in [(0, 0), (5, -1), (-5, 0), (-5, -1)]] == [1, 2, 3, 4]
    # the prototype's sets line up with Table 2.1: sigma 1 is (u >= 0, z' >= 0)
    assert P.PROTOTYPE_ALTITUDE.a[0] == -0.34316 and P.PROTOTYPE_ALTITUDE.b[0] == pytest.approx(0.0006149)


def step_solution(t, z0, N, a, b, tau):
    """(2.31): the delayed step response of (2.30) in one mode."""
    s = t - tau
    return z0 if s <= 0 else z0 + N * (b / a**2 * math.exp(a * s) - b / a**2 - b / a * s)


def test_altitude_plant_follows_the_delayed_step_solution_2_31():
    model = P.PROTOTYPE_ALTITUDE
    plant = AltitudePlant(model, z0=1.0, floor=None)
    N = 100
    for k in range(1, 201):
        z, _ = plant.step(0.05, N)
        expected = step_solution(0.05 * k, 1.0, N, model.a[0], model.b[0], model.tau_nom)
        assert z == pytest.approx(expected, abs=1e-9)
    assert plant.sigma == 1


def test_time_varying_delay_and_disturbance_reach_the_dynamics():
    delay = P.PROTOTYPE_REAL_DELAY
    assert delay.at(0.0) == 0.6 and delay.at(math.pi / 2) == pytest.approx(0.8)
    dist = parse_disturbances({"d_z": [{"type": "constant", "value": 5.0}]})
    plant = AltitudePlant(P.PROTOTYPE_REAL_ALTITUDE, delay, dist, z0=0.0)
    plant.step(0.1, 0)
    assert plant.z > 0  # d_z > 0: buoyancy wins, it lifts off the floor
    still = AltitudePlant(P.PROTOTYPE_REAL_ALTITUDE, delay, z0=0.0)
    for _ in range(5):  # commands issued in [0, 0.5) s reach the dynamics after 0.6 s or later
        still.step(0.1, 200)
        assert still.z == 0.0
    for _ in range(10):
        still.step(0.1, 200)
    assert still.z > 0


def test_floor_holds_a_heavy_blimp():
    dist = parse_disturbances({"d_z": [{"type": "constant", "value": -20.0}]})
    plant = AltitudePlant(P.V2_ALTITUDE, disturbances=dist, z0=0.0)
    for _ in range(100):
        plant.step(0.01, 0)
    assert plant.z == 0.0 and plant.z_dot == 0.0


def test_kappa_terms_and_planar_accelerations_4_1():
    a_x, a_y, psi = -0.3, -0.1, 0.4
    c, s = math.cos(psi), math.sin(psi)
    assert kappa_1(a_x, a_y, psi) == pytest.approx(a_x * c * c + a_y * s * s)
    assert kappa_2(a_x, a_y, psi) == pytest.approx(a_y * c * c + a_x * s * s)
    assert kappa_3(a_x, a_y, psi) == pytest.approx(a_x * c * s - a_y * c * s)
    model = P.PlanarModel(a_x=a_x, a_y=a_y, a_psi=-0.2, b_pos=0.001, b_neg=0.0005, b_psi=0.002, u_max=1000)
    xa, ya, pa = planar_accelerations(model, psi, 0.2, -0.1, 0.05, -100, 30, 0.01, 0.02, 0.003)
    assert xa == pytest.approx(c * 0.0005 * -100 + kappa_1(a_x, a_y, psi) * 0.2 + kappa_3(a_x, a_y, psi) * -0.1 + 0.01)
    assert ya == pytest.approx(s * 0.0005 * -100 + kappa_2(a_x, a_y, psi) * -0.1 + kappa_3(a_x, a_y, psi) * 0.2 + 0.02)
    assert pa == pytest.approx(0.002 * 30 - 0.2 * 0.05 + 0.003)


def test_planar_plant_reaches_the_closed_form_speed():
    model = P.V2_PLANAR
    plant = PlanarPlant(model, state=PlanarState(psi=math.pi / 6))
    for _ in range(1000):
        state = plant.step(0.01, 300, 0)
    speed = model.b_pos * 300 / -model.a_x * (1 - math.exp(model.a_x * 10.0))
    assert math.hypot(state.x_dot, state.y_dot) == pytest.approx(speed, rel=1e-6)
    assert math.atan2(state.y_dot, state.x_dot) == pytest.approx(math.pi / 6)


def test_disturbance_terms_from_toml():
    text = '''
    [disturbance]
    d_z = [{type="constant", value=5.0}, {type="step", time=100.0, value=-15.0},
           {type="sine", amplitude=8.0, omega=0.1, phase=0.0}, {type="impulse", time=50.0, value=0.4, duration=0.5}]
    d_x = [{type="noise", std=0.03, seed=1}]
    '''
    dist = parse_disturbances(tomllib.loads(text)["disturbance"])
    assert dist.value("d_z", 10.0) == pytest.approx(5.0 + 8.0 * math.sin(1.0))
    assert dist.value("d_z", 50.2) == pytest.approx(5.0 + 8.0 * math.sin(5.02) + 0.4)
    assert dist.value("d_z", 150.0) == pytest.approx(-10.0 + 8.0 * math.sin(15.0))
    assert dist.value("d_y", 3.0) == 0.0
    forward = [dist.value("d_x", 0.01 * k) for k in range(3000)]
    again = parse_disturbances(tomllib.loads(text)["disturbance"])
    backward = [again.value("d_x", 0.01 * k) for k in reversed(range(3000))][::-1]
    assert forward == backward  # the same noise whatever the order of the queries
    assert np.std(forward) == pytest.approx(0.03, rel=0.1)


@pytest.mark.parametrize("table, message", [
    ({"d_q": []}, "unknown channel 'd_q'"),
    ({"d_z": [{"type": "sinus"}]}, "disturbance.d_z[0]: unknown type 'sinus'"),
    ({"d_z": [{"type": "step", "value": 1.0}]}, "disturbance.d_z[0]: step needs 'time'"),
    ({"d_x": [{"type": "constant", "value": 1.0}, {"type": "constant", "value": "a"}]}, "d_x[1] value"),
    ({"d_x": [{"type": "constant", "value": 1.0, "amp": 2}]}, "constant has no field 'amp'"),
    ({"d_x": {"type": "constant"}}, "expected a list of terms"),
])
def test_disturbance_errors_name_the_term(table, message):
    with pytest.raises(DisturbanceError, match=None) as info:
        parse_disturbances(table)
    assert message in str(info.value)


def test_mocap_rate_noise_latency_dropouts_and_outliers():
    plant = SixDofPlant(P.V2_PHYSICAL, position=(1.0, 2.0, 3.0))
    sensor = MocapSensor(rate=100, noise_std=0.001, latency=0.03, dropouts=(Dropout(2.0, 0.5),),
                         outlier_rate=0.05, outlier_distance=0.5, seed=7)
    frames, delivered_at = [], []
    for _ in range(10_000):  # 10 s at 1 kHz
        truth = plant.step(0.001, (0, 0, 0, 0))
        for f in sensor.sample(truth):
            frames.append(f)
            delivered_at.append(truth.t)
    assert len(frames) == pytest.approx(1000, abs=4)
    stamps = np.array([f.stamp for f in frames])
    assert np.allclose(np.diff(stamps[1:]), 0.01, atol=1e-9)  # on the 100 Hz grid after the first
    assert np.allclose(np.array(delivered_at) - stamps, 0.03, atol=1.5e-3)
    err = np.array([np.linalg.norm(np.subtract(f.position, (1.0, 2.0, 3.0))) for f in frames])
    outliers = err > 0.25
    assert 0.03 < outliers.mean() < 0.07
    assert np.all(np.abs(err[outliers] - 0.5) < 0.01)
    clean = np.array([np.subtract(f.position, (1.0, 2.0, 3.0)) for f, o in zip(frames, outliers) if not o])
    assert clean.std() == pytest.approx(0.001, rel=0.1)
    invalid = [f.stamp for f in frames if not f.valid]
    assert invalid and min(invalid) >= 2.0 - 1e-9 and max(invalid) < 2.5 and len(invalid) == pytest.approx(50, abs=1)


def test_ultrasonic_resolution_rate_and_false_detections():
    sensor = UltrasonicSensor(rate=10, false_rate=0.1, seed=2)
    readings = [r for k in range(10_000) if (r := sensor.sample(0.01 * k, 1.2345)) is not None]
    assert len(readings) == 1000
    assert all(abs(r / 0.0254 - round(r / 0.0254)) < 1e-9 for r in readings)
    true = round(1.2345 / 0.0254) * 0.0254
    assert np.mean([abs(r - true) > 1e-9 for r in readings]) == pytest.approx(0.1, abs=0.03)
    assert UltrasonicSensor().sample(0.0, 9.0) == pytest.approx(round(6.45 / 0.0254) * 0.0254)


def test_parameter_file_with_base_and_errors(tmp_path):
    path = tmp_path / "ident.toml"
    path.write_text('[altitude]\nbase = "v2"\ntau_nom = 0.1\n[planar]\nbase = "v2"\nb_psi = 0.002\n[fit]\nrms = 0.1\n')
    loaded = P.load_param_file(path)
    assert loaded["altitude"].tau_nom == 0.1 and loaded["altitude"].a == P.V2_ALTITUDE.a
    assert loaded["planar"].b_psi == 0.002 and loaded["planar"].a_x == -0.24
    path.write_text('[planar]\nbase = "v2"\nbpsi = 0.002\n')
    with pytest.raises(P.ParamError, match=r"\[planar\]: unknown key 'bpsi'"):
        P.load_param_file(path)
    path.write_text('[altitude]\nbase = "v3"\n')
    with pytest.raises(P.ParamError, match="unknown set 'v3'"):
        P.load_param_file(path)


def test_vehicle_section_of_a_deployment(tmp_path):
    from blimp_core.base import config

    (tmp_path / "ident.toml").write_text('[altitude]\nbase = "v2"\ntau_nom = 0.03\n')
    config_path = tmp_path / "d.toml"
    config_path.write_text('[deployment]\nname = "t"\n[vehicle]\nmodel = "v2"\nparams_file = "ident.toml"\n')
    dep = config.load(config_path)
    chosen = P.vehicle_params(dep["vehicle"])
    assert chosen.altitude.tau_nom == 0.03 and chosen.planar == P.V2_PLANAR and chosen.physical == P.V2_PHYSICAL
    proto = P.vehicle_params({"model": "prototype", "params_file": ""})
    assert proto.altitude == P.PROTOTYPE_ALTITUDE and proto.altitude.u_max == 255
    with pytest.raises(config.ConfigError, match=r"\[vehicle\] model: expected one of 'prototype', 'v2'"):
        config.load(config_path, ["vehicle.model=v3"])


def test_parameter_files_are_found_beside_the_deployment_and_say_what_they_are(tmp_path, monkeypatch):
    """A relative params_file is the deployment file's neighbour, whatever folder a process runs in
    (with --set, the working directory's, as a shell would take it); the controllers' models and the
    simulated blimp are separate keys, and a [physical] table in the controllers' file is refused."""
    from blimp_core.base import config

    (tmp_path / "deploy").mkdir()
    (tmp_path / "deploy" / "ident.toml").write_text('[altitude]\nbase = "v2"\ntau_nom = 0.03\n')
    (tmp_path / "deploy" / "heavier.toml").write_text('[physical]\nbase = "v2"\nmass = 0.5\n')
    (tmp_path / "deploy" / "d.toml").write_text('[deployment]\nname = "t"\n[vehicle]\nparams_file = "ident.toml"\n'
                                                '[sim]\nplant_params = "heavier.toml"\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    dep = config.load(tmp_path / "deploy" / "d.toml")
    assert dep["vehicle"]["params_file"] == str(tmp_path / "deploy" / "ident.toml")
    controllers, plant = P.vehicle_params(dep["vehicle"]), P.plant_params(dep["vehicle"], dep["sim"])
    assert controllers.altitude.tau_nom == 0.03 and controllers.physical == P.V2_PHYSICAL  # not the heavier blimp
    assert plant.physical.mass == 0.5 and plant.altitude == P.V2_ALTITUDE  # not the identified model
    (elsewhere / "mine.toml").write_text('[planar]\nbase = "v2"\na_x = -0.3\n')
    dep = config.load(tmp_path / "deploy" / "d.toml", ["vehicle.params_file=mine.toml"])
    assert dep["vehicle"]["params_file"] == str(elsewhere / "mine.toml")
    assert P.vehicle_params(dep["vehicle"]).planar.a_x == -0.3
    with pytest.raises(P.ParamError, match="elsewhere/heavier.toml: no such parameter file"):  # --set: the cwd's
        P.vehicle_params(config.load(tmp_path / "deploy" / "d.toml", ["vehicle.params_file=heavier.toml"])["vehicle"])
    dep = config.load(tmp_path / "deploy" / "d.toml", [f"vehicle.params_file={tmp_path / 'deploy' / 'heavier.toml'}"])
    with pytest.raises(P.ParamError, match=r"heavier.toml: \[physical\] describes a simulated blimp.*\[sim\] plant_params"):
        P.vehicle_params(dep["vehicle"])


def test_identify_merges_into_its_own_file_and_refuses_a_plant_file(tmp_path):
    from apps.cli.identify_cmd import IdentifyError, write_params

    path = tmp_path / "params.toml"
    write_params(path, {"altitude": {"base": "v2", "tau_nom": 0.05}, "fit": {"altitude_rms": 0.001}})
    write_params(path, {"planar": {"base": "v2", "a_x": -0.3}, "fit": {"planar_rms": 0.002}})
    loaded = P.load_param_file(path)
    assert loaded["altitude"].tau_nom == 0.05 and loaded["planar"].a_x == -0.3  # the first fit kept
    assert 'altitude_rms = 0.001' in path.read_text() and 'planar_rms = 0.002' in path.read_text()
    plant = tmp_path / "plant.toml"
    plant.write_text('[physical]\nbase = "v2"\nmass = 0.5\n[altitude]\nbase = "v2"\n')
    with pytest.raises(IdentifyError, match=r"plant.toml: has \[physical\].*\[sim\] plant_params"):
        write_params(plant, {"altitude": {"tau_nom": 0.05}})
    assert "mass = 0.5" in plant.read_text()  # untouched
