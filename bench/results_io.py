"""Where every benchmark's figures go: bench/results/<name>.json, with the machine they came from."""

from __future__ import annotations

import json
import os
import platform
import sys
from pathlib import Path

RESULTS = Path(__file__).parent / "results"


def seconds_per_call(call, calls: int, repeats: int = 3) -> float:
    """call(k) for k in range(calls), `repeats` times; the best mean: the run least disturbed by
    whatever else the other core is doing."""
    from blimp_core.timing import elapsed

    best = float("inf")
    for _ in range(repeats):
        start = elapsed()
        for k in range(calls):
            call(k)
        best = min(best, (elapsed() - start) / calls)
    return best


def save(result: dict) -> dict:
    result = {**result, "machine": platform.machine(), "node": platform.node(), "cores": os.cpu_count(),
              "python": sys.version.split()[0]}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{result['name']}.json").write_text(json.dumps(result, indent=2) + "\n")
    return result
