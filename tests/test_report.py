"""blimp report: the pure tables and series of blimp_core/analysis/report.py, the errors of a run directory that
cannot be reported, the comparison of two runs and the thesis-figure page of --scenarios, both opened
in headless Chromium (the report of a blimp sim run is checked beside that flight, in test_sim_flight.py)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from blimp_core.analysis import report
from blimp_core.base.messages import FailsafeStatus, Setpoint, State
from blimp_core.bus.rundir import SampleLog, read_sample_log, sample_log_path
from browser import png_size, rendered
from conftest import blimp


def test_states_and_set_points_pair_by_the_pose_seq_and_off_is_not_tracked():
    state = {"t": np.array([0.0, 0.1, 0.2, 0.3]), "pose_seq": np.array([5, 6, 7, 8]), "z": np.array([1.0, 1.1, 1.2, 1.3]),
             "s": np.zeros(4), "r": np.array([0.0, 0.3, 0.0, 0.0])}
    # set points answer 6, 7 (twice: the first counts), 8 (off) and 9 (no state)
    setpoint = {"t": np.zeros(5), "state_seq": np.array([6, 7, 7, 8, 9]), "z": np.array([1.0, 1.0, 5.0, 1.0, 1.0]),
                "s": np.zeros(5), "r": np.zeros(5), "flying": np.array([True, True, True, False, True])}
    err = report.tracking_errors(state, setpoint)
    assert err["t"].tolist() == [0.1, 0.2]
    assert np.allclose(err["z"], [0.1, 0.2]) and np.allclose(err["q"], [0.3, 0.0])


def test_arrivals_take_the_true_error_of_the_simulator_and_times_from_the_first_state():
    progress = {"arrivals": [{"waypoint": "W1", "time": 105.0, "error": 0.09, "target": [1, 2, 3], "yaw_when_left": 0.1},
                             {"waypoint": "W2", "time": 110.0, "error": 0.08, "target": [1, 2, 2]}]}
    summary = {"arrivals": [{"waypoint": "W1", "time": 105.0, "error_true": 0.093}]}
    rows = report.arrival_rows(progress, summary, t0=100.0)
    assert [(r["waypoint"], r["time"], r["error_true"]) for r in rows] == [("W1", 5.0, 0.093), ("W2", 10.0, None)]
    assert report.arrival_rows(progress, None, 0.0)[0]["error_true"] is None
    # an older progress file without the waypoint list: the arrivals' targets stand in
    assert [w["name"] for w in report.mission_waypoints(progress)] == ["W1", "W2"]
    assert report.mission_waypoints({"waypoints": [{"name": "A", "position": [0, 0, 1], "threshold": 0.1}]})[0]["name"] == "A"


def test_failsafe_table_lists_transitions_not_the_periodic_status():
    def status(seq, stamp, mode, previous, triggers=""):
        return FailsafeStatus(seq=seq, stamp=stamp, mode=mode, previous=previous, triggers=triggers, why="")

    statuses = [status(0, 1.0, "armed", "armed"), status(1, 2.0, "hold", "armed", "mocap_stale"),
                status(2, 2.1, "zero", "hold", "mocap_stale"), status(3, 3.0, "zero", "zero")]
    rows = report.failsafe_transitions(statuses, t0=1.0)
    assert [(r["time"], r["from"], r["to"]) for r in rows] == [(1.0, "armed", "hold"), (1.1, "hold", "zero")]


def test_tracking_figures_and_time_out_of_armed():
    err = {"t": np.arange(4.0), "z": np.array([0.03, -0.04, 0.0, 0.0]), "q": np.array([0.0, 0.0, 0.0, 0.1])}
    (alt, rms_z, worst_z), (_, rms_q, worst_q) = report.tracking_rows(err)
    assert alt.startswith("altitude") and rms_z == pytest.approx(2.5) and worst_z == pytest.approx(4.0)
    assert rms_q == pytest.approx(5.0) and worst_q == pytest.approx(10.0)
    transitions = [{"time": 1.0, "from": "armed", "to": "hold"}, {"time": 1.1, "from": "hold", "to": "zero"},
                   {"time": 3.0, "from": "zero", "to": "armed"}, {"time": 9.0, "from": "armed", "to": "hold"}]
    assert report.time_not_armed(transitions, end=10.0) == pytest.approx(2.0 + 1.0)  # the last one still out
    assert report.time_not_armed([], end=10.0) == 0.0


def test_page_escapes_what_it_shows():
    section = report.Section("<v1>", [("mission", "a & b")], [report.Table("T", ("x",), [("<script>",)])],
                             [report.Figure("v1-z.png", "z < 1")])
    page = report.page("run <1>", [], [section])
    assert "<script>" not in page and "&lt;script&gt;" in page and "a &amp; b" in page
    assert '<img src="v1-z.png" alt="z &lt; 1">' in page
    assert report.fmt(None) == "-" and report.fmt(float("nan")) == "-" and report.fmt([1.0, 2.5]) == "(1.00, 2.50)"


def test_a_run_without_states_is_refused_with_what_to_record(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    result = blimp("report", str(run))
    assert result.returncode == 2 and "samples" in result.stderr and "state" in result.stderr, result.stderr
    result = blimp("report", str(tmp_path / "nowhere"))
    assert result.returncode == 2 and "no such run directory" in result.stderr
    result = blimp("report")
    assert result.returncode == 2 and "RUN_DIR" in result.stderr and "--scenarios" in result.stderr
    # a sample log with a sample that does not decode: the file is named, nothing is drawn
    log = SampleLog(sample_log_path(run, "v1", "state"))
    log.write(State(seq=0, stamp=0.0, pose_seq=0, x=0.0, y=0.0, z=1.0, psi=0.0, x_dot=0.0, y_dot=0.0, z_dot=0.0,
                    psi_dot=0.0, s=0.05, r=0.0, s_dot=0.0, r_dot=0.0, stale=False, age=0.0).encode())
    log.write(b"\x93\x01\x02")
    log.close()
    result = blimp("report", str(run))
    assert result.returncode == 2 and "v1.state.msgpack" in result.stderr and "does not decode" in result.stderr
    assert not (run / "report" / "index.html").exists()
    # one good state, and a progress file that is not the sequencer's: named, with what is wrong in it
    other = tmp_path / "other"
    log = SampleLog(sample_log_path(other, "v1", "state"))
    log.write(read_sample_log(sample_log_path(run, "v1", "state"))[0])
    log.close()
    (other / "mission-v1.json").write_text('{"mission": "m", "state": "goto", "completed": false, "arrivals": [], '
                                           '"waypoints": [{"name": "A", "position": [1, 2]}]}')
    result = blimp("report", str(other))
    assert result.returncode == 2 and "mission-v1.json: not a progress file" in result.stderr
    assert "waypoint A" in result.stderr
    (other / "mission-v1.json").write_text("[]")  # JSON, but not the sequencer's map
    result = blimp("report", str(other))
    assert result.returncode == 2 and "mission-v1.json: a JSON list, not the map" in result.stderr, result.stderr
    (other / "mission-v1.json").unlink()  # no progress file at all: a run without a sequencer, reported
    result = blimp("report", str(other))
    assert result.returncode == 0, result.stderr
    assert "no mission" in (other / "report" / "index.html").read_text()
    # A half-written summary.json blocked the whole report (a missing one did not), a log cut short
    # was read silently: both reported, with a line saying which and how far
    (other / "summary.json").write_text('{"completed": true, "vehic')
    with open(sample_log_path(other, "v1", "state"), "ab") as f:
        f.write((200).to_bytes(4, "big") + b"\x01\x02\x03")  # a sample's length, then 3 of its 200 bytes
    result = blimp("report", str(other))
    assert result.returncode == 0, result.stderr
    page = (other / "report" / "index.html").read_text()
    assert "summary.json: not whole JSON" in page and "reported without it" in page
    assert "v1.state.msgpack: read up to its last whole sample (1); the 7 bytes after it are a sample cut short" in page


def test_thesis_figures_page_renders_in_headless_chromium(tmp_path):
    out = tmp_path / "thesis"
    result = blimp("report", "--scenarios", "differentiators", "altitude-1", "tracking", "exact", "-o", str(out),
                   timeout=240)
    assert result.returncode == 0, result.stdout + result.stderr
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == ["altitude-1-without.png", "altitude-1.png", "differentiators.png", "exact.png", "tracking-without.png",
                    "tracking.png"]
    seen = rendered(out / "index.html")
    assert sorted(i["src"] for i in seen["images"]) == pngs
    for image in seen["images"]:
        assert image["complete"] and (image["width"], image["height"]) == png_size(out / image["src"]), image
    tables = {t.split("</caption>")[0]: t for t in (out / "index.html").read_text().split("<caption>")[1:]}
    cell = r"<td>([^<]*)</td>"
    # compensation beats none (the thesis's point), both scenarios listed
    closed = next(t for c, t in tables.items() if c.startswith("Largest error"))
    rows = re.findall(f"<tr>{cell * 5}</tr>", closed)
    assert [r[0] for r in rows] == ["altitude-1", "tracking"]
    for name, _, _, with_comp, without in rows:
        assert float(with_comp) < float(without) / 2, name
    # 3.3.4: HG the noisiest velocity of the three, as in the thesis
    comparison = dict((r[0], float(r[2])) for r in re.findall(f"<tr>{cell * 3}</tr>",
                                                              next(t for c, t in tables.items() if c.startswith("3.3.4"))))
    assert set(comparison) == {"HG", "HOSM", "HOMD"} and comparison["HG"] == max(comparison.values())
    # 4.2.1.1: the exact controller beside the point-Q chain, closer to the trajectory on every plant
    exact = re.findall(f"<tr>{cell * 6}</tr>", next(t for c, t in tables.items() if c.startswith("4.2.1.1")))
    by_case = {(plant, controller): float(rms) for plant, controller, rms, *_ in exact}
    plants = {plant for plant, _ in by_case}
    assert plants == {"nominal", "6dof", "6dof, disturbed"}
    assert all(by_case[plant, "exact"] < by_case[plant, "point Q"] for plant in plants), by_case
    assert blimp("report", "--scenarios", "altitude-9").returncode == 2


def test_sample_outputs_are_checked_by_name(tmp_path):
    from blimp_core.base import config

    try:
        config.load("deploy/sim.toml", ['recording.samples=["pose", "stat"]'])
    except config.ConfigError as err:
        assert "[recording] samples" in str(err) and "'state'" in str(err) and "stat" in str(err)
    else:
        raise AssertionError("a misspelt output was accepted")
    assert "state" in config.load("deploy/sim.toml", [])["recording"]["samples"]


def fake_run(run, z_error: float, s_error: float, vehicle: str = "v1", progress: dict | None = None,
             overrides: tuple = ()) -> None:
    """A run directory as a flight leaves it: 10 s of states at 100 Hz holding Q = (1, 0, 2) m with
    the given errors, the set points answering them, the sequencer's progress and launch.json."""
    states, setpoints = SampleLog(sample_log_path(run, vehicle, "state")), SampleLog(sample_log_path(run, vehicle,
                                                                                                      "setpoint"))
    for k in range(1000):
        t = 0.01 * k
        states.write(State(seq=k, stamp=t, pose_seq=k, x=0.95 + s_error, y=0.0, z=2.0 + z_error, psi=0.0, x_dot=0.0,
                           y_dot=0.0, z_dot=0.0, psi_dot=0.0, s=1.0 + s_error, r=0.0, s_dot=0.0, r_dot=0.0,
                           stale=False, age=0.0).encode())
        setpoints.write(Setpoint(seq=k, stamp=t, state_seq=k, mode="position", s=1.0, r=0.0, z=2.0, psi=0.0,
                                 s_dot=0.0, r_dot=0.0, z_dot=0.0, s_ddot=0.0, r_ddot=0.0, z_ddot=0.0).encode())
    states.close()
    setpoints.close()
    if progress is not None:
        (run / f"mission-{vehicle}.json").write_text(json.dumps(progress))
    (run / "launch.json").write_text(json.dumps({"deployment": "sim", "overrides": list(overrides)}))


def test_two_runs_compared_side_by_side_render_in_headless_chromium(tmp_path):
    progress = {"mission": "hold", "state": "done", "completed": True,
                "arrivals": [{"waypoint": "P", "time": 4.0, "error": 0.02, "target": [1.0, 0.0, 2.0]}],
                "waypoints": [{"name": "P", "position": [1.0, 0.0, 2.0], "threshold": 0.1}]}
    fake_run(tmp_path / "a", 0.02, 0.0, progress=progress)
    fake_run(tmp_path / "b", -0.05, 0.10, overrides=("controllers.planar_Kp=0.2",))
    out = tmp_path / "cmp"
    result = blimp("report", str(tmp_path / "a"), str(tmp_path / "b"), "-o", str(out))
    assert result.returncode == 0, result.stdout + result.stderr
    text = (out / "index.html").read_text()
    cell = r"<td>([^<]*)</td>"
    rows = re.findall(f"<tr>{cell * len(report.COMPARISON_HEADER)}</tr>", text)
    assert [r[:3] for r in rows] == [("1", "completed", "1"), ("2", "no mission", "0")]
    assert [tuple(float(x) for x in r[3:]) for r in rows] == [(9.99, 2.0, 2.0, 0.0, 0.0, 0.0),
                                                             (9.99, 5.0, 5.0, 10.0, 10.0, 0.0)]
    assert "controllers.planar_Kp=0.2" in text
    seen = rendered(out / "index.html")
    assert sorted(i["src"] for i in seen["images"]) == ["v1-errors.png", "v1-paths.png"]
    for image in seen["images"]:
        assert image["complete"] and (image["width"], image["height"]) == png_size(out / image["src"]), image
    # what cannot be compared is named
    result = blimp("report", str(tmp_path / "a"), str(tmp_path / "a"))
    assert result.returncode == 2 and "given twice" in result.stderr
    fake_run(tmp_path / "c", 0.0, 0.0, vehicle="v2")
    result = blimp("report", str(tmp_path / "a"), str(tmp_path / "c"))
    assert result.returncode == 2 and "no vehicle flew in every run" in result.stderr and "v2" in result.stderr


def test_the_set_point_modes_become_spans_and_time_per_mode():
    """The near-point phases of `blimp report`: each run of one mode from its first set point to the next
    mode's first; the time in each mode and how often it was entered."""
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    modes = np.array(["off", "position", "position", "return", "position", "turn"], dtype=object)
    spans = report.mode_spans(t, modes)
    assert spans == [(0.0, 0.1, "off"), (0.1, 0.3, "position"), (0.3, 0.4, "return"), (0.4, 0.5, "position"),
                     (0.5, 0.5, "turn")]
    rows = report.time_in_modes(spans)
    assert [r[0] for r in rows] == ["off", "position", "return", "turn"]
    assert dict((m, (round(s, 6), n)) for m, s, n in rows) == {"off": (0.1, 1), "position": (0.3, 2),
                                                                "return": (0.1, 1), "turn": (0.0, 1)}
    assert set(report.NEAR_POINT_MODES) == {"turn", "return", "yaw"}
    zeros = dict.fromkeys(("s", "r", "z", "psi", "s_dot", "r_dot", "z_dot", "s_ddot", "r_ddot", "z_ddot"), 0.0)
    sp = report.setpoint_columns([Setpoint(seq=i, stamp=float(i), state_seq=i, mode=m, **zeros) for i, m in
                                  enumerate(("off", "turn"))])
    assert list(sp["mode"]) == ["off", "turn"] and list(sp["flying"]) == [False, True]
