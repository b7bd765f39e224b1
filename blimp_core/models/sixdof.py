"""The 6-DOF blimp model of chapter 2: M xi' + C(xi) xi + D(xi) xi + g(eta) = tau (2.10).

Internally the thesis's frames: NED navigation frame, body frame forward-right-down with its origin
at the centre of buoyancy. At the boundary (`TrueState`, initial conditions) the world frame of the bus:
x forward, y left, z up (the NED frame turned by pi about x), yaw counter-clockwise seen from above:
world (x, y, z) = (x_n, -y_n, -z_n), (roll, pitch, yaw) = (phi, -theta, -psi).

The matrix functions below are the thesis's equations as printed (for tests and reading); the
integrator uses their products written out with floats (`coriolis_force` = C(xi) xi, ...), which a
test checks against the matrices, because numpy's per-call overhead would cost 10x in a 6x6 loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from blimp_core.models.disturbances import Disturbances
from blimp_core.models.params import BlimpPhysical

# ---------------------------------------------------------------- added inertia (2.17), (2.18)


def eccentricity(a: float, b: float) -> float:
    """e = sqrt(1 - (b/a)^2) of the spheroid, a >= b (2.18)."""
    if not a >= b > 0:
        raise ValueError(f"need a >= b > 0, got a={a}, b={b}")
    return math.sqrt(1.0 - (b / a) ** 2)


def lamb_alpha_beta(e: float) -> tuple[float, float]:
    """alpha_0, beta_0 of (2.18); a series near the sphere, where the closed form cancels."""
    if e < 0.2:
        e2 = e * e
        alpha0 = 2 * (1 - e2) * sum(e2 ** (n - 1) / (2 * n + 1) for n in range(1, 30))
        beta0 = sum(2 * e2 ** (n - 1) / ((2 * n - 1) * (2 * n + 1)) for n in range(1, 30))
        return alpha0, beta0
    log_term = math.log((1 + e) / (1 - e))
    alpha0 = 2 * (1 - e * e) / e**3 * (0.5 * log_term - e)
    beta0 = 1 / e**2 - (1 - e * e) / (2 * e**3) * log_term
    return alpha0, beta0


def lamb_k_factors(a: float, b: float) -> tuple[float, float, float]:
    """Lamb's k1, k2, k' of a spheroid with semi-axes a >= b (2.18); a sphere gives 0.5, 0.5, 0."""
    e = eccentricity(a, b)
    alpha0, beta0 = lamb_alpha_beta(e)
    k1 = alpha0 / (2 - alpha0)
    k2 = beta0 / (2 - beta0)
    e2 = e * e
    diff = beta0 - alpha0
    denominator = (2 - e2) * (2 * e2 - (2 - e2) * diff)
    k_prime = 0.0 if e2 == 0 else e2 * e2 * diff / denominator
    return k1, k2, k_prime


def displaced_air_inertia(rho: float, a: float, b: float) -> float:
    """I_zh = 4/15 pi rho a b^2 (a^2 + b^2), moment of inertia of the displaced air (2.17)."""
    return 4.0 / 15.0 * math.pi * rho * a * b * b * (a * a + b * b)


def added_inertia(k1: float, k2: float, k_prime: float, displaced_mass: float, i_zh: float) -> np.ndarray:
    """diag(m_Ax, m_Ay, m_Az, I_Ax, I_Ay, I_Az) (2.17). Lamb's factors scale the displaced air's mass
    (the thesis writes the blimp's mass m, equal to it at neutral buoyancy)."""
    return np.diag([k1 * displaced_mass, k2 * displaced_mass, k2 * displaced_mass,
                    0.0, k_prime * i_zh, k_prime * i_zh])


# ---------------------------------------------------------------- inertia, Coriolis, damping, restoring


def skew(x) -> np.ndarray:
    """S(x): S(x) y = x ^ y (Definition 2.2)."""
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])


def rigid_body_inertia(m: float, z_g: float, inertia: tuple[float, float, float]) -> np.ndarray:
    """M_RB with the CG at (0, 0, z_G) and two planes of symmetry (2.15)."""
    ix, iy, iz = inertia
    return np.array([
        [m, 0, 0, 0, m * z_g, 0],
        [0, m, 0, -m * z_g, 0, 0],
        [0, 0, m, 0, 0, 0],
        [0, -m * z_g, 0, ix, 0, 0],
        [m * z_g, 0, 0, 0, iy, 0],
        [0, 0, 0, 0, 0, iz],
    ], dtype=float)


def inertia_matrix(m_rb: np.ndarray, m_added: np.ndarray) -> np.ndarray:
    """M = M_RB + M_Added (2.16)."""
    return m_rb + m_added


def coriolis_matrix(M: np.ndarray, xi) -> np.ndarray:
    """C(xi) built from the blocks of M (2.19)."""
    v, w = np.asarray(xi[:3], float), np.asarray(xi[3:], float)
    p = M[:3, :3] @ v + M[:3, 3:] @ w
    h = M[3:, :3] @ v + M[3:, 3:] @ w
    C = np.zeros((6, 6))
    C[:3, 3:] = -skew(p)
    C[3:, :3] = -skew(p)
    C[3:, 3:] = -skew(h)
    return C


def damping_matrix(linear, quadratic, xi) -> np.ndarray:
    """D(xi) = -diag(D_i + D_i2 |xi_i|) (2.14), with the thesis's D <= 0."""
    return -np.diag([d1 + d2 * abs(x) for d1, d2, x in zip(linear, quadratic, xi)])


def restoring_forces(f_g: float, f_b: float, z_g: float, phi: float, theta: float) -> np.ndarray:
    """g(eta) of (2.12), CG at z_G below CB."""
    return -np.array([
        -(f_g - f_b) * math.sin(theta),
        (f_g - f_b) * math.cos(theta) * math.sin(phi),
        (f_g - f_b) * math.cos(theta) * math.cos(phi),
        -z_g * f_g * math.cos(theta) * math.sin(phi),
        -z_g * f_g * math.sin(theta),
        0.0,
    ])


def rotation_body_to_ned(phi: float, theta: float, psi: float) -> np.ndarray:
    """R_n^b(eta_2) of (2.4): v^n = R v^b."""
    cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    return np.array([
        [cp * ct, cp * sf * st - cf * sp, sf * sp + cf * cp * st],
        [ct * sp, cf * cp + sf * sp * st, cf * sp * st - cp * sf],
        [-st, ct * sf, cf * ct],
    ])


def euler_rate_matrix(phi: float, theta: float) -> np.ndarray:
    """T_n^b(eta_2) of (2.7): (phi', theta', psi') = T omega^b."""
    cf, sf, ct, tt = math.cos(phi), math.sin(phi), math.cos(theta), math.tan(theta)
    return np.array([[1, sf * tt, cf * tt], [0, cf, -sf], [0, sf / ct, cf / ct]])


# ---------------------------------------------------------------- the products, written out


def coriolis_force(M, xi) -> tuple[float, ...]:
    """C(xi) xi of (2.19) for M of the form (2.16): (omega ^ p, omega ^ h + v ^ p) with the momenta
    p = M11 v + M12 omega, h = M21 v + M22 omega (only the non-zero entries of (2.16) are read)."""
    u, v, w, p, q, r = xi
    lin0 = M[0][0] * u + M[0][4] * q
    lin1 = M[1][1] * v + M[1][3] * p
    lin2 = M[2][2] * w
    ang0 = M[3][1] * v + M[3][3] * p
    ang1 = M[4][0] * u + M[4][4] * q
    ang2 = M[5][5] * r
    return (
        q * lin2 - r * lin1,
        r * lin0 - p * lin2,
        p * lin1 - q * lin0,
        (v * lin2 - w * lin1) + (q * ang2 - r * ang1),
        (w * lin0 - u * lin2) + (r * ang0 - p * ang2),
        (u * lin1 - v * lin0) + (p * ang1 - q * ang0),
    )


def motor_thrusts(phys: BlimpPhysical, motors) -> tuple[float, float, float, float]:
    """Thrust of M1..M4 (N) from their lagged commands, with per-direction gains."""
    kv, kh = phys.k_vertical, phys.k_horizontal
    return tuple((k[0] if c >= 0 else k[1]) * c for c, k in zip(motors, (kh, kv, kh, kv)))


def propulsion(phys: BlimpPhysical, thrusts) -> tuple[float, ...]:
    """tau^b (2.13) of the motors of Figure 2.3: M1 (right, y = +l) and M3 (left, y = -l) push along
    X_b, M2/M4 (x = +-offset) push up (-Z_b); all at depth z_m below CB."""
    f1, f2, f3, f4 = thrusts
    l, zm, xo = phys.half_distance, phys.motor_depth, phys.vertical_offset_x
    fx = f1 + f3
    fz = -(f2 + f4)
    # moments r ^ f: horizontal pair at (0, +-l, zm) with f = (f, 0, 0); vertical at (+-xo, 0, zm), f = (0, 0, -f)
    tx = 0.0
    ty = zm * fx + (xo * f2 - xo * f4)
    tz = -l * f1 + l * f3  # (f_left - f_right) l
    return (fx, 0.0, fz, tx, ty, tz)


# ---------------------------------------------------------------- the plant


@dataclass
class TrueState:
    """Ground truth in the world frame (x fwd, y left, z up; yaw counter-clockwise)."""

    t: float
    position: tuple[float, float, float]
    euler: tuple[float, float, float]  # roll, pitch, yaw
    velocity: tuple[float, float, float]  # world frame
    angular_velocity: tuple[float, float, float]  # body frame (forward-left-up)
    motors: tuple[float, float, float, float]  # lagged commands in force at the motors

    @property
    def quaternion_xyzw(self) -> tuple[float, float, float, float]:
        return quaternion_from_euler(*self.euler)


def quaternion_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the z-y'-x'' rotation (roll, pitch, yaw)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy)


class SixDofPlant:
    """The 6-DOF blimp: step(dt, motor_commands) -> TrueState, RK4 with fixed sub-steps.

    Disturbance channels (world frame): force_x/y/z (N), torque_z (N m), buoyancy (N of lift).
    Options for tests: gravity=False drops the restoring forces (2.12).
    """

    def __init__(self, phys: BlimpPhysical, disturbances: Disturbances | None = None,
                 position=(0.0, 0.0, 0.0), yaw: float = 0.0, substeps: int = 1, gravity: bool = True,
                 floor: float | None = None):
        self.phys = phys
        self.disturbances = disturbances or Disturbances()
        k1, k2, kp = lamb_k_factors(phys.semi_axis_long, phys.semi_axis_short)
        displaced = phys.rho_air * phys.volume
        i_zh = displaced_air_inertia(phys.rho_air, phys.semi_axis_long, phys.semi_axis_short)
        self.M = inertia_matrix(rigid_body_inertia(phys.mass, phys.z_g, phys.inertia),
                                added_inertia(k1, k2, kp, displaced, i_zh))
        self._M = self.M.tolist()
        Minv = np.linalg.inv(self.M)
        sparsity = (self.M != 0) | np.eye(6, dtype=bool)
        if np.any(np.abs(Minv[~sparsity]) > 1e-12):
            raise ValueError("inertia matrix does not have the structure of (2.16)")
        self._Minv = Minv.tolist()
        self._disturbed = any(ch in self.disturbances for ch in
                              ("force_x", "force_y", "force_z", "torque_z", "buoyancy"))
        self.f_g = phys.mass * phys.g
        self.f_b = displaced * phys.g
        self.gravity = gravity
        self.floor = floor
        self.substeps = substeps
        self.t = 0.0
        x, y, z = position
        # state: eta (NED) + xi (body FRD) + 4 motor states
        self.state = [x, -y, -z, 0.0, 0.0, -yaw, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

    # -------------------------------------------------------- dynamics

    def set_velocity_body(self, u: float, v: float, w: float, p: float = 0.0, q: float = 0.0, r: float = 0.0):
        """Set xi^b in the thesis's body frame (FRD), e.g. a push in a test."""
        self.state[6:12] = [u, v, w, p, q, r]

    def set_attitude(self, roll: float, pitch: float, yaw: float) -> None:
        """World-frame attitude (roll, pitch, yaw)."""
        self.state[3:6] = [roll, -pitch, -yaw]

    def kinetic_energy(self) -> float:
        xi = np.array(self.state[6:12])
        return 0.5 * float(xi @ self.M @ xi)

    def _world_disturbance_body(self, t: float, R: list[list[float]]) -> tuple[float, ...]:
        d = self.disturbances
        fx, fy, fz = d.value("force_x", t), -d.value("force_y", t), -d.value("force_z", t)  # world -> NED
        # body force = R^T f_n
        bx = R[0][0] * fx + R[1][0] * fy + R[2][0] * fz
        by = R[0][1] * fx + R[1][1] * fy + R[2][1] * fz
        bz = R[0][2] * fx + R[1][2] * fy + R[2][2] * fz
        tz_n = -d.value("torque_z", t)
        return (bx, by, bz, R[2][0] * tz_n, R[2][1] * tz_n, R[2][2] * tz_n)

    def derivative(self, t: float, s: list[float], commands) -> list[float]:
        phys = self.phys
        phi, theta, psi = s[3], s[4], s[5]
        u, v, w, p, q, r = xi = s[6:12]
        cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
        R = [[cp * ct, cp * sf * st - cf * sp, sf * sp + cf * cp * st],
             [ct * sp, cf * cp + sf * sp * st, cf * sp * st - cp * sf],
             [-st, ct * sf, cf * ct]]  # (2.4)
        eta_dot = [R[0][0] * u + R[0][1] * v + R[0][2] * w,
                   R[1][0] * u + R[1][1] * v + R[1][2] * w,
                   R[2][0] * u + R[2][1] * v + R[2][2] * w]  # (2.3)
        tt = st / ct
        eta_dot += [p + sf * tt * q + cf * tt * r, cf * q - sf * r, (sf * q + cf * r) / ct]  # (2.7)
        tau = propulsion(phys, motor_thrusts(phys, s[12:16]))  # (2.13)
        dist = self._world_disturbance_body(t, R) if self._disturbed else (0.0,) * 6
        if self.gravity:
            f_b = self.f_b + self.disturbances.value("buoyancy", t) if self._disturbed else self.f_b
            dw = self.f_g - f_b
            zf = phys.z_g * self.f_g
            g = (dw * st, -dw * ct * sf, -dw * ct * cf, zf * ct * sf, zf * st, 0.0)  # (2.12)
        else:
            g = (0.0,) * 6
        cxi = coriolis_force(self._M, xi)  # (2.19)
        dl, dq = phys.damping_linear, phys.damping_quadratic
        rhs = [tau[i] + dist[i] - cxi[i] + (dl[i] + dq[i] * abs(xi[i])) * xi[i] - g[i]
               for i in range(6)]  # (2.10), D(xi) xi of (2.14)
        Mi = self._Minv  # same sparsity as (2.16): blocks {0, 4}, {1, 3}, and 2, 5
        eta_dot += [Mi[0][0] * rhs[0] + Mi[0][4] * rhs[4], Mi[1][1] * rhs[1] + Mi[1][3] * rhs[3],
                    Mi[2][2] * rhs[2], Mi[3][1] * rhs[1] + Mi[3][3] * rhs[3],
                    Mi[4][0] * rhs[0] + Mi[4][4] * rhs[4], Mi[5][5] * rhs[5]]
        lag = phys.motor_lag
        m = s[12:16]
        eta_dot += [(commands[0] - m[0]) / lag, (commands[1] - m[1]) / lag, (commands[2] - m[2]) / lag,
                    (commands[3] - m[3]) / lag]
        return eta_dot

    def step(self, dt: float, motor_commands) -> TrueState:
        """Hold motor_commands (M1..M4, command units, clipped to +-u_max) over dt; return the truth."""
        lim = self.phys.u_max
        commands = [min(lim, max(-lim, float(c))) for c in motor_commands]
        h = dt / self.substeps
        s, t = self.state, self.t
        for _ in range(self.substeps):
            k1 = self.derivative(t, s, commands)
            k2 = self.derivative(t + h / 2, [a + h / 2 * b for a, b in zip(s, k1)], commands)
            k3 = self.derivative(t + h / 2, [a + h / 2 * b for a, b in zip(s, k2)], commands)
            k4 = self.derivative(t + h, [a + h * b for a, b in zip(s, k3)], commands)
            s = [a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]
            t += h
            if self.floor is not None and -s[2] < self.floor:  # resting on the floor (z up)
                s[2] = -self.floor
                s[8] = min(s[8], 0.0)
        self.state, self.t = s, self.t + dt
        return self.truth()

    def truth(self) -> TrueState:
        s = self.state
        phi, theta, psi = s[3], s[4], s[5]
        R = rotation_body_to_ned(phi, theta, psi)
        vn = R @ np.array(s[6:9])
        return TrueState(t=self.t, position=(s[0], -s[1], -s[2]), euler=(phi, -theta, -psi),
                     velocity=(float(vn[0]), -float(vn[1]), -float(vn[2])),
                     angular_velocity=(s[9], -s[10], -s[11]), motors=tuple(s[12:16]))


@dataclass(frozen=True)
class EquivalentNominal:
    """Nominal-model parameters (SI) that a physical set implies, linearised about rest."""

    a_z: float
    b_z_up: float  # u_z >= 0
    b_z_down: float  # u_z < 0
    a_x: float
    a_y: float
    b_pos: float
    b_neg: float
    a_psi: float
    b_psi: float


def equivalent_nominal(phys: BlimpPhysical) -> EquivalentNominal:
    """What (2.25), (2.32), (2.33) are for this physical set: a = D/m', b = thrust gain / m'.

    Vertical pair: b_z = 2 k_v / m'_z; forward: b = k_h / m'_x per unit of u = u_l + u_r; spin:
    b_psi = (k+ + k-)/2 l / I'_z per unit of v = u_l - u_r (one motor forward, one reverse).
    """
    M = SixDofPlant(phys).M
    mx, my, mz, izp = M[0, 0], M[1, 1], M[2, 2], M[5, 5]
    dl = phys.damping_linear
    kv, kh = phys.k_vertical, phys.k_horizontal
    return EquivalentNominal(
        a_z=dl[2] / mz, b_z_up=2 * kv[0] / mz, b_z_down=2 * kv[1] / mz,
        a_x=dl[0] / mx, a_y=dl[1] / my, b_pos=kh[0] / mx, b_neg=kh[1] / mx,
        a_psi=dl[5] / izp, b_psi=(kh[0] + kh[1]) / 2 * phys.half_distance / izp,
    )
