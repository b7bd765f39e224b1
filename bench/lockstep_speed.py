"""Lockstep speed: simulated seconds per wall second of `blimp sim` (seven processes, waypoints),
beside the same flight composed in one process (target: >= 10x real time for one vehicle).

    python bench/lockstep_speed.py      prints the figures, writes bench/results/lockstep_speed.json
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

from results_io import save

from blimp_core.scenarios import NAMED, run_flight
from blimp_core.timing import elapsed

ROOT = Path(__file__).resolve().parents[1]


def main() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-m", "apps.cli", "sim", "--out", f"{tmp}/run"], cwd=ROOT, check=True,
                       stdout=subprocess.DEVNULL)
        summary = json.loads(Path(tmp, "run", "summary.json").read_text())
    start = elapsed()
    rows, _ = run_flight(NAMED["waypoints"])
    in_process = rows[-1]["t"] / (elapsed() - start)
    result = {"name": "lockstep_speed", "target_x": 10.0, "multi_process_x": round(summary["sim_per_wall"], 2),
              "in_process_x": round(in_process, 1), "ratio": round(in_process / summary["sim_per_wall"], 1),
              "steps": summary["steps"], "wall_s": round(summary["wall_s"], 1),
              "where_the_time_goes": "each 10 ms step crosses six process hops (sim -> mocap -> estimator -> "
                                     "sequencer -> 2 controllers -> radio -> sim), each a Zenoh delivery and a thread "
                                     "wake-up (~0.3-1 ms on this machine, NOTES-zenoh-rerun.md); issue 10 profiles it"}
    result = save(result)
    print(f"lockstep blimp sim: {result['multi_process_x']}x real time (target {result['target_x']}x); "
          f"the same flight in one process: {result['in_process_x']}x")
    return result


if __name__ == "__main__":
    main()
