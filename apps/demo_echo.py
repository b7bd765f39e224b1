"""Demo echo: sends every valid pose back on demo/echo, unchanged (same seq and stamp)."""

from __future__ import annotations

from blimp_core.base import topics
from blimp_core.bus.node import Node
from blimp_core.bus.process import app_main
from blimp_core.base.messages import Pose


FOLLOWS_CLOCK = True  # it answers on the node clock, as a node not driven by its inputs alone


def build(node: Node, cfg: dict) -> None:
    echo = node.publisher(topics.DEMO_ECHO, reliable=True)

    def on_pose(pose: Pose) -> None:
        echo.put(pose)
        if node.recorder:
            node.recorder.scalars(pose.stamp, **{"demo/echo_z": pose.z})

    node.subscribe(topics.POSE, on_pose)


if __name__ == "__main__":
    app_main("demo_echo", build, follows_clock=FOLLOWS_CLOCK)
