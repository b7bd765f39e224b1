"""Cost of one 10 ms step of the 6-DOF plant (target: < 100 us, i.e. 100x faster than real time).

    python bench/plant_step.py          prints the figure and writes bench/results/plant_step.json
"""

from __future__ import annotations

from results_io import save, seconds_per_call

from blimp_core.models.params import V2_PHYSICAL
from blimp_core.models.sixdof import SixDofPlant

STEPS = 20_000
DT = 0.01


def main() -> dict:
    plant = SixDofPlant(V2_PHYSICAL, position=(0.0, 0.0, 2.0))
    commands = (120.0, 80.0, 150.0, 80.0)
    best = seconds_per_call(lambda k: plant.step(DT, commands), STEPS)
    result = {"name": "plant_step", "us_per_step": round(best * 1e6, 2), "dt_s": DT,
              "times_real_time": round(DT / best, 1), "target_us": 100.0}
    result = save(result)
    print(f"6-DOF plant: {result['us_per_step']} us per {DT * 1e3:.0f} ms step "
          f"({result['times_real_time']}x real time; target < {result['target_us']} us)")
    return result


if __name__ == "__main__":
    main()
