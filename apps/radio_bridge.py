"""Radio bridge: cmd/altitude + cmd/planar (paired by state_seq) -> mixing (M2 = M4 = u_z,
M3 = (u + v)/2, M1 = (u - v)/2), saturation, the XBee frame, sent; blimp/<v>/motors says what was
sent. Transport "sim": the frame bytes on blimp/<v>/radio/frame, for the simulator's firmware."""

from __future__ import annotations

from blimp_core.bus import Node, app_main
from blimp_core.flight import mix_motors
from blimp_core.messages import AltitudeCommand, Motors, PlanarCommand, RadioStatus
from blimp_core.params import vehicle_params
from blimp_core.radio import MotorPayload, motor_frame


def build(node: Node, cfg: dict) -> None:
    u_max = vehicle_params(node.deployment["vehicle"]).altitude.u_max
    dest64 = int(cfg["dest64"], 16)
    escaped = cfg["api_mode"] == 2
    frames = node.publisher("radio/frame", None)
    motors_out = node.publisher("motors", Motors)
    status = node.publisher("radio/status", RadioStatus, reliable=False)

    def clip(x: float) -> int:
        return int(max(-u_max, min(u_max, round(x))))

    def send(alt: AltitudeCommand, planar: PlanarCommand) -> None:
        u_left = clip((planar.u + planar.v_spin) / 2)
        u_right = clip((planar.u - planar.v_spin) / 2)
        motors = mix_motors(clip(alt.u_z), u_left, u_right)
        armed = planar.mode != "off"
        frames.put(motor_frame(MotorPayload(alt.state_seq, armed, False, motors), dest64, 0, escaped))
        motors_out.put(Motors(seq=motors_out.next_seq(), stamp=alt.stamp, state_seq=alt.state_seq, commands=motors,
                              armed=armed, failsafe=""))
        if node.recorder:
            node.recorder.scalars(alt.stamp, **{f"motors/M{i + 1}": m for i, m in enumerate(motors)})

    def publish_status() -> None:
        status.put(RadioStatus(seq=status.next_seq(), stamp=max(0.0, node.clock.now()), link_up=True,
                               sent=frames.sent, acked=0, failed=0, rejected=sum(node.rejected.values())))

    node.subscribe_pair("cmd/altitude", AltitudeCommand, lambda c: c.state_seq, "cmd/planar", PlanarCommand,
                        lambda c: c.state_seq, send)
    node.every(1.0, publish_status, wall=True)


if __name__ == "__main__":
    app_main("radio_bridge", build)
