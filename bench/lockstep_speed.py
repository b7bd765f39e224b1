"""Lockstep speed: simulated seconds per wall second of `blimp sim` (seven processes, waypoints), beside
the same flight with composed nodes (deploy/sim-composed.toml, sim-compact.toml) and in one process,
and where each step's wall time goes (per link, from the nodes' traces). Target: >= 10x real time.

    python bench/lockstep_speed.py      prints the figures, writes bench/results/lockstep_speed.json
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from common import WHAT_WOULD_FIX_IT, percentiles, sim, stage_delays, traces
from results_io import save

from apps.cli.inprocess import run_flight
from blimp_core.analysis.scenario_files import NAMED
from blimp_core.base.timing import elapsed

# one step: the simulator's clock and pose, then the chain, then the frame back to the simulator
CHAIN = [("clock", "mocap"), ("mocap", "pose"), ("pose", "state"), ("state", "setpoint"), ("setpoint", "altitude"),
         ("setpoint", "planar"), ("altitude", "handoff"), ("planar", "handoff")]
COMPOSED = ("sim-composed", "sim-compact")
PIPELINED_DELAY = 0.03  # s, the V2's OptiTrack-radio loop (thesis 3.5): 3 steps ahead at 100 Hz
CRITICAL = ["clock->mocap", "mocap->pose", "pose->state", "state->setpoint", "setpoint->altitude", "altitude->handoff",
            "handoff->next clock"]


def main() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        summary = sim(out)
        tr = traces(out)
    links = stage_delays(tr, CHAIN)
    following = {k - 1: t for k, t in tr.get("clock", {}).items()}
    common = sorted(set(tr.get("handoff", {})) & set(following))[100:]
    links["handoff->next clock"] = percentiles([following[k] - tr["handoff"][k] for k in common])
    critical_ms = round(sum(links[name].get("mean_ms", 0.0) for name in CRITICAL), 3)
    with tempfile.TemporaryDirectory() as tmp:  # the same flight with composed nodes
        composed = {name: round(sim(Path(tmp) / name, config=f"deploy/{name}.toml", trace=False)["sim_per_wall"], 2)
                    for name in COMPOSED}
    with tempfile.TemporaryDirectory() as tmp:  # pipelined: the V2's 30 ms loop delay
        pipelined = {name: round(sim(Path(tmp) / name, f"sim.loop_delay={PIPELINED_DELAY}",
                                     config=f"deploy/{name}.toml", trace=False)["sim_per_wall"], 2)
                     for name in ("sim",) + COMPOSED}
    start = elapsed()
    rows, _ = run_flight(NAMED["waypoints"])
    in_process = rows[-1]["t"] / (elapsed() - start)
    result = {"name": "lockstep_speed", "target_x": 10.0, "multi_process_x": round(summary["sim_per_wall"], 2),
              "in_process_x": round(in_process, 1), "ratio": round(in_process / summary["sim_per_wall"], 1),
              "composed_x": composed, "pipelined_30ms_x": pipelined, "steps": summary["steps"], "wall_s": round(summary["wall_s"], 1),
              "links_ms": links, "critical_path_mean_ms": critical_ms,
              "where_the_time_goes": "a 10 ms step is a chain of seven links (the means in links_ms add up to "
                                     "critical_path_mean_ms); each is one Zenoh delivery (raw hop ~0.2-0.5 ms p50, "
                                     "bench/raw_hop.py) plus the receiving node's thread wake-ups, decode + "
                                     "validation, step, encode + put (~0.4-0.9 ms of CPU a message per node: "
                                     "bench/profile_nodes.py); the controllers' and the radio's links are the longest "
                                     "because they wait for both of their inputs",
              "what_would_fix_it": WHAT_WOULD_FIX_IT + "; pipelining (pipelined_30ms_x, [sim] loop_delay) lets "
                                   "the stages of the chain work at once: each node's work is still serial within "
                                   "its process; tried and not kept: handlers on the Zenoh callback thread (one "
                                   "thread wake-up less per link) gave 2.72x against 2.57x, within noise"}
    result = save(result)
    print(f"lockstep blimp sim: {result['multi_process_x']}x real time (target {result['target_x']}x); "
          f"the same flight in one process: {result['in_process_x']}x; critical path {critical_ms} ms a step; "
          f"composed {composed}; pipelined (30 ms loop delay) {pipelined}")
    return result


if __name__ == "__main__":
    main()
