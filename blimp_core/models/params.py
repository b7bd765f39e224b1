"""Parameter sets of the thesis's blimps, in SI units (DESIGN.md, "Units and frames").

Conversions from the thesis's centimetres: b, b_z (cm/s^2 per command unit) x 0.01; a (1/s) as is.
b_psi (2.33) is read as deg/s^2 per command unit: 0.0668 x pi/180 = 1.166e-3 rad/s^2. Only then do
forward thrust and spin torque come from the same motors (u = 2000 gives ~0.5 N on ~0.3 kg, v = 2000
~0.05 N m, i.e. 0.5 N at l ~ 0.1 m); read in rad, the torque would need 60 times the thrust. The
thesis's planar simulations reproduce their claims with either reading.

Switching index sigma of (3.3): 1: u_z >= 0, z_dot >= 0; 2: u_z >= 0, z_dot < 0;
3: u_z < 0, z_dot >= 0; 4: u_z < 0, z_dot < 0. Tuples below are indexed sigma - 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from blimp_core.base.config import read_toml

CM = 0.01  # m per cm
DEG = math.pi / 180.0


class ParamError(ValueError):
    """A parameter file or table that cannot be used (names the key)."""


@dataclass(frozen=True)
class AltitudeModel:
    """Switched, delayed altitude model (3.1)-(3.3): z'' = a_sigma z' + b_sigma (u_z(t - tau) + d_z)."""

    a: tuple[float, float, float, float]  # 1/s, by sigma
    b: tuple[float, float, float, float]  # m/s^2 per command unit, by sigma
    tau_nom: float  # s, nominal input delay
    u_max: int  # commands are integers in [-u_max, u_max]

    def __post_init__(self):
        if len(self.a) != 4 or len(self.b) != 4:
            raise ParamError("altitude model: a and b need one value per mode sigma = 1..4")
        if self.tau_nom < 0 or self.u_max <= 0:
            raise ParamError("altitude model: tau_nom >= 0 and u_max > 0 are required")


@dataclass(frozen=True)
class DelaySpec:
    """A time-varying input delay tau(t) = mean + amplitude sin(omega t) (3.5.1: 0.6 + 0.2 sin t)."""

    mean: float
    amplitude: float = 0.0
    omega: float = 1.0

    def at(self, t: float) -> float:
        return self.mean + self.amplitude * math.sin(self.omega * t)

    @property
    def max(self) -> float:
        return self.mean + abs(self.amplitude)


@dataclass(frozen=True)
class PlanarModel:
    """Planar model (4.1): x'' = c_psi b(u) u + kappa terms, psi'' = b_psi v + a_psi psi'."""

    a_x: float  # 1/s
    a_y: float  # 1/s
    a_psi: float  # 1/s
    b_pos: float  # m/s^2 per command unit, u >= 0 (2.32)
    b_neg: float  # m/s^2 per command unit, u < 0 (2.32)
    b_psi: float  # rad/s^2 per command unit (2.33, read as deg/s^2)
    u_max: int  # per motor: u_left, u_right in [-u_max, u_max]
    # s, the first-order lag of the motors (blimp identify planar): the filters of (4.18) are given the
    # thrust through it, or they take the lag for a disturbance and answer it (a 0.12 s lag made the
    # surge oscillate at 0.5 Hz); 0: none modelled (the V2's 0.05 s is left out: its flights as before)
    motor_lag: float = 0.0

    def b(self, u: float) -> float:
        """b(sign(u)) of (2.32)."""
        return self.b_pos if u >= 0 else self.b_neg


# ---------------------------------------------------------------- chapter 2 and 3 sets

# Table 2.1 (prototype, ultrasonic at 10 Hz); sigma order from (3.4): a_z1 = a_z3 = -0.34316 (z' >= 0),
# a_z2 = a_z4 = -0.28412 (z' < 0), b_z1 = b_z2 = 0.06149 (u >= 0), b_z3 = b_z4 = 0.11214 (u < 0) cm/s^2.
PROTOTYPE_ALTITUDE = AltitudeModel(
    a=(-0.34316, -0.28412, -0.34316, -0.28412),
    b=(0.06149 * CM, 0.06149 * CM, 0.11214 * CM, 0.11214 * CM),
    tau_nom=0.6,  # 2.6.1.1
    u_max=255,
)

# 3.5.1 "real system" the altitude simulations fly against, with tau_r(t) = 0.6 + 0.2 sin t.
PROTOTYPE_REAL_ALTITUDE = AltitudeModel(
    a=(-0.4, -0.2, -0.4, -0.2),
    b=(0.05 * CM, 0.05 * CM, 0.12 * CM, 0.12 * CM),
    tau_nom=0.6,
    u_max=255,
)
PROTOTYPE_REAL_DELAY = DelaySpec(mean=0.6, amplitude=0.2, omega=1.0)  # 3.5.1

# Table 2.2 (V2, OptiTrack at 100 Hz): a = -0.0366 (z' >= 0), -0.035 (z' < 0); b = 0.0424 (u >= 0),
# 0.0628 (u < 0) cm/s^2. Delay ~30 ms, neglected: tau_nom = 0 (2.6.1.2, Remark 3.1).
V2_ALTITUDE = AltitudeModel(
    a=(-0.0366, -0.035, -0.0366, -0.035),
    b=(0.0424 * CM, 0.0424 * CM, 0.0628 * CM, 0.0628 * CM),
    tau_nom=0.0,
    u_max=1000,
)

# (2.32), (2.33): V2 planar nominal model.
V2_PLANAR = PlanarModel(a_x=-0.24, a_y=-0.24, a_psi=-0.2, b_pos=0.0822 * CM, b_neg=0.0527 * CM,
                        b_psi=0.0668 * DEG, u_max=1000)

# 4.5.2.3 "real system" with identification errors.
V2_REAL_PLANAR = PlanarModel(a_x=-0.26, a_y=-0.26, a_psi=-0.16, b_pos=0.09 * CM, b_neg=0.045 * CM,
                             b_psi=0.06 * DEG, u_max=1000)

ALTITUDE_SETS = {"prototype": PROTOTYPE_ALTITUDE, "prototype-real": PROTOTYPE_REAL_ALTITUDE, "v2": V2_ALTITUDE}
PLANAR_SETS = {"v2": V2_PLANAR, "v2-real": V2_REAL_PLANAR}


# ---------------------------------------------------------------- 6-DOF physical set


@dataclass(frozen=True)
class BlimpPhysical:
    """Physical parameters of the 6-DOF model (2.10)-(2.20), in the thesis's NED/body (FRD) frames.

    Damping coefficients follow the thesis's sign: D_* <= 0 (2.14), so D(xi) = -diag(D + D2|xi|) >= 0.
    Motor thrust is k(sign(cmd)) x cmd (N per command unit), after a first-order lag.
    """

    semi_axis_long: float  # a of (2.17), m
    semi_axis_short: float  # b of (2.17), m (a spheroid with the hull's volume)
    rho_air: float  # kg/m^3
    mass: float  # kg, everything aloft, helium included
    z_g: float  # m, CG below CB along Z_b (> 0: below)
    inertia: tuple[float, float, float]  # I_x, I_y, I_z of the rigid body about CB, kg m^2
    damping_linear: tuple[float, float, float, float, float, float]  # D_vx ... D_wz (<= 0)
    damping_quadratic: tuple[float, float, float, float, float, float]  # D_vx2 ... D_wz2 (<= 0)
    k_vertical: tuple[float, float]  # N per unit, one vertical motor: (cmd >= 0 pushes up, cmd < 0)
    k_horizontal: tuple[float, float]  # N per unit, one horizontal motor: (cmd >= 0 forward, cmd < 0)
    half_distance: float  # l: M1/M3 at y = +-l (Figure 2.3), m
    vertical_offset_x: float  # M2/M4 at x = +-this, m (symmetric: no pitch moment)
    motor_depth: float  # motors' z in the body frame (below CB), m
    motor_lag: float  # s, first-order time constant of each motor
    u_max: int  # commands in [-u_max, u_max]
    g: float = 9.81

    @property
    def volume(self) -> float:
        """V = 4/3 pi a b^2 (2.3.4.1)."""
        return 4.0 / 3.0 * math.pi * self.semi_axis_long * self.semi_axis_short**2


# The V2 blimp: hull 1.05 x 0.55 x 0.71 m (2.5), as a spheroid of equal volume: a = 0.525 m,
# b = sqrt(0.275 x 0.355) = 0.3124 m, V = 0.215 m^3; mass = rho V (neutral buoyancy; ~0.22 kg of
# lift from the helium). The motor gains, damping and I_z are chosen so that the linearised model
# equals Table 2.2, (2.32) and (2.33) (see `equivalent_nominal`): with the apparent masses
# m'_x = 0.3265, m'_z = 0.4279 kg and I'_z = 0.01889 kg m^2 from Lamb's k-factors,
#   k_vertical = b_z m'_z / 2, k_horizontal = b(sign) m'_x, D_vx = a_x m'_x, D_vy = a_y m'_y,
#   D_vz = mean(a_z) m'_z, I'_z = (k+ + k-)/2 l / b_psi, D_wz = a_psi I'_z.
# Quadratic damping is small (a few % at 0.5 m/s). Roll/pitch: CG 0.18 m under the CB, rotational
# damping -0.08 N m s (pendulum ~3.5 rad/s, damping ratio ~0.3; with -0.01 the forward thrust of the
# gondola motors pumped the pitch swing until the planar controller lost the blimp). Neither is
# identified by the thesis.
V2_PHYSICAL = BlimpPhysical(
    semi_axis_long=0.525,
    semi_axis_short=0.31245,
    rho_air=1.204,
    mass=1.204 * 4.0 / 3.0 * math.pi * 0.525 * 0.31245**2,  # rho V: neutral
    z_g=0.18,
    inertia=(0.030, 0.035, 0.01604),
    damping_linear=(-0.07835, -0.10269, -0.01532, -0.08, -0.08, -0.003777),
    damping_quadratic=(-0.004, -0.006, -0.0004, -0.001, -0.001, -0.0002),
    k_vertical=(9.0708e-5, 1.34351e-4),
    k_horizontal=(2.68359e-4, 1.72050e-4),
    half_distance=0.10,
    vertical_offset_x=0.05,
    motor_depth=0.38,
    motor_lag=0.05,
    u_max=1000,
)

PHYSICAL_SETS = {"v2": V2_PHYSICAL}


# ---------------------------------------------------------------- loading from TOML


def _from_table(cls, table: dict[str, Any], where: str, base=None):
    known = {f.name: f for f in fields(cls)}
    for key in table:
        if key not in known:
            raise ParamError(f"{where}: unknown key {key!r} (known: {', '.join(known)})")
    values = {}
    for key, value in table.items():
        if isinstance(value, list):
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                raise ParamError(f"{where} {key}: expected a list of numbers")
            value = tuple(float(v) for v in value)
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamError(f"{where} {key}: expected a number, got {value!r}")
        values[key] = value
    try:
        return replace(base, **values) if base is not None else cls(**values)
    except TypeError as err:
        raise ParamError(f"{where}: {err}") from None


def load_param_file(path: str | Path) -> dict[str, Any]:
    """A parameter file (e.g. from `blimp identify`): [altitude], [planar] tables, each optionally
    starting from a named set (`base = "v2"`) and overriding single values."""
    path = Path(path)
    raw = read_toml(path, ParamError, "parameter file")
    out: dict[str, Any] = {}
    for name, cls, sets in (("altitude", AltitudeModel, ALTITUDE_SETS), ("planar", PlanarModel, PLANAR_SETS),
                            ("physical", BlimpPhysical, PHYSICAL_SETS)):
        table = dict(raw.pop(name, {}))
        if not table:
            continue
        base_name = table.pop("base", None)
        if base_name is not None and base_name not in sets:
            raise ParamError(f"{path}: [{name}] base: unknown set {base_name!r} (known: {', '.join(sets)})")
        out[name] = _from_table(cls, table, f"{path}: [{name}]", sets.get(base_name))
    if "gains" in raw:
        gains = raw.pop("gains")
        if not isinstance(gains, dict):
            raise ParamError(f"{path}: [gains] must be a table")
        out["gains"] = _gains_table(gains, f"{path}: [gains]")
    for name in raw:
        if name != "fit":  # fit quality, written by identification, informative only
            raise ParamError(f"{path}: unknown table [{name}] (known: altitude, planar, physical, gains, fit)")
    return out


@dataclass(frozen=True)
class VehicleParams:
    """What a deployment flies: the nominal models the controllers use and, for simulation, the
    physical set (None where the thesis gives none, e.g. the prototype's planar motion)."""

    altitude: AltitudeModel
    planar: PlanarModel | None
    physical: BlimpPhysical | None
    gains: dict = field(default_factory=dict)  # a parameter file's [gains] (blimp gains --params): altitude_K, altitude_L


GAIN_KEYS = {"altitude_K": 2, "altitude_L": 2, "filter_decay": 0, "controller_decay": 0}  # lists of 2, or numbers


def _gains_table(table: dict[str, Any], where: str) -> dict[str, Any]:
    """[gains]: altitude_K (per m, per m/s) and altitude_L (of (3.25)) as 2 numbers each, and the decay rates
    they were synthesised for (informative)."""
    out = {}
    for key, value in table.items():
        if key not in GAIN_KEYS:
            raise ParamError(f"{where}: unknown key {key!r} (known: {', '.join(GAIN_KEYS)})")
        n = GAIN_KEYS[key]
        numbers = value if n else [value]
        if (not isinstance(numbers, list) or len(numbers) != max(n, 1)
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in numbers)):
            raise ParamError(f"{where} {key}: expected {f'{n} numbers' if n else 'a number'}, got {value!r}")
        out[key] = tuple(float(v) for v in numbers) if n else float(value)
    return out


MODEL_SETS = {"prototype": VehicleParams(PROTOTYPE_ALTITUDE, None, None),
              "v2": VehicleParams(V2_ALTITUDE, V2_PLANAR, V2_PHYSICAL)}


def vehicle_params(section: dict[str, Any]) -> VehicleParams:
    """The models the controllers fly with, from a deployment's [vehicle] section: a named model, then
    the params_file on top of it ([altitude], [planar]; config.load made its path absolute). A [physical]
    table is refused: it describes a simulated blimp ([sim] plant_params), not what the controllers know."""
    chosen = MODEL_SETS[section["model"]]
    if section["params_file"]:
        path = Path(section["params_file"])
        loaded = load_param_file(path)
        if "physical" in loaded:
            raise ParamError(f"{path}: [physical] describes a simulated blimp, not the controllers' models: name "
                             "a file with it in [sim] plant_params ([vehicle] params_file takes [altitude], [planar])")
        chosen = replace(chosen, **loaded)
    return chosen


def plant_params(vehicle: dict[str, Any], sim: dict[str, Any]) -> VehicleParams:
    """The blimp a simulation flies: the vehicle's named model, then [sim] plant_params on top of it
    ([physical] for the 6-DOF plant, [altitude], [planar] for plant = "nominal"); the controllers'
    params_file does not enter it (an identified model is a guess at the plant, not the plant)."""
    chosen = MODEL_SETS[vehicle["model"]]
    if sim["plant_params"]:
        loaded = load_param_file(sim["plant_params"])
        if "gains" in loaded:
            raise ParamError(f"{sim['plant_params']}: [gains] are the controllers': name this file in [vehicle] "
                             "params_file ([sim] plant_params describes the simulated blimp)")
        chosen = replace(chosen, **loaded)
    return chosen
