"""Demo sample source: publishes poses, checks that the echo returns them intact.

In time.mode = "sim" it also owns simulated time: it publishes blimp/clock, paced on the wall
clock at demo_source.sim_speed, the way the plant simulator does. It exits 0 after
demo_source.duration seconds (of its clock), printing the round-trip figures.
"""

from __future__ import annotations

import math

from blimp_core.base import topics
from blimp_core.bus.node import Node
from blimp_core.bus.process import app_main
from blimp_core.base.messages import Clock, Pose


def demo_pose(seq: int, t: float) -> Pose:
    """A slow circle with a bobbing altitude and the heading along the circle."""
    yaw = 0.5 * t + math.pi / 2
    return Pose(seq=seq, stamp=t, x=math.cos(0.5 * t), y=math.sin(0.5 * t), z=1.5 + 0.2 * math.sin(t),
                qx=0.0, qy=0.0, qz=math.sin(yaw / 2), qw=math.cos(yaw / 2), valid=True)


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else float("nan")


FOLLOWS_CLOCK = True  # its timer on the clock


def build(node: Node, cfg: dict) -> None:
    period = 1.0 / cfg["rate_hz"]
    poses = node.publisher(topics.POSE, reliable=True)  # the demo counts losses: block, never drop
    clock = node.publisher(topics.CLOCK, reliable=True) if node.sim_time else None
    pending: dict[int, Pose] = {}
    counts = {"sent": 0, "intact": 0, "mismatched": 0}
    round_trips: list[float] = []
    phase = {"connected": False, "start": None, "done_at": None}

    def tick() -> None:
        if phase["done_at"] is not None:
            if not pending or node.wall.now() - phase["done_at"] > 10.0:  # let the last echoes come back
                report()
                node.finish(0)
            return
        if not poses.matching:
            return  # the echo is not subscribed yet
        seq = poses.next_seq()
        if clock is not None:
            t = (seq + 1) * period
            clock.put(Clock(seq=clock.next_seq(), stamp=t, step=seq + 1, dt=period))
        else:
            t = node.clock.now()
        pose = demo_pose(seq, t)
        # until the first echo is back, poses are probes of the route (both ways), not counted
        if phase["connected"]:
            if phase["start"] is None:
                phase["start"] = t - period
            pending[seq] = pose
            pending.pop(seq - 10_000, None)  # bounded: a pose not back after 10 000 more is lost
            counts["sent"] += 1
        poses.put(pose)
        if node.recorder:
            node.recorder.scalars(t, **{"demo/z": pose.z})
        if phase["start"] is not None and cfg["duration"] and t - phase["start"] >= cfg["duration"] - 1e-9:
            phase["done_at"] = node.wall.now()

    def on_echo(echo: Pose) -> None:
        phase["connected"] = True
        original = pending.pop(echo.seq, None)
        if original is None:
            return
        if echo == original:
            counts["intact"] += 1
        else:
            counts["mismatched"] += 1
            node.log.error("echo of seq %d differs: sent %s, got %s", echo.seq, original, echo)
        if not node.sim_time:
            round_trips.append(node.clock.now() - echo.stamp)
            if node.recorder:
                node.recorder.scalars(echo.stamp, **{"demo/round_trip_ms": 1e3 * round_trips[-1]})

    def report() -> None:
        lost = counts["sent"] - counts["intact"] - counts["mismatched"]
        line = (f"demo: {counts['sent']} poses sent, {counts['intact']} came back intact, "
                f"{counts['mismatched']} mismatched, {lost} lost")
        if round_trips:
            line += (f"; round trip p50 {1e3 * percentile(round_trips, 0.5):.2f} ms, "
                     f"p99 {1e3 * percentile(round_trips, 0.99):.2f} ms")
        print(line, flush=True)

    node.subscribe(topics.DEMO_ECHO, on_echo)
    node.every(period / cfg["sim_speed"] if node.sim_time else period, tick, wall=node.sim_time)


if __name__ == "__main__":
    app_main("demo_source", build, follows_clock=FOLLOWS_CLOCK)
