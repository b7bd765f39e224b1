"""Altitude controller: state + setpoint (paired by the state's pose_seq) -> cmd/altitude, with the
chain of chapter 3 (V2: tau_nom = 0, Remark 3.1; the vehicle's model from [vehicle])."""

from __future__ import annotations

from blimp_core.bus import Node, app_main
from blimp_core.flight import AltitudeChannel, FreshChain, gains_from_config
from blimp_core.messages import AltitudeCommand, FailsafeStatus, Setpoint, State
from blimp_core.mission import Reference
from blimp_core.params import vehicle_params


def reference_of(sp: Setpoint) -> Reference:
    return Reference(sp.mode, sp.s, sp.r, sp.z, sp.s_dot, sp.r_dot, sp.z_dot, sp.s_ddot, sp.r_ddot, sp.z_ddot, sp.psi)


def follow_failsafe(node: Node, chain: FreshChain) -> None:
    """Suspend the chain while the radio bridge's failsafe has the motors at zero, and while no radio
    bridge is alive (the board's link timeout zeroes them then); resume at its "armed", or when a
    (restarted) bridge comes alive: it starts armed."""
    bridges = {name for name, p in node.deployment.processes.items()
               if p["app"] == "radio_bridge" and p["vehicle"] == node.vehicle}

    def on_alive(name: str, alive: bool) -> None:
        if name in bridges:
            chain.suspend(not alive)

    node.subscribe("failsafe", FailsafeStatus, lambda status: chain.follows(status.mode))
    node.watch_alive(node.key("alive/*"), on_alive)


def build(node: Node, cfg: dict) -> None:
    params = vehicle_params(node.deployment["vehicle"])
    period = 1.0 / node.deployment["controllers"]["rate"]
    altitude_gains, _ = gains_from_config(node.deployment["controllers"], node.deployment["vehicle"]["model"])
    chain = FreshChain(lambda: AltitudeChannel(params.altitude, period, altitude_gains),
                       node.deployment["failsafe"]["mocap_timeout"])
    out = node.publisher("cmd/altitude", AltitudeCommand)
    follow_failsafe(node, chain)

    def run(state: State, sp: Setpoint) -> None:
        channel = chain.get(state.age, state.stamp)
        if channel is None:  # a prediction too old to fly on: zero (the failsafe decides what goes out)
            out.put(AltitudeCommand(seq=out.next_seq(), stamp=state.stamp, state_seq=state.pose_seq, u_z=0.0,
                                    z_hat=0.0, z_dot_hat=0.0, d_z_hat=0.0, d_z_pred=0.0, sigma_hat=1,
                                    state_age=state.age))
            return
        u_z, est = channel.step(period, state.z, reference_of(sp))
        out.put(AltitudeCommand(seq=out.next_seq(), stamp=state.stamp, state_seq=state.pose_seq, u_z=float(u_z),
                                z_hat=est.z_hat, z_dot_hat=est.z_dot_hat, d_z_hat=est.d_z_hat, d_z_pred=est.d_z_pred,
                                sigma_hat=est.sigma_hat, state_age=state.age))
        if node.recorder:
            node.recorder.scalars(state.stamp, **{"altitude/d_z_hat": est.d_z_hat, "altitude/u_z": u_z})

    node.subscribe_pair("state", State, lambda s: s.pose_seq, "setpoint", Setpoint, lambda s: s.state_seq, run)


if __name__ == "__main__":
    app_main("altitude_controller", build)
