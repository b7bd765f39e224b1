"""The operator's way into a running stack, kept open for as long as the stack runs.

A Zenoh router admits new sessions one handshake at a time behind a 100 ms pause per failed one
(eclipse-zenoh/zenoh#2685; measured here: 300 idle TCP connections to the TLS port, re-opened as the
router drops them, keep any new client out for good, and no `transport/unicast/accept_*` or
`tls_handshake_timeout_ms` setting changes that). Sessions already open are not affected. So each
launcher opens the operator's session when the stack starts and serves it on a local Unix socket;
the `blimp` CLI (mission, fault, status) goes through that socket when there is one on this machine,
and opens a session of its own only when there is none (a machine with no launcher of the stack).

Both ends prove the other. The socket is in this user's runtime folder (apps/cli/runs.py: a folder only
this user may enter, 0700, under a name another user cannot foresee or make first) and is itself 0600:
the same bar as the operator's private key. Before connecting, the client checks the folder (a real
folder, this user's, 0700) and the socket (a socket, this user's), and after, with SO_PEERCRED, that the
process serving it runs as this user; the launcher answers only a peer of its own uid or root. A folder
or socket that fails is refused with UnsafeFolder naming it (the CLI exits 2 saying how to mend it), not
used and not passed over for another way in. One request per connection, one JSON line each way:
    {"op": "put", "key": K, "payload": BASE64}                 -> {"ok": true}
    {"op": "get", "key": K, "timeout": S, "liveliness": false, "payload": BASE64 | null}
        -> {"ok": true, "replies": [[key, BASE64 | null, ERROR | null], ...]}
"""

from __future__ import annotations

import base64
import hashlib
import json
import logging
import os
import socket
import stat
import struct
import threading
from pathlib import Path
from typing import Any

import zenoh

from apps.cli.runs import UnsafeFolder, runtime_folder
from blimp_core.bus.session import open_session, zenoh_message
from blimp_core.bus.certificates import problems
from blimp_core.base.config import ConfigError, Deployment

log = logging.getLogger("blimp.operator")
REQUEST_LIMIT = 4 << 20  # bytes of one request (a mission file is a few KB)


class NoStack(RuntimeError):
    """Nothing answers: no launcher socket here and no router at the deployment's endpoints."""


def socket_name(deployment: Deployment) -> str:
    """The operator socket's name in the runtime folder: one per deployment name, namespace and router
    endpoints, so two stacks (two test runs) never share one."""
    z = deployment["zenoh"]
    ident = hashlib.sha256(json.dumps([deployment.name, z["namespace"], z["connect"]]).encode()).hexdigest()[:16]
    return f"op-{ident}.sock"  # short: a Unix socket path has 107 bytes at most


def socket_path(deployment: Deployment) -> Path:
    """Where this machine's launcher of `deployment` serves the operator (UnsafeFolder when this user's
    runtime folder is not private)."""
    return runtime_folder() / socket_name(deployment)


def peer_uid(conn: socket.socket) -> int:
    """The uid of the process at the other end of a connected Unix socket (SO_PEERCRED: pid, uid, gid)."""
    _, uid, _ = struct.unpack("3i", conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i")))
    return uid


def trusted_socket(path: Path) -> bool:
    """Whether `path` is there to connect to: False when absent; True when it is a socket of this user's;
    UnsafeFolder when something else is there (a file, a link, another user's socket)."""
    try:
        info = path.lstat()
    except FileNotFoundError:
        return False
    if not stat.S_ISSOCK(info.st_mode) or info.st_uid != os.getuid():
        raise UnsafeFolder(f"{path} is not a socket of this user's (owner uid {info.st_uid}, mode "
                           f"{stat.S_IMODE(info.st_mode):o}): not used; remove it, and see who made it")
    return True


# ------------------------------------------------------------------ the launcher's side


class OperatorServer:
    """The operator's session, opened once, served on the deployment's socket (a thread per request)."""

    def __init__(self, deployment: Deployment, session: zenoh.Session):
        self.session = session
        self.path = socket_path(deployment)  # in the checked runtime folder (UnsafeFolder otherwise)
        self.refused = 0  # connections of another user, not answered
        if trusted_socket(self.path):
            _remove_if_stale(self.path)
        self.listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        old = os.umask(0o177)
        try:
            self.listener.bind(str(self.path))
        finally:
            os.umask(old)
        self.listener.listen(16)
        self.thread = threading.Thread(target=self._accept, daemon=True, name="operator-socket")
        self.thread.start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.listener.accept()
            except OSError:
                return  # closed
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        with conn:
            uid = peer_uid(conn)
            if uid not in (os.getuid(), 0):
                self.refused += 1
                log.warning("operator socket: a connection of uid %d refused (only uid %d or root is answered)",
                            uid, os.getuid())
                return
            try:
                line = _read_line(conn)
                if not line:  # a client's probe: is anyone serving?
                    return
                request = json.loads(line)
                conn.sendall(json.dumps(self.answer(request)).encode() + b"\n")
            except (OSError, ValueError) as err:
                log.warning("operator socket: bad request (%s)", err)
                try:
                    conn.sendall(json.dumps({"ok": False, "error": str(err)}).encode() + b"\n")
                except OSError:
                    pass

    def answer(self, request: dict[str, Any]) -> dict[str, Any]:
        op, key = request.get("op"), request.get("key")
        if not isinstance(key, str):
            raise ValueError("a request needs a key (string)")
        if op == "put":
            self.session.put(key, base64.b64decode(request["payload"]))
            return {"ok": True}
        if op == "get":
            payload = request.get("payload")
            replies = query(self.session, key, float(request.get("timeout", 1.0)), bool(request.get("liveliness")),
                            None if payload is None else base64.b64decode(payload))
            return {"ok": True, "replies": [[r.key, None if r.payload is None else _b64(r.payload),
                                             None if r.error is None else _b64(r.error)] for r in replies]}
        raise ValueError(f"op {op!r} is not put or get")

    def close(self) -> None:
        self.listener.close()
        try:
            self.path.unlink()
        except OSError:
            pass


def _remove_if_stale(path: Path) -> None:
    """A socket file no one listens on (a launcher killed by SIGKILL) is removed; a live one is an error."""
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(str(path))
    except OSError:
        path.unlink()
        return
    finally:
        probe.close()
    raise FileExistsError(f"another launcher of this deployment already serves {path}; stop it first")


def _read_line(conn: socket.socket) -> bytes:
    data = b""
    while not data.endswith(b"\n"):
        chunk = conn.recv(65536)
        if not chunk:
            break
        data += chunk
        if len(data) > REQUEST_LIMIT:
            raise ValueError(f"request longer than {REQUEST_LIMIT} bytes")
    return data


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


# ------------------------------------------------------------------ the CLI's side


class Reply:
    """One answer to a get: its key and payload, or the error payload the answering side gave."""

    def __init__(self, key: str | None, payload: bytes | None, error: bytes | None):
        self.key, self.payload, self.error = key, payload, error


def query(session: zenoh.Session, key: str, timeout: float, liveliness: bool,
          payload: bytes | None = None) -> list[Reply]:
    """A get (of liveliness tokens, or of queryables, with a request's sample) on `session`, its answers
    as Replies: every queryable's, each reply kept (two nodes answer an estop on the same key)."""
    if liveliness:
        replies = session.liveliness().get(key, timeout=timeout)
    else:
        replies = session.get(key, timeout=timeout, payload=payload, target=zenoh.QueryTarget.ALL,
                              consolidation=zenoh.ConsolidationMode.NONE)
    out = []
    for reply in replies:
        if reply.ok is not None:
            out.append(Reply(str(reply.ok.key_expr), reply.ok.payload.to_bytes(), None))
        else:
            out.append(Reply(None, None, reply.err.payload.to_bytes()))
    return out


class OperatorLink:
    """put/get into the running stack, through the launcher's socket or else a session of our own
    (NoStack when nothing answers, ConfigError when our own certificate is not good)."""

    def __init__(self, deployment: Deployment):
        self.path = socket_path(deployment)  # the folder checked (UnsafeFolder)
        self.session: zenoh.Session | None = None
        self.via = "launcher socket"
        if not self._socket_answers():
            self.via = "own session"
            z = deployment["zenoh"]
            bad = problems(deployment, ["operator"])
            if bad:  # said as what it is, not as "no router" (the router would refuse the handshake)
                raise ConfigError("; ".join(bad))
            try:
                self.session = open_session(z, mode="client")  # ConfigError: a rogue router, named
            except zenoh.ZError as err:
                raise NoStack(f"no launcher of {deployment.name!r} on this machine and no Zenoh router answers at "
                              f"{', '.join(z['connect'])} ({zenoh_message(err)}); is a deployment running? start one with: "
                              f"blimp launch --config {deployment.path}") from None

    def _socket_answers(self) -> bool:
        if not trusted_socket(self.path):
            return False
        try:
            with self._connect(5.0):
                return True
        except (ConnectionRefusedError, FileNotFoundError):  # a killed launcher's, or just removed: nobody serves it
            return False

    def _connect(self, timeout: float) -> socket.socket:
        """A connection to the launcher's socket, its serving process proven to be of this user."""
        trusted_socket(self.path)
        conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            conn.settimeout(timeout)
            conn.connect(str(self.path))
            uid = peer_uid(conn)
        except BaseException:
            conn.close()
            raise
        if uid != os.getuid():
            conn.close()
            raise UnsafeFolder(f"{self.path} is served by a process of uid {uid}, not this user's ({os.getuid()}): "
                               "not used; stop that process and remove the socket")
        return conn

    def _ask(self, request: dict[str, Any], timeout: float) -> dict[str, Any]:
        with self._connect(timeout + 5.0) as conn:
            conn.sendall(json.dumps(request).encode() + b"\n")
            answer = json.loads(_read_line(conn) or b"{}")
        if not answer.get("ok"):
            raise NoStack(f"the launcher's operator socket {self.path} refused the request: {answer.get('error')}")
        return answer

    def put(self, key: str, payload: bytes) -> None:
        if self.session is not None:
            self.session.put(key, payload)
            return
        self._ask({"op": "put", "key": key, "payload": _b64(payload)}, 1.0)

    def get(self, key: str, timeout: float = 1.0, liveliness: bool = False, payload: bytes | None = None) -> list[Reply]:
        if self.session is not None:
            return query(self.session, key, timeout, liveliness, payload)
        answer = self._ask({"op": "get", "key": key, "timeout": timeout, "liveliness": liveliness,
                            "payload": None if payload is None else _b64(payload)}, timeout)
        return [Reply(k, None if p is None else base64.b64decode(p), None if e is None else base64.b64decode(e))
                for k, p, e in answer["replies"]]

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None

    def __enter__(self) -> OperatorLink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
