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
    """Every `blimp bench` overwrote bench/results/, dirtying the checkout. Its figures go to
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


def test_the_goals_of_one_run_are_divided_by_its_floor_and_each_miss_says_why(tmp_path):
    """`blimp bench` sets each goal against the figures of the same run, divides each by the
    zenoh-python ping-pong floor of that run (floor.json), and gives each miss its result file's
    where_the_time_goes and what would be needed (goals.json)."""
    import sys

    sys.path.insert(0, str(ROOT / "bench"))
    import run_all

    def put(name, data):
        (tmp_path / f"{name}.json").write_text(json.dumps({"name": name, **data}))

    put("floor", {"paced": {"rtt": {"p50_ms": 0.5}, "cpu_us_per_message": 200.0},
                  "flat_out": {"rtt": {"p50_ms": 0.25}, "cpu_us_per_message": 100.0}})
    put("lockstep_speed", {"multi_process_x": 2.0, "composed_x": {"sim-compact": 16.0}, "pipelined_30ms_x": {"sim": 8.0},
                           "where_the_time_goes": "seven links", "what_would_fix_it": "fewer links"})
    put("realtime_cpu", {"runs": [{"config": "sim", "cores": 0.5}], "where_the_time_goes": "w", "what_would_fix_it": "f"})
    put("fleet-bridges-realtime", {"most_blimps_below_1_percent_late": 4, "runs": [
        {"vehicles": 4, "late_share": 0.005}, {"vehicles": 10, "late_share": 0.2}], "where_the_time_goes": "cores"})
    rows, text = run_all.goals(tmp_path, write=True)
    by = {(r["goal"], r["deployment"]): r for r in rows}
    strict = by["lockstep, waypoints, strict", "sim"]
    assert not strict["met"] and strict["where_the_time_goes"] == "seven links" and strict["what_would_be_needed"] == "fewer links"
    assert strict["against_the_floor"].startswith("20.0 floor round trips")  # 10 ms / 2.0x / 0.25 ms
    assert by["lockstep, waypoints, strict", "sim-compact"]["met"] and "where_the_time_goes" not in by[
        "lockstep, waypoints, strict", "sim-compact"]
    assert by["lockstep with the V2's 30 ms loop delay", "sim"]["met"]
    assert by["cores to fly one blimp at 100 Hz in real time", "sim"]["against_the_floor"].startswith("25 messages' CPU")
    fleet = next(r for r in rows if r["goal"].startswith("blimps flown in real time"))
    assert fleet["figure"] == 4 and not fleet["met"] and "10: 20.0 % late" in fleet["against_the_floor"]
    assert json.loads((tmp_path / "goals.json").read_text())["goals"] == rows
    assert "| lockstep, waypoints, strict | sim | 2.0 | >= 5.0x | no |" in text
