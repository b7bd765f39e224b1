"""The sequencer's guard: the failsafes that act on set points, around the mission's state machine, in
the order of blimp_core/gnc/failsafe.py ORDER (the radio bridge's machine acts on the rest, at the motors).

Each step the guard looks at where the hull is (the fence, blimp_core/gnc/fence.py) and what it has been
told (the battery's level), starts what must be started (a landing, an abort), steps the mission's
sequencer, and hands on its reference changed as the strongest active trigger says:

  hard_fence        the hull more than [fence] hard_margin beyond the walls: land inside the fence, or
                    motors zero ([fence] hard_action); latched: no operator request but a landing, an
                    abort or an estop is taken until `arm`
  battery_critical  land (a landing under way goes on); no operator request but a landing, an abort or an
                    estop is taken
  battery_low       land, once: the operator may take over again (their request is the newest act)
  soft_fence        the hull beyond the walls: return, Q held at a point RETURN_CLEARANCE inside where
                    the hull fits (chosen at the onset), until the hull is RETURN_CLEARANCE inside; then
                    whatever flew before flies again
  gamepad_lost      flown by the gamepad: held where the blimp is (assisted, sticks centred); otherwise
                    a warning
  (none)            the reference of whoever flies (mission, operator, gamepad), clipped into the fence

A landing's point is clipped into the fence, so every landing ends inside it and no return interrupts it.

The gamepad (blimp_core/gnc/teleop.py: its modes) and the operator's CLI never fight: the newest act flies.
A stick moved past its dead zone during the mission takes over into assisted at that state; its buttons
hand back to the mission (on to the waypoint it was flying to), switch manual and assisted, land, estop;
a CLI request taken hands the flight back to the mission or the operator. While the gamepad flies, the
return inside the fence also takes over when the hull would be beyond it within [fence] lookahead at its
present velocity: the pilot flies at the wall, the guard brakes before it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from blimp_core.gnc.failsafe import strongest
from blimp_core.gnc.fence import Fence
from blimp_core.gnc.mission import MissionError
from blimp_core.gnc.sequencer import Reference, Sequencer
from blimp_core.gnc.teleop import Assisted, Sticks, TeleopConfig

RETURN_CLEARANCE = 0.02  # m inside the walls the return aims for, and that ends it
# s after its stamp that a battery level acts, at the first state that late. The level comes on its own
# topic, beside the states, and the bus orders no two publishers, so it is tied to a state by time, not by
# when it arrived: in a lockstep simulation ten steps of frames have gone round through the radio bridge
# that published it by then, so it has come and the flight is the same each run (tests/test_battery.py
# holds a flight over the processes to the in-process one); on the wall clock it adds 0.1 s to the 3 s hold
BATTERY_LAG = 0.1
LANDED_BY = {"operator": "operator", "hard": "fence", "battery": "battery", "gamepad": "gamepad"}  # why -> who


@dataclass
class Guard:
    """step(t, q, psi, q_rate) -> Reference, like Sequencer.step, with the set-point failsafes.
    `flying` says whose reference flies (for the status), `active` the triggers that hold."""

    sequencer: Sequencer
    fence: Fence | None = None
    hard_action: str = "land"
    teleop: TeleopConfig | None = None  # a gamepad node answers each state
    lookahead: float = 1.0  # s: the fence's look ahead while the gamepad flies
    pilot: str = "auto"  # auto | assisted | manual (teleop.py)
    gamepad_connected: bool = True
    battery: str = "ok"  # the battery's level, acted on once its threshold held (the battery's monitor)
    latched: str | None = None  # the trigger that latched (hard_fence) until arm()
    active: tuple[str, ...] = ()
    flying: str = "nobody"
    flown_last: str = "nobody"  # who flew last (the landing's asker, once landed)
    _return_to: tuple[float, float, float] | None = None
    _battery_acted: str = "ok"  # the battery level a landing was begun for
    _battery_pending: list = field(default_factory=list)  # (stamp, level) not yet acting (BATTERY_LAG)
    _sticks: Sticks = Sticks()
    _assisted: Assisted | None = None  # the sticks' moving reference (None: held where they centred)
    _pressed: Sticks | None = None  # the sticks that flew the reference into the fence (held till they move)
    _last_t: float | None = None
    events: list[tuple[float, str]] = field(default_factory=list)  # (t, what the guard did), for the log

    # ------------------------------------------------ what it is told

    def on_battery(self, stamp: float, level: str) -> None:
        """The battery's level at `stamp` (the radio bridge's monitor): it acts from the first state
        BATTERY_LAG later."""
        self._battery_pending.append((stamp, level))

    def operator(self, command: str) -> str | None:
        """Why the operator's request must not be taken now (None: take it)."""
        if command in ("land", "abort", "estop"):
            return None
        if self.latched:
            return (f"latched by the {self.latched.replace('_', ' ')}: blimp mission arm once the hull is back "
                    "inside, then the request")
        if self.battery == "critical":
            return "the battery is critical: the blimp is landing (charge it, then start again)"
        if self.pilot != "auto":
            self.events.append((self._last_t or 0.0, f"operator's {command}: the gamepad hands over"))
            self.pilot, self._assisted = "auto", None  # the newest act flies
        return None

    def arm(self, t: float, q, psi: float) -> str | None:
        """The operator's re-arm: the latch cleared if the hull is inside the hard fence; why not otherwise."""
        if self.latched and self.fence is not None and self.fence.beyond_at_q(q, psi) > self.fence.hard_margin:
            return "the hull is still beyond the hard fence: push it back inside, then arm"
        if self.latched:
            self.events.append((t, f"re-armed: {self.latched.replace('_', ' ')} latch cleared"))
        self.latched = None
        return None

    # ------------------------------------------------ the step

    def step(self, t: float, q, psi: float, q_rate=(0.0, 0.0), z_rate: float = 0.0, gamepad=None) -> Reference:
        """The reference at t for Q = q, heading psi, Q's rates; `gamepad`: the teleop node's sample of this
        state (base.messages.Teleop) when one answers each state."""
        seq, fence = self.sequencer, self.fence
        dt = 0.0 if self._last_t is None else min(0.1, max(0.0, t - self._last_t))
        self._last_t = t
        while self._battery_pending and self._battery_pending[0][0] <= t - BATTERY_LAG:
            self.battery = self._battery_pending.pop(0)[1]
        sticks = self._gamepad(t, gamepad, q, psi) if gamepad is not None else Sticks()
        flying_before = seq.target is not None  # taking off, flying, holding, landing
        active = set()
        if fence is not None and flying_before:
            beyond = fence.beyond_at_q(q, psi)
            ahead = beyond if self.pilot == "auto" else fence.beyond_at_q(
                (q[0] + q_rate[0] * self.lookahead, q[1] + q_rate[1] * self.lookahead,
                 q[2] + z_rate * self.lookahead), psi)
            if beyond > fence.hard_margin:
                active.add("hard_fence")
            if max(beyond, ahead) > 0.0 or (self._return_to is not None and beyond > -RETURN_CLEARANCE):
                active.add("soft_fence")
        if gamepad is not None and not self.gamepad_connected:
            active.add("gamepad_lost")
        if self.battery != "ok" and flying_before:
            active.add(f"battery_{self.battery}")
        if self.latched:
            active.add(self.latched)
        self.active = tuple(sorted(active))
        first = strongest(active)
        if first == "hard_fence" and self.latched is None:
            self.latched = "hard_fence"
            if self.hard_action == "zero":
                self.pilot, self._assisted = "auto", None
                seq.abort("hard fence")
                self.events.append((t, "hard fence: motors zero, latched"))
            else:
                self._land(t, q, "hard fence")
        elif first in ("battery_critical", "battery_low") and self._battery_acted != self.battery:
            self._battery_acted = self.battery  # once per level: after a low landing the operator may fly on
            if seq.state != "land":
                self._land(t, q, f"battery {self.battery}")
        ref = self._reference(t, q, psi, q_rate, active, sticks, dt)
        if self.flying != "nobody":
            self.flown_last = self.flying
        return ref

    def _reference(self, t: float, q, psi: float, q_rate, active: set, sticks: Sticks, dt: float) -> Reference:
        """The sequencer's reference at t, as the active triggers change it (who flies it in `flying`)."""
        seq, fence = self.sequencer, self.fence
        ref = seq.step(t, q, psi, q_rate)
        if ref.mode == "off":
            self._return_to = None
            self.flying = "nobody"
            return ref
        if seq.state == "land":
            self._return_to = None
            self.flying = LANDED_BY.get(seq.landing.why.split()[0], "operator")
            return self._clipped(ref)
        if "soft_fence" in active:
            if self._return_to is None:
                self._return_to = fence.clip(q, RETURN_CLEARANCE)
                self.events.append((t, "soft fence: returning inside"))
            if self.pilot == "manual":  # no raw motors back at the wall: the gamepad flies assisted (fenced)
                self._hold(t, q, "assisted")  # from a hold, until the sticks move (not on the push that came here)
                self._pressed = self._sticks
                self.events.append((t, "soft fence: manual ends, the gamepad flies assisted"))
            self.flying = "fence"
            s, r, z = self._return_to
            return Reference("position", s, r, z, psi=psi)
        if self._return_to is not None:
            self.events.append((t, "back inside the fence"))
        self._return_to = None
        if self.pilot == "manual":
            self.flying = "gamepad"
            return Reference("manual", *q, psi=psi)  # the teleop node's commands fly (the controllers rest)
        if self.pilot == "assisted":
            self.flying = "gamepad"
            if self._assisted is None:
                return self._clipped(ref)  # held where the sticks centred, or at the fence (the sequencer's hold)
            wanted = self._assisted.step(dt, sticks, self.teleop)
            ref = self._clipped(wanted)
            if (ref.s, ref.r) != (wanted.s, wanted.r):  # the sticks fly into the fence: held there, the heading
                self._assisted, self._pressed = None, sticks  # kept (no spin about Q), until they move
                self.sequencer.hold_here(t, (ref.s, ref.r, ref.z))
                self.events.append((t, "the gamepad's reference at the fence: held there"))
                return self._clipped(self.sequencer.step(t, q, psi, q_rate))
            return ref
        self.flying = "operator" if seq.operator_flies else "mission"
        return self._clipped(ref)

    def _gamepad(self, t: float, sample, q, psi: float) -> Sticks:
        """The gamepad's acts at this state (estop, land, hand back, manual or assisted, a takeover, its
        loss); the sticks to fly on (none from a lost gamepad)."""
        seq = self.sequencer
        sticks = Sticks(sample.throttle, sample.yaw, sample.surge) if sample.connected else Sticks()
        flying = seq.target is not None  # a landing too: the pilot's act is newer (not a latched one's: below)
        if sample.connected != self.gamepad_connected:
            self.gamepad_connected = sample.connected
            if not sample.connected and self.pilot != "auto" and flying:
                self._hold(t, q, "assisted")
                self.events.append((t, "gamepad lost: holding where the blimp is"))
            else:
                self.events.append((t, "gamepad lost: the mission flies on" if not sample.connected else "gamepad back"))
        if sample.estop:
            seq.abort("gamepad estop")
            self.pilot, self._assisted = "auto", None
            self.events.append((t, "gamepad estop: motors off"))
        elif sample.land and seq.target is not None and seq.state != "land":
            self.pilot, self._assisted = "auto", None
            self._land(t, q, "gamepad")
        elif sample.handback and self.pilot != "auto" and not self.latched:
            self.pilot, self._assisted = "auto", None
            seq.carry_on(t, q)
            self.events.append((t, "gamepad: back to the mission"))
        elif sample.manual and flying and not self.latched and self.battery != "critical":
            self._hold(t, q, "assisted" if self.pilot == "manual" else "manual")
            self.events.append((t, f"gamepad: {self.pilot}"))
        elif self.pilot == "auto" and flying and not self.latched and self.battery != "critical" and sticks.active \
                and (not self._sticks.active or sticks.moved_from(self._sticks)):
            self._hold(t, q, "assisted")
            self.events.append((t, "gamepad takes over (assisted)"))
        if self.pilot == "assisted":
            if sticks.active and self._assisted is None and (self._pressed is None or sticks.moved_from(self._pressed)):
                s, r, z = seq.target or q
                self._assisted, self._pressed = Assisted(s, r, z, psi), None
            elif not sticks.active and (self._assisted is not None or self._pressed is not None):
                self._pressed = None
                self._hold(t, q, "assisted")
        self._sticks = sticks
        return sticks

    def _hold(self, t: float, q, pilot: str) -> None:
        """The gamepad flies (`pilot`), from a hold where the blimp is (the mission's waypoint kept for a
        hand back)."""
        self.pilot, self._assisted, self._pressed = pilot, None, None
        try:
            self.sequencer.hold_here(t, q)
        except MissionError:  # nothing flying to hold
            self.pilot = "auto"

    def _land(self, t: float, q, why: str) -> None:
        seq = self.sequencer
        self.pilot, self._assisted = "auto", None  # the landing flies (a stick may take over a low battery's)
        point = self.fence.clip(q, RETURN_CLEARANCE)[:2] if self.fence is not None else None
        seq.land(t, q, why, point)
        self.events.append((t, f"{why}: landing"))

    def _clipped(self, ref: Reference) -> Reference:
        """The reference with its point clipped into the fence (its rates zeroed where it was moved)."""
        if self.fence is None:
            return ref
        s, r, z = self.fence.clip((ref.s, ref.r, ref.z))
        if self.sequencer.state == "land":
            z = ref.z  # a landing goes down to the floor, which is not a wall
        if (s, r) != (ref.s, ref.r):  # (an exact leg's trajectory with it: Q is held at the wall)
            mode = "position" if ref.mode == "exact" else ref.mode
            ref = replace(ref, mode=mode, s=s, r=r, s_dot=0.0, r_dot=0.0, s_ddot=0.0, r_ddot=0.0, flat=None)
        if z != ref.z:
            ref = replace(ref, z=z, z_dot=0.0, z_ddot=0.0)
        return ref
