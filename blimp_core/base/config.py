"""Deployment files: one TOML per deployment, read by the launcher and by every process.

Every section and key is declared once in sections.py, with its type, default and range (keys.py: the
Key and its check); the rules across nodes are rules.py's. Loading fills the defaults and validates
everything: an unknown section or key, or a bad value, raises ConfigError
naming the file, the key and what was expected. `--set section.key=value` overrides a single value
(the value is parsed as TOML, falling back to a plain string: `--set zenoh.mode=client`).
"""

from __future__ import annotations

import os
import re
import stat
import tomllib
from pathlib import Path
from typing import Any, Iterable

from blimp_core.base import rules
from blimp_core.base.keys import NAME_RE, ConfigError, validate_table
from blimp_core.base.sections import PROCESS_KEYS, SECTIONS, vehicle_value


class Deployment:
    """A validated deployment: sections with every default filled, and the process table."""

    def __init__(self, path: Path, sections: dict[str, dict[str, Any]], processes: dict[str, dict[str, Any]],
                 overrides: tuple[str, ...], composed: dict[str, dict[str, Any]] | None = None):
        self.path = path
        self.sections = sections
        self.processes = processes  # every node of the graph, by name (also those run by a composed process)
        self.overrides = overrides
        self.composed = composed or {}  # app = "compose": name -> its table, whose "nodes" it runs

    def started(self) -> dict[str, dict[str, Any]]:
        """The processes the launcher starts: each node on its own, but those a composed process runs,
        and the composed processes."""
        inside = {name for spec in self.composed.values() for name in spec["nodes"]}
        return {**{n: p for n, p in self.processes.items() if n not in inside}, **self.composed}

    def process_of(self, node: str) -> str:
        """The name of the process that runs a node (itself, or the composed process it is in)."""
        return next((name for name, spec in self.composed.items() if node in spec["nodes"]), node)

    def __getitem__(self, section: str) -> dict[str, Any]:
        return self.sections[section]

    @property
    def name(self) -> str:
        return self.sections["deployment"]["name"]

    @property
    def vehicles(self) -> list[str]:
        return self.sections["deployment"]["vehicles"]


def parse_override(text: str) -> tuple[list[str], Any]:
    """'section.key=value' -> (['section', 'key'], value); the value is TOML, else a plain string."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected section.key=value")
    dotted, raw = text.split("=", 1)
    parts = dotted.strip().split(".")
    if len(parts) < 2 or not all(parts):
        raise ConfigError(f"--set {text!r}: expected section.key=value")
    try:
        value = tomllib.loads(f"value = {raw}")["value"]
    except tomllib.TOMLDecodeError:
        value = raw
    return parts, value


# Bounds on the files a deployment names: each is trusted, but a wrong name (/dev/zero, a FIFO, a huge or
# pathological file) must be an error naming it, not a hang, a MemoryError or a RecursionError.
TOML_LIMIT = 1 << 20  # bytes of a deployment, mission, parameter or scenario file (the shipped ones: a few KB)
KEY_LIMIT = 64  # bytes of a radio key file (32 hex digits and a newline)
NESTING_LIMIT = 16  # tables and arrays within one another in such a file (the shipped ones: 3)


def read_regular(path: Path, limit: int, error: type[Exception], what: str) -> str:
    """The text of `path`, a regular file of at most `limit` bytes of UTF-8; `error` naming the file and
    the problem otherwise. Opened without blocking and checked before a byte is read: a FIFO (which
    would wait for a writer for ever) or a device (/dev/zero: no end) is refused at once."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except OSError as err:
        raise error(f"{path}: cannot read it ({err.strerror})") from None
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        kind = ("a FIFO" if stat.S_ISFIFO(mode) else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
                else "a folder" if stat.S_ISDIR(mode) else "a socket" if stat.S_ISSOCK(mode) else "not a file")
        raise error(f"{path}: {kind}, not a regular file: a {what} must be a file")
    with os.fdopen(fd, "rb") as f:
        data = f.read(limit + 1)
    if len(data) > limit:
        raise error(f"{path}: larger than a {what} may be ({limit} bytes)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise error(f"{path}: not UTF-8 text (byte {err.start})") from None


def nesting(value: Any) -> int:
    """How deep tables and arrays are nested in a parsed TOML value (0 for a scalar), without recursion."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, depth = stack.pop()
        children = item.values() if isinstance(item, dict) else item if isinstance(item, list) else None
        if children is None:
            continue
        deepest = max(deepest, depth + 1)
        if deepest > NESTING_LIMIT:
            break
        stack.extend((child, depth + 1) for child in children)
    return deepest


def read_toml(path: Path, error: type[Exception], what: str) -> dict[str, Any]:
    """One TOML file of the project (deployment, mission, parameters, scenario); `error` (naming the
    file and the problem) when it is missing, unreadable, not a regular file, over TOML_LIMIT, not TOML,
    or nested deeper than NESTING_LIMIT."""
    return parse_toml(read_regular(path, TOML_LIMIT, error, what), error, str(path), what)


def parse_toml(text: str, error: type[Exception], where: str, what: str) -> dict[str, Any]:
    """TOML text (a file's, or a mission sent with `blimp mission load`); `error` naming `where` when it
    is not TOML or is nested deeper than NESTING_LIMIT (tomllib recurses: deep enough, it would raise
    RecursionError out of whatever node parses it)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise error(f"{where}: not valid TOML: {err}") from None
    except RecursionError:
        raw = None
    if raw is None or nesting(raw) > NESTING_LIMIT:
        raise error(f"{where}: nested deeper than a {what} may be ({NESTING_LIMIT} levels)")
    return raw


def load(path: str | Path, overrides: Iterable[str] = (), check_key: bool = True) -> Deployment:
    """Read, override and validate a deployment file (ConfigError names file, key and problem);
    check_key=False leaves the radio key file unread (blimp radio provision makes it)."""
    path = Path(path)
    overrides = tuple(overrides)
    raw = read_toml(path, ConfigError, "deployment file (the ones shipped are in deploy/)")
    for text in overrides:
        parts, value = parse_override(text)
        table = raw
        for part in parts[:-1]:
            table = table.setdefault(part, {})
            if not isinstance(table, dict):
                raise ConfigError(f"--set {text!r}: {part} is not a section")
        table[parts[-1]] = value
    return validate(raw, path, overrides, check_key)


def validate(raw: dict[str, Any], path: Path, overrides: tuple[str, ...] = (), check_key: bool = True) -> Deployment:
    where = str(path)
    sections: dict[str, dict[str, Any]] = {}
    for name in raw:
        if name not in SECTIONS and name != "processes":
            raise ConfigError(f"{where}: unknown section [{name}] (known: {', '.join(sorted(SECTIONS))}, processes)")
    for name, keys in SECTIONS.items():
        table = raw.get(name, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: [{name}] must be a table")
        sections[name] = validate_table(table, keys, f"{where}: [{name}]")
    vehicles = sections["deployment"]["vehicles"]
    if not vehicles:
        raise ConfigError(f"{where}: [deployment] vehicles: needs at least one vehicle")
    for v in vehicles + [sections["deployment"]["name"]]:
        if not NAME_RE.match(v):
            raise ConfigError(f"{where}: [deployment] {v!r}: names are lower-case letters, digits, - and _ "
                              "(at most 32), so they can be key-expression chunks")
    procs_raw = raw.get("processes", {})
    if not isinstance(procs_raw, dict):
        raise ConfigError(f"{where}: [processes] must be a table of [processes.<name>] tables")
    processes: dict[str, dict[str, Any]] = {}
    for pname, table in procs_raw.items():
        label = f"{where}: [processes.{pname}]"
        if not NAME_RE.match(pname):
            raise ConfigError(f"{label}: process names are lower-case letters, digits, - and _")
        if not isinstance(table, dict):
            raise ConfigError(f"{label}: must be a table")
        proc = validate_table(table, PROCESS_KEYS, label)
        proc["vehicle"] = proc["vehicle"] or vehicles[0]
        if proc["vehicle"] not in vehicles:
            raise ConfigError(f"{label} vehicle: {proc['vehicle']!r} is not in [deployment] vehicles {vehicles}")
        if proc["enabled"]:
            processes[pname] = proc
    disabled = set(procs_raw) - set(processes)
    composed = rules.composed_processes(processes, disabled, sections, where)
    half_secure = rules.half_secure(sections)
    if half_secure:
        raise ConfigError(f"{where}: [zenoh] has TLS keys but is half-secure: {'; '.join(half_secure)}")
    sensing_problem = rules.ultrasonic_problem(sections, processes)
    if sensing_problem:
        raise ConfigError(f"{where}: {sensing_problem}")
    room_problem = rules.outside_the_room(sections)
    if room_problem:
        raise ConfigError(f"{where}: {room_problem}")
    switch_problem = rules.one_switch_each(raw, sections, processes) or rules.pipelining_problem(sections) or \
        rules.per_vehicle_problem(sections) or rules.shared_port_problem(sections, processes, composed)
    if switch_problem:
        raise ConfigError(f"{where}: {switch_problem}")
    _resolve_paths(sections, path, overrides)
    deployment = Deployment(path, sections, processes, overrides, composed)
    if check_key:  # a key file that is missing or not a key stops here, before anything starts
        for vehicle in deployment.vehicles:
            radio_key(deployment, vehicle)
    return deployment


PATH_KEYS = (("vehicle", "params_file"), ("sim", "plant_params"))


def _resolve_paths(sections: dict[str, dict[str, Any]], path: Path, overrides: tuple[str, ...]) -> None:
    """Relative file names made absolute: against the deployment file's folder when the file names them
    (a deployment names its files as they lie beside it, whatever folder a process runs in), against the
    working directory when given with --set (as a shell resolves them)."""
    given = {tuple(parse_override(text)[0]) for text in overrides}
    for section, key in PATH_KEYS:
        name = sections[section][key]
        if name and not Path(name).is_absolute():
            base = Path.cwd() if (section, key) in given else path.parent
            sections[section][key] = str((base / name).resolve())


def rigid_body_of(deployment: Deployment, vehicle: str) -> int | str:
    """The configured rigid body of a vehicle (id or name); default: its place in the vehicle list."""
    chosen = deployment["mocap_bridge"]["rigid_body"].get(vehicle, deployment.vehicles.index(vehicle) + 1)
    return int(chosen) if isinstance(chosen, int) or str(chosen).isdigit() else str(chosen)


def natnet_stamps(deployment) -> str:
    """"camera" or "local": [mocap_bridge] stamps, auto being camera on simulated time."""
    stamps = deployment["mocap_bridge"]["stamps"]
    return stamps if stamps != "auto" else ("camera" if deployment["time"]["mode"] == "sim" else "local")


def stamps_on_clock(deployment) -> bool:
    """Are the pose stamps on the nodes' clock (so a pose's age is now - stamp)? On simulated time,
    and with NatNet stamps moved onto the local clock; not with Motive's camera time on the wall."""
    return deployment["time"]["mode"] == "sim" or natnet_stamps(deployment) == "local"


def radio_key_path(deployment: Deployment, vehicle: str | None = None) -> Path | None:
    """Where a vehicle's (the first's) [radio_bridge] key_file is: relative to the deployment file's folder."""
    name = vehicle_value(deployment.sections, "radio_bridge", "key_file", vehicle or deployment.vehicles[0])
    if not name:
        return None
    return Path(name) if Path(name).is_absolute() else Path(deployment.path).parent / name


def radio_key(deployment: Deployment, vehicle: str | None = None) -> bytes | None:
    """A blimp's (the first vehicle's) 16-byte radio key from [radio_bridge] key_file (None: none)."""
    vehicle = vehicle or deployment.vehicles[0]
    path = radio_key_path(deployment, vehicle)
    if path is None:
        return None
    label = f"{deployment.path}: [radio_bridge] key_file" + (f" of {vehicle}" if len(deployment.vehicles) > 1 else "")
    try:
        text = read_regular(path, KEY_LIMIT, ConfigError, "radio key file").strip()
    except ConfigError as err:
        raise ConfigError(f"{label}: {err}; make one with blimp radio provision --config {deployment.path}" +
                          (f" --vehicle {vehicle}" if len(deployment.vehicles) > 1 else "")) from None
    if not re.fullmatch(r"[0-9a-fA-F]{32}", text):
        raise ConfigError(f"{label}: {path} is not a radio key (32 hex digits on one line)")
    return bytes.fromhex(text)
