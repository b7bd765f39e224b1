"""The failsafe state machine: the one place that decides whether the motors may run.

A blimp is safe with its motors at zero: it floats near neutral buoyancy (thesis 1.1). So every fault
ends in correct flight or in zero motors, within a bound, and never in commands computed from stale
or bad data. The radio bridge runs this machine between the controllers and the radio (the last
process before the motors), over the processes and in the in-process graph alike (apps/cli/inprocess.py).

Triggers (each with its threshold in [failsafe]):
  mocap_stale      the pose behind the commands is older than mocap_timeout (the estimator coasted)
  estimator_stale  no state for estimator_timeout
  command_stale    no command pair for command_timeout
  radio_link_lost  the host's XBee is gone (serial transport)
  node_lost        a required node's liveliness token went away (it died)
  estop            the operator's estop (always latches)

Modes and actions:
  armed    commands go to the motors
  hold     a trigger is active: the last command passed while armed is repeated, for at most
           hold_time; back to armed if every trigger clears in that time
  zero     motors zero, disarmed frames, while any trigger is active
  latched  motors zero until the operator re-arms (and no trigger is active); reached from zero
           when [failsafe] latch = true (the lab default), or at once on estop
With latch = false (the simulator default) zero returns to armed when every trigger has cleared.

Bound on each fault, from the trigger's onset to zero motors: its threshold + hold_time, plus the
period the caller steps the machine at (the radio bridge: on each command pair, and every 0.01 s
while none comes; blimp scenario: every control period). The fault table of docs/faults.md lists them with
the test of each.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from blimp_core.base.messages import FailsafeMode

TRIGGERS = ("mocap_stale", "estimator_stale", "command_stale", "radio_link_lost", "node_lost", "estop")


@dataclass(frozen=True)
class Rule:
    """One row of the order of failsafes: the trigger, who acts on it, what it does."""

    trigger: str
    by: str
    action: str


# Every trigger, the strongest first: when several hold, the first of them acts. The radio bridge's
# machine (this module) acts on the first six at the motors, whatever the set points say; the sequencer's
# guard (blimp_core/gnc/guard.py) on the rest, in the set points. Why this order:
# - estop is the operator's: nothing overrides it.
# - a fault of the data comes before any flight the sequencer would ask for: a landing or a return flown on
#   a stale pose is a command computed from bad data; the motors zero and the blimp floats (thesis 1.1).
# - a hull past the hard fence is about to hit the wall: its action (land, or motors zero) before the
#   battery's landing, which it does not prevent (a landing is flown inside the fence).
# - every landing (critical or low battery, the hard fence's, the operator's) is flown inside the fence:
#   its point is clipped there, so the soft fence never interrupts it to return first (PX4/PX4-Autopilot
#   #12057: a geofence return overrode a low-battery landing and the vehicle fell).
# - the soft fence's return takes over from whatever flies (mission, operator, gamepad) until the hull
#   is back inside; a silent gamepad then holds where the blimp is.
ORDER = (
    Rule("estop", "radio bridge and sequencer", "motors zero at once, latched until blimp mission arm; the mission aborted"),
    Rule("mocap_stale", "radio bridge", "the last command held for hold_time, then motors zero"),
    Rule("estimator_stale", "radio bridge", "the last command held for hold_time, then motors zero"),
    Rule("command_stale", "radio bridge", "the last command held for hold_time, then motors zero"),
    Rule("radio_link_lost", "radio bridge (and the board's link timeout)", "the last command held for hold_time, "
         "then motors zero; no frame reaches the board: its link timeout zeroes them within 0.3 s"),
    Rule("node_lost", "radio bridge", "the last command held for hold_time, then motors zero"),
    Rule("hard_fence", "sequencer", "[fence] hard_action: land inside the fence, or motors zero; latched until "
         "blimp mission arm"),
    Rule("battery_critical", "sequencer", "land inside the fence; no request but a landing, an abort or an estop "
         "taken"),
    Rule("battery_low", "sequencer", "land inside the fence, once: the operator may take over again"),
    Rule("soft_fence", "sequencer", "return inside: Q held at the nearest point where the hull fits, whatever flew"),
    Rule("gamepad_lost", "sequencer", "flown by the gamepad: hold where the blimp is; otherwise a warning"),
)
RANK = {rule.trigger: i for i, rule in enumerate(ORDER)}


def strongest(active) -> str | None:
    """The trigger of `active` that acts (the first of them in ORDER), or None."""
    return min(active, key=RANK.__getitem__, default=None)


@dataclass(frozen=True)
class FailsafeConfig:
    mocap_timeout: float = 0.25
    estimator_timeout: float = 0.2
    command_timeout: float = 0.2
    hold_time: float = 0.1
    latch: bool = False

    @classmethod
    def from_section(cls, section: dict) -> "FailsafeConfig":
        return cls(section["mocap_timeout"], section["estimator_timeout"], section["command_timeout"],
                   section["hold_time"], section["latch"])


@dataclass(frozen=True)
class Transition:
    t: float
    before: FailsafeMode
    after: FailsafeMode
    triggers: tuple[str, ...]
    why: str


@dataclass
class Failsafe:
    """Feed it what happens (on_state, on_command, on_link, on_node, estop, arm); step(now) gives the
    mode. Times are the caller's clock (simulated time in sim mode)."""

    config: FailsafeConfig = field(default_factory=FailsafeConfig)
    mode: FailsafeMode = FailsafeMode.ARMED
    state_at: float | None = None  # when the last state came
    command_at: float | None = None  # when the last command pair came
    pose_age: float = 0.0  # age of the measurement behind the last command pair
    link_up: bool = True
    lost: set = field(default_factory=set)  # required nodes whose liveliness is gone
    estopped: bool = False
    arm_requested: bool = False
    since: float | None = None  # when the current hold began
    transitions: list[Transition] = field(default_factory=list)

    # ------------------------------------------------ what happens

    def on_state(self, now: float) -> None:
        self.state_at = now

    def on_command(self, now: float, pose_age: float) -> None:
        self.command_at, self.pose_age = now, pose_age
        if self.state_at is None or self.state_at < now:
            self.state_at = now  # a command implies the state it answers

    def on_link(self, up: bool) -> None:
        self.link_up = up

    def on_node(self, name: str, alive: bool) -> None:
        (self.lost.discard if alive else self.lost.add)(name)

    def estop(self) -> None:
        self.estopped = True

    def arm(self) -> None:
        """The operator's re-arm: clears an estop and a latch (effective when no trigger is active)."""
        self.estopped = False
        self.arm_requested = True

    # ------------------------------------------------ the machine

    def triggers(self, now: float) -> tuple[str, ...]:
        """The triggers active at `now`, in TRIGGERS order."""
        c = self.config
        active = []
        if self.command_at is not None and self.pose_age > c.mocap_timeout:
            active.append("mocap_stale")
        if self.state_at is not None and now - self.state_at > c.estimator_timeout:
            active.append("estimator_stale")
        if self.command_at is not None and now - self.command_at > c.command_timeout:
            active.append("command_stale")
        if not self.link_up:
            active.append("radio_link_lost")
        if self.lost:
            active.append("node_lost")
        if self.estopped:
            active.append("estop")
        return tuple(active)

    def step(self, now: float) -> FailsafeMode:
        """Advance the machine at `now`; returns the mode (armed | hold | zero | latched)."""
        active = self.triggers(now)
        if "estop" in active:
            self._go(now, FailsafeMode.LATCHED, active, "operator estop")
        elif self.mode == FailsafeMode.ARMED and active:
            if self.config.hold_time > 0:
                self.since = now
                self._go(now, FailsafeMode.HOLD, active, f"holding the last command for at most {self.config.hold_time:g} s")
            else:
                self._go(now, FailsafeMode.ZERO, active, "motors zero")
        elif self.mode == FailsafeMode.HOLD:
            if not active:
                self._go(now, FailsafeMode.ARMED, active, "cleared within the hold")
            elif now - self.since >= self.config.hold_time:
                self._go(now, FailsafeMode.ZERO, active, "hold time over: motors zero")
        if self.mode == FailsafeMode.ZERO and not active:
            if self.config.latch:
                self._go(now, FailsafeMode.LATCHED, active, "cleared; latched until the operator re-arms")
            else:
                self._go(now, FailsafeMode.ARMED, active, "cleared: resuming")
        if self.mode == FailsafeMode.LATCHED and self.arm_requested and not active:
            self._go(now, FailsafeMode.ARMED, active, "re-armed by the operator")
        self.arm_requested = False
        return self.mode

    def _go(self, now: float, mode: FailsafeMode, active: tuple[str, ...], why: str) -> None:
        if mode != self.mode:
            self.transitions.append(Transition(now, self.mode, mode, active, why))
            self.mode = mode

    @property
    def passes(self) -> bool:
        """Commands go to the motors."""
        return self.mode == FailsafeMode.ARMED

    def bound(self, trigger: str) -> float:
        """s from a trigger's onset to zero motors (docs/faults.md's fault table)."""
        c = self.config
        threshold = {"mocap_stale": c.mocap_timeout, "estimator_stale": c.estimator_timeout,
                     "command_stale": c.command_timeout}.get(trigger, 0.0)
        return 0.0 if trigger == "estop" else threshold + c.hold_time
