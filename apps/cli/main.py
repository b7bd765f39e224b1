"""The `blimp` command."""

from __future__ import annotations

import argparse
import sys

from blimp_core import __version__
from blimp_core.base import config as configmod
from blimp_core.base import topics
from blimp_core.base.messages import FAULT_KINDS, MISSION_COMMANDS


def _load(args, running: bool = False) -> configmod.Deployment:
    """The deployment of --config and --set (a bad one: said, exit 2); running: as its run on this machine
    uses it (its namespace and router, from the register of apps/cli/runs.py), to talk to that run."""
    from apps.cli.runs import reach

    try:
        deployment = configmod.load(args.config, args.set)
        return reach(args.config, args.set, deployment) if running else deployment
    except configmod.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


def _vehicle(args, deployment: configmod.Deployment) -> str | None:
    """--vehicle, or the deployment's first; None (said why) when the deployment has no such vehicle."""
    vehicle = args.vehicle or deployment.vehicles[0]
    if vehicle not in deployment.vehicles:
        print(f"error: vehicle {vehicle!r} is not in {deployment.path} (vehicles: {deployment.vehicles})", file=sys.stderr)
        return None
    return vehicle


def _operator_link(deployment: configmod.Deployment):
    """The operator's way into the running stack (the launcher's socket, else a session of our own);
    None (said why) when there is none, or when the operator's certificate is not good (rc 2)."""
    from apps.cli.operator_link import NoStack, OperatorLink

    try:
        return OperatorLink(deployment)
    except (NoStack, configmod.ConfigError) as err:
        print(f"error: {err}", file=sys.stderr)
        if isinstance(err, configmod.ConfigError):
            sys.exit(2)
        return None


def cmd_launch(args) -> int:
    from apps.cli import ports
    from apps.cli.launcher import Launcher, new_run_dir
    from apps.cli.runs import isolate, new_run_id, runtime_folder
    from apps.cli.simrun import certificates_hold, files_hold, network, start_web
    from blimp_core.bus.recording import write_blueprint

    deployment = _load(args)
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
            print(f"error: {ports.taken_message(deployment, busy)}", file=sys.stderr)
            return 2
        run_dir = new_run_dir(deployment, args.out)
        write_blueprint(run_dir, deployment.vehicles)  # the recording's layout (merged in at stop)
        if args.web is not None:
            deployment, view = start_web(args.config, sets, deployment, run_dir, args.web)
            if view is None:
                return 2
        print(f"blimp launch: {deployment.name}; run directory {run_dir}; {network(deployment)}", flush=True)
        try:
            launcher = Launcher(deployment, run_dir, host=args.host, on_router=lock.release, run_id=run_id)
        except ValueError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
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
        print("error: --gains writes the gains into the parameter file: give it with -o FILE", file=sys.stderr)
        return 2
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
        print("error: blimp graph RUN_DIR (a run of blimp sim or blimp launch), or blimp graph --equations",
              file=sys.stderr)
        return 2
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
        print(f"error: {err}", file=sys.stderr)
        return 2
    except DAMAGE as err:
        print(f"error: {damaged(err, args.run_dir)}", file=sys.stderr)
        return 2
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


def cmd_radio(args) -> int:
    """blimp radio provision: a new radio key for the blimp of a deployment, and how to flash it."""
    import os
    from pathlib import Path

    try:
        deployment = configmod.load(args.config, args.set, check_key=False)
    except configmod.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    vehicle = args.vehicle or deployment.vehicles[0]
    if vehicle not in deployment.vehicles:
        print(f"error: --vehicle {vehicle}: not in {args.config}'s [deployment] vehicles {deployment.vehicles}",
              file=sys.stderr)
        return 2
    path = Path(args.key_file) if args.key_file else configmod.radio_key_path(deployment, vehicle)
    if path is None:
        print(f"error: {args.config}: [radio_bridge] key_file is empty: set it (e.g. key_file = "
              f"\"keys/{vehicle}.key\", relative to the file's folder) or give --key-file",
              file=sys.stderr)
        return 2
    if path.exists() and not args.force:
        print(f"error: {path} exists: it is the key the blimp is flashed with; --force makes a new one (then "
              "flash the blimp again)", file=sys.stderr)
        return 2
    key = os.urandom(16)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # a secret: this user only
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    os.chmod(path, 0o600)
    # the key itself is never printed (a terminal's scroll-back, a shared screen) nor put on a make line
    # (ps shows every user the arguments): the Makefile reads the file
    print(f"radio key written to {path} (mode 600; keep it out of version control)")
    print(f"build the board of {vehicle} with the same key:" if len(deployment.vehicles) > 1 else
          "build the blimp's board with the same key:")
    keyed = f"firmware/build/keyed-{path.stem}"
    print(f"  Fio:  make -C firmware -B avr KEY={path.resolve()}     -> {keyed}/avr/blimp-fio.hex")
    print(f"  V2:   make -C firmware -B stm32 KEY={path.resolve()}   -> {keyed}/stm32f103/blimp-v2.bin")
    print(f"then flash it (firmware/README.md; {keyed} is yours alone, 0700): the radio bridge opens a session "
          "with it at start")
    return 0


def cmd_mission(args) -> int:
    from pathlib import Path

    from blimp_core.base.messages import MISSION_TEXT, MissionCommand

    deployment = _load(args, running=True)
    vehicle = _vehicle(args, deployment)
    if vehicle is None:
        return 2
    target = mission = None
    if args.action == "goto":
        if len(args.values) != 3:
            print("error: goto needs X Y Z (m, the point Q), e.g. blimp mission goto 0.6 -0.5 3.0", file=sys.stderr)
            return 2
        target = tuple(args.values)
    if args.action == "load":
        if not args.file:
            print("error: load needs --file MISSION.toml, e.g. blimp mission load --file deploy/missions/patrol.toml",
                  file=sys.stderr)
            return 2
        from blimp_core.gnc.mission import MissionError

        try:  # what the sequencer takes: a mission command carries up to MISSION_TEXT bytes
            mission = configmod.read_regular(Path(args.file), MISSION_TEXT, MissionError, "mission file to load")
            configmod.parse_toml(mission, MissionError, args.file, "mission")
        except MissionError as err:
            print(f"error: load needs a mission TOML file: {err}", file=sys.stderr)
            return 2
    sample = MissionCommand(seq=0, stamp=0.0, command=args.action, target=target, mission=mission)
    apps = {"arm": ("sequencer", "radio_bridge"), "estop": ("sequencer", "radio_bridge")}.get(args.action, ("sequencer",))
    answering = _answering(deployment, vehicle, apps)
    if not answering:
        print(f"error: no process of {deployment.path} acts on {args.action} for {vehicle} "
              f"(it is the {' and the '.join(apps)}'s)", file=sys.stderr)
        return 2
    link = _operator_link(deployment)
    if link is None:
        return 1
    with link:
        return _request(link, topics.key(vehicle, topics.MISSION_COMMAND), sample.encode(), answering, args.action, args.timeout)


def _answering(deployment: configmod.Deployment, vehicle: str, apps: tuple[str, ...]) -> list[str]:
    """The processes of the deployment that answer a request for `vehicle` (the simulator serves all)."""
    return [name for name, p in deployment.processes.items()
            if p["app"] in apps and (p["vehicle"] == vehicle or p["app"] == "plant_sim")]


def _request(link, key: str, payload: bytes, answering: list[str], what: str, timeout: float) -> int:
    """Ask, print each node's answer; 0 when every process that acts on it accepted, 1 on a refusal or
    a process that did not answer ("sent" and exit 0 whatever happened)."""
    from blimp_core.base.messages import Answer, DecodeError

    heard: set[str] = set()
    refused = False
    for reply in link.get(key, timeout=timeout, payload=payload):
        try:
            answer = Answer.decode(reply.payload if reply.error is None else reply.error)
        except DecodeError:  # not a node's answer: Zenoh's own (a timeout, a denied query)
            print(f"error: {what}: {(reply.error or reply.payload or b'').decode(errors='replace')}", file=sys.stderr)
            refused = True
            continue
        heard.add(answer.node)
        if answer.accepted:
            print(f"{answer.node}: {answer.text}")
        else:
            print(f"error: {answer.node} refused {what}: {answer.text}", file=sys.stderr)
            refused = True
    silent = [name for name in answering if name not in heard]
    if silent:
        print(f"error: no answer to {what} from {', '.join(silent)} within {timeout:g} s; is it running? "
              "(blimp status)", file=sys.stderr)
    return 1 if refused or silent else 0


# the simulator's faults as the operator types them (mocap-dropout for mocap_dropout), and kill, the launcher's
FAULTS = ("kill", *(kind.replace("_", "-") for kind in FAULT_KINDS))


def cmd_fault(args) -> int:
    """Inject a fault into a running stack: kill a process (the launcher does it), or start a fault in
    the simulator for --duration simulated seconds."""
    from blimp_core.base.messages import FaultCommand, ProcessStatus

    deployment = _load(args, running=True)
    vehicle = _vehicle(args, deployment)
    if vehicle is None:
        return 2
    if args.kind == "kill" and args.process not in deployment.processes:
        print(f"error: kill needs a process of {deployment.path}: {', '.join(deployment.processes)}", file=sys.stderr)
        return 2
    if args.kind in ("latency", "outliers", "corruption", "frame-loss") and args.value is None:
        print(f"error: {args.kind} needs --value ({'the delay, s' if args.kind == 'latency' else 'the share of frames, 0..1'})",
              file=sys.stderr)
        return 2
    simulators = _answering(deployment, vehicle, ("plant_sim",))
    if args.kind != "kill" and not simulators:
        print(f"error: {args.kind} is injected by the simulator, and {deployment.path} has none (a lab flies "
              "real faults; blimp fault kill works everywhere)", file=sys.stderr)
        return 2
    link = _operator_link(deployment)
    if link is None:
        return 1
    try:
        if args.kind == "kill":
            for reply in link.get(topics.launcher_key(deployment.name, args.process, kill=True), timeout=args.timeout):
                if reply.error is not None:
                    print(f"error: {reply.error.decode(errors='replace')}", file=sys.stderr)
                    return 1
                status = ProcessStatus.decode(reply.payload)
                print(f"killed {status.name} (pid {status.pid}); the launcher restarts it")
                return 0
            print(f"error: no launcher of deployment {deployment.name!r} answered; is it running?", file=sys.stderr)
            return 1
        sample = FaultCommand(seq=0, stamp=0.0, kind=args.kind.replace("-", "_"), duration=args.duration,
                              value=args.value or 0.0)
        return _request(link, topics.key(vehicle, topics.SIM_FAULT), sample.encode(), simulators, args.kind, args.timeout)
    except ValueError as err:  # FaultCommand's checks: a duration or value out of range
        print(f"error: {err}", file=sys.stderr)
        return 2
    finally:
        link.close()


def cmd_status(args) -> int:
    from apps.cli.operator_link import NoStack
    from apps.cli.simrun import network
    from apps.cli.status import collect, flight_line, format_table

    deployment = _load(args, running=True)
    try:
        flights: dict = {}
        rows = collect(deployment, args.timeout, flights)
        print(f"deployment {deployment.name}: {network(deployment)}")
        print(format_table(rows))
        for vehicle in sorted(flights):
            print(flight_line(vehicle, flights[vehicle]))
    except NoStack as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except configmod.ConfigError as err:  # the operator's certificate
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


def cmd_gains(args) -> int:
    from blimp_core.gnc import gains
    from blimp_core.models import params

    model = params.ALTITUDE_SETS[args.vehicle]
    if args.params:  # the identified model (thesis 3.4 after 2.6): its gains go into its file
        try:
            loaded = params.load_param_file(args.params)
        except params.ParamError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        if "altitude" not in loaded:
            print(f"error: {args.params}: no [altitude] table to synthesise for (blimp identify altitude ... -o "
                  f"{args.params} writes one)", file=sys.stderr)
            return 2
        model = loaded["altitude"]
    try:
        filt = gains.synthesize_filter_gain(model, decay=args.filter_decay)
        if args.controller_decay is None:
            choice = gains.choose_controller_decay(model)
            decay, ctrl, why = choice.decay, choice.result, choice.describe()
        else:
            decay = args.controller_decay
            ctrl = gains.synthesize_controller_gain(model, decay=decay)
            why = (f"decay {decay:g} 1/s as given: a {gains.STEP:g} m step of the reference asks "
                   f"{gains.step_peak_command(model, ctrl.gain):.0f} of u_max {model.u_max}")
    except RuntimeError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(f"altitude gains for {args.params or args.vehicle} (cm units, as in the thesis)")
    print(gains.format_result(f"filter L, LMI (3.29) with decay {args.filter_decay}", filt, ""))
    print(gains.format_result(f"controller K_z, LMI (3.35) with decay {decay:g}", ctrl, "per cm"))
    print(f"  {why}")
    print(f"  K_z in SI: [{ctrl.gain[0] * 100:.4g}, {ctrl.gain[1] * 100:.4g}] per m, per m/s")
    checks = [filt, ctrl]
    if args.vehicle == "prototype" and not args.params:  # the thesis's printed gains are the prototype's
        thesis_f = gains.check_filter(model, *gains.THESIS_FILTER)
        thesis_c = gains.check_controller(model, *gains.THESIS_CONTROLLER)
        print(gains.format_result("thesis (3.30)", thesis_f, ""))
        print(gains.format_result("thesis (3.36)", thesis_c, "per cm"))
        checks += [thesis_f, thesis_c]
    if not all(c.holds for c in checks):
        return 1
    if args.params:
        from pathlib import Path

        from apps.cli.identify_cmd import IdentifyError, write_params

        table = {"altitude_K": [round(k * gains.CM_PER_M, 6) for k in ctrl.gain], "altitude_L": [round(v, 6) for v in filt.gain],
                 "filter_decay": args.filter_decay, "controller_decay": decay}
        try:
            write_params(Path(args.params), {"gains": table})
        except IdentifyError as err:
            print(f"error: {err}", file=sys.stderr)
            return 1
        print(f"written: [gains] in {args.params} (the controllers fly them with [vehicle] params_file = that file)")
    return 0


def print_push_sweep(spec, results) -> int:
    print(f"{spec.name}: {spec.push:g} N for {spec.push_duration:g} s at {spec.push_time:g} s, from {len(results)} directions")
    print("  degrees   peak (cm)   back within 10 cm after (s)   heading excursion (rad)")
    for r in results:
        print(f"  {r.degrees:7.1f}   {100 * r.peak:9.1f}   {r.back_after:27.1f}   {r.heading_excursion:23.2f}")
    print(f"  worst     {100 * max(r.peak for r in results):9.1f}   {max(r.back_after for r in results):27.1f}   "
          f"{max(r.heading_excursion for r in results):23.2f}")
    return 0


def cmd_scenario(args) -> int:
    from dataclasses import replace

    from apps.cli import inprocess
    from blimp_core.analysis import scenarios

    try:
        if args.file:
            spec = scenarios.load_scenario_file(args.file)
        elif args.name in scenarios.NAMED:
            spec = scenarios.NAMED[args.name]
        else:  # no name ran altitude-1 without saying so
            known = ", ".join(scenarios.NAMED)
            what = f"unknown scenario {args.name!r}" if args.name else "which scenario?"
            print(f"error: {what} (known: {known}; or --file SCENARIO.toml)", file=sys.stderr)
            return 2
        if args.no_compensation:
            if not hasattr(spec, "compensation"):
                print(f"error: --no-compensation does not apply to {spec.name}", file=sys.stderr)
                return 2
            spec = replace(spec, compensation=False)
        if isinstance(spec, scenarios.FlightScenario) and spec.push_directions:
            return print_push_sweep(spec, inprocess.push_sweep(spec))
        rows, columns = inprocess.run_scenario(spec)
        if args.csv:
            scenarios.write_csv(rows, args.csv, columns)
        if args.plot:
            plot = scenarios.plot_altitude if isinstance(spec, scenarios.AltitudeScenario) else scenarios.plot_planar
            comp = getattr(spec, "compensation", True)
            plot(rows, args.plot, f"{spec.name} ({'with' if comp else 'without'} disturbance compensation)")
    except (scenarios.ScenarioError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if isinstance(spec, scenarios.FlightScenario):
        reached = sorted({int(r["waypoint"]) for r in rows if r["waypoint"] >= 0})
        print(f"{spec.name}: {rows[-1]['t']:.1f} s simulated; waypoints visited {[i + 1 for i in reached]}")
    elif isinstance(spec, scenarios.PlanarScenario):
        print(f"{spec.name}: {len(rows)} steps, {rows[-1]['t']:.0f} s; max Q error over the last 50 s: "
              f"{100 * scenarios.settled_error(spec, rows):.2f} cm")
    else:
        worst = scenarios.settled_error(spec, rows)
        print(f"{spec.name}: {len(rows)} steps, {rows[-1]['t']:.0f} s; max |z - z_ref| over the last 50 s: "
              f"{100 * worst:.2f} cm; final d_z_hat {rows[-1]['d_z_hat']:.2f} (true {rows[-1]['d_z']:.2f})")
    for what, path in (("csv", args.csv), ("plot", args.plot)):
        if path:
            print(f"{what}: {path}")
    return 0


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
                   help="instead: the thesis figures of chapters 3 and 4 (all, or the scenarios named)")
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
    except (UnsafeFolder, configmod.ConfigError) as err:  # e.g. the launcher refused a rogue router
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
