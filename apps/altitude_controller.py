"""Altitude controller: state + setpoint (paired by the state's pose_seq) -> cmd/altitude, with the
chain of chapter 3 (V2: tau_nom = 0, Remark 3.1; the vehicle's model from [vehicle])."""

from __future__ import annotations

from blimp_core.bus import Node, app_main
from blimp_core.flight import AltitudeChannel, FreshChain, gains_from_config
from blimp_core.messages import AltitudeCommand, Setpoint, State
from blimp_core.mission import Reference
from blimp_core.params import vehicle_params


def reference_of(sp: Setpoint) -> Reference:
    return Reference(sp.mode, sp.s, sp.r, sp.z, sp.s_dot, sp.r_dot, sp.z_dot, sp.s_ddot, sp.r_ddot, sp.z_ddot, sp.psi)


def build(node: Node, cfg: dict) -> None:
    params = vehicle_params(node.deployment["vehicle"])
    period = 1.0 / node.deployment["controllers"]["rate"]
    altitude_gains, _ = gains_from_config(node.deployment["controllers"], node.deployment["vehicle"]["model"])
    chain = FreshChain(lambda: AltitudeChannel(params.altitude, period, altitude_gains),
                       node.deployment["controllers"]["max_state_age"])
    out = node.publisher("cmd/altitude", AltitudeCommand)

    def run(state: State, sp: Setpoint) -> None:
        channel = chain.get(state.age)
        if channel is None:  # a prediction too old to fly on: zero
            out.put(AltitudeCommand(seq=out.next_seq(), stamp=state.stamp, state_seq=state.pose_seq, u_z=0.0,
                                    z_hat=0.0, z_dot_hat=0.0, d_z_hat=0.0, d_z_pred=0.0, sigma_hat=1))
            return
        u_z, est = channel.step(period, state.z, reference_of(sp))
        out.put(AltitudeCommand(seq=out.next_seq(), stamp=state.stamp, state_seq=state.pose_seq, u_z=float(u_z),
                                z_hat=est.z_hat, z_dot_hat=est.z_dot_hat, d_z_hat=est.d_z_hat, d_z_pred=est.d_z_pred,
                                sigma_hat=est.sigma_hat))
        if node.recorder:
            node.recorder.scalars(state.stamp, **{"altitude/d_z_hat": est.d_z_hat, "altitude/u_z": u_z})

    node.subscribe_pair("state", State, lambda s: s.pose_seq, "setpoint", Setpoint, lambda s: s.state_seq, run)


if __name__ == "__main__":
    app_main("altitude_controller", build)
