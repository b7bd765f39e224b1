"""Rerun logging shared by all nodes: one recording per run, one .rrd file per process.

The launcher hands out the recording id and the run directory through the environment; every
process logs into that recording with its own FileSink (`<run>/rrd/<process>.<pid>.rrd`, so a
restarted process never overwrites its earlier file), and the launcher merges them into
`<run>/recording.rrd` at stop. Time is set from sample stamps (source time), never from arrival.
Entity paths are per vehicle: /<vehicle>/...
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import rerun as rr

APPLICATION_ID = "blimp"
TIMELINE = "source_time"
ENV_RECORDING_ID = "BLIMP_RECORDING_ID"
ENV_RESTARTS = "BLIMP_RESTARTS"  # set by the launcher: how often this process was restarted
ENV_RUN_DIR = "BLIMP_RUN_DIR"

log = logging.getLogger("blimp.recording")


class Recorder:
    """One process's view of the run's recording."""

    def __init__(self, node: str, vehicle: str, run_dir: Path, recording_id: str, viewer_url: str = "",
                 scalar_rate: float = 0.0):
        self.vehicle = vehicle
        # scalars at most scalar_rate Hz per call site (0: all): a 1 kHz loop need not record at 1 kHz,
        # and Rerun logging costs ~20 us a scalar, more than the control step itself
        self.scalar_period = 1.0 / scalar_rate if scalar_rate > 0 else 0.0
        self._last_logged: dict[tuple, float] = {}
        self.stream = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        rrd_dir = Path(run_dir) / "rrd"
        rrd_dir.mkdir(parents=True, exist_ok=True)
        self.path = rrd_dir / f"{node}.{os.getpid()}.rrd"
        sinks = [rr.FileSink(str(self.path))]
        if viewer_url:
            sinks.append(rr.GrpcSink(viewer_url))
        self.stream.set_sinks(*sinks)

    def entity(self, path: str) -> str:
        return f"/{self.vehicle}/{path.lstrip('/')}"

    def scalars(self, stamp: float, **values: float) -> None:
        """Log scalars under /<vehicle>/<name> at source time `stamp` (names may contain '/')."""
        if self.scalar_period:
            site = tuple(values)
            last = self._last_logged.get(site)
            if last is not None and stamp - last < self.scalar_period - 1e-6:
                return
            self._last_logged[site] = stamp
        self.stream.set_time(TIMELINE, duration=stamp)
        for name, value in values.items():
            self.stream.log(self.entity(name), rr.Scalars(float(value)))

    def log(self, stamp: float, path: str, archetype) -> None:
        self.stream.set_time(TIMELINE, duration=stamp)
        self.stream.log(self.entity(path), archetype)

    def close(self) -> None:
        self.stream.disconnect()  # flushes and writes the footer


def recorder_from_env(node: str, vehicle: str, viewer_url: str = "", scalar_rate: float = 0.0) -> Recorder | None:
    """The recorder the launcher asked for, or None when this process runs outside a launch."""
    run_dir = os.environ.get(ENV_RUN_DIR)
    recording_id = os.environ.get(ENV_RECORDING_ID)
    if not run_dir or not recording_id:
        log.info("not started by the launcher (no %s/%s): not recording", ENV_RUN_DIR, ENV_RECORDING_ID)
        return None
    return Recorder(node, vehicle, Path(run_dir), recording_id, viewer_url, scalar_rate)


def rerun_cli() -> str:
    """The `rerun` executable that came with the rerun-sdk wheel."""
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.exists() else (shutil.which("rerun") or "rerun")


def write_blueprint(run_dir: Path, vehicles: list[str]) -> Path:
    """<run>/blueprint.rbl: per vehicle what the thesis figures show - z vs z_ref, Q vs reference,
    disturbance estimates, motor commands, the 3D path with the waypoints. merge() folds it in."""
    import rerun.blueprint as rrb

    tabs = []
    for v in vehicles:
        tabs.append(rrb.Horizontal(
            rrb.Vertical(rrb.TimeSeriesView(origin=f"/{v}/altitude", name=f"{v}: z vs z_ref"),
                         rrb.TimeSeriesView(origin=f"/{v}/planar", name=f"{v}: Q (s, r) vs reference, d_s, d_r"),
                         rrb.TimeSeriesView(origin=f"/{v}/motors", name=f"{v}: motor commands")),
            rrb.Spatial3DView(origin=f"/{v}", contents=[f"/{v}/truth/path", f"/{v}/mission/**"],
                              name=f"{v}: 3D path and waypoints"),
            name=v))
    path = Path(run_dir) / "blueprint.rbl"
    rrb.Blueprint(rrb.Tabs(*tabs) if len(tabs) > 1 else tabs[0], collapse_panels=True).save(APPLICATION_ID, str(path))
    return path


def merge(run_dir: Path) -> Path | None:
    """Merge the per-process files (and the blueprint) into <run>/recording.rrd; None if nothing to merge."""
    parts = sorted((Path(run_dir) / "rrd").glob("*.rrd"))
    if (Path(run_dir) / "blueprint.rbl").exists():
        parts.append(Path(run_dir) / "blueprint.rbl")
    if not any(p.suffix == ".rrd" for p in parts):
        return None
    out = Path(run_dir) / "recording.rrd"
    result = subprocess.run([rerun_cli(), "rrd", "merge", *map(str, parts), "-o", str(out)],
                            capture_output=True, text=True)
    if result.returncode != 0:
        log.error("merging %d recording files failed: %s", len(parts), result.stderr.strip()[-2000:])
        return None
    return out


def entity_paths(rrd: Path) -> set[str]:
    """Entity paths present in an .rrd file (reading it back, for checks and tests)."""
    from rerun.chunk import RrdReader

    return {str(chunk.entity_path) for chunk in RrdReader(str(rrd)).stream().to_chunks()}


# ---------------------------------------------------------------- sample logs (blimp replay)

SAMPLES_DIR = "samples"


def write_health(run_dir: str | Path, node: str, health: dict, vehicle: str) -> None:
    """A process's last health figures, <run>/health/<node>.<pid>.json (the run's summary and report read them)."""
    path = Path(run_dir) / "health" / f"{node}.{os.getpid()}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**health, "vehicle": vehicle}, indent=1))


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
    from .messages import DecodeError

    try:
        return [schema.decode(p) for p in read_sample_log(path)]
    except DecodeError as err:
        raise SampleLogError(f"{path}: a sample that does not decode ({err})") from None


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
    data = Path(path).read_bytes()
    return len(data) - _whole_samples(data)[1]


def read_sample_log(path: Path) -> list[bytes]:
    """The payloads of a sample log, in order (a truncated last one, from a killed process, dropped:
    cut_short says how much)."""
    return _whole_samples(Path(path).read_bytes())[0]
