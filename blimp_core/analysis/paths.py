"""Paths flown by the point-Q chain and by the exact controller of 4.2.1.1, in one process on the
nominal plant (4.1) and on the 6-DOF plant, with and without the disturbances of the thesis's tracking
test (4.5.3): the comparison table of docs/exact.md (`blimp scenario --paths`).

Both controllers are given the same flat trajectory of the body centre (blimp_core/gnc/flat_trajectory.py):
the Q law as Q's reference with the heading the trajectory implies (exact.point_q_reference), the exact
law as the trajectory itself (mode "exact"; its low-speed law from and to rest). The blimp starts at rest at
the path's start, heading along it, and holds there `settle` s before the trajectory starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from blimp_core.analysis.scenarios import scaled_terms, tracking_terms
from blimp_core.gnc.exact import ExactGains, flat_inputs, point_q_reference
from blimp_core.gnc.flat_trajectory import FlatTrajectory, lemniscate, straight, through
from blimp_core.gnc.flight import AltitudeChannel, PlanarChannel, mix_motors, world_planar_model
from blimp_core.gnc.sequencer import Reference, wrap_angle
from blimp_core.models.disturbances import Disturbances, parse_disturbances
from blimp_core.models.params import V2_ALTITUDE, V2_PHYSICAL, V2_PLANAR

ALTITUDE = 1.5  # m, held throughout: the comparison is of the planar chains
# the plan view of the waypoints mission (deploy/missions/waypoints.toml) from its start, corners rounded
WAYPOINTS_PLAN = ((0.0, 0.0), (0.3, 0.0), (1.3, 0.0), (1.3, -0.5), (1.3, -1.0))
PATHS = {
    "straight": lambda: straight((0.0, 0.0), (2.0, 0.0)),
    "lemniscate": lambda: lemniscate(2.0, 1.0),
    "waypoints": lambda: through(WAYPOINTS_PLAN),
}
CONTROLLERS = ("q", "exact")
PLANTS = ("nominal", "6dof")


def tracking_disturbances(plant: str) -> Disturbances:
    """4.5.3's disturbances (scenarios.tracking_terms), as accelerations on the nominal plant and as the
    force and torque that give them on the 6-DOF plant (its inertia with the added mass, M_11, M_22, M_66
    of (2.16))."""
    terms = tracking_terms()
    if plant == "nominal":
        return parse_disturbances(terms)
    from blimp_core.models.sixdof import SixDofPlant

    M = SixDofPlant(V2_PHYSICAL).M
    channel = {"d_x": ("force_x", M[0, 0]), "d_y": ("force_y", M[1, 1]), "d_psi": ("torque_z", M[5, 5])}
    return parse_disturbances({channel[k][0]: scaled_terms(items, channel[k][1]) for k, items in terms.items()})


@dataclass(frozen=True)
class PathCase:
    path: str  # a key of PATHS
    speed: float  # m/s, the cruise
    controller: str = "exact"  # "q" (the point-Q chain) or "exact"
    plant: str = "6dof"  # "nominal" (4.1) or "6dof"
    disturbed: bool = False  # 4.5.3's disturbances
    seed: int = 0
    rate: float = 100.0
    noise: float = 0.001  # m of mocap noise (std); the yaw's 0.001 rad
    settle: float = 10.0  # s held at the start first
    after: float = 10.0  # s flown after the trajectory's end


@dataclass
class PathResult:
    case: PathCase
    rms: float  # m, body centre against the trajectory, from its start to its end
    max: float  # m
    heading_tangent_rms: float  # rad, against the path's tangent, while moving faster than a third of the cruise
    heading_implied_rms: float  # rad, against the heading the trajectory implies (flat_inputs), same samples
    effort: float  # mean |u_left| + |u_right| while moving, command units
    max_spin: float  # the largest |v| asked of the motors (applied), command units
    max_u_ddot: float  # units/s^2, the largest |u''| (4.4) asked (0 for the Q law)
    exact_share: float  # of the moving steps flown by the exact law
    duration: float  # s, the trajectory's
    rows: list[dict] = field(default_factory=list, repr=False)


class PlanarOnly:
    """The nominal plant (4.1) driven by the (u, v) the two motors amount to (applied_inputs), the
    altitude left out: the model the controllers are designed on, exactly (NominalPlant3D takes the raw
    sum and difference of the commands instead, which the thrust mixing of motor_split does not)."""

    def __init__(self, disturbances: Disturbances, position, yaw: float):
        from blimp_core.models.nominal import PlanarPlant, PlanarState

        self.plant = PlanarPlant(world_planar_model(V2_PLANAR), disturbances,
                                 PlanarState(x=position[0], y=position[1], psi=yaw))

    def truth(self):
        st = self.plant.state
        return SimpleNamespace(position=(st.x, st.y, ALTITUDE), euler=(0.0, 0.0, st.psi))

    def step(self, dt: float, applied: tuple[float, float]):
        self.plant.step(dt, *applied)
        return self.truth()


def _plant(case: PathCase, start: tuple[float, float], heading: float):
    disturbances = tracking_disturbances(case.plant) if case.disturbed else Disturbances()
    position = (start[0], start[1], ALTITUDE)
    if case.plant == "nominal":
        return PlanarOnly(disturbances, position, heading)
    if case.plant == "6dof":
        from blimp_core.models.sixdof import SixDofPlant

        return SixDofPlant(V2_PHYSICAL, disturbances, position=position, yaw=heading)
    raise ValueError(f"plant {case.plant!r}: one of {', '.join(PLANTS)}")


def fly_path(case: PathCase, keep_rows: bool = False, exact_gains: ExactGains = ExactGains()) -> PathResult:
    """Fly one case and measure it (PathResult)."""
    if case.path not in PATHS or case.controller not in CONTROLLERS:
        raise ValueError(f"path {case.path!r} / controller {case.controller!r}: paths {', '.join(PATHS)}, "
                         f"controllers {', '.join(CONTROLLERS)}")
    period = 1.0 / case.rate
    trajectory = FlatTrajectory(PATHS[case.path](), case.speed, t0=case.settle)
    heading0 = trajectory.start_heading
    plant = _plant(case, trajectory.start, heading0)
    altitude = AltitudeChannel(V2_ALTITUDE, period)
    planar = PlanarChannel(V2_PLANAR, exact_gains=exact_gains)
    model = world_planar_model(V2_PLANAR)
    q = planar.planar.gains.q
    rng = np.random.default_rng(case.seed)
    errors, tangent, implied_err, effort, spins, u_ddots, exact_steps, rows = [], [], [], [], [], [], 0, []
    heading = heading0
    truth = plant.truth()
    mode = "exact" if case.controller == "exact" else "position"
    for k in range(int(round((case.settle + trajectory.duration + case.after) * case.rate))):
        t = k * period
        x, y, z = (p + n for p, n in zip(truth.position, rng.normal(0.0, case.noise, 3)))
        yaw = wrap_angle(truth.euler[2] + rng.normal(0.0, 0.001))
        flat = trajectory.sample(t)
        speed = math.hypot(flat.x[1], flat.y[1])
        if speed > 1e-6:
            heading = math.atan2(flat.y[1], flat.x[1])
        implied = flat_inputs(model, flat, heading)
        s, r, s_dot, r_dot, s_ddot, r_ddot = point_q_reference(flat, implied, q)
        ref = Reference(mode, s, r, ALTITUDE, s_dot, r_dot, 0.0, s_ddot, r_ddot, 0.0, implied.psi, flat=flat)
        u_z, _ = altitude.step(period, z, ref)
        u_left, u_right, _ = planar.step(period, x, y, yaw, ref)
        true_x, true_y = truth.position[:2]
        moving = trajectory.t0 < t <= trajectory.t_end
        if moving:
            errors.append(math.hypot(true_x - flat.x[0], true_y - flat.y[0]))
            effort.append(abs(u_left) + abs(u_right))
            spins.append(abs(planar.applied[1]))
            if planar.exact_flying:
                exact_steps += 1
                u_ddots.append(abs(planar.exact.u_ddot_asked))
            if speed > case.speed / 3:
                tangent.append(wrap_angle(truth.euler[2] - heading))
                implied_err.append(wrap_angle(truth.euler[2] - implied.psi))
        if keep_rows:
            rows.append({"t": t, "x": true_x, "y": true_y, "x_ref": flat.x[0], "y_ref": flat.y[0],
                         "psi": truth.euler[2], "psi_ref": implied.psi, "u_left": u_left, "u_right": u_right,
                         "exact": float(planar.exact_flying)})
        truth = plant.step(period, planar.applied if case.plant == "nominal" else mix_motors(u_z, u_left, u_right))

    def rms(values):
        return float(np.sqrt(np.mean(np.square(values)))) if values else 0.0
    return PathResult(case, rms(errors), float(max(errors)), rms(tangent), rms(implied_err), float(np.mean(effort)),
                      float(max(spins)), float(max(u_ddots, default=0.0)), exact_steps / max(1, len(errors)),
                      trajectory.duration, rows)


def comparison_cases() -> list[PathCase]:
    """The cases of the comparison table: each path by both controllers on both plants, and on the 6-DOF
    plant with 4.5.3's disturbances."""
    paths = (("straight", 0.15), ("lemniscate", 0.1), ("lemniscate", 0.15), ("waypoints", 0.15))
    return [PathCase(path, speed, controller, plant, disturbed)
            for path, speed in paths for plant, disturbed in (("nominal", False), ("6dof", False), ("6dof", True))
            for controller in CONTROLLERS]


def comparison_table(results: list[PathResult]) -> str:
    """The comparison as a markdown table, one row per case."""
    lines = ["| path | plant | controller | centre RMS / max (cm) | heading vs tangent / implied, RMS (rad) | "
             "effort (units) | max spin (units) | max u'' (units/s^2) | flown exact |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        c = r.case
        plant = c.plant + (", disturbed" if c.disturbed else "")
        lines.append(f"| {c.path} {c.speed:g} m/s | {plant} | {'point Q' if c.controller == 'q' else 'exact'} | "
                     f"{100 * r.rms:.2f} / {100 * r.max:.2f} | {r.heading_tangent_rms:.3f} / {r.heading_implied_rms:.3f} | "
                     f"{r.effort:.0f} | {r.max_spin:.0f} | {r.max_u_ddot:.0f} | {100 * r.exact_share:.0f} % |")
    return "\n".join(lines)


REPORT_CASES = tuple(PathCase("lemniscate", 0.15, controller, plant, disturbed)
                     for plant, disturbed in (("nominal", False), ("6dof", False), ("6dof", True))
                     for controller in CONTROLLERS)  # what `blimp report --scenarios exact` flies


def plot_paths(results: list[PathResult], path, title: str) -> None:
    """The plan view of each case's flight against its trajectory, one panel per plant (the rows of
    fly_path(keep_rows=True)), and the centre's error in time beneath."""
    from blimp_core.analysis.scenarios import ScenarioError, finish_figure
    from blimp_core.analysis.figures import NoMatplotlib, pyplot

    try:
        plt = pyplot("--plot")
    except NoMatplotlib as err:
        raise ScenarioError(str(err)) from None
    plants = list(dict.fromkeys((r.case.plant, r.case.disturbed) for r in results))
    fig, axes = plt.subplots(2, len(plants), figsize=(5 * len(plants), 8), squeeze=False)
    for column, (plant, disturbed) in enumerate(plants):
        plan, error = axes[0][column], axes[1][column]
        flown = [r for r in results if (r.case.plant, r.case.disturbed) == (plant, disturbed)]
        rows = flown[0].rows
        plan.plot([w["x_ref"] for w in rows], [w["y_ref"] for w in rows], "k--", lw=1, label="trajectory")
        for r in flown:
            label = "point Q" if r.case.controller == "q" else "exact"
            plan.plot([w["x"] for w in r.rows], [w["y"] for w in r.rows], lw=1,
                      label=f"{label} ({100 * r.rms:.1f} cm RMS)")
            error.plot([w["t"] for w in r.rows],
                       [100 * math.hypot(w["x"] - w["x_ref"], w["y"] - w["y_ref"]) for w in r.rows], lw=1, label=label)
        plan.set_title(plant + (", disturbed" if disturbed else ""))
        plan.set_xlabel("x (m)")
        plan.set_ylabel("y (m)")
        plan.set_aspect("equal", adjustable="datalim")
        error.set_xlabel("t (s)")
        error.set_ylabel("body centre error (cm)")
    finish_figure(plt, fig, axes.flatten(), path, title)
