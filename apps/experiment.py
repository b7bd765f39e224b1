"""Experiment: state -> cmd/altitude + cmd/planar, in place of the sequencer and the controllers, for
the identification tests of thesis 2.6 (blimp_core/experiments.py; `blimp experiment KIND`).

Every state is answered by one command pair (so the radio bridge's failsafe and a lockstep
simulation work as in flight); a stale state by zero commands, disarmed. Each step is a row of
<run>/experiment.csv (what `blimp identify` fits); mission/status says how far it is (the
simulator ends the run when it says completed).
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

from blimp_core import topics
from blimp_core.bus import Node, app_main
from blimp_core.experiments import COLUMNS, Experiment, plan
from blimp_core.flight import gains_from_config
from blimp_core.messages import AltitudeCommand, MissionStatus, PlanarCommand, State
from blimp_core.mission import Volume
from blimp_core.params import vehicle_params
from blimp_core.recording import ENV_RUN_DIR


def build(node: Node, cfg: dict) -> None:
    params = vehicle_params(node.deployment["vehicle"])
    period = 1.0 / node.deployment["controllers"]["rate"]
    vehicle = node.deployment["vehicle"]
    # The d_z differentiator at full speed unless the deployment sets its scale: an experiment flies a blimp
    # its models may be far from (that is why it runs), and the noise-aware slowing of the flights (issue 18,
    # 0.4 at 1 mm) made the V2's chain hold a 30 % heavier blimp with a 0.12 s motor lag in a +-1 m limit cycle
    controllers = dict(node.deployment["controllers"])
    controllers["altitude_disturbance_scale"] = controllers["altitude_disturbance_scale"] or 1.0
    altitude_gains, planar_gains = gains_from_config(controllers, vehicle["model"], vehicle["sensing"], params.gains)
    runs = plan(cfg["kind"], cfg["values"] or None, params.altitude.u_max)
    experiment = Experiment(runs, tuple(cfg["home"]), Volume.from_section(node.deployment["flight"]),
                            params.altitude, params.planar, period, altitude_gains, planar_gains, cfg["settle"],
                            heading=cfg["heading"])
    alt_out = node.publisher(topics.CMD_ALTITUDE)
    planar_out = node.publisher(topics.CMD_PLANAR)
    status = node.publisher(topics.MISSION_STATUS)
    run_dir = Path(os.environ.get(ENV_RUN_DIR, "."))
    (run_dir / "experiment.json").write_text(json.dumps(
        {"kind": cfg["kind"], "vehicle": node.vehicle, "model": node.deployment["vehicle"]["model"],
         "u_max": params.altitude.u_max, "period": period, "runs": [r.__dict__ for r in runs]}, indent=1))
    record = open(run_dir / "experiment.csv", "w", newline="")
    writer = csv.DictWriter(record, fieldnames=COLUMNS)
    writer.writeheader()
    node.on_close(record.close)
    last = {"index": -2, "done_at": None}

    def on_state(state: State) -> None:
        if state.stale or experiment.completed:
            u_z = u_left = u_right = 0
            mode = "off" if state.stale else "position"
            if experiment.completed:  # hold home, as a finished mission holds its last point
                step = experiment.step(state.stamp, state.x, state.y, state.z, state.psi, state.s, state.r)
                u_z, u_left, u_right, mode = step.u_z, step.u_left, step.u_right, step.mode
        else:
            step = experiment.step(state.stamp, state.x, state.y, state.z, state.psi, state.s, state.r)
            writer.writerow(step.row)
            u_z, u_left, u_right, mode = step.u_z, step.u_left, step.u_right, step.mode
        alt_out.put(AltitudeCommand(seq=alt_out.next_seq(), stamp=state.stamp, state_seq=state.pose_seq,
                                    u_z=float(u_z), z_hat=state.z, z_dot_hat=state.z_dot, d_z_hat=0.0, d_z_pred=0.0,
                                    sigma_hat=1, state_age=state.age))
        planar_out.put(PlanarCommand(seq=planar_out.next_seq(), stamp=state.stamp, state_seq=state.pose_seq,
                                     mode=mode, u=float(u_left + u_right), v_spin=float(u_left - u_right),
                                     d_s_hat=0.0, d_r_hat=0.0, d_psi_hat=0.0, state_age=state.age))
        if experiment.index != last["index"] or experiment.completed:
            last["index"] = experiment.index
            record.flush()
        status.put(MissionStatus(seq=status.next_seq(), stamp=state.stamp,
                                 state="done" if experiment.completed else "goto",
                                 waypoint=max(experiment.index, 0), waypoints=len(runs), target=tuple(cfg["home"]),
                                 distance=0.0, completed=experiment.completed,
                                 message=f"experiment {experiment.progress}"[:256]))
        if experiment.completed and last["done_at"] is None:
            last["done_at"] = state.stamp
        elif experiment.completed and state.stamp - last["done_at"] > 1.0:
            node.finish(0)  # the deployment's main process: done (the simulator has seen the status by now)
        if node.recorder:
            node.recorder.scalars(state.stamp, **{"experiment/u_z": u_z, "experiment/u": u_left + u_right,
                                                  "experiment/v": u_left - u_right})

    node.subscribe(topics.STATE, on_state, answered_by=(alt_out, planar_out),  # a re-sent state: answered as before
                   seq_of=lambda state: state.pose_seq)


if __name__ == "__main__":
    app_main("experiment", build)
