"""Rerun logging shared by all nodes: one recording per run, one .rrd file per process.

The launcher hands out the recording id and the run directory through the environment; every
process logs into that recording with its own FileSink (`<run>/rrd/<process>.<pid>.rrd`, so a
restarted process never overwrites its earlier file), and the launcher merges them into
`<run>/recording.rrd` at stop. Time is set from sample stamps (source time), never from arrival.
Entity paths are per vehicle: /<vehicle>/...
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

from blimp_core.bus import rundir

APPLICATION_ID = "blimp"
TIMELINE = "source_time"
ENV_RECORDING_ID = "BLIMP_RECORDING_ID"
COLUMN_BATCH = 100  # scalars of an entity sent to the file at once (1 s at 100 Hz; the rest at close)
POSE_RATE = 10.0  # Hz of a body's 3D transform: smooth to the eye, a tenth of the scalars' cost
TRUE_COLOR, ESTIMATE_COLOR = (80, 200, 120), (240, 160, 40)

log = logging.getLogger("blimp.recording")
rr: Any = None  # the rerun module, imported by the first Recorder (import_rerun says why)


def import_rerun() -> None:
    """Import Rerun when a process first records, not with this module: its import is ~0.4 s of CPU,
    over half of a node's start, and a process that never records (the router; a run with [recording]
    enabled = false) need not pay it. Only this module speaks Rerun: the nodes log through a Recorder."""
    global rr
    if rr is None:
        import rerun

        rr = rerun


class Recorder:
    """One process's view of the run's recording."""

    def __init__(self, node: str, vehicle: str, run_dir: Path, recording_id: str, viewer_url: str = "",
                 scalar_rate: float = 0.0, live_rate: float = 0.0):
        import_rerun()
        self.vehicle = vehicle
        # scalars at most scalar_rate Hz per call site (0: all): a 1 kHz loop need not record at 1 kHz,
        # and Rerun logging costs ~20 us a scalar, more than the control step itself
        self.scalar_period = 1.0 / scalar_rate if scalar_rate > 0 else 0.0
        self._last_logged: dict[tuple, float] = {}
        self._columns: dict[str, tuple[list[float], list[float]]] = {}  # entity -> (times, values) not yet sent
        self.stream = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        rrd_dir = Path(run_dir) / "rrd"
        rrd_dir.mkdir(parents=True, exist_ok=True)
        self.path = rrd_dir / f"{node}.{os.getpid()}.rrd"
        self.stream.set_sinks(rr.FileSink(str(self.path)))
        # The live view gets its own stream, its scalars at most live_rate Hz: the web viewer (WASM, a
        # software rasterizer here) fell ever further behind the file's 100 Hz (7 s after 25 s of flight,
        # growing); at 10 Hz too in a 1280x800 window (2.5 s after 40 s); at 5 Hz it stays within a
        # second (bench/web_view.py)
        self.live: rr.RecordingStream | None = None
        self.live_period = 1.0 / live_rate if live_rate > 0 else 0.0
        if viewer_url:
            self.live = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
            self.live.set_sinks(rr.GrpcSink(viewer_url))

    def entity(self, path: str) -> str:
        """/<vehicle>/<path>; a path from the root ("/v2/truth/z") as it is (the simulator flies them all)."""
        return path if path.startswith("/") else f"/{self.vehicle}/{path}"

    def _due(self, site, stamp: float, period: float) -> bool:
        """Whether call site `site` may log at `stamp` (at most once per `period` s; 0: always)."""
        if period:
            last = self._last_logged.get(site)
            if last is not None and stamp - last < period - 1e-6:
                return False
            self._last_logged[site] = stamp
        return True

    def _streams(self, site, stamp: float, period: float) -> list[rr.RecordingStream]:
        """The streams call site `site` logs to at `stamp`: the file's at `period`, the live view's at
        the slower of `period` and its own."""
        out = [self.stream] if self._due(site, stamp, period) else []
        if self.live is not None and self._due(("live", site), stamp, max(period, self.live_period)):
            out.append(self.live)
        return out

    def scalars(self, stamp: float, **values: float) -> None:
        """Log scalars under /<vehicle>/<name> at source time `stamp` (names may contain '/'). The file
        gets them in columns of COLUMN_BATCH samples an entity (rr.send_columns): one Rerun call per
        entity and batch instead of one per sample, which was the largest cost of a lockstep step in a
        composed process (~20 us a scalar, ~18 a step: cProfile of deploy/sim-compact.toml's nodes);
        the live view gets each sample as it comes, at its own rate."""
        site = tuple(values)
        if self._due(site, stamp, self.scalar_period):
            for name, value in values.items():
                entity = self.entity(name)
                times, column = self._columns.setdefault(entity, ([], []))
                times.append(stamp)
                column.append(float(value))
                if len(times) >= COLUMN_BATCH:
                    self._send_column(entity)
        if self.live is not None and self._due(("live", site), stamp, max(self.scalar_period, self.live_period)):
            self.live.set_time(TIMELINE, duration=stamp)
            for name, value in values.items():
                self.live.log(self.entity(name), rr.Scalars(float(value)))

    def _send_column(self, entity: str) -> None:
        times, column = self._columns.pop(entity)
        rr.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=times)],
                        columns=rr.Scalars.columns(scalars=column), recording=self.stream)

    def _every_stream(self) -> tuple[rr.RecordingStream, ...]:
        return (self.stream,) if self.live is None else (self.stream, self.live)

    def log(self, stamp: float, path: str, archetype) -> None:
        for stream in self._every_stream():
            stream.set_time(TIMELINE, duration=stamp)
            stream.log(self.entity(path), archetype)

    def text(self, stamp: float, path: str, text: str, level: str = "INFO") -> None:
        """A line of text (a failsafe's transition, the mission's mode) in the run's log view."""
        self.log(stamp, path, rr.TextLog(text, level=level))

    def points(self, stamp: float, path: str, positions, labels: list[str], radii: list[float]) -> None:
        """Labelled points in the 3D view (the mission's waypoints, each with its threshold as radius)."""
        self.log(stamp, path, rr.Points3D(positions, labels=labels, radii=radii))

    def lines(self, stamp: float, path: str, strips) -> None:
        """Line strips in the 3D view (the fence's walls, a flown path), each a list of 3D points."""
        self.log(stamp, path, rr.LineStrips3D(strips))

    def static(self, path: str, archetype) -> None:
        """Log what does not change over the run (the hull's shape under a body's transform)."""
        for stream in self._every_stream():
            stream.log(self.entity(path), archetype, static=True)

    def body(self, stamp: float, path: str, position, quaternion_xyzw) -> None:
        """The pose of a body (truth/body, estimate/body) as a 3D transform, at most POSE_RATE Hz: its
        children (the hull, the arrow at Q) move with it in the 3D view."""
        pose = None
        for stream in self._streams(("body", path), stamp, 1.0 / POSE_RATE):
            pose = pose or rr.Transform3D(translation=[float(c) for c in position],
                                          quaternion=rr.Quaternion(xyzw=[float(c) for c in quaternion_xyzw]))
            stream.set_time(TIMELINE, duration=stamp)
            stream.log(self.entity(path), pose)

    def hull(self, path: str, semi_long: float, semi_short: float, q: float, color) -> None:
        """Under body `path`: the hull as the spheroid of (2.17) (a along the body's x, b across) and an
        arrow at the point Q (q ahead of the centre), pointing along the heading."""
        self.static(f"{path}/hull", rr.Ellipsoids3D(half_sizes=[[semi_long, semi_short, semi_short]], colors=[color],
                                                    fill_mode=rr.components.FillMode.MajorWireframe))
        self.static(f"{path}/q", rr.Arrows3D(origins=[[q, 0.0, 0.0]], vectors=[[0.8 * semi_long, 0.0, 0.0]],
                                             colors=[color], labels=["Q"]))

    def close(self) -> None:
        for entity in list(self._columns):
            self._send_column(entity)
        for stream in self._every_stream():
            stream.disconnect()  # flushes (and writes the file's footer)


def recorder_from_env(node: str, vehicle: str, viewer_url: str = "", scalar_rate: float = 0.0,
                      live_rate: float = 0.0) -> Recorder | None:
    """The recorder the launcher asked for, or None when this process runs outside a launch."""
    run_dir = rundir.current()
    recording_id = os.environ.get(ENV_RECORDING_ID)
    if not run_dir or not recording_id:
        log.info("not started by the launcher (no %s/%s): not recording", rundir.ENV_RUN_DIR, ENV_RECORDING_ID)
        return None
    return Recorder(node, vehicle, run_dir, recording_id, viewer_url, scalar_rate, live_rate)


def rerun_cli() -> str:
    """The `rerun` executable that came with the rerun-sdk wheel."""
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.exists() else (shutil.which("rerun") or "rerun")


def blueprint(vehicles: list[str]):
    """The layout of a run, per vehicle (a tab each when there are several): each time series panel
    shows one quantity in one unit (z and z_ref beside u_z and d_z_hat would be flat lines);
    the 3D view shows the true body and the estimate with their hulls and Q, the path and waypoints;
    the failsafe's and the set point's modes as text."""
    import rerun.blueprint as rrb

    def series(v: str, name: str, *entities: str):
        return rrb.TimeSeriesView(origin=f"/{v}", contents=[f"/{v}/{e}" for e in entities], name=f"{v}: {name}")

    tabs = []
    for v in vehicles:
        left = rrb.Vertical(
            series(v, "z, z_ref, true z (m)", "altitude/z", "altitude/z_ref", "truth/z"),
            series(v, "Q: s, s_ref, r, r_ref (m)", "planar/s", "planar/s_ref", "planar/r", "planar/r_ref"),
            rrb.Tabs(series(v, "u_z (command units)", "altitude/u_z"),
                     series(v, "u, v (command units)", "planar/u", "planar/v_spin"),
                     series(v, "motors M1-M4 (command units)", "motors/**")),
            rrb.Tabs(series(v, "d_z_hat (command units, (3.27))", "altitude/d_z_hat"),
                     series(v, "d_s_hat, d_r_hat (m/s²)", "planar/d_s_hat", "planar/d_r_hat")))
        right = rrb.Vertical(
            rrb.Spatial3DView(origin=f"/{v}", contents=[f"/{v}/truth/**", f"/{v}/estimate/**", f"/{v}/mission/**"],
                              name=f"{v}: true pose (green), estimate (orange), path, waypoints"),
            rrb.Tabs(series(v, "yaw psi, true psi (rad)", "yaw/psi", "truth/psi"),
                     series(v, "true x, y (m)", "truth/x", "truth/y")),
            rrb.TextLogView(origin=f"/{v}", contents=[f"/{v}/failsafe", f"/{v}/mode"],
                            name=f"{v}: failsafe and set point modes"),
            row_shares=[3, 1, 1])
        tabs.append(rrb.Horizontal(left, right, name=v))
    return rrb.Blueprint(rrb.Tabs(*tabs) if len(tabs) > 1 else tabs[0], collapse_panels=True)


def write_blueprint(run_dir: Path, vehicles: list[str]) -> Path:
    """<run>/blueprint.rbl (blueprint()); merge() folds it into the recording."""
    path = Path(run_dir) / "blueprint.rbl"
    blueprint(vehicles).save(APPLICATION_ID, str(path))
    return path


def merge(run_dir: Path, vehicles: list[str] | None = None) -> Path | None:
    """Merge the per-process files (and the blueprint) into <run>/recording.rrd, its chunks compacted
    (`rerun rrd optimize`: each process logs small chunks as it goes, ~50 rows; merged as they were the
    viewer warned of an unoptimized recording and loaded it slowly); None if nothing to merge. The
    blueprint of `vehicles` is written first when the run has none yet (a run without a live view writes
    it here, at its end: its 0.5 s of Rerun's import is then not spent before the processes start)."""
    parts = sorted((Path(run_dir) / "rrd").glob("*.rrd"))
    if vehicles and parts and not (Path(run_dir) / "blueprint.rbl").exists():
        write_blueprint(run_dir, vehicles)
    if (Path(run_dir) / "blueprint.rbl").exists():
        parts.append(Path(run_dir) / "blueprint.rbl")
    if not any(p.suffix == ".rrd" for p in parts):
        return None
    out = Path(run_dir) / "recording.rrd"
    result = subprocess.run([rerun_cli(), "rrd", "optimize", *map(str, parts), "-o", str(out)],
                            capture_output=True, text=True)
    if result.returncode != 0:
        log.error("merging %d recording files failed: %s", len(parts), result.stderr.strip()[-2000:])
        return None
    return out


def entity_paths(rrd: Path) -> set[str]:
    """Entity paths present in an .rrd file (reading it back, for checks and tests)."""
    from rerun.chunk import RrdReader

    return {str(chunk.entity_path) for chunk in RrdReader(str(rrd)).stream().to_chunks()}
