"""`blimp replay RUN_DIR [--config F] [--set ...]`: a run's recorded pose stream through the estimator,
the sequencer and the controllers again (their nodes, as the processes run them, in this process on the
in-process bus: blimp_core/bus/harness.py; open loop, on the poses' stamps), and how the commands differ
from the recorded ones. Unchanged code and config give no difference; a
changed gain (--set controllers.planar_Kp=0.2) or changed code shows where and how much.

It needs the sample logs the run wrote ([recording] samples: pose, cmd/altitude, cmd/planar,
failsafe; state and setpoint where recorded). The failsafe's recorded modes are applied to the
controllers as they came; each stage starts at the first sample its process answered (a process
whose subscription was routed after the first sample went out began one later); a run in which a
process restarted is replayed as if it had not (the restarted process began afresh)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Callable

from apps.cli.common import CliError
from apps import altitude_controller, estimator, planar_controller, sequencer
from blimp_core.bus import rundir
from blimp_core.base import config as configmod
from blimp_core.base import topics
from blimp_core.gnc.chain import Starts, difference
from blimp_core.bus.harness import LocalGraph, Member
from blimp_core.base.messages import AltitudeCommand, PlanarCommand, Range
from blimp_core.bus.rundir import SampleLogError, read_topic, sample_log_path


def load(run_dir: Path, vehicle: str, rel: str, required: bool = True) -> list:
    path = sample_log_path(run_dir, vehicle, rel)
    if not path.exists():
        if not required:
            return []
        raise FileNotFoundError(f"{path}: no sample log of {rel} (the run needs [recording] samples with "
                                f"\"{rel}\"; runs before this feature have none)")
    try:
        return read_topic(run_dir, vehicle, rel)
    except SampleLogError as err:
        raise FileNotFoundError(str(err)) from None


def replay(deployment: configmod.Deployment, poses: list, statuses: list, starts: Starts = Starts()
           ) -> dict[int, tuple[AltitudeCommand, PlanarCommand | None]]:
    """The chain's nodes over a recorded pose stream (open loop, on its stamps), the failsafe's recorded
    modes published to them as they came (before the first pose stamped after them), each node taking
    its inputs from its start on: the commands they compute, by pose seq (where both controllers
    answered). Altitude only (the prototype): `poses` are its Range readings, no planar controller."""
    altitude_only = deployment["vehicle"]["sensing"] == "ultrasonic"

    def from_pose(start: int) -> Callable[[str, bytes], bool]:
        """Admit the samples of pose `start` on (the failsafe's always)."""
        def admit(key: str, payload: bytes) -> bool:
            topic = key.split("/", 2)[2]
            if topic == topics.FAILSAFE:
                return True
            sample = topics.schema(topic).decode(payload)
            seq = getattr(sample, "board_seq", None) if topic == topics.RANGE else \
                getattr(sample, "pose_seq", getattr(sample, "state_seq", sample.seq))
            return seq >= start
        return admit

    stages = [("estimator", estimator, starts.estimator), ("sequencer", sequencer, starts.sequencer),
              ("altitude", altitude_controller, starts.altitude)]
    if not altitude_only:
        stages.append(("planar", planar_controller, starts.planar))
    members = [Member(name, module.build, module.FOLLOWS_CLOCK, from_pose(start)) for name, module, start in stages]
    graph = LocalGraph(deployment, members)
    statuses = sorted(statuses, key=lambda s: s.stamp)
    i = 0
    for pose in poses:
        while i < len(statuses) and statuses[i].stamp < pose.stamp:
            graph.put(topics.FAILSAFE, statuses[i])
            i += 1
        graph.tick(pose.stamp)  # for nodes that follow blimp/clock ([time] data_driven = false)
        graph.put(topics.RANGE if isinstance(pose, Range) else topics.POSE, pose)
    altitude = {c.state_seq: c for c in graph.outputs(topics.CMD_ALTITUDE)}
    planar = {c.state_seq: c for c in graph.outputs(topics.CMD_PLANAR)}
    graph.close()
    return {k: (a, planar.get(k)) for k, a in altitude.items() if altitude_only or k in planar}


def first_answered(outputs: list, field: str) -> int:
    """The pose seq of a stage's first recorded output (0 where the run did not log that stage)."""
    return getattr(outputs[0], field) if outputs else 0


def run_replay(run_dir: str, config: str | None, sets: list[str], as_json: str | None) -> int:
    run = Path(run_dir)
    launch_path = run / rundir.LAUNCH
    if not launch_path.exists():
        print(f"error: {run}: no launch.json: not a run directory of blimp sim or blimp launch", file=sys.stderr)
        return 2
    launch = json.loads(launch_path.read_text())
    deployment = configmod.load(config or launch["config"], list(launch["overrides"]) + list(sets))
    vehicle = deployment.vehicles[0]
    altitude_only = deployment["vehicle"]["sensing"] == "ultrasonic"  # the prototype: range readings, no planar
    try:
        poses = load(run, vehicle, topics.RANGE) if altitude_only else load(run, vehicle, topics.POSE)
        recorded_alt = load(run, vehicle, topics.CMD_ALTITUDE)
        recorded_planar = None if altitude_only else load(run, vehicle, topics.CMD_PLANAR)
        statuses = load(run, vehicle, topics.FAILSAFE, required=False)
        states = load(run, vehicle, topics.STATE, required=False)
        setpoints = load(run, vehicle, topics.SETPOINT, required=False)
    except FileNotFoundError as err:
        raise CliError(str(err), 1) from None
    starts = Starts(first_answered(states, "pose_seq"), first_answered(setpoints, "state_seq"),
                    first_answered(recorded_alt, "state_seq"), first_answered(recorded_planar or [], "state_seq"))
    recomputed = replay(deployment, poses, statuses, starts)
    diff = difference(recorded_alt, recorded_planar, recomputed)
    changed = f" with {' '.join(sets)}" if sets else ""
    what = "range readings" if altitude_only else "poses"
    print(f"replay of {run} ({len(poses)} {what} of {vehicle}){changed}: {diff.compared} commands compared, "
          f"{diff.differing} differ, {diff.missing} answered only once")
    if diff.differing:
        print(f"  largest differences: u_z {diff.max_u_z:.3f}, u {diff.max_u:.3f}, v {diff.max_v:.3f} (command units); "
              f"first at pose {diff.first_differing}")
    else:
        print("  identical: the commands recomputed are the ones that flew")
    if as_json:
        Path(as_json).write_text(json.dumps(diff.__dict__, indent=1))
    return 0
