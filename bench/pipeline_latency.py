"""Pipeline latency, free-running on real processes and real Zenoh: from the moment the mocap
bridge publishes pose k to the moment the radio bridge hands the frame answering it to its
transport; p50 / p99 / max, at 100 Hz (the thesis's rate) and at 1 kHz. In the same run: the raw
Zenoh hop between two processes with a State's payload size (bench/raw_hop.py) and the ratio of
the pipeline to the sum of the hops on its critical path (pose -> state -> setpoint -> command ->
radio: four hops), and the delay of each link, which says where the time goes. And at 100 Hz the same
with composed nodes (deploy/sim-composed.toml, deploy/sim-compact.toml).

    python bench/pipeline_latency.py [--seconds 30] [--rates 100 1000]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from common import WHAT_WOULD_FIX_IT, WHERE_THE_TIME_GOES, percentiles, sim, stage_delays, traces
from raw_hop import measure
from results_io import save

HOPS = 4  # pose -> state -> setpoint -> cmd -> radio: the estimator's, sequencer's, controllers', bridge's inputs
CHAIN = [("pose", "state"), ("state", "setpoint"), ("setpoint", "altitude"), ("setpoint", "planar"),
         ("altitude", "handoff"), ("planar", "handoff")]


COMPOSED = ("sim-composed", "sim-compact")  # the same pipeline with composed nodes, at 100 Hz


def pipeline(rate: float, seconds: float, tmp: Path, config: str = "sim") -> dict:
    out = tmp / f"run-{config}-{rate:.0f}"
    summary = sim(out, f"sim.rate={rate}", f"controllers.rate={rate}", f"sim.duration={seconds}",
                  "sim.speed=1.0", mission="deploy/missions/hold.toml", realtime=True, config=f"deploy/{config}.toml")
    tr = traces(out)
    frames = sorted(set(tr.get("pose", {})) & set(tr.get("handoff", {})))[int(rate):]  # skip the first second
    end_to_end = percentiles([tr["handoff"][k] - tr["pose"][k] for k in frames])
    steps = summary["sim"].get("steps", 0)
    late = summary["sim"].get("late_steps", 0)
    return {"rate_hz": rate, "seconds": seconds, "pose_to_radio": end_to_end, "links": stage_delays(tr, CHAIN),
            "steps": steps, "late_steps": late, "late_share": round(late / steps, 5) if steps else None,
            "deadline_misses": summary.get("deadline_misses")}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--rates", type=float, nargs="+", default=[100.0, 1000.0])
    args = parser.parse_args(argv)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for rate in args.rates:
            run = pipeline(rate, args.seconds, Path(tmp))
            hop = measure(rate, min(args.seconds, 10.0))
            run["raw_hop"] = hop
            if run["pose_to_radio"].get("n") and hop.get("n"):
                run["hops_sum_p50_ms"] = round(HOPS * hop["p50_ms"], 3)
                run["ratio_p50"] = round(run["pose_to_radio"]["p50_ms"] / run["hops_sum_p50_ms"], 2)
                run["ratio_p99"] = round(run["pose_to_radio"]["p99_ms"] / (HOPS * hop["p99_ms"]), 2)
            runs.append(run)
        composed = {config: pipeline(100.0, args.seconds, Path(tmp), config)["pose_to_radio"] for config in COMPOSED}
    result = save({"name": "pipeline_latency", "composed_100hz": composed, "targets": {"p50_ms_at_100hz": 2.0, "p99_ms_at_100hz": 5.0,
                                                           "ratio_to_raw_hops": 1.5},
                   "hops_on_the_critical_path": HOPS, "runs": runs,
                   "where_the_time_goes": "runs[].links gives each link; " + WHERE_THE_TIME_GOES,
                   "what_would_fix_it": WHAT_WOULD_FIX_IT})
    for run in runs:
        e = run["pose_to_radio"]
        print(f"pipeline at {run['rate_hz']:.0f} Hz: p50 {e.get('p50_ms')} ms, p99 {e.get('p99_ms')} ms, max "
              f"{e.get('max_ms')} ms over {e.get('n')} frames; raw hop p50 {run['raw_hop'].get('p50_ms')} ms "
              f"(x{HOPS} = {run.get('hops_sum_p50_ms')} ms, ratio {run.get('ratio_p50')}); late steps "
              f"{run['late_steps']} of {run['steps']}")
    for config, e in composed.items():
        print(f"pipeline at 100 Hz, {config}: p50 {e.get('p50_ms')} ms, p99 {e.get('p99_ms')} ms, max {e.get('max_ms')} ms")
    return result


if __name__ == "__main__":
    main()
