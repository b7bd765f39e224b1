"""The chain's stages between the mocap bridge and the radio bridge, as pure objects: each process
(apps/estimator.py, sequencer.py, altitude_controller.py, planar_controller.py) is one of them wired
to the bus, and `blimp replay` runs those nodes over a recorded pose stream (apps/cli/replay_cmd.py), so a
replay recomputes exactly what flew. Each stage numbers its own outputs (seq) as its publisher would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from blimp_core.base import topics
from blimp_core.gnc.estimator import PoseEstimator
from blimp_core.gnc.exact import FlatSample
from blimp_core.gnc.flight import AltitudeChannel, FreshChain, PlanarChannel
from blimp_core.base.messages import AltitudeCommand, PlanarCommand, Pose, Range, Setpoint, State
from blimp_core.gnc.guard import Guard
from blimp_core.gnc.sequencer import Arrival, Reference, Sequencer
from blimp_core.gnc.teleop import TeleopConfig

NEVER = 1e9  # the age of a state when there has been no measurement


class EstimatorStage:
    """pose -> state (HOMD rates (3.23), the point Q (4.5), coasting over invalid frames). Every pose
    is answered by one state; before the first measurement (or after a gap of reset_after s) the
    state is a placeholder at the origin, stale, with the age since the last measurement (or NEVER):
    the controllers do not fly on it. A repeated or reordered pose gives None (already answered)."""

    def __init__(self, gains=(25.0, 100.0, 25.0), reset_after: float = 0.5):
        self.estimator = PoseEstimator(gains, reset_after)
        self.last_seq = -1
        self.count = 0
        self.placeholder = True

    def on_range(self, reading: Range) -> State | None:
        """Altitude only (the prototype's range sensor): the reading as a pose at (0, 0, z), level, and a
        State with no planar part (x = y = s = r = 0 and their rates). A reading not valid (lost, out of
        range) is a frame without a measurement: the estimator coasts. The board's count restarts when
        it reboots: a lower count on a later stamp starts it afresh."""
        if reading.board_seq <= self.last_seq and self.estimator.last is not None \
                and reading.stamp > self.estimator.last.stamp + self.estimator.reset_after:
            self.last_seq = -1
        pose = Pose(seq=reading.board_seq, stamp=reading.stamp, x=0.0, y=0.0, z=reading.z, qx=0.0, qy=0.0, qz=0.0,
                    qw=1.0, valid=reading.valid)
        state = self.on_pose(pose)
        if state is None:
            return None
        return replace(state, x=0.0, y=0.0, psi=0.0, x_dot=0.0, y_dot=0.0, psi_dot=0.0, s=0.0, r=0.0, s_dot=0.0,
                       r_dot=0.0)

    def on_pose(self, pose: Pose) -> State | None:
        if pose.seq <= self.last_seq:
            return None
        self.last_seq = pose.seq
        measured = (pose.x, pose.y, pose.z, pose.qx, pose.qy, pose.qz, pose.qw) if pose.valid else None
        e = self.estimator.step(pose.stamp, measured)
        self.count += 1
        self.placeholder = e is None  # nothing known: the state is the placeholder
        if e is None:
            last = self.estimator.last
            age = NEVER if last is None else pose.stamp - last.stamp
            return State(seq=self.count - 1, stamp=pose.stamp, pose_seq=pose.seq, x=0.0, y=0.0, z=0.0, psi=0.0,
                         x_dot=0.0, y_dot=0.0, z_dot=0.0, psi_dot=0.0, s=0.0, r=0.0, s_dot=0.0, r_dot=0.0,
                         stale=True, age=max(0.0, age))
        return State(seq=self.count - 1, stamp=pose.stamp, pose_seq=pose.seq, x=e.x, y=e.y, z=e.z, psi=e.psi,
                     x_dot=e.rates["x"], y_dot=e.rates["y"], z_dot=e.rates["z"], psi_dot=e.rates["psi"], s=e.s,
                     r=e.r, s_dot=e.rates["s"], r_dot=e.rates["r"], stale=e.stale, age=e.age)


class SequencerStage:
    """state -> set point (the mission's state machine, behind the guard's set-point failsafes). A stale
    state gets the last reference again (no start, no arrival). `resume` = (arrivals, completed) of a
    sequencer of the same run that died: carried on at the first measured state; else the mission starts
    there when `autostart`. `started` / `resumed` say that this state did so (for the app's log and
    recording)."""

    def __init__(self, sequencer: Sequencer, autostart: bool,
                 resume: tuple[list[Arrival], bool] | None = None, guard: Guard | None = None):
        self.sequencer = sequencer
        self.guard = guard or Guard(sequencer)
        self.autostart = autostart
        self.resume = resume
        self.latest: State | None = None  # the last measured state (operator commands start from it)
        self.last: Setpoint | None = None
        self.count = 0
        self.started = self.resumed = False

    def _next(self) -> int:
        self.count += 1
        return self.count - 1

    def on_state(self, state: State, gamepad=None) -> Setpoint:
        """The set point answering `state` (and the teleop node's sample of it, when one flies)."""
        seq = self.sequencer
        self.started = self.resumed = False
        if state.stale:
            if self.last is None:
                return Setpoint(seq=self._next(), stamp=state.stamp, state_seq=state.pose_seq, mode="off", s=0.0,
                                r=0.0, z=0.0, psi=0.0, s_dot=0.0, r_dot=0.0, z_dot=0.0, s_ddot=0.0, r_ddot=0.0,
                                z_ddot=0.0)
            return replace(self.last, seq=self._next(), stamp=state.stamp, state_seq=state.pose_seq)
        q = (state.s, state.r, state.z)
        seq.sees_heading(state.psi)
        if self.latest is None:
            if self.resume is not None:
                seq.resume(state.stamp, q, *self.resume)
                self.resumed = True
            elif seq.state == "idle" and self.autostart:
                seq.start(state.stamp, q)
                self.started = True
        self.latest = state
        ref = self.guard.step(state.stamp, q, state.psi, (state.s_dot, state.r_dot), state.z_dot, gamepad)
        self.last = Setpoint(seq=self._next(), stamp=state.stamp, state_seq=state.pose_seq, mode=ref.mode, s=ref.s,
                             r=ref.r, z=ref.z, psi=ref.psi, s_dot=ref.s_dot, r_dot=ref.r_dot, z_dot=ref.z_dot,
                             s_ddot=ref.s_ddot, r_ddot=ref.r_ddot, z_ddot=ref.z_ddot,
                             flat=None if ref.flat is None else (*ref.flat.x, *ref.flat.y))
        return self.last


def reference_of(sp: Setpoint) -> Reference:
    flat = None if sp.flat is None else FlatSample(tuple(sp.flat[:5]), tuple(sp.flat[5:]))
    return Reference(sp.mode, sp.s, sp.r, sp.z, sp.s_dot, sp.r_dot, sp.z_dot, sp.s_ddot, sp.r_ddot, sp.z_ddot, sp.psi,
                     flat)


class AltitudeStage:
    """(state, set point) -> cmd/altitude: the chain of chapter 3 on fresh states (FreshChain), zero
    on a prediction too old to fly on or while suspended (the failsafe decides what goes out)."""

    def __init__(self, make_channel, period: float, max_age: float):
        self.chain = FreshChain(make_channel, max_age)
        self.period = period
        self.count = 0

    def on(self, state: State, sp: Setpoint) -> tuple[AltitudeCommand, AltitudeChannel | None]:
        channel = self.chain.get(state.age, state.stamp)
        self.count += 1
        if channel is None:
            return AltitudeCommand(seq=self.count - 1, stamp=state.stamp, state_seq=state.pose_seq, u_z=0.0, z_hat=0.0,
                                   z_dot_hat=0.0, d_z_hat=0.0, d_z_pred=0.0, sigma_hat=1, state_age=state.age), None
        u_z, est = channel.step(self.period, state.z, reference_of(sp))
        return AltitudeCommand(seq=self.count - 1, stamp=state.stamp, state_seq=state.pose_seq, u_z=float(u_z),
                               z_hat=est.z_hat, z_dot_hat=est.z_dot_hat, d_z_hat=est.d_z_hat, d_z_pred=est.d_z_pred,
                               sigma_hat=est.sigma_hat, state_age=state.age), channel


class PlanarStage:
    """(state, set point) -> cmd/planar: Q control of chapter 4 or the yaw hold of 5.5, by the set
    point's mode; disarmed on a prediction too old to fly on or while suspended."""

    def __init__(self, make_channel, period: float, max_age: float):
        self.chain = FreshChain(make_channel, max_age)
        self.period = period
        self.count = 0

    def on(self, state: State, sp: Setpoint) -> tuple[PlanarCommand, PlanarChannel | None]:
        channel = self.chain.get(state.age, state.stamp)
        self.count += 1
        if channel is None:
            return PlanarCommand(seq=self.count - 1, stamp=state.stamp, state_seq=state.pose_seq, mode="off", u=0.0,
                                 v_spin=0.0, d_s_hat=0.0, d_r_hat=0.0, d_psi_hat=0.0, state_age=state.age), None
        u_left, u_right, est = channel.step(self.period, state.x, state.y, state.psi, reference_of(sp))
        return PlanarCommand(seq=self.count - 1, stamp=state.stamp, state_seq=state.pose_seq, mode=sp.mode,
                             u=float(u_left + u_right), v_spin=float(u_left - u_right), d_s_hat=est.d_s_hat,
                             d_r_hat=est.d_r_hat, d_psi_hat=channel.yaw.d_hat, state_age=state.age), channel


# ---------------------------------------------------------------- from a deployment (apps and replay)

def estimator_stage(deployment) -> EstimatorStage:
    cfg = deployment["estimator"]
    return EstimatorStage(cfg["gains"], cfg["reset_after"])


def sequencer_stage(deployment, resume=None, vehicle: str | None = None) -> SequencerStage:
    """The vehicle's (the first's) mission, checked against the room and what the vehicle measures."""
    from blimp_core.base.sections import vehicle_value
    from blimp_core.gnc.fence import FenceError, fence_from_sections
    from blimp_core.gnc.mission import MissionError, Volume, load_mission
    from blimp_core.models.params import vehicle_params

    flight = deployment["flight"]
    volume = Volume.from_section(flight)
    cfg = deployment["sequencer"]
    path = vehicle_value(deployment.sections, "sequencer", "mission", vehicle or deployment.vehicles[0])
    mission = load_mission(path, volume)
    if deployment["vehicle"]["sensing"] == "ultrasonic" and not mission.altitude_only:
        raise MissionError(f"{path}: [vehicle] sensing = \"ultrasonic\" measures altitude only: fly an "
                           "altitude mission ([mission] kind = \"altitude\", deploy/missions/altitude.toml)")
    try:
        fence = fence_from_sections(deployment["fence"], flight, vehicle_params(deployment["vehicle"]).physical)
    except FenceError as err:
        raise MissionError(f"{deployment.path}: {err}") from None
    if fence is not None:
        for wp in mission.waypoints:
            clipped = fence.clip(wp.position)
            if math.dist(clipped, wp.position) > 1e-9:
                raise MissionError(f"{path}: waypoint {wp.name} {list(wp.position)}: the hull would reach beyond "
                                   f"the fence there ({fence.room()}); the nearest point it fits at is "
                                   f"[{clipped[0]:.2f}, {clipped[1]:.2f}, {clipped[2]:.2f}]")
    sequencer = Sequencer(mission, volume, land_speed=flight["land_speed"], touchdown=flight["touchdown"])
    teleop = TeleopConfig.from_section(deployment["teleop"]) if flown_by_gamepad(deployment, vehicle) else None
    guard = Guard(sequencer, fence, deployment["fence"]["hard_action"], teleop, deployment["fence"]["lookahead"])
    return SequencerStage(sequencer, cfg["autostart"], resume, guard)


def flown_by_gamepad(deployment, vehicle: str | None = None) -> bool:
    """A teleop node of the deployment answers each state of the vehicle (the sequencer pairs them)."""
    vehicle = vehicle or deployment.vehicles[0]
    return any(p["app"] == "teleop" and (p["vehicle"] or deployment.vehicles[0]) == vehicle
               for p in deployment.processes.values())


def _models(deployment):
    from blimp_core.gnc.flight import gains_from_config
    from blimp_core.models.params import vehicle_params

    params = vehicle_params(deployment["vehicle"])
    gains = gains_from_config(deployment["controllers"], deployment["vehicle"]["model"], deployment["vehicle"]["sensing"],
                              params.gains)
    return params, gains, 1.0 / deployment["controllers"]["rate"], deployment["failsafe"]["mocap_timeout"]


def altitude_stage(deployment) -> AltitudeStage:
    params, (altitude_gains, _), period, max_age = _models(deployment)
    return AltitudeStage(lambda: AltitudeChannel(params.altitude, period, altitude_gains), period, max_age)


def planar_stage(deployment) -> PlanarStage:
    params, (_, planar_gains), period, max_age = _models(deployment)
    return PlanarStage(lambda: PlanarChannel(params.planar, planar_gains), period, max_age)


@dataclass(frozen=True)
class Difference:
    """Recorded against recomputed commands, by the pose they answer."""

    compared: int  # poses answered both times
    differing: int  # of those, with any command different
    missing: int  # recorded poses the replay did not answer, or answered that were not recorded
    max_u_z: float
    max_u: float
    max_v: float
    first_differing: int | None  # the pose seq of the first difference


@dataclass(frozen=True)
class Starts:
    """The pose seq from which each stage of the run answered (each answers every input): a stage
    whose process was not yet routed the first sample began later, and replay begins it there too."""

    estimator: int = 0
    sequencer: int = 0
    altitude: int = 0
    planar: int = 0


def difference(recorded_altitude, recorded_planar, recomputed: dict) -> Difference:
    """Compare the recorded cmd/altitude and cmd/planar samples with a replay's (recorded_planar None:
    altitude only, the prototype)."""
    alt = {c.state_seq: c for c in recorded_altitude}
    pl = {c.state_seq: c for c in recorded_planar} if recorded_planar is not None else None
    recorded = set(alt) & set(pl) if pl is not None else set(alt)
    both = sorted(recorded & set(recomputed))
    missing = len(recorded ^ set(recomputed))
    du_z = [abs(alt[k].u_z - recomputed[k][0].u_z) for k in both]
    du = [abs(pl[k].u - recomputed[k][1].u) for k in both] if pl is not None else [0.0] * len(both)
    dv = [abs(pl[k].v_spin - recomputed[k][1].v_spin) for k in both] if pl is not None else [0.0] * len(both)
    differs = [k for k, a, b, c in zip(both, du_z, du, dv)
               if a or b or c or (pl is not None and pl[k].mode != recomputed[k][1].mode)]
    return Difference(len(both), len(differs), missing, max(du_z, default=0.0), max(du, default=0.0),
                      max(dv, default=0.0), differs[0] if differs else None)


def follow_failsafe(node, chain: FreshChain) -> None:
    """Suspend the chain while the radio bridge's failsafe has the motors at zero, and while no radio
    bridge is alive (the board's link timeout zeroes them then); resume at its "armed", or when a
    (restarted) bridge comes alive: it starts armed. `node`: the controller's bus.node.Node (this layer
    is below the bus: it only calls what the node offers)."""
    bridges = {name for name, p in node.deployment.processes.items()
               if p["app"] == "radio_bridge" and p["vehicle"] == node.vehicle}

    def on_alive(name: str, alive: bool) -> None:
        if name in bridges:
            chain.suspend(not alive)

    node.subscribe(topics.FAILSAFE, lambda status: chain.follows(status.mode))
    node.watch_alive(node.key(topics.ALIVE, "*"), on_alive)
