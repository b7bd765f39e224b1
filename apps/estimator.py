"""Estimator: pose -> state (blimp_core/gnc/chain.py EstimatorStage: HOMD rates (3.23), the point Q (4.5),
coasting over invalid frames). The pose is passed on as measured (yaw in (-pi, pi]); the controllers run
their own observers on it, as in the thesis's diagram. Every pose is answered by one state, so the
chain answers every frame; before the first measurement (or after a gap of reset_after s) the state
is a placeholder at the origin, stale, with the age since the last measurement (or 1e9 if none):
the controllers do not fly on it. With [vehicle] sensing = "ultrasonic" (the prototype) its input is the
board's range readings (blimp/<v>/range), altitude only."""

from __future__ import annotations

from blimp_core.base import topics
from blimp_core.bus.node import Node
from blimp_core.bus.process import app_main
from blimp_core.gnc.chain import estimator_stage
from blimp_core.models.params import vehicle_params
from blimp_core.gnc.planar import Q_DISTANCE
from blimp_core.bus.recording import ESTIMATE_COLOR
from blimp_core.models.sixdof import quaternion_from_euler


FOLLOWS_CLOCK = False  # driven by its inputs: no clock sample per step


def build(node: Node, cfg: dict) -> None:
    out = node.publisher(topics.STATE)
    stage = estimator_stage(node.deployment)
    physical = vehicle_params(node.deployment["vehicle"]).physical
    if node.recorder and physical is not None:  # the hull as the controllers' model has it
        node.recorder.hull("estimate/body", physical.semi_axis_long, physical.semi_axis_short, Q_DISTANCE,
                           ESTIMATE_COLOR)

    def on_measurement(stamp: float, estimate) -> None:
        state = estimate()
        if state is None:
            return  # an older frame, reordered: already answered
        out.put(state)
        if node.recorder and not stage.placeholder:
            node.recorder.scalars(stamp, **{"altitude/z": state.z, "planar/s": state.s, "planar/r": state.r,
                                            "yaw/psi": state.psi, "estimator/age": state.age})
            node.recorder.body(stamp, "estimate/body", (state.x, state.y, state.z),
                               quaternion_from_euler(0.0, 0.0, state.psi))  # the yaw it estimates, level

    if node.deployment["vehicle"]["sensing"] == "ultrasonic":
        node.subscribe(topics.RANGE, lambda r: on_measurement(r.stamp, lambda: stage.on_range(r)),
                       answered_by=(out,), seq_of=lambda r: r.board_seq)  # a re-sent one: answered again as before
    else:
        node.subscribe(topics.POSE, lambda p: on_measurement(p.stamp, lambda: stage.on_pose(p)),
                       answered_by=(out,), seq_of=lambda p: p.seq)


if __name__ == "__main__":
    app_main("estimator", build, follows_clock=FOLLOWS_CLOCK)
