"""Mocap bridge: one pose per mocap frame on blimp/<v>/pose. Source "sim": the simulator's
blimp/<v>/sim/mocap. False detections (reflections on the balloon, 5.4.1.1) are gated: a pose that
implies a speed above [mocap_bridge] max_speed from the last accepted one is rejected and counted,
never published."""

from __future__ import annotations

import math

from blimp_core.bus import Node, app_main
from blimp_core.messages import Pose


def build(node: Node, cfg: dict) -> None:
    out = node.publisher("pose", Pose)
    last: list[Pose] = []

    def on_frame(pose: Pose) -> None:
        if pose.valid and last:
            prev = last[-1]
            dt = pose.stamp - prev.stamp
            jump = math.dist((pose.x, pose.y, pose.z), (prev.x, prev.y, prev.z))
            if dt > 0 and jump / dt > cfg["max_speed"]:
                node.reject(node.key("sim/mocap"), f"false detection: {jump:.3f} m in {dt:.3f} s")
                return
        if pose.valid:
            last[:] = [pose]
        out.put(pose)

    node.subscribe("sim/mocap", Pose, on_frame)


if __name__ == "__main__":
    app_main("mocap_bridge", build)
