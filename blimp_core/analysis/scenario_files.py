"""The scenarios by name and from files, and run() for the in-process loops of
blimp_core/analysis/scenarios.py.

A scenario file (`blimp scenario --file F.toml`) gives everything; the named scenarios are the same
data, written here:

    [scenario]
    kind = "altitude"           # the chain under test: altitude | planar | flight
    vehicle = "prototype"        # the nominal model the controller uses: prototype | v2
    plant = "prototype-real"     # the "real system": prototype | prototype-real | v2
    delay = {mean = 0.6, amplitude = 0.2, omega = 1.0}    # tau_r(t); default: the vehicle's tau_nom
    rate = 10.0                  # Hz
    duration = 200.0             # s
    z0 = 0.0                     # m, start (on the floor)
    z_ref = 2.0                  # m
    controller = "thesis"        # thesis | integral
    compensation = true
    noise_std = 0.0              # m, white measurement noise
    sensor = "ideal"             # ideal | ultrasonic: the EZ1's whole inches (6 at least) and the board's PWM
    disturbance_scale = 1.0      # the d_z differentiator's speed, as [controllers] altitude_disturbance_scale;
                                 # "auto": chosen from noise_std (and the sensor's) and the rate
    seed = 0
    [disturbance]
    d_z = [{type = "constant", value = 5.0}]

kind = "planar" takes vehicle, plant (v2 | v2-real), rate, duration, start = [s, r, psi],
target = [s, r], trajectory_end (s: a cubic (4.19) to the target), compensation; disturbances
d_x, d_y, d_psi. kind = "flight" (the composed controller on the 6-DOF plant) takes mission (a file
of deploy/missions/ or a path), start = [x, y, z, yaw], duration, rate, mocap_noise, seed;
disturbances force_x/y/z, torque_z, buoyancy; push_directions = N (with push, push_time, push_duration)
makes it a push sweep, one flight per direction (scenarios/push-sweep.toml).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from blimp_core.gnc.altitude import AltitudeGains
from blimp_core.base.config import read_toml
from blimp_core.models.disturbances import Disturbances, parse_disturbances
from blimp_core.gnc.failsafe import FailsafeConfig
from blimp_core.gnc.flight import disturbance_scaled
from blimp_core.models.params import ALTITUDE_SETS, DelaySpec
from blimp_core.analysis.scenarios import ALTITUDE_COLUMNS, AltitudeScenario, PLANAR_COLUMNS, PlanarScenario, \
    ScenarioError, altitude_named, planar_named, run_altitude, run_planar


SCENARIO_KEYS = {
    "altitude": {"kind", "vehicle", "plant", "delay", "rate", "duration", "z0", "z_ref", "controller",
                 "compensation", "noise_std", "sensor", "disturbance_scale", "seed"},
    "planar": {"kind", "vehicle", "plant", "rate", "duration", "start", "target", "trajectory_end", "compensation"},
    "flight": {"kind", "mission", "start", "duration", "rate", "mocap_noise", "seed", "push", "push_time",
               "push_duration", "push_directions"},
}


def _numbers(value: Any, n: int, where: str) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
        raise ScenarioError(f"{where}: expected a list of {n} numbers, got {value!r}")
    return tuple(float(v) for v in value)


def _parameter_sets(table: dict, values: dict, sets, where: str) -> None:
    """[scenario] vehicle / plant: the parameter set the controller is designed for / the plant runs."""
    for key in ("vehicle", "plant"):
        if key in table:
            if table[key] not in sets:
                raise ScenarioError(f"{where} {key}: {table[key]!r} is not one of {', '.join(sets)}")
            values[key] = table[key]


def load_scenario_file(path: str | Path):
    """A scenario file of any kind (altitude, planar, flight); ScenarioError names the key."""
    path = Path(path)
    raw = read_toml(path, ScenarioError, "scenario file")
    table = raw.get("scenario")
    if not isinstance(table, dict):
        raise ScenarioError(f"{path}: needs a [scenario] table")
    for key in raw:
        if key not in ("scenario", "disturbance"):
            raise ScenarioError(f"{path}: unknown table [{key}] (known: scenario, disturbance)")
    kind = table.get("kind", "altitude")
    if kind not in SCENARIO_KEYS:
        raise ScenarioError(f"{path}: [scenario] kind: {kind!r} is not known (known: {', '.join(SCENARIO_KEYS)})")
    for key in table:
        if key not in SCENARIO_KEYS[kind]:
            raise ScenarioError(f"{path}: [scenario] unknown key {key!r} for kind {kind!r} "
                                f"(known: {', '.join(sorted(SCENARIO_KEYS[kind]))})")
    where = f"{path}: [scenario]"
    values: dict[str, Any] = {}
    auto_scale = table.get("disturbance_scale") == "auto"  # from the noise and the rate, as [controllers] 0
    for key in ("rate", "duration", "z0", "z_ref", "noise_std", "trajectory_end", "mocap_noise", "disturbance_scale",
                "push", "push_time", "push_duration"):
        if key in table and not (key == "disturbance_scale" and auto_scale):
            value = table[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ScenarioError(f"{where} {key}: expected a number, got {value!r}")
            values[key] = float(value)
    if values.get("rate", 1.0) <= 0 or values.get("duration", 1.0) <= 0:
        raise ScenarioError(f"{where} rate and duration must be > 0")
    if "compensation" in table:
        if not isinstance(table["compensation"], bool):
            raise ScenarioError(f"{where} compensation: expected true or false")
        values["compensation"] = table["compensation"]
    if "seed" in table:
        values["seed"] = int(table["seed"])
    values["disturbances"] = parse_disturbances(raw.get("disturbance"), f"{path}: disturbance")
    if kind == "flight":
        if "mission" in table:
            values["mission"] = str(table["mission"])
        if "start" in table:
            values["start"] = _numbers(table["start"], 4, f"{where} start [x, y, z, yaw]")
        if "push_directions" in table:
            n = table["push_directions"]
            if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 360:
                raise ScenarioError(f"{where} push_directions: expected a whole number of directions, 1 to 360")
            values["push_directions"] = n
        return replace(FlightScenario(name=path.stem, mission="waypoints.toml"), **values)
    if kind == "planar":
        from blimp_core.models.params import PLANAR_SETS

        _parameter_sets(table, values, PLANAR_SETS, where)
        if "start" in table:
            values["start"] = _numbers(table["start"], 3, f"{where} start [s, r, psi]")
        if "target" in table:
            values["target"] = _numbers(table["target"], 2, f"{where} target [s, r]")
        return replace(PlanarScenario(name=path.stem), **values)
    _parameter_sets(table, values, ALTITUDE_SETS, where)
    for key, choices in (("sensor", ("ideal", "ultrasonic")), ("controller", ("thesis", "integral"))):
        if key in table:
            if table[key] not in choices:
                raise ScenarioError(f"{where} {key}: expected {' or '.join(repr(c) for c in choices)}")
            values[key] = table[key]
    if auto_scale:
        from blimp_core.gnc.flight import SENSING_NOISE, disturbance_scale_for

        noise = math.hypot(values.get("noise_std", 0.0), SENSING_NOISE["ultrasonic"] if values.get("sensor") == "ultrasonic" else 0.0)
        values["disturbance_scale"] = disturbance_scale_for(noise, values.get("rate", AltitudeScenario.rate))
    if "disturbance_scale" in values:
        if not values["disturbance_scale"] > 0:
            raise ScenarioError(f"{where} disturbance_scale: expected a number > 0 or \"auto\"")
        values["gains"] = disturbance_scaled(AltitudeGains(), values.pop("disturbance_scale"))
    if "delay" in table:
        delay = table["delay"]
        try:
            values["delay"] = DelaySpec(**delay) if isinstance(delay, dict) else DelaySpec(float(delay))
        except (TypeError, ValueError):
            raise ScenarioError(f"{where} delay: expected a number or {{mean, amplitude, omega}}") from None
    elif "plant" in values:
        values["delay"] = None
    return replace(AltitudeScenario(name=path.stem), **values)


def run(spec) -> tuple[list[dict[str, float]], tuple[str, ...]]:
    """Run an altitude or planar scenario (the thesis's in-process loops); returns its rows and its CSV
    columns. A FlightScenario is flown by the stack's own nodes on the in-process bus (apps/cli/inprocess.py)."""
    if isinstance(spec, FlightScenario):
        raise TypeError(f"flight scenario {spec.name!r}: flown by the graph of nodes, apps.cli.inprocess.run_scenario")
    if isinstance(spec, PlanarScenario):
        return run_planar(spec), PLANAR_COLUMNS
    return run_altitude(spec), ALTITUDE_COLUMNS


FLIGHT_COLUMNS = PLANAR_COLUMNS + ("x", "y", "z", "z_ref", "d_z_hat", "u_z", "waypoint")
MISSIONS = Path(__file__).resolve().parents[2] / "deploy" / "missions"


def default_volume():
    """The flight volume of a deployment that keeps the [flight] defaults (a 6 x 6 x 3.5 m room)."""
    from blimp_core.base.sections import SECTIONS
    from blimp_core.gnc.mission import Volume

    return Volume.from_section({key: spec.default for key, spec in SECTIONS["flight"].items()})


@dataclass
class FlightScenario:
    name: str
    mission: str  # a file under deploy/missions/ or a path
    start: tuple[float, float, float, float] = (0.0, 0.0, 1.5, 0.0)  # x, y, z, yaw of the body centre
    duration: float = 120.0
    rate: float = 100.0
    mocap_noise: float = 0.001
    seed: int = 0
    disturbances: Disturbances = field(default_factory=Disturbances)
    stop_when_done: bool = True
    outlier_rate: float = 0.0  # share of mocap frames displaced by outlier_distance (false detections)
    outlier_distance: float = 0.5
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)  # as [failsafe]: the radio bridge's machine
    params_file: str = ""  # as [vehicle] params_file: the models the controllers use (e.g. from blimp identify)
    plant_params: str = ""  # as [sim] plant_params: the blimp flown (its [physical] set; V2's by default)
    push: float = 0.1  # N, a push sweep's horizontal force (push_directions > 0: one flight per direction)
    push_time: float = 50.0  # s
    push_duration: float = 0.5  # s
    push_directions: int = 0  # evenly spaced from +x, counter-clockwise


@dataclass(frozen=True)
class PushResult:
    """One flight of a push sweep: how far Q went from the held point, when it was back within 10 cm
    for good (s after the push; 0 if it never left), and how far the heading turned from its value at the push."""

    degrees: float
    peak: float  # m
    back_after: float  # s
    heading_excursion: float  # rad


def flight_named() -> dict[str, FlightScenario]:
    d = parse_disturbances
    return {
        # 5.5 first test: from rest at (0, 0, 2.50) m hold (0.60, -0.50, 3.00) m, lighter than air
        # (+0.01 N of lift) and pushed horizontally at 50 s and 110 s (0.1 N for 0.5 s each)
        "hold": FlightScenario("hold", "hold.toml", start=(0.0, 0.0, 2.5, 0.0), duration=150.0, stop_when_done=False,
                               disturbances=d({
                                   "buoyancy": [{"type": "constant", "value": 0.01}],
                                   "force_x": [{"type": "impulse", "time": 50.0, "value": 0.1, "duration": 0.5}],
                                   "force_y": [{"type": "impulse", "time": 110.0, "value": -0.1, "duration": 0.5}]})),
        # 5.5 second test: from rest at (0, 0, 1.50) m through W1..W6
        "waypoints": FlightScenario("waypoints", "waypoints.toml", start=(0.0, 0.0, 1.5, 0.0), duration=120.0),
    }


NAMED = {**altitude_named(), **planar_named(), **flight_named()}  # every named scenario, by name
