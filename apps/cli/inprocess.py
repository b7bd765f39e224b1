"""A deployment's whole graph in this process: the simulator and every node of the chain, their own code
(their modules' `build`, the bus's numbering, pairing, answering), on the in-process bus
(blimp_core/bus/harness.py LocalGraph), one thread, deterministic.

This is the lockstep of `blimp sim` without a router or a process: each step the simulator publishes
(`Simulator.publish`), every node handles what came until nothing is queued (the chain's answer to the
step's pose reaches the simulated board), and the simulator applies the frames and steps the plant
(`Simulator.apply`). So the flight is the one the processes fly, step for step and to the bit (the same
truth.csv: tests/test_mission_flight.py), at ~0.6 ms a step: what `blimp scenario` flights, the push
sweeps, the suite's flight tests and the identification's experiments use. The rows it gives (FLIGHT_COLUMNS) are the truth at each step with what the
chain answered to that step's pose.
"""

from __future__ import annotations

import importlib
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from apps.cli.parallel import in_parallel
from apps.cli.simrun import experiment_deployment
from apps.experiment import ExperimentNode
from apps.sequencer import SequencerNode
from apps.sim.simulator import Simulator
from apps.sim.vehicle import serve_handshakes
from blimp_core.base import config as configmod
from blimp_core.base.sections import COMPOSABLE
from blimp_core.analysis import scenario_files
from blimp_core.base import topics
from blimp_core.models.disturbances import Disturbances, Signal, parse_disturbances
from blimp_core.gnc.flight import world_planar_model
from blimp_core.bus.harness import LocalGraph, Member
from blimp_core.gnc.sequencer import Sequencer
from blimp_core.models.params import PlanarModel, vehicle_params
from blimp_core.gnc.planar import applied_inputs, point_q
from blimp_core.analysis.scenario_files import FLIGHT_COLUMNS, MISSIONS, FlightScenario, PushResult

SIM_CONFIG = Path(__file__).resolve().parents[2] / "deploy" / "sim.toml"
NOT_IN_PROCESS = ("router", "plant_sim")  # the simulator is the graph's own member; nothing to route


class InProcessError(RuntimeError):
    """The graph could not fly (a node that cannot run in-process, a pose the chain did not answer)."""


@dataclass
class Flight:
    """An in-process flight: its rows (FLIGHT_COLUMNS), the sequencer's state machine at the end, the
    simulator (its vehicles' truth rows, its figures)."""

    rows: list[dict[str, float]]
    sequencer: Sequencer
    simulator: Simulator

    def truth_csv(self, vehicle: int = 0) -> str:
        """The truth.csv `blimp sim` writes for this flight (its bytes)."""
        return self.simulator.truth_csv(self.simulator.vehicles[vehicle])


def members(deployment: configmod.Deployment, disturbances: dict | None) -> list[Member]:
    """The graph's nodes: the simulator first, then each process of the deployment as its module builds it
    (a composed process's nodes each on their own)."""
    out = [Member("sim", lambda node, _: Simulator(node, node.deployment["sim"], disturbances), follows_clock=False)]
    for name, proc in deployment.processes.items():
        app = proc["app"]
        if app in NOT_IN_PROCESS or app == "compose":
            continue
        if app not in COMPOSABLE:
            raise InProcessError(f"{deployment.path}: [processes.{name}] app = {app!r} does not run in-process "
                                 f"(the nodes that do: {', '.join(COMPOSABLE)})")
        module = importlib.import_module(f"apps.{app}")
        out.append(Member(name, module.build, module.FOLLOWS_CLOCK,
                          vehicle=proc["vehicle"] or deployment.vehicles[0]))
    return out


class _Latest:
    """The last sample of each topic of one vehicle the chain published this step."""

    def __init__(self, graph: LocalGraph, vehicle: str, names: tuple[str, ...]):
        self.now: dict[str, Any] = {}
        for name in names:
            schema = topics.schema(name)

            def take(sample, name=name, schema=schema) -> None:
                self.now[name] = sample.sample if sample.sample is not None else schema.decode(
                    sample.payload.to_bytes())
            graph.hub.subscribe(topics.key(vehicle, name), take)


ROW_TOPICS = (topics.STATE, topics.SETPOINT, topics.CMD_ALTITUDE, topics.CMD_PLANAR)


class InProcessGraph:
    """A deployment's graph in this process (the simulator and every node), stepped as the simulator's
    lockstep steps the processes: `run` publishes each step, lets every node handle what came until
    nothing is queued (the chain's answer reaches the simulated board), applies the frames and steps
    the plants."""

    def __init__(self, deployment: configmod.Deployment, disturbances: dict[str, Disturbances] | None = None):
        sim_cfg = deployment["sim"]
        if sim_cfg["mocap"] != "zenoh" or sim_cfg["radio"] != "zenoh":
            raise InProcessError(f"{deployment.path}: in-process, the simulated mocap and radio go over the bus "
                                 f"([sim] mocap = \"zenoh\", radio = \"zenoh\"), not {sim_cfg['mocap']!r} / "
                                 f"{sim_cfg['radio']!r}")
        self.deployment = deployment
        self.graph = LocalGraph(deployment, members(deployment, disturbances), capture=False)
        self.sim: Simulator = self.graph.built["sim"]
        for node in self.graph.nodes.values():
            node.announce()
        self.graph.settle()
        open_links(self.graph, self.sim)

    def built(self, kind: type):
        """The node object of that class the graph built (None: no such node)."""
        return next((b for b in self.graph.built.values() if isinstance(b, kind)), None)

    def run(self, end: float, stop_when_done: bool = True, answered: Callable[[int], None] | None = None) -> None:
        """Steps 0, 1, ... until every mission completed (stop_when_done) or step time `end` passed;
        answered(k) is called once the chain has answered step k, before the plants move."""
        sim, graph = self.sim, self.graph
        k = 0
        while True:
            sim.publish(k)
            graph.settle()
            if not sim.answered(k):  # a handshake answered by the board: what it opened, handled
                graph.settle()
                if not sim.answered(k):  # in one thread nothing is late: a node that does not answer
                    raise InProcessError(f"{self.deployment.path}: step {k}: no radio frame answered pose "
                                         f"{sim.awaited(k)} (the "
                                         f"nodes: {', '.join(graph.nodes)}); a deployment whose chain does not "
                                         "answer each pose cannot fly in-process")
            if answered is not None:
                answered(k)
            sim.apply(k)
            if stop_when_done and sim.completed():
                return
            if k * sim.period >= end:
                return
            k += 1

    def close(self) -> None:
        self.graph.close()


def fly(deployment: configmod.Deployment, *, disturbances: dict[str, Disturbances] | None = None,
        duration: float | None = None, stop_when_done: bool = True) -> Flight:
    """Fly the deployment's simulated mission in this process: until every mission completed
    (stop_when_done) or `duration` s ([sim] duration by default) passed."""
    graph = InProcessGraph(deployment, disturbances)
    try:
        sequencer = graph.built(SequencerNode)
        if sequencer is None:
            raise InProcessError(f"{deployment.path}: no sequencer among its processes: no mission to fly")
        latest = _Latest(graph.graph, deployment.vehicles[0], ROW_TOPICS)
        model = world_planar_model(vehicle_params(deployment["vehicle"]).planar)
        rows: list[dict[str, float]] = []

        def answered(k: int) -> None:
            rows.append(row(k * graph.sim.period, graph.sim.vehicles[0].truth, latest.now, sequencer.sequencer, model))
            latest.now.clear()

        graph.run(deployment["sim"]["duration"] if duration is None else duration, stop_when_done, answered)
    finally:
        graph.close()
    return Flight(rows, sequencer.sequencer, graph.sim)


def fly_experiment(deployment: configmod.Deployment) -> ExperimentNode:
    """Fly the experiment of a deployment made by experiment_deployment in this process, until it
    completed or [sim] duration passed: its node, with the rows it flew (the rows `blimp experiment`
    writes in experiment.csv)."""
    graph = InProcessGraph(deployment)
    try:
        experiment = graph.built(ExperimentNode)
        if experiment is None:
            raise InProcessError(f"{deployment.path}: no experiment among its processes")
        graph.run(deployment["sim"]["duration"])
    finally:
        graph.close()
    return experiment


def open_links(graph: LocalGraph, sim: Simulator, tries: int = 20) -> None:
    """With a radio key: the bridge's handshakes answered by the simulated board before the first step,
    as the process waits for them (wait_radio_links)."""
    for _ in range(tries):
        if all(v.key is None or v.link_up for v in sim.vehicles):
            return
        for v in sim.vehicles:
            serve_handshakes(v, 0.0)
        graph.settle()
    raise InProcessError("no radio session opened with the simulated board in-process (the same key on both?)")


def row(t: float, truth, now: dict[str, Any], seq: Sequencer, model: PlanarModel) -> dict[str, float]:
    """One step of the flight: the truth at t and what the chain answered to that step's pose (u, v:
    the thesis's inputs the two horizontal motors sent amount to in the controllers' model, (4.1))."""
    tx, ty, tz = truth.position
    tpsi = truth.euler[2]
    nan = float("nan")
    state, ref = now.get(topics.STATE), now.get(topics.SETPOINT)
    alt, planar = now.get(topics.CMD_ALTITUDE), now.get(topics.CMD_PLANAR)
    u, v = (0.0, 0.0) if planar is None else applied_inputs(model, *map(round, planar.left_right()))
    s, r = point_q(tx, ty, tpsi)
    return {"t": t, "s": s, "r": r,
            "s_ref": ref.s if ref else nan, "r_ref": ref.r if ref else nan, "d_s": nan, "d_r": nan,
            "d_s_hat": planar.d_s_hat if planar else nan, "d_r_hat": planar.d_r_hat if planar else nan, "psi": tpsi,
            "u": u, "v": v, "x": tx, "y": ty, "z": tz,
            "z_ref": ref.z if ref else nan, "d_z_hat": alt.d_z_hat if alt else nan,
            "u_z": alt.u_z if alt else 0.0, "stale": bool(state is None or state.stale),
            "waypoint": seq.index if seq.waypoint is not None else -1}


def scenario_deployment(spec: FlightScenario, base: Path = SIM_CONFIG) -> configmod.Deployment:
    """The deployment a flight scenario flies: deploy/sim.toml with the scenario's start, rate, mocap,
    seed, mission, models and failsafe (its disturbances are handed to the simulator as they are)."""
    mission = Path(spec.mission)
    mission = mission if mission.is_absolute() or mission.exists() else MISSIONS / mission
    sets = {"sim.start": list(spec.start), "sim.rate": spec.rate, "controllers.rate": spec.rate,
            "sim.mocap_noise": spec.mocap_noise, "sim.seed": spec.seed, "sim.outlier_rate": spec.outlier_rate,
            "sim.outlier_distance": spec.outlier_distance, "sim.duration": spec.duration,
            "sequencer.mission": str(mission.resolve())}
    for key in ("mocap_timeout", "estimator_timeout", "command_timeout", "hold_time", "latch"):
        sets[f"failsafe.{key}"] = getattr(spec.failsafe, key)
    if spec.params_file:
        sets["vehicle.params_file"] = str(Path(spec.params_file).resolve())
    if spec.plant_params:
        sets["sim.plant_params"] = str(Path(spec.plant_params).resolve())
    return configmod.load(base, [f"{k}={json.dumps(v)}" for k, v in sets.items()])


def run_flight(spec: FlightScenario) -> tuple[list[dict[str, float]], Sequencer]:
    """A flight scenario flown in-process (its rows, the sequencer at the end)."""
    deployment = scenario_deployment(spec)
    flight = fly(deployment, disturbances={deployment.vehicles[0]: spec.disturbances}, duration=spec.duration,
                 stop_when_done=spec.stop_when_done)
    return flight.rows, flight.sequencer


def run_scenario(spec) -> tuple[list[dict[str, float]], tuple[str, ...]]:
    """Any scenario (`blimp scenario`): a flight by the graph, the thesis's altitude and planar loops as
    blimp_core/analysis/scenarios.py runs them; its rows and CSV columns."""
    if isinstance(spec, FlightScenario):
        return run_flight(spec)[0], FLIGHT_COLUMNS
    return scenario_files.run(spec)


def push_flight(spec: FlightScenario, degrees: float) -> PushResult:
    """The scenario flown with its push from `degrees` added to its disturbances (on Q's held point:
    the mission's last waypoint)."""
    a = math.radians(degrees)
    impulse = {"type": "impulse", "time": spec.push_time, "duration": spec.push_duration}
    push = parse_disturbances({"force_x": [{**impulse, "value": spec.push * math.cos(a)}],
                               "force_y": [{**impulse, "value": spec.push * math.sin(a)}]})
    channels = dict(spec.disturbances.channels)
    for name, signal in push.channels.items():
        channels[name] = Signal([*(channels[name].terms if name in channels else ()), *signal.terms])
    rows, sequencer = run_flight(replace(spec, disturbances=Disturbances(channels), stop_when_done=False))
    point = sequencer.mission.waypoints[-1].position
    t = np.array([r["t"] for r in rows])
    err = np.hypot(np.array([r["s"] for r in rows]) - point[0], np.array([r["r"] for r in rows]) - point[1])
    psi = np.unwrap([r["psi"] for r in rows])
    after = t >= spec.push_time
    out = t[after & (err >= 0.10)]
    return PushResult(degrees, float(err[after].max()), float(out.max() - spec.push_time) if out.size else 0.0,
                      float(np.max(np.abs(psi[after] - psi[after][0]))))


def push_sweep(spec: FlightScenario) -> list[PushResult]:
    """One push flight per direction, at once on every core (in_parallel)."""
    return in_parallel(push_flight, [(spec, 360.0 * i / spec.push_directions) for i in range(spec.push_directions)])


def experiment_rows(config: str | Path, kind: str, sets: list[str]) -> list[dict]:
    """The rows `blimp experiment KIND --config CONFIG --set ...` writes, flown in this process."""
    deployment, _ = experiment_deployment(config, kind, sets)
    node = fly_experiment(deployment)
    if not node.experiment.completed:
        raise InProcessError(f"{deployment.path}: experiment {kind} did not complete within [sim] duration "
                             f"{deployment['sim']['duration']:g} s")
    return node.rows

