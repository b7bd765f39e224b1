"""Planar controller: state + setpoint (paired by pose_seq) -> cmd/planar. Q control of chapter 4, or
the yaw hold of 5.5 when the set point asks for "yaw"; the chain works in the world frame."""

from __future__ import annotations

from apps.altitude_controller import follow_failsafe, reference_of
from blimp_core.bus import Node, app_main
from blimp_core.flight import FreshChain, PlanarChannel, gains_from_config
from blimp_core.messages import PlanarCommand, Setpoint, State
from blimp_core.params import vehicle_params


def build(node: Node, cfg: dict) -> None:
    params = vehicle_params(node.deployment["vehicle"])
    period = 1.0 / node.deployment["controllers"]["rate"]
    _, planar_gains = gains_from_config(node.deployment["controllers"], node.deployment["vehicle"]["model"])
    chain = FreshChain(lambda: PlanarChannel(params.planar, planar_gains),
                       node.deployment["failsafe"]["mocap_timeout"])
    out = node.publisher("cmd/planar", PlanarCommand)
    follow_failsafe(node, chain)

    def run(state: State, sp: Setpoint) -> None:
        channel = chain.get(state.age, state.stamp)
        if channel is None:  # a prediction too old to fly on: disarmed
            out.put(PlanarCommand(seq=out.next_seq(), stamp=state.stamp, state_seq=state.pose_seq, mode="off", u=0.0,
                                  v_spin=0.0, d_s_hat=0.0, d_r_hat=0.0, d_psi_hat=0.0, state_age=state.age))
            return
        u_left, u_right, est = channel.step(period, state.x, state.y, state.psi, reference_of(sp))
        out.put(PlanarCommand(seq=out.next_seq(), stamp=state.stamp, state_seq=state.pose_seq, mode=sp.mode,
                              u=float(u_left + u_right), v_spin=float(u_left - u_right), d_s_hat=est.d_s_hat,
                              d_r_hat=est.d_r_hat, d_psi_hat=channel.yaw.d_hat, state_age=state.age))
        if node.recorder:
            node.recorder.scalars(state.stamp, **{"planar/d_s_hat": est.d_s_hat, "planar/d_r_hat": est.d_r_hat})

    node.subscribe_pair("state", State, lambda s: s.pose_seq, "setpoint", Setpoint, lambda s: s.state_seq, run)


if __name__ == "__main__":
    app_main("planar_controller", build)
