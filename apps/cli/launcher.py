"""The launcher: starts a deployment's processes, watches them, restarts them, stops them in order.

Each process of [processes] runs as its own OS process, `python -m apps.<app> --config F --process
NAME [--set ...]`, in the order of the file (so the router comes first), with the run directory
and the recording id in its environment. Its output is prefixed with its name on the terminal and
saved in <run>/logs/<name>.log. A process that dies is restarted after a doubling backoff, up to
[launcher] max_restarts (the count resets after stable_after seconds of running); a required
process that fails for good stops the deployment with a non-zero exit. When a `main` process
exits 0, the deployment has done its job and stops. SIGINT/SIGTERM stop every node at once, then
the router (SIGTERM, then SIGKILL after stop_timeout). Children get PR_SET_PDEATHSIG, so even a
SIGKILLed launcher leaves no process behind.

The launcher answers queries on blimp/launcher/<deployment>/<process> with a ProcessStatus each,
which `blimp status` shows beside the nodes' liveliness and health. A query on
blimp/launcher/<deployment>/kill/<process> SIGKILLs that process (fault injection: `blimp fault kill`);
it is then restarted like any process that died. The ACL of deploy/zenoh/ gives that key to operators.
Each launcher also keeps the operator's session open and serves it on a local socket for the `blimp`
CLI (apps/cli/operator_link.py), so an estop needs no new connection to the router.
"""

from __future__ import annotations

import ctypes
import json
import logging
import os
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Callable

import zenoh

from apps.cli import ports
from apps.cli.operator_link import OperatorServer
from apps.cli.runs import Registration, UnsafeFolder, new_run_id, runtime_folder
from blimp_core.base import topics
from blimp_core.bus import recording, rundir
from blimp_core.bus.session import ROUTER_WAIT, open_session, zenoh_message
from blimp_core.base.config import Deployment
from blimp_core.base.messages import ProcessStatus
from blimp_core.base.timing import WallClock, calendar_stamp

log = logging.getLogger("blimp.launcher")
POLL = 0.05  # s between checks of the children (a blocking wait on the stop event, not a spin)
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


@dataclass
class Child:
    name: str
    spec: dict
    state: str = "starting"
    popen: subprocess.Popen | None = None
    restarts: int = 0  # restarts since the last stable run
    total_restarts: int = 0
    started_at: float = 0.0
    next_start: float = 0.0
    exit_code: int | None = None
    reader: threading.Thread | None = None
    log_file: IO | None = field(default=None, repr=False)


def new_run_dir(deployment: Deployment, out: str | None) -> Path:
    if out:
        run_dir = Path(out)
    else:
        base = Path(deployment["deployment"]["run_root"]) / f"{calendar_stamp()}-{deployment.name}"
        run_dir, n = base, 1
        while run_dir.exists():
            n += 1
            run_dir = base.with_name(f"{base.name}-{n}")
    (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    return run_dir


class Launcher:
    def __init__(self, deployment: Deployment, run_dir: Path, echo_logs: bool = True,
                 run_id: str | None = None, quiet: bool = False, host: str | None = None,
                 on_router: Callable[[], None] | None = None, command: str = "launch"):
        self.command = command  # what started it (launch.json: blimp sim and experiment write a summary)
        self.interrupted: str | None = None  # the signal that stopped the run (SIGINT: Ctrl-C), if one did
        self.quiet = quiet  # only failures on the terminal (blimp sim prints its own progress)
        self.on_router = on_router  # called once the first process's router answers (apps/cli/ports.py's lock)
        self.deployment = deployment
        self.run_dir = run_dir
        self.echo_logs = echo_logs
        self.run_id = run_id or new_run_id(deployment)  # also the Rerun recording's id, and its namespace's (apps/cli/runs.py)
        self.cfg = deployment["launcher"]
        self.clock = WallClock()
        self.stop_event = threading.Event()
        # a deployment over several machines: one launcher per machine, each starting its own processes
        self.children = [Child(name, spec) for name, spec in deployment.started().items()
                         if host is None or spec["host"] == host]
        if not self.children:
            hosts = sorted({p["host"] for p in deployment.started().values()})
            raise ValueError(f"{deployment.path}: no process on host {host!r} (hosts: {', '.join(map(repr, hosts))})")
        self.exit_code = 0
        self._print_lock = threading.Lock()
        self._session: zenoh.Session | None = None
        self._queryables: list = []
        self._operator: OperatorServer | None = None
        self._operator_session: zenoh.Session | None = None
        self._registration: Registration | None = None
        self._seq = 0

    # ------------------------------------------------------------ children

    def _command(self, child: Child) -> list[str]:
        cmd = [sys.executable, "-u", "-m", f"apps.{child.spec['app']}", "--config", str(self.deployment.path),
               "--process", child.name]
        for override in self.deployment.overrides:
            cmd += ["--set", override]
        return cmd + list(child.spec["args"])

    def _spawn(self, child: Child) -> None:
        env = dict(os.environ)
        env[rundir.ENV_RUN_DIR] = str(self.run_dir.resolve())
        env[recording.ENV_RECORDING_ID] = self.run_id
        env[rundir.ENV_RUN_ID] = self.run_id  # the tag of every sample its nodes put
        env["PYTHONUNBUFFERED"] = "1"
        env[rundir.ENV_RESTARTS] = str(child.total_restarts)  # > 0: a restart; the sequencer then resumes its mission
        if child.log_file is None:
            child.log_file = open(self.run_dir / "logs" / f"{child.name}.log", "a", buffering=1)
        child.popen = subprocess.Popen(self._command(child), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL, env=env, text=True, errors="replace",
                                       preexec_fn=_die_with_parent)
        child.state = "running"
        child.started_at = self.clock.now()
        child.exit_code = None
        child.reader = threading.Thread(target=self._pump, args=(child, child.popen), daemon=True)
        child.reader.start()
        self._say(f"started {child.name} (pid {child.popen.pid})")

    def _pump(self, child: Child, popen: subprocess.Popen) -> None:
        for line in popen.stdout:
            child.log_file.write(line)
            if self.echo_logs:
                with self._print_lock:
                    sys.stdout.write(f"{child.name:>12} | {line}")
                    sys.stdout.flush()

    def _say(self, text: str, important: bool = False) -> None:
        log.info(text)
        if self.quiet and not important:
            return
        with self._print_lock:
            print(f"{'launcher':>12} | {text}", flush=True)

    def _on_exit(self, child: Child, code: int) -> None:
        child.exit_code = code
        if child.reader is not None:
            child.reader.join(timeout=1.0)
        if code == 0 and child.spec["main"]:
            child.state = "exited"
            self._say(f"{child.name} finished: stopping the deployment")
            self.stop_event.set()
            return
        if code == 0:
            child.state = "exited"
            self._say(f"{child.name} exited (0)")
            return
        how = f"signal {-code}" if code < 0 else f"code {code}"
        if self.clock.now() - child.started_at >= self.cfg["stable_after"]:
            child.restarts = 0
        if child.spec["restart"] and child.restarts < self.cfg["max_restarts"]:
            delay = min(self.cfg["backoff_initial"] * 2 ** child.restarts, self.cfg["backoff_max"])
            child.restarts += 1
            child.total_restarts += 1
            child.state = "backoff"
            child.next_start = self.clock.now() + delay
            self._say(f"{child.name} died ({how}); restart {child.restarts}/{self.cfg['max_restarts']} "
                      f"in {delay:.1f} s", important=True)
            return
        child.state = "failed"
        self._say(f"{child.name} died ({how}) and will not be restarted; its log: "
                  f"{self.run_dir / 'logs' / (child.name + '.log')}", important=True)
        if child.spec["required"]:
            self._say(f"{child.name} is required: stopping the deployment", important=True)
            self.exit_code = 1
            self.stop_event.set()

    # ------------------------------------------------------------ status queryable

    def _status(self, child: Child) -> ProcessStatus:
        self._seq += 1
        pid = child.popen.pid if child.popen is not None else 0
        return ProcessStatus(seq=self._seq, stamp=max(0.0, self.clock.now()), name=child.name,
                             app=child.spec["app"], vehicle=child.spec["vehicle"], state=child.state, pid=pid,
                             restarts=child.total_restarts, exit_code=_clamp_code(child.exit_code))

    def _on_query(self, query: zenoh.Query) -> None:
        with query:
            for child in list(self.children):
                query.reply(topics.launcher_key(self.deployment.name, child.name), self._status(child).encode())

    def _on_kill(self, query: zenoh.Query) -> None:
        name = self.deployment.process_of(str(query.key_expr).rsplit("/", 1)[-1])  # a composed node: its process
        with query:
            child = next((c for c in self.children if c.name == name), None)
            if child is None:
                query.reply_err(f"no process {name!r} (processes: {', '.join(c.name for c in self.children)})".encode())
                return
            popen = child.popen
            if popen is None or popen.poll() is not None:
                query.reply_err(f"{name} is not running ({child.state})".encode())
                return
            self._say(f"killing {name} (pid {popen.pid}) on request: fault injection", important=True)
            popen.kill()
            query.reply(str(query.key_expr), self._status(child).encode())

    def _open_session(self) -> None:
        self._session = open_session(self.deployment["zenoh"], identity="launcher", wait_for_router=ROUTER_WAIT)
        name = self.deployment.name
        self._queryables = [self._session.declare_queryable(topics.launcher_key(name), self._on_query),
                            self._session.declare_queryable(topics.launcher_key(name, kill=True), self._on_kill)]
        self._serve_operator()

    def _serve_operator(self) -> None:
        """The operator's session, open while the stack runs, on a local socket (apps/cli/operator_link.py):
        the CLI's estop then needs no new connection to the router, which a flood can block."""
        z = self.deployment["zenoh"]
        if z["tls_root_ca"] and not (Path(z["tls_identity_dir"]) / "operator.pem").is_file():
            self._say("no operator certificate on this machine: the blimp CLI will open its own sessions")
            return
        try:
            self._operator_session = open_session(z, identity="operator", wait_for_router=ROUTER_WAIT)
            self._operator = OperatorServer(self.deployment, self._operator_session)
        except UnsafeFolder:
            raise  # never served where another user could be: the launch stops (checked at start, so rarely here)
        except (OSError, zenoh.ZError) as err:
            self._say(f"the operator's socket is not served ({zenoh_message(err)}): the blimp CLI will open its own sessions",
                      important=True)
            return
        self._say(f"operator socket {self._operator.path}")

    # ------------------------------------------------------------ run and stop

    def run(self) -> int:
        """Start everything, supervise until stopped, stop (the nodes at once, then the router); returns the exit code.
        UnsafeFolder, before anything starts, when this user's runtime folder is not private: the
        operator's socket would be served where another user can reach it."""
        runtime_folder()
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self._on_signal)
        (self.run_dir / rundir.LAUNCH).write_text(json.dumps({
            "command": self.command, "deployment": self.deployment.name, "config": str(self.deployment.path),
            "overrides": list(self.deployment.overrides), "run_id": self.run_id, "namespace": self.deployment["zenoh"]["namespace"],
            "processes": list(self.deployment.processes), "vehicles": list(self.deployment.vehicles)}, indent=2))
        self._say(f"run directory {self.run_dir}")
        try:
            for child in self.children:
                self._spawn(child)
                if child is self.children[0]:
                    if child.spec["app"] == "router" and not self._router_listens(child):
                        self.exit_code = 1
                        return self.exit_code
                    self._open_session()  # the first process is the router (or, on a second machine, the
                    # first that needs it): join it for status queries
                    self._registration = Registration(self.deployment, self.run_id, self.run_dir)
                    if self.on_router:
                        self.on_router()
            while not self.stop_event.wait(POLL):
                self._supervise()
        finally:
            self.stop()
        return self.exit_code

    def _router_listens(self, child: Child) -> bool:
        """Wait until the router's own process listens on each TCP port of its endpoints (seen in /proc),
        up to ROUTER_WAIT s: only then may the port lock go. False (said, the child failed) when it
        exits first, does not listen in time, or the launch is stopped meanwhile."""
        wanted = ports.tcp_ports(self.deployment, child.spec["host"])
        deadline = self.clock.now() + ROUTER_WAIT
        log_path = self.run_dir / "logs" / f"{child.name}.log"
        while not all(ports.listens(child.popen.pid, port) for port in wanted):
            code = child.popen.poll()
            if code is not None:
                why = f"exited ({code}) before it listened on {', '.join(map(str, wanted))}"
            elif self.clock.now() > deadline:
                why = f"did not listen on {', '.join(map(str, wanted))} within {ROUTER_WAIT:g} s"
            elif self.stop_event.wait(0.02):
                return False
            else:
                continue
            child.state, child.exit_code = "failed", code
            self._say(f"{child.name} {why}: stopping the deployment; its log: {log_path}", important=True)
            return False
        return True

    def _on_signal(self, signum, _frame) -> None:
        self.interrupted = self.interrupted or signal.Signals(signum).name
        self.stop_event.set()

    def _supervise(self) -> None:
        now = self.clock.now()
        for child in self.children:
            if child.state == "running" and child.popen is not None:
                code = child.popen.poll()
                if code is not None:
                    self._on_exit(child, code)
            elif child.state == "backoff" and now >= child.next_start:
                self._spawn(child)

    def _stop_together(self, children: list[Child]) -> None:
        """SIGTERM each running child, then wait for all of them within stop_timeout (SIGKILL after)."""
        stopping = [c for c in children if c.popen is not None and c.popen.poll() is None]
        for child in stopping:
            child.popen.send_signal(signal.SIGTERM)
        deadline = self.clock.now() + self.cfg["stop_timeout"]
        for child in stopping:
            popen = child.popen
            try:
                popen.wait(timeout=max(0.0, deadline - self.clock.now()))
            except subprocess.TimeoutExpired:
                self._say(f"{child.name} did not stop within {self.cfg['stop_timeout']} s: killing it")
                popen.kill()
                popen.wait()
            child.exit_code = popen.returncode  # 0: stopped cleanly; 128 + 15: its own watchdog ended it
            if child.state == "running":
                child.state = "stopped"
            if child.reader is not None:
                child.reader.join(timeout=1.0)

    def stop(self) -> None:
        if self._registration is not None:
            self._registration.withdraw()
            self._registration = None
        # the nodes at once (each closes its own files and session; none waits for another), then the
        # router they were connected through: one stop_timeout each, not one per process in turn
        nodes = [c for c in reversed(self.children) if c.spec["app"] != "router"]
        for group in (nodes, [c for c in reversed(self.children) if c.spec["app"] == "router"]):
            self._stop_together(group)
        if self._operator is not None:
            self._operator.close()
            self._operator = None
        for session in (self._operator_session, self._session):
            if session is not None:
                session.close()
        self._session = self._operator_session = None
        for child in self.children:
            if child.log_file is not None:
                child.log_file.close()
                child.log_file = None
        if self.deployment["recording"]["enabled"] and self.deployment["recording"]["merge"]:
            merged = recording.merge(self.run_dir, self.deployment.vehicles)
            if merged is not None:
                self._say(f"recording {merged} (open it with: rerun {merged})")
        self._say(f"stopped; logs in {self.run_dir / 'logs'}")


def _clamp_code(code: int | None) -> int | None:
    return None if code is None else max(-255, min(255, code))
