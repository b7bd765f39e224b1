"""The node layer every process stands on: a Zenoh session, typed inputs and outputs, one loop.

A process is a `Node`: declare outputs (`publisher`) and inputs (`subscribe`, with a handler, a
latest-value slot or a queue) by topic (blimp_core/base/topics.py gives each its key and schema), optional
timers (`every`), then `run()`. An input answered by outputs (`answered_by`) is handled once: a
re-sent one gets the same answers again (`answer_once`). Zenoh callbacks only hand
the raw payload to the node's own loop (a queue); decoding, validation and handlers run there, in
one thread, so algorithms never see concurrency. A sample that fails validation is counted as
rejected for its key and dropped, with its reason logged; it is never passed on. On simulated time
a node that follows the clock hands no sample to its handlers before its first clock sample (a node
restarted mid-run would read its clock as 0 and age what comes by it): each is counted in health as
the event inputs_before_clock and dropped; the first tick is a step away.

Each node holds a liveliness token `blimp/<v>/alive/<node>`, publishes `Health` at 1 Hz of wall
time on `blimp/<v>/health/<node>` (and answers queries there, which `blimp status` uses), and
stops cleanly on SIGINT/SIGTERM.

Operator commands are requests (`answer`): a Zenoh query carrying the command's sample, answered
by the node that acts on it with an `Answer` (what it will do, or why not), so `blimp mission` and
`blimp fault` can say what happened instead of "sent". A put could not be refused.

The session need not be Zenoh's: blimp_core/bus/local_bus.py's in-process stand-in runs nodes without a
router (harness.py: the unit tests, `blimp replay`), and a composed process (apps/compose.py) gives
several nodes one Zenoh session and one queue, their samples to each other handed over in-process.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
from collections import Counter
from pathlib import Path
from typing import Any, Callable

import zenoh

from blimp_core.base import config as configmod
from blimp_core.base import topics
from blimp_core.base.messages import Answer, Clock, DecodeError, Health, Sample
from blimp_core.bus.ports import Input, Pair, Publisher, Refused, TaggedQueue, answer_once
from blimp_core.bus.recording import Recorder, recorder_from_env
from blimp_core.bus import rundir
from blimp_core.bus.rundir import SampleLog, sample_log_path, write_graph, write_health
from blimp_core.bus.session import ROUTER_WAIT, open_session
from blimp_core.bus.stopping import stop_on_signals
from blimp_core.base.timing import FixedRate, SimClock, WallClock, elapsed

log = logging.getLogger("blimp.bus")

HEALTH_PERIOD = 1.0  # s of wall time
REJECT_LOG_FIRST = 5  # rejected samples logged in full per key, then every REJECT_LOG_EVERY-th
REJECT_LOG_EVERY = 100
_TICK = "tick"  # loop events other than samples: (kind, payload)
_REJECT = "reject"
_QUERY = "query"
_CALL = "call"
_ASK = "ask"  # an operator's request (a query with a sample), answered in the loop
_FOREIGN = "foreign"  # a sample another run's node put (its attachment names that run)
ENV_TRACE = "BLIMP_TRACE"


class Node:
    """One process on the bus (see the module docstring)."""

    def __init__(self, name: str, deployment: configmod.Deployment, vehicle: str | None = None,
                 record: bool = True, follows_clock: bool = True, session: Any = None, events: Any = None,
                 devices: dict | None = None):
        self.name = name
        self.deployment = deployment
        self.vehicle = vehicle or deployment.vehicles[0]
        self.log = logging.getLogger(f"blimp.{name}")
        self.stop_event = threading.Event()
        self.exit_code = 0
        self.wall = WallClock()
        self._started_wall = self.wall.now()
        # events: a composed process's one queue (apps/compose.py), each event put there with this node
        self._events: Any = queue.SimpleQueue() if events is None else TaggedQueue(events, self)
        self._inputs: list[Input] = []
        self._publishers: list[Publisher] = []
        # (period, handler, holder of its FixedRate, clock, counted in deadline_misses)
        self._timers: list[tuple[float, Callable[[], None], list, Any, bool]] = []
        self.received: Counter = Counter()
        self.rejected: Counter = Counter()
        self.events: Counter = Counter()  # named things the node counts of itself (in Health)
        self._on_close: list[Callable[[], None]] = []
        self._queryables: list = []  # kept, as the subscribers are
        self._answers: list[str] = []  # the keys of the requests it answers
        self._liveliness_subs: list = []  # kept: an undeclared subscriber would stop reporting
        self._raw_subs: list = []
        # BLIMP_TRACE=1: (monotonic s, event, pose seq) of every output, written at close for the benchmarks
        self.traces: list[tuple[float, str, int]] | None = [] if os.environ.get(ENV_TRACE) == "1" else None
        self.extra_deadline_misses = 0  # misses a node counts itself (e.g. a step that overran)
        self._handled = 0
        self._next_health = 0.0
        self.run_dir = rundir.current()  # the launcher's run: sample logs, health, traces, the nodes' files
        self.run_id = rundir.run_id()  # the launcher's run: the tag of every sample put, checked on every one taken
        self._run_tag = self.run_id.encode() if self.run_id else None
        # hardware the nodes of one process share, opened by the first that needs it (a fleet's one host
        # XBee, one NatNet client for every rigid body): a composed process gives its nodes one dict
        self.devices: dict[str, Any] = {} if devices is None else devices

        app = deployment.processes.get(name, {}).get("app", name)  # the TLS identity: the node's role
        # session: an in-process one (blimp_core/bus/local_bus.py, the harness of the unit tests), else Zenoh's
        self.session = session if session is not None else open_session(
            deployment["zenoh"], identity=app, wait_for_router=ROUTER_WAIT)
        self.sim_time = deployment["time"]["mode"] == "sim"
        self._owns_time = False  # publishes blimp/clock (the simulator): its inputs are never held back
        # A node driven by data alone (no timers, no ages of its own: the estimator, the sequencer, the
        # controllers) takes its simulated time from the stamps of the samples it handles and needs no
        # blimp/clock sample per step (each is a message event, ~100 us of CPU, in every node)
        self.follows_clock = follows_clock or not deployment["time"]["data_driven"]
        if self.sim_time:
            self.clock: WallClock | SimClock = SimClock()
            if self.follows_clock:
                self._clock_sub = self.session.declare_subscriber(topics.CLOCK, self._on_clock)
        else:
            self.clock = WallClock()
        self._token = None  # declared when run() starts: alive means every input and output is declared
        self._health_pub = self.publisher(f"{topics.HEALTH}/{name}")
        self._health_queryable = self.session.declare_queryable(self.key(topics.HEALTH, name), self._on_health_query)
        rec = deployment["recording"]
        self.recorder: Recorder | None = recorder_from_env(
            name, self.vehicle, rec["viewer"], rec["scalar_rate"], rec["live_rate"]) if record and rec["enabled"] else None

    # ------------------------------------------------------------ keys, outputs, inputs

    def key(self, topic: str, node: str = "") -> str:
        """The key of a topic of this node's vehicle: blimp/<vehicle>/<topic> (of one node's: .../<node>)."""
        return topics.key(self.vehicle, topic, node)

    def publisher(self, topic: str, *, vehicle: str | None = None, reliable: bool | None = None,
                  served: bool = False) -> Publisher:
        """Declare an output on a topic of blimp_core/base/topics.py (its schema comes from the table), of this
        node's vehicle or of `vehicle` (the simulator serves several). reliable=True blocks instead of
        dropping under congestion; the default is reliable on simulated time (a lockstep run must lose
        nothing) and dropping on the wall clock (a late control sample is worse than none). served: a
        query on the key is answered with the last sample put (topics.SERVED_BY lets the router pass it)."""
        schema = topics.schema(topic)
        reliable = self.sim_time if reliable is None else reliable
        if topic == topics.CLOCK:
            self._owns_time = True
        log = None
        # every sample of the node's own vehicle's outputs chosen in [recording] samples, to <run>/samples
        if self.run_dir and vehicle is None and topic in self.deployment["recording"]["samples"]:
            log = SampleLog(sample_log_path(self.run_dir, self.vehicle, topic))
            self.on_close(log.close)
        pub = Publisher(self.session, self._key(topic, vehicle), schema, reliable,
                        self._trace_sample if self.traces is not None else None, log, self._run_tag)
        if served:  # its last sample answers a query (blimp status; topics.SERVED_BY)
            self._queryables.append(self.session.declare_queryable(
                pub.key, lambda query: pub.latest is not None and query.reply(pub.key, pub.latest)))
        self._publishers.append(pub)
        return pub

    def _key(self, topic: str, vehicle: str | None) -> str:
        return topics.key(vehicle or self.vehicle, topic)

    def subscribe(self, topic: str, handler: Callable | None = None, *, vehicle: str | None = None,
                  queue_len: int = 0, answered_by: tuple[Publisher, ...] = (),
                  seq_of: Callable[[Any], int] | None = None) -> Input:
        """Declare an input on a topic (of this node's vehicle, or of `vehicle`); handler(sample) runs
        in the node loop for each valid sample. answered_by: the outputs that answer each sample, whose
        seq is seq_of(sample): a sample re-sent is answered again without handling it (answer_once)."""
        if answered_by:
            handler = _answered(answered_by, seq_of, handler)
        inp = Input(self._key(topic, vehicle), topics.schema(topic), handler, queue_len)
        events, foreign = self._events, self._foreign

        def on_sample(sample: zenoh.Sample) -> None:  # Zenoh thread: hand over, nothing more
            if foreign(sample, inp.key):
                return
            # from a node composed in this process: the sample itself (validated when it was encoded)
            events.put((inp, getattr(sample, "sample", None) or sample.payload.to_bytes()))

        inp.subscriber = self.session.declare_subscriber(inp.key, on_sample)
        self._inputs.append(inp)
        return inp

    def subscribe_raw(self, key: str, handler: Callable[[bytes], None]) -> None:
        """handler(payload bytes) in the node loop for each sample on the absolute `key`, with no schema
        and before any clock sample (the board's handshake answers carry no time); another run's dropped."""

        def on_sample(sample: zenoh.Sample) -> None:  # Zenoh thread
            if not self._foreign(sample, key):
                self.inject(handler, sample.payload.to_bytes())

        self._raw_subs.append(self.session.declare_subscriber(key, on_sample))

    def _foreign(self, sample: Any, key: str) -> bool:
        """Whether `sample` was put by another run's node (Zenoh thread): counted and dropped in the loop.
        A sample without the tag (a tool's, a test's probe, the operator's) is taken as any other."""
        tag = getattr(sample, "attachment", None)
        if tag is None or self._run_tag is None:
            return False
        tag = tag.to_bytes()
        if tag == self._run_tag:
            return False
        self._events.put((_FOREIGN, (key, tag)))
        return True

    def answer(self, topic: str, handler: Callable[[Any], str | None], *, vehicle: str | None = None) -> None:
        """Answer requests: queries on `topic` whose payload is a sample of its schema (the operator's
        commands). handler(sample) runs in the node loop and returns what the node will do (the accepted
        answer), None when the request is not this node's to answer (another node on the key acts on
        it), or raises Refused(reason). Each answer is an Answer sample: a reply, or an error reply when
        refused; a payload that does not decode is refused naming the bad field, and counted as rejected."""
        key, schema = self._key(topic, vehicle), topics.schema(topic)
        events = self._events
        queryable = self.session.declare_queryable(key, lambda query: events.put((_ASK, (key, schema, handler, query))))
        self._queryables.append(queryable)
        self._answers.append(key)

    def subscribe_pair(self, topic_a: str, key_a: Callable[[Any], int], topic_b: str, key_b: Callable[[Any], int],
                       handler: Callable[[Any, Any], None], *, answered_by: tuple[Publisher, ...] = ()) -> None:
        """Two inputs joined by a key (the state seq both answer): handler(a, b) runs once per key,
        when its second half arrives, whichever comes first (the bus does not order two publishers).
        answered_by: the outputs that answer each pair, by its key (answer_once)."""
        pairs = Pair()
        if answered_by:
            handler = _answered(answered_by, lambda a, _b: key_a(a), handler)

        def on_a(sample) -> None:
            joined = pairs.put_left(key_a(sample), sample)
            if joined:
                handler(*joined)

        def on_b(sample) -> None:
            joined = pairs.put_right(key_b(sample), sample)
            if joined:
                handler(*joined)

        self.subscribe(topic_a, on_a)
        self.subscribe(topic_b, on_b)

    def every(self, period: float, handler: Callable[[], None], *, wall: bool = False, counted: bool = True) -> None:
        """Run handler() every `period` seconds of the node's clock (of wall time if wall=True:
        only the owner of simulated time paces itself on the wall), in the node loop. counted=False:
        its late ticks are not the node's deadline misses (a fine housekeeping tick: on the wall a
        100 Hz timer wakes > 5 ms late ~9 % of the time on a VM, which is not a missed control step)."""
        if self.sim_time and not self.follows_clock and not wall:
            raise ValueError(f"{self.name}: a timer on simulated time needs blimp/clock (follows_clock=True)")
        holder: list = [None]  # the FixedRate, created at the first clock reading
        self._timers.append((period, handler, holder, self.wall if wall else self.clock, counted))

    def watch_alive(self, pattern: str, handler: Callable[[str, bool], None]) -> None:
        """handler(node, alive) in the node loop for each liveliness token matching `pattern`
        (absolute, e.g. blimp/v1/alive/*): alive=True when it appears (also for those already there),
        False when it goes (its node died or stopped; ~2 ms after a SIGKILL, a lease after a hang)."""

        def on_token(sample: zenoh.Sample) -> None:  # Zenoh thread
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            self.inject(lambda a: handler(*a), (name, sample.kind != zenoh.SampleKind.DELETE))

        self._liveliness_subs.append(self.session.liveliness().declare_subscriber(pattern, on_token, history=True))

    def inject(self, handler: Callable[[Any], None], value: Any) -> None:
        """From any thread (a socket or serial reader): run handler(value) in the node loop, in
        order with the samples, like a Zenoh input."""
        self._events.put((_CALL, (handler, value)))

    def trace(self, event: str, pose_seq: int) -> None:
        """Record that `event` happened now for the frame `pose_seq` (when tracing)."""
        if self.traces is not None:
            self.traces.append((elapsed(), event, pose_seq))

    def _trace_sample(self, key: str, sample: Any) -> None:
        frame = getattr(sample, "pose_seq", None)
        if frame is None:
            frame = getattr(sample, "state_seq", getattr(sample, "seq", -1))
        self.traces.append((elapsed(), key.rsplit("/", 1)[-1], frame))

    def on_close(self, release: Callable[[], None]) -> None:
        """Run release() when the node closes (before the session does)."""
        self._on_close.append(release)

    @property
    def deadline_misses(self) -> int:
        return self.extra_deadline_misses + sum(holder[0].misses for _, _, holder, _, counted in self._timers
                                                if counted and holder[0])

    # ------------------------------------------------------------ the loop

    def finish(self, exit_code: int = 0) -> None:
        """Ask the loop to end; the process exits with exit_code."""
        self.exit_code = exit_code
        self.stop_event.set()

    def announce(self) -> None:
        """Declare the liveliness token (once): the node is ready, its inputs and outputs declared."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self.key(topics.ALIVE, self.name))
            self._next_health = self.wall.now()
            if self.run_dir:  # what it declared, for `blimp graph` (rundir.write_graph)
                write_graph(self.run_dir, self.name, self.vehicle, self.declared())

    def declared(self) -> dict[str, list[str]]:
        """The keys of its outputs, inputs and answered requests (health and liveliness left out: every node has them)."""
        health = self.key(topics.HEALTH, self.name)
        return {"outputs": [p.key for p in self._publishers if p.key != health],
                "inputs": [i.key for i in self._inputs] + ([topics.CLOCK] if self.sim_time and self.follows_clock else []),
                "answers": list(self._answers)}

    def run(self) -> int:
        """Handle inputs and timers until stopped (SIGINT/SIGTERM or finish()); returns the exit code."""
        if threading.current_thread() is threading.main_thread():
            stop_on_signals(self.stop_event.set, self.name)
        self.announce()
        while not self.stop_event.is_set():
            self.poll(self.wait())
        return self.exit_code

    def wait(self) -> float:
        """Wall seconds the loop may wait for an event before its next timer or health is due."""
        return max(0.0, min(self._next_health - self.wall.now(), self._next_timer_wait(), 0.1))

    def poll(self, timeout: float) -> None:
        """One turn of the loop: wait up to `timeout` s for events, handle all that are queued, run
        due timers, publish health when due. A node with its own main loop (the simulator) calls it."""
        self.announce()
        try:
            event = self._events.get(timeout=timeout)
        except queue.Empty:
            event = None
        while event is not None and not self.stop_event.is_set():
            self._dispatch(*event)
            try:
                event = self._events.get_nowait()
            except queue.Empty:
                event = None
        self.housekeeping()

    def housekeeping(self) -> None:
        """Run the timers that are due, publish health when due (after the events of a turn)."""
        self._run_timers()
        if self.wall.now() >= self._next_health:
            self.publish_health()
            self._next_health += HEALTH_PERIOD

    def handle(self, event: tuple) -> None:
        """One event of this node, taken from a composed process's queue (apps/compose.py)."""
        self._dispatch(*event)

    def _next_timer_wait(self) -> float:
        """Wall seconds until the next wall-clock timer (simulated-time timers are woken by ticks)."""
        waits = [holder[0].next_deadline - clock.now() for _, _, holder, clock, _ in self._timers
                 if holder[0] is not None and isinstance(clock, WallClock)]
        return min(waits, default=0.1)

    def _run_timers(self) -> None:
        for period, handler, holder, clock, _ in self._timers:
            if isinstance(clock, SimClock) and not clock.started:
                continue
            now = clock.now()
            if holder[0] is None:
                holder[0] = FixedRate(period, now + period)
            schedule = holder[0]
            if schedule.due(now):
                schedule.tick(now)
                handler()

    def _dispatch(self, inp: Input | str, payload: Any) -> None:
        if inp is _TICK:  # simulated time moves in the loop, tick by tick, so timers see every step
            self.received[topics.CLOCK] += 1
            self.clock.advance(payload)
            self._run_timers()
            return
        if inp is _REJECT:  # a bad clock sample, found on a Zenoh thread
            self.reject(topics.CLOCK, payload)
            return
        if inp is _FOREIGN:
            key, tag = payload
            self.events["foreign_samples"] += 1
            self.reject(key, f"put by a node of another run ({tag[:40].decode(errors='replace')}; this run is "
                             f"{self.run_id}): two stacks on one network and namespace")
            return
        if inp is _QUERY:
            self._answer_health_query(payload)
            return
        if inp is _CALL:
            payload[0](payload[1])
            return
        if inp is _ASK:
            self._answer_request(*payload)
            return
        if inp.schema is None or isinstance(payload, inp.schema):  # raw, or a composed node's own sample
            sample: Any = payload
        else:
            try:
                sample = inp.schema.decode(payload)
            except DecodeError as err:
                self.reject(inp.key, str(err))
                return
        self.received[inp.key] += 1
        self._handled += 1
        if self.sim_time and not self.follows_clock:
            self.clock.advance(getattr(sample, "stamp", 0.0))  # the newest stamp handled is the time
        elif self.sim_time and not self._owns_time and not self.clock.started:
            self.events["inputs_before_clock"] += 1
            return
        inp.latest = sample
        inp.arrived = self.clock.now()
        if inp.queue is not None:
            inp.queue.append(sample)
        if inp.handler is not None:
            inp.handler(sample)

    def _answer_request(self, key: str, schema: type[Sample], handler: Callable, query: zenoh.Query) -> None:
        with query:  # dropped at the end: the asker learns that no more replies come from here
            try:
                if query.payload is None:
                    raise DecodeError(schema.__name__, "payload", "a request without a sample")
                sample = schema.decode(query.payload.to_bytes())
            except DecodeError as err:
                self.reject(key, str(err))
                query.reply_err(self._answer(False, f"refused: {err}").encode())
                return
            self.received[key] += 1
            self._handled += 1
            try:
                said = handler(sample)
            except Refused as err:
                self.reject(key, str(err))
                query.reply_err(self._answer(False, str(err)).encode())
                return
            if said is not None:
                query.reply(key, self._answer(True, said).encode())

    def _answer(self, accepted: bool, text: str) -> Answer:
        return Answer(seq=0, stamp=max(0.0, self.clock.now()), node=self.name, accepted=accepted, text=text[:512])

    def reject(self, key: str, reason: str) -> None:
        """Count a rejected input for `key` (and log it, rate-limited)."""
        self.rejected[key] += 1
        n = self.rejected[key]
        if n <= REJECT_LOG_FIRST or n % REJECT_LOG_EVERY == 0:
            self.log.warning("rejected sample #%d on %s: %s", n, key, reason)

    def _on_clock(self, sample: zenoh.Sample) -> None:  # Zenoh thread: decode (tiny), hand over
        if self._foreign(sample, topics.CLOCK):
            return
        try:
            tick = Clock.decode(sample.payload.to_bytes())
        except DecodeError as err:
            self._events.put((_REJECT, str(err)))
            return
        self._events.put((_TICK, tick.stamp))

    # ------------------------------------------------------------ health

    def health(self) -> Health:
        uptime = self.wall.now() - self._started_wall
        return Health(seq=self._health_pub.next_seq(), stamp=max(0.0, self.clock.now()), node=self.name,
                      pid=os.getpid(), clock=max(0.0, self.clock.now()), uptime=uptime,
                      rate_hz=self._handled / HEALTH_PERIOD, deadline_misses=self.deadline_misses,
                      received=dict(self.received), rejected=dict(self.rejected), events=dict(self.events))

    def publish_health(self) -> None:
        sample = self.health()
        self._handled = 0
        self._health_pub.put(sample)
        if self.run_dir:  # also kept in the run each second: a node killed (SIGKILL, a crash) leaves its figures
            write_health(self.run_dir, self.name, sample.to_map(), self.vehicle)

    def _on_health_query(self, query: zenoh.Query) -> None:  # Zenoh thread: the loop answers
        self._events.put((_QUERY, query))

    def _answer_health_query(self, query: zenoh.Query) -> None:
        with query:  # replies with the figures as of now, computed in the loop (no data race)
            query.reply(self.key(topics.HEALTH, self.name), self.health().encode())

    # ------------------------------------------------------------ shutdown

    def close(self) -> None:
        """Undeclare everything, flush the recording, close the session (idempotent)."""
        if self.session is None:
            return
        self.stop_event.set()
        for release in self._on_close:  # sockets, serial ports, reader threads
            release()
        run_dir = self.run_dir
        if run_dir:  # the last figures, for the run's summary
            write_health(run_dir, self.name, self.health().to_map(), self.vehicle)
            if self.traces is not None:
                path = Path(run_dir) / "trace" / f"{self.name}.{os.getpid()}.json"
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps({"node": self.name, "vehicle": self.vehicle, "events": self.traces}))
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        try:
            self.session.close()
        finally:
            self.session = None


def _answered(outputs: tuple[Publisher, ...], seq_of: Callable[..., int], handler: Callable) -> Callable:
    def handle(*inputs) -> None:
        answer_once(outputs, seq_of(*inputs), lambda: handler(*inputs))

    return handle


