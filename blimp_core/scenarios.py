"""In-process closed loops reproducing the thesis's simulations, as data.

A scenario file (`blimp scenario --file F.toml`) gives everything; the named scenarios are the same
data, written here:

    [scenario]
    kind = "altitude"           # the chain under test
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
    seed = 0
    [disturbance]
    d_z = [{type = "constant", value = 5.0}]
"""

from __future__ import annotations

import csv
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .altitude import AltitudeController, AltitudeGains, IntegralController
from .disturbances import Disturbances, parse_disturbances
from .nominal import AltitudePlant
from .params import ALTITUDE_SETS, PROTOTYPE_REAL_DELAY, DelaySpec

ALTITUDE_COLUMNS = ("t", "z", "z_ref", "z_dot_hat", "sigma", "sigma_hat", "d_z", "d_z_hat", "d_z_pred", "u_z")


class ScenarioError(ValueError):
    """A scenario that cannot run (names the key)."""


@dataclass
class AltitudeScenario:
    name: str
    vehicle: str = "prototype"
    plant: str = "prototype-real"
    delay: DelaySpec | None = PROTOTYPE_REAL_DELAY
    rate: float = 10.0
    duration: float = 200.0
    z0: float = 0.0
    z_ref: float = 2.0
    controller: str = "thesis"
    compensation: bool = True
    noise_std: float = 0.0
    seed: int = 0
    disturbances: Disturbances = field(default_factory=Disturbances)
    gains: AltitudeGains = field(default_factory=AltitudeGains)


def _altitude_named() -> dict[str, AltitudeScenario]:
    d = parse_disturbances
    return {
        # 3.5.2: constant d_z = 5 (buoyancy above weight)
        "altitude-1": AltitudeScenario("altitude-1", disturbances=d({"d_z": [{"type": "constant", "value": 5.0}]})),
        # 3.5.3: d_z = 5, then -10 from t = 100 s
        "altitude-2": AltitudeScenario("altitude-2", disturbances=d({"d_z": [
            {"type": "constant", "value": 5.0}, {"type": "step", "time": 100.0, "value": -15.0}]})),
        # 3.5.4: d_z = 2 + 8 sin(0.1 t)
        "altitude-3": AltitudeScenario("altitude-3", disturbances=d({"d_z": [
            {"type": "constant", "value": 2.0}, {"type": "sine", "amplitude": 8.0, "omega": 0.1, "phase": 0.0}]})),
        # the same chain for V2 (Remark 3.1): Table 2.2, tau_nom = 0, 100 Hz, OptiTrack-like 1 mm noise
        "altitude-v2": AltitudeScenario("altitude-v2", vehicle="v2", plant="v2", delay=None, rate=100.0,
                                        noise_std=0.001, disturbances=d({"d_z": [
                                            {"type": "constant", "value": 20.0},
                                            {"type": "step", "time": 100.0, "value": -40.0}]})),
    }


NAMED = _altitude_named()

SCENARIO_KEYS = {"kind", "vehicle", "plant", "delay", "rate", "duration", "z0", "z_ref", "controller",
                 "compensation", "noise_std", "seed"}


def load_scenario_file(path: str | Path) -> AltitudeScenario:
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ScenarioError(f"{path}: {err}") from None
    table = raw.get("scenario")
    if not isinstance(table, dict):
        raise ScenarioError(f"{path}: needs a [scenario] table")
    for key in table:
        if key not in SCENARIO_KEYS:
            raise ScenarioError(f"{path}: [scenario] unknown key {key!r} (known: {', '.join(sorted(SCENARIO_KEYS))})")
    for key in raw:
        if key not in ("scenario", "disturbance"):
            raise ScenarioError(f"{path}: unknown table [{key}] (known: scenario, disturbance)")
    kind = table.get("kind", "altitude")
    if kind != "altitude":
        raise ScenarioError(f"{path}: [scenario] kind: {kind!r} is not known (known: altitude)")
    spec = AltitudeScenario(name=path.stem)
    values: dict[str, Any] = {}
    for key in ("vehicle", "plant"):
        if key in table:
            if table[key] not in ALTITUDE_SETS:
                raise ScenarioError(f"{path}: [scenario] {key}: {table[key]!r} is not one of {', '.join(ALTITUDE_SETS)}")
            values[key] = table[key]
    if "controller" in table:
        if table["controller"] not in ("thesis", "integral"):
            raise ScenarioError(f"{path}: [scenario] controller: expected 'thesis' or 'integral'")
        values["controller"] = table["controller"]
    for key in ("rate", "duration", "z0", "z_ref", "noise_std"):
        if key in table:
            value = table[key]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ScenarioError(f"{path}: [scenario] {key}: expected a number, got {value!r}")
            values[key] = float(value)
    if values.get("rate", 1.0) <= 0 or values.get("duration", 1.0) <= 0:
        raise ScenarioError(f"{path}: [scenario] rate and duration must be > 0")
    if "compensation" in table:
        if not isinstance(table["compensation"], bool):
            raise ScenarioError(f"{path}: [scenario] compensation: expected true or false")
        values["compensation"] = table["compensation"]
    if "seed" in table:
        values["seed"] = int(table["seed"])
    if "delay" in table:
        delay = table["delay"]
        try:
            values["delay"] = DelaySpec(**delay) if isinstance(delay, dict) else DelaySpec(float(delay))
        except (TypeError, ValueError):
            raise ScenarioError(f"{path}: [scenario] delay: expected a number or {{mean, amplitude, omega}}") from None
    elif "plant" in values:
        values["delay"] = None
    values["disturbances"] = parse_disturbances(raw.get("disturbance"), f"{path}: disturbance")
    return replace(spec, **values)


def run_altitude(spec: AltitudeScenario) -> list[dict[str, float]]:
    """Fly the scenario; one row per control step (columns ALTITUDE_COLUMNS, SI, commands in units)."""
    model = ALTITUDE_SETS[spec.vehicle]
    plant_model = ALTITUDE_SETS[spec.plant]
    period = 1.0 / spec.rate
    plant = AltitudePlant(plant_model, spec.delay or DelaySpec(plant_model.tau_nom), spec.disturbances, z0=spec.z0)
    if spec.controller == "integral":
        controller = IntegralController(model, period, gains=spec.gains)
    else:
        controller = AltitudeController(model, period, spec.gains, spec.compensation)
    rng = np.random.default_rng(spec.seed)
    rows = []
    for k in range(int(round(spec.duration * spec.rate)) + 1):
        t = k * period
        y = plant.z + (rng.normal(0.0, spec.noise_std) if spec.noise_std else 0.0)
        out = controller.step(period, y, spec.z_ref)
        rows.append({"t": t, "z": plant.z, "z_ref": spec.z_ref, "z_dot_hat": out.z_dot_hat, "sigma": plant.sigma,
                     "sigma_hat": out.sigma_hat, "d_z": plant.d_z, "d_z_hat": out.d_z_hat,
                     "d_z_pred": out.d_z_pred, "u_z": out.u_z})
        plant.step(period, out.u_z)
    return rows


def write_csv(rows: list[dict[str, float]], path: str | Path, columns=ALTITUDE_COLUMNS) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(columns), extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({c: (f"{row[c]:.9g}" if isinstance(row[c], float) else row[c]) for c in columns})


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    with open(path) as f:
        reader = csv.DictReader(f)
        data: dict[str, list[float]] = {name: [] for name in reader.fieldnames or []}
        for row in reader:
            for name, value in row.items():
                data[name].append(float(value))
    return {name: np.array(values) for name, values in data.items()}


def plot_altitude(rows: list[dict[str, float]], path: str | Path, title: str) -> None:
    """The panels of Figures 3.4-3.13: altitude, velocity estimate, switching signal, disturbance, command."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ScenarioError("--plot needs matplotlib: pip install 'blimp[plot]' (or ./scripts/run installs it)") from None
    data = {c: np.array([r[c] for r in rows]) for c in ALTITUDE_COLUMNS}
    t = data["t"]
    fig, axes = plt.subplots(5, 1, figsize=(9, 12), sharex=True)
    axes[0].plot(t, 100 * data["z"], label="z")
    axes[0].plot(t, 100 * data["z_ref"], "--", label="z_ref")
    axes[0].set_ylabel("altitude (cm)")
    axes[1].plot(t, 100 * data["z_dot_hat"], label="z_dot_hat")
    axes[1].set_ylabel("velocity (cm/s)")
    axes[2].step(t, data["sigma"], where="post", label="sigma")
    axes[2].step(t, data["sigma_hat"], "--", where="post", label="sigma_hat")
    axes[2].set_ylabel("mode")
    axes[3].plot(t, data["d_z"], label="d_z")
    axes[3].plot(t, data["d_z_hat"], alpha=0.6, label="d_z_hat")
    axes[3].plot(t, data["d_z_pred"], label="d_z_hat(t + tau)")
    axes[3].set_ylabel("disturbance")
    axes[4].plot(t, data["u_z"], label="u_z")
    axes[4].set_ylabel("command")
    axes[4].set_xlabel("t (s)")
    for ax in axes:
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
