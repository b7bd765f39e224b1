"""Teleop: the gamepad, answering each state. For every state it reads what the gamepad did since the one
before (blimp_core/hw/joystick.py: the joystick API's records, from /dev/input/jsN or a scripted timeline
through a pipe) and publishes blimp/<v>/teleop for that state (the sticks shaped, the buttons pressed,
whether the gamepad is there), which the sequencer pairs with the state by its seq and flies on (its
guard: takeover, assisted, manual, hand back, land, estop; blimp_core/gnc/guard.py); the radio bridge
takes its estop. When a set point says "manual" the controllers rest and this node answers it with the
sticks' commands on cmd/altitude and cmd/planar, which the radio bridge mixes as it mixes the controllers'.

The device is read without waiting (never a thread blocked in a read: SIGTERM stops the node at once); an
unplugged gamepad is said (connected false) and opened again every REOPEN_PERIOD.
"""

from __future__ import annotations

from blimp_core.base.keys import ConfigError
from blimp_core.base import topics
from blimp_core.base.messages import AltitudeCommand, PlanarCommand, Setpoint, State, Teleop
from blimp_core.bus.node import Node
from blimp_core.bus.process import app_main
from blimp_core.gnc.teleop import ACTS, Sticks, TeleopConfig, manual_commands, sticks_of
from blimp_core.hw.joystick import GamepadLost, ScriptedGamepad, open_device, parse_script
from blimp_core.models.params import vehicle_params

FOLLOWS_CLOCK = False  # driven by the states it answers
REOPEN_PERIOD = 1.0  # s between attempts to open a gamepad that is not there
KEPT = 64  # the sticks of the last states, for a manual set point that answers one of them


class TeleopNode:
    def __init__(self, node: Node, cfg: dict):
        self.node = node
        self.config = TeleopConfig.from_section(cfg)
        self.u_max = vehicle_params(node.deployment["vehicle"]).altitude.u_max
        try:
            script = parse_script(cfg["script"])
        except ValueError as err:
            raise ConfigError(str(err)) from None
        self.script = ScriptedGamepad(script) if script else None
        self.device = cfg["device"]
        self.reader = self.script.reader if self.script else None
        self.tried_at: float | None = None
        self.out = node.publisher(topics.TELEOP)
        self.alt_out = node.publisher(topics.CMD_ALTITUDE)
        self.planar_out = node.publisher(topics.CMD_PLANAR)
        self.sticks: dict[int, tuple[Sticks, float]] = {}  # pose seq -> the sticks then, the state's age
        node.on_close(self.close)
        node.subscribe(topics.STATE, self.on_state, answered_by=(self.out,), seq_of=lambda s: s.pose_seq)
        node.subscribe(topics.SETPOINT, self.on_setpoint, answered_by=(self.alt_out, self.planar_out),
                       seq_of=lambda sp: sp.state_seq)

    def read(self, t: float):
        """The gamepad's state now (None: not there); a device gone is closed and tried again later."""
        if self.script is not None:
            self.script.advance(t)
        elif self.reader is None and (self.tried_at is None or t - self.tried_at >= REOPEN_PERIOD):
            self.tried_at = t
            try:
                self.reader = open_device(self.device)
                self.node.log.info("gamepad %s opened", self.device)
            except OSError as err:
                if self.node.events["gamepad_absent"] == 0:  # said once; counted each try
                    self.node.log.warning("no gamepad at %s (%s): [teleop] device", self.device, err.strerror)
                self.node.events["gamepad_absent"] += 1
        if self.reader is None:
            return None
        try:
            return self.reader.poll()
        except GamepadLost as err:
            self.node.log.warning("gamepad lost: %s", err)
            self.node.events["gamepad_lost"] += 1
            if self.script is None:
                self.reader.close()
            self.reader = None
            return None

    def on_state(self, state: State) -> None:
        """This state's sample of the gamepad."""
        pad = self.read(state.stamp)
        sticks = sticks_of(pad.axis, self.config) if pad is not None else Sticks()
        pressed = pad.take_pressed() if pad is not None else set()
        acts = {name: self.config.buttons[name] in pressed for name in ACTS}
        self.sticks[state.pose_seq] = (sticks, state.age)
        for old in [k for k in self.sticks if k < state.pose_seq - KEPT]:
            del self.sticks[old]
        self.out.put(Teleop(seq=self.out.next_seq(), stamp=state.stamp, state_seq=state.pose_seq,
                            connected=pad is not None, throttle=sticks.throttle, yaw=sticks.yaw, surge=sticks.surge,
                            **acts))

    def on_setpoint(self, sp: Setpoint) -> None:
        """A manual set point: the sticks of its state as the two commands (the controllers give none)."""
        if sp.mode != "manual":
            return
        sticks, age = self.sticks.get(sp.state_seq, (Sticks(), 0.0))
        u_z, left, right = manual_commands(sticks, self.config, self.u_max)
        self.alt_out.put(AltitudeCommand(seq=self.alt_out.next_seq(), stamp=sp.stamp, state_seq=sp.state_seq,
                                         u_z=float(u_z), z_hat=sp.z, z_dot_hat=0.0, d_z_hat=0.0, d_z_pred=0.0,
                                         sigma_hat=1, state_age=age))  # the failsafe ages it as the chain's
        self.planar_out.put(PlanarCommand(seq=self.planar_out.next_seq(), stamp=sp.stamp, state_seq=sp.state_seq,
                                          mode="manual", u=float(left + right), v_spin=float(left - right),
                                          d_s_hat=0.0, d_r_hat=0.0, d_psi_hat=0.0, state_age=age))

    def close(self) -> None:
        if self.script is not None:
            self.script.close()
        elif self.reader is not None:
            self.reader.close()


def build(node: Node, cfg: dict) -> TeleopNode:
    return TeleopNode(node, cfg)


if __name__ == "__main__":
    app_main("teleop", build, follows_clock=FOLLOWS_CLOCK)
