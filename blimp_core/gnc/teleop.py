"""The gamepad's flight: the sticks shaped (dead zone, expo), the layouts of common gamepads, the assisted
reference the sticks move, and the manual commands they give.

Modes (the sequencer's guard switches them, blimp_core/gnc/guard.py):
  auto      the mission (or the operator's CLI requests)
  assisted  the altitude held by the chapter 3 chain at a stick-commanded climb rate of z_ref; in the plane
            Q's reference moves ahead along the commanded heading at the stick's surge speed, and the
            heading turns at the stick's yaw rate (ArduPilot Blimp's VELOCITY); the sticks centred, Q and
            the heading are held where they are (its LOITER)
  manual    the sticks to u_z and the two planar motors, mixed as the radio bridge mixes (M2 = M4 = u_z,
            M3 = u_left, M1 = u_right), at most manual_share of u_max; the failsafe still applies
Mode 2 sticks: the left stick's Y climbs, its X yaws, the right stick's Y goes ahead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from blimp_core.gnc.sequencer import Reference

# joydev's numbering of the common pads' axes and buttons: xpad (Xbox 360 / One: axes LX LY LT RX RY RT,
# buttons A B X Y LB RB Back Start Guide), hid-playstation (DualShock 4, DualSense: axes LX LY L2 RX RY R2,
# buttons Cross Circle Triangle Square L1 R1 L2 R2 Share Options PS)
LAYOUTS = {
    "xbox": {"throttle": 1, "yaw": 0, "surge": 4, "manual": 2, "handback": 7, "land": 3, "estop": 1},
    "ps4": {"throttle": 1, "yaw": 0, "surge": 4, "manual": 3, "handback": 9, "land": 2, "estop": 1},
}
ACTS = ("manual", "handback", "land", "estop")  # the buttons that act
MOVED = 0.05  # of full stick: a change this large while a stick is out is a new act (it takes over)


def shaped(value: float, dead_zone: float, expo: float) -> float:
    """A stick's -1..1 through its dead zone (0 inside, the rest rescaled to 0..1) and expo
    ((1 - e) x + e x^3: fine control near the centre, full at the end)."""
    magnitude = abs(value)
    if magnitude <= dead_zone:
        return 0.0
    x = min(1.0, (magnitude - dead_zone) / (1.0 - dead_zone))
    return math.copysign((1.0 - expo) * x + expo * x ** 3, value)


@dataclass(frozen=True)
class TeleopConfig:
    axes: dict  # throttle, yaw, surge -> joydev axis number
    buttons: dict  # manual, handback, land, estop -> joydev button number
    dead_zone: float = 0.1
    expo: float = 0.3
    climb: float = 0.2  # m/s at full stick
    surge: float = 0.2  # m/s
    yaw_rate: float = 0.5  # rad/s
    manual_share: float = 0.6  # of u_max at full stick in manual

    @classmethod
    def from_section(cls, section: dict) -> "TeleopConfig":
        """From [teleop]: its layout, each axis or button the section names over it."""
        layout = dict(LAYOUTS[section["layout"]])
        for name in ("throttle", "yaw", "surge", *ACTS):
            if section[f"{name}_{'axis' if name in ('throttle', 'yaw', 'surge') else 'button'}"] >= 0:
                layout[name] = section[f"{name}_{'axis' if name in ('throttle', 'yaw', 'surge') else 'button'}"]
        return cls({k: layout[k] for k in ("throttle", "yaw", "surge")}, {k: layout[k] for k in ACTS},
                   section["dead_zone"], section["expo"], section["climb"], section["surge"], section["yaw_rate"],
                   section["manual_share"])


@dataclass(frozen=True)
class Sticks:
    """The sticks shaped, -1..1: throttle up, yaw to the left (counter-clockwise, as psi), surge ahead."""

    throttle: float = 0.0
    yaw: float = 0.0
    surge: float = 0.0

    @property
    def active(self) -> bool:
        return bool(self.throttle or self.yaw or self.surge)

    def moved_from(self, other: "Sticks") -> bool:
        return max(abs(self.throttle - other.throttle), abs(self.yaw - other.yaw),
                   abs(self.surge - other.surge)) >= MOVED


def sticks_of(axis, config: TeleopConfig) -> Sticks:
    """The sticks from axis(number) -> -1..1 (joydev: up and left are negative)."""
    def one(name: str) -> float:
        return shaped(-axis(config.axes[name]), config.dead_zone, config.expo)
    return Sticks(one("throttle"), one("yaw"), one("surge"))


def manual_commands(sticks: Sticks, config: TeleopConfig, u_max: int) -> tuple[int, int, int]:
    """(u_z, u_left, u_right) in command units: climb on the vertical pair, surge on both planar motors,
    yaw as their difference (a positive spin u_left - u_right turns the yaw negative: to the right), none
    past u_max."""
    full = config.manual_share * u_max
    u_z = round(full * sticks.throttle)
    left = full * (sticks.surge - sticks.yaw)
    right = full * (sticks.surge + sticks.yaw)
    clamp = lambda u: int(max(-u_max, min(u_max, round(u))))  # noqa: E731
    return clamp(u_z), clamp(left), clamp(right)


@dataclass
class Assisted:
    """The assisted reference the sticks move: Q's point, the altitude, the heading."""

    s: float
    r: float
    z: float
    psi: float

    def step(self, dt: float, sticks: Sticks, config: TeleopConfig) -> Reference:
        """The reference after dt of these sticks: z_ref at the climb rate, the heading at the yaw rate,
        Q's point ahead along it at the surge speed (rates fed forward); a yaw alone turns about the point."""
        climb = config.climb * sticks.throttle
        self.z += climb * dt
        self.psi += config.yaw_rate * sticks.yaw * dt
        if sticks.surge:
            v = config.surge * sticks.surge
            vs, vr = v * math.cos(self.psi), v * math.sin(self.psi)
            self.s += vs * dt
            self.r += vr * dt
            return Reference("position", self.s, self.r, self.z, vs, vr, climb, psi=self.psi)
        mode = "turn" if sticks.yaw else "position"
        return Reference(mode, self.s, self.r, self.z, z_dot=climb, psi=self.psi)
