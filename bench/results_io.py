"""Where every benchmark's figures go: bench/results/<name>.json, with the machine they came from."""

from __future__ import annotations

import json
import os
import platform
import sys
from pathlib import Path

RESULTS = Path(__file__).parent / "results"


def save(result: dict) -> dict:
    result = {**result, "machine": platform.machine(), "node": platform.node(), "cores": os.cpu_count(),
              "python": sys.version.split()[0]}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{result['name']}.json").write_text(json.dumps(result, indent=2) + "\n")
    return result
