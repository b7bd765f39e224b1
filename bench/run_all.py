"""Every benchmark, one after the other (`blimp bench [--quick] [--out DIR]`), then the table of their
figures. They go to runs/bench-<time>/ (or --out), not into bench/results/, which holds the figures
committed on purpose (so that a `blimp bench` leaves the checkout clean); `--table` alone prints
bench/results/'s (or --out's). Each script also runs alone: `python bench/NAME.py --help` (into
bench/results/, or $BLIMP_BENCH_OUT).

--quick shortens the multi-process runs (10 s instead of 30 s of pipeline, fewer rates, 1-2 vehicles)
for a look in about five minutes (the saved files hold the shorter runs' figures until the next full run).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"

FULL = [["floor.py"], ["codec.py"], ["plant_step.py"], ["altitude_step.py"], ["flight_step.py"], ["pipeline_latency.py"], ["rate_limit.py"],
        ["lockstep_speed.py"], ["realtime_cpu.py"], ["fleet.py"], ["fleet.py", "--composed", "chain"],
        ["fleet.py", "--composed", "bridges", "--sizes", "1", "5", "10"],
        ["fleet.py", "--realtime", "--sizes", "1", "2", "3"],
        ["fleet.py", "--realtime", "--composed", "bridges", "--sizes", "1", "3", "5", "10"], ["profile_nodes.py"],
        ["firmware_mac.py"], ["web_view.py"]]
QUICK = [["floor.py", "--count", "1000"], ["codec.py"], ["plant_step.py"], ["altitude_step.py"], ["flight_step.py"],
         ["pipeline_latency.py", "--seconds", "10"], ["rate_limit.py", "--seconds", "5", "--rates", "100", "200", "500"],
         ["lockstep_speed.py"], ["realtime_cpu.py", "--window", "5"], ["fleet.py", "--sizes", "1", "2", "--seconds", "5"],
         ["fleet.py", "--composed", "chain", "--sizes", "1", "2", "--seconds", "5"],
         ["fleet.py", "--composed", "bridges", "--sizes", "1", "10", "--seconds", "5"],
         ["fleet.py", "--realtime", "--sizes", "1", "3", "--seconds", "5"],
         ["fleet.py", "--realtime", "--composed", "bridges", "--sizes", "3", "10", "--seconds", "5"], ["profile_nodes.py"],
         ["firmware_mac.py"], ["web_view.py", "--seconds", "20"]]


def table(folder: Path = RESULTS) -> str:
    """Markdown rows of the figures in `folder`: what, figure, target."""
    def load(name: str) -> dict:
        path = folder / f"{name}.json"
        return json.loads(path.read_text()) if path.exists() else {}

    rows = []
    p = load("plant_step")
    if p:
        rows.append(("one 10 ms step of the 6-DOF plant", f"{p['us_per_step']} us ({p['times_real_time']}x real time)",
                     "< 100 us"))
    a = load("altitude_step")
    if a:
        rows.append(("one altitude chain step", f"{a['v2_100hz_us']} us V2 at 100 Hz, {a['prototype_10hz_us']} us "
                     "prototype at 10 Hz", "< 200 us"))
    f = load("flight_step")
    if f:
        rows.append(("one planar chain step / composed 3D step", f"{f.get('planar_step_us')} us / "
                     f"{f['control_step_us']} us; in-process waypoints {f['waypoints_times_real_time']}x", "< 500 us"))
    pl = load("pipeline_latency")
    for run in pl.get("runs", []):
        e, hop = run["pose_to_radio"], run["raw_hop"]
        rows.append((f"pose -> radio frame, free-running {run['rate_hz']:.0f} Hz",
                     f"p50 {e.get('p50_ms')} ms, p99 {e.get('p99_ms')} ms, max {e.get('max_ms')} ms; raw hop p50 "
                     f"{hop.get('p50_ms')} / p99 {hop.get('p99_ms')} ms; ratio to 4 hops {run.get('ratio_p50')}",
                     "p50 < 2 ms, p99 < 5 ms, ratio < 1.5" if run["rate_hz"] == 100 else "sustained"))
    r = load("rate_limit")
    if r:
        def rate(hz):
            return f"{hz:.0f} Hz" if hz else "none of " + "/".join(f"{x['rate_hz']:.0f}" for x in r["runs"]) + " Hz"

        shares = ", ".join(f"{x['rate_hz']:.0f} Hz {100 * (x['pipelined_share'] or 0):.1f} %" for x in r["runs"])
        rows.append(("highest rate, < 0.1 % misses", f"pipelined: {rate(r.get('sustained_pipelined_hz'))} "
                     f"(misses {shares}); answer within one period: {rate(r.get('sustained_hz'))}", ">= 1000 Hz"))
    pl = load("pipeline_latency")
    if pl.get("composed_100hz"):
        rows.append(("pose -> radio frame, free-running 100 Hz, composed", ", ".join(
            f"{name} p50 {e.get('p50_ms')} ms, p99 {e.get('p99_ms')} ms" for name, e in pl["composed_100hz"].items()),
            "p50 <= 0.5 ms, p99 <= 2 ms"))
    ls = load("lockstep_speed")
    if ls:
        composed = "".join(f", {name} {x}x" for name, x in ls.get("composed_x", {}).items())
        rows.append(("lockstep `blimp sim`, waypoints", f"{ls['multi_process_x']}x real time{composed} (in one process "
                     f"{ls['in_process_x']}x, ratio {ls['ratio']})", ">= 5x, composed >= 15x"))
        if ls.get("pipelined_30ms_x"):
            rows.append(("lockstep, waypoints, pipelined (the V2's 30 ms loop delay)", ", ".join(
                f"{name} {x}x" for name, x in ls["pipelined_30ms_x"].items()), ">= 8x, composed >= 20x"))
    fl = load("fleet")
    if fl:
        rows.append(("fleet, lockstep", ", ".join(f"{x['vehicles']}: {x['sim_per_wall']}x ({x['cpu_s_per_vehicle']} "
                                                  f"CPU s/vehicle)" for x in fl["runs"]), ">= 2x for 10"))
    rt = load("realtime_cpu")
    if rt:
        rows.append(("cores to fly one blimp at 100 Hz in real time", ", ".join(
            f"{x['config']} {x['cores']} ({x['processes']} processes)" for x in rt["runs"]), "<= 0.25, composed <= 0.10"))
    fc = load("fleet-chain")
    if fc:
        rows.append(("fleet, lockstep, each chain composed", ", ".join(
            f"{x['vehicles']}: {x['sim_per_wall']}x ({x['cpu_s_per_vehicle']} CPU s/vehicle)" for x in fc["runs"]),
            ">= 1x for 10"))
    fb = load("fleet-bridges")
    if fb:
        rows.append(("fleet, lockstep, every bridge in one process, chains composed (deploy/sim-fleet.toml's shape)",
                     ", ".join(f"{x['vehicles']}: {x['sim_per_wall']}x ({x['cpu_s_per_vehicle']} CPU s/vehicle)"
                               for x in fb["runs"]), ">= 1x for 10"))
    for name, label in (("fleet-realtime", "six processes each"), ("fleet-bridges-realtime", "every bridge in one "
                                                                                              "process, chains composed")):
        fr = load(name)
        if fr:
            rows.append((f"blimps in real time at 100 Hz, {label}", ", ".join(
                f"{x['vehicles']}: {100 * x['late_share']:.1f} % late steps" for x in fr["runs"]),
                ">= 3 below 1 %" if name == "fleet-realtime" else ">= 10 below 1 %"))
    c = load("codec")
    if c and isinstance(c.get("msgspec"), dict):
        rows.append(("State decode / encode, ours and msgspec Structs (the same bytes)",
                     f"{c['ours']['decode_us']} / {c['ours']['encode_us']} us; msgspec {c['msgspec']['decode_us']} / "
                     f"{c['msgspec']['encode_us']} us", "against the floor's CPU a message (floor.json)"))
    m = load("firmware_mac")
    if m:
        rows.append(("radio MAC on the Fio's ATmega328P (8 MHz, simavr)", f"{m['us_per_mac_avr_8mhz']} us per "
                     f"{m['message_bytes']}-byte command", "well under 1000 us"))
    w = load("web_view")
    if w:
        rows.append(("live view in a browser (`blimp sim --web`), latency", ", ".join(
            f"{x['window']}: median {x['median_s']} s, max {x['max_s']} s" for x in w["runs"]) +
            " (headless Chromium, software WebGL)", "< 1 s"))
    lines = ["| what | figure | target |", "|---|---|---|"] + [f"| {w} | {fig} | {t} |" for w, fig, t in rows]
    return "\n".join(lines)


def goals(folder: Path = RESULTS, write: bool = False) -> tuple[list[dict], str]:
    """The performance goals against the figures of one run in `folder`, each divided by the zenoh-python
    ping-pong floor measured in the same run (floor.json), and for each miss where the time goes and
    what would be needed (from the result file the figure came from). Returned with its markdown table;
    `write`: also to goals.json in the folder (a run's, never bench/results/ on --table)."""
    def load(name: str) -> dict:
        path = folder / f"{name}.json"
        return json.loads(path.read_text()) if path.exists() else {}

    floor = load("floor")
    rtt = (floor.get("flat_out") or {}).get("rtt", {}).get("p50_ms")  # ms a message there and back, flat out
    rtt_paced = (floor.get("paced") or {}).get("rtt", {}).get("p50_ms")
    per_message = (floor.get("paced") or {}).get("cpu_us_per_message")  # us of CPU one message costs, at 100 Hz
    rows: list[dict] = []

    def add(what: str, deployment: str, value, goal, met: bool, floor_ratio: str, source: dict) -> None:
        row = {"goal": what, "deployment": deployment, "figure": value, "target": goal, "met": met,
               "against_the_floor": floor_ratio, "source": source.get("name", "")}
        if not met:
            row["where_the_time_goes"] = source.get("where_the_time_goes", "")
            row["what_would_be_needed"] = source.get("what_would_fix_it", "")
        rows.append(row)

    def steps_worth(x: float) -> str:  # lockstep speed as round trips of the floor per 10 ms step
        return f"{10.0 / x / rtt:.1f} floor round trips ({rtt} ms) a step" if rtt and x else "no floor measured"

    rt = {r["config"]: r for r in load("realtime_cpu").get("runs", [])}
    for name, target in (("sim", 0.25), ("sim-compact", 0.10)):
        if name in rt:
            cores = rt[name]["cores"]
            add("cores to fly one blimp at 100 Hz in real time", name, cores, f"<= {target}", cores <= target,
                f"{cores * 1e4 / per_message:.0f} messages' CPU ({per_message} us each) a 10 ms step" if per_message
                else "no floor measured", load("realtime_cpu"))
    ls = load("lockstep_speed")
    if ls:
        composed = max(ls.get("composed_x", {}).items(), key=lambda kv: kv[1], default=(None, None))
        for label, name, x, target in (("lockstep, waypoints, strict", "sim", ls["multi_process_x"], 5.0),
                                       ("lockstep, waypoints, strict", composed[0], composed[1], 15.0)):
            if x is not None:
                add(label, name, x, f">= {target}x", x >= target, steps_worth(x), ls)
        piped = ls.get("pipelined_30ms_x", {})
        best = max(((k, v) for k, v in piped.items() if k != "sim"), key=lambda kv: kv[1], default=(None, None))
        for name, x, target in (("sim", piped.get("sim"), 8.0), (best[0], best[1], 20.0)):
            if x is not None:
                add("lockstep with the V2's 30 ms loop delay", name, x, f">= {target}x", x >= target, steps_worth(x), ls)
    pl = load("pipeline_latency")
    hop = rtt_paced / 2 if rtt_paced else None
    for run in pl.get("runs", []):
        if run["rate_hz"] == 100:
            e = run["pose_to_radio"]
            add("pose -> radio frame p50 / p99 at 100 Hz", "sim", f"{e.get('p50_ms')} / {e.get('p99_ms')} ms",
                "<= 1.5 / 5 ms", e.get("p50_ms", 99) <= 1.5 and e.get("p99_ms", 99) <= 5.0,
                f"p50 {e['p50_ms'] / hop:.1f} one-way floor hops ({hop:.3f} ms)" if hop else "no floor measured", pl)
    if pl.get("composed_100hz"):
        name, e = min(pl["composed_100hz"].items(), key=lambda kv: kv[1].get("p50_ms", 99))
        add("pose -> radio frame p50 / p99 at 100 Hz", name, f"{e.get('p50_ms')} / {e.get('p99_ms')} ms",
            "<= 0.5 / 2 ms", e.get("p50_ms", 99) <= 0.5 and e.get("p99_ms", 99) <= 2.0,
            f"p50 {e['p50_ms'] / hop:.1f} one-way floor hops ({hop:.3f} ms)" if hop else "no floor measured", pl)
    for name, label, target in (("fleet-realtime", "sim", 3), ("fleet-bridges-realtime", "the fleet's bridges in one "
                                                                                            "process, chains composed", 10)):
        fr = load(name)
        if fr:
            most = fr.get("most_blimps_below_1_percent_late", 0)
            tried = max((r["vehicles"] for r in fr["runs"]), default=0)
            add("blimps flown in real time at 100 Hz, < 1 % late steps", label, most, f">= {target}",
                most >= target, f"tried up to {tried}: " + ", ".join(
                    f"{r['vehicles']}: {100 * r['late_share']:.1f} % late" for r in fr["runs"]), fr)
    ten = [(name, r) for name in ("fleet-bridges", "fleet-chain") for r in load(name).get("runs", [])
           if r["vehicles"] == 10]
    if ten:
        name, r = max(ten, key=lambda nr: nr[1]["sim_per_wall"])
        x = r["sim_per_wall"]
        add("lockstep, 10 vehicles", name, x, ">= 1x", x >= 1.0,
            f"{10.0 / x / (10 * rtt):.1f} floor round trips a vehicle a step" if rtt and x else "no floor measured",
            load(name))
    if write:
        (folder / "goals.json").write_text(json.dumps({"floor": floor, "goals": rows}, indent=2) + "\n")
    lines = ["| goal | deployment | figure | target | met | against the floor |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['goal']} | {r['deployment']} | {r['figure']} | {r['target']} | {'yes' if r['met'] else 'no'} | "
              f"{r['against_the_floor']} |" for r in rows]
    if floor:
        paced, flat = floor["paced"], floor["flat_out"]
        lines.append(f"\nThe floor, this run: zenoh-python ping-pong through a router, RTT p50 {paced['rtt'].get('p50_ms')} "
                     f"ms at 100 Hz and {flat['rtt'].get('p50_ms')} ms flat out; {paced['cpu_us_per_message']} us of "
                     f"CPU a message at 100 Hz, {flat['cpu_us_per_message']} us flat out (floor.json). Each miss's "
                     "where_the_time_goes and what_would_be_needed: goals.json.")
    return rows, "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="blimp bench")
    parser.add_argument("--quick", action="store_true", help="shorter multi-process runs (about five minutes)")
    parser.add_argument("--table", action="store_true", help="only print the table of the saved figures "
                        "(bench/results/, or --out's)")
    parser.add_argument("--out", help="folder for the figures (default: runs/bench-<time>/; bench/results/ to "
                        "replace the committed ones)")
    args = parser.parse_args(argv)
    failed = []
    if args.table:
        folder = Path(args.out) if args.out else RESULTS
    else:
        folder = Path(args.out) if args.out else HERE.parent / "runs" / f"bench-{time.strftime('%Y%m%d-%H%M%S')}"
        folder.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, "BLIMP_BENCH_OUT": str(folder.resolve())}
        for script in QUICK if args.quick else FULL:
            print(f"== {' '.join(script)}", flush=True)
            if subprocess.run([sys.executable, str(HERE / script[0]), *script[1:]], cwd=HERE, env=env).returncode:
                failed.append(script[0])
        print(f"figures: {folder}")
    print(table(folder))
    print()
    print(goals(folder, write=not args.table)[1])
    if failed:
        print(f"failed: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
