"""The board's firmware, emulated: what the STM32 of the V2 blimp does with the radio frames (5.2,
Appendix B). Used by the plant simulator (and, over a pseudo-terminal, by the hardware tests).

- A frame that fails any check (framing, checksum, type, address, payload CRC, version, flags) is
  rejected and counted by reason; so is an armed frame whose seq is not newer than the last accepted one
  (a disarmed or estop frame is taken whatever its seq: it can only stop the motors).
- No valid frame for `link_timeout` seconds: all motors to zero (the blimp's failsafe, thesis 1.1).
- Disarmed or estop: all motors to zero.
- Each command becomes a PWM duty and two direction bits, as in Table B.1 (INH = |cmd|/u_max PWM,
  IN1/IN2 = 1/0 forward, 0/1 backward); the motor sees (IN1 - IN2) x duty x u_max.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

from .radio import BROADCAST64, FrameError, MotorPayload, parse_api_frame, parse_transmit_request


PWM_RESOLUTION = 1000  # timer counts per PWM period


@dataclass(frozen=True)
class MotorDrive:
    """One full bridge of Table B.1: INH gets `counts` of PWM_RESOLUTION, IN1/IN2 the direction."""

    counts: int
    in1: int
    in2: int

    @property
    def duty(self) -> float:
        return self.counts / PWM_RESOLUTION

    def command(self, u_max: int) -> float:
        return (self.in1 - self.in2) * self.counts * u_max / PWM_RESOLUTION  # exact when u_max = resolution


def drive_of(command: int, u_max: int) -> MotorDrive:
    """Table B.1: the duty (in timer counts) and the direction pair for a command."""
    counts = round(min(abs(command), u_max) * PWM_RESOLUTION / u_max)
    if command > 0:
        return MotorDrive(counts, 1, 0)
    if command < 0:
        return MotorDrive(counts, 0, 1)
    return MotorDrive(0, 0, 0)


@dataclass
class Firmware:
    u_max: int = 1000
    link_timeout: float = 0.3  # s
    escaped: bool = False  # API mode of the board's XBee
    address64: int | None = None  # the board's XBee: frames for another address are not its (None: any)
    last_seq: int | None = None
    last_valid_at: float | None = None
    payload: MotorPayload | None = None
    accepted: int = 0
    rejected: Counter = field(default_factory=Counter)
    last_rejection: str = ""

    def receive(self, t: float, raw: bytes) -> bool:
        """Handle one frame at time t; True if it was accepted."""
        try:
            _, dest64, data = parse_transmit_request(parse_api_frame(raw, self.escaped))
            if self.address64 is not None and dest64 not in (self.address64, BROADCAST64):
                raise FrameError(f"address: frame for {dest64:016X}, this board is {self.address64:016X}")
            payload = MotorPayload.decode(data)
        except FrameError as err:
            self.rejected[str(err).split(":")[0]] += 1  # "frame", "address" or "payload"
            self.last_rejection = str(err)
            return False
        if self.last_seq is not None and payload.seq <= self.last_seq:
            if payload.armed and not payload.estop:  # an old command must not drive the motors...
                self.rejected["stale seq"] += 1
                return False
            # ...but a disarm always may (the host's failsafe repeats the last seq): it only stops them
        else:
            self.last_seq = payload.seq
        self.last_valid_at = t
        self.payload = payload
        self.accepted += 1
        return True

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def link_up(self, t: float) -> bool:
        return self.last_valid_at is not None and t - self.last_valid_at <= self.link_timeout + 1e-9

    def drives(self, t: float) -> tuple[MotorDrive, ...]:
        p = self.payload
        if p is None or not self.link_up(t) or not p.armed or p.estop:
            return (MotorDrive(0, 0, 0),) * 4
        return tuple(drive_of(c, self.u_max) for c in p.motors)

    def motors(self, t: float) -> tuple[float, float, float, float]:
        """What the four motors get at time t, in command units."""
        return tuple(d.command(self.u_max) for d in self.drives(t))
