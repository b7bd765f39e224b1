"""Mission sequencer: state -> setpoint (paired with the state by its pose_seq) and mission/status.
Operator commands are requests on mission/command (queries, each answered with what the sequencer
will do or why not): start, hold, goto, land, abort, estop, load (arm is the radio bridge's failsafe).
Arrivals are written to <run>/mission-<vehicle>.json as they happen; a sequencer
restarted by the launcher reads them back and carries the mission on (Sequencer.resume)."""

from __future__ import annotations

import json
import math
from pathlib import Path


from blimp_core.base.keys import ConfigError
from blimp_core.base import topics
from blimp_core.base.config import parse_toml
from blimp_core.bus.node import Node
from blimp_core.bus.ports import Refused
from blimp_core.bus.process import app_main
from blimp_core.gnc.chain import sequencer_stage
from blimp_core.gnc.mission import MissionError, Volume, parse_mission
from blimp_core.gnc.sequencer import Arrival, Sequencer
from blimp_core.base.messages import MissionCommand, MissionStatus, State, Teleop
from blimp_core.bus.rundir import progress_path, restarts


FOLLOWS_CLOCK = False  # driven by its inputs: no clock sample per step
FAILSAFES_KEPT = 100  # the guard's last acts kept in the progress file


class SequencerNode:
    """The sequencer's glue: its stage on the state input, the set point (one per pose) and the status
    out, the operator's requests answered, the progress file kept (state in an object)."""

    def __init__(self, node: Node, cfg: dict):
        self.node = node
        self.volume = Volume.from_section(node.deployment["flight"])  # for operator targets and loaded missions
        self.setpoints = node.publisher(topics.SETPOINT)
        self.status = node.publisher(topics.MISSION_STATUS, served=True)  # blimp status asks who flies
        self.progress_file = progress_path(node.run_dir, node.vehicle) if node.run_dir else None
        try:
            self.stage = sequencer_stage(node.deployment, vehicle=node.vehicle)
        except MissionError as err:  # a mission file given to this process only (blimp sim checks its own)
            raise ConfigError(str(err)) from None
        self.sequencer = self.stage.sequencer
        if restarts() > 0:
            self.stage.resume = earlier_progress(self.progress_file, self.sequencer)
        self.written = None  # progress last written: the file exists from the first state on
        self.failsafes: list[tuple[float, str]] = []  # what the guard did, for the progress file (blimp report)
        self.mode = None  # (mission state, set point mode, who flies) last recorded
        if self.stage.guard.teleop is not None:  # a gamepad node answers each state: the two paired by its seq
            node.subscribe_pair(topics.STATE, lambda s: s.pose_seq, topics.TELEOP, lambda g: g.state_seq,
                                self.on_state, answered_by=(self.setpoints,))
        else:
            node.subscribe(topics.STATE, self.on_state, answered_by=(self.setpoints,),  # re-sent: the same set point
                           seq_of=lambda state: state.pose_seq)
        node.answer(topics.MISSION_COMMAND, self.on_command)
        node.subscribe(topics.BATTERY, lambda b: self.stage.guard.on_battery(b.stamp, b.level))

    def write_arrivals(self) -> None:
        if self.progress_file:
            sequencer = self.sequencer
            rows = [a.__dict__ for a in sequencer.arrivals]
            waypoints = [{"name": w.name, "position": w.position, "threshold": w.threshold}
                         for w in sequencer.mission.waypoints]  # for blimp report's path figure
            self.progress_file.write_text(json.dumps(
                {"mission": sequencer.mission.name, "state": sequencer.state, "completed": sequencer.completed,
                 "arrivals": rows,
                 "waypoints": waypoints, "message": sequencer.message, "flying": self.stage.guard.flown_last,
                 "failsafes": self.failsafes[-FAILSAFES_KEPT:]}, indent=1))

    def on_state(self, state: State, gamepad: Teleop | None = None) -> None:
        node, stage, sequencer = self.node, self.stage, self.sequencer
        sp = stage.on_state(state, gamepad)
        self.setpoints.put(sp)
        if state.stale:
            return
        for t, what in stage.guard.events:  # what the set-point failsafes did: the log, the recording, the report
            node.log.warning("%s", what)
            self.failsafes.append((t, what))
            self.written = None  # written with this step's progress
            del self.failsafes[:-FAILSAFES_KEPT]
            if node.recorder:
                node.recorder.text(t, "mission/failsafe", what, level="WARN")
        stage.guard.events.clear()
        if stage.resumed:
            node.log.warning("restarted: carrying the mission on after %d waypoint(s)", len(sequencer.arrivals))
        if stage.started and node.recorder:
            waypoints = sequencer.mission.waypoints
            node.recorder.points(state.stamp, "mission/waypoints", [w.position for w in waypoints],
                                 labels=[w.name for w in waypoints], radii=[w.threshold for w in waypoints])
            if stage.guard.fence is not None:  # the walls the hull must stay within, drawn in the live view
                node.recorder.lines(state.stamp, "mission/fence",
                                    fence_outline(stage.guard.fence, node.deployment["flight"]["volume_min"][2]))
        # the index: a waypoint left is written
        progress = (len(sequencer.arrivals), sequencer.index, sequencer.completed)
        if progress != self.written:
            self.written = progress
            self.write_arrivals()
        self.publish_status(state.stamp, (state.s, state.r, state.z))
        if node.recorder:
            node.recorder.scalars(state.stamp, **{"altitude/z_ref": sp.z, "planar/s_ref": sp.s, "planar/r_ref": sp.r})
            flying = stage.guard.flying
            # the near-point logic's mode and who flies, as they change
            if (sequencer.state, sp.mode, flying) != self.mode:
                self.mode = (sequencer.state, sp.mode, flying)
                node.recorder.text(state.stamp, "mode", f"mission {sequencer.state}, set point {sp.mode}, flown by "
                                   f"{flying}{f' ({sequencer.message})' if sequencer.message else ''}")

    def publish_status(self, stamp: float, q) -> None:
        sequencer, status = self.sequencer, self.status
        wp = sequencer.waypoint
        target = sequencer.target or (0.0, 0.0, 0.0)
        distance = sum((a - b) ** 2 for a, b in zip(q, target)) ** 0.5 if sequencer.target else 0.0
        guard = self.stage.guard
        status.put(MissionStatus(seq=status.next_seq(), stamp=stamp, state=sequencer.state,
                                 waypoint=sequencer.index if wp else -1, waypoints=len(sequencer.mission.waypoints),
                                 target=tuple(target), distance=min(distance, 1e4), completed=sequencer.completed,
                                 message=(wp.name if wp else sequencer.message)[:256], flying=guard.flying,
                                 triggers=",".join(guard.active)[:128]))

    def on_command(self, cmd: MissionCommand) -> str | None:
        """The operator's request: carried out and said what it does, or refused (Refused) saying why."""
        sequencer, state = self.sequencer, self.stage.latest
        t = state.stamp if state else 0.0
        q = (state.s, state.r, state.z) if state else (0.0, 0.0, 0.0)
        guard = self.stage.guard
        if cmd.command == "arm":  # the radio bridge's failsafe re-arms the motors; here the guard's latch
            latched = guard.latched
            refused = guard.arm(t, q, state.psi if state else 0.0)
            if refused:
                raise Refused(refused)
            return f"{latched.replace('_', ' ')} latch cleared" if latched else "no set-point failsafe latched"
        refused = guard.operator(cmd.command)
        if refused:
            raise Refused(refused)
        try:
            if cmd.command == "start":  # after the operator's hold or goto: on with the mission
                sequencer.carry_on(t, q)
            elif cmd.command == "hold":
                sequencer.hold_here(t, q)
            elif cmd.command == "goto":
                sequencer.goto(t, q, cmd.target)
            elif cmd.command == "land":
                sequencer.land(t, q)
            elif cmd.command in ("abort", "estop"):
                sequencer.abort()
            elif cmd.command == "load":
                new = parse_mission(parse_toml(cmd.mission, MissionError, "loaded mission", "mission"), self.volume,
                                    "loaded mission")
                sequencer.load(new)
                sequencer.start(t, q)
        except MissionError as err:
            raise Refused(str(err)) from None
        self.node.log.info("operator: %s", cmd.command)
        answer = what_it_does(sequencer, q)
        self.publish_status(t, q)  # the progress line shows it at once
        return answer


def build(node: Node, cfg: dict) -> SequencerNode:
    return SequencerNode(node, cfg)


def what_it_does(sequencer: Sequencer, q) -> str:
    """What the sequencer does now, in the operator's words (the answer to a mission command)."""
    wp = sequencer.waypoint
    if sequencer.state == "abort":
        return "mission aborted: motors off (blimp mission start to fly it again)"
    where = ""
    if sequencer.target is not None:
        where = " to ({:.2f}, {:.2f}, {:.2f}), {:.2f} m from Q".format(*sequencer.target,
                                                                       math.dist(q, sequencer.target))
    if wp is not None:
        of = f"{sequencer.index + 1}/{len(sequencer.mission.waypoints)}"
        return f"mission {sequencer.mission.name!r}: {sequencer.state} {wp.name} ({of}){where}"
    if sequencer.state == "takeoff":
        return f"mission {sequencer.mission.name!r}: takeoff{where}"
    if sequencer.state in ("goto", "land"):
        return f"{'landing' if sequencer.state == 'land' else 'goto (operator)'}{where}"
    return sequencer.message  # the operator's hold: "holding (operator) at (s, r, z)"


def fence_outline(fence, floor: float) -> list[list[tuple[float, float, float]]]:
    """The fence's walls as line strips: the polygon at the floor and at the ceiling, and its corners' edges."""
    corners = fence.corners()
    ceiling = fence.ceiling
    low = [(x, y, floor) for x, y in corners]
    high = [(x, y, ceiling) for x, y in corners]
    return [low + low[:1], high + high[:1], *[[a, b] for a, b in zip(low, high)]]


def earlier_progress(path: Path | None, sequencer: Sequencer) -> tuple[list[Arrival], bool] | None:
    """What a sequencer of this run wrote before it died (arrivals, completed), if it flew this mission."""
    if path is None or not path.exists():
        return None
    try:
        saved = json.loads(path.read_text())
        if saved["mission"] != sequencer.mission.name or saved["state"] == "idle":  # idle: nothing to carry on
            return None
        arrivals = [Arrival(**{**a, "target": tuple(a["target"]) if a.get("target") else None})
                    for a in saved["arrivals"]]
        return arrivals, bool(saved["completed"])
    except (ValueError, KeyError, TypeError) as err:
        raise SystemExit(f"error: {path}: not a progress file of this sequencer ({err}); remove it to start afresh")


if __name__ == "__main__":
    app_main("sequencer", build, follows_clock=FOLLOWS_CLOCK)
