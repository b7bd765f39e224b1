"""The benchmark runner's table (no timing is asserted: the figures live in bench/results/)."""

from __future__ import annotations

import json

from conftest import ROOT, blimp


def test_blimp_bench_table_lists_every_saved_result():
    result = blimp("bench", "--table", timeout=60)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == "| what | figure | target |"
    saved = {p.stem for p in (ROOT / "bench" / "results").glob("*.json")}
    expected = {"plant_step": "6-DOF plant", "altitude_step": "altitude chain", "flight_step": "planar chain",
                "pipeline_latency": "pose -> radio frame", "rate_limit": "highest rate", "lockstep_speed": "lockstep",
                "fleet": "fleet", "firmware_mac": "radio MAC"}
    for name, words in expected.items():
        assert (name in saved) == any(words in line for line in lines), name
    for name in ("pipeline_latency", "rate_limit", "lockstep_speed", "fleet", "firmware_mac"):  # missed targets say why
        data = json.loads((ROOT / "bench" / "results" / f"{name}.json").read_text())
        assert data.get("where_the_time_goes") and data.get("what_would_fix_it"), name
