"""Altitude controller: state + setpoint (paired by the state's pose_seq) -> cmd/altitude, with the
chain of chapter 3 (blimp_core/gnc/chain.py AltitudeStage; V2: tau_nom = 0, Remark 3.1; the vehicle's
model from [vehicle])."""

from __future__ import annotations

from blimp_core.base import topics
from blimp_core.bus.node import Node
from blimp_core.bus.process import app_main
from blimp_core.gnc.chain import altitude_stage, follow_failsafe
from blimp_core.base.messages import Setpoint, State


FOLLOWS_CLOCK = False  # driven by its inputs: no clock sample per step


def build(node: Node, cfg: dict) -> None:
    stage = altitude_stage(node.deployment)
    out = node.publisher(topics.CMD_ALTITUDE)
    follow_failsafe(node, stage.chain)

    def run(state: State, sp: Setpoint) -> None:  # once per pose: a re-sent one gets the same command
        if sp.mode == "manual":  # the gamepad's commands fly (apps/teleop.py); the chain rests, afresh after
            return
        command, channel = stage.on(state, sp)
        out.put(command)
        if node.recorder and channel is not None:
            node.recorder.scalars(state.stamp, **{"altitude/d_z_hat": command.d_z_hat, "altitude/u_z": command.u_z})

    node.subscribe_pair(topics.STATE, lambda s: s.pose_seq, topics.SETPOINT, lambda s: s.state_seq, run,
                        answered_by=(out,))


if __name__ == "__main__":
    app_main("altitude_controller", build, follows_clock=FOLLOWS_CLOCK)
