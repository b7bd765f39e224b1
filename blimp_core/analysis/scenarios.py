"""In-process closed loops reproducing the thesis's simulations (chapters 3 and 4), as data: the altitude
and planar scenarios, their runs, CSV files and figures. A scenario file, the named scenarios and the
flights of 5.5 are blimp_core/analysis/scenario_files.py."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from blimp_core.gnc.altitude import AltitudeController, AltitudeGains, IntegralController
from blimp_core.analysis.figures import NoMatplotlib, pyplot
from blimp_core.models.disturbances import Disturbances, parse_disturbances
from blimp_core.models.nominal import AltitudePlant
from blimp_core.models.params import ALTITUDE_SETS, PROTOTYPE_REAL_DELAY, DelaySpec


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
    sensor: str = "ideal"
    seed: int = 0
    disturbances: Disturbances = field(default_factory=Disturbances)
    gains: AltitudeGains = field(default_factory=AltitudeGains)


# The thesis's altitude disturbances, as [disturbance] tables (a deployment's [sim] disturbance takes them
# too: tests/test_prototype.py flies them through the prototype's lab path)
ALTITUDE_DISTURBANCES = {
    "altitude-1": {"d_z": [{"type": "constant", "value": 5.0}]},  # 3.5.2: buoyancy above weight
    "altitude-2": {"d_z": [{"type": "constant", "value": 5.0},  # 3.5.3: d_z = 5, then -10 from t = 100 s
                           {"type": "step", "time": 100.0, "value": -15.0}]},
    "altitude-3": {"d_z": [{"type": "constant", "value": 2.0},  # 3.5.4: d_z = 2 + 8 sin(0.1 t)
                           {"type": "sine", "amplitude": 8.0, "omega": 0.1, "phase": 0.0}]},
}


def altitude_named() -> dict[str, AltitudeScenario]:
    d = parse_disturbances
    return {
        **{name: AltitudeScenario(name, disturbances=d(table)) for name, table in ALTITUDE_DISTURBANCES.items()},
        # the same chain for V2 (Remark 3.1): Table 2.2, tau_nom = 0, 100 Hz, OptiTrack-like 1 mm noise
        "altitude-v2": AltitudeScenario("altitude-v2", vehicle="v2", plant="v2", delay=None, rate=100.0,
                                        noise_std=0.001, disturbances=d({"d_z": [
                                            {"type": "constant", "value": 20.0},
                                            {"type": "step", "time": 100.0, "value": -40.0}]})),
    }


def measured_altitude(spec: AltitudeScenario, z: float) -> float:
    """What the controller is given for the altitude z: z itself, or (sensor = "ultrasonic") the EZ1's
    reading of it as the radio bridge converts the board's pulse (blimp_core/hw/rangefinder.py)."""
    if spec.sensor == "ultrasonic":
        from blimp_core.hw.rangefinder import pulse_width_us, reading_of

        return reading_of(pulse_width_us(z)).z
    return z


def applied_command(spec: AltitudeScenario, u_z: int) -> float:
    """What the vertical motors get for u_z: u_z, or through the board (Table B.1's duty counts)."""
    if spec.sensor == "ultrasonic":
        from blimp_core.hw.board import drive_of

        return drive_of(u_z, ALTITUDE_SETS[spec.vehicle].u_max).command(ALTITUDE_SETS[spec.vehicle].u_max)
    return u_z


def run_altitude(spec: AltitudeScenario) -> list[dict[str, float]]:
    """Fly the scenario; one row per control step (columns ALTITUDE_COLUMNS, SI, commands in units).
    sensor = "ultrasonic" is the lab prototype's path computed in one process: the readings the
    multi-process run gets through the board, the radio and the bridge (tests/test_prototype.py)."""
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
        y = measured_altitude(spec, plant.z) + (rng.normal(0.0, spec.noise_std) if spec.noise_std else 0.0)
        out = controller.step(period, y, spec.z_ref)
        rows.append({"t": t, "z": plant.z, "z_ref": spec.z_ref, "z_dot_hat": out.z_dot_hat, "sigma": plant.sigma,
                     "sigma_hat": out.sigma_hat, "d_z": plant.d_z, "d_z_hat": out.d_z_hat,
                     "d_z_pred": out.d_z_pred, "u_z": out.u_z})
        plant.step(period, applied_command(spec, out.u_z))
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


def panels(n: int, height: float):
    """A figure of n panels sharing the time axis (matplotlib, without a display)."""
    try:
        plt = pyplot("--plot")
    except NoMatplotlib as err:
        raise ScenarioError(str(err)) from None
    return plt, *plt.subplots(n, 1, figsize=(9, height), sharex=True)


def finish_figure(plt, fig, axes, path: str | Path, title: str) -> None:
    for ax in axes:
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


DIFFERENTIATORS = ("HG", "HOSM", "HOMD")


def differentiator_comparison(seed: int = 0, gains=(5.0, 10.0, 5.0), duration: float = 30.0) -> dict[str, np.ndarray]:
    """3.3.4 (Figures 3.1, 3.2): the prototype's nominal step response (N = 100, from rest, at 100 Hz)
    measured with white noise at 25 dB SNR, through HG, HOSM and HOMD with the same gains (the thesis
    gives none of its own): t, the true z and z_dot, the measurement y, and <name>_z, <name>_z_dot."""
    from blimp_core.gnc.differentiators import high_gain, homd, hosm
    from blimp_core.models.params import PROTOTYPE_ALTITUDE

    plant = AltitudePlant(PROTOTYPE_ALTITUDE, DelaySpec(0.0), z0=0.0, floor=None)
    truth = []
    for _ in range(int(round(duration / 0.01))):
        truth.append((plant.z, plant.z_dot))
        plant.step(0.01, 100)
    truth = np.array(truth)
    noise_std = math.sqrt(np.mean(truth[:, 0] ** 2) / 10 ** (25 / 10))
    y = truth[:, 0] + np.random.default_rng(seed).normal(0, noise_std, len(truth))
    out = {"t": 0.01 * np.arange(len(truth)), "z": truth[:, 0], "z_dot": truth[:, 1], "y": y,
           "noise_std": np.array(noise_std)}
    for name, make in zip(DIFFERENTIATORS, (high_gain, hosm, homd)):
        d = make(gains, unit_scale=100.0)  # gains tuned in cm, as the thesis's
        est = np.array([d.step(0.01, v)[:2] for v in y])
        out[f"{name}_z"], out[f"{name}_z_dot"] = est[:, 0], est[:, 1]
    return out


def differentiator_errors(data: dict[str, np.ndarray], after: float = 5.0) -> dict[str, tuple[float, float]]:
    """RMS error of each differentiator's z and z_dot after `after` s (m, m/s)."""
    keep = data["t"] >= after
    return {name: (math.sqrt(np.mean((data[f"{name}_z"][keep] - data["z"][keep]) ** 2)),
                   math.sqrt(np.mean((data[f"{name}_z_dot"][keep] - data["z_dot"][keep]) ** 2)))
            for name in DIFFERENTIATORS}


def plot_differentiators(data: dict[str, np.ndarray], path: str | Path, title: str) -> None:
    """Figures 3.1 (altitude estimation) and 3.2 (velocity estimation), and each one's error."""
    t = data["t"]
    plt, fig, axes = panels(3, 10)
    axes[0].plot(t, 100 * data["y"], ".", ms=1, color="0.7", label="measurement")
    axes[0].plot(t, 100 * data["z"], "k", lw=1.2, label="real")
    axes[1].plot(t, 100 * data["z_dot"], "k", lw=1.2, label="real")
    for name in DIFFERENTIATORS:
        axes[0].plot(t, 100 * data[f"{name}_z"], lw=0.8, label=name)
        axes[1].plot(t, 100 * data[f"{name}_z_dot"], lw=0.8, label=name)
        axes[2].plot(t, 100 * (data[f"{name}_z_dot"] - data["z_dot"]), lw=0.8, label=f"{name} velocity error")
    axes[0].set_ylabel("altitude (cm)")
    axes[1].set_ylabel("velocity (cm/s)")
    axes[2].set_ylabel("error (cm/s)")
    axes[2].set_xlabel("t (s)")
    for ax in axes[1:]:
        ax.set_ylim(*np.percentile(100 * data["z_dot"], [0, 100]) + np.array([-15.0, 15.0]))
    axes[2].set_ylim(-15.0, 15.0)
    finish_figure(plt, fig, axes, path, title)


def settled_error(spec, rows: list[dict[str, float]], window: float = 50.0) -> float:
    """The largest error over the last `window` s: |z - z_ref| (altitude), |Q - Q_ref| (planar), in m."""
    tail = [r for r in rows if r["t"] >= rows[-1]["t"] - window]
    if isinstance(spec, AltitudeScenario):
        return max(abs(r["z"] - r["z_ref"]) for r in tail)
    return max(math.hypot(r["s"] - r["s_ref"], r["r"] - r["r_ref"]) for r in tail)


def plot_altitude(rows: list[dict[str, float]], path: str | Path, title: str) -> None:
    """The panels of Figures 3.4-3.13: altitude, velocity estimate, switching signal, disturbance, command."""
    data = {c: np.array([r[c] for r in rows]) for c in ALTITUDE_COLUMNS}
    t = data["t"]
    plt, fig, axes = panels(5, 12)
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
    finish_figure(plt, fig, axes, path, title)


PLANAR_COLUMNS = ("t", "s", "r", "s_ref", "r_ref", "d_s", "d_r", "d_s_hat", "d_r_hat", "psi", "u", "v")
CM_S2 = 0.01  # m/s^2 per cm/s^2
NOISE_STD = math.sqrt(0.001) * CM_S2  # "variance 0.001" (cm/s^2)^2 on d_x, d_y (4.5.2)


@dataclass
class PlanarScenario:
    name: str
    vehicle: str = "v2"
    plant: str = "v2"
    rate: float = 100.0
    duration: float = 150.0
    start: tuple[float, float, float] = (0.0, 0.0, -math.pi / 4)  # Q at (s, r), yaw psi
    target: tuple[float, float] = (2.0, 2.0)
    trajectory_end: float | None = None  # cubic (4.19) to the target, ending at this time
    compensation: bool = True
    disturbances: Disturbances = field(default_factory=Disturbances)


def scaled_terms(terms: list[dict], factor: float) -> list[dict]:
    """Disturbance terms with their sizes (value, amplitude, std) multiplied by `factor`."""
    return [{k: (v * factor if k in ("value", "amplitude", "std") else v) for k, v in t.items()} for t in terms]


def _cm(terms: list[dict]) -> list[dict]:
    """Terms written in the thesis's cm/s^2, converted to m/s^2."""
    return scaled_terms(terms, CM_S2)


def _noise(seed: int) -> dict:
    return {"type": "noise", "std": math.sqrt(0.001), "seed": seed, "period": 0.01}  # cm/s^2, via _cm


def _piecewise_sine(switch: float, before: tuple[float, float, float], after: tuple[float, float, float]) -> list[dict]:
    """A sin(w t) + c before `switch`, then A' sin(w' t) + c' (4.5.2.2), with windowed terms."""
    (a0, w0, c0), (a1, w1, c1) = before, after
    return [{"type": "sine", "amplitude": a0, "omega": w0, "end": switch}, {"type": "constant", "value": c0, "end": switch},
            {"type": "sine", "amplitude": a1, "omega": w1, "start": switch}, {"type": "constant", "value": c1, "start": switch}]


DEG = math.pi / 180


def tracking_terms() -> dict[str, list[dict]]:
    """4.5.3's disturbances, as terms (SI): d_x = -1, d_y = 2 cm/s^2; d_psi = -0.2, read in the unit b_psi
    is read in (deg/s^2); white noise on all three."""
    return {"d_x": _cm([{"type": "constant", "value": -1.0}, _noise(1)]),
            "d_y": _cm([{"type": "constant", "value": 2.0}, _noise(2)]),
            "d_psi": [{"type": "constant", "value": -0.2 * DEG},
                      {"type": "noise", "std": math.sqrt(0.001) * DEG, "seed": 3, "period": 0.01}]}


def planar_named() -> dict[str, PlanarScenario]:
    d = parse_disturbances
    test2_x = _piecewise_sine(150.0, (2.0, 0.2, 1.0), (-4.0, 0.1, -2.0))
    test2_y = _piecewise_sine(100.0, (-4.0, 0.1, -2.0), (2.0, 0.2, 1.0))
    return {
        # 4.5.2.1: d_x = 2, then -1 from 100 s; d_y = -1, then 2 from 50 s (cm/s^2); white noise on both
        "planar-1": PlanarScenario("planar-1", duration=150.0, disturbances=d({
            "d_x": _cm([{"type": "constant", "value": 2.0}, {"type": "step", "time": 100.0, "value": -3.0}, _noise(1)]),
            "d_y": _cm([{"type": "constant", "value": -1.0}, {"type": "step", "time": 50.0, "value": 3.0}, _noise(2)])})),
        # 4.5.2.2: slowly varying sines that switch at 150 s (d_x) and 100 s (d_y)
        "planar-2": PlanarScenario("planar-2", duration=200.0, disturbances=d({
            "d_x": _cm(test2_x + [_noise(1)]), "d_y": _cm(test2_y + [_noise(2)])})),
        # 4.5.2.3: test 2 against the mismatched "real system"
        "planar-3": PlanarScenario("planar-3", plant="v2-real", duration=200.0, disturbances=d({
            "d_x": _cm(test2_x + [_noise(1)]), "d_y": _cm(test2_y + [_noise(2)])})),
        # 4.5.3: cubic (4.19) to (-2, 2) m at t_f = 30 s, with tracking_terms
        "tracking": PlanarScenario("tracking", duration=60.0, target=(-2.0, 2.0), trajectory_end=30.0,
                                   disturbances=d(tracking_terms())),
    }


def run_planar(spec: PlanarScenario) -> list[dict[str, float]]:
    """Fly a planar scenario on the nominal plant (4.1); one row per step (PLANAR_COLUMNS)."""
    from blimp_core.models.nominal import PlanarPlant, PlanarState
    from blimp_core.models.params import PLANAR_SETS
    from blimp_core.gnc.planar import CubicTrajectory, PlanarController, PlanarReference, Q_DISTANCE

    model, plant_model = PLANAR_SETS[spec.vehicle], PLANAR_SETS[spec.plant]
    s0, r0, psi0 = spec.start
    plant = PlanarPlant(plant_model, spec.disturbances,
                        PlanarState(x=s0 - Q_DISTANCE * math.cos(psi0), y=r0 - Q_DISTANCE * math.sin(psi0), psi=psi0))
    controller = PlanarController(model, compensation=spec.compensation)
    period = 1.0 / spec.rate
    if spec.trajectory_end is not None:
        paths = (CubicTrajectory(0.0, spec.trajectory_end, s0, spec.target[0]),
                 CubicTrajectory(0.0, spec.trajectory_end, r0, spec.target[1]))
    rows = []
    for k in range(int(round(spec.duration * spec.rate)) + 1):
        t = k * period
        if spec.trajectory_end is not None:
            (sr, sd, sdd), (rr, rd, rdd) = paths[0].sample(t), paths[1].sample(t)
            ref = PlanarReference(sr, rr, sd, rd, sdd, rdd)
        else:
            ref = PlanarReference(*spec.target)
        st = plant.state
        out = controller.step(period, st.x, st.y, st.psi, ref)
        d_x, d_y, d_psi = plant.disturbance(t)
        rows.append({"t": t, "s": out.s, "r": out.r, "s_ref": ref.s, "r_ref": ref.r,
                     "d_s": d_x - Q_DISTANCE * math.sin(st.psi) * d_psi,  # (4.11)
                     "d_r": d_y + Q_DISTANCE * math.cos(st.psi) * d_psi,
                     "d_s_hat": out.d_s_hat, "d_r_hat": out.d_r_hat, "psi": st.psi, "u": out.u, "v": out.v})
        plant.step(period, out.u, out.v)
    return rows


def plot_planar(rows: list[dict[str, float]], path: str | Path, title: str) -> None:
    """The panels of Figures 4.3-4.14: Q position and reference, disturbances and estimates, yaw, inputs."""
    data = {c: np.array([r[c] for r in rows]) for c in PLANAR_COLUMNS}
    t = data["t"]
    plt, fig, axes = panels(4, 10)
    for name, ref in (("s", "s_ref"), ("r", "r_ref")):
        axes[0].plot(t, 100 * data[name], label=name)
        axes[0].plot(t, 100 * data[ref], "--", label=ref)
    axes[0].set_ylabel("Q (cm)")
    for name in ("d_s", "d_r"):
        axes[1].plot(t, 100 * data[name], alpha=0.5, label=name)
        axes[1].plot(t, 100 * data[name + "_hat"], label=name + "_hat")
    axes[1].set_ylabel("disturbance (cm/s^2)")
    axes[2].plot(t, data["psi"], label="psi")
    axes[2].set_ylabel("yaw (rad)")
    axes[3].plot(t, data["u"], label="u")
    axes[3].plot(t, data["v"], label="v")
    axes[3].set_ylabel("command")
    axes[3].set_xlabel("t (s)")
    finish_figure(plt, fig, axes, path, title)
