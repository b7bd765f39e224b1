"""An in-process stand-in for a Zenoh session: the part of zenoh.Session a Node uses (publishers,
subscribers, queryables, liveliness), delivered by plain calls within one process.

What it is for: running a node's own code (its `build`, the bus's numbering, pairing, answering and
counting) in milliseconds without a router or a thread, as `NodeHarness` does for the unit tests of
every node's glue. It is not a transport: nothing leaves the process, and a put calls each matching
subscriber at once, in the putting thread (a Node's subscriber only queues the sample for its loop).

Key expressions match as Zenoh's do for the keys of this project: chunks split at '/', '*' is one
chunk, '**' any number of them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import zenoh


def matches(expr: str, key: str) -> bool:
    """True when the key expression `expr` (with * and **) matches the key `key` (or another expression)."""
    return _match(expr.split("/"), key.split("/"))


def _match(e: list[str], k: list[str]) -> bool:
    if not e:
        return not k
    if e[0] == "**":
        return any(_match(e[1:], k[i:]) for i in range(len(k) + 1))
    if not k:
        return False
    return (e[0] == "*" or k[0] == "*" or e[0] == k[0]) and _match(e[1:], k[1:])


@dataclass
class Payload:
    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class LocalSample:
    key_expr: str
    payload: Payload
    kind: Any = field(default_factory=lambda: zenoh.SampleKind.PUT)
    sample: Any = None  # the decoded sample, when its publisher is in this process (CompositeSession)
    attachment: Any = None  # none: a sample of this process is of its run


@dataclass
class LocalReply:
    ok: LocalSample | None = None
    err: Payload | None = None


@dataclass
class LocalQuery:
    """A query as a queryable gets it: its key, its payload, reply / reply_err, and `with` to end it."""

    key_expr: str
    payload: Payload | None
    replies: list[LocalReply] = field(default_factory=list)

    def reply(self, key: str, data: bytes) -> None:
        self.replies.append(LocalReply(ok=LocalSample(key, Payload(bytes(data)))))

    def reply_err(self, data: bytes) -> None:
        self.replies.append(LocalReply(err=Payload(bytes(data))))

    def __enter__(self) -> "LocalQuery":
        return self

    def __exit__(self, *exc) -> None:
        return None


class _Declared:
    def __init__(self, hub: "LocalHub", table: list, entry: Any):
        self._hub, self._table, self._entry = hub, table, entry

    def undeclare(self) -> None:
        if self._entry in self._table:
            self._table.remove(self._entry)
            self._hub.changed()


class _MatchingStatus:
    def __init__(self, matching: bool):
        self.matching = matching


class LocalPublisher(_Declared):
    composed = True  # put(data, sample): the subscribers take the sample itself, as a composed process's do

    def __init__(self, hub: "LocalHub", key: str):
        super().__init__(hub, [], None)
        self.key = key

    def put(self, data: bytes, sample: Any = None, attachment: Any = None) -> None:
        self._hub.put(self.key, bytes(data), sample)

    @property
    def matching_status(self) -> _MatchingStatus:
        return _MatchingStatus(any(matches(expr, self.key) for expr, _ in self._hub.subscribers))


class LocalLiveliness:
    def __init__(self, hub: "LocalHub"):
        self._hub = hub

    def declare_token(self, key: str) -> _Declared:
        self._hub.tokens.append(key)
        for expr, callback in list(self._hub.token_watchers):
            if matches(expr, key):
                callback(LocalSample(key, Payload(b"")))
        return _Token(self._hub, key)

    def declare_subscriber(self, expr: str, callback: Callable, history: bool = False) -> _Declared:
        entry = (expr, callback)
        self._hub.token_watchers.append(entry)
        if history:
            for key in list(self._hub.tokens):
                if matches(expr, key):
                    callback(LocalSample(key, Payload(b"")))
        return _Declared(self._hub, self._hub.token_watchers, entry)

    def get(self, expr: str, timeout: float = 0.0) -> list[LocalReply]:
        return [LocalReply(ok=LocalSample(key, Payload(b""))) for key in self._hub.tokens if matches(expr, key)]


class _Token(_Declared):
    def __init__(self, hub: "LocalHub", key: str):
        super().__init__(hub, hub.tokens, key)

    def undeclare(self) -> None:
        if self._entry in self._hub.tokens:
            self._hub.tokens.remove(self._entry)
            for expr, callback in list(self._hub.token_watchers):
                if matches(expr, self._entry):
                    callback(LocalSample(self._entry, Payload(b""), zenoh.SampleKind.DELETE))


class LocalHub:
    """What every LocalSession of one process shares: the declared subscribers, queryables, tokens."""

    def __init__(self):
        self.subscribers: list[tuple[str, Callable]] = []
        self.queryables: list[tuple[str, Callable]] = []
        self.tokens: list[str] = []
        self.token_watchers: list[tuple[str, Callable]] = []
        self._routes: dict[str, list[Callable]] = {}  # key -> the callbacks of its subscribers (as declared now)

    def subscribe(self, expr: str, callback: Callable) -> tuple[str, Callable]:
        entry = (expr, callback)
        self.subscribers.append(entry)
        self.changed()
        return entry

    def changed(self) -> None:
        """A subscriber came or went: the routes are worked out again."""
        self._routes.clear()

    def put(self, key: str, data: bytes, sample: Any = None) -> None:
        route = self._routes.get(key)
        if route is None:
            route = self._routes[key] = [callback for expr, callback in self.subscribers if matches(expr, key)]
        for callback in route:
            callback(LocalSample(key, Payload(data), sample=sample))

    def get(self, key: str, payload: bytes | None = None) -> list[LocalReply]:
        """Ask every matching queryable; its replies once it has handled the query (a Node's queryable
        hands the query to its loop: poll the node before reading them)."""
        query = LocalQuery(key, Payload(payload) if payload is not None else None)
        for expr, callback in list(self.queryables):
            if matches(expr, key):
                callback(query)
        return query.replies

    def session(self, admit: Callable[[str, bytes], bool] | None = None) -> "LocalSession":
        return LocalSession(self, admit)


class LocalSession:
    """The zenoh.Session calls of blimp_core/bus/node.py, on a LocalHub. admit(key, payload): False keeps a
    sample from this session's subscribers (a replay starts a node where its process began)."""

    def __init__(self, hub: LocalHub, admit: Callable[[str, bytes], bool] | None = None):
        self.hub = hub
        self.admit = admit

    def declare_publisher(self, key: str, encoding: Any = None, congestion_control: Any = None) -> LocalPublisher:
        return LocalPublisher(self.hub, key)

    def declare_subscriber(self, key: str, callback: Callable) -> _Declared:
        if self.admit is not None:
            admit, given = self.admit, callback

            def callback(sample) -> None:
                if admit(str(sample.key_expr), sample.payload.to_bytes()):
                    given(sample)
        return _Declared(self.hub, self.hub.subscribers, self.hub.subscribe(key, callback))

    def declare_queryable(self, key: str, callback: Callable) -> _Declared:
        entry = (key, callback)
        self.hub.queryables.append(entry)
        return _Declared(self.hub, self.hub.queryables, entry)

    def liveliness(self) -> LocalLiveliness:
        return LocalLiveliness(self.hub)

    def put(self, key: str, data: bytes) -> None:
        self.hub.put(key, bytes(data))

    def close(self) -> None:
        return None


class _CompositePublisher:
    composed = True  # put(data, sample): the process's own nodes take the sample itself, not its bytes

    def __init__(self, remote: Any, hub: LocalHub, key: str):
        self._remote, self._hub, self.key = remote, hub, key

    def put(self, data: bytes, sample: Any = None, attachment: Any = None) -> None:
        self._hub.put(self.key, bytes(data), sample)  # the process's own nodes, in this thread
        self._remote.put(data, attachment=attachment)  # everyone else, with the run's tag

    @property
    def matching_status(self) -> Any:
        return self._remote.matching_status

    def undeclare(self) -> None:
        self._remote.undeclare()


class _Both:
    def __init__(self, *declared: Any):
        self._declared = declared

    def undeclare(self) -> None:
        for d in self._declared:
            d.undeclare()


class CompositeSession:
    """The one Zenoh session of a composed process (apps/compose.py), shared by its nodes, with their
    samples to each other delivered in-process: a publisher puts on this process's hub (its nodes'
    subscribers, at once, in the putting thread) and on Zenoh for the other processes only (allowed
    destination REMOTE, so Zenoh does not hand the same sample to this session's subscribers again);
    a subscriber takes both. Queryables and liveliness are Zenoh's, as for a node of its own."""

    def __init__(self, session: zenoh.Session):
        self.zenoh = session
        self.hub = LocalHub()
        self._local = LocalSession(self.hub)

    def declare_publisher(self, key: str, **options: Any) -> _CompositePublisher:
        remote = self.zenoh.declare_publisher(key, allowed_destination=zenoh.Locality.REMOTE, **options)
        return _CompositePublisher(remote, self.hub, key)

    def declare_subscriber(self, key: str, callback: Callable) -> _Both:
        return _Both(self.zenoh.declare_subscriber(key, callback), self._local.declare_subscriber(key, callback))

    def declare_queryable(self, key: str, callback: Callable) -> Any:
        return self.zenoh.declare_queryable(key, callback)

    def liveliness(self) -> Any:
        return self.zenoh.liveliness()

    def close(self) -> None:
        return None  # the composed process closes the Zenoh session once, after every node
