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
                "fleet": "fleet", "firmware_mac": "radio MAC", "web_view": "live view in a browser",
                "fleet-chain": "each chain composed", "realtime_cpu": "cores to fly one blimp"}
    for name, words in expected.items():
        assert (name in saved) == any(words in line for line in lines), name
    for name in ("pipeline_latency", "rate_limit", "lockstep_speed", "fleet", "fleet-chain", "firmware_mac",
                 "realtime_cpu"):  # missed targets say why
        data = json.loads((ROOT / "bench" / "results" / f"{name}.json").read_text())
        assert data.get("where_the_time_goes") and data.get("what_would_fix_it"), name


def test_blimp_bench_leaves_the_committed_figures_alone(tmp_path, monkeypatch):
    """Issue 19: every `blimp bench` overwrote bench/results/, dirtying the checkout. Its figures go to
    runs/bench-<time>/ or --out ($BLIMP_BENCH_OUT for each script); --table --out reads them there."""
    import sys

    sys.path.insert(0, str(ROOT / "bench"))
    import results_io

    committed = {p.name: p.read_bytes() for p in (ROOT / "bench" / "results").glob("*.json")}
    monkeypatch.setenv(results_io.ENV_OUT, str(tmp_path / "out"))
    results_io.save({"name": "plant_step", "us_per_step": 1.0, "times_real_time": 2.0})
    assert json.loads((tmp_path / "out" / "plant_step.json").read_text())["us_per_step"] == 1.0
    assert {p.name: p.read_bytes() for p in (ROOT / "bench" / "results").glob("*.json")} == committed
    table = blimp("bench", "--table", "--out", str(tmp_path / "out"), timeout=60)
    assert table.returncode == 0 and "| one 10 ms step of the 6-DOF plant | 1.0 us (2.0x real time) |" in table.stdout
    assert "fleet" not in table.stdout  # only what that folder holds
