"""Experiment: state -> cmd/altitude + cmd/planar, in place of the sequencer and the controllers, for
the identification tests of thesis 2.6 (blimp_core/analysis/experiments.py; `blimp experiment KIND`).

Every state is answered by one command pair (so the radio bridge's failsafe and a lockstep
simulation work as in flight); a stale state by zero commands, disarmed. Each step is a row of
<run>/experiment.csv (what `blimp identify` fits); mission/status says how far it is (the
simulator ends the run when it says completed). In one process with the rest of the graph
(apps/cli/inprocess.py fly_experiment) the rows are kept in the node instead.
"""

from __future__ import annotations

import csv
import json

from blimp_core.base import topics
from blimp_core.bus.node import Node
from blimp_core.bus.process import app_main
from blimp_core.analysis.experiments import COLUMNS, Experiment, plan
from blimp_core.gnc.flight import gains_from_config
from blimp_core.base.messages import AltitudeCommand, MissionState, MissionStatus, PlanarCommand, State
from blimp_core.gnc.mission import Volume
from blimp_core.models.params import vehicle_params
from blimp_core.bus.rundir import EXPERIMENT_PLAN, EXPERIMENT_ROWS


class ExperimentNode:
    """The experiment's node: its plan, the Experiment it steps, the rows it flew (in `rows`, and in
    <run>/experiment.csv when the launcher gave it a run directory; in-process none is written)."""

    def __init__(self, node: Node, cfg: dict):
        self.node = node
        params = vehicle_params(node.deployment["vehicle"])
        period = 1.0 / node.deployment["controllers"]["rate"]
        vehicle = node.deployment["vehicle"]
        # The d_z differentiator at full speed unless the deployment sets its scale: an experiment flies a blimp
        # its models may be far from (that is why it runs), and the noise-aware slowing of the flights
        # (0.4 at 1 mm) would make the V2's chain hold a 30 % heavier blimp with a 0.12 s motor lag in a
        # +-1 m limit cycle
        controllers = dict(node.deployment["controllers"])
        controllers["altitude_disturbance_scale"] = controllers["altitude_disturbance_scale"] or 1.0
        altitude_gains, planar_gains = gains_from_config(controllers, vehicle["model"], vehicle["sensing"], params.gains)
        self.runs = plan(cfg["kind"], cfg["values"] or None, params.altitude.u_max)
        self.home = tuple(cfg["home"])
        self.experiment = Experiment(self.runs, self.home, Volume.from_section(node.deployment["flight"]),
                                     params.altitude, params.planar, period, altitude_gains, planar_gains,
                                     cfg["settle"], heading=cfg["heading"])
        self.alt_out = node.publisher(topics.CMD_ALTITUDE)
        self.planar_out = node.publisher(topics.CMD_PLANAR)
        self.status = node.publisher(topics.MISSION_STATUS)
        self.rows: list[dict] = []
        self.index = -2  # the run whose rows were last flushed to the file
        self.done_at: float | None = None  # stamp of the first state after the last run
        self.record = self.writer = None
        if node.run_dir is not None:
            (node.run_dir / EXPERIMENT_PLAN).write_text(json.dumps(
                {"kind": cfg["kind"], "vehicle": node.vehicle, "model": vehicle["model"],
                 "u_max": params.altitude.u_max, "period": period, "runs": [r.__dict__ for r in self.runs]}, indent=1))
            self.record = open(node.run_dir / EXPERIMENT_ROWS, "w", newline="")
            self.writer = csv.DictWriter(self.record, fieldnames=COLUMNS)
            self.writer.writeheader()
            node.on_close(self.record.close)
        node.subscribe(topics.STATE, self.on_state, answered_by=(self.alt_out, self.planar_out),
                       seq_of=lambda state: state.pose_seq)  # a re-sent state: answered as before

    def on_state(self, state: State) -> None:
        """One command pair per state: the experiment's step (zero while stale; home held once done)."""
        experiment, node = self.experiment, self.node
        if state.stale or experiment.completed:
            u_z = u_left = u_right = 0
            mode = "off" if state.stale else "position"
            if experiment.completed:  # hold home, as a finished mission holds its last point
                step = experiment.step(state.stamp, state.x, state.y, state.z, state.psi, state.s, state.r)
                u_z, u_left, u_right, mode = step.u_z, step.u_left, step.u_right, step.mode
        else:
            step = experiment.step(state.stamp, state.x, state.y, state.z, state.psi, state.s, state.r)
            self.rows.append(step.row)
            if self.writer is not None:
                self.writer.writerow(step.row)
            u_z, u_left, u_right, mode = step.u_z, step.u_left, step.u_right, step.mode
        self.alt_out.put(AltitudeCommand(seq=self.alt_out.next_seq(), stamp=state.stamp, state_seq=state.pose_seq,
                                         u_z=float(u_z), z_hat=state.z, z_dot_hat=state.z_dot, d_z_hat=0.0,
                                         d_z_pred=0.0, sigma_hat=1, state_age=state.age))
        self.planar_out.put(PlanarCommand(seq=self.planar_out.next_seq(), stamp=state.stamp, state_seq=state.pose_seq,
                                          mode=mode, u=float(u_left + u_right), v_spin=float(u_left - u_right),
                                          d_s_hat=0.0, d_r_hat=0.0, d_psi_hat=0.0, state_age=state.age))
        if (experiment.index != self.index or experiment.completed) and self.record is not None:
            self.index = experiment.index
            self.record.flush()
        self.status.put(MissionStatus(seq=self.status.next_seq(), stamp=state.stamp,
                                      state=MissionState.DONE if experiment.completed else MissionState.GOTO,
                                      waypoint=max(experiment.index, 0), waypoints=len(self.runs), target=self.home,
                                      distance=0.0, completed=experiment.completed,
                                      message=f"experiment {experiment.progress}"[:256], flying="experiment",
                                      triggers=""))
        if experiment.completed and self.done_at is None:
            self.done_at = state.stamp
        elif experiment.completed and state.stamp - self.done_at > 1.0:
            node.finish(0)  # the deployment's main process: done (the simulator has seen the status by now)
        if node.recorder:
            node.recorder.scalars(state.stamp, **{"experiment/u_z": u_z, "experiment/u": u_left + u_right,
                                                  "experiment/v": u_left - u_right})


FOLLOWS_CLOCK = True  # its experiment's steps on the clock


def build(node: Node, cfg: dict) -> ExperimentNode:
    return ExperimentNode(node, cfg)


if __name__ == "__main__":
    app_main("experiment", build, follows_clock=FOLLOWS_CLOCK)
