"""The rules that hold across the nodes of one deployment, checked when it loads, before anything starts:
the room and the start inside it, composed processes, one switch for each path (the simulator's and the
bridges' ends agree), per-vehicle keys for a fleet, a serial port shared only within one process, the
pipelined lockstep's needs, the ultrasonic chain's rate, and TLS that is whole or absent. Each returns what
is wrong in words for the person who wrote the file (None: it holds)."""

from __future__ import annotations

import re
from typing import Any

from blimp_core.base.keys import ConfigError
from blimp_core.base.sections import COMPOSABLE, SECTIONS, ULTRASONIC_RATE, vehicle_value

def outside_the_room(sections: dict[str, dict[str, Any]]) -> str | None:
    """A room with a corner not below the other, or a simulated start outside it (the simulator flew it,
    or died with a traceback in its log on a start of two numbers)."""
    lo, hi = sections["flight"]["volume_min"], sections["flight"]["volume_max"]
    if any(a >= b for a, b in zip(lo, hi)):
        return f"[flight] volume_min {lo} must be below volume_max {hi} on every axis"
    start = sections["sim"]["start"]
    if any(not a <= c <= b for a, c, b in zip(lo, start[:3], hi)):
        return (f"[sim] start {start}: x, y, z outside the room [flight] volume_min {lo} .. volume_max {hi}")
    return None


def composed_processes(processes: dict[str, dict[str, Any]], disabled: set[str], sections: dict[str, dict[str, Any]],
              where: str) -> dict:
    """Take the composed processes (app = "compose") out of the node table, checking what they run: nodes
    of this file, each in one composed process at most, on its host, that can share a loop (of any vehicle:
    a fleet's bridges share one process). Nodes
    disabled ([processes.<n>] enabled = false: blimp experiment's) are not run; nor is a composed
    process left with none."""
    composed = {name: processes.pop(name) for name in [n for n, p in processes.items() if p["app"] == "compose"]}
    taken: dict[str, str] = {}
    for name, spec in list(composed.items()):
        label = f"{where}: [processes.{name}] nodes"
        if spec["nodes"] and all(node in disabled for node in spec["nodes"]):
            del composed[name]
            continue
        spec["nodes"] = [node for node in spec["nodes"] if node not in disabled]
        if not spec["nodes"]:
            raise ConfigError(f"{label}: a composed process runs at least one node of [processes]")
        for node in spec["nodes"]:
            member = processes.get(node)
            if member is None:
                raise ConfigError(f"{label}: {node!r} is not a process of this file ({', '.join(processes)})")
            if member["app"] not in COMPOSABLE:
                raise ConfigError(f"{label}: {node!r} ({member['app']}) runs a loop of its own; composable: "
                                  f"{', '.join(COMPOSABLE)}")
            if node in taken:
                raise ConfigError(f"{label}: {node!r} is run by [processes.{taken[node]}] already")
            if member["host"] != spec["host"]:  # nodes of several vehicles may share one (a fleet's bridges)
                raise ConfigError(f"{label}: {node!r} runs on host {member['host']!r}, not {spec['host']!r} as the "
                                  "composed process")
            taken[node] = name
        if sections["zenoh"]["tls_root_ca"]:  # one session, one certificate: the ACL could not tell the nodes apart
            raise ConfigError(f"{label}: composed nodes share one Zenoh session, so one TLS identity; not with "
                              "[zenoh] tls_root_ca (run them as processes of their own)")
    return composed


# The switches said from both ends in a simulated deployment: the simulator's key, the bridge's (its app,
# section, key), and the bridge's value for each of the simulator's
SWITCHES = (("mocap", "mocap_bridge", "source", {"zenoh": "sim", "natnet": "natnet"}),
            ("radio", "radio_bridge", "transport", {"zenoh": "sim", "serial": "serial"}))


def one_switch_each(raw: dict, sections: dict[str, dict[str, Any]], processes: dict) -> str | None:
    """In a deployment with the simulator and a bridge, how the simulated poses (or radio frames) travel
    is one switch, said from either end: [sim] mocap = "zenoh" | "natnet" and [mocap_bridge]
    source = "sim" | "natnet" ([sim] radio and [radio_bridge] transport likewise), so the one given sets
    the other (alone, [sim] mocap = "natnet" left a bridge waiting on blimp/<v>/sim/mocap for frames
    that never came); both given and disagreeing: an error naming both."""
    apps = {p["app"] for p in processes.values()}
    for sim_key, bridge, bridge_key, bridge_value in SWITCHES:
        if not {"plant_sim", bridge} <= apps:
            continue
        sim_value, value = sections["sim"][sim_key], sections[bridge][bridge_key]
        given_sim, given_bridge = sim_key in raw.get("sim", {}), bridge_key in raw.get(bridge, {})
        if given_sim and given_bridge and bridge_value[sim_value] != value:
            return (f"[sim] {sim_key} = {sim_value!r} and [{bridge}] {bridge_key} = {value!r} disagree: give one of "
                    "them (the other follows)")
        if given_bridge and not given_sim:
            sections["sim"][sim_key] = next(k for k, v in bridge_value.items() if v == value)
        else:
            sections[bridge][bridge_key] = bridge_value[sim_value]
    return None


def per_vehicle_problem(sections: dict[str, dict[str, Any]]) -> str | None:
    """A per-vehicle table names each vehicle, and no other; every dest64 is 16 hex digits (a fleet
    through one host XBee, each blimp its own address and key)."""
    vehicles = sections["deployment"]["vehicles"]
    for section, keys in SECTIONS.items():
        for key in [k for k, spec in keys.items() if spec.per_vehicle and isinstance(sections[section][k], dict)]:
            table = sections[section][key]
            unknown = [v for v in table if v not in vehicles]
            if unknown:
                return f"[{section}] {key}: {unknown[0]!r} is not in [deployment] vehicles {vehicles}"
            missing = [v for v in vehicles if v not in table]
            if missing:
                return f"[{section}] {key}: no value for vehicle {missing[0]!r} (a table names every vehicle)"
    for vehicle in vehicles:
        dest64 = vehicle_value(sections, "radio_bridge", "dest64", vehicle)
        if not re.fullmatch(r"[0-9A-Fa-f]{16}", dest64):
            return (f"[radio_bridge] dest64{'' if len(vehicles) == 1 else f' of {vehicle}'}: {dest64!r} is not a 64-bit "
                    "address (16 hex digits: SH then SL of the blimp's XBee, e.g. \"0013A20040B1A2C3\")")
    return None


def shared_port_problem(sections: dict[str, dict[str, Any]], processes: dict, composed: dict) -> str | None:
    """Blimps reached through one serial port share its host XBee: their radio bridges run in one process
    (one of them can open the port) and each has its own address (the host routes their reports by it)."""
    if sections["radio_bridge"]["transport"] != "serial":
        return None
    by_port: dict[str, list[str]] = {}
    for name, proc in processes.items():
        if proc["app"] == "radio_bridge":
            by_port.setdefault(vehicle_value(sections, "radio_bridge", "serial_port", proc["vehicle"]), []).append(name)
    for port, names in by_port.items():
        if len(names) < 2:
            continue
        holders = {next((c for c, spec in composed.items() if name in spec["nodes"]), name) for name in names}
        if len(holders) > 1:
            return (f"[processes.{', '.join(sorted(holders))}]: the radio bridges {', '.join(names)} share serial_port "
                    f"{port!r} (one host XBee), which one process can open: run them in one composed process "
                    f"(app = \"compose\", nodes = {names})")
        vehicles = [processes[name]["vehicle"] for name in names]
        if sections["radio_bridge"]["api_mode"] == 0:
            return (f"[radio_bridge] api_mode = 0: a module in transparent mode sends to its one DH/DL, so the blimps "
                    f"of {', '.join(vehicles)} cannot share serial_port {port!r}: api_mode = 1 or 2")
        addresses = [vehicle_value(sections, "radio_bridge", "dest64", v).upper() for v in vehicles]
        if len(set(vehicles)) < len(vehicles) or len(set(addresses)) < len(addresses):
            return (f"[radio_bridge] dest64: the blimps of {', '.join(vehicles)} share serial_port {port!r} but not "
                    "each its own address (the host XBee tells them apart by it): dest64 = { "
                    + ", ".join(f'{v} = "..."' for v in vehicles) + " }")
    return None


def pipelining_problem(sections: dict[str, dict[str, Any]]) -> str | None:
    """[sim] loop_delay: a whole number of steps, in lockstep, with the poses and frames on the bus (the
    simulator holds each frame for its step and sends an older pose again; NatNet frames and the
    emulated serial line carry only the newest)."""
    sim = sections["sim"]
    if not sim["loop_delay"]:
        return None
    steps = sim["loop_delay"] * sim["rate"]
    if abs(steps - round(steps)) > 1e-6:
        return (f"[sim] loop_delay: {sim['loop_delay']} s is {steps:.2f} steps at [sim] rate {sim['rate']:g} Hz; "
                f"make it a whole number of steps (e.g. {round(steps) / sim['rate']:g})")
    if not sim["lockstep"]:
        return "[sim] loop_delay pipelines lockstep; free-running (lockstep = false) has the real delay already"
    if sim["mocap"] != "zenoh" or sim["radio"] != "zenoh":
        return (f"[sim] loop_delay needs [sim] mocap = \"zenoh\" and radio = \"zenoh\" (not {sim['mocap']!r} / "
                f"{sim['radio']!r}): NatNet frames and the emulated serial line carry only the newest step")
    return None


def ultrasonic_problem(sections: dict[str, dict[str, Any]], processes: dict) -> str | None:
    """[vehicle] sensing = "ultrasonic": the chain steps once per reading, so its rates are the sensor's."""
    if sections["vehicle"]["sensing"] != "ultrasonic":
        return None
    if sections["controllers"]["rate"] != ULTRASONIC_RATE:
        return (f"[controllers] rate = {sections['controllers']['rate']:g}: with [vehicle] sensing = \"ultrasonic\" "
                f"the chain runs once per range reading, set it to {ULTRASONIC_RATE:g}")
    planar = sorted(name for name, p in processes.items() if p["app"] in ("mocap_bridge", "planar_controller"))
    if planar:
        return (f"[processes.{planar[0]}]: with [vehicle] sensing = \"ultrasonic\" nothing measures the blimp's "
                f"planar motion: leave out {', '.join(planar)} (the planar motors stay zero)")
    simulated = any(p["app"] == "plant_sim" for p in processes.values())
    if simulated and sections["sim"]["rate"] != ULTRASONIC_RATE:
        return (f"[sim] rate = {sections['sim']['rate']:g}: with [vehicle] sensing = \"ultrasonic\" the simulator "
                f"steps once per range reading, set it to {ULTRASONIC_RATE:g}")
    if simulated and sections["sim"]["plant"] != "altitude":
        return '[sim] plant: with [vehicle] sensing = "ultrasonic" only plant = "altitude" has no planar motion to leave unmeasured'
    if len(sections["sim"]["delay"]) != 3:
        return "[sim] delay: expected [mean, amplitude, omega]"
    return None


def half_secure(sections: dict[str, dict[str, Any]]) -> list[str]:
    """What leaves a way around mutual TLS and the router's access control, when TLS keys are set: a
    node in peer mode listens for direct links (plain, and never checked by the router's ACL: measured,
    an unauthenticated peer put armed frames that way), a plain endpoint, no ACL at all."""
    z, router = sections["zenoh"], sections["router"]
    if not (z["tls_root_ca"] or z["tls_identity_dir"]):
        return []
    out = []
    if not (z["tls_root_ca"] and z["tls_identity_dir"]):
        out.append("tls_root_ca and tls_identity_dir go together")
    if z["mode"] != "client":
        out.append(f'mode = "{z["mode"]}": each node would also take direct peer links, which bypass the router\'s '
                   'access control (set mode = "client")')
    plain = [e for e in z["connect"] + router["listen"] if not e.startswith("tls/")]
    if plain:
        out.append(f"endpoints {plain} are not tls/ (every link through the router must be mutual TLS)")
    if not router["acl"]:
        out.append('[router] acl is empty: any certified identity may put motor commands and radio frames '
                   '(set acl = "deploy/zenoh/acl.json5")')
    return out


# ---------------------------------------------------------------- what the deployment says, derived
