"""Radio bridge: cmd/altitude + cmd/planar (paired by state_seq) -> mixing (M2 = M4 = u_z,
M3 = (u + v)/2, M1 = (u - v)/2), saturation, the XBee frame, sent; blimp/<v>/motors says what was
sent, blimp/<v>/radio/status how the link is.

Transports: "sim" puts the frame bytes on blimp/<v>/radio/frame for the simulator's firmware;
"serial" writes them to the host's XBee (apps/serial_link.py; API 1 or 2, to dest64), with a frame
id per frame so every transmit status (0x8B) is counted as acked or failed; the port is reopened when
it comes back after a loss, and each loss is logged, counted (events.radio_link_losses) and published.

Failsafe: when the link comes back up, the first frame is a disarm. When no command pair has come for command_timeout s, disarmed frames (motors zero) go out
every failsafe_period s until commands return: the board zeroes its motors at once instead of after
its own link timeout. A disarmed frame is accepted by the firmware even when its seq is not newer.
"""

from __future__ import annotations

from pathlib import Path

from blimp_core.bus import Node, app_main
from blimp_core.flight import mix_motors
from blimp_core.messages import AltitudeCommand, Motors, PlanarCommand, RadioStatus
from blimp_core.params import vehicle_params
from blimp_core.radio import RECEIVE_PACKET, TRANSMIT_STATUS, FrameError, MotorPayload, motor_frame, \
    parse_transmit_status
from blimp_core.recording import ENV_RUN_DIR
from blimp_core.timing import elapsed

STATUS_TIMEOUT = 0.5  # wall s: a frame without its transmit status by then counts as failed


def serial_port_path(node: Node, cfg: dict) -> str:
    """[radio_bridge] serial_port; a relative path is taken in the run directory (where the
    simulator's emulated board links its pseudo-terminal)."""
    import os

    port = Path(cfg["serial_port"])
    if port.is_absolute() or not os.environ.get(ENV_RUN_DIR):
        return str(port)
    return str(Path(os.environ[ENV_RUN_DIR]) / port)


def build(node: Node, cfg: dict) -> None:
    u_max = vehicle_params(node.deployment["vehicle"]).altitude.u_max
    dest64 = int(cfg["dest64"], 16)
    escaped = cfg["api_mode"] == 2
    motors_out = node.publisher("motors", Motors)
    status = node.publisher("radio/status", RadioStatus, reliable=False)
    counts = {"sent": 0, "acked": 0, "failed": 0}
    outstanding: dict[int, float] = {}  # frame id -> wall time sent
    last = {"seq": 0, "command_at": None, "failsafe": False, "frame_id": 0}

    if cfg["transport"] == "sim":
        frames = node.publisher("radio/frame", None)

        def transmit(raw: bytes) -> bool:
            frames.put(raw)
            return True

        def link_up() -> bool:
            return True
    else:
        from apps.serial_link import SerialLink

        def on_frame(data: bytes) -> None:  # node loop
            if data[0] == TRANSMIT_STATUS:
                try:
                    frame_id, delivery = parse_transmit_status(data)
                except FrameError as err:
                    node.reject("radio/serial", str(err))
                    return
                if outstanding.pop(frame_id, None) is not None:
                    counts["acked" if delivery == 0 else "failed"] += 1
            elif data[0] == RECEIVE_PACKET:
                node.events["telemetry"] += 1

        def on_state(up: bool, why: str) -> None:  # node loop
            if up:
                node.log.info("radio link up: %s", why)
                if last["command_at"] is not None:  # back after a loss: whatever the board last got is old
                    send_frame(MotorPayload(last["seq"], False, False, (0, 0, 0, 0)))
            else:
                node.events["radio_link_losses"] += 1
                node.log.warning("radio link LOST: %s (reopening every %.1f s)", why, link.retry_period)
            publish_status()

        link = SerialLink(serial_port_path(node, cfg), cfg["baud"], escaped,
                          on_frame=lambda d: node.inject(on_frame, d),
                          on_state=lambda up, why: node.inject(lambda a: on_state(*a), (up, why)))
        link.start()
        node.on_close(link.stop)

        def transmit(raw: bytes) -> bool:
            return link.send(raw)

        def link_up() -> bool:
            return link.up

    def next_frame_id() -> int:
        if cfg["transport"] == "sim":
            return 0  # the simulator's firmware sends no status
        last["frame_id"] = last["frame_id"] % 255 + 1
        return last["frame_id"]

    def send_frame(payload: MotorPayload) -> None:
        frame_id = next_frame_id()
        if transmit(motor_frame(payload, dest64, frame_id, escaped)):
            counts["sent"] += 1
            if frame_id:
                outstanding[frame_id] = elapsed()

    def clip(x: float) -> int:
        return int(max(-u_max, min(u_max, round(x))))

    def send(alt: AltitudeCommand, planar: PlanarCommand) -> None:
        u_left = clip((planar.u + planar.v_spin) / 2)
        u_right = clip((planar.u - planar.v_spin) / 2)
        motors = mix_motors(clip(alt.u_z), u_left, u_right)
        armed = planar.mode != "off"
        last["seq"], last["command_at"] = alt.state_seq, node.clock.now()
        if last["failsafe"]:
            last["failsafe"] = False
            node.log.info("commands back: failsafe ended")
        send_frame(MotorPayload(alt.state_seq, armed, False, motors))
        node.trace("handoff", alt.state_seq)  # the frame answering pose state_seq is with the transport
        motors_out.put(Motors(seq=motors_out.next_seq(), stamp=alt.stamp, state_seq=alt.state_seq, commands=motors,
                              armed=armed, failsafe=""))
        if node.recorder:
            node.recorder.scalars(alt.stamp, **{f"motors/M{i + 1}": m for i, m in enumerate(motors)})

    def check_commands() -> None:
        """Failsafe: disarmed frames while the commands are stale."""
        now = node.clock.now()
        if last["command_at"] is None or now - last["command_at"] <= cfg["command_timeout"]:
            return
        if not last["failsafe"]:
            last["failsafe"] = True
            node.events["command_stale"] += 1
            node.log.warning("no command for %.2f s: failsafe, motors zero", now - last["command_at"])
        send_frame(MotorPayload(last["seq"], False, False, (0, 0, 0, 0)))
        motors_out.put(Motors(seq=motors_out.next_seq(), stamp=max(0.0, now), state_seq=last["seq"],
                              commands=(0, 0, 0, 0), armed=False, failsafe="command stale"))

    def publish_status() -> None:
        now = elapsed()
        for frame_id, sent_at in list(outstanding.items()):
            if now - sent_at > STATUS_TIMEOUT:
                del outstanding[frame_id]
                counts["failed"] += 1
        status.put(RadioStatus(seq=status.next_seq(), stamp=max(0.0, node.clock.now()), link_up=link_up(),
                               sent=counts["sent"], acked=counts["acked"], failed=counts["failed"],
                               rejected=sum(node.rejected.values())))

    node.subscribe_pair("cmd/altitude", AltitudeCommand, lambda c: c.state_seq, "cmd/planar", PlanarCommand,
                        lambda c: c.state_seq, send)
    node.every(cfg["failsafe_period"], check_commands)
    node.every(1.0, publish_status, wall=True)


if __name__ == "__main__":
    app_main("radio_bridge", build)
