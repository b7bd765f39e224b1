"""A node's outputs and inputs: `Publisher` (validates, encodes, numbers and publishes, and keeps its
answers to the last inputs), `Input` (the latest valid sample, a queue, a handler), `Pair` (two inputs
joined by the state they answer), and the lockstep's rule that an input re-sent is answered again with
what it was answered before, never handled twice (`answer_once`)."""

from __future__ import annotations

import queue
from collections import deque
from typing import Any, Callable

import zenoh

from blimp_core.base.messages import Sample


class Refused(Exception):
    """An operator's request a node will not carry out; the text is the reason, sent back as the answer."""


# Inputs a publisher keeps its answers to: a pipelined simulator ([sim] loop_delay) runs a few steps
# ahead of the chain, so the step it sends again may be one the stage has answered since
ANSWERS_KEPT = 16


def remember(answers: dict[int, Any], seq: int, answer: Any) -> None:
    """Keep `answer` as the one to input `seq`, among the last ANSWERS_KEPT inputs (the oldest forgotten)."""
    answers[seq] = answer
    if len(answers) > ANSWERS_KEPT:
        del answers[next(iter(answers))]


class Publisher:
    """A typed output: `put(sample)` validates, encodes and publishes."""

    def __init__(self, session: zenoh.Session, key: str, schema: type[Sample] | None, reliable: bool,
                 tracer: Callable[[str, Any], None] | None = None, log=None, run_tag: bytes | None = None):
        self.key = key
        # every put carries the run's id as its attachment (not in the payload: the sample logs and the
        # flights stay the same bytes), so a node of this run can tell and drop another run's samples
        self._tag = zenoh.ZBytes(run_tag) if run_tag else None
        self.log = log  # a rundir.SampleLog: every payload also written there
        self.tracer = tracer  # BLIMP_TRACE=1: (key, sample) after each put, for bench/pipeline_latency.py
        self.schema = schema
        congestion = zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP
        self._pub = session.declare_publisher(key, encoding="application/msgpack" if schema else None,
                                              congestion_control=congestion)
        self._composed = getattr(self._pub, "composed", False)  # a CompositeSession's (local_bus.py)
        self._seq = 0
        self.sent = 0
        self._answers: dict[int, bytes] = {}  # input seq -> the payload that answered it (the last few)
        self.answering: int | None = None  # the seq of the input being handled (answer_once)
        self.repeats = 0
        self.latest: bytes | None = None  # the last payload put, for a served output (Node.publisher)

    def next_seq(self) -> int:
        """A fresh sequence number for this output (0, 1, 2, ...)."""
        seq = self._seq
        self._seq += 1
        return seq

    def put(self, sample: Sample | bytes, answers: int | None = None) -> None:
        """Publish; `answers`: the seq of the input this sample answers (kept for repeat()); by default
        the input being handled when this output answers it (answer_once)."""
        answers = self.answering if answers is None else answers
        if self.schema is None:
            payload = bytes(sample)  # raw output (radio frame bytes)
        else:
            if not isinstance(sample, self.schema):
                raise TypeError(f"{self.key} publishes {self.schema.__name__}, not {type(sample).__name__}")
            payload = sample.encode()
        if self._composed:
            self._pub.put(payload, sample, attachment=self._tag)  # the process's own nodes take the sample itself
        else:
            self._pub.put(payload, attachment=self._tag)
        self.sent += 1
        self.latest = payload
        if answers is not None:
            remember(self._answers, answers, payload)
        if self.log is not None:
            self.log.write(payload)
        if self.tracer is not None:
            self.tracer(self.key, sample)

    def repeat(self, answers: int) -> bool:
        """An input already answered, again (the simulator re-sent a step nobody answered: somewhere
        down the chain a subscription was not yet routed): publish the same answer again, unlogged,
        and say so; the stage must not step twice on one input. False for an input it has not answered
        (or not among its last ANSWERS_KEPT)."""
        payload = self._answers.get(answers)
        if payload is None:
            return False
        self._pub.put(payload, attachment=self._tag)
        self.repeats += 1
        return True

    @property
    def matching(self) -> bool:
        """True when at least one subscriber matches this output."""
        return self._pub.matching_status.matching

    def undeclare(self) -> None:
        self._pub.undeclare()


class TaggedQueue:
    """A composed node's event queue: the process's one queue, each event with the node it is for."""

    def __init__(self, shared: queue.SimpleQueue, node: "Node"):
        self._shared, self._node = shared, node

    def put(self, event: tuple) -> None:
        self._shared.put((self._node, event))


def answer_once(outputs: tuple[Publisher, ...], seq: int, handle: Callable[[], None]) -> None:
    """Handle the input `seq` once. Re-sent (lockstep: the simulator sent a step again that nobody
    answered), each output publishes its answer to it again and the node does not step twice on one
    input; fresh, handle() runs and what each output puts is kept as its answer to `seq`."""
    if sum(out.repeat(seq) for out in outputs):  # every output's answer again, not only the first's
        return
    for out in outputs:
        out.answering = seq
    try:
        handle()
    finally:
        for out in outputs:
            out.answering = None


class Input:
    """A typed input. Holds the latest valid sample (and when it arrived, on the node's clock),
    optionally a bounded queue of valid samples, and an optional handler run in the node loop."""

    def __init__(self, key: str, schema: type[Sample] | None, handler: Callable | None, queue_len: int):
        self.key = key
        self.schema = schema
        self.handler = handler
        self.latest: Any = None
        self.arrived: float | None = None
        self.queue: deque | None = deque(maxlen=queue_len) if queue_len else None
        self.subscriber = None

    def age(self, now: float) -> float:
        """Seconds since the latest valid sample arrived (inf if none yet)."""
        return float("inf") if self.arrived is None else now - self.arrived

    def drain(self) -> list:
        items = list(self.queue or ())
        if self.queue is not None:
            self.queue.clear()
        return items


class Pair:
    """Joins two inputs by a key (the state seq a sample answers): put_left/put_right return the pair
    once both halves of one key are in. Bounded: keys older than the newest `keep` are forgotten."""

    def __init__(self, keep: int = 64):
        self.keep = keep
        self.left: dict[int, Any] = {}
        self.right: dict[int, Any] = {}

    def _put(self, mine: dict, other: dict, key: int, value: Any, left: bool):
        if key in other:
            partner = other.pop(key)
            return (value, partner) if left else (partner, value)
        mine[key] = value
        for book in (mine, other):
            while len(book) > self.keep:
                del book[min(book)]
        return None

    def put_left(self, key: int, value: Any):
        return self._put(self.left, self.right, key, value, True)

    def put_right(self, key: int, value: Any):
        return self._put(self.right, self.left, key, value, False)
