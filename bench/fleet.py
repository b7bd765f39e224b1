"""Fleet: 1, 2, 5 and 10 simulated blimps in one Zenoh network (one simulator, six processes per
vehicle), lockstep: simulated seconds per wall second, and CPU per vehicle (all processes' user +
system time over the run, startup included, divided by the vehicles).

    python bench/fleet.py [--sizes 1 2 5 10] [--seconds 10]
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


def fleet_config(n: int, path: Path) -> Path:
    names = [f"v{i + 1}" for i in range(n)]
    text = (ROOT / "deploy/sim.toml").read_text().replace('vehicles = ["v1"]', f"vehicles = {names!r}".replace("'", '"'))
    text = text.replace('mission = "deploy/missions/waypoints.toml"', f'mission = "{ROOT / "deploy/missions/hold.toml"}"')
    for name in names[1:]:
        for process, app in CHAIN:
            text += f'\n[processes.{process}-{name}]\napp = "{app}"\nvehicle = "{name}"\n'
    path.write_text(text)
    return path


def cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 2, 5, 10])
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args(argv)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            config = fleet_config(n, Path(tmp) / f"fleet-{n}.toml")
            before = cpu_children()
            s = sim(Path(tmp) / f"run-{n}", f"sim.duration={args.seconds}", "sim.spacing=0.3", "sim.step_timeout=10.0",
                    config=str(config), trace=False)
            cpu = cpu_children() - before
            runs.append({"vehicles": n, "sim_per_wall": round(s.get("sim_per_wall") or 0.0, 2),
                         "simulated_s": s.get("simulated_s"), "wall_s": round(s.get("wall_s") or 0.0, 1),
                         "lockstep_timeouts": s.get("lockstep_timeouts"), "cpu_s": round(cpu, 1),
                         "cpu_s_per_vehicle": round(cpu / n, 1)})
            print(f"  {n:2d} vehicle(s): {runs[-1]['sim_per_wall']}x real time, {runs[-1]['cpu_s_per_vehicle']} CPU s "
                  f"per vehicle", flush=True)
    result = save({"name": "fleet", "targets": {"one_vehicle_x": 10.0, "ten_vehicles_x": 2.0}, "runs": runs,
                   "where_the_time_goes": "a lockstep step waits for every vehicle's chain, and each vehicle adds six "
                                          "processes' CPU a step to two cores: " + WHERE_THE_TIME_GOES,
                   "what_would_fix_it": WHAT_WOULD_FIX_IT})
    return result


if __name__ == "__main__":
    main()
