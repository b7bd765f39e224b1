"""Cost of one step of the planar chain (chapter 4 on Q, the planar controller process's core), of
one composed 3D control step (altitude + planar + yaw + mixing), and of the whole in-process flight
(gate, estimator, sequencer, controller, 6-DOF plant, mocap). Target: < 500 us per control step.

    python bench/flight_step.py        prints the figures, writes bench/results/flight_step.json
"""

from __future__ import annotations

import math
from results_io import save, seconds_per_call

from apps.cli.inprocess import run_flight
from blimp_core.gnc.flight import FlightController, PlanarChannel
from blimp_core.gnc.sequencer import Reference
from blimp_core.models.params import V2_ALTITUDE, V2_PLANAR
from blimp_core.analysis.scenario_files import NAMED
from blimp_core.base.timing import elapsed


def main() -> dict:
    ctrl = FlightController(V2_ALTITUDE, V2_PLANAR, 0.01)
    ref = Reference("position", 0.6, -0.5, 3.0)
    steps = 5000
    best = seconds_per_call(lambda k: ctrl.step(0.01, 0.6 + 0.001 * math.sin(k), -0.55, 3.0, 1.5, ref), steps)
    planar = PlanarChannel(V2_PLANAR)
    planar_best = seconds_per_call(lambda k: planar.step(0.01, 0.6 + 0.001 * math.sin(k), -0.55, 1.5, ref), steps)
    start = elapsed()
    rows, _ = run_flight(NAMED["waypoints"])
    wall = elapsed() - start
    result = {"name": "flight_step", "target_us": 500.0, "control_step_us": round(best * 1e6, 1),
              "planar_step_us": round(planar_best * 1e6, 1),
              "waypoints_simulated_s": rows[-1]["t"], "waypoints_wall_s": round(wall, 2),
              "waypoints_times_real_time": round(rows[-1]["t"] / wall, 1)}
    result = save(result)
    print(f"planar chain step: {result['planar_step_us']} us; "
          f"composed 3D control step: {result['control_step_us']} us (target < {result['target_us']} us); "
          f"in-process waypoints flight: {result['waypoints_times_real_time']}x real time")
    return result


if __name__ == "__main__":
    main()
