"""The 6-DOF model of chapter 2, each property against a number computed independently here."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import quad

from blimp_core.models import params as P
from blimp_core.models.disturbances import parse_disturbances
from blimp_core.models.sixdof import (SixDofPlant, coriolis_force, coriolis_matrix, damping_matrix, equivalent_nominal,
                               euler_rate_matrix, lamb_k_factors, restoring_forces, rotation_body_to_ned)

V2 = P.V2_PHYSICAL


def lamb_by_quadrature(a: float, b: float) -> tuple[float, float, float]:
    """Lamb's factors from the ellipsoid integrals (Lamb 1932, art. 373), not from (2.18)'s closed form."""
    alpha0 = a * b * b * quad(lambda s: 1.0 / ((a * a + s) ** 1.5 * (b * b + s)), 0, np.inf)[0]
    beta0 = a * b * b * quad(lambda s: 1.0 / ((a * a + s) ** 0.5 * (b * b + s) ** 2), 0, np.inf)[0]
    k1, k2 = alpha0 / (2 - alpha0), beta0 / (2 - beta0)
    # k' for rotation about a transverse axis, Lamb's form in the semi-axes (not in e):
    kp = ((a * a - b * b) ** 2 * (beta0 - alpha0)) / (
        (a * a + b * b) * (2 * (a * a - b * b) - (a * a + b * b) * (beta0 - alpha0)))
    return k1, k2, kp


def test_k_factors_of_a_sphere():
    assert lamb_k_factors(1.0, 1.0) == pytest.approx((0.5, 0.5, 0.0), abs=1e-12)
    assert lamb_k_factors(0.3 * (1 + 1e-7), 0.3) == pytest.approx((0.5, 0.5, 0.0), abs=1e-6)


@pytest.mark.parametrize("ratio", [1.05, 1.2, 1.68, 2.0, 4.0, 8.0])
def test_k_factors_match_the_ellipsoid_integrals(ratio):
    assert lamb_k_factors(ratio, 1.0) == pytest.approx(lamb_by_quadrature(ratio, 1.0), rel=1e-6, abs=1e-9)


def test_k_factor_trend_of_figure_2_2():
    ratios = np.linspace(1.01, 10, 60)
    k = np.array([lamb_k_factors(r, 1.0) for r in ratios])
    assert np.all(np.diff(k[:, 0]) < 0), "k1 falls with the aspect ratio"
    assert np.all(np.diff(k[:, 1]) > 0), "k2 rises"
    assert np.all(np.diff(k[:, 2]) > 0), "k' rises"
    assert k[-1, 0] < 0.03 and k[-1, 1] > 0.95  # slender limit: k1 -> 0, k2 -> 1


def test_coriolis_matrix_is_skew_symmetric_and_force_is_its_product():
    plant = SixDofPlant(V2)
    rng = np.random.default_rng(3)
    for _ in range(20):
        xi = rng.normal(size=6)
        C = coriolis_matrix(plant.M, xi)
        assert np.allclose(C, -C.T, atol=1e-15)
        assert np.allclose(C @ xi, coriolis_force(plant.M.tolist(), xi), atol=1e-14)
        assert abs(xi @ C @ xi) < 1e-14


def test_matrices_of_the_thesis():
    D = damping_matrix(V2.damping_linear, V2.damping_quadratic, [1, -2, 0, 0, 0, 3])
    assert D[0, 0] == pytest.approx(0.07835 + 0.004) and D[1, 1] == pytest.approx(0.10269 + 0.012)
    R = rotation_body_to_ned(0.1, -0.2, 0.3)
    assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    # (2.7) inverts (2.6)
    phi, theta = 0.1, -0.2
    W = np.array([[1, 0, -math.sin(theta)], [0, math.cos(phi), math.cos(theta) * math.sin(phi)],
                  [0, -math.sin(phi), math.cos(theta) * math.cos(phi)]])
    assert np.allclose(euler_rate_matrix(phi, theta) @ W, np.eye(3))
    g = restoring_forces(2.0, 2.0, 0.1, 0.3, 0.0)
    assert g[:3] == pytest.approx([0, 0, 0]) and g[3] == pytest.approx(0.1 * 2.0 * math.sin(0.3))


def test_kinetic_energy_is_conserved_without_damping_restoring_or_input():
    phys = replace(V2, damping_linear=(0.0,) * 6, damping_quadratic=(0.0,) * 6)
    plant = SixDofPlant(phys, position=(0, 0, 2), gravity=False)
    plant.set_velocity_body(0.3, -0.1, 0.05, 0.2, -0.1, 0.4)
    e0 = plant.kinetic_energy()
    for _ in range(10_000):  # 100 s at 10 ms
        plant.step(0.01, (0, 0, 0, 0))
    assert abs(plant.kinetic_energy() - e0) / e0 < 1e-6


def test_neutral_buoyancy_and_zero_commands_stay_still():
    plant = SixDofPlant(V2, position=(0.6, -0.5, 3.0), yaw=0.7)
    for _ in range(6000):
        truth = plant.step(0.01, (0, 0, 0, 0))
    assert truth.position == pytest.approx((0.6, -0.5, 3.0), abs=1e-9)
    assert truth.euler == pytest.approx((0.0, 0.0, 0.7), abs=1e-12)


@pytest.mark.parametrize("axis", [0, 1])
def test_roll_or_pitch_offset_decays_back(axis):
    plant = SixDofPlant(V2, position=(0, 0, 2))
    plant.set_attitude(*(0.2 if i == axis else 0.0 for i in range(2)), 0.0)
    peaks = []
    for k in range(6000):
        truth = plant.step(0.01, (0, 0, 0, 0))
        if k % 1000 == 999:
            peaks.append(abs(truth.euler[axis]))
    assert peaks[-1] < 0.02 and peaks[-1] < peaks[0]


def test_pure_vertical_command_moves_only_vertically():
    plant = SixDofPlant(V2, position=(1.0, 2.0, 1.5), yaw=0.4)
    for _ in range(2000):
        truth = plant.step(0.01, (0, 300, 0, 300))
    assert truth.position[:2] == pytest.approx((1.0, 2.0), abs=1e-9)
    assert truth.euler == pytest.approx((0.0, 0.0, 0.4), abs=1e-9)
    assert truth.position[2] > 1.6


def yaw_after_forward_glide(phys) -> float:
    plant = SixDofPlant(phys, position=(0, 0, 2))
    plant.set_velocity_body(0.5, 0.02, 0.0)  # forward, with a small sideslip
    for _ in range(1000):
        truth = plant.step(0.01, (0, 0, 0, 0))
    return truth.euler[2]


def test_munk_moment_yaw_drift_needs_unequal_apparent_masses():
    """2.3.4.5: with m'_x != m'_y a forward glide turns away from its velocity; a sphere does not."""
    elongated = yaw_after_forward_glide(V2)
    sphere = yaw_after_forward_glide(replace(V2, semi_axis_long=0.4, semi_axis_short=0.4))
    plant = SixDofPlant(V2)
    assert plant.M[1, 1] > plant.M[0, 0]
    assert abs(elongated) > 0.05
    # sideslip to the right (FRD v > 0): the nose turns left, i.e. counter-clockwise: world yaw grows
    assert elongated > 0
    assert abs(sphere) < abs(elongated) / 100  # what is left comes from the CG offset (roll coupling)


def step_response(commands, index, sign, seconds):
    """Final rate and the time to 63.2 % of it (s) of one channel of the truth."""
    plant = SixDofPlant(V2, position=(0, 0, 2))
    rates, times = [], []
    for k in range(int(seconds / 0.01)):
        truth = plant.step(0.01, commands)
        rate = truth.velocity[index] if index < 3 else truth.angular_velocity[2]
        rates.append(rate)
        times.append(truth.t)
    final = rates[-1]
    t63 = next(t for t, r in zip(times, rates) if abs(r) >= 0.632 * abs(final))
    return final, t63


CM, DEG = 0.01, math.pi / 180


@pytest.mark.parametrize("name, commands, index, b, a, seconds", [
    ("vertical up, N=+100", (0, 100, 0, 100), 2, 0.0424 * CM, -0.0366, 200),  # Table 2.2, z' >= 0
    ("vertical down, N=-100", (0, -100, 0, -100), 2, 0.0628 * CM, -0.035, 200),  # z' < 0
    ("forward, u=+200", (100, 0, 100, 0), 0, 0.0822 * CM, -0.24, 30),  # (2.32)
    ("backward, u=-200", (-100, 0, -100, 0), 0, 0.0527 * CM, -0.24, 30),
    ("spin, v=+200", (-100, 0, 100, 0), 5, 0.0668 * DEG, -0.2, 30),  # (2.33); u_l = M3, u_r = M1
    ("spin, v=-200", (100, 0, -100, 0), 5, 0.0668 * DEG, -0.2, 30),
])
def test_open_loop_matches_the_v2_nominal_models_within_20_percent(name, commands, index, b, a, seconds):
    N = {0: commands[0] + commands[2], 2: commands[1], 5: commands[2] - commands[0]}[index]
    final, t63 = step_response(commands, index, 1, seconds)
    expected_rate = b * N / abs(a)
    if index == 5:
        final = -final  # a positive v turns clockwise: negative world yaw rate
    assert final == pytest.approx(expected_rate, rel=0.20), name
    assert t63 == pytest.approx(1 / abs(a), rel=0.20), name


def test_equivalent_nominal_helper_matches_the_tables():
    eq = equivalent_nominal(V2)
    assert eq.a_z == pytest.approx(-0.0358, rel=0.03)
    assert (eq.b_z_up, eq.b_z_down) == pytest.approx((0.0424 * CM, 0.0628 * CM), rel=0.01)
    assert (eq.a_x, eq.a_y, eq.a_psi) == pytest.approx((-0.24, -0.24, -0.2), rel=0.01)
    assert (eq.b_pos, eq.b_neg, eq.b_psi) == pytest.approx((0.0822 * CM, 0.0527 * CM, 0.0668 * DEG), rel=0.01)


def test_same_seed_same_flight():
    table = {"force_x": [{"type": "noise", "std": 0.01, "seed": 4}], "buoyancy": [{"type": "constant", "value": 0.01}],
             "force_y": [{"type": "impulse", "time": 1.0, "value": 0.2, "duration": 0.5}]}
    runs = []
    for _ in range(2):
        plant = SixDofPlant(V2, parse_disturbances(table), position=(0, 0, 2))
        runs.append([plant.step(0.01, (50, 20, 60, 20)).position for _ in range(500)])
    assert runs[0] == runs[1]
    assert runs[0][-1][2] > 2.0  # the buoyancy excess lifts it


def test_world_frame_boundary():
    """Forward thrust at yaw 90 degrees moves +y in the world frame (z up, yaw counter-clockwise)."""
    plant = SixDofPlant(V2, position=(0, 0, 2), yaw=math.pi / 2)
    for _ in range(500):
        truth = plant.step(0.01, (200, 0, 200, 0))
    assert truth.position[1] > 0.2 and abs(truth.position[0]) < 1e-6
    qx, qy, qz, qw = truth.quaternion_xyzw
    assert 2 * math.atan2(qz, qw) == pytest.approx(math.pi / 2, abs=1e-3)
