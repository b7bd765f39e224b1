"""A run directory's JSON files as the CLI reads them, each held to the shape blimp writes there
(read_json), and the summary a simulated run ends with (summarise), written by `blimp sim` and, for a
killed run, by `blimp recover`."""

from __future__ import annotations

import json
import math
from pathlib import Path

from blimp_core.base import config as configmod
from blimp_core.bus import rundir
from blimp_core.gnc.planar import point_q


class ReportError(ValueError):
    """A run's file is not what blimp writes there (named with its path)."""


# The JSON files of a run the report reads, and the type of each value blimp writes there (a map's or a
# list's items too): a file that says otherwise is named as damaged, not met as an AttributeError later.
_NUMBER = (int, float)
_COUNTS = (dict, _NUMBER)
SHAPES: dict[str, dict[str, tuple]] = {
    rundir.LAUNCH: {"command": (str,), "deployment": (str,), "config": (str,), "overrides": (list, str),
                    "run_id": (str,), "namespace": (str,), "processes": (list, str)},
    rundir.SUMMARY: {"completed": (bool,), "vehicles": (dict, dict), "lockstep_timeouts": ((int, type(None)),),
                     "simulated_s": ((*_NUMBER, type(None)),), "wall_s": (_NUMBER,), "ended": (str,),
                     "rejected_by_node": (dict, dict), "foreign_by_node": (dict, int)},
    rundir.SIM_FIGURES: {"completed": (bool,), "vehicles": (dict, dict), "wall_s": (_NUMBER,),
                         "simulated_s": (_NUMBER,), "lockstep_timeouts": (int,)},
    "mission": {"mission": ((str, type(None)),), "state": (str,), "completed": (bool,), "arrivals": (list, dict),
                "waypoints": (list, dict), "message": (str,), "flying": (str,), "failsafes": (list, list)},
    "health": {"node": (str,), "vehicle": (str,), "pid": (int,), "deadline_misses": (int,), "received": _COUNTS,
               "rejected": _COUNTS, "events": _COUNTS},
}


def _shape_of(path: Path) -> dict[str, tuple]:
    if path.parent.name == "health":
        return SHAPES["health"]
    return SHAPES["mission"] if path.name.startswith("mission-") else SHAPES.get(path.name, {})


def read_json(path: Path, unread: list[str] | None = None) -> dict:
    """A run's JSON file (launch, summary, a vehicle's progress, a node's health) as a map; {} when the
    run has none, and when it is not whole JSON (written as the run was stopped: a half-written
    summary.json must not block the whole report while a missing one is accepted), said in `unread`.
    ReportError naming the file and the value when it is not what blimp writes there (SHAPES)."""
    rundir.reading(path)
    if not path.exists():
        return {}
    try:
        content = json.loads(path.read_text())
    except (ValueError, RecursionError) as err:
        why = "nested deeper than Python reads" if isinstance(err, RecursionError) else str(err)
        if unread is None:
            raise ReportError(f"{path}: not JSON ({why})") from None
        unread.append(f"{path.name}: not whole JSON ({why}; written as the run was stopped?): reported without it")
        return {}
    except OSError as err:
        raise ReportError(f"{path}: cannot read it ({err.strerror})") from None
    if not isinstance(content, dict):
        raise ReportError(f"{path}: a JSON {type(content).__name__}, not the map blimp writes there")
    for key, (kind, *item) in _shape_of(path).items():
        if key not in content:
            continue
        value = content[key]
        items = value.values() if isinstance(value, dict) else value if isinstance(value, list) else ()
        if (isinstance(value, bool) and kind != bool and bool not in (kind if isinstance(kind, tuple) else (kind,))) \
                or not isinstance(value, kind) or (item and not all(isinstance(v, item[0]) for v in items)):
            raise ReportError(f"{path}: {key} is {json.dumps(value)[:60]}, not what blimp writes there")
    return content


def summarise(deployment: configmod.Deployment, run_dir: Path, wall: float) -> dict:
    """summary.json of a simulated run: completion, each arrival with the true Q there and its true error,
    the simulator's figures and the nodes' counts from their health files."""
    figures = run_dir / rundir.SIM_FIGURES
    sim = json.loads(figures.read_text()) if figures.exists() else {}
    vehicles = {}
    for vehicle in deployment.vehicles:
        truth_path = rundir.truth_path(run_dir, vehicle, len(deployment.vehicles))
        mission_path = rundir.progress_path(run_dir, vehicle)
        mission = json.loads(mission_path.read_text()) if mission_path.exists() else {"arrivals": []}
        truth = rundir.read_truth(truth_path) if truth_path.exists() else None
        arrivals = []
        for a in mission["arrivals"]:
            entry = {"waypoint": a["waypoint"], "time": a["time"], "error_measured": a["error"]}
            if truth:
                k = min(range(len(truth["t"])), key=lambda i: abs(truth["t"][i] - a["time"]))
                psi = truth["psi"][k]
                if deployment["vehicle"]["sensing"] == "ultrasonic":  # altitude only: its set points stand at Q = 0
                    entry["true_q"] = [0.0, 0.0, truth["z"][k]]
                else:
                    entry["true_q"] = [*point_q(truth["x"][k], truth["y"][k], psi), truth["z"][k]]
                if a.get("target"):
                    entry["error_true"] = math.dist(entry["true_q"], a["target"])
            arrivals.append(entry)
        vehicles[vehicle] = {"mission": mission.get("mission"), "completed": bool(mission.get("completed")),
                             "arrivals": arrivals, **sim.get("vehicles", {}).get(vehicle, {})}
    health = [json.loads(p.read_text()) for p in sorted((run_dir / "health").glob("*.json"))]
    return {
        "completed": bool(sim.get("completed")) and all(v["completed"] for v in vehicles.values()),
        "vehicles": vehicles,
        "lockstep_timeouts": sim.get("lockstep_timeouts"),
        "steps": sim.get("steps"),
        "simulated_s": sim.get("simulated_s"),
        "wall_s": wall,
        "sim_per_wall": sim.get("sim_per_wall"),
        "deadline_misses": sum(h["deadline_misses"] for h in health),
        "rejected_samples": sum(sum(h["rejected"].values()) for h in health),
        "foreign_samples": sum(h.get("events", {}).get("foreign_samples", 0) for h in health),
        "foreign_by_node": {f"{h['vehicle']}/{h['node']}": h["events"]["foreign_samples"] for h in health
                            if h.get("events", {}).get("foreign_samples")},
        "rejected_by_node": {f"{h['vehicle']}/{h['node']}": h["rejected"] for h in health if h["rejected"]},
    }
