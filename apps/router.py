"""The Zenoh router of a deployment: every node connects here (Zenoh's wheel runs in router mode;
no zenohd binary is packaged). Peers learn each other through it and then talk directly.

It also counts what an attacker leaves in Zenoh's own log: Zenoh writes its
warnings to this process's stdout, which is read here line by line (and passed on to the log as they
are). A refused TLS link (no certificate, another CA's, garbage, or a connection held idle until the
handshake times out) is `tls_refused`; more than FLOOD_REFUSALS of them in FLOOD_WINDOW s is a
`connection_flood`, logged once per window. A session whose certificate is of the CA but whose
common name the ACL does not know opens with no rights: `unknown_identity`, logged with the name.
The counts are the router's health (blimp status, the
run's health/router.<pid>.json, the report). ACL denials Zenoh 1.10 logs only at trace level, beside
every message it allows: they are not counted here (tests/test_access_control.py shows them refused)."""

from __future__ import annotations

import logging
import os
import re
import sys
import threading
from collections import Counter, deque

import zenoh

from blimp_core.base import config as configmod
from blimp_core.base import topics
from blimp_core.bus.session import open_router
from blimp_core.bus.process import process_arguments
from blimp_core.bus.certificates import problems
from blimp_core.base.messages import Health
from blimp_core.bus import rundir
from blimp_core.bus.rundir import write_health
from blimp_core.bus.stopping import end_process, stop_on_signals
from blimp_core.base.timing import elapsed

log = logging.getLogger("blimp.router")
FLOOD_WINDOW = 10.0  # s
FLOOD_REFUSALS = 20  # refused TLS links in one window that make it a flood
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_TLS_REFUSED = re.compile(r"zenoh_link_tls::unicast: (.*)\. Hint: increase the system open file limit")
_TLS_ACCEPTED = re.compile(r"zenoh_link_tls::unicast: Accepted TLS connection on \S+ (\S+)\. Common Name: (.*)\.$")
_NO_SUBJECT = re.compile(r"access_control: (\S+) did not match any configured ACL subject")
# Zenoh's log as this router reads it: warnings, and the two lines that name a session's identity and
# say when the ACL knows none of it (a certificate of the right CA with a name the ACL does not know)
ZENOH_LOG = "warn,zenoh_link_tls::unicast=debug,zenoh::net::routing::interceptor::access_control=info"


class ZenohLog:
    """Zenoh's log lines (this process's stdout), counted and passed on."""

    def __init__(self):
        self.counts: Counter = Counter()
        self.recent: deque = deque()
        self.flood_said = -1e9
        self.last_name = "?"  # the common name of the TLS session accepted last
        self.lock = threading.Lock()
        read, write = os.pipe()
        self.out = os.dup(1)
        os.dup2(write, 1)
        os.close(write)
        self.read = read
        threading.Thread(target=self._pump, daemon=True, name="zenoh-log").start()

    def _pump(self) -> None:
        rest = b""
        while chunk := os.read(self.read, 65536):
            os.write(self.out, chunk)
            *lines, rest = (rest + chunk).split(b"\n")
            for line in lines:
                self.take(_ANSI.sub("", line.decode(errors="replace")), elapsed())

    def take(self, line: str, now: float) -> None:
        accepted = _TLS_ACCEPTED.search(line)
        if accepted:
            self.last_name = accepted.group(2)
            return
        if _NO_SUBJECT.search(line):  # logged as the session opens, after its link was accepted
            with self.lock:
                self.counts["unknown_identity"] += 1
            log.warning("a session of an identity the access control does not know (common name %r) opened with "
                        "no rights: its certificate is of this deployment's CA", self.last_name)
            return
        found = _TLS_REFUSED.search(line)
        if not found:
            return
        with self.lock:
            self.counts["tls_refused"] += 1
            self.recent.append(now)
            while self.recent and self.recent[0] < now - FLOOD_WINDOW:
                self.recent.popleft()
            if len(self.recent) > FLOOD_REFUSALS and now - self.flood_said > FLOOD_WINDOW:
                self.flood_said = now
                self.counts["connection_flood"] += 1
                log.warning("connection flood: %d TLS links refused in %.0f s (the last: %s); sessions already "
                            "open are not affected, new ones may be kept out (eclipse-zenoh/zenoh#2685)",
                            len(self.recent), FLOOD_WINDOW, found.group(1))

    def events(self) -> dict:
        with self.lock:
            return dict(self.counts)


def main(argv: list[str] | None = None) -> None:
    args, deployment = process_arguments("router", argv, process="router")
    bad = problems(deployment, ["router"])
    if bad:  # Zenoh would listen anyway, and refuse every node
        print("\n".join(f"error: {line}" for line in bad), file=sys.stderr)
        sys.exit(2)
    listen = deployment["router"]["listen"] or deployment["zenoh"]["connect"]
    stop = threading.Event()
    stop_on_signals(stop.set, args.process)
    zenoh_log = ZenohLog()
    zenoh.init_log_from_env_or(ZENOH_LOG)
    try:
        session = open_router(deployment["zenoh"], listen, deployment["router"]["acl"])
    except configmod.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    started = elapsed()
    seq = [0]

    def health() -> Health:
        seq[0] += 1
        return Health(seq=seq[0], stamp=0.0, node=args.process, pid=os.getpid(), clock=0.0,
                      uptime=elapsed() - started, rate_hz=0.0, deadline_misses=0, received={}, rejected={},
                      events=zenoh_log.events())

    namespace = deployment["zenoh"]["namespace"]
    key = (f"{namespace}/" if namespace else "") + topics.key("-", topics.HEALTH, args.process)  # as the nodes see it
    queryable = session.declare_queryable(key, lambda query: query.reply(key, health().encode()))
    log.info("router listening on %s%s", ", ".join(listen),
             f", access control {deployment['router']['acl']}" if deployment["router"]["acl"] else "")
    try:
        while not stop.wait(0.5):  # a timeout keeps signal delivery prompt
            pass
    finally:
        run_dir = rundir.current()
        if run_dir:
            write_health(run_dir, args.process, health().to_map(), "-")
        queryable.undeclare()
        session.close()
    end_process(0)


if __name__ == "__main__":
    main()
