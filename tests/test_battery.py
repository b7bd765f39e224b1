"""The battery: the monitor's levels (blimp_core/gnc/battery.py), the simulated pack (models/battery.py),
the guard's landing on it (gnc/guard.py), and a simulated mission that runs its pack down and lands
itself, in one process and over the processes alike (the level reaches the sequencer on its own topic:
the flight must still be the same)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from blimp_core.base import config as configmod
from blimp_core.gnc.battery import BatteryConfig, BatteryMonitor
from blimp_core.gnc.guard import BATTERY_LAG, Guard
from blimp_core.gnc.mission import Volume, parse_mission
from blimp_core.gnc.sequencer import Sequencer
from blimp_core.models.battery import OCV, Pack, PackError, open_circuit, pack_from

ROOT = Path(__file__).resolve().parents[1]
DRAINED = ["--set", "sim.battery={capacity = 0.01, charge = 0.25}"]  # runs down within the waypoints mission


def test_a_level_is_reached_only_after_its_threshold_held_and_is_kept():
    monitor = BatteryMonitor(BatteryConfig(cells=2, low=3.5, critical=3.3, hold=3.0, filter=0.5))
    t = 0.0
    for _ in range(100):  # 7.4 V: ok
        t += 0.1
        assert monitor.step(t, 7.4).level == "ok"
    for _ in range(20):  # 2 s at 6.9 V (3.45 V per cell): below low, not for long enough
        t += 0.1
        reading = monitor.step(t, 6.9)
    assert reading.level == "ok" and reading.per_cell == pytest.approx(3.45, abs=0.01)
    for _ in range(20):  # back above: the hold starts again
        t += 0.1
        reading = monitor.step(t, 7.4)
    assert reading.per_cell > 3.6 and reading.level == "ok"
    below_from = None
    while monitor.level == "ok":
        t += 0.1
        reading = monitor.step(t, 6.9)
        if below_from is None and reading.per_cell < 3.5:
            below_from = t
    assert reading.level == "low" and reading.since == pytest.approx(below_from + 3.0, abs=0.11)
    for _ in range(50):  # the load goes, the voltage recovers: the level stays
        t += 0.1
        assert monitor.step(t, 8.0).level == "low"
    while monitor.level != "critical":
        t += 0.1
        monitor.step(t, 6.4)
    assert monitor.since - t == 0.0


def test_a_spike_of_load_is_filtered_out():
    monitor = BatteryMonitor(BatteryConfig(cells=2, hold=3.0, filter=1.0))
    t = 0.0
    for k in range(600):  # 60 s with a 0.5 s dip to 6.0 V every 5 s (a motor's start): never low
        t += 0.1
        assert monitor.step(t, 6.0 if k % 50 < 5 else 7.4).level == "ok"


def test_the_pack_sags_under_load_discharges_and_gives_less_thrust():
    assert [v for _, v in OCV] == sorted(v for _, v in OCV) and open_circuit(1.0) == 4.2 and open_circuit(-1) == 3.0
    pack = Pack(capacity=1.0, charge=1.0, cells=2, resistance=0.2, idle=0.1, motor=1.0)
    assert pack.thrust_factor == pytest.approx(1.0)
    loaded = pack.step(1.0, (1.0, 1.0, 0.0, 0.0))  # 2.1 A through 0.2 ohm
    assert loaded == pytest.approx(8.4 - 2.1 * 0.2, abs=0.01) and pack.thrust_factor < 0.91
    rested = pack.step(1.0, (0.0, 0.0, 0.0, 0.0))
    assert rested > loaded
    charge = pack.charge
    for _ in range(600):
        pack.step(1.0, (1.0, 1.0, 1.0, 1.0))
    assert pack.charge == pytest.approx(charge - 600 * 4.1 / 3600, abs=1e-6) and pack.voltage < loaded
    assert pack_from({}, "v2") is None and pack_from({"capacity": 2.0}, "prototype").cells == 1
    with pytest.raises(PackError, match=r"\[sim\] battery: unknown field 'size'"):
        pack_from({"size": 1}, "v2")
    with pytest.raises(PackError, match=r"\[sim\] battery charge: 1.5, expected a number in \[0, 1\]"):
        pack_from({"charge": 1.5}, "v2")


ROOM = Volume((-3.0, -3.0, 0.0), (3.0, 3.0, 3.5), 0.3)
MISSION = parse_mission({"mission": {"name": "m"}, "waypoint": [{"name": "A", "position": [1.0, 0.0, 1.5],
                                                                 "hold": 1e9}]}, ROOM)


def test_a_battery_level_acts_at_the_first_state_its_lag_later_and_low_lands_once():
    seq = Sequencer(MISSION, ROOM)
    seq.start(0.0, (0.0, 0.0, 1.5))
    guard = Guard(seq)
    guard.on_battery(10.0, "low")
    guard.step(10.0 + BATTERY_LAG / 2, (0.0, 0.0, 1.5), 0.0)
    assert seq.state == "goto"  # not yet: tied to the states by time, not by arrival
    guard.step(10.0 + BATTERY_LAG, (0.0, 0.0, 1.5), 0.0)
    assert seq.state == "land" and seq.message == "landing (battery low)" and guard.flying == "battery"
    assert guard.operator("start") is None  # low: the operator may fly on
    seq.carry_on(11.0, (0.0, 0.0, 1.4))
    guard.step(11.0, (0.0, 0.0, 1.4), 0.0)
    assert seq.state == "goto"  # not landed again for the same level
    guard.on_battery(12.0, "critical")
    guard.step(12.0 + BATTERY_LAG, (0.0, 0.0, 1.4), 0.0)
    assert seq.state == "land" and "critical" in seq.message
    assert "battery is critical" in guard.operator("goto") and guard.operator("estop") is None


@pytest.mark.system  # a minute and a half of simulated flight
def test_a_run_down_battery_lands_the_blimp_in_one_process_and_its_status_says_why():
    from apps.cli import inprocess
    from apps.cli.status import flight_line
    from blimp_core.base import topics
    from blimp_core.base.messages import MissionStatus

    deployment = configmod.load(inprocess.SIM_CONFIG, [DRAINED[1]])
    graph = inprocess.InProcessGraph(deployment)
    statuses: list[MissionStatus] = []
    graph.graph.hub.subscribe(topics.key("v1", topics.MISSION_STATUS), lambda s: statuses.append(
        s.sample if s.sample is not None else MissionStatus.decode(s.payload.to_bytes())))
    try:
        graph.run(deployment["sim"]["duration"])
    finally:
        graph.close()
    seq, vehicle = graph.built(inprocess.SequencerNode).sequencer, graph.sim.vehicles[0]
    assert seq.state == "done" and seq.message == "landed (battery low)"
    assert vehicle.truth.position[2] < 0.05 and vehicle.pack.charge < 0.05
    assert len(seq.arrivals) < len(seq.mission.waypoints)  # it came down before the mission's end
    landing = next(s for s in statuses if s.state == "land")
    assert (landing.flying, landing.message, landing.triggers) == ("battery", "landing (battery low)", "battery_low")
    line = flight_line("v1", {topics.MISSION_STATUS: landing})
    assert line == "v1: land landing (battery low); flown by battery; set-point failsafes: battery_low"


@pytest.mark.system
def test_a_run_down_battery_lands_the_blimp_over_the_processes_as_in_one_process_and_says_why(tmp_path):
    """`blimp sim` with a small pack: the radio bridge's monitor, the battery topic, the sequencer's guard;
    the truth is the in-process flight's byte for byte (the level is tied to a state by its stamp, not by
    when it came); the report says it landed for the battery, and when."""
    from apps.cli import inprocess
    from conftest import blimp

    out = tmp_path / "run"
    result = blimp("sim", *DRAINED, "--out", str(out), timeout=400)
    assert result.returncode == 0, result.stdout + result.stderr
    flight = inprocess.fly(configmod.load(inprocess.SIM_CONFIG, [DRAINED[1]]))
    assert (out / "truth.csv").read_bytes().decode() == flight.truth_csv()
    progress = json.loads((out / "mission-v1.json").read_text())
    assert progress["message"] == "landed (battery low)" and progress["failsafes"][0][1] == "battery low: landing"
    report = blimp("report", str(out), timeout=120)
    assert report.returncode == 0, report.stderr
    page = (out / "report" / "index.html").read_text()
    assert "done (landed (battery low)), ended, flown last by battery" in page and "battery low: landing at" in page
    assert re.search(r"V per cell of 2\); low at \d+\.\d s", page) and "critical at" in page
