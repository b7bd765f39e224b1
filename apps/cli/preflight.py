"""`blimp preflight`: before a real flight, the checks the stack can make itself (the deployment, the fence
around the mission, the failsafes' settings, then every check of blimp doctor: the links, the radio, the
battery), and what the operator must confirm by eye and hand (README: "Your first flight")."""

from __future__ import annotations

from apps.cli.doctor import Check, link_checks, loaded, summary
from blimp_core.base import config as configmod

# what no check of the stack can see: the operator confirms each before the blimp leaves the floor
TO_CONFIRM = (
    "the fence drawn in the live view (mission/fence) is inside the room's real walls and under its ceiling",
    "the battery reading above is what a meter on the pack says, and the pack is charged",
    "the way to take over is at hand: the gamepad (its sticks in the gamepad line above follow yours; a stick "
    "moved takes over, Start hands back), and blimp mission hold, land and estop from this terminal",
    "estop tried once launched, on the gamepad (B) and with blimp mission estop: blimp status shows the "
    "failsafe latched and the board's telemetry the last command disarmed (its motors at zero duty); blimp "
    "mission arm to fly",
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
    deployment = loaded(config_path, sets, "preflight")
    if deployment is None:
        return 1
    checks = flight_checks(deployment)
    for c in checks:
        print(c.line(), flush=True)
    failed = summary(checks + link_checks(deployment, host))
    print("confirm before the blimp leaves the floor:")
    for i, item in enumerate(TO_CONFIRM, 1):
        print(f"  [{i}] {item}")
    return failed
