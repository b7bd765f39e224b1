"""Faults injected in a simulated flight, asserted from truth.csv (with the
motors the board drove) and the simulator's figures: a hold of P = (0.60, -0.50, 3.00) m for 55 s
through a 0.2 s mocap dropout, a 2 s mocap dropout, a 1 s radio outage, 1 % corrupted frames and 2 %
lost ones."""

from __future__ import annotations

import csv
import json
import math

import pytest

from conftest import Isolation, blimp

pytestmark = pytest.mark.timeout(600)

P = (0.60, -0.50, 3.00)
SHORT, LONG, RADIO = (30.0, 0.2), (45.0, 2.0), (58.0, 1.0)
LINK_TIMEOUT = 0.3
FAILSAFE_BOUND = 0.25 + 0.1 + 0.011


@pytest.fixture(scope="module")
def faulty_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("faults")
    mission = tmp / "hold100.toml"
    mission.write_text('[mission]\nname = "hold100"\nspeed = 0.08\n[[waypoint]]\nname = "P"\n'
                       f"position = [{P[0]}, {P[1]}, {P[2]}]\nthreshold = 0.10\nhold = 55.0\n")
    iso = Isolation(tmp, recorded=True)  # each fault's failsafe transitions logged into the recording too
    result = blimp("sim", "--mission", str(mission), "--out", str(tmp / "run"),
                   *iso.sets("sim.start=[0.0, 0.0, 2.5, 0.0]", f"sim.mocap_dropouts=[[{SHORT[0]}, {SHORT[1]}], "
                             f"[{LONG[0]}, {LONG[1]}]]", f"sim.radio_outages=[[{RADIO[0]}, {RADIO[1]}]]",
                             "sim.frame_corruption=0.01", "sim.frame_loss=0.02",
                             # the blimp's XBee an 802.15.4 module in API 2: 0x80 frames, escaped, to the core
                             'sim.board_xbee="802.15.4"', "sim.board_api_mode=2"), timeout=580)
    with open(tmp / "run" / "truth.csv") as f:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    return result, tmp / "run", rows


def error(r) -> float:
    q = (r["x"] + 0.05 * math.cos(r["psi"]), r["y"] + 0.05 * math.sin(r["psi"]), r["z"])
    return math.dist(q, P)


def motors(r):
    return (r["m1"], r["m2"], r["m3"], r["m4"])


def between(rows, a, b):
    return [r for r in rows if a <= r["t"] < b]


def test_the_mission_completes_through_every_fault(faulty_run):
    result, run, rows = faulty_run
    assert result.returncode == 0, result.stdout + result.stderr
    assert json.loads((run / "summary.json").read_text())["completed"]


def test_a_short_mocap_dropout_is_ridden_through(faulty_run):
    _, _, rows = faulty_run
    assert all(error(r) < 0.10 for r in between(rows, SHORT[0] - 5.0, SHORT[0] + 5.0))
    assert any(any(motors(r)) for r in between(rows, SHORT[0], SHORT[0] + SHORT[1]))  # flown on the prediction


def test_a_long_mocap_dropout_zeroes_the_motors_within_half_a_second_and_the_flight_resumes(faulty_run):
    _, run, rows = faulty_run
    start, duration = LONG
    # the failsafe's bound: mocap_timeout 0.25 s + hold_time 0.1 s (+ a step), inside the 0.5 s
    assert all(motors(r) == (0.0, 0.0, 0.0, 0.0) for r in between(rows, start + FAILSAFE_BOUND, start + duration))
    assert any(motors(r) != (0.0, 0.0, 0.0, 0.0) for r in between(rows, start, start + 0.25))  # the prediction flown
    assert any(any(motors(r)) for r in between(rows, start + duration, start + duration + 1.0))  # resumed
    assert all(error(r) < 0.10 for r in between(rows, start + duration + 10.0, RADIO[0]))  # and back on P
    mocap = next(json.loads(p.read_text()) for p in (run / "health").glob("mocap.*.json"))
    assert mocap["events"]["mocap_dropouts"] == 1  # the long one only: the short one is shorter than the timeout


def test_a_radio_outage_zeroes_the_motors_within_the_link_timeout(faulty_run):
    _, _, rows = faulty_run
    start, duration = RADIO
    assert any(any(motors(r)) for r in between(rows, start - 1.0, start))
    assert all(motors(r) == (0.0, 0.0, 0.0, 0.0) for r in between(rows, start + LINK_TIMEOUT + 0.011, start + duration))


def test_corrupted_frames_never_reach_the_motors(faulty_run):
    _, run, _ = faulty_run
    v1 = json.loads((run / "sim.json").read_text())["vehicles"]["v1"]
    assert v1["frames_corrupted_injected"] > 50  # 1 % of ~6500 frames
    assert v1["corrupted_accepted_altered"] == 0  # no altered command was ever taken
    # each one refused by the board, or taken with its commands intact (flips that cancel in the checksum)
    assert v1["frames_rejected"] + v1["corrupted_accepted_intact"] == v1["frames_corrupted_injected"]


def test_lost_frames_are_ridden_through(faulty_run):
    """2 % of the frames never reach the board: it keeps the last command for that step (well inside its
    link timeout), so the hold stays within its tolerance away from the other faults."""
    _, run, rows = faulty_run
    v1 = json.loads((run / "sim.json").read_text())["vehicles"]["v1"]
    assert 0.01 * len(rows) < v1["frames_lost_injected"] < 0.03 * len(rows)
    assert all(error(r) < 0.10 for r in between(rows, 22.0, SHORT[0]))
