"""The `blimp` command."""

from __future__ import annotations

import argparse
import sys

from blimp_core import __version__
from blimp_core.base import config as configmod
from blimp_core.base.messages import MISSION_COMMANDS
from blimp_core.bus.stopping import end_process

from apps.cli.common import CliError, load_deployment
from apps.cli.gains_cmd import cmd_gains
from apps.cli.operator_cmd import FAULTS, cmd_fault, cmd_mission, cmd_status
from apps.cli.radio_cmd import cmd_radio
from apps.cli.scenario_cmd import cmd_scenario


def cmd_launch(args) -> int:
    from apps.cli import ports
    from apps.cli.launcher import Launcher, new_run_dir
    from apps.cli.runs import isolate, new_run_id, runtime_folder
    from apps.cli.simrun import certificates_hold, files_hold, network, start_web

    deployment = load_deployment(args)
    runtime_folder()  # private, or the launch stops here (UnsafeFolder, exit 2) before anything starts
    sets, run_id = list(args.set), new_run_id(deployment)
    deployment = isolate(args.config, sets, deployment, run_id)
    if not files_hold(deployment, args.host) or not certificates_hold(deployment, args.host):
        return 2
    lock = ports.PortLock(deployment, args.host)  # until the router listens: a launch at once waits, then sees it taken
    view = None
    try:
        busy = ports.taken(deployment, args.host)
        if busy:  # a deployment's router is where its file says: stop before any process starts
            raise CliError(ports.taken_message(deployment, busy))
        run_dir = new_run_dir(deployment, args.out)
        if args.web is not None:
            deployment, view = start_web(args.config, sets, deployment, run_dir, args.web)
            if view is None:
                return 2
        print(f"blimp launch: {deployment.name}; run directory {run_dir}; {network(deployment)}", flush=True)
        try:
            launcher = Launcher(deployment, run_dir, host=args.host, on_router=lock.release, run_id=run_id)
        except ValueError as err:
            raise CliError(str(err)) from None
        return launcher.run()
    finally:
        lock.release()
        if view is not None:
            view.close()


def cmd_sim(args) -> int:
    from apps.cli.simrun import run_sim

    sets = list(args.set)
    if args.mocap == "natnet":  # the simulator plays Motive; the bridge is the lab's NatNet client (it follows)
        sets += ['sim.mocap="natnet"']
    if args.radio == "serial":  # the simulator plays the XBee + board on a pty; the bridge opens it (it follows)
        sets += ['sim.radio="serial"']
        if not any(s.startswith("radio_bridge.serial_port") for s in args.set):
            sets.append('radio_bridge.serial_port="xbee"')  # in the run directory
    return run_sim(args.config, args.mission, sets, args.out, args.realtime, args.viewer, args.report, args.web)


def cmd_experiment(args) -> int:
    from apps.cli.simrun import launch_experiment

    sets = list(args.set) + ([f"experiment.values={list(args.values)}"] if args.values else [])
    return launch_experiment(args.config, args.kind, sets, args.out)


def cmd_identify(args) -> int:
    from apps.cli.identify_cmd import identify

    if args.gains and not args.output:
        raise CliError("--gains writes the gains into the parameter file: give it with -o FILE")
    code = identify(args.kind, args.run_dirs, args.output, args.plots)
    if code or not args.gains:
        return code
    if args.kind != "altitude":  # (4.18) cancels the model: K_p, K_d of e'' = -K_p e - K_d e' do not depend on it
        print(f"gains: none to synthesise for {args.kind} (the Q law of chapter 4 cancels the model it is given)")
        return 0
    return cmd_gains(argparse.Namespace(vehicle="prototype", params=args.output, filter_decay=args.filter_decay,
                                        controller_decay=args.controller_decay))


def cmd_replay(args) -> int:
    from apps.cli.replay_cmd import run_replay

    return run_replay(args.run_dir, args.config, args.set, args.json)


def cmd_graph(args) -> int:
    from apps.cli.graph_cmd import equation_index, run_graph

    if args.equations:
        print(equation_index(), end="")
        return 0
    if not args.run_dir:
        raise CliError("blimp graph RUN_DIR (a run of blimp sim or blimp launch), or blimp graph --equations")
    return run_graph(args.run_dir)


def cmd_report(args) -> int:
    from apps.cli.report_cmd import main

    return main(args)


def cmd_recover(args) -> int:
    from apps.cli.recover import RecoverError, recover
    from apps.cli.report_cmd import DAMAGE, ReportError, damaged

    try:
        said = recover(args.run_dir)
    except (RecoverError, ReportError) as err:
        raise CliError(str(err)) from None
    except DAMAGE as err:
        raise CliError(f"{damaged(err, args.run_dir)}")
    for line in said:
        print(line)
    if not said:
        print(f"{args.run_dir}: whole (summary.json and recording.rrd are there); nothing to recover")
    return 0


def cmd_bench(args) -> int:
    import subprocess
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "bench" / "run_all.py"
    return subprocess.run([sys.executable, str(script)] + (["--quick"] if args.quick else []) +
                          (["--table"] if args.table else []) + (["--out", args.out] if args.out else [])).returncode


def cmd_doctor(args) -> int:
    from apps.cli.doctor import run_doctor

    return run_doctor(args.config, args.set, args.host)


def cmd_preflight(args) -> int:
    from apps.cli.preflight import run_preflight

    return run_preflight(args.config, args.set, args.host)


def cmd_version(args) -> int:
    import importlib.metadata as md

    deps = ", ".join(f"{name} {md.version(name)}" for name in ("eclipse-zenoh", "rerun-sdk", "numpy", "msgpack"))
    print(f"blimp {__version__} ({deps})")
    return 0


def _with_config(p: argparse.ArgumentParser, default: str | None) -> None:
    if default is None:  # a required file: as the first argument or, like every other command, --config
        p.add_argument("config", nargs="?", help="deployment file, e.g. deploy/demo.toml")
        p.add_argument("--config", dest="config_flag", metavar="CONFIG", help="the same, as an option")
    else:
        p.add_argument("--config", default=default, help=f"deployment file (default {default})")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one value of the deployment file (repeatable)")


def _web_option(p) -> None:
    p.add_argument("--web", nargs="?", type=int, const=0, metavar="PORT",
                   help="serve the live view in a browser (Rerun's web viewer with this project's layout) on "
                        "127.0.0.1:PORT (default: a free port) and print its URL")


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="blimp", description="Indoor blimp control stack")
    sub = top.add_subparsers(dest="command", required=True)
    p = sub.add_parser("launch", help="start a deployment's processes and supervise them")
    _with_config(p, None)
    p.add_argument("--out", help="run directory (default: a new one under [deployment] run_root)")
    p.add_argument("--host", help="start only the processes of this host ([processes.*] host), one launcher "
                                  "per machine of a multi-host deployment")
    _web_option(p)
    p.set_defaults(func=cmd_launch)
    p = sub.add_parser("sim", help="fly a mission on the simulated stack (the main command)")
    _with_config(p, "deploy/sim.toml")
    p.add_argument("--mission", help="mission file (default: the config's [sequencer] mission)")
    p.add_argument("--realtime", action="store_true", help="free-running at wall-clock speed instead of lockstep")
    shown = p.add_mutually_exclusive_group()
    shown.add_argument("--viewer", action="store_true", help="stream to a Rerun viewer when one can be shown")
    _web_option(shown)
    p.add_argument("--mocap", choices=("zenoh", "natnet"), default="zenoh",
                   help="natnet: poses go through real NatNet frames (an emulated Motive on loopback)")
    p.add_argument("--radio", choices=("zenoh", "serial"), default="zenoh",
                   help="serial: frames go through an emulated XBee on a pseudo-terminal")
    p.add_argument("--out", help="run directory (default: a new one under runs/)")
    p.add_argument("--report", action="store_true", help="then write the run's report (blimp report) into it")
    p.set_defaults(func=cmd_sim)
    p = sub.add_parser("experiment", help="an identification test of thesis 2.6 on whatever the config drives: "
                                          "altitude-steps, forward, spin")
    p.add_argument("kind", choices=("altitude-steps", "forward", "spin"))
    _with_config(p, "deploy/sim.toml")
    p.add_argument("--values", type=float, nargs="+", help="the commands of the constant runs (N, u or v)")
    p.add_argument("--out", help="run directory (default: a new one under runs/)")
    p.set_defaults(func=cmd_experiment)
    p = sub.add_parser("identify", help="fit the nominal models (thesis 2.6) to experiment runs; write a parameter file")
    p.add_argument("kind", choices=("altitude", "planar", "yaw"))
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run directories of blimp experiment")
    p.add_argument("-o", "--output", help="parameter file to write (merged into it if it exists)")
    p.add_argument("--plots", help="folder for the figures (measured vs model)")
    p.add_argument("--gains", action="store_true", help="then blimp gains --params on the -o file: 3.4's gains "
                   "for the identified altitude model, into its [gains]")
    p.add_argument("--filter-decay", type=float, default=0.3, help="with --gains: as blimp gains")
    p.add_argument("--controller-decay", type=float, help="with --gains: as blimp gains")
    p.set_defaults(func=cmd_identify)
    p = sub.add_parser("replay", help="a run's recorded poses through the estimator, sequencer and controllers "
                                      "again: how the commands differ")
    p.add_argument("run_dir", metavar="RUN_DIR")
    p.add_argument("--config", help="deployment file (default: the run's own, from its launch.json)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="change one value for the replay (repeatable), e.g. controllers.planar_Kp=0.2")
    p.add_argument("--json", help="also write the figures to this file")
    p.set_defaults(func=cmd_replay)
    p = sub.add_parser("graph", help="a run's nodes and the topics between them, as they declared them (Mermaid); "
                                     "--equations: the thesis's equations and the functions implementing them")
    p.add_argument("run_dir", nargs="?", metavar="RUN_DIR")
    p.add_argument("--equations", action="store_true", help="print the index of equations instead")
    p.set_defaults(func=cmd_graph)
    p = sub.add_parser("report", help="figures and an HTML page of a run (z, Q, disturbances, commands, path, "
                                      "arrivals), or of the thesis's chapter 3 and 4 simulations")
    p.add_argument("run_dir", nargs="*", metavar="RUN_DIR", help="a run directory of blimp sim or blimp launch; "
                                                                 "several: compared side by side")
    p.add_argument("--scenarios", nargs="*", metavar="NAME",
                   help="instead: the thesis figures of chapters 3 and 4 and the exact tracking of 4.2.1.1 "
                        "(all, or those named: differentiators, altitude-1..3, planar-1..3, tracking, exact)")
    p.add_argument("-o", "--out", help="folder for the page and figures (default: RUN_DIR/report, "
                                       "runs/comparison, runs/scenarios-report)")
    p.set_defaults(func=cmd_report)
    p = sub.add_parser("recover", help="make a run directory whole after a kill: write its summary from what the "
                                       "processes left, merge the per-process recordings (blimp report does it too)")
    p.add_argument("run_dir", help="the run directory")
    p.set_defaults(func=cmd_recover)
    p = sub.add_parser("mission", help="operator command to a running stack: hold, goto X Y Z, land, abort, "
                                       "estop, arm (after an estop or a latched failsafe), start, load FILE")
    p.add_argument("action", choices=MISSION_COMMANDS)
    p.add_argument("values", nargs="*", type=float, help="goto: X Y Z of the point Q (m)")
    p.add_argument("--file", help="load: the mission file")
    p.add_argument("--vehicle", help="default: the deployment's first vehicle")
    p.add_argument("--timeout", type=float, default=5.0, help="s to wait for the answers (default 5)")
    _with_config(p, "deploy/sim.toml")
    p.set_defaults(func=cmd_mission)
    p = sub.add_parser("fault", help="inject a fault into a running stack: kill PROCESS, or mocap-dropout, "
                                     "latency, outliers, radio-outage, corruption, frame-loss in the simulator")
    p.add_argument("kind", choices=FAULTS)
    p.add_argument("process", nargs="?", help="kill: the process (a name of [processes])")
    p.add_argument("--duration", type=float, default=1.0, help="simulated s the fault lasts (default 1)")
    p.add_argument("--value", type=float, help="latency: the delay (s); outliers, corruption, frame-loss: the share "
                                               "of frames")
    p.add_argument("--vehicle", help="default: the deployment's first vehicle")
    p.add_argument("--timeout", type=float, default=5.0, help="s to wait for the answer (default 5)")
    _with_config(p, "deploy/sim.toml")
    p.set_defaults(func=cmd_fault)
    p = sub.add_parser("radio", help="the radio link: provision writes a new key for the blimp and prints the "
                                     "line to flash it with")
    p.add_argument("action", choices=("provision",))
    p.add_argument("--key-file", help="where (default: the deployment's [radio_bridge] key_file)")
    p.add_argument("--vehicle", help="whose key, in a fleet (default: the first vehicle's)")
    p.add_argument("--force", action="store_true", help="replace an existing key (the blimp must be flashed again)")
    _with_config(p, "deploy/lab.toml")
    p.set_defaults(func=cmd_radio)
    p = sub.add_parser("doctor", help="check the lab's links (NatNet stream, rigid bodies, serial port, radio, "
                                      "TLS certificates), one line each, with what to fix")
    p.add_argument("--host", help="check the certificates of this host's processes only (a multi-host deployment)")
    _with_config(p, "deploy/lab.toml")
    p.set_defaults(func=cmd_doctor)
    p = sub.add_parser("preflight", help="before a real flight: the fence around the mission, the failsafes' "
                                         "settings, every doctor check, then what the operator must confirm")
    p.add_argument("--host", help="check the certificates of this host's processes only (a multi-host deployment)")
    _with_config(p, None)
    p.set_defaults(func=cmd_preflight)
    p = sub.add_parser("bench", help="run the benchmarks (bench/) into runs/bench-<time>/ (or --out), print the table")
    p.add_argument("--quick", action="store_true", help="shorter multi-process runs (about five minutes)")
    p.add_argument("--table", action="store_true", help="only print the table of the saved figures "
                   "(bench/results/, committed; or --out's)")
    p.add_argument("--out", help="folder for the figures (bench/results to replace the committed ones)")
    p.set_defaults(func=cmd_bench)
    p = sub.add_parser("status", help="table of the live nodes of a running deployment",
                       description="One row per node: alive (its liveliness token), state and restarts (the "
                       "launcher's), pid, rate_hz (the input samples it handled per second of wall time over the "
                       "last second), misses (deadlines missed), rejected (samples and commands refused: "
                       "undecodable, stale, out of order, or an operator command it could not carry out), "
                       "attacks (what it counted of them), uptime_s.")
    _with_config(p, "deploy/sim.toml")
    p.add_argument("--timeout", type=float, default=1.0, help="s to wait for answers")
    p.set_defaults(func=cmd_status)
    p = sub.add_parser("gains", help="synthesise the altitude gains from the LMIs of 3.4 and check them")
    p.add_argument("--vehicle", choices=("prototype", "v2"), default="prototype")
    p.add_argument("--params", metavar="FILE", help="instead: the [altitude] model of a parameter file (blimp "
                   "identify -o), and the gains written into its [gains] when they hold")
    p.add_argument("--filter-decay", type=float, default=0.3, help="decay rate asked of the filter (1/s)")
    p.add_argument("--controller-decay", type=float, help="decay rate asked of the loop (1/s); by default the "
                   "largest whose 1 m step asks at most half the command range (blimp_core/gnc/gains.py)")
    p.set_defaults(func=cmd_gains)
    p = sub.add_parser("scenario", help="run a thesis simulation in-process (altitude-1..3, altitude-v2, "
                       "planar-1..3, tracking, hold, waypoints)")
    p.add_argument("name", nargs="?", help="the scenario (blimp scenario with no name lists them)")
    p.add_argument("--file", help="a scenario TOML instead of a named scenario")
    p.add_argument("--no-compensation", action="store_true", help="drop the disturbance compensation")
    p.add_argument("--csv", help="write one row per control step")
    p.add_argument("--plot", help="write the thesis-style figure (PNG)")
    p.add_argument("--paths", action="store_true", help="instead: the paths flown by the point-Q chain and by "
                   "the exact controller, as the table of docs/exact.md")
    p.set_defaults(func=cmd_scenario)
    p = sub.add_parser("version", help="print the versions")
    p.set_defaults(func=cmd_version)
    return top


def main(argv: list[str] | None = None) -> None:
    cli = parser()
    args = cli.parse_args(argv)
    if hasattr(args, "config_flag"):
        if args.config and args.config_flag and args.config != args.config_flag:
            cli.error(f"two deployment files: {args.config} and --config {args.config_flag}")
        args.config = args.config or args.config_flag
        if not args.config:
            cli.error(f"{args.command} needs a deployment file, e.g. blimp {args.command} deploy/demo.toml")
    from apps.cli.runs import UnsafeFolder

    try:
        sys.exit(args.func(args))
    except CliError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(err.code)
    except (UnsafeFolder, configmod.ConfigError) as err:  # e.g. the launcher refused a rogue router
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


def entry() -> None:
    """The `blimp` command: main, then the process ended without the interpreter's teardown
    (stopping.end_process: a run's Zenoh sessions must not turn its exit code into an abort)."""
    try:
        main()
    except SystemExit as done:
        end_process(done.code)
    end_process(0)


if __name__ == "__main__":
    entry()
