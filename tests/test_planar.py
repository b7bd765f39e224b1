"""The planar chain of chapter 4: equations, and the thesis's simulations 4.5.2.1-4.5.3 (from the CSV)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from blimp_core.models import params
from blimp_core.gnc.planar import (CubicTrajectory, PlanarController, PlanarGains, applied_inputs, delta, delta_c,
                               inputs_from_virtual, motor_split, point_q, theta_matrix, virtual_input)
from blimp_core.analysis.scenarios import PLANAR_COLUMNS, read_csv, run_planar, write_csv
from blimp_core.analysis.scenario_files import NAMED
from conftest import blimp

V2 = params.V2_PLANAR


def test_point_q_and_theta():
    assert point_q(1.0, 2.0, math.pi / 2, 0.05) == pytest.approx((1.0, 2.05))
    for psi in np.linspace(-3, 3, 13):
        T = np.array(theta_matrix(psi, 0.05, V2.b_psi))
        assert np.linalg.det(T) == pytest.approx(0.05 * V2.b_psi)  # singular only at q = 0
    assert np.linalg.det(np.array(theta_matrix(0.3, 0.0, V2.b_psi))) == 0.0
    with pytest.raises(ValueError, match="q = 0 makes Theta singular"):
        inputs_from_virtual(V2, 0.3, (0.01, 0.02), q=0.0)
    with pytest.raises(ValueError, match="q = 0 makes Theta singular"):
        PlanarController(V2, PlanarGains(q=0.0))


@pytest.mark.parametrize("u, v", [(300.0, -120.0), (-250.0, 40.0), (0.0, 500.0)])
def test_inverse_of_theta_with_the_sign_dependent_b(u, v):
    U = virtual_input(V2, 0.7, u, v)
    assert inputs_from_virtual(V2, 0.7, U) == pytest.approx((u, v))


def test_delta_terms_vanish_without_rotation_and_match_4_7():
    assert delta(V2, 0.4, 0.0) == (0.0, 0.0)
    psi, pd, q = 0.4, 0.3, 0.05
    c, s = math.cos(psi), math.sin(psi)
    a = V2.a_x  # kappa_1 = kappa_2 = a_x, kappa_3 = 0
    assert delta(V2, psi, pd) == pytest.approx((a * q * s * pd - q * c * pd**2 - q * s * V2.a_psi * pd,
                                                -a * q * c * pd - q * s * pd**2 + q * c * V2.a_psi * pd))
    assert delta_c(V2, psi, 0.1, -0.2, pd) == pytest.approx((a * 0.1 + (-q * c * pd - q * s * V2.a_psi) * pd,
                                                             a * -0.2 + (-q * s * pd + q * c * V2.a_psi) * pd))


def horizontal_thrusts(u_left: int, u_right: int) -> tuple[float, float]:
    """The plant's thrusts (N) of the left (M3) and right (M1) motors, from the 6-DOF model's own map."""
    from blimp_core.models.sixdof import motor_thrusts
    right, _, left, _ = motor_thrusts(params.V2_PHYSICAL, (u_right, 0, u_left, 0))
    return left, right


def test_a_pure_spin_pushes_the_hull_nowhere():
    """Mixed in commands, v = 1000 (+500 / -500) would push forward by (k+ - k-) 500 = 0.048 N, half the
    push of the push sweep; mixed in thrust the two motors' thrusts cancel (to a command's rounding)."""
    left, right = motor_split(V2, 0.0, 1000.0)
    assert left > 0 > right and left < -right  # the reverse motor works harder
    t_left, t_right = horizontal_thrusts(left, right)
    assert abs(t_left + t_right) < params.V2_PHYSICAL.k_horizontal[0]  # under one command's thrust
    # what the model sees of it: no surge, the spin asked for
    u, v = applied_inputs(V2, left, right)
    assert abs(u) < 1.5 and v == pytest.approx(1000.0, abs=1.5)


def test_a_pure_surge_is_shared_equally_and_the_model_sees_b_u():
    left, right = motor_split(V2, 300.0, 0.0)
    assert (left, right) == (150, 150)
    assert applied_inputs(V2, left, right) == pytest.approx((300.0, 0.0))
    left, right = motor_split(V2, -300.0, 0.0)
    assert (left, right) == (-150, -150)


def test_the_split_inverts_the_models_surge_and_spin():
    for u, v in ((200.0, 150.0), (-120.0, 300.0), (50.0, -400.0), (-80.0, -60.0)):
        left, right = motor_split(V2, u, v)
        t_left, t_right = (V2.b(c) * c for c in (left, right))  # each motor's b(u_i) u_i of (2.32)
        assert t_left + t_right == pytest.approx(V2.b(u) * u, abs=2 * V2.b_pos)
        assert (t_left - t_right) / ((V2.b_pos + V2.b_neg) / 2) == pytest.approx(v, abs=2)
        assert applied_inputs(V2, left, right) == pytest.approx((u, v), abs=3)


def test_a_split_beyond_the_motors_scales_both_and_keeps_the_direction():
    left, right = motor_split(V2, 1800.0, 600.0)
    assert max(abs(left), abs(right)) == V2.u_max
    u, v = applied_inputs(V2, left, right)
    assert v / u == pytest.approx(600.0 / 1800.0, rel=0.01)
    assert motor_split(V2, -3000.0, 0.0) == (-V2.u_max, -V2.u_max)


def test_cubic_trajectory_boundary_conditions():
    path = CubicTrajectory(5.0, 35.0, 0.3, -2.0)
    assert path.sample(5.0) == pytest.approx((0.3, 0.0, 6 * -2.3 / 900))
    assert path.sample(35.0)[:2] == pytest.approx((-2.0, 0.0))
    assert path.sample(20.0)[0] == pytest.approx(0.3 - 2.3 / 2)
    # the derivatives are those of the position (finite differences)
    for t in (7.0, 19.0, 33.0):
        h = 1e-5
        p0, p1 = path.sample(t - h), path.sample(t + h)
        assert path.sample(t)[1] == pytest.approx((p1[0] - p0[0]) / (2 * h), rel=1e-6)
        assert path.sample(t)[2] == pytest.approx((p1[1] - p0[1]) / (2 * h), rel=1e-5)


def csv_of(tmp_path, name, **changes):
    path = tmp_path / f"{name}{'-nocomp' if changes else ''}.csv"
    write_csv(run_planar(replace(NAMED[name], **changes)), path, PLANAR_COLUMNS)
    return read_csv(path)


def q_error(d):
    return np.hypot(d["s"] - d["s_ref"], d["r"] - d["r_ref"])


def test_planar_1_estimates_follow_the_steps(tmp_path):
    """4.5.2.1. The thesis: the estimates converge within 5 s of the start and of every step. Here
    they do at the steps (50 s: d_r, 100 s: d_s); at the start they take 10-15 s, because the first
    turn saturates the spin (v = 2000 for 2.4 s) and the estimator sees the saturated motion."""
    d = csv_of(tmp_path, "planar-1")
    t = d["t"]
    for start, end, channel, value in ((50.0, 100.0, "d_r_hat", 0.02), (100.0, 150.0, "d_s_hat", -0.01)):
        sel = (t >= start + 5.0) & (t < end)
        assert np.all(np.abs(d[channel][sel] - value) <= 0.1 * abs(value)), channel
    for channel, value in (("d_s_hat", 0.02), ("d_r_hat", -0.01)):
        sel = (t >= 15.0) & (t < 50.0)
        assert np.all(np.abs(d[channel][sel] - value) <= 0.1 * abs(value)), channel
    assert q_error(d)[-1] < 0.01
    nocomp = csv_of(tmp_path, "planar-1", compensation=False)
    assert np.all(q_error(nocomp)[nocomp["t"] >= 30.0] > 0.10)


@pytest.mark.parametrize("name", ["planar-2", "planar-3"])
def test_planar_2_and_3_hold_the_point(tmp_path, name):
    comp, nocomp = csv_of(tmp_path, name), csv_of(tmp_path, name, compensation=False)
    last = comp["t"] >= comp["t"][-1] - 50.0
    worst = q_error(comp)[last].max()
    assert worst < 0.03
    assert worst * 10 <= q_error(nocomp)[last].max()


def test_tracking_a_cubic(tmp_path):
    d = csv_of(tmp_path, "tracking")
    t, err = d["t"], q_error(d)
    assert err[t <= 30.0].max() < 0.05
    assert err[t >= 40.0].max() < 0.01
    assert d["s_ref"][-1] == -2.0 and d["r_ref"][-1] == 2.0


def test_scenario_command_runs_a_planar_scenario(tmp_path):
    result = blimp("scenario", "tracking", "--csv", str(tmp_path / "t.csv"), "--plot", str(tmp_path / "t.png"),
                   timeout=120)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "t.csv").read_text().splitlines()[0] == ",".join(PLANAR_COLUMNS)
    assert (tmp_path / "t.png").read_bytes()[:4] == b"\x89PNG"
