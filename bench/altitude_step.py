"""Cost of one altitude controller step: observer + filter + disturbance estimate + prediction + law
(target: < 200 us). Measured for V2 at 100 Hz (tau_nom = 0) and for the prototype at 10 Hz
(tau_nom = 0.6 s: the Smith predictor runs; 100 differentiator sub-steps per sample).

    python bench/altitude_step.py       prints the figures, writes bench/results/altitude_step.json
"""

from __future__ import annotations

import math
from results_io import save, seconds_per_call

from blimp_core.gnc.altitude import AltitudeController
from blimp_core.models.params import PROTOTYPE_ALTITUDE, V2_ALTITUDE


def cost(model, rate: float, steps: int) -> float:
    ctrl = AltitudeController(model, 1.0 / rate)
    return seconds_per_call(lambda k: ctrl.step(1.0 / rate, 2.0 + 0.01 * math.sin(0.01 * k), 2.0), steps)


def main() -> dict:
    v2 = cost(V2_ALTITUDE, 100.0, 5000)
    proto = cost(PROTOTYPE_ALTITUDE, 10.0, 1000)
    result = {"name": "altitude_step", "target_us": 200.0,
              "v2_100hz_us": round(v2 * 1e6, 1), "prototype_10hz_us": round(proto * 1e6, 1),
              "note": "the prototype's cost is per 100 ms period: 4 ms differentiator sub-steps, 25 per sample"}
    result = save(result)
    print(f"altitude controller step: V2 at 100 Hz {result['v2_100hz_us']} us, prototype at 10 Hz "
          f"{result['prototype_10hz_us']} us (target < {result['target_us']} us)")
    return result


if __name__ == "__main__":
    main()
