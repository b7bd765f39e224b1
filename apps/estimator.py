"""Estimator: pose -> state (blimp_core/chain.py EstimatorStage: HOMD rates (3.23), the point Q (4.5),
coasting over invalid frames). The pose is passed on as measured (yaw in (-pi, pi]); the controllers run
their own observers on it, as in the thesis's diagram. Every pose is answered by one state, so the
chain answers every frame; before the first measurement (or after a gap of reset_after s) the state
is a placeholder at the origin, stale, with the age since the last measurement (or 1e9 if none):
the controllers do not fly on it."""

from __future__ import annotations

from blimp_core.bus import Node, app_main
from blimp_core.chain import estimator_stage
from blimp_core.messages import Pose, State


def build(node: Node, cfg: dict) -> None:
    out = node.publisher("state", State)
    stage = estimator_stage(node.deployment)

    def on_pose(pose: Pose) -> None:
        if out.repeat(pose.seq):  # re-sent: answered again as before
            return
        state = stage.on_pose(pose)
        if state is None:
            return  # an older frame, reordered: already answered
        out.put(state, answers=pose.seq)
        if node.recorder and not stage.placeholder:
            node.recorder.scalars(pose.stamp, **{"altitude/z": state.z, "planar/s": state.s, "planar/r": state.r,
                                                 "yaw/psi": state.psi, "estimator/age": state.age})

    node.subscribe("pose", Pose, on_pose)


if __name__ == "__main__":
    app_main("estimator", build)
