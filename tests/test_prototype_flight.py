"""The prototype flown through its whole lab path, in lockstep, on real processes and a real router:
simulated altitude -> the board's firmware core (its range reading) -> the emulated XBees -> radio
bridge -> estimator -> sequencer -> altitude controller -> radio bridge -> XBees -> board -> motors.

The thesis's altitude tests 3.5.2-3.5.4 through that path fly exactly what the in-process twin of the
path computes (`blimp_core/analysis/scenarios.py` with sensor = "ultrasonic": the same readings and chain), so
the path adds no error of its own; the twin's settled errors are the path's, within SETTLED of 2 m
(tests/test_prototype.py). A reading lost or out of range is counted and not flown on; no telemetry
zeroes the motors within the failsafe's bound; with a radio key, a forged report is not flown on."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

from blimp_core.analysis import scenario_files, scenarios
from blimp_core.gnc.altitude import AltitudeGains
from blimp_core.gnc.flight import disturbance_scaled
from blimp_core.base.messages import FailsafeStatus, Range, State
from blimp_core.bus.rundir import read_samples
from blimp_core.hw.xbee_link import receive_frame
from conftest import ROOT, Isolation, blimp
from test_prototype import SCALE, SETTLED, protocol_report


def inline(value) -> str:
    """A TOML inline value (for --set)."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {inline(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(inline(v) for v in value) + "]"
    return f'"{value}"' if isinstance(value, str) else repr(value)


def start_sim(tmp: Path, *sets: str, mission: Path | None = None) -> tuple[subprocess.Popen, Isolation, Path]:
    tmp.mkdir(parents=True, exist_ok=True)
    iso = Isolation(tmp)
    run = tmp / "run"
    args = [sys.executable, "-m", "apps.cli.main", "sim", "--config", "deploy/sim-prototype.toml", "--out", str(run),
            *iso.sets(*sets)] + (["--mission", str(mission)] if mission else [])
    return subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True), iso, run


def truth(run: Path) -> dict[str, list[float]]:
    with open(run / "truth.csv") as f:
        rows = list(csv.DictReader(f))
    return {c: [float(r[c]) for r in rows] for c in ("t", "z", "m2", "m4")}


def radio_events(run: Path) -> dict:
    (path,) = (run / "health").glob("radio.*.json")
    return json.loads(path.read_text())["events"]


def test_altitude_1_to_3_through_the_ultrasonic_path_fly_the_twin_exactly(tmp_path):
    """All three at once (two cores); altitude-1 with a radio key, while an attacker on the bus puts forged
    reports of the board (version 2: no MAC) with a reading far ahead: never flown on."""
    key = tmp_path / "blimp.key"
    key.write_text(os.urandom(16).hex() + "\n")
    runs = {}
    for name, table in scenarios.ALTITUDE_DISTURBANCES.items():
        sets = [f"sim.disturbance={inline(table)}"] + ([f'radio_bridge.key_file="{key}"'] if name == "altitude-1"
                                                       else [])
        runs[name] = start_sim(tmp_path / name, *sets)
    attacker = runs["altitude-1"][1].session("deploy/sim-prototype.toml")
    forged = receive_frame("digimesh", protocol_report(1, 0, 0, 0, 0x08, (0xFFFF, 10**6, 1, 0)), 0x0013A20040B1A2C3,
                           0xFFFE, False)
    stop = threading.Event()

    def forge():
        pub = attacker.declare_publisher("blimp/v1/radio/rx")
        while not stop.wait(0.2):
            pub.put(forged)

    forger = threading.Thread(target=forge, daemon=True)
    forger.start()
    try:
        outputs = {name: sim.communicate(timeout=240)[0] for name, (sim, _, _) in runs.items()}
    finally:
        stop.set()
        forger.join(2)
        attacker.close()
    for name, (sim, _, run) in runs.items():
        assert sim.returncode == 0, f"{name}:\n{outputs[name][-3000:]}"
        flown = truth(run)
        spec = replace(scenario_files.NAMED[name], sensor="ultrasonic", gains=disturbance_scaled(AltitudeGains(), SCALE))
        twin = scenarios.run_altitude(spec)
        assert len(flown["z"]) > len(twin)  # the mission held past the scenario's 200 s
        assert flown["z"][:len(twin)] == [r["z"] for r in twin], name  # the same floats, step by step
        assert flown["m2"] == flown["m4"]  # the vertical pair, mixed M2 = M4 = u_z
        assert scenarios.settled_error(spec, twin) <= SETTLED
        events = radio_events(run)
        assert events["range_readings"] >= len(twin) and "range_lost" not in events
    assert radio_events(runs["altitude-1"][2])["telemetry_unauthenticated"] >= 1  # the forgeries came, refused


def test_lost_and_out_of_range_readings_are_not_flown_on_and_no_telemetry_zeroes_the_motors(tmp_path):
    mission = tmp_path / "short.toml"
    mission.write_text('[mission]\nname = "short"\nkind = "altitude"\n[[setpoint]]\nz = 2.0\nhold = 10.0\n')
    sim, _, run = start_sim(tmp_path, "sim.ultrasonic_lost=[[20.0, 0.2]]", "sim.ultrasonic_out_of_range=[[25.0, 0.1]]",
                            "sim.telemetry_outages=[[30.0, 1.0]]", mission=mission)
    out = sim.communicate(timeout=180)[0]
    assert sim.returncode == 0, out[-3000:]  # and flight resumed: the mission completed
    events = radio_events(run)
    assert (events["range_lost"], events["range_out_of_range"], events["range_missed"]) == (2, 1, 10)
    readings = {r.board_seq: r for r in read_samples(run / "samples/v1.range.msgpack", Range)}
    assert [readings[k].problem for k in (200, 201, 250)] == ["lost", "lost", "out_of_range"]
    assert not any(readings[k].valid for k in (200, 201, 250)) and readings[199].valid
    assert not set(readings) & set(range(300, 310))  # the outage: nothing reached the host
    states = {s.pose_seq: s for s in read_samples(run / "samples/v1.state.msgpack", State)}
    for k, last in ((200, 199), (201, 199), (250, 249)):  # coasted from the last reading, never the reading's 0 m
        assert states[k].stale and abs(states[k].z - readings[last].z) < 0.05 and not states[last].stale
    flown = truth(run)
    # the bound: no state for estimator_timeout (0.3 s), the hold (0.1 s), one step (0.1 s)
    outage = [m for t, m in zip(flown["t"], flown["m2"]) if 30.5 <= t < 31.0]
    assert len(outage) == 5 and all(m == 0.0 for m in outage)
    assert any(m != 0.0 for t, m in zip(flown["t"], flown["m2"]) if 29.0 <= t < 30.0)  # flying before it
    zeroed = [f for f in read_samples(run / "samples/v1.failsafe.msgpack", FailsafeStatus)
              if f.mode == "zero" and f.why != "periodic"]
    assert zeroed and 30.0 < zeroed[0].stamp <= 30.5 + 1e-6 and "estimator_stale" in zeroed[0].triggers
    replayed = blimp("replay", str(run), timeout=60)  # the readings through the chain again: what flew
    assert replayed.returncode == 0 and "identical" in replayed.stdout, replayed.stdout + replayed.stderr
    assert "range readings of v1" in replayed.stdout


def test_doctor_hears_the_emulated_boards_readings_at_10_hz_and_names_a_dead_sensor(tmp_path):
    from apps.sim.board_emulator import BoardEmulator
    from blimp_core.hw.board import Board
    from blimp_core.hw.rangefinder import pulse_width_us
    from blimp_core.hw.xbee_link import HOST64, XBeeLink

    link = tmp_path / "xbee"
    firmware = Board(u_max=255, link="api2", host64=HOST64, telemetry=True, telemetry_period=0.1, ultrasonic=True)
    emulator = BoardEmulator(firmware, XBeeLink(host_escaped=True, board_escaped=True), link)
    width = {"us": pulse_width_us(1.5)}
    stop = threading.Event()

    def board():  # the Fio's loop: a reading every 100 ms, the UART polled
        start, n = time.monotonic(), 0
        while not stop.wait(0.002):
            t = time.monotonic() - start
            if t >= 0.1 * n:
                firmware.range_reading(t, width["us"])
                n += 1
            emulator.poll(t)

    thread = threading.Thread(target=board, daemon=True)
    thread.start()
    sets = ["--set", f'radio_bridge.serial_port="{link}"']
    try:
        good = blimp("doctor", "--config", "deploy/lab-prototype.toml", *sets, timeout=60)
        width["us"] = 0  # the sensor unplugged: every pulse missing
        dead = blimp("doctor", "--config", "deploy/lab-prototype.toml", *sets, timeout=60)
    finally:
        stop.set()
        thread.join(2)
        emulator.close()
    assert good.returncode == 0, good.stdout + good.stderr
    line = next(x for x in good.stdout.splitlines() if "ultrasonic" in x)
    assert line.startswith("ok") and "altitude 1.50 m" in line
    rate = float(line.split("ultrasonic: ")[1].split(" readings/s")[0])
    assert 8.5 <= rate <= 11.5
    assert dead.returncode == 1
    assert "FAIL  ultrasonic:" in dead.stdout and "lost" in dead.stdout and "PB0" in dead.stdout
