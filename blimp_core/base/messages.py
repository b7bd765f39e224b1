"""Every sample on the bus: one dataclass per schema, msgpack on the wire, validated both ways.

One place for all schemas (like PX4's msg/ definitions). Each field declares its kind and range;
`decode` checks every field and raises `DecodeError` naming the schema, the field and the reason.
No other exception escapes `decode`. `encode` runs the same checks, so a node can never publish
what a receiver would reject (NaN, out of range, wrong type).

Units are SI (metres, radians, seconds); motor and controller commands are in command units.
Every sample carries `v` (schema version, on the wire only), `seq` and `stamp`: the source time,
in seconds, of the measurement the sample derives from (simulated time in sim mode).
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field, fields
from enum import StrEnum
from typing import Any, ClassVar

import msgpack

MAX_PAYLOAD = 1 << 20  # bytes; no sample of ours comes near this
MAX_SEQ = (1 << 63) - 1
MAX_STAMP = 1e10  # seconds: 300 years of simulated or monotonic time
MAX_POSITION = 1e3  # m: a room is 10 m; anything beyond 1 km is a broken source
MAX_RATE = 1e2  # m/s or rad/s
MAX_ANGLE = 1e3  # rad: yaw may be unwrapped (continuous) for the planar controller
MAX_COMMAND = 1e4  # command units before saturation (V2 saturates at 1000)
MAX_DISTURBANCE = 1e4  # command units or m/s^2


class DecodeError(ValueError):
    """A sample that must not be used: names the schema, the field and what was wrong."""

    def __init__(self, schema: str, field_name: str, reason: str):
        self.schema = schema
        self.field = field_name
        self.reason = reason
        super().__init__(f"{schema}.{field_name}: {reason}")


class _Bad(Exception):
    """Internal: a field failed its check (turned into DecodeError/ValueError with names)."""


# ---------------------------------------------------------------- field kinds


def _type_name(value: Any) -> str:
    return type(value).__name__


class Kind:
    """How a field is checked; `check` returns the normalised value or raises _Bad."""

    def check(self, value: Any) -> Any:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class Real(Kind):
    lo: float
    hi: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lo) and math.isfinite(self.hi)):  # check's shortcut relies on it
            raise ValueError(f"Real bounds must be finite, got [{self.lo}, {self.hi}]")

    def check(self, value: Any) -> float:
        if type(value) is float and self.lo <= value <= self.hi:  # the common case (a NaN or inf fails it)
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _Bad(f"expected a number, got {_type_name(value)}")
        value = float(value)
        if not math.isfinite(value):
            raise _Bad(f"must be finite, got {value}")
        if not self.lo <= value <= self.hi:
            raise _Bad(f"{value} outside [{self.lo}, {self.hi}]")
        return value


@dataclass(frozen=True)
class Int(Kind):
    lo: int
    hi: int

    def check(self, value: Any) -> int:
        if type(value) is int and self.lo <= value <= self.hi:  # the common case
            return value
        if isinstance(value, bool) or not isinstance(value, int):
            raise _Bad(f"expected an integer, got {_type_name(value)}")
        if not self.lo <= value <= self.hi:
            raise _Bad(f"{value} outside [{self.lo}, {self.hi}]")
        return value


@dataclass(frozen=True)
class Flag(Kind):
    def check(self, value: Any) -> bool:
        if not isinstance(value, bool):
            raise _Bad(f"expected true/false, got {_type_name(value)}")
        return value


@dataclass(frozen=True)
class Text(Kind):
    max_len: int
    choices: tuple[str, ...] = ()

    def check(self, value: Any) -> str:
        if not isinstance(value, str):
            raise _Bad(f"expected a string, got {_type_name(value)}")
        if len(value) > self.max_len:
            raise _Bad(f"longer than {self.max_len} characters")
        if self.choices and value not in self.choices:
            raise _Bad(f"{value!r} is not one of {', '.join(map(repr, self.choices))}")
        return value


@dataclass(frozen=True)
class Array(Kind):
    """A fixed-length list of numbers (Real or Int items)."""

    length: int
    item: Kind

    def check(self, value: Any) -> tuple:
        if not isinstance(value, (list, tuple)):
            raise _Bad(f"expected a list of {self.length}, got {_type_name(value)}")
        if len(value) != self.length:
            raise _Bad(f"expected {self.length} items, got {len(value)}")
        out = []
        for i, item in enumerate(value):
            try:
                out.append(self.item.check(item))
            except _Bad as bad:
                raise _Bad(f"item {i}: {bad}") from None
        return tuple(out)


@dataclass(frozen=True)
class Counts(Kind):
    """A map of names to non-negative counters (health: rejected samples per key)."""

    max_entries: int = 256

    def check(self, value: Any) -> dict:
        if not isinstance(value, dict):
            raise _Bad(f"expected a map, got {_type_name(value)}")
        if len(value) > self.max_entries:
            raise _Bad(f"more than {self.max_entries} entries")
        for name, count in value.items():
            if not isinstance(name, str) or len(name) > 256:
                raise _Bad("entry names must be strings of at most 256 characters")
            if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count <= MAX_SEQ:
                raise _Bad(f"entry {name!r}: expected a non-negative integer")
        return dict(value)


@dataclass(frozen=True)
class Maybe(Kind):
    """The inner kind, or nil."""

    inner: Kind

    def check(self, value: Any) -> Any:
        return None if value is None else self.inner.check(value)


def _f(kind: Kind, **kw):
    return field(metadata={"kind": kind}, **kw)


def absent_when_none(kind: Kind):
    """A field that is nil or `kind`, and is left off the wire when nil: a schema grows by such a field
    without changing one byte of the samples that do not use it (the golden flights' sample logs)."""
    return field(metadata={"kind": Maybe(kind), "absent_when_none": True}, default=None)


def real(lo: float, hi: float, **kw):
    return _f(Real(lo, hi), **kw)


def integer(lo: int, hi: int, **kw):
    return _f(Int(lo, hi), **kw)


def flag(**kw):
    return _f(Flag(), **kw)


def text(max_len: int = 64, choices: tuple[str, ...] = (), **kw):
    return _f(Text(max_len, choices), **kw)


def position():
    return real(-MAX_POSITION, MAX_POSITION)


def rate():
    return real(-MAX_RATE, MAX_RATE)


def angle():
    return real(-MAX_ANGLE, MAX_ANGLE)


def unit():
    return real(-1.0, 1.0)


def count():
    return integer(0, MAX_SEQ)


# ---------------------------------------------------------------- base sample


@dataclass(frozen=True)
class Sample:
    """Fields every sample has: its sequence number and the source time it derives from."""

    VERSION: ClassVar[int] = 1
    seq: int = integer(0, MAX_SEQ)
    stamp: float = real(0.0, MAX_STAMP)

    def _check_whole(self) -> None:
        """Cross-field checks of a schema; raise _FieldBad(field, reason)."""

    def to_map(self) -> dict:
        out: dict[str, Any] = {"v": self.VERSION}
        absent = _absent_when_none(type(self))
        for name in _declared(type(self)):  # the fields, in their order (cached: fields() costs 4 us a call)
            value = getattr(self, name)
            if value is None and name in absent:
                continue
            out[name] = list(value) if isinstance(value, tuple) else value
        return out

    def encode(self) -> bytes:
        """The msgpack bytes of this sample; ValueError (naming the field) if it is not valid. Each field
        is checked as decode checks it, and the map packed is the checked values': the bytes of
        from_map(to_map()).to_map(), without building the sample twice (the bus encodes every output)."""
        cls = type(self)
        out: dict[str, Any] = {"v": cls.VERSION}
        absent = _absent_when_none(cls)
        name = "payload"
        try:
            for name, (kind, _) in _declared(cls).items():
                value = kind.check(getattr(self, name))
                if value is None and name in absent:
                    continue
                out[name] = list(value) if isinstance(value, tuple) else value
            self._check_whole()
        except _Bad as bad:
            raise ValueError(f"refusing to encode an invalid sample: {DecodeError(cls.__name__, name, str(bad))}") from None
        except _FieldBad as bad:
            raise ValueError(f"refusing to encode an invalid sample: {DecodeError(cls.__name__, bad.field, bad.reason)}"
                             ) from None
        return msgpack.packb(out, use_bin_type=True)

    @classmethod
    def decode(cls, data: Any):
        """Decode and validate one sample; DecodeError is the only exception that escapes."""
        name = cls.__name__
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise DecodeError(name, "payload", f"expected bytes, got {_type_name(data)}")
        if len(data) > MAX_PAYLOAD:
            raise DecodeError(name, "payload", f"{len(data)} bytes is more than {MAX_PAYLOAD}")
        try:
            obj = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True)
        except Exception as err:  # msgpack raises many types: all mean "not a sample"
            raise DecodeError(name, "payload", f"not a msgpack sample ({type(err).__name__}: {err})") from None
        return cls.from_map(obj)

    @classmethod
    def from_map(cls, obj: Any):
        """Validate a decoded map into a sample (DecodeError otherwise)."""
        name = cls.__name__
        if not isinstance(obj, dict):
            raise DecodeError(name, "payload", f"expected a map, got {_type_name(obj)}")
        if "v" not in obj:
            raise DecodeError(name, "v", "missing (schema version)")
        version = obj["v"]
        if isinstance(version, bool) or not isinstance(version, int):
            raise DecodeError(name, "v", f"expected an integer, got {_type_name(version)}")
        if version != cls.VERSION:
            raise DecodeError(name, "v", f"unknown schema version {version} (this build reads {cls.VERSION})")
        declared = _declared(cls)
        for key in obj:
            if key != "v" and key not in declared:
                raise DecodeError(name, str(key)[:64], "unexpected field")
        values = {}
        for fname, (kind, required) in declared.items():
            if fname not in obj:
                if required:
                    raise DecodeError(name, fname, "missing")
                continue
            try:
                values[fname] = kind.check(obj[fname])
            except _Bad as bad:
                raise DecodeError(name, fname, str(bad)) from None
        sample = cls(**values)
        try:
            sample._check_whole()
        except _FieldBad as bad:
            raise DecodeError(name, bad.field, bad.reason) from None
        return sample


class _FieldBad(Exception):
    def __init__(self, field_name: str, reason: str):
        self.field = field_name
        self.reason = reason


def _declared(cls) -> dict[str, tuple[Kind, bool]]:
    cached = cls.__dict__.get("_DECLARED")
    if cached is None:
        cached = {}
        for f in fields(cls):
            if f.name == "v":
                raise TypeError(f"{cls.__name__}: a field may not be called 'v' (the wire's schema version)")
            required = f.default is MISSING and f.default_factory is MISSING
            cached[f.name] = (f.metadata["kind"], required)
        cls._DECLARED = cached
    return cached


def _absent_when_none(cls) -> frozenset[str]:
    cached = cls.__dict__.get("_ABSENT")
    if cached is None:
        cached = frozenset(f.name for f in fields(cls) if f.metadata.get("absent_when_none"))
        cls._ABSENT = cached
    return cached


def kinds(cls) -> dict[str, Kind]:
    """Field name -> kind, for generators (tests) and documentation."""
    return {name: kind for name, (kind, _) in _declared(cls).items()}


# ---------------------------------------------------------------- the schemas


@dataclass(frozen=True)
class Pose(Sample):
    """blimp/<v>/pose: one mocap pose in the world frame (z up); valid=False marks a dropout."""

    x: float = position()
    y: float = position()
    z: float = position()
    qx: float = unit()
    qy: float = unit()
    qz: float = unit()
    qw: float = unit()
    valid: bool = flag()

    def _check_whole(self) -> None:
        norm = math.sqrt(self.qx**2 + self.qy**2 + self.qz**2 + self.qw**2)
        if abs(norm - 1.0) > 1e-3:
            raise _FieldBad("qw", f"quaternion norm {norm:.6f} is not 1 (send identity when unknown)")


@dataclass(frozen=True)
class State(Sample):
    """blimp/<v>/state: estimated pose, rates and the control point Q (4.5) = (s, r).

    x, y, z, psi are the measured pose (psi in (-pi, pi], as measured); the rates are estimates.
    stale: not measured in this frame (the pose was rejected or missing): x..r_dot are the estimator's
    prediction, `age` s after the last valid measurement (0 when measured).
    """

    pose_seq: int = count()
    x: float = position()
    y: float = position()
    z: float = position()
    psi: float = angle()
    x_dot: float = rate()
    y_dot: float = rate()
    z_dot: float = rate()
    psi_dot: float = rate()
    s: float = position()
    r: float = position()
    s_dot: float = rate()
    r_dot: float = rate()
    stale: bool = flag()
    age: float = real(0.0, MAX_STAMP)


RANGE_PROBLEMS = ("", "lost", "out_of_range")


@dataclass(frozen=True)
class Range(Sample):
    """blimp/<v>/range: one reading of the board's downward range sensor (the prototype's EZ1, thesis 2.5),
    from its telemetry. stamp: when the ranging started, on this host's clock (the board's time mapped,
    the radio's delay taken off); valid=False (problem says why) is never flown on.

    board_seq: the board's count of readings (what the command answering it carries as its seq)."""

    board_seq: int = count()
    width_us: int = integer(0, 0xFFFF)  # the pulse, raw: 147 us per inch
    inches: int = integer(0, 0xFFFF)
    z: float = position()  # m, inches x 2.54 cm plus [radio_bridge] ultrasonic_offset (0 when not valid)
    valid: bool = flag()
    problem: str = text(16, RANGE_PROBLEMS)
    delay: float = real(0.0, MAX_STAMP)  # s, the radio's one-way delay as estimated now
    age: float = real(0.0, MAX_STAMP)  # s from the ranging to its arrival here


SETPOINT_MODES = ("off", "position", "yaw", "turn", "return", "manual", "exact")  # manual: the teleop node's
# commands; exact: the body centre along `flat` (4.2.1.1)
FLAT_LENGTH = 10  # Setpoint.flat: x and its first four derivatives, then the same of y


@dataclass(frozen=True)
class Setpoint(Sample):
    """blimp/<v>/setpoint: reference for Q (s, r, z) with feed-forward rates, and the yaw reference.

    mode: off = motors to zero; position = regulate Q; yaw = hold the heading on the spot (thesis 5.5);
    turn = align psi at a point, thrust holding the body centre (blimp_core/gnc/mission.py, align_yaw);
    exact = the body centre along the flat trajectory `flat` (4.2.1.1; the planar controller flies it with
    the heading it implies; s, r: Q ahead of it along psi, the leg's heading, for the guard and the logs).
    state_seq: the State (by its pose_seq) this set point answers, so controllers pair them exactly.
    """

    state_seq: int = count()
    mode: str = text(16, SETPOINT_MODES)
    s: float = position()
    r: float = position()
    z: float = position()
    psi: float = angle()
    s_dot: float = rate()
    r_dot: float = rate()
    z_dot: float = rate()
    s_ddot: float = rate()
    r_ddot: float = rate()
    z_ddot: float = rate()
    flat: tuple | None = absent_when_none(Array(FLAT_LENGTH, Real(-MAX_POSITION, MAX_POSITION)))  # mode exact's

    def _check_whole(self) -> None:
        if (self.mode == "exact") != (self.flat is not None):
            raise _FieldBad("flat", "mode exact needs it, and only mode exact has it")


@dataclass(frozen=True)
class AltitudeCommand(Sample):
    """blimp/<v>/cmd/altitude: u_z for the vertical pair and the chain's internal estimates."""

    state_seq: int = count()
    u_z: float = real(-MAX_COMMAND, MAX_COMMAND)
    z_hat: float = position()
    z_dot_hat: float = rate()
    d_z_hat: float = real(-MAX_DISTURBANCE, MAX_DISTURBANCE)
    d_z_pred: float = real(-MAX_DISTURBANCE, MAX_DISTURBANCE)
    sigma_hat: int = integer(1, 4)
    state_age: float = real(0.0, MAX_STAMP)  # s from the measurement to the state flown on (the failsafe's input)


@dataclass(frozen=True)
class PlanarCommand(Sample):
    """blimp/<v>/cmd/planar: forward thrust u and spin v of the thesis (u = u_l + u_r, v = u_l - u_r).

    The spin is called v_spin here because "v" on the wire is the schema version.
    """

    state_seq: int = count()
    mode: str = text(16, SETPOINT_MODES)
    u: float = real(-MAX_COMMAND, MAX_COMMAND)
    v_spin: float = real(-MAX_COMMAND, MAX_COMMAND)
    d_s_hat: float = real(-MAX_DISTURBANCE, MAX_DISTURBANCE)
    d_r_hat: float = real(-MAX_DISTURBANCE, MAX_DISTURBANCE)
    d_psi_hat: float = real(-MAX_DISTURBANCE, MAX_DISTURBANCE)
    state_age: float = real(0.0, MAX_STAMP)

    def left_right(self) -> tuple[float, float]:
        """(u_l, u_r) = ((u + v) / 2, (u - v) / 2): the two planar motors' commands the sum and spin carry."""
        return (self.u + self.v_spin) / 2, (self.u - self.v_spin) / 2


@dataclass(frozen=True)
class Motors(Sample):
    """blimp/<v>/motors: the four commands actually sent (M1..M4), after mixing and limits."""

    state_seq: int = count()
    commands: tuple = _f(Array(4, Int(-1000, 1000)))
    armed: bool = flag()
    failsafe: str = text(64)  # "" when flying normally, else the trigger that zeroed/held the motors


@dataclass(frozen=True)
class RadioStatus(Sample):
    """blimp/<v>/radio/status: link state and frame counters."""

    link_up: bool = flag()
    sent: int = count()
    acked: int = count()
    failed: int = count()
    rejected: int = count()


@dataclass(frozen=True)
class Teleop(Sample):
    """blimp/<v>/teleop: the gamepad at one state, answering it (state_seq: its pose_seq): the sticks shaped
    (blimp_core/gnc/teleop.py: -1..1, throttle up, yaw to the left, surge ahead), the buttons pressed since
    the state before, whether the gamepad is there."""

    state_seq: int = count()
    connected: bool = flag()
    throttle: float = real(-1.0, 1.0)
    yaw: float = real(-1.0, 1.0)
    surge: float = real(-1.0, 1.0)
    manual: bool = flag()
    handback: bool = flag()
    land: bool = flag()
    estop: bool = flag()


BATTERY_LEVELS = ("ok", "low", "critical")  # blimp_core/gnc/battery.py


@dataclass(frozen=True)
class Battery(Sample):
    """blimp/<v>/battery: the board's battery, from its telemetry (stamp: when the board measured it, on
    this host's clock); the level the sequencer's guard acts on once its threshold has held."""

    voltage: float = real(0.0, 100.0)  # V, as measured
    filtered: float = real(0.0, 100.0)  # V
    per_cell: float = real(0.0, 10.0)  # V
    cells: int = integer(1, 12)
    level: str = text(16, BATTERY_LEVELS)
    since: float = real(-1.0, 1e9)  # when the level was reached (-1: ok)


class FailsafeMode(StrEnum):
    """The failsafe machine's modes (blimp_core/gnc/failsafe.py); the wire carries their names."""

    ARMED = "armed"
    HOLD = "hold"
    ZERO = "zero"
    LATCHED = "latched"


FAILSAFE_MODES = tuple(mode.value for mode in FailsafeMode)


@dataclass(frozen=True)
class FailsafeStatus(Sample):
    """blimp/<v>/failsafe: the failsafe machine's mode, at each transition and every second."""

    mode: str = text(16, FAILSAFE_MODES)
    previous: str = text(16, FAILSAFE_MODES)
    triggers: str = text(128)  # the active triggers, comma-separated ("" when none)
    why: str = text(128)


FAULT_KINDS = ("mocap_dropout", "latency", "outliers", "radio_outage", "corruption", "frame_loss")


@dataclass(frozen=True)
class FaultCommand(Sample):
    """blimp/<v>/sim/fault: a fault the simulator injects from now for `duration` simulated s (blimp
    fault). value: latency, the delay (s); outliers, corruption and frame_loss, the share of frames."""

    kind: str = text(16, FAULT_KINDS)
    duration: float = real(0.0, 3600.0)
    value: float = real(0.0, 60.0)


class MissionState(StrEnum):
    """The sequencer's states (blimp_core/gnc/mission.py); the wire carries their names."""

    IDLE = "idle"
    TAKEOFF = "takeoff"
    GOTO = "goto"
    HOLD = "hold"
    ALIGN_YAW = "align_yaw"
    LAND = "land"
    ABORT = "abort"
    DONE = "done"


MISSION_STATES = tuple(state.value for state in MissionState)
FLIERS = ("nobody", "mission", "operator", "fence", "battery", "experiment", "gamepad")


@dataclass(frozen=True)
class MissionStatus(Sample):
    """blimp/<v>/mission/status: sequencer state and the active waypoint (-1: none)."""

    state: str = text(16, MISSION_STATES)
    waypoint: int = integer(-1, 100_000)
    waypoints: int = integer(0, 100_000)
    target: tuple = _f(Array(3, Real(-MAX_POSITION, MAX_POSITION)))
    distance: float = real(0.0, 1e4)
    completed: bool = flag()
    message: str = text(256)
    flying: str = text(16, FLIERS)  # whose set points fly the blimp (blimp_core/gnc/guard.py)
    triggers: str = text(128)  # the set-point failsafes that hold, comma-separated ("" when none)


MISSION_COMMANDS = ("start", "hold", "goto", "land", "abort", "estop", "arm", "load")


MISSION_TEXT = 65536  # bytes of a mission sent with `blimp mission load` (a mission file is a few KB)


@dataclass(frozen=True)
class MissionCommand(Sample):
    """blimp/<v>/mission/command: an operator command; goto carries a target, load a mission text."""

    command: str = text(16, MISSION_COMMANDS)
    target: tuple | None = _f(Maybe(Array(3, Real(-MAX_POSITION, MAX_POSITION))), default=None)
    mission: str | None = _f(Maybe(Text(MISSION_TEXT)), default=None)

    def _check_whole(self) -> None:
        if self.command == "goto" and self.target is None:
            raise _FieldBad("target", "goto needs a target [x, y, z]")
        if self.command == "load" and self.mission is None:
            raise _FieldBad("mission", "load needs the mission text")


@dataclass(frozen=True)
class Health(Sample):
    """blimp/<v>/health/<node>: liveness figures of one process, published at 1 Hz (wall time)."""

    node: str = text(64)
    pid: int = integer(0, 1 << 31)
    clock: float = real(0.0, MAX_STAMP)  # the node's own clock reading (simulated time in sim mode)
    uptime: float = real(0.0, MAX_STAMP)
    rate_hz: float = real(0.0, 1e6)  # handled input events per wall second over the last period
    deadline_misses: int = count()
    received: dict = _f(Counts())
    rejected: dict = _f(Counts())
    events: dict = _f(Counts())  # what the node counts of itself: mocap dropouts, radio link losses, ...


# Health events that tell of an attack (or of damage that looks like one), shown by blimp status and
# the report: TLS links the router refused, floods of them, sessions of identities the ACL does not
# know, radio handshakes that did not verify,
# frames the board refused (with a radio key: forged, replayed, of another key, or damaged), samples
# another run's nodes put (two stacks on one network and namespace: never this run's flight).
ATTACK_EVENTS = ("tls_refused", "connection_flood", "unknown_identity", "handshake_refused", "board_refused",
                 "foreign_samples")


def attack_counts(events: dict) -> list[tuple[str, int]]:
    """The attack events among a node's health events, in ATTACK_EVENTS order, those counted only."""
    return [(name, events[name]) for name in ATTACK_EVENTS if events.get(name)]


@dataclass(frozen=True)
class Clock(Sample):
    """blimp/clock: simulated time (stamp), step number and step length, from the simulator."""

    step: int = count()
    dt: float = real(0.0, 10.0)


@dataclass(frozen=True)
class Truth(Sample):
    """blimp/<v>/sim/truth: simulator ground truth, for evaluation only (never for control)."""

    position: tuple = _f(Array(3, Real(-MAX_POSITION, MAX_POSITION)))
    euler: tuple = _f(Array(3, Real(-MAX_ANGLE, MAX_ANGLE)))  # phi, theta, psi
    velocity: tuple = _f(Array(3, Real(-MAX_RATE, MAX_RATE)))  # world frame
    angular_velocity: tuple = _f(Array(3, Real(-MAX_RATE, MAX_RATE)))  # body frame
    motors: tuple = _f(Array(4, Real(-MAX_COMMAND, MAX_COMMAND)))  # as applied by the firmware


@dataclass(frozen=True)
class Answer(Sample):
    """The reply to an operator's request (a query on mission/command or sim/fault): which node
    answered, whether it will act, and what it will do or why not."""

    node: str = text(64)
    accepted: bool = flag()
    text: str = text(512)


PROCESS_STATES = ("starting", "running", "backoff", "failed", "exited", "stopped")


@dataclass(frozen=True)
class ProcessStatus(Sample):
    """blimp/launcher/<deployment>/<process>: one process as the launcher sees it (queryable)."""

    name: str = text(64)
    app: str = text(64)
    vehicle: str = text(64)
    state: str = text(16, PROCESS_STATES)
    pid: int = integer(0, 1 << 31)
    restarts: int = count()
    exit_code: int | None = _f(Maybe(Int(-255, 255)), default=None)


# Every schema (which topic carries which: blimp_core/base/topics.py)
ALL_SCHEMAS: tuple[type[Sample], ...] = (
    Pose, Range, State, Setpoint, AltitudeCommand, PlanarCommand, Motors, RadioStatus, Battery, Teleop,
    FailsafeStatus, FaultCommand, MissionStatus, MissionCommand, Answer, Health, Clock, Truth, ProcessStatus,
)
