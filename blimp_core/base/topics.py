"""The topics of the stack and the schema of each: the one place a key meets its type.

A topic is a key relative to its vehicle's prefix, blimp/<vehicle>/<topic>; the bus looks its schema
up here, so a node declares an input or an output by name alone and can never put or take a sample of
another type on it. Raw topics carry the radio's own framing (blimp_core/hw/radio.py), not a sample.
The simulated clock is the one topic of no vehicle.
"""

from __future__ import annotations

from blimp_core.base import messages as m

POSE = "pose"                        # mocap bridge -> estimator: the rigid body, as measured
RANGE = "range"                      # radio bridge -> estimator: the ultrasonic altitude (prototype)
STATE = "state"                      # estimator -> sequencer, controllers, radio bridge
SETPOINT = "setpoint"                # sequencer -> controllers
CMD_ALTITUDE = "cmd/altitude"        # altitude controller -> radio bridge
CMD_PLANAR = "cmd/planar"            # planar controller -> radio bridge
MOTORS = "motors"                    # radio bridge: what it sent the board
FAILSAFE = "failsafe"                # radio bridge: the failsafe machine's transitions
RADIO_STATUS = "radio/status"        # radio bridge: the link, as the bridge sees it
BATTERY = "battery"                  # radio bridge -> sequencer: the board's battery, from its telemetry
TELEOP = "teleop"                    # teleop -> sequencer, radio bridge: the gamepad at each state
RADIO_FRAME = "radio/frame"          # radio bridge -> simulated board (raw)
RADIO_RX = "radio/rx"                # simulated board -> radio bridge: its answers (raw)
MISSION_STATUS = "mission/status"    # sequencer (or an experiment)
MISSION_COMMAND = "mission/command"  # the operator's requests (queries) to the sequencer and radio bridge
SIM_MOCAP = "sim/mocap"              # simulator -> mocap bridge: the simulated OptiTrack
SIM_TRUTH = "sim/truth"              # simulator: ground truth, for evaluation only
SIM_FAULT = "sim/fault"              # the operator's fault requests (queries) to the simulator
HEALTH = "health"                    # health/<node>: each node's figures, 1 Hz
ALIVE = "alive"                      # alive/<node>: each node's liveliness token
DEMO_ECHO = "demo/echo"              # the bus demo (apps/demo_echo.py)

CLOCK = "blimp/clock"                # the simulator's clock: the one key of no vehicle

RAW = None  # the schema of a raw topic

TOPICS: dict[str, type[m.Sample] | None] = {
    POSE: m.Pose, RANGE: m.Range, STATE: m.State, SETPOINT: m.Setpoint, CMD_ALTITUDE: m.AltitudeCommand,
    CMD_PLANAR: m.PlanarCommand, MOTORS: m.Motors, FAILSAFE: m.FailsafeStatus, RADIO_STATUS: m.RadioStatus, BATTERY: m.Battery, TELEOP: m.Teleop,
    RADIO_FRAME: RAW, RADIO_RX: RAW, MISSION_STATUS: m.MissionStatus, MISSION_COMMAND: m.MissionCommand,
    SIM_MOCAP: m.Pose, SIM_TRUTH: m.Truth, SIM_FAULT: m.FaultCommand, HEALTH: m.Health, DEMO_ECHO: m.Pose,
    CLOCK: m.Clock,
}
PER_NODE = (HEALTH, ALIVE)  # topics with one key per node under them

# Who may put each topic of the stack (by app, the identity its certificate names) and who answers each
# request topic: the router's access control is made from these (blimp_core/bus/acl.py), so a node's
# rights are its outputs here and nothing else. The bus demo's topics are not the stack's: not listed.
PUT_BY: dict[str, tuple[str, ...]] = {
    POSE: ("mocap_bridge",), RANGE: ("radio_bridge",), STATE: ("estimator",), SETPOINT: ("sequencer",),
    CMD_ALTITUDE: ("altitude_controller", "experiment", "teleop"),
    CMD_PLANAR: ("planar_controller", "experiment", "teleop"), TELEOP: ("teleop",),
    MOTORS: ("radio_bridge",), FAILSAFE: ("radio_bridge",), RADIO_STATUS: ("radio_bridge",), BATTERY: ("radio_bridge",),
    RADIO_FRAME: ("radio_bridge",), RADIO_RX: ("plant_sim",), MISSION_STATUS: ("sequencer", "experiment"),
    SIM_MOCAP: ("plant_sim",), SIM_TRUTH: ("plant_sim",), CLOCK: ("plant_sim",),
}
ANSWERED_BY: dict[str, tuple[str, ...]] = {MISSION_COMMAND: ("sequencer", "radio_bridge"), SIM_FAULT: ("plant_sim",)}
ASKED_BY = ("operator",)  # the identity of the blimp CLI: the one that may send requests
# outputs whose last sample their app also answers to a query by anyone known (blimp status: who flies)
SERVED_BY: dict[str, tuple[str, ...]] = {MISSION_STATUS: ("sequencer",), BATTERY: ("radio_bridge",)}


def schema(topic: str) -> type[m.Sample] | None:
    """The schema of a topic's samples (None: raw); a topic not in the table is an error naming it."""
    base = topic.split("/", 1)[0] if topic.split("/", 1)[0] in PER_NODE else topic
    try:
        return TOPICS[base]
    except KeyError:
        raise KeyError(f"no topic {topic!r} (the topics: {', '.join(TOPICS)})") from None


def key(vehicle: str, topic: str, node: str = "") -> str:
    """The Zenoh key of a vehicle's topic (of one node's, for the per-node topics): blimp/<vehicle>/<topic>."""
    if topic == CLOCK:
        return CLOCK
    return f"blimp/{vehicle}/{topic}/{node}" if node else f"blimp/{vehicle}/{topic}"


LAUNCHER = "blimp/launcher"  # the launcher's queryables: blimp/launcher/<deployment>/<process>, .../kill/<process>


def launcher_key(deployment: str, process: str = "*", kill: bool = False) -> str:
    """The key of a launcher's status of a process (every process: "*"), or of its kill request."""
    return f"{LAUNCHER}/{deployment}/{'kill/' if kill else ''}{process}"


def of_every_vehicle(topic: str, node: str = "") -> str:
    """The key expression of a topic on every vehicle (of every node: node="*")."""
    return key("*", topic, node)
