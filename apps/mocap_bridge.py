"""Mocap bridge: one pose per mocap frame on blimp/<v>/pose.

Sources: "sim" (the simulator's blimp/<v>/sim/mocap over Zenoh) or "natnet" (an OptiTrack Motive
server, or the emulator of apps/sim/natnet_server.py; the rigid body by id or name, Motive's axes mapped
to the world by up_axis, the pose stamped with the frame's camera time, tracking-valid honoured).

Every frame gives exactly one pose, so the chain answers every frame (and a lockstep run never
waits): a measurement the gate accepts is published valid; one it rejects (false detection:
blimp_core/gnc/mocap.py), or an untracked body, is published valid=False, without its position (the
gate's prediction is put there instead, for the record), and counted. The estimator coasts on
invalid poses. A dropout (no accepted pose for dropout_timeout) and the recovery are logged and
counted in the health figures. A fleet's bridges composed in one process (app = "compose") share one
NatNet client (SharedNatNet): Motive sends every rigid body in one frame. Where the stamps are on the
node's clock (simulated time, or stamps = "local"), a frame older than max_latency when it arrives (a latency spike) is not used
either: it is published invalid and counted as late.
"""

from __future__ import annotations

from blimp_core.base import topics
from blimp_core.base.config import natnet_stamps, rigid_body_of, stamps_on_clock
from blimp_core.bus.node import Node
from blimp_core.bus.ports import answer_once
from blimp_core.bus.process import app_main
from blimp_core.base.messages import Pose
from blimp_core.gnc.mocap import LocalStamps, PoseGate
from blimp_core.hw.natnet import Frame, to_world


FOLLOWS_CLOCK = True  # its NatNet or simulated poses and its dropout timer on the clock


def build(node: Node, cfg: dict) -> None:
    out = node.publisher(topics.POSE)
    gate = PoseGate(cfg["max_speed"], cfg["max_acceleration"], cfg["gate_distance"], cfg["dropout_timeout"])
    source_key = node.key(topics.SIM_MOCAP) if cfg["source"] == "sim" else f"natnet:{cfg['server'] or 'discovered'}"
    tracking = [False]
    on_clock = stamps_on_clock(node.deployment)

    def report() -> None:
        """Log and count the track's transitions (lost after dropout_timeout, (re-)acquired)."""
        if gate.dropouts > node.events["mocap_dropouts"]:
            node.events["mocap_dropouts"] = gate.dropouts
            node.log.warning("mocap dropout: no accepted pose for %.2f s", cfg["dropout_timeout"])
        if tracking[0] != (not gate.lost):
            tracking[0] = not gate.lost
            node.log.info("mocap tracking %s", "acquired" if tracking[0] else "dropped")

    def on_measurement(seq: int, stamp: float, position, quaternion) -> None:
        """position None: not tracked in this frame. A frame re-sent by the simulator: the same pose
        again, the gate not stepped."""
        answer_once((out,), seq, lambda: measure(seq, stamp, position, quaternion))

    def measure(seq: int, stamp: float, position, quaternion) -> None:
        late = on_clock and node.clock.now() - stamp > cfg["max_latency"]
        if late and position is not None:
            node.events["late_frames"] += 1
            node.reject(source_key, f"frame {seq}: {node.clock.now() - stamp:.3f} s late (max_latency "
                                    f"{cfg['max_latency']:g} s)")
            position = None
        result = gate.step(stamp, position)
        report()
        if result.accepted:
            qx, qy, qz, qw = quaternion
            out.put(Pose(seq=seq, stamp=stamp, x=position[0], y=position[1], z=position[2], qx=qx, qy=qy, qz=qz,
                         qw=qw, valid=True))
            return
        if position is not None and not result.acquiring:
            node.reject(source_key, f"frame {seq}: {result.reason}")
        x, y, z = result.predicted or (0.0, 0.0, 0.0)
        out.put(Pose(seq=seq, stamp=stamp, x=x, y=y, z=z, qx=0.0, qy=0.0, qz=0.0, qw=1.0, valid=False))

    if cfg["source"] == "sim":
        def on_sim_frame(pose: Pose) -> None:
            on_measurement(pose.seq, pose.stamp, (pose.x, pose.y, pose.z) if pose.valid else None,
                           (pose.qx, pose.qy, pose.qz, pose.qw))

        node.subscribe(topics.SIM_MOCAP, on_sim_frame)
    else:
        start_natnet(node, cfg, source_key, on_measurement)

    def check_silence() -> None:  # frames that stop coming at all are a dropout too
        gate.check_dropout(node.clock.now())
        report()

    if on_clock:  # stamps on the node's clock: silence can be measured against it
        node.every(0.05, check_silence)


def start_natnet(node: Node, cfg: dict, source_key: str, on_measurement) -> None:
    """Take this vehicle's rigid body from the process's NatNet client (SharedNatNet)."""
    wanted = rigid_body_of(node.deployment, node.vehicle)
    stamps = natnet_stamps(node.deployment)
    local = LocalStamps()
    shared = SharedNatNet.of(node, cfg)
    client = shared.client

    def on_frame(frame: Frame) -> None:  # node loop
        node.events["natnet_frames"] += 1
        body_id = wanted if isinstance(wanted, int) else client.body_id(wanted)
        body = next((b for b in frame.rigid_bodies if b.id == body_id), None)
        stamp = frame.timestamp
        if stamps == "local":
            resets = local.resets
            stamp = local.step(node.clock.now(), frame.timestamp, frame.number)
            if local.resets != resets:
                node.events["natnet_clock_resets"] += 1
                node.log.warning("NatNet: %s; stamps estimated afresh", local.reason)
        elif stamp < 0:  # camera time on the node's clock (simulated): it never goes negative
            node.reject(source_key, f"frame {frame.number}: negative camera time {stamp}")
            return
        if body is None:  # not in this frame: untracked, as far as the chain is concerned (it still answers)
            node.reject(source_key, f"frame {frame.number}: rigid body {wanted!r} is not in the stream "
                                    f"(ids {[b.id for b in frame.rigid_bodies]})")
            on_measurement(frame.number, stamp, None, (0.0, 0.0, 0.0, 1.0))
            return
        position, quaternion = to_world(body.position, body.quaternion, cfg["up_axis"])
        on_measurement(frame.number, stamp, position if body.tracking_valid else None, quaternion)

    def on_info(info, addr) -> None:
        node.log.info("NatNet server %s:%d: %s, NatNet %s, %s; reading NatNet %s%s", addr[0], addr[1],
                      info.app_name, ".".join(map(str, info.natnet_version)),
                      "multicast" if info.multicast else "unicast", ".".join(map(str, client.version)),
                      f" on interface {client.joined}" if client.joined else "")
        for key in [k for k in node.events if k.startswith("natnet_version_")]:
            del node.events[key]
        node.events["natnet_version_" + ".".join(map(str, client.version))] = 1  # in health: what is read
        local.reset("the NatNet client (re)connected")  # a new session: its clock may be another

    shared.join(node, on_frame, lambda reason: node.reject(source_key, reason), lambda a: on_info(*a))


class SharedNatNet:
    """The process's one NatNet client (a fleet as a lab has it: Motive sends every rigid body
    in one frame, so one client serves each mocap bridge composed in the process, each taking its own
    body). Its callbacks come on the client's thread and are handed to each node's loop."""

    def __init__(self, cfg: dict):
        from blimp_core.hw.natnet_client import NatNetClient

        self.members: list[tuple[Node, tuple]] = []  # (node, (on_frame, on_reject, on_info))
        self.info = None  # the server's last description (a bridge that joins later gets it too)
        self.client = NatNetClient(cfg["server"], cfg["command_port"], cfg["multicast"], cfg["interface"],
                                   cfg["discovery_address"], bitstream=cfg["natnet_version"],
                                   on_frame=lambda f: self.hand(0, f), on_reject=lambda r: self.hand(1, r),
                                   on_info=lambda info, addr: self.hand(2, (info, addr)))

    @staticmethod
    def of(node: Node, cfg: dict) -> "SharedNatNet":
        """The process's client, made by the first mocap bridge that asks (node.devices)."""
        if "natnet" not in node.devices:
            node.devices["natnet"] = SharedNatNet(cfg)
        return node.devices["natnet"]

    def hand(self, which: int, value) -> None:  # the client's thread
        if which == 2:
            self.info = value
        for node, handlers in list(self.members):
            node.inject(handlers[which], value)

    def join(self, node: Node, on_frame, on_reject, on_info) -> None:
        """A node takes the frames from now; the client starts with the first and stops after the last."""
        self.members.append((node, (on_frame, on_reject, on_info)))
        if len(self.members) == 1:
            self.client.start()
        else:
            node.log.info("NatNet: the client of %s serves this bridge too", self.members[0][0].name)
            if self.info is not None:
                node.inject(on_info, self.info)
        node.on_close(lambda: self.leave(node))

    def leave(self, node: Node) -> None:
        self.members = [m for m in self.members if m[0] is not node]
        if not self.members:
            self.client.stop()
            node.devices.pop("natnet", None)


if __name__ == "__main__":
    app_main("mocap_bridge", build, follows_clock=FOLLOWS_CLOCK)
