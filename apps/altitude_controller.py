"""Altitude controller: state + setpoint (paired by the state's pose_seq) -> cmd/altitude, with the
chain of chapter 3 (blimp_core/chain.py AltitudeStage; V2: tau_nom = 0, Remark 3.1; the vehicle's
model from [vehicle])."""

from __future__ import annotations

from blimp_core import topics
from blimp_core.bus import Node, app_main
from blimp_core.chain import altitude_stage
from blimp_core.flight import FreshChain
from blimp_core.messages import Setpoint, State


def follow_failsafe(node: Node, chain: FreshChain) -> None:
    """Suspend the chain while the radio bridge's failsafe has the motors at zero, and while no radio
    bridge is alive (the board's link timeout zeroes them then); resume at its "armed", or when a
    (restarted) bridge comes alive: it starts armed."""
    bridges = {name for name, p in node.deployment.processes.items()
               if p["app"] == "radio_bridge" and p["vehicle"] == node.vehicle}

    def on_alive(name: str, alive: bool) -> None:
        if name in bridges:
            chain.suspend(not alive)

    node.subscribe(topics.FAILSAFE, lambda status: chain.follows(status.mode))
    node.watch_alive(node.key(topics.ALIVE, "*"), on_alive)


FOLLOWS_CLOCK = False  # driven by its inputs: no clock sample per step (issue 21)


def build(node: Node, cfg: dict) -> None:
    stage = altitude_stage(node.deployment)
    out = node.publisher(topics.CMD_ALTITUDE)
    follow_failsafe(node, stage.chain)

    def run(state: State, sp: Setpoint) -> None:  # once per pose: a re-sent one gets the same command
        command, channel = stage.on(state, sp)
        out.put(command)
        if node.recorder and channel is not None:
            node.recorder.scalars(state.stamp, **{"altitude/d_z_hat": command.d_z_hat, "altitude/u_z": command.u_z})

    node.subscribe_pair(topics.STATE, lambda s: s.pose_seq, topics.SETPOINT, lambda s: s.state_seq, run,
                        answered_by=(out,))


if __name__ == "__main__":
    app_main("altitude_controller", build, follows_clock=FOLLOWS_CLOCK)
