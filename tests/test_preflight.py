"""`blimp preflight`: the checks of a first flight the stack makes itself, then what the operator confirms."""

from __future__ import annotations

from pathlib import Path

import pytest

from apps.cli.preflight import TO_CONFIRM, flight_checks
from blimp_core.base import config as configmod

ROOT = Path(__file__).resolve().parents[1]


def lines(checks) -> list[str]:
    return [c.line() for c in checks]


def test_the_lab_file_is_set_for_a_first_flight_and_the_simulation_file_is_not():
    lab = lines(flight_checks(configmod.load(ROOT / "deploy" / "lab.toml")))
    assert all(line.startswith("ok") for line in lab), lab
    assert any("fence: 4 walls, ceiling at 3.5 m, hull 1.05 x 0.62 m" in line and "6 waypoint(s)" in line for line in lab)
    sim = lines(flight_checks(configmod.load(ROOT / "deploy" / "sim.toml")))
    assert any(line.startswith("WARN  failsafe latch: after a failsafe the flight resumes by itself") for line in sim)
    assert any(line.startswith("WARN  mission start: at the first state") for line in sim)


def test_a_waypoint_beyond_the_fence_and_thresholds_in_the_wrong_order_fail_with_their_fix(tmp_path):
    mission = tmp_path / "wall.toml"
    mission.write_text('[mission]\nname = "wall"\n[[waypoint]]\nname = "W"\nposition = [2.6, 0.0, 1.5]\n')
    bad = lines(flight_checks(configmod.load(ROOT / "deploy" / "lab.toml", [f'sequencer.mission="{mission}"'])))
    assert bad[0].startswith("FAIL  fence and mission:") and "waypoint W" in bad[0] and "fix: move the waypoint" in bad[0]
    swapped = lines(flight_checks(configmod.load(ROOT / "deploy" / "lab.toml", ["battery.low=3.2", "battery.critical=3.4"])))
    assert any(line.startswith("FAIL  battery thresholds") and "critical below low" in line for line in swapped)
    off = lines(flight_checks(configmod.load(ROOT / "deploy" / "lab.toml", ["fence.enabled=false"])))
    assert any(line.startswith("WARN  fence: off") for line in off)


@pytest.mark.system
def test_preflight_runs_the_doctors_checks_and_lists_what_to_confirm_even_when_they_fail(tmp_path):
    from conftest import blimp, free_port

    result = blimp("preflight", "--config", "deploy/lab.toml", "--set", f'radio_bridge.serial_port="{tmp_path / "no"}"',
                   "--set", 'mocap_bridge.server="127.0.0.1"', "--set", f"mocap_bridge.command_port={free_port()}",
                   timeout=60)
    assert result.returncode == 1
    out = result.stdout
    assert "ok    fence:" in out and "FAIL  serial port" in out and "fix the FAIL lines first" in out
    assert out.rstrip().endswith(f"[{len(TO_CONFIRM)}] {TO_CONFIRM[-1]}")
