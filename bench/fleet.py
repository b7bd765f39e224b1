"""Fleet: 1, 2, 5 and 10 simulated blimps in one Zenoh network (one simulator, six processes per
vehicle, or with --composed the middle of each chain or each whole chain in one process, or "bridges":
as a lab flies a fleet, the middle of each chain in one process and every vehicle's mocap and radio
bridges in one process for all), lockstep:
simulated seconds per wall second, and CPU per vehicle (all processes' user + system time over the
run, startup included, divided by the vehicles).

    python bench/fleet.py [--sizes 1 2 5 10] [--seconds 10] [--composed processes|middle|chain|bridges] [--realtime]

--realtime: the same fleets free-running at 100 Hz (`blimp sim --realtime`): the share of late steps
(a frame not back by the next step, sim.json late_steps), and the most blimps flown with < 1 % late.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
from pathlib import Path

from common import ROOT, WHAT_WOULD_FIX_IT, WHERE_THE_TIME_GOES, sim
from results_io import save

CHAIN = (("mocap", "mocap_bridge"), ("estimator", "estimator"), ("sequencer", "sequencer"),
         ("altitude", "altitude_controller"), ("planar", "planar_controller"), ("radio", "radio_bridge"))


# composed: per vehicle, the middle of its chain in one process, or its whole chain
COMPOSED = {"processes": (), "middle": ("estimator", "sequencer", "altitude", "planar"),
            "chain": tuple(process for process, _ in CHAIN),
            "bridges": ("estimator", "sequencer", "altitude", "planar")}  # and one process of every bridge


def fleet_config(n: int, path: Path, composed: str = "processes") -> Path:
    names = [f"v{i + 1}" for i in range(n)]
    text = (ROOT / "deploy/sim.toml").read_text().replace('vehicles = ["v1"]', f"vehicles = {names!r}".replace("'", '"'))
    text = text.replace('mission = "deploy/missions/waypoints.toml"', f'mission = "{ROOT / "deploy/missions/hold.toml"}"')
    for name in names[1:]:
        for process, app in CHAIN:
            text += f'\n[processes.{process}-{name}]\napp = "{app}"\nvehicle = "{name}"\n'
    for i, name in enumerate(names):
        if COMPOSED[composed]:
            nodes = [process if i == 0 else f"{process}-{name}" for process in COMPOSED[composed]]
            text += f'\n[processes.composed-{name}]\napp = "compose"\nvehicle = "{name}"\nnodes = {nodes!r}\n'.replace("'", '"')
    if composed == "bridges":  # deploy/sim-fleet.toml's shape: one process serves the room's mocap and radio
        nodes = [process if i == 0 else f"{process}-{name}" for i, name in enumerate(names) for process in ("mocap", "radio")]
        text += f'\n[processes.bridges]\napp = "compose"\nnodes = {nodes!r}\n'.replace("'", '"')
    path.write_text(text)
    return path


def cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 2, 5, 10])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--composed", choices=tuple(COMPOSED), default="processes",
                        help="per vehicle: six processes, the middle of the chain composed, or the chain in one; "
                             "bridges: the middle composed and every vehicle's bridges in one process")
    parser.add_argument("--realtime", action="store_true", help="free-running at 100 Hz: late steps, not speed")
    args = parser.parse_args(argv)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            config = fleet_config(n, Path(tmp) / f"fleet-{n}.toml", args.composed)
            before = cpu_children()
            s = sim(Path(tmp) / f"run-{n}", f"sim.duration={args.seconds}", "sim.spacing=0.3", "sim.step_timeout=10.0",
                    config=str(config), trace=False, realtime=args.realtime)
            cpu = cpu_children() - before
            steps = s["sim"].get("steps") or 1
            runs.append({"vehicles": n, "sim_per_wall": round(s.get("sim_per_wall") or 0.0, 2),
                         "simulated_s": s.get("simulated_s"), "wall_s": round(s.get("wall_s") or 0.0, 1),
                         "lockstep_timeouts": s.get("lockstep_timeouts"), "cpu_s": round(cpu, 1),
                         "cpu_s_per_vehicle": round(cpu / n, 1),
                         **({"late_steps": s["sim"].get("late_steps"), "late_share": round(
                             (s["sim"].get("late_steps") or 0) / steps, 4)} if args.realtime else {})})
            print(f"  {n:2d} vehicle(s): {runs[-1]['sim_per_wall']}x real time, {runs[-1]['cpu_s_per_vehicle']} CPU s "
                  f"per vehicle" + (f", {100 * runs[-1]['late_share']:.1f} % late steps" if args.realtime else ""),
                  flush=True)
    name = ("fleet" if args.composed == "processes" else f"fleet-{args.composed}") + ("-realtime" if args.realtime else "")
    where = ("a lockstep step waits for every vehicle's chain, and each vehicle adds six processes' CPU a step to two "
             "cores: " + WHERE_THE_TIME_GOES) if args.composed == "processes" else (
             "each vehicle's chain in one process (no Zenoh hop inside it, each node's own Python work left); the "
             "simulator steps every vehicle's plant and board in its one loop and waits for every chain: with more "
             "vehicles than cores the chains take turns" + (
                 "; every vehicle's bridges in one process: its one loop handles each vehicle's pose and command "
                 "pair in turn" if args.composed == "bridges" else ""))
    if args.realtime:
        where = ("free-running, each vehicle's chain must answer its pose within the 10 ms step; every vehicle adds its "
                 "nodes' CPU per step (cores_by_process in realtime_cpu.json) to two cores, and a step is late once "
                 "the cores are full or a woken thread is slow: " + WHERE_THE_TIME_GOES)
    flown = [r["vehicles"] for r in runs if args.realtime and r["late_share"] < 0.01]
    result = save({"name": name, "composed": args.composed, "realtime": args.realtime,
                   "targets": {"one_vehicle_x": 10.0, "ten_vehicles_x": 2.0} if not args.realtime else
                   {"blimps_below_1_percent_late": {"processes": 3, "bridges": 10}.get(args.composed, 3)},
                   **({"most_blimps_below_1_percent_late": max(flown, default=0)} if args.realtime else {}),
                   "runs": runs, "where_the_time_goes": where, "what_would_fix_it": WHAT_WOULD_FIX_IT})
    return result


if __name__ == "__main__":
    main()
