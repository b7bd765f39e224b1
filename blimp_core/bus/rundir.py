"""The run directory: every file a run writes there, named in one place, and their readers.

    <run>/truth.csv (truth-<vehicle>.csv for each of several)   the simulator: the true pose and motors each step
    <run>/sim.json                                              the simulator's figures
    <run>/mission-<vehicle>.json                                the sequencer's progress (a restart carries it on)
    <run>/experiment.csv, experiment.json                       an experiment's rows and plan (blimp identify)
    <run>/launch.json, summary.json                             the launcher: what ran, how it ended
    <run>/health/<node>.<pid>.json                              each process's health figures (each second)
    <run>/graph/<node>.<pid>.json                               what each node declared (blimp graph)
    <run>/samples/<vehicle>.<topic>.msgpack                     every sample an output published (blimp replay)
    <run>/logs/, rrd/, recording.rrd                            consoles, each process's recording, the merged one

The launcher tells each process its run directory in BLIMP_RUN_DIR; `current()` is the one reader of it.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

ENV_RUN_DIR = "BLIMP_RUN_DIR"  # set by the launcher: the run directory of the process
ENV_RESTARTS = "BLIMP_RESTARTS"  # set by the launcher: how often this process was restarted
ENV_RUN_ID = "BLIMP_RUN_ID"  # set by the launcher: the id of the run, which every sample its nodes put carries
SIM_FIGURES = "sim.json"
SUMMARY = "summary.json"
LAUNCH = "launch.json"
EXPERIMENT_ROWS = "experiment.csv"
EXPERIMENT_PLAN = "experiment.json"


def current() -> Path | None:
    """The run directory the launcher gave this process, None when it was not started by one."""
    run_dir = os.environ.get(ENV_RUN_DIR)
    return Path(run_dir) if run_dir else None


_READ_LAST: list[Path | None] = [None]


def reading(path: Path) -> Path:
    """Note `path` as the run's file read last (a reader of a damaged run names it in its error)."""
    _READ_LAST[0] = Path(path)
    return path


def read_last() -> Path | None:
    return _READ_LAST[0]


def run_id() -> str | None:
    """The id of the launcher's run this process belongs to, None when it was not started by one."""
    return os.environ.get(ENV_RUN_ID) or None


def truth_path(run_dir: str | Path, vehicle: str, vehicles: int) -> Path:
    """The simulator's truth of a vehicle: truth.csv when the run flies one, truth-<vehicle>.csv of several."""
    return Path(run_dir) / ("truth.csv" if vehicles == 1 else f"truth-{vehicle}.csv")


def progress_path(run_dir: str | Path, vehicle: str) -> Path:
    """The sequencer's progress through a vehicle's mission."""
    return Path(run_dir) / f"mission-{vehicle}.json"


def whole_rows(path: Path) -> tuple[list[dict[str, str]], int]:
    """The rows of a CSV up to its last whole one, and the bytes cut after it (a file written when the
    run was killed: its last line unfinished). ValueError naming the file when it is no such CSV."""
    data = reading(path).read_bytes()
    whole = data if data.endswith(b"\n") else data[:data.rfind(b"\n") + 1]
    try:
        rows = list(csv.DictReader(whole.decode().splitlines()))
    except (csv.Error, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not the CSV blimp writes ({err})") from None
    if rows and None in rows[-1].values():  # a line shorter than the header (not ended by a newline)
        rows.pop()
    return rows, len(data) - len(whole)


def read_truth(path: Path) -> dict[str, list[float]]:
    """A truth.csv's t, x, y, z, psi, up to its last whole row."""
    rows, _ = whole_rows(path)
    return {key: [float(r[key]) for r in rows] for key in ("t", "x", "y", "z", "psi")}


def restarts() -> int:
    """How often the launcher restarted this process (0: its first run, or no launcher)."""
    return int(os.environ.get(ENV_RESTARTS, "0"))


def in_run(path: str, run_dir: Path | None) -> str:
    """A path a deployment gives relative to the run directory (the emulated board's pseudo-terminal,
    [radio_bridge] serial_port): taken there when the process has one, else as given."""
    return path if Path(path).is_absolute() or run_dir is None else str(run_dir / path)


def write_health(run_dir: str | Path, node: str, health: dict, vehicle: str) -> None:
    """A process's last health figures, <run>/health/<node>.<pid>.json (the run's summary and report read them).
    Written whole (a temporary file renamed), so a reader never sees half of one."""
    path = Path(run_dir) / "health" / f"{node}.{os.getpid()}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({**health, "vehicle": vehicle}, indent=1))
    os.replace(tmp, path)


def write_graph(run_dir: str | Path, node: str, vehicle: str, declared: dict[str, list[str]]) -> None:
    """What a node declared when it came up, <run>/graph/<node>.<pid>.json (`blimp graph RUN` draws them)."""
    path = Path(run_dir) / "graph" / f"{node}.{os.getpid()}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"node": node, "vehicle": vehicle, "pid": os.getpid(), **declared}, indent=1))


def read_graph(run_dir: str | Path) -> list[dict]:
    """Each node's declarations in a run (the last of a node restarted)."""
    nodes: dict[str, dict] = {}
    for path in sorted((Path(run_dir) / "graph").glob("*.json"), key=lambda p: p.stat().st_mtime):
        entry = json.loads(reading(path).read_text())
        nodes[f"{entry['vehicle']}/{entry['node']}"] = entry
    return list(nodes.values())


# ---------------------------------------------------------------- sample logs (blimp replay)

SAMPLES_DIR = "samples"


def sample_log_path(run_dir: str | Path, vehicle: str, rel: str) -> Path:
    """<run>/samples/<vehicle>.<rel with / as _>.msgpack: every sample one output published."""
    return Path(run_dir) / SAMPLES_DIR / f"{vehicle}.{rel.replace('/', '_')}.msgpack"


class SampleLog:
    """Appends each payload, length-prefixed (4 bytes, big-endian), to a file; a restarted process
    appends to its predecessor's. Unbuffered: each sample is one write(2), in the file the moment it
    is published, so a SIGKILLed process loses none (buffered, the last 8 KB went with it)."""

    def __init__(self, path: Path):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.file = open(path, "ab", buffering=0)

    def write(self, payload: bytes) -> None:
        self.file.write(len(payload).to_bytes(4, "big") + payload)

    def close(self) -> None:
        self.file.close()


class SampleLogError(ValueError):
    """A sample log with a sample that does not decode; the message names the file."""


def read_samples(path: Path, schema) -> list:
    """The decoded samples of a sample log (SampleLogError at the first that does not decode)."""
    from blimp_core.base.messages import DecodeError

    try:
        return [schema.decode(p) for p in read_sample_log(path)]
    except DecodeError as err:
        raise SampleLogError(f"{path}: a sample that does not decode ({err})") from None


def read_topic(run_dir: str | Path, vehicle: str, topic: str) -> list:
    """The decoded samples of a vehicle's topic as its run logged them (the schema from the topic table)."""
    from blimp_core.base.topics import schema

    return read_samples(sample_log_path(run_dir, vehicle, topic), schema(topic))


def _whole_samples(data: bytes) -> tuple[list[bytes], int]:
    """The payloads of a sample log's bytes, and where its last whole sample ends."""
    out, i = [], 0
    while i + 4 <= len(data):
        n = int.from_bytes(data[i:i + 4], "big")
        if i + 4 + n > len(data):
            break
        out.append(data[i + 4:i + 4 + n])
        i += 4 + n
    return out, i


def cut_short(path: Path) -> int:
    """Bytes at the end of a sample log after its last whole sample (a process killed while writing
    one); 0 for a whole log. read_sample_log reads up to the last whole sample."""
    data = reading(Path(path)).read_bytes()
    return len(data) - _whole_samples(data)[1]


def read_sample_log(path: Path) -> list[bytes]:
    """The payloads of a sample log, in order (a truncated last one, from a killed process, dropped:
    cut_short says how much)."""
    return _whole_samples(reading(Path(path)).read_bytes())[0]
