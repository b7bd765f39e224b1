"""Cost of one 10 ms step of the 6-DOF plant (target: < 100 us, i.e. 100x faster than real time).

    python bench/plant_step.py          prints the figure and writes bench/results/plant_step.json
"""

from __future__ import annotations

import json
import platform
import sys
from pathlib import Path

from blimp_core.params import V2_PHYSICAL
from blimp_core.sixdof import SixDofPlant
from blimp_core.timing import elapsed

STEPS = 20_000
DT = 0.01


def main() -> dict:
    plant = SixDofPlant(V2_PHYSICAL, position=(0.0, 0.0, 2.0))
    commands = (120.0, 80.0, 150.0, 80.0)
    best = float("inf")
    for _ in range(3):  # best of three: the least disturbed by the other core's load
        start = elapsed()
        for _ in range(STEPS):
            plant.step(DT, commands)
        best = min(best, (elapsed() - start) / STEPS)
    result = {"name": "plant_step", "us_per_step": round(best * 1e6, 2), "dt_s": DT,
              "times_real_time": round(DT / best, 1), "target_us": 100.0,
              "python": sys.version.split()[0], "machine": platform.machine(), "node": platform.node()}
    out = Path(__file__).parent / "results" / "plant_step.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"6-DOF plant: {result['us_per_step']} us per {DT * 1e3:.0f} ms step "
          f"({result['times_real_time']}x real time; target < {result['target_us']} us)")
    return result


if __name__ == "__main__":
    main()
