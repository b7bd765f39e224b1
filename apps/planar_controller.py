"""Planar controller: state + setpoint (paired by pose_seq) -> cmd/planar. Q control of chapter 4, or
the yaw hold of 5.5 when the set point asks for "yaw", the turn at a point for "turn", the return to a
point after a push for "return" (blimp_core/gnc/flight.py PlanarChannel); the chain works in the world frame."""

from __future__ import annotations

from blimp_core.base import topics
from blimp_core.bus.node import Node
from blimp_core.bus.process import app_main
from blimp_core.gnc.chain import follow_failsafe, planar_stage
from blimp_core.base.messages import Setpoint, State


FOLLOWS_CLOCK = False  # driven by its inputs: no clock sample per step


def build(node: Node, cfg: dict) -> None:
    stage = planar_stage(node.deployment)
    out = node.publisher(topics.CMD_PLANAR)
    follow_failsafe(node, stage.chain)

    def run(state: State, sp: Setpoint) -> None:
        if sp.mode == "manual":  # the gamepad's commands fly (apps/teleop.py); the chain rests, afresh after
            return
        command, channel = stage.on(state, sp)
        out.put(command)
        if node.recorder and channel is not None:
            node.recorder.scalars(state.stamp, **{"planar/d_s_hat": command.d_s_hat, "planar/d_r_hat": command.d_r_hat,
                                                  "planar/u": command.u, "planar/v_spin": command.v_spin})

    node.subscribe_pair(topics.STATE, lambda s: s.pose_seq, topics.SETPOINT, lambda s: s.state_seq, run,
                        answered_by=(out,))  # once per pose: a re-sent one gets the same command


if __name__ == "__main__":
    app_main("planar_controller", build, follows_clock=FOLLOWS_CLOCK)
