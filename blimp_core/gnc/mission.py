"""Missions: their files, parsed and checked against the flight volume (thesis 5.5).

A mission file (deploy/missions/*.toml):

    [mission]
    name = "waypoints"
    loop = false               # once, or around again
    speed = 0.15               # m/s: the legs are cubic time polynomials (4.19) of this mean speed
    yaw_tolerance = 0.1        # rad
    [[waypoint]]
    name = "W1"
    position = [0.30, 0.0, 1.80]   # of the point Q: s, r, z (m, world frame)
    threshold = 0.10           # m, arrival
    hold = 0.0                 # s to stay once arrived (and aligned); the next leg goes on from the
                               # waypoint once the reference has come to rest there
    yaw = 1.57                 # optional, rad: align before going on
    path = "exact"             # optional: how the leg to it is flown (below); the mission's by default
    # [mission] arrival_margin = 0.005: arrival when the measured Q is within threshold - margin
    # [mission] path = "q" (the default): each leg a cubic of Q's reference, the point-Q law on it;
    #   "exact": each leg with planar motion a flat trajectory of the body centre at 1.5 x speed (the cubic's
    #   peak), flown by the exact controller of 4.2.1.1 (blimp_core/gnc/exact_leg.py), the hull turned to
    #   the leg's heading first; a leg without planar motion stays a cubic

An altitude mission (the prototype, no planar sensing: [vehicle] sensing = "ultrasonic") has set points
in z only, each a step of the reference (the thesis's tests 3.5.2-3.5.4) unless [mission] speed is
given (then cubic legs of that mean speed):

    [mission]
    name = "altitude"
    kind = "altitude"
    [[setpoint]]
    name = "Z1"
    z = 2.0                    # m
    threshold = 0.10           # m, arrival
    hold = 200.0               # s to stay once arrived

The flight volume (the room, a box shrunk by a margin) comes from the deployment. A mission with a
bad waypoint is refused at load with the waypoint and the problem named; no set point outside the
volume is ever produced (legs between two points inside a box stay inside it, and operator targets
are checked the same way).

The sequencer that flies a mission is blimp_core/gnc/sequencer.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from blimp_core.base.config import read_toml


class MissionError(ValueError):
    """A mission (or an operator target) that must not be flown; names the waypoint and the problem."""


@dataclass(frozen=True)
class Volume:
    """The flight volume: a box [lo, hi] shrunk by `margin` on every side."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    margin: float = 0.0

    @classmethod
    def from_section(cls, section: dict) -> "Volume":
        """From a deployment's [flight] section (volume_min, volume_max, margin)."""
        lo, hi = tuple(section["volume_min"]), tuple(section["volume_max"])
        if len(lo) != 3 or len(hi) != 3 or any(a >= b for a, b in zip(lo, hi)):
            raise MissionError(f"[flight] volume_min {list(lo)} and volume_max {list(hi)} must be 3 coordinates, "
                               "min < max on every axis")
        if any(b - a <= 2 * section["margin"] for a, b in zip(lo, hi)):
            raise MissionError(f"[flight] margin {section['margin']} leaves no room to fly")
        return cls(lo, hi, section["margin"])

    def problem(self, p) -> str | None:
        """Why p is not inside the volume, or None."""
        for axis, value, lo, hi in zip("xyz", p, self.lo, self.hi):
            if not lo + self.margin <= value <= hi - self.margin:
                return (f"{axis} = {value:g} m is outside the flight volume "
                        f"[{lo + self.margin:g}, {hi - self.margin:g}] (room minus a {self.margin:g} m margin)")
        return None

    def clamp(self, p) -> tuple[float, float, float]:
        return tuple(min(hi - self.margin, max(lo + self.margin, v)) for v, lo, hi in zip(p, self.lo, self.hi))


@dataclass(frozen=True)
class Waypoint:
    name: str
    position: tuple[float, float, float]
    threshold: float = 0.10
    hold: float = 0.0
    yaw: float | None = None
    path: str | None = None  # how the leg to this waypoint is flown (PATHS); None: the mission's


PATHS = ("q", "exact")  # a leg: a cubic of Q's reference (the point-Q law), or a flat trajectory of the centre


@dataclass(frozen=True)
class Mission:
    name: str
    waypoints: tuple[Waypoint, ...]
    loop: bool = False
    speed: float = 0.15
    yaw_tolerance: float = 0.1
    takeoff_altitude: float | None = None
    arrival_margin: float = 0.005  # m: arrival needs the measured Q within threshold - margin (3 sigma
    # of 1 mm mocap noise on three axes), so that the true Q is within the threshold
    altitude_only: bool = False  # set points in z (s = r = 0): no yaw alignment, no yaw hold
    steps: bool = False  # the reference jumps to each point (no cubic legs)
    path: str = "q"  # how the legs are flown (PATHS), where a waypoint does not say

    def path_to(self, waypoint: Waypoint) -> str:
        return waypoint.path or self.path


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MissionError(f"{where}: expected a number, got {value!r}")
    return float(value)


def _altitude_waypoints(raw: dict, volume: Volume, where: str) -> list[dict]:
    """[[setpoint]] z, threshold, hold -> waypoints at (0, 0, z), z checked against the volume's heights."""
    items = raw.get("setpoint", [])
    if not isinstance(items, list) or not items:
        raise MissionError(f"{where}: an altitude mission needs at least one [[setpoint]]")
    out = []
    for i, item in enumerate(items, 1):
        label = f"{where}: setpoint {item.get('name', f'#{i}') if isinstance(item, dict) else f'#{i}'}"
        if not isinstance(item, dict):
            raise MissionError(f"{label}: must be a table")
        for key in item:
            if key not in ("name", "z", "threshold", "hold"):
                raise MissionError(f"{label}: unknown key {key!r} (known: name, z, threshold, hold)")
        if "z" not in item:
            raise MissionError(f"{label}: needs z, the altitude in m")
        z = _number(item["z"], f"{label} z")
        problem = _Heights(volume).problem((0.0, 0.0, z))
        if problem:
            raise MissionError(f"{label}: {problem}")
        out.append({"name": item.get("name", f"#{i}"), "position": [0.0, 0.0, z],
                    **{k: item[k] for k in ("threshold", "hold") if k in item}})
    return out


MAX_WAYPOINTS = 1000  # a room's mission is tens; each is checked, timed and reported, and a node starts with its mission


def parse_mission(raw: dict, volume: Volume, where: str = "mission") -> Mission:
    head = raw.get("mission", {})
    if not isinstance(head, dict):
        raise MissionError(f"{where}: [mission] must be a table")
    kind = head.get("kind", "waypoints")
    if kind not in ("waypoints", "altitude"):
        raise MissionError(f"{where}: [mission] kind {kind!r}: expected 'waypoints' or 'altitude'")
    if kind == "altitude":
        for key in raw:
            if key not in ("mission", "setpoint"):
                raise MissionError(f"{where}: unknown table [{key}] for an altitude mission (known: mission, setpoint)")
        if "takeoff_altitude" in head:
            raise MissionError(f"{where}: [mission] takeoff_altitude: an altitude mission's first set point is its takeoff")
        plain = {k: v for k, v in head.items() if k != "kind"}
        mission = parse_mission({"mission": {"speed": 1.0, **plain},
                                 "waypoint": _altitude_waypoints(raw, volume, where)}, _Heights(volume), where)
        return replace(mission, altitude_only=True, steps="speed" not in head)
    for key in head:
        if key not in ("name", "kind", "loop", "speed", "yaw_tolerance", "takeoff_altitude", "arrival_margin", "path"):
            raise MissionError(f"{where}: [mission] unknown key {key!r}")
    for key in raw:
        if key not in ("mission", "waypoint"):
            raise MissionError(f"{where}: unknown table [{key}] (known: mission, waypoint)")
    items = raw.get("waypoint", [])
    if not isinstance(items, list) or not items:
        raise MissionError(f"{where}: needs at least one [[waypoint]]")
    if len(items) > MAX_WAYPOINTS:
        raise MissionError(f"{where}: {len(items)} waypoints, more than a mission may have ({MAX_WAYPOINTS}); "
                           "split it into missions loaded one after the other (blimp mission load)")
    waypoints = []
    for i, item in enumerate(items, 1):
        name = str(item.get("name", f"#{i}")) if isinstance(item, dict) else f"#{i}"
        label = f"{where}: waypoint {name}"
        if not isinstance(item, dict):
            raise MissionError(f"{label}: must be a table")
        for key in item:
            if key not in ("name", "position", "threshold", "hold", "yaw", "path"):
                raise MissionError(f"{label}: unknown key {key!r} (known: name, position, threshold, hold, yaw, path)")
        pos = item.get("position")
        if not isinstance(pos, list) or len(pos) != 3:
            got = "nothing" if pos is None else (f"{len(pos)} coordinates" if isinstance(pos, list) else repr(pos))
            raise MissionError(f"{label}: position needs 3 coordinates [s, r, z] in m, got {got}")
        position = tuple(_number(v, f"{label} position") for v in pos)
        threshold = _number(item.get("threshold", 0.10), f"{label} threshold")
        if threshold <= 0:
            raise MissionError(f"{label}: threshold must be > 0, got {threshold:g}")
        hold = _number(item.get("hold", 0.0), f"{label} hold")
        if hold < 0:
            raise MissionError(f"{label}: hold must be >= 0, got {hold:g}")
        yaw = _number(item["yaw"], f"{label} yaw") if "yaw" in item else None
        path = _path(item["path"], f"{label} path") if "path" in item else None
        problem = volume.problem(position)
        if problem:
            raise MissionError(f"{label}: {problem}")
        waypoints.append(Waypoint(name, position, threshold, hold, yaw, path))
    speed = _number(head.get("speed", 0.15), f"{where}: [mission] speed")
    if speed <= 0:
        raise MissionError(f"{where}: [mission] speed must be > 0")
    takeoff = head.get("takeoff_altitude")
    if takeoff is not None:
        takeoff = _number(takeoff, f"{where}: [mission] takeoff_altitude")
    margin = _number(head.get("arrival_margin", 0.005), f"{where}: [mission] arrival_margin")
    if not 0 <= margin < min(w.threshold for w in waypoints):
        raise MissionError(f"{where}: [mission] arrival_margin must be >= 0 and below every threshold")
    return Mission(str(head.get("name", where)), tuple(waypoints), bool(head.get("loop", False)), speed,
                   _number(head.get("yaw_tolerance", 0.1), f"{where}: [mission] yaw_tolerance"), takeoff, margin,
                   path=_path(head.get("path", "q"), f"{where}: [mission] path"))


def _path(value: Any, where: str) -> str:
    if value not in PATHS:
        raise MissionError(f"{where}: {value!r}: expected one of {', '.join(repr(p) for p in PATHS)}")
    return value


class _Heights(Volume):
    """A volume that checks only z (an altitude mission's points stand at s = r = 0)."""

    def __init__(self, volume: Volume):
        super().__init__(volume.lo, volume.hi, volume.margin)

    def problem(self, p) -> str | None:
        centre = tuple((a + b) / 2 for a, b in zip(self.lo, self.hi))
        return Volume.problem(self, (centre[0], centre[1], p[2]))


def load_mission(path: str | Path, volume: Volume) -> Mission:
    path = Path(path)
    raw = read_toml(path, MissionError, "mission file (the ones shipped are in deploy/missions/)")
    return parse_mission(raw, volume, str(path))
