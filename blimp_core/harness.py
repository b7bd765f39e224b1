"""Run one node against given inputs and capture its outputs: the node's own `build` and the bus's
chores (numbering, pairing, answering, counting, the clock), in one thread, without Zenoh (issue 20).

    harness = NodeHarness(estimator.build, deployment, "estimator", follows_clock=False)
    harness.put(topics.POSE, Pose(...))
    (state,) = harness.outputs(topics.STATE)

Each put is handled before it returns (the node's loop turned until nothing is queued), so a test
reads the outputs at once. What the node publishes is captured, decoded by the topic table; what the
harness put is not. Timers on simulated time run on `tick`s, as the simulator's blimp/clock drives them.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any, Callable

from . import topics
from .bus import Node
from .config import Deployment
from .local_bus import LocalHub, matches
from .messages import Answer, Clock, Sample


class NodeHarness:
    def __init__(self, build: Callable[[Node, dict[str, Any]], None], deployment: Deployment, name: str, *,
                 vehicle: str | None = None, follows_clock: bool = True):
        self.hub = LocalHub()
        self._published: dict[str, list[bytes]] = defaultdict(list)
        self._putting = False
        self.hub.subscribers.append(("**", self._capture))
        self.node = Node(name, deployment, vehicle, record=False, follows_clock=follows_clock,
                         session=self.hub.session())
        app = deployment.processes.get(name, {}).get("app", name)
        build(self.node, deployment.sections.get(app, {}))
        self.node.announce()
        self._step = 0

    def _capture(self, sample) -> None:
        if not self._putting:
            self._published[sample.key_expr].append(sample.payload.to_bytes())

    def put(self, topic: str, sample: Sample | bytes, *, vehicle: str | None = None) -> None:
        """Publish a sample (or raw bytes) on a topic of the node's vehicle, and let the node handle it."""
        self._putting = True
        try:
            self.hub.put(topics.key(vehicle or self.node.vehicle, topic),
                         sample if isinstance(sample, bytes) else sample.encode())
        finally:
            self._putting = False
        self.settle()

    def tick(self, t: float, dt: float = 0.01) -> None:
        """One step of the simulator's clock at time t (the node's timers on simulated time see it)."""
        self.put(topics.CLOCK, Clock(seq=self._step, stamp=t, step=self._step, dt=dt))
        self._step += 1

    def ask(self, topic: str, sample: Sample, *, vehicle: str | None = None) -> list[Answer]:
        """An operator's request: the node's answers (an error reply decoded as a refused Answer too)."""
        replies = self.hub.get(topics.key(vehicle or self.node.vehicle, topic), sample.encode())
        self.settle()
        return [Answer.decode(r.ok.payload.to_bytes() if r.ok is not None else r.err.to_bytes()) for r in replies]

    def settle(self) -> None:
        """Turn the node's loop until nothing is queued (its timers run once more at the end)."""
        self.node.poll(0.0)
        while not self.node._events.empty():
            self.node.poll(0.0)

    def raw(self, topic: str, *, vehicle: str | None = None) -> list[bytes]:
        """The payloads the node published on a topic, in order."""
        key = topics.key(vehicle or self.node.vehicle, topic)
        return [p for k, payloads in self._published.items() if matches(key, k) for p in payloads]

    def outputs(self, topic: str, *, vehicle: str | None = None) -> list:
        """The samples the node published on a topic, decoded by the topic table, in order."""
        schema = topics.schema(topic)
        payloads = self.raw(topic, vehicle=vehicle)
        return payloads if schema is None else [schema.decode(p) for p in payloads]

    def clear(self) -> None:
        """Forget what was captured so far."""
        self._published.clear()

    def close(self) -> None:
        self.node.close()
