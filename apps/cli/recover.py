"""A run directory left by an interrupted or killed run, made whole: `blimp recover
RUN_DIR`, and the first thing `blimp report` does.

What a run leaves depends on how it ended. Ctrl-C or SIGTERM: the launcher stops its processes, each
closes its files, the launcher merges the recording and `blimp sim` writes summary.json with
"ended": "interrupted". A SIGKILL of `blimp sim` (or of the launcher): the processes get SIGTERM from
the kernel (PR_SET_PDEATHSIG) and close their files, but nothing merges the recording or writes the
summary. A SIGKILL of everything: the per-process recordings lack their footers (each is read up to
its last whole message), sample logs may end mid-sample, sim.json and truth.csv are missing.

recover() writes the summary from what is there (marked "ended": "killed") and merges the
per-process recordings, saying which files were cut short; what it cannot make it says it lacks."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from blimp_core.bus import rundir
from blimp_core.base import config as configmod
from blimp_core.bus.recording import merge, rerun_cli
from blimp_core.bus.rundir import whole_rows
from apps.cli.runfiles import read_json, summarise


class RecoverError(RuntimeError):
    """Not a run directory this can make whole."""


def cut_recordings(run_dir: Path) -> list[str]:
    """The per-process recordings that do not verify (no footer: the process was killed)."""
    bad = []
    for part in sorted((run_dir / "rrd").glob("*.rrd")):
        verified = subprocess.run([rerun_cli(), "rrd", "verify", str(part)], capture_output=True, text=True)
        if verified.returncode != 0:
            bad.append(part.name)
    return bad


def recover(run_dir: Path) -> list[str]:
    """Make `run_dir` whole as far as it can be; the lines saying what was done (none: it was whole)."""

    run_dir = Path(run_dir)
    if not (run_dir / rundir.LAUNCH).exists():
        raise RecoverError(f"{run_dir}: no launch.json, so not a run directory of blimp sim or blimp launch")
    said = []
    launch = read_json(run_dir / rundir.LAUNCH, said)
    summarised = (run_dir / rundir.SUMMARY).exists()
    if not summarised and launch.get("command") == "sim":
        try:
            deployment = configmod.load(launch["config"], launch.get("overrides", []))
        except (KeyError, OSError, configmod.ConfigError) as err:
            said.append(f"no summary.json, and none can be written: the run's deployment does not load ({err})")
        else:
            sim = read_json(run_dir / rundir.SIM_FIGURES, said)
            summary = summarise(deployment, run_dir, float(sim.get("wall_s") or 0.0))
            summary.update(ended="killed", exit_code=None, recovered=True)
            (run_dir / rundir.SUMMARY).write_text(json.dumps(summary, indent=1))
            missing = [name for name in (rundir.SIM_FIGURES, "truth.csv") if not (run_dir / name).exists()]
            without = f" (without {', '.join(missing)}: the simulator was killed too)" if missing else ""
            said.append(f"the run was killed before its end (no summary.json): summary.json written from what the "
                        f"processes left{without}; mission {'completed' if summary['completed'] else 'NOT completed'}")
    elif not summarised and launch.get("command") == "experiment":
        said.append("the experiment was killed before its end (no summary.json): experiment.csv holds what it "
                    "recorded; blimp identify reads it")
    for truth in sorted(run_dir.glob("truth*.csv")):
        rows, cut = whole_rows(truth)
        if cut:
            said.append(f"{truth.name}: cut short ({cut} bytes of an unfinished row): read up to its last whole "
                        f"row, {len(rows)} rows")
    parts = sorted((run_dir / "rrd").glob("*.rrd"))
    if parts and not (run_dir / "recording.rrd").exists():
        cut = cut_recordings(run_dir)
        merged = merge(run_dir, launch.get("vehicles") if isinstance(launch, dict) else None)
        line = (f"merged the {len(parts)} per-process recordings into {merged}" if merged else
                f"the {len(parts)} per-process recordings in {run_dir / 'rrd'} could not be merged (see the log above)")
        if cut:
            line += f"; cut short (killed), read up to their last whole message: {', '.join(cut)}"
        said.append(line)
    return said
