"""Estimator: pose -> state (blimp_core/estimator.py: HOMD rates (3.23), the point Q (4.5), coasting
over invalid frames). The pose is passed on as measured (yaw in (-pi, pi]); the controllers run
their own observers on it, as in the thesis's diagram. Every pose is answered by one state, so the
chain answers every frame; before the first measurement (or after a gap of reset_after s) the state
is a placeholder at the origin, stale, with the age since the last measurement (or 1e9 if none):
the controllers do not fly on it."""

from __future__ import annotations

from blimp_core.bus import Node, app_main
from blimp_core.estimator import PoseEstimator
from blimp_core.messages import Pose, State

NEVER = 1e9  # the age of a state when there has been no measurement


def build(node: Node, cfg: dict) -> None:
    out = node.publisher("state", State)
    estimator = PoseEstimator(cfg["gains"], cfg["reset_after"])
    last = {"seq": -1}

    def on_pose(pose: Pose) -> None:
        if pose.seq <= last["seq"]:
            return  # a repeated or reordered frame: already answered
        last["seq"] = pose.seq
        measured = (pose.x, pose.y, pose.z, pose.qx, pose.qy, pose.qz, pose.qw) if pose.valid else None
        e = estimator.step(pose.stamp, measured)
        if e is None:
            age = NEVER if estimator.last is None else pose.stamp - estimator.last.stamp  # the last measurement
            out.put(State(seq=out.next_seq(), stamp=pose.stamp, pose_seq=pose.seq, x=0.0, y=0.0, z=0.0, psi=0.0,
                          x_dot=0.0, y_dot=0.0, z_dot=0.0, psi_dot=0.0, s=0.0, r=0.0, s_dot=0.0, r_dot=0.0,
                          stale=True, age=max(0.0, age)))
            return
        out.put(State(seq=out.next_seq(), stamp=pose.stamp, pose_seq=pose.seq, x=e.x, y=e.y, z=e.z, psi=e.psi,
                      x_dot=e.rates["x"], y_dot=e.rates["y"], z_dot=e.rates["z"], psi_dot=e.rates["psi"], s=e.s,
                      r=e.r, s_dot=e.rates["s"], r_dot=e.rates["r"], stale=e.stale, age=e.age))
        if node.recorder:
            node.recorder.scalars(pose.stamp, **{"altitude/z": e.z, "planar/s": e.s, "planar/r": e.r,
                                                 "yaw/psi": e.psi, "estimator/age": e.age})

    node.subscribe("pose", Pose, on_pose)


if __name__ == "__main__":
    app_main("estimator", build)
