"""The last gate before the motors: a command pair mixed and saturated into the four motors, then passed,
held or zeroed by the failsafe's mode (blimp_core/gnc/failsafe.py).

armed: the commands pass, and are kept; hold: the last commands passed while armed, for the failsafe's
hold_time; zero and latched: every motor zero, disarmed.
"""

from __future__ import annotations

from blimp_core.base.messages import AltitudeCommand, FailsafeMode, PlanarCommand
from blimp_core.gnc.flight import mix_motors

Motors = tuple[int, int, int, int]
STOPPED: Motors = (0, 0, 0, 0)


class MotorGate:
    def __init__(self, u_max: float):
        self.u_max = u_max
        self.held: tuple[Motors, bool] = (STOPPED, False)  # the last motors passed while armed

    def clip(self, x: float) -> int:
        """A command rounded to the board's integer and saturated to +-u_max."""
        return int(max(-self.u_max, min(self.u_max, round(x))))

    def mixed(self, alt: AltitudeCommand, planar: PlanarCommand) -> tuple[Motors, bool]:
        """The four motors of a command pair (M2 = M4 = u_z, M3 = u_l, M1 = u_r), armed unless the set point's
        mode is off."""
        u_left, u_right = planar.left_right()
        return mix_motors(self.clip(alt.u_z), self.clip(u_left), self.clip(u_right)), planar.mode != "off"

    def gate(self, mode: str, motors: Motors, armed: bool) -> tuple[Motors, bool]:
        """What goes out in the failsafe's `mode` (armed | hold | zero | latched)."""
        if mode == FailsafeMode.ARMED:
            self.held = (motors, armed)
            return motors, armed
        if mode == FailsafeMode.HOLD:
            return self.held
        return STOPPED, False
