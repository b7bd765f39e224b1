"""A composed process: several nodes of the deployment in one process.

    [processes.chain]
    app = "compose"
    nodes = ["estimator", "sequencer", "altitude", "planar"]   # processes of the same file

Each node is the same code as when it runs as a process of its own (its module's `build`), with its own
name, health, liveliness token, sample logs and recording; they share one Zenoh session and one loop.
What one publishes, the others that subscribe take at once, in this process (blimp_core/bus/local_bus.py
CompositeSession), and everyone else over Zenoh as before (`blimp status`, the recording, a remote
viewer, the processes outside). Their events are handled one at a time in one thread, in the order
they came: no thread wakes for a sample between two of them, which is where the time of a message goes
(bench/put_cost.py, profile_nodes).
"""

from __future__ import annotations

import importlib
import queue
import sys

import zenoh

from blimp_core.base.keys import ConfigError
from blimp_core.bus.node import Node
from blimp_core.bus.session import ROUTER_WAIT, open_session
from blimp_core.bus.process import process_arguments
from blimp_core.bus.local_bus import CompositeSession
from blimp_core.bus.stopping import end_process, stop_on_signals


def run(nodes: list[Node], events: queue.SimpleQueue) -> int:
    """The one loop of the composed nodes until one of them stops (SIGTERM stops them all); the first
    non-zero exit code among them."""
    for node in nodes:
        node.announce()
    while not any(node.stop_event.is_set() for node in nodes):
        try:
            node, event = events.get(timeout=min(node.wait() for node in nodes))
        except queue.Empty:
            node = None
        while node is not None and not node.stop_event.is_set():
            node.handle(event)
            try:
                node, event = events.get_nowait()
            except queue.Empty:
                node = None
        for each in nodes:
            each.housekeeping()
    return next((node.exit_code for node in nodes if node.exit_code), 0)


def main(argv: list[str] | None = None) -> None:
    args, deployment = process_arguments("compose", argv)
    spec = deployment.composed.get(args.process)
    if spec is None:
        print(f"error: {deployment.path}: no composed process {args.process!r} (app = \"compose\": "
              f"{', '.join(deployment.composed) or 'none'})", file=sys.stderr)
        sys.exit(2)
    session = open_session(deployment["zenoh"], identity="compose", wait_for_router=ROUTER_WAIT)
    shared = CompositeSession(session)
    events: queue.SimpleQueue = queue.SimpleQueue()
    nodes: list[Node] = []
    devices: dict = {}  # what the nodes share: a fleet's host XBee, one NatNet client (Node.devices)
    code = 1
    try:
        for name in spec["nodes"]:
            app = deployment.processes[name]["app"]
            module = importlib.import_module(f"apps.{app}")
            node = Node(name, deployment, deployment.processes[name]["vehicle"],
                        follows_clock=module.FOLLOWS_CLOCK, session=shared, events=events,
                        devices=devices)
            nodes.append(node)
            module.build(node, deployment.sections.get(app, {}))
        for node in nodes:
            stop_on_signals(node.stop_event.set, args.process)
        code = run(nodes, events)
    except ConfigError as err:  # what a node's own section names cannot run (a script, a mission)
        print(f"error: {err}", file=sys.stderr)
        code = 2
    finally:
        for node in reversed(nodes):
            node.close()
        session.close()
    end_process(code)


if __name__ == "__main__":
    main()
