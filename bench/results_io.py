"""Where every benchmark's figures go: <name>.json in $BLIMP_BENCH_OUT (what `blimp bench` sets: runs/
bench-<time>/ or its --out), else bench/results/ (a script run alone: the figures committed on purpose),
with the machine they came from."""

from __future__ import annotations

import json
import os
import platform
import sys
from pathlib import Path

RESULTS = Path(__file__).parent / "results"
ENV_OUT = "BLIMP_BENCH_OUT"


def results_dir() -> Path:
    return Path(os.environ[ENV_OUT]) if os.environ.get(ENV_OUT) else RESULTS


def seconds_per_call(call, calls: int, repeats: int = 3) -> float:
    """call(k) for k in range(calls), `repeats` times; the best mean: the run least disturbed by
    whatever else the other core is doing."""
    from blimp_core.base.timing import elapsed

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
    folder = results_dir()
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{result['name']}.json").write_text(json.dumps(result, indent=2) + "\n")
    return result
