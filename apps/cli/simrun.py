"""`blimp sim`: fly a mission on the simulated stack through the launcher, show progress, summarise.

The run directory gets: recording.rrd (all nodes, one recording), logs/, truth.csv (t, x, y, z, psi
of the simulator and the motors m1..m4 its board drove, every step), summary.json (mission completed, per-waypoint arrival time and true
error of Q, deadline misses, rejected samples, frames rejected by the firmware, durations).
"""

from __future__ import annotations

import json
import sys
import threading
from pathlib import Path

import zenoh

from apps.cli.common import CliError
from apps.cli import ports
from apps.cli.launcher import Launcher, new_run_dir
from apps.cli.runs import isolate, new_run_id
from apps.cli.runfiles import summarise
from blimp_core.bus import rundir
from blimp_core.base import config as configmod
from blimp_core.base import topics
from blimp_core.bus.session import ROUTER_WAIT, zenoh_config
from blimp_core.bus.certificates import launch_problems
from blimp_core.base.config import parse_override
from blimp_core.analysis.experiments import plan, time_needed
from blimp_core.base.messages import Clock, DecodeError, MissionStatus
from blimp_core.models.params import vehicle_params
from blimp_core.bus.recording import write_blueprint
from blimp_core.base.timing import WallClock, elapsed


class Progress:
    """Prints one line a second: simulated time, each vehicle's waypoint and distance to it."""

    def __init__(self, deployment: configmod.Deployment, stream=sys.stdout):
        self.deployment = deployment
        self.stream = stream
        self.status: dict[str, MissionStatus] = {}
        self.alive: set[str] = set()
        self.sim_time = 0.0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        session = zenoh.open(zenoh_config(self.deployment["zenoh"], identity="observer", wait_for_router=ROUTER_WAIT))
        subs = [session.declare_subscriber(topics.of_every_vehicle(topics.MISSION_STATUS), self._on_status),
                session.declare_subscriber(topics.CLOCK, self._on_clock),
                session.liveliness().declare_subscriber(topics.of_every_vehicle(topics.ALIVE, "*"), self._on_alive, history=True)]
        wall = WallClock()
        next_line = wall.now() + 1.0
        try:
            while not self.stop.wait(0.1):
                if wall.now() >= next_line:
                    next_line += 1.0
                    self.print_line()
        finally:
            del subs
            session.close()

    def _on_status(self, sample) -> None:
        try:
            status = MissionStatus.decode(sample.payload.to_bytes())
        except DecodeError:
            return
        self.status[str(sample.key_expr).split("/")[1]] = status

    def _on_alive(self, sample) -> None:
        key = str(sample.key_expr)
        if sample.kind == zenoh.SampleKind.PUT:
            self.alive.add(key)
        else:
            self.alive.discard(key)

    def _on_clock(self, sample) -> None:
        try:
            self.sim_time = Clock.decode(sample.payload.to_bytes()).stamp
        except DecodeError:
            pass

    def print_line(self, final: bool = False) -> None:
        expected = sum(1 for p in self.deployment.processes.values() if p["app"] != "router")
        parts = [f"t = {self.sim_time:6.1f} s"] + ([] if final else [f"nodes {len(self.alive)}/{expected} alive"])
        for vehicle in self.deployment.vehicles:
            st = self.status.get(vehicle)
            if st is None:
                parts.append(f"{vehicle}: starting")
            elif st.message.startswith("experiment "):
                done = st.waypoints if st.completed else st.waypoint
                bar = "#" * round(20 * done / max(st.waypoints, 1))
                parts.append(f"{vehicle}: [{bar:<20}] {st.message[len('experiment '):]}")
            elif st.waypoint >= 0:
                parts.append(f"{vehicle}: {st.state} {st.message} ({st.waypoint + 1}/{st.waypoints}), "
                             f"{st.distance:.2f} m to go")
            else:
                parts.append(f"{vehicle}: {st.state}")
        print("  ".join(parts), file=self.stream, flush=True)


VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"


def start_viewer(config_path: str, sets: list[str], run_dir: Path, blueprint: Path):
    """Spawn a Rerun viewer and stream every node to it, when this machine can show one; otherwise
    say so plainly (rr.spawn on a headless machine blocks ~6 s and only warns)."""
    import os
    import subprocess

    from blimp_core.bus.recording import rerun_cli

    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        print(f"blimp: --viewer: no display here (DISPLAY and WAYLAND_DISPLAY are unset), so no viewer is "
              f"started; the run is recorded, open it afterwards with: rerun {run_dir / 'recording.rrd'}")
        return configmod.load(config_path, sets), None
    process = subprocess.Popen([rerun_cli(), str(blueprint)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    print(f"blimp: --viewer: started a Rerun viewer (pid {process.pid}); every node streams to {VIEWER_URL}")
    return configmod.load(config_path, sets + [f'recording.viewer="{VIEWER_URL}"']), process


def files_hold(deployment: configmod.Deployment, host: str | None = None) -> bool:
    """Every file the deployment's processes (on `host`) will read loads: each vehicle's mission (one it
    can fly), the controllers' parameter file, the simulated blimp's; else each problem is said (exit 2,
    before anything starts: a node would die on it with every other node waiting)."""
    from blimp_core.gnc.chain import sequencer_stage
    from blimp_core.gnc.mission import MissionError
    from blimp_core.models.params import ParamError, plant_params, vehicle_params

    apps = {p["app"] for p in deployment.processes.values() if host is None or p["host"] == host}
    try:
        vehicle_params(deployment["vehicle"])
        if "plant_sim" in apps:
            plant_params(deployment["vehicle"], deployment["sim"])
        if "sequencer" in apps:
            for vehicle in deployment.vehicles:
                sequencer_stage(deployment, vehicle=vehicle)  # each mission loads, and is one its vehicle can fly
    except (MissionError, ParamError) as err:
        print(f"error: {err}", file=sys.stderr)
        return False
    return True


def certificates_hold(deployment: configmod.Deployment, host: str | None = None) -> bool:
    """Every TLS certificate a launch (on `host`) needs is good (else each problem is said, with its fix)."""
    found = launch_problems(deployment, host)
    for line in found:
        print(f"error: {line}", file=sys.stderr)
    return not found


def launch_with_progress(deployment: configmod.Deployment, run_dir: Path, lock: ports.PortLock,
                         command: str, run_id: str) -> tuple[Launcher, Progress, float]:
    """Run the deployment through the launcher with the progress lines; (the launcher, which has its
    exit code and what interrupted it, the progress, wall s). The port lock is released once the router
    listens (or the launch ends). The progress opens its Zenoh session once the router listens: a session
    still waiting for a router that never came would be a native thread torn down at the exit, which
    aborts the process (glibc's "FATAL: exception not rethrown", exit -6, in place of the run's 1)."""
    progress = Progress(deployment)

    def router_listens() -> None:
        lock.release()
        if progress.thread.ident is None:
            progress.thread.start()

    start = elapsed()
    launcher = Launcher(deployment, run_dir, echo_logs=False, quiet=True, on_router=router_listens, command=command,
                        run_id=run_id)
    try:
        launcher.run()
    finally:
        lock.release()
        progress.stop.set()
        if progress.thread.ident is not None:
            progress.thread.join(5)
    return launcher, progress, elapsed() - start


INTERRUPT_CODES = {"SIGINT": 130, "SIGTERM": 143}  # 128 + the signal, as a shell reports it


def processes_ended(launcher: Launcher) -> dict[str, dict]:
    """How each process of the run ended: its state, its last exit code (None: still running when the
    launcher stopped, which it then did), its restarts."""
    return {c.name: {"state": c.state, "exit_code": c.exit_code, "restarts": c.total_restarts}
            for c in launcher.children}


def ending(launcher: Launcher, completed: bool, run_dir: Path, what: str, foreign: dict | None = None
           ) -> tuple[str, int, str]:
    """How a run ended: (completed | interrupted | failed, the exit code, the line that says so and
    what is there). A run whose nodes took samples of another run (foreign: node -> count) failed,
    whatever the mission says: what it flew was not this stack's flight alone."""
    if launcher.interrupted:
        rc = INTERRUPT_CODES.get(launcher.interrupted, 1)
        how = "Ctrl-C" if launcher.interrupted == "SIGINT" else launcher.interrupted
        return "interrupted", rc, (f"{what} interrupted ({how}): the processes stopped and closed their files; "
                                   f"{run_dir} holds what was flown until then (blimp report {run_dir}); exit {rc}")
    if foreign:
        said = ", ".join(f"{node} {n}" for node, n in sorted(foreign.items()))
        return "failed", 1, (f"{what} NOT completed: samples of another run reached this run's nodes ({said}; "
                             f"dropped, each named in its log): two stacks on one router and namespace; give "
                             f"each its own (leave [zenoh] namespace unpinned); see {run_dir / 'logs'}; exit 1")
    if completed and launcher.exit_code == 0:
        return "completed", 0, ""
    why = [f"{c.name} {c.state}" + (f" (exit {c.exit_code})" if c.exit_code is not None else "")
           for c in launcher.children if c.state == "failed"]
    logged = last_error(run_dir / "logs" / "sim.log")
    if logged:
        why.append(f"the simulator: {logged}")
    return "failed", 1, (f"{what} NOT completed: {'; '.join(why) or f'the launcher exited {launcher.exit_code}'}; "
                         f"see {run_dir / 'logs'}; exit 1")


def network(deployment: configmod.Deployment) -> str:
    """Where a run's nodes meet, as the start line says it: its Zenoh namespace and router endpoints."""
    namespace = deployment["zenoh"]["namespace"]
    return (f"namespace {namespace}" if namespace else "no namespace") + f", router {', '.join(deployment['zenoh']['connect'])}"


def last_error(log: Path) -> str | None:
    """The last ERROR line of a process's log, without its prefix (None if it has none)."""
    if not log.exists():
        return None
    errors = [line.split(": ", 1)[-1].strip() for line in log.read_text(errors="replace").splitlines()
              if line.startswith("ERROR")]
    return errors[-1] if errors else None


def claim_router(config_path: str, sets: list[str], overrides: list[str], deployment: configmod.Deployment,
                 what: str) -> tuple[configmod.Deployment | None, ports.PortLock]:
    """This machine's port lock, and the deployment with its router on a free port when the one of its
    file is taken and the user did not pin it (None, after saying why, when they did)."""
    lock = ports.PortLock(deployment)
    busy = ports.taken(deployment)
    if not busy:
        return deployment, lock
    if ports.pinned(overrides) or deployment["router"]["listen"]:
        lock.release()
        print(f"error: {ports.taken_message(deployment, busy)}", file=sys.stderr)
        return None, lock
    sets.append(ports.moved(deployment, busy))
    deployment = configmod.load(config_path, sets)
    print(f"{what}: {busy[0][0]} is taken by {busy[0][1]}; this run's router is on "
          f"{deployment['zenoh']['connect'][0]} (blimp status --config {config_path} finds it)")
    return deployment, lock


def own_network(config_path: str, sets: list[str], overrides: list[str], deployment: configmod.Deployment,
                run_id: str) -> configmod.Deployment:
    """A simulated run's deployment on its own Zenoh namespace and, when it emulates Motive, its own
    NatNet port (apps/cli/runs.py, ports.own_motive), each unless the user pinned it; `sets` grows."""
    motive = ports.own_motive(deployment, overrides)
    if motive:
        sets.append(motive)
        deployment = configmod.load(config_path, sets)
    return isolate(config_path, sets, deployment, run_id)


def start_web(config_path: str, sets: list[str], deployment: configmod.Deployment, run_dir: Path,
              port: int):
    """The live view in a browser (apps/cli/web_view.py), the deployment's nodes streaming to it; (the
    deployment, the view), or (None, None) after saying why it did not start."""
    from apps.cli.web_view import WebView, WebViewError

    simulated = any(p["app"] == "plant_sim" for p in deployment.processes.values())
    if simulated and deployment["sim"]["lockstep"] and not any(s.startswith("sim.pace") for s in sets):
        sets = sets + ["sim.pace=1.0"]  # watched live: real time (and the CPU left for the browser)
        print("blimp sim --web: lockstep paced at real time, to be watched (--set sim.pace=0 for full speed)")
    try:
        view = WebView(deployment.vehicles, run_dir / "logs" / "web.log", port)
    except WebViewError as err:
        print(f"error: --web: {err}", file=sys.stderr)
        return None, None
    print(f"live view: {view.url}   (open it in a browser; it ends with the run)")
    return configmod.load(config_path, sets + [f'recording.viewer="{view.grpc_url}"']), view


def run_sim(config_path: str, mission: str | None, overrides: list[str], out: str | None, realtime: bool,
            viewer: bool, report: bool = False, web: int | None = None) -> int:
    sets = list(overrides)
    if mission:
        sets.append(f'sequencer.mission="{mission}"')
    if realtime:
        sets.append("sim.lockstep=false")
    deployment = configmod.load(config_path, sets)
    if not files_hold(deployment) or not certificates_hold(deployment):
        return 2
    deployment, lock = claim_router(config_path, sets, overrides, deployment, "blimp sim")
    if deployment is None:
        return 2
    run_id = new_run_id(deployment)
    deployment = own_network(config_path, sets, overrides, deployment, run_id)
    run_dir = new_run_dir(deployment, out)
    viewer_process = view = None
    if viewer:
        blueprint = write_blueprint(run_dir, deployment.vehicles)  # the viewer's layout from the start
        deployment, viewer_process = start_viewer(config_path, sets, run_dir, blueprint)
    if web is not None:
        deployment, view = start_web(config_path, sets, deployment, run_dir, web)
        if view is None:
            lock.release()
            return 2
    print(f"blimp sim: {deployment['sequencer']['mission']} on {', '.join(deployment.vehicles)}; run directory "
          f"{run_dir}; {network(deployment)}")
    try:
        launcher, progress, wall = launch_with_progress(deployment, run_dir, lock, "sim", run_id)
    finally:
        if view is not None:
            view.close()
    summary = summarise(deployment, run_dir, wall)
    ended, rc, line = ending(launcher, summary["completed"], run_dir, "mission", summary["foreign_by_node"])
    summary.update(ended=ended, exit_code=rc, processes=processes_ended(launcher))
    (run_dir / rundir.SUMMARY).write_text(json.dumps(summary, indent=1))
    progress.print_line(final=True)
    if ended == "completed":
        print(f"mission completed: {summary['simulated_s']:.1f} s simulated in {summary['wall_s']:.1f} s "
              f"({summary['sim_per_wall']:.1f}x real time); lockstep timeouts {summary['lockstep_timeouts']}, "
              f"rejected samples {summary['rejected_samples']}")
    else:
        print(line)
    if viewer_process is not None:
        print("the viewer stays open; close its window when done")
    rrd = run_dir / "recording.rrd"
    if rrd.exists():
        print(f"recording: {rrd}   open it with: rerun {rrd}")
    if report:
        from apps.cli.report_cmd import ReportError, run_report

        try:
            page = run_report(str(run_dir), None)
            print(f"report: {page}")
        except ReportError as err:  # the flight's own result stands; say why there is no report
            print(f"no report: {err}", file=sys.stderr)
    else:
        print(f"figures and tables: blimp report {run_dir}   (or blimp sim --report)")
    return rc


STAND_INS = ("sequencer", "altitude_controller", "planar_controller")  # what an experiment replaces


def experiment_deployment(config_path: str | Path, kind: str, overrides: list[str] = ()
                          ) -> tuple[configmod.Deployment, str | None]:
    """The deployment of an experiment: apps/experiment.py in place of the sequencer and the controllers,
    [sim] duration the time its runs need unless the overrides set it; and what to say about that time.
    ConfigError, or ValueError naming [experiment] values, when it cannot fly."""
    base = configmod.load(config_path, overrides)
    sets = list(overrides) + [f'experiment.kind="{kind}"', 'processes.experiment.app="experiment"',
                              "processes.experiment.main=true"]
    try:  # what the experiment process will fly, refused here rather than in its log
        runs = plan(kind, base["experiment"]["values"] or None, vehicle_params(base["vehicle"]).altitude.u_max)
    except ValueError as err:
        raise ValueError(f"[experiment] values: {err}") from None
    said = None
    if not any(parse_override(text)[0] == ["sim", "duration"] for text in overrides):  # the time it needs
        needed = time_needed(runs, base["experiment"]["settle"])
        sets.append(f"sim.duration={needed:.0f}")
        said = (f"blimp experiment: {len(runs)} runs, up to {needed:.0f} s of simulated time (its own bound, not "
                "[sim] duration; --set sim.duration=... to choose)")
    sets += [f"processes.{name}.enabled=false" for name, p in base.processes.items() if p["app"] in STAND_INS]
    return configmod.load(config_path, sets), said


def launch_experiment(config_path: str, kind: str, overrides: list[str], out: str | None) -> int:
    """`blimp experiment KIND`: the deployment with apps/experiment.py in place of the sequencer and
    the controllers (simulated or real: whatever the config drives), with progress, then what next."""
    try:
        deployment, said = experiment_deployment(config_path, kind, overrides)
    except ValueError as err:  # a ConfigError, or the experiment's values
        raise CliError(str(err)) from None
    if said:
        print(said)
    sets = list(deployment.overrides)
    if not files_hold(deployment) or not certificates_hold(deployment):
        return 2
    deployment, lock = claim_router(config_path, sets, overrides, deployment, "blimp experiment")
    if deployment is None:
        return 2
    run_id = new_run_id(deployment)
    deployment = own_network(config_path, sets, overrides, deployment, run_id)
    run_dir = new_run_dir(deployment, out)
    print(f"blimp experiment: {kind} on {deployment.vehicles[0]} ({deployment.path}); run directory {run_dir}; "
          f"{network(deployment)}")
    launcher, progress, wall = launch_with_progress(deployment, run_dir, lock, "experiment", run_id)
    record = run_dir / rundir.EXPERIMENT_ROWS
    rows = max(0, sum(1 for _ in open(record)) - 1) if record.exists() else 0
    done = progress.status.get(deployment.vehicles[0])
    completed = done is not None and done.completed
    foreign = summarise(deployment, run_dir, wall)["foreign_by_node"]
    ended, rc, line = ending(launcher, completed, run_dir, "experiment", foreign)
    (run_dir / rundir.SUMMARY).write_text(json.dumps({"experiment": kind, "completed": ended == "completed",
                                                      "rows": rows, "wall_s": wall, "ended": ended,
                                                      "exit_code": rc}, indent=1))
    progress.print_line(final=True)
    if ended != "completed":
        print(line)
        return rc
    what = {"altitude-steps": "altitude", "forward": "planar", "spin": "yaw"}[kind]
    print(f"experiment completed: {rows} rows in {record}\nnext: blimp identify {what} {run_dir} -o params.toml")
    return 0
