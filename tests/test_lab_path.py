"""The lab's path, flown whole on the simulator: poses as NatNet frames from an emulated Motive
(5 % of them false detections, displaced 0.5 m), commands through the radio bridge's serial
transport to an emulated XBee + board on a pseudo-terminal, which is pulled out for 1.5 s mid-flight.
Assertions come from truth.csv (with the motors the board drove) and the nodes' final health."""

from __future__ import annotations

import csv
import json
import math

import pytest

from blimp_core.gnc.mission import Volume, load_mission
from blimp_core.analysis.scenario_files import MISSIONS
from conftest import blimp, free_port

pytestmark = pytest.mark.timeout(600)

PULL, OUTAGE, LINK_TIMEOUT = 20.0, 1.5, 0.3
ROOM = Volume((-3.0, -3.0, 0.0), (3.0, 3.0, 3.5), 0.3)


@pytest.fixture(scope="module")
def lab_run(tmp_path_factory):
    from conftest import Isolation

    tmp = tmp_path_factory.mktemp("lab")
    iso = Isolation(tmp)
    out = tmp / "run"
    result = blimp("sim", "--mocap", "natnet", "--radio", "serial", "--out", str(out),
                   *iso.sets(f"mocap_bridge.command_port={free_port()}", "sim.outlier_rate=0.05",
                             f"sim.serial_outages=[[{PULL}, {OUTAGE}]]"), timeout=580)
    return result, out


def rows(out):
    with open(out / "truth.csv") as f:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]


def health(out, node):
    return next(json.loads(p.read_text()) for p in (out / "health").glob(f"{node}.*.json"))


def test_the_mission_completes_through_natnet_and_serial(lab_run):
    result, out = lab_run
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads((out / "summary.json").read_text())
    v1 = summary["vehicles"]["v1"]
    mission = load_mission(MISSIONS / "waypoints.toml", ROOM)
    assert [a["waypoint"] for a in v1["arrivals"]] == [w.name for w in mission.waypoints]
    for arrival, wp in zip(v1["arrivals"], mission.waypoints):  # judged on the TRUE pose
        assert arrival["error_true"] <= wp.threshold, wp.name
    sim = json.loads((out / "sim.json").read_text())
    mocap = health(out, "mocap")
    assert sim["natnet_frames_sent"] >= sim["steps"] - 1
    assert mocap["events"]["natnet_frames"] >= sim["steps"] - 1  # every pose came over NatNet
    assert "blimp/v1/sim/mocap" not in mocap["received"]


def test_false_detections_are_rejected_not_flown(lab_run):
    result, out = lab_run
    assert result.returncode == 0
    mocap = health(out, "mocap")
    rejected = sum(n for key, n in mocap["rejected"].items() if key.startswith("natnet:"))
    frames = mocap["events"]["natnet_frames"]
    assert 0.03 * frames < rejected < 0.07 * frames  # the 5 % displaced, no more, no fewer
    assert mocap["events"].get("mocap_dropouts", 0) == 0


def test_pulled_serial_link_zeroes_the_motors_and_recovers(lab_run):
    result, out = lab_run
    assert result.returncode == 0
    table = rows(out)
    motors = lambda r: (r["m1"], r["m2"], r["m3"], r["m4"])
    before = [r for r in table if PULL - 1.0 <= r["t"] < PULL]
    cut = [r for r in table if PULL + LINK_TIMEOUT + 0.011 <= r["t"] < PULL + OUTAGE]
    after = [r for r in table if PULL + OUTAGE + 1.0 <= r["t"] < PULL + OUTAGE + 3.0]
    assert any(any(motors(r)) for r in before)
    assert cut and all(motors(r) == (0.0, 0.0, 0.0, 0.0) for r in cut)  # the board's link timeout acted
    assert any(any(motors(r)) for r in after)  # the bridge reopened the port by itself
    log = [line for line in (out / "logs" / "radio.log").read_text().splitlines() if "radio link" in line]
    assert "radio link up" in log[0] and "radio link LOST" in log[1] and "radio link up" in log[2]  # reported, reopened
    assert health(out, "radio")["events"]["radio_link_losses"] >= 1  # (the simulator's exit is one more)
    assert math.isfinite(table[-1]["z"])


@pytest.mark.parametrize("module", ["802.15.4", "transparent"])
def test_a_short_lab_flight_with_an_802154_module_or_in_transparent_mode(tmp_path, module):
    """The lab path with the thesis-era XBee and Motive 2.x: a Series 1 module with 802.15.4 firmware,
    which drops 0x10 (the bridge finds it from HV/VR and sends 0x00, counting 0x89 statuses; the blimp's
    XBee hands the board 0x80 frames), Motive streaming NatNet 3.1. Or both modules in transparent mode
    (AP = 0), Motive (NatNet 4.1) restarting its clock from 0 at 5 s mid-flight, the bridge on local
    stamps: ridden through within a second."""
    from conftest import Isolation

    iso = Isolation(tmp_path)
    mission = tmp_path / "short.toml"
    mission.write_text('[mission]\nname = "short"\nspeed = 0.1\n[[waypoint]]\nname = "A"\n'
                       'position = [0.3, 0.1, 1.7]\nthreshold = 0.1\nhold = 3.0\n')
    sets = (['sim.host_xbee="802.15.4"', 'sim.board_xbee="802.15.4"', "radio_bridge.api_mode=1",
             'sim.natnet_version="3.1"'] if module == "802.15.4"
            else ['sim.board_xbee="transparent"', "radio_bridge.api_mode=0", "sim.natnet_restarts=[5.0]",
                  'mocap_bridge.stamps="local"'])
    out = tmp_path / "run"
    result = blimp("sim", "--mocap", "natnet", "--radio", "serial", "--mission", str(mission), "--out", str(out),
                   *iso.sets(f"mocap_bridge.command_port={free_port()}", *sets), timeout=300)
    assert result.returncode == 0 and "mission completed" in result.stdout, result.stdout + result.stderr
    radio = health(out, "radio")
    figures = json.loads((out / "sim.json").read_text())
    sim = figures["vehicles"]["v1"]
    # nothing refused but the answer to each time a step was sent again (resends), which the board takes once
    assert sim["frames_accepted"] > 500 and set(sim["board_rejections"]) <= {"stale seq"}, sim
    assert sim["frames_rejected"] <= figures["resends"], (sim, figures["resends"])
    mocap = health(out, "mocap")
    if module == "802.15.4":
        assert radio["events"].get("xbee_802.15.4") == 1  # identified from HV/VR
        bridge_log = (out / "logs" / "radio.log").read_text()
        assert "802.15.4 firmware 10EF" in bridge_log and "0x00/0x89/0x80" in bridge_log
        assert mocap["events"].get("natnet_version_3.1") == 1
    else:
        from blimp_core.base.messages import Pose
        from blimp_core.bus.rundir import read_samples

        assert mocap["events"].get("natnet_version_4.1") == 1 and mocap["events"]["natnet_clock_resets"] >= 1
        poses = read_samples(out / "samples" / "v1.pose.msgpack", Pose)
        assert all(p.stamp >= 0.0 for p in poses)
        after = [p for p in poses if 5.0 <= p.stamp < 6.0]
        assert after and sum(p.valid for p in after) >= 0.9 * len(after)  # flying on valid poses through it


def test_a_fleet_through_one_mocap_bridge_and_one_host_xbee(tmp_path):
    """A fleet as a lab has it (deploy/sim-fleet.toml, the twin of deploy/lab-fleet.toml):
    two blimps, ONE process for both mocap bridges (one NatNet client: Motive sends both rigid bodies in
    one frame) and both radio bridges (one host XBee on one serial port, each blimp its own dest64); the
    emulated host module hands each transmit request to the blimp it is addressed to and gives each board's
    reports from its own address. Both missions complete; every frame reached its own board only; each
    bridge got the transmit statuses of its own frames."""
    from blimp_core.base.messages import RadioStatus
    from blimp_core.bus.rundir import read_samples
    from conftest import Isolation

    iso = Isolation(tmp_path)
    out = tmp_path / "run"
    samples = '["pose", "state", "setpoint", "cmd/altitude", "cmd/planar", "motors", "failsafe", "radio/status"]'
    result = blimp("sim", "--config", "deploy/sim-fleet.toml", "--out", str(out),
                   *iso.sets(f"mocap_bridge.command_port={free_port()}", f"recording.samples={samples}"), timeout=300)
    assert result.returncode == 0 and "mission completed" in result.stdout, result.stdout + result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert [a["waypoint"] for a in summary["vehicles"]["v1"]["arrivals"]] == ["W1", "W2"]
    assert [a["waypoint"] for a in summary["vehicles"]["v2"]["arrivals"]] == ["E1", "E2"]
    assert summary["rejected_samples"] == 0 and summary["lockstep_timeouts"] == 0
    # one process ran the four bridges: one log, one pid in the health files of all four
    assert (out / "logs" / "bridges.log").exists() and not (out / "logs" / "mocap.log").exists()
    pids = {p.name.split(".")[1] for node in ("mocap", "mocap-2", "radio", "radio-2")
            for p in (out / "health").glob(f"{node}.*.json")}
    assert len(pids) == 1
    assert "NatNet emulator on 127.0.0.1" in (sim_log := (out / "logs" / "sim.log").read_text()) and \
        ", 1 client(s)" in sim_log  # one NatNet client for both rigid bodies
    sim = json.loads((out / "sim.json").read_text())
    assert sim["serial_frames_unaddressed"] == 0  # every frame the host XBee got named a blimp in range
    for vehicle, bridge in (("v1", "mocap"), ("v2", "mocap-2")):
        board = sim["vehicles"][vehicle]
        assert board["frames_accepted"] >= sim["steps"] - 1, vehicle  # every step's frame reached its board...
        # ...and no other's: nothing refused but, over the serial line, the answer to each time a step was
        # sent again (a subscription routed late at start-up) after its first, which the board takes once
        assert board["radio_refusals"] == {} and set(board["board_rejections"]) <= {"stale seq"}, (vehicle, board)
        assert board["frames_rejected"] <= sim["resends"], (vehicle, board, sim["resends"])
        assert health(out, bridge)["events"]["natnet_frames"] >= sim["steps"] - 1
        # each board's telemetry (one report per frame it took) came to its own blimp's bridge, by source address
        radio = health(out, bridge.replace("mocap", "radio"))
        assert radio["events"]["telemetry"] >= sim["steps"] - 2 and not radio["rejected"], (vehicle, radio)
        status = read_samples(out / "samples" / f"{vehicle}.radio_status.msgpack", RadioStatus)
        last = max(status, key=lambda s: s.sent)
        assert last.sent >= 0.9 * sim["steps"] and last.failed == 0 and last.acked >= last.sent - 10, (vehicle, last)
    log = (out / "logs" / "bridges.log").read_text()
    assert "the host XBee on xbee serves v2 too (dest64 0013A20040B1A2D4)" in log
    assert "NatNet: the client of mocap serves this bridge too" in log
