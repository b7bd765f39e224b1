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
from blimp_core.analysis.scenarios import MISSIONS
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
    sim = json.loads((out / "sim.json").read_text())["vehicles"]["v1"]
    assert sim["frames_accepted"] > 500 and sim["board_rejections"] == {}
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
