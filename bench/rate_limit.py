"""Rate: the highest control rate the stack sustains free-running with fewer than 0.1 % deadline
misses, by two readings of "deadline":
- strict (one period): the radio frame answering pose k had not reached the simulator when step
  k+1 began (the plant_sim's `late_steps`): the latency must stay below one period;
- pipelined (throughput): pose k was never answered at all, or its answer came more than
  `PIPELINE_PERIODS` periods late: every stage keeps up, the latency stays bounded.
Rates are tried upwards; each run holds a point for --seconds.

    python bench/rate_limit.py [--seconds 10] [--rates 100 200 500 1000]   ([sim] rate goes to 1000 Hz)
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from common import WHAT_WOULD_FIX_IT, WHERE_THE_TIME_GOES, percentiles, sim, traces
from results_io import save

LIMIT = 0.001
PIPELINE_PERIODS = 10


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rates", type=float, nargs="+", default=[100.0, 200.0, 500.0, 1000.0])
    args = parser.parse_args(argv)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for rate in args.rates:
            s = sim(Path(tmp) / f"run-{rate:.0f}", f"sim.rate={rate}", f"controllers.rate={rate}",
                    f"sim.duration={args.seconds}", "recording.enabled=false", mission="deploy/missions/hold.toml",
                    realtime=True)
            steps, late = s["sim"].get("steps", 0), s["sim"].get("late_steps", 0)
            tr = traces(Path(tmp) / f"run-{rate:.0f}")
            poses = sorted(tr.get("pose", {}))[int(rate):]  # after the first second
            answers = tr.get("handoff", {})
            delays = [answers[k] - tr["pose"][k] for k in poses if k in answers]
            missed = sum(1 for k in poses if k not in answers) + sum(d > PIPELINE_PERIODS / rate for d in delays)
            runs.append({"rate_hz": rate, "steps": steps, "late_steps": late,
                         "late_share": round(late / steps, 5) if steps else None,
                         "pipelined_misses": missed, "pipelined_share": round(missed / len(poses), 5) if poses else None,
                         "pose_to_radio": percentiles(delays), "node_deadline_misses": s.get("deadline_misses")})
            print(f"  {rate:6.0f} Hz: strict {late} of {steps} steps late; pipelined {missed} of {len(poses)} "
                  f"missed; latency p50 {runs[-1]['pose_to_radio'].get('p50_ms')} ms", flush=True)
    sustained = [r["rate_hz"] for r in runs if r["late_share"] is not None and r["late_share"] < LIMIT]
    pipelined = [r["rate_hz"] for r in runs if r["pipelined_share"] is not None and r["pipelined_share"] < LIMIT]
    result = save({"name": "rate_limit", "target_hz": 1000.0, "miss_limit": LIMIT, "runs": runs,
                   "sustained_hz": max(sustained) if sustained else None,
                   "sustained_pipelined_hz": max(pipelined) if pipelined else None,
                   "where_the_time_goes": WHERE_THE_TIME_GOES, "what_would_fix_it": WHAT_WOULD_FIX_IT,
                   "note": "recording off (its cost is the recording's, not the loop's); a miss is counted by the "
                           "simulator, which owns the clock"})
    print(f"highest rate with < {100 * LIMIT:.1f} % misses: strict {result['sustained_hz']} Hz, pipelined "
          f"{result['sustained_pipelined_hz']} Hz (target 1000 Hz)")
    return result


if __name__ == "__main__":
    main()
