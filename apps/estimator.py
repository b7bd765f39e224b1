"""Estimator: pose -> state. HOMD differentiators (3.23) for the rates of x, y, z and yaw, the point
Q (4.5) and its rates. The pose itself is passed on as measured (yaw in (-pi, pi]); the controllers
run their own observers on it, as in the thesis's diagram."""

from __future__ import annotations

import math

from blimp_core.bus import Node, app_main
from blimp_core.differentiators import homd
from blimp_core.flight import YawUnwrapper, yaw_from_quaternion
from blimp_core.messages import Pose, State
from blimp_core.planar import point_q


def build(node: Node, cfg: dict) -> None:
    out = node.publisher("state", State)
    gains = tuple(cfg["gains"])
    diffs = {name: homd(gains, unit_scale=100.0, max_substep=0.002) for name in ("x", "y", "z", "psi", "s", "r")}
    unwrap = YawUnwrapper()
    last = {"stamp": None, "seq": -1}

    def on_pose(pose: Pose) -> None:
        if pose.seq <= last["seq"]:
            return  # a repeated or reordered frame: already answered
        dt = 0.0 if last["stamp"] is None else pose.stamp - last["stamp"]
        last["stamp"], last["seq"] = pose.stamp, pose.seq
        yaw = yaw_from_quaternion(pose.qx, pose.qy, pose.qz, pose.qw)
        s, r = point_q(pose.x, pose.y, yaw)
        rate = {}
        for name, value in (("x", pose.x), ("y", pose.y), ("z", pose.z), ("psi", unwrap(yaw)), ("s", s), ("r", r)):
            rate[name] = diffs[name].step(dt, value)[1] if dt > 0 else diffs[name].step(0.0, value)[1]
        out.put(State(seq=out.next_seq(), stamp=pose.stamp, pose_seq=pose.seq, x=pose.x, y=pose.y, z=pose.z,
                      psi=yaw, x_dot=rate["x"], y_dot=rate["y"], z_dot=rate["z"], psi_dot=rate["psi"], s=s, r=r,
                      s_dot=rate["s"], r_dot=rate["r"], stale=not pose.valid))
        if node.recorder:
            node.recorder.scalars(pose.stamp, **{"altitude/z": pose.z, "planar/s": s, "planar/r": r, "yaw/psi": yaw})

    node.subscribe("pose", Pose, on_pose)


if __name__ == "__main__":
    app_main("estimator", build)
