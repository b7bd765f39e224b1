"""`blimp preflight`: before a real flight, the checks the stack can make itself (the deployment, the fence
around the mission, the failsafes' settings, then every check of blimp doctor: the links, the radio, the
battery), and what the operator must confirm by eye and hand (README: Your first flight)."""

from __future__ import annotations

from apps.cli.doctor import Check, check_certificates, check_natnet, check_radio
from blimp_core.base import config as configmod

# what no check of the stack can see: the operator confirms each before the blimp leaves the floor
TO_CONFIRM = (
    "the fence drawn in the live view (mission/fence) is inside the room's real walls and under its ceiling",
    "the battery reading above is what a meter on the pack says, and the pack is charged",
    "the way to take over is at hand: blimp mission hold, land and estop from this terminal (the launcher's "
    "operator socket answers even when the bus is flooded)",
    "estop tried once launched: blimp mission estop, then blimp status shows the failsafe latched and the "
    "board's telemetry the last command disarmed (its motors at zero duty); blimp mission arm to fly",
    "the blimp floats near neutral with its motors off (a pinch of ballast either way), the room clear of people "
    "under its path",
)


def flight_checks(deployment: configmod.Deployment) -> list[Check]:
    """What the deployment file says about the first flight: the fence and the mission in it, the
    failsafes' settings, the battery's thresholds."""
    from blimp_core.gnc.chain import sequencer_stage
    from blimp_core.gnc.mission import MissionError

    checks = []
    try:
        stage = sequencer_stage(deployment)
    except MissionError as err:
        return [Check(False, "fence and mission", str(err), "move the waypoint inside the fence, or the fence "
                      "([fence] polygon, [flight] volume_min/max) out to the room's walls")]
    fence, mission = stage.guard.fence, stage.sequencer.mission
    if fence is None:
        checks.append(Check(True, "fence", "off ([fence] enabled = false): nothing keeps the hull inside the room",
                            "set [fence] enabled = true", warn=True))
    else:
        checks.append(Check(True, "fence", f"{fence.room()}, {deployment['fence']['hard_action']} at the hard "
                            f"fence; the {len(mission.waypoints)} waypoint(s) of {mission.name!r} fit inside"))
    failsafe = deployment["failsafe"]
    checks.append(Check(True, "failsafe latch", "after a failsafe the motors stay zero until blimp mission arm"
                        if failsafe["latch"] else "after a failsafe the flight resumes by itself",
                        "set [failsafe] latch = true for a flight with people in the room", warn=not failsafe["latch"]))
    autostart = deployment["sequencer"]["autostart"]
    checks.append(Check(True, "mission start", "at the first state: the blimp flies as soon as the stack runs"
                        if autostart else "on blimp mission start", "set [sequencer] autostart = false",
                        warn=autostart))
    battery = deployment["battery"]
    checks.append(Check(battery["critical"] < battery["low"], "battery thresholds",
                        f"low {battery['low']:g} V, critical {battery['critical']:g} V per cell, each held "
                        f"{battery['hold']:g} s", "set [battery] critical below low"))
    return checks


def run_preflight(config_path: str, sets: list[str], host: str | None = None) -> int:
    try:
        deployment = configmod.load(config_path, sets)
    except configmod.ConfigError as err:
        print(f"FAIL  config: {err}\n      fix: correct the file and run blimp preflight again")
        return 1
    print(f"ok    config: {config_path} ({deployment['deployment']['name']}, vehicles {', '.join(deployment.vehicles)})")
    checks = flight_checks(deployment)
    for c in checks:
        print(c.line(), flush=True)
    links = check_certificates(deployment, host) + check_natnet(deployment)
    for vehicle in deployment.vehicles:
        links += [c for c in check_radio(deployment, vehicle) if c not in links]
    for c in links:
        print(c.line(), flush=True)
    checks += links
    failed = [c for c in checks if not c.ok]
    print(f"{len(checks) - len(failed)} of {len(checks)} checks passed" + ("" if not failed else "; fix the FAIL lines first"))
    print("confirm before the blimp leaves the floor:")
    for i, item in enumerate(TO_CONFIRM, 1):
        print(f"  [{i}] {item}")
    return 1 if failed else 0
