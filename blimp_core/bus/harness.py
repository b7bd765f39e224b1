"""Nodes run in one process on the in-process bus (blimp_core/bus/local_bus.py), without Zenoh:
their own `build` and the bus's chores (numbering, pairing, answering, counting, the clock), in one
thread, deterministic.

`LocalGraph` runs several nodes wired by their topics, as the processes are: what one publishes, the
others that subscribe get (a replay of the chain over recorded poses, apps/cli/replay_cmd.py).
`NodeHarness` runs one, for the unit tests of its glue:

    harness = NodeHarness(estimator.build, deployment, "estimator", follows_clock=False)
    harness.put(topics.POSE, Pose(...))
    (state,) = harness.outputs(topics.STATE)

Each put is handled before it returns (every node's loop turned, in the order they were given, until
nothing is queued anywhere), so a test reads the outputs at once. What the nodes publish is captured,
decoded by the topic table; what the caller put is not. Timers on simulated time run on `tick`s, as
the simulator's blimp/clock drives them.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from typing import Any, Callable

from blimp_core.base import topics
from blimp_core.bus.node import Node
from blimp_core.base.config import Deployment
from blimp_core.bus.local_bus import LocalHub, matches
from blimp_core.base.messages import Answer, Clock, Sample

Build = Callable[[Node, dict[str, Any]], None]


@dataclass(frozen=True)
class Member:
    """One node of a LocalGraph: its process name (in the deployment), its build, whether it follows
    blimp/clock, optionally which samples it takes (admit(key, payload)) and the vehicle it serves."""

    name: str
    build: Build
    follows_clock: bool = True
    admit: Callable[[str, bytes], bool] | None = None
    vehicle: str | None = None  # the vehicle it serves; None: the graph's


class LocalGraph:
    def __init__(self, deployment: Deployment, members: list[Member], *, vehicle: str | None = None,
                 capture: bool = True):
        self.hub = LocalHub()
        self.vehicle = vehicle or deployment.vehicles[0]
        self._published: dict[str, list[bytes]] = defaultdict(list)
        self._putting = False
        if capture:  # what the nodes publish, for outputs() (a long flight takes its own: apps/cli/inprocess.py)
            self.hub.subscribe("**", self._capture)
        self.nodes: dict[str, Node] = {}
        self.built: dict[str, Any] = {}  # what each build returned (a node's object, when it is a class)
        for m in members:
            node = Node(m.name, deployment, m.vehicle or self.vehicle, record=False, follows_clock=m.follows_clock,
                        session=self.hub.session(m.admit))
            app = deployment.processes.get(m.name, {}).get("app", m.name)
            self.built[m.name] = m.build(node, deployment.sections.get(app, {}))
            self.nodes[m.name] = node
        for node in self.nodes.values():
            node.announce()
        self._step = 0

    def _capture(self, sample) -> None:
        if not self._putting:
            self._published[sample.key_expr].append(sample.payload.to_bytes())

    def put(self, topic: str, sample: Sample | bytes, *, vehicle: str | None = None) -> None:
        """Publish a sample (or raw bytes) on a topic (of the graph's vehicle), and let the nodes handle it."""
        self._putting = True
        try:
            self.hub.put(topics.key(vehicle or self.vehicle, topic),
                         sample if isinstance(sample, bytes) else sample.encode())
        finally:
            self._putting = False
        self.settle()

    def tick(self, t: float, dt: float = 0.01) -> None:
        """One step of the simulator's clock at time t (the nodes' timers on simulated time see it)."""
        self.put(topics.CLOCK, Clock(seq=self._step, stamp=t, step=self._step, dt=dt))
        self._step += 1

    def ask(self, topic: str, sample: Sample, *, vehicle: str | None = None) -> list[Answer]:
        """An operator's request: the nodes' answers (an error reply decoded as a refused Answer too)."""
        replies = self.hub.get(topics.key(vehicle or self.vehicle, topic), sample.encode())
        self.settle()
        return [Answer.decode(r.ok.payload.to_bytes() if r.ok is not None else r.err.to_bytes()) for r in replies]

    def settle(self) -> None:
        """Turn every node's loop, in order, until nothing is queued anywhere (a node's output to one
        before it in the order is handled in the next round; their timers run once more at the end)."""
        nodes = list(self.nodes.values())
        busy = True
        while busy:
            for node in nodes:
                node.poll(0.0)
                while not node._events.empty():
                    node.poll(0.0)
            busy = any(not node._events.empty() for node in nodes)

    def raw(self, topic: str, *, vehicle: str | None = None) -> list[bytes]:
        """The payloads the nodes published on a topic, in order."""
        key = topics.key(vehicle or self.vehicle, topic)
        return [p for k, payloads in self._published.items() if matches(key, k) for p in payloads]

    def outputs(self, topic: str, *, vehicle: str | None = None) -> list:
        """The samples the nodes published on a topic, decoded by the topic table, in order."""
        schema = topics.schema(topic)
        payloads = self.raw(topic, vehicle=vehicle)
        return payloads if schema is None else [schema.decode(p) for p in payloads]

    def clear(self) -> None:
        """Forget what was captured so far."""
        self._published.clear()

    def close(self) -> None:
        for node in self.nodes.values():
            node.close()


class NodeHarness(LocalGraph):
    """One node on its own (its inputs given by the test)."""

    def __init__(self, build: Build, deployment: Deployment, name: str, *, vehicle: str | None = None,
                 follows_clock: bool = True):
        super().__init__(deployment, [Member(name, build, follows_clock)], vehicle=vehicle)
        self.node = self.nodes[name]
