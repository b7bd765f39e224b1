"""`blimp mission`, `blimp fault` and `blimp status`: requests to a running stack, each a Zenoh query
answered by the nodes that act on it (what they will do, or why not), and the live nodes' table."""

from __future__ import annotations

import sys

from apps.cli.common import CliError, load_deployment, operator_link, vehicle_of
from blimp_core.base import config as configmod
from blimp_core.base import topics
from blimp_core.base.messages import FAULT_KINDS


def cmd_mission(args) -> int:
    from pathlib import Path

    from blimp_core.base.messages import MISSION_TEXT, MissionCommand

    deployment = load_deployment(args, running=True)
    vehicle = vehicle_of(args, deployment)
    target = mission = None
    if args.action == "goto":
        if len(args.values) != 3:
            raise CliError("goto needs X Y Z (m, the point Q), e.g. blimp mission goto 0.6 -0.5 3.0")
        target = tuple(args.values)
    if args.action == "load":
        if not args.file:
            raise CliError("load needs --file MISSION.toml, e.g. blimp mission load --file deploy/missions/patrol.toml")
        from blimp_core.gnc.mission import MissionError

        try:  # what the sequencer takes: a mission command carries up to MISSION_TEXT bytes
            mission = configmod.read_regular(Path(args.file), MISSION_TEXT, MissionError, "mission file to load")
            configmod.parse_toml(mission, MissionError, args.file, "mission")
        except MissionError as err:
            raise CliError(f"load needs a mission TOML file: {err}") from None
    sample = MissionCommand(seq=0, stamp=0.0, command=args.action, target=target, mission=mission)
    apps = {"arm": ("sequencer", "radio_bridge"), "estop": ("sequencer", "radio_bridge")}.get(args.action, ("sequencer",))
    answering = _answering(deployment, vehicle, apps)
    if not answering:
        raise CliError(f"no process of {deployment.path} acts on {args.action} for {vehicle} "
                       f"(it is the {' and the '.join(apps)}'s)")
    link = operator_link(deployment)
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

    deployment = load_deployment(args, running=True)
    vehicle = vehicle_of(args, deployment)
    if args.kind == "kill" and args.process not in deployment.processes:
        print(f"error: kill needs a process of {deployment.path}: {', '.join(deployment.processes)}", file=sys.stderr)
        return 2
    if args.kind in ("latency", "outliers", "corruption", "frame-loss") and args.value is None:
        what = "the delay, s" if args.kind == "latency" else "the share of frames, 0..1"
        raise CliError(f"{args.kind} needs --value ({what})")
    simulators = _answering(deployment, vehicle, ("plant_sim",))
    if args.kind != "kill" and not simulators:
        raise CliError(f"{args.kind} is injected by the simulator, and {deployment.path} has none (a lab flies "
                       "real faults; blimp fault kill works everywhere)")
    link = operator_link(deployment)
    try:
        if args.kind == "kill":
            for reply in link.get(topics.launcher_key(deployment.name, args.process, kill=True), timeout=args.timeout):
                if reply.error is not None:
                    raise CliError(reply.error.decode(errors="replace"), 1)
                status = ProcessStatus.decode(reply.payload)
                print(f"killed {status.name} (pid {status.pid}); the launcher restarts it")
                return 0
            raise CliError(f"no launcher of deployment {deployment.name!r} answered; is it running?", 1)
        sample = FaultCommand(seq=0, stamp=0.0, kind=args.kind.replace("-", "_"), duration=args.duration,
                              value=args.value or 0.0)
        return _request(link, topics.key(vehicle, topics.SIM_FAULT), sample.encode(), simulators, args.kind, args.timeout)
    except ValueError as err:  # FaultCommand's checks: a duration or value out of range
        raise CliError(str(err)) from None
    finally:
        link.close()


def cmd_status(args) -> int:
    from apps.cli.operator_link import NoStack
    from apps.cli.simrun import network
    from apps.cli.status import collect, flight_line, format_table

    deployment = load_deployment(args, running=True)
    try:
        flights: dict = {}
        rows = collect(deployment, args.timeout, flights)
        print(f"deployment {deployment.name}: {network(deployment)}")
        print(format_table(rows))
        for vehicle in sorted(flights):
            print(flight_line(vehicle, flights[vehicle]))
    except NoStack as err:
        raise CliError(str(err), 1) from None
    return 0
