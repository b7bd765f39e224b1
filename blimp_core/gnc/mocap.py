"""Mocap frames -> poses worth publishing: false detections (reflections on the balloon, thesis
5.4.1.1) and dropouts.

The gate predicts each pose from the last accepted ones with a constant-velocity model (the model the
estimator's differentiators assume between frames) and accepts a measurement when it is within
`gate_distance` of the prediction, the distance allowed to grow by what `max_acceleration` permits
over the time since the last accepted pose, and when the speed it implies is below `max_speed`.
The prediction is the bridge's own and not the estimator's state: that keeps the gate a function of
the frames alone, so a lockstep run stays deterministic whatever the order messages arrive in.

After `dropout_timeout` without an accepted pose the track is lost: the next pose is accepted when
two consecutive frames agree within the speed limit (re-acquisition), since the prediction is
meaningless by then. The very first pose is taken as it is (see step()).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

CONFIRM = 3  # poses that make a track more than tentative


@dataclass(frozen=True)
class GateResult:
    accepted: bool
    reason: str  # why a measurement was rejected ("" when accepted)
    predicted: tuple[float, float, float] | None  # where the gate expected the body
    acquiring: bool = False  # rejected only because the track is being (re-)acquired


class PoseGate:
    def __init__(self, max_speed: float = 5.0, max_acceleration: float = 5.0, gate_distance: float = 0.1,
                 dropout_timeout: float = 0.5):
        self.max_speed = max_speed
        self.max_acceleration = max_acceleration
        self.gate_distance = gate_distance
        self.dropout_timeout = dropout_timeout
        self.last: tuple[float, tuple[float, float, float]] | None = None  # (stamp, position) accepted
        self.velocity = (0.0, 0.0, 0.0)
        self.candidate: tuple[float, tuple[float, float, float]] | None = None  # re-acquisition
        self.accepted = 0
        self.rejected = 0
        self.dropouts = 0  # times the track was lost
        self.lost = True  # no track yet
        self.track_length = 0  # poses accepted since the track was (re-)acquired

    def predict(self, stamp: float) -> tuple[float, float, float] | None:
        if self.last is None:
            return None
        t0, p0 = self.last
        return tuple(p + v * (stamp - t0) for p, v in zip(p0, self.velocity))

    def check_dropout(self, now: float) -> bool:
        """True once when the track is lost (no accepted pose for dropout_timeout at time `now`)."""
        if not self.lost and self.last is not None and now - self.last[0] > self.dropout_timeout:
            self.lost = True
            self.dropouts += 1
            self.candidate = None
            return True
        return False

    def step(self, stamp: float, position: tuple[float, float, float] | None) -> GateResult:
        """One frame at `stamp`; position None: the body was not tracked in this frame."""
        self.check_dropout(stamp)
        predicted = None if self.lost else self.predict(stamp)
        if position is None:
            return GateResult(False, "not tracked", predicted)
        if self.last is None:  # the first pose ever: nothing to check it against; the track is tentative
            self.lost = False  # until CONFIRM poses agree, and a reflection taken here is dropped at the next
            self._accept(stamp, position)  # frame (see _reject)
            return GateResult(True, "", None)
        if self.lost:
            return self._reacquire(stamp, position)
        t0, p0 = self.last
        dt = stamp - t0
        if dt <= 0:
            return self._reject(f"frame time {stamp:.6f} s is not after the last accepted {t0:.6f} s", predicted)
        jump = math.dist(position, p0)
        if jump / dt > self.max_speed:
            return self._reject(f"{jump:.3f} m in {dt:.3f} s is faster than {self.max_speed} m/s", predicted, position,
                                stamp)
        allowed = self.gate_distance + 0.5 * self.max_acceleration * dt * dt
        miss = math.dist(position, predicted)
        if miss > allowed:
            return self._reject(f"{miss:.3f} m from the prediction (gate {allowed:.3f} m)", predicted, position, stamp)
        self._accept(stamp, position)
        return GateResult(True, "", predicted)

    def _reacquire(self, stamp: float, position) -> GateResult:
        cand, self.candidate = self.candidate, (stamp, position)
        if cand is not None and stamp > cand[0] and math.dist(position, cand[1]) / (stamp - cand[0]) <= self.max_speed:
            self.last = cand
            self.velocity = (0.0, 0.0, 0.0)
            self.lost = False
            self.track_length = 1  # the candidate, and this frame below
            self._accept(stamp, position)
            return GateResult(True, "", None)
        self.rejected += 1
        return GateResult(False, "acquiring the track: waiting for two frames that agree", None, True)

    def _accept(self, stamp: float, position) -> None:
        self.track_length += 1
        t0, p0 = self.last if self.last is not None else (stamp, position)
        if stamp > t0:
            measured = tuple((p - q) / (stamp - t0) for p, q in zip(position, p0))
            self.velocity = tuple(0.5 * v + 0.5 * m for v, m in zip(self.velocity, measured))  # light smoothing
        self.last = (stamp, tuple(position))
        self.accepted += 1

    def _reject(self, reason: str, predicted, position=None, stamp: float = 0.0) -> GateResult:
        self.rejected += 1
        if position is not None and self.track_length < CONFIRM:  # a tentative track: it may be the reflection
            self.lost, self.candidate = True, (stamp, tuple(position))  # start over from this frame
            return GateResult(False, f"{reason}; the tentative track is dropped", predicted, True)
        return GateResult(False, reason, predicted)


class LocalStamps:
    """Motive's camera time moved onto this host's clock ([mocap_bridge] stamps = "local"): the offset is
    the smallest lag seen (the least delayed frame), and starts afresh when Motive's clock or frame
    number goes back (Motive restarted: both restart near 0) or the client reconnected. So a stamp is
    never later than its frame's arrival, never negative, and a restart costs one frame's estimate."""

    def __init__(self) -> None:
        self.offset: float | None = None  # host clock - camera clock
        self.last: tuple[float, int] | None = None  # camera time and frame number of the last frame
        self.resets = 0  # estimates started afresh (the first one not counted)
        self.reason = ""

    def reset(self, reason: str) -> None:
        if self.offset is not None:
            self.resets += 1
        self.offset, self.last, self.reason = None, None, reason

    def step(self, now: float, camera_time: float, number: int) -> float:
        """The host-clock stamp of a frame with `camera_time` arriving at host time `now`."""
        if self.last is not None and (camera_time < self.last[0] or number < self.last[1]):
            self.reset(f"Motive's clock went back from {self.last[0]:.3f} s to {camera_time:.3f} s "
                       f"(frame {self.last[1]} -> {number}): restarted")
        lag = now - camera_time
        self.offset = lag if self.offset is None else min(self.offset, lag)
        self.last = (camera_time, number)
        return max(0.0, camera_time + self.offset)
