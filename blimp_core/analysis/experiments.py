"""The identification experiments of thesis 2.6, as a state machine that says what to command.

altitude-steps (2.6.1): steps u_z = N of the vertical pair, several N of both signs.
forward (2.6.2, first type): a push (u for a few s) and the free decay after it, then constant
  forward thrusts u of both signs; then two sideways runs (a_y is not a_x on every blimp,
  and no motor pushes sideways): a push forward, then the yaw controller turns the hull a quarter turn
  and holds it there, so the speed the push gave is sideways to the hull while it decays (sway).
spin (2.6.2, second type): a spin push and the free spin decay, then spins at constant v of both
  signs.

After a run the blimp brakes (no thrust, the yaw held to its heading by the yaw controller of 5.5,
the altitude held: it coasts to rest), flies back to its home point (the closed-loop chains of
chapters 3 and 4 on the sequencer's legs) and brakes again there for at least `settle` s and until
it is still (Q held alone, near its point the body may swing round Q and keep spinning, 5.5), so
every run starts near home
from rest as (2.31) assumes; fresh chains after each run, so nothing of the open-loop part is carried
into them. During a run the axis under test is open loop and the others are held closed loop; a run
ends early when the blimp nears the room's walls, floor or ceiling. The experiment process
(apps/experiment.py) steps this object, over the processes or with the rest of the graph in one process
(apps/cli/inprocess.py fly_experiment); each step
gives the commands and a record row (experiment.csv) for blimp_core/analysis/identify.py.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from blimp_core.gnc.flight import AltitudeChannel, PlanarChannel, YawUnwrapper
from blimp_core.gnc.mission import Mission, Volume, Waypoint
from blimp_core.gnc.sequencer import Reference, Sequencer
from blimp_core.models.params import AltitudeModel, PlanarModel

EXPERIMENTS = ("altitude-steps", "forward", "spin")
COLUMNS = ("t", "run", "phase", "kind", "value", "x", "y", "z", "psi", "u_z", "u", "v")
# Steps of the vertical pair: the prototype's as Figure 2.7 (its damping is fast, tau 3 s); the V2's
# small ones run long enough (its damping is slow, tau 28 s) to show a within the room's height, the
# big ones (cut short by the ceiling and the floor) move fast enough at once to show the delay.
DEFAULT_STEPS = {255: [40, -40, 70, -70, 100, -100], 1000: [40, -40, 70, -70, 300, -300]}
STILL_WINDOW = 1.0  # s: a run starts when the blimp has been still this long (after the settle time)
MAX_WAIT = 10.0  # s of braking at most (then the experiment goes on, the record says how still it was)
RUN_OVERHEAD = 60.0  # s a run may take besides its command, coast and settle: braking (MAX_WAIT), the leg
# home and its arrival (the V2's forward runs took 50 s each with settle, on a 30 % heavier blimp more)



SWAY_TURN = math.pi / 2  # rad: a sway run's turn after its push (the speed then sideways to the hull)


@dataclass(frozen=True)
class Run:
    """One open-loop run: `kind` (altitude: u_z = value; forward: u = value; spin: v = value; sway: u =
    value, then the quarter turn) for `duration` s, then `coast` s of zero command (a free decay, the part
    its fit uses; of a sway run, the heading turned by SWAY_TURN and held there, thrust zero)."""

    kind: str
    value: float
    duration: float
    coast: float = 0.0


def plan(experiment: str, values: list[float] | None = None, u_max: int = 1000) -> tuple[Run, ...]:
    """The runs of an experiment; `values` overrides the commands (N, u or v) of the constant runs."""
    if experiment == "altitude-steps":
        ns = values or DEFAULT_STEPS.get(u_max) or [round(n * u_max / 1000) for n in DEFAULT_STEPS[1000]]
        if not any(n > 0 for n in ns) or not any(n < 0 for n in ns):
            raise ValueError(f"altitude steps of both signs are needed (Table 2.1 has a and b for each; got {ns})")
        return tuple(Run("altitude", round(n), 14.0) for n in ns)
    if experiment == "forward":
        us = values or [100, -100, 160, -160]
        return (Run("forward", 200, 2.0, coast=7.0), Run("forward", -200, 2.0, coast=7.0),
                *(Run("forward", 2 * round(u / 2), 5.0) for u in us),
                Run("sway", 200, 2.0, coast=10.0), Run("sway", -200, 2.0, coast=10.0))
    if experiment == "spin":
        vs = values or [150, -150, 220, -220]
        return (Run("spin", 300, 3.0, coast=9.0), Run("spin", -300, 3.0, coast=9.0),
                *(Run("spin", 2 * round(v / 2), 6.0) for v in vs))
    raise ValueError(f"unknown experiment {experiment!r} (one of {', '.join(EXPERIMENTS)})")


def time_needed(runs: tuple[Run, ...], settle: float) -> float:
    """A bound on the simulated time an experiment takes (the first leg home, then each run with its
    overhead): `blimp experiment` gives the simulation this, not [sim] duration (300 s ended a heavier
    blimp's altitude steps before their last brake)."""
    return RUN_OVERHEAD + sum(RUN_OVERHEAD + settle + r.duration + r.coast for r in runs)


@dataclass
class Step:
    """What one step commands, and its record row."""

    u_z: int
    u_left: int
    u_right: int
    mode: str  # the planar mode for the radio bridge: off | position | yaw
    row: dict = field(default_factory=dict)


class Experiment:
    """step(t, x, y, z, psi, s, r) -> Step, at the control rate (psi as the estimator gives it)."""

    def __init__(self, runs: tuple[Run, ...], home: tuple[float, float, float], volume: Volume,
                 altitude_model: AltitudeModel, planar_model: PlanarModel, period: float, altitude_gains=None,
                 planar_gains=None, settle: float = 8.0, wall_margin: float = 0.2, heading: float = 0.0):
        self.runs = runs
        self.home = home
        self.volume = volume
        self.models = (altitude_model, planar_model)
        self.gains = (altitude_gains, planar_gains)
        self.period = period
        self.settle = settle
        self.heading = heading
        self.wall_margin = wall_margin
        self.index = -1  # the run under way (or just done)
        self.phase = "position"
        self.run_start = 0.0
        self.brake_start, self.brake_z = 0.0, home[2]
        self.brake_then, self.brake_min = "position", 0.0
        self.sequencer: Sequencer | None = None
        self.unwrap = YawUnwrapper()  # the record's yaw is continuous (a spin turns many times)
        self.recent: deque = deque()  # (t, s, r, z, psi) over the last STILL_WINDOW s
        self.turned = 0.0  # rad: the heading a sway run's coast holds
        self._fresh_chains()

    @property
    def completed(self) -> bool:
        return self.phase == "done"

    def _fresh_chains(self) -> None:
        a_model, a_gains = self.models[0], self.gains[0]
        self.altitude = AltitudeChannel(a_model, self.period, *([a_gains] if a_gains else []))
        self._fresh_planar()

    def _fresh_planar(self) -> None:
        p_model, p_gains = self.models[1], self.gains[1]
        self.planar = PlanarChannel(p_model, *([p_gains] if p_gains else []))

    def _go_home(self, t: float, q) -> None:
        # aligned to `heading` and held: the runs start at rest in yaw too (a spin left over would
        # bias b_psi through the quadratic damping), forward runs along the same line each time
        # held for good: the leg ends when the sequencer holds (or aligns the yaw), then the brake
        home = Mission("home", (Waypoint("home", self.home, threshold=0.1, hold=1e9, yaw=self.heading),), speed=0.15)
        self.sequencer = Sequencer(home, self.volume)
        self.sequencer.start(t, q)

    def _near_walls(self, q) -> bool:
        lo = [a + self.volume.margin for a in self.volume.lo]
        hi = [b - self.volume.margin for b in self.volume.hi]
        return any(not (a + self.wall_margin <= c <= b - self.wall_margin) for a, c, b in zip(lo, q, hi))

    def _brake(self, t: float, z: float, then: str, at_least: float) -> None:
        self.phase, self.brake_start, self.brake_z = "brake", t, z
        self.brake_then, self.brake_min = then, at_least

    def still(self) -> bool:
        """Q moved less than 1 cm sideways and 2 mm up or down, and the yaw less than 0.02 rad, over the
        last STILL_WINDOW s (means of its first and last fifths, so that the mocap noise does not
        count as motion). A real blimp is never stiller (air currents; on the 6-DOF plant, the yaw
        corrections of unequal forward and reverse motors push it along): the fits take the rate a
        run starts with."""
        if not self.recent or self.recent[-1][0] - self.recent[0][0] < STILL_WINDOW - 1e-6:
            return False
        window = list(self.recent)
        n = max(1, len(window) // 5)
        first = [sum(p[i] for p in window[:n]) / n for i in range(1, 5)]
        last = [sum(p[i] for p in window[-n:]) / n for i in range(1, 5)]
        return (math.dist(first[:2], last[:2]) < 0.01 and abs(last[2] - first[2]) < 0.002
                and abs(last[3] - first[3]) < 0.02)

    def step(self, t: float, x: float, y: float, z: float, psi: float, s: float, r: float) -> Step:
        q = (s, r, z)
        continuous = self.unwrap(psi)
        self.recent.append((t, s, r, z, continuous))
        while self.recent and t - self.recent[0][0] > STILL_WINDOW:
            self.recent.popleft()
        if self.sequencer is None:
            self._go_home(t, q)
        arrived = self.sequencer.state in ("align_yaw", "hold")
        if self.phase == "position" and arrived:  # home: brake there until still, then the run
            self._brake(t, z, then="run", at_least=self.settle)
        elif self.phase == "brake" and t - self.brake_start >= self.brake_min and (
                self.still() or t - self.brake_start > MAX_WAIT):
            if self.brake_then == "position":
                self.phase = "position"
                self._go_home(t, q)
            elif self.index + 1 >= len(self.runs):
                self.phase = "done"
            else:
                self.index += 1
                self.phase, self.run_start = "run", t
        run = self.runs[self.index] if 0 <= self.index < len(self.runs) else None
        if self.phase in ("run", "coast"):
            elapsed = t - self.run_start
            if elapsed >= run.duration + run.coast or self._near_walls(q):
                self._fresh_chains()  # they did not fly the open-loop part
                self._brake(t, z, then="position", at_least=0.0)
            elif elapsed >= run.duration:
                if self.phase == "run" and run.kind == "sway":  # the yaw held from here, by a chain that starts now
                    self.turned = continuous + SWAY_TURN
                    self._fresh_planar()
                self.phase = "coast"
        if self.phase == "brake":  # no thrust, the yaw held: the blimp coasts to rest, then flies home
            ref = Reference("yaw", s, r, self.brake_z, psi=self.heading)
            u_z, _ = self.altitude.step(self.period, z, ref)
            u_left, u_right, _ = self.planar.step(self.period, x, y, psi, ref)
            step = Step(int(u_z), int(u_left), int(u_right), "yaw")
        elif self.phase in ("position", "done"):  # the sequencer's leg home, or its hold there
            ref = self.sequencer.step(t, q, psi)
            u_z, _ = self.altitude.step(self.period, z, ref)
            u_left, u_right, _ = self.planar.step(self.period, x, y, psi, ref)
            step = Step(int(u_z), int(u_left), int(u_right), ref.mode)
        else:
            command = run.value if self.phase == "run" else 0.0
            hold = Reference("position", *self.home)  # the axes not under test hold home
            if run.kind == "altitude":
                u_left, u_right, _ = self.planar.step(self.period, x, y, psi, hold)
                step = Step(int(command), int(u_left), int(u_right), "position")
            elif run.kind == "sway" and self.phase == "coast":  # turned and held, no thrust: the hull sways
                u_z, _ = self.altitude.step(self.period, z, hold)
                u_left, u_right, _ = self.planar.step(self.period, x, y, psi, Reference("yaw", s, r, z, psi=self.turned))
                step = Step(int(u_z), int(u_left), int(u_right), "yaw")
            else:
                u_z, _ = self.altitude.step(self.period, z, hold)
                half = int(round(command / 2))
                u_left, u_right = (half, -half) if run.kind == "spin" else (half, half)
                step = Step(int(u_z), u_left, u_right, "position")
        step.row = {"t": t, "run": self.index if self.phase in ("run", "coast") else -1, "phase": self.phase,
                    "kind": run.kind if run and self.phase in ("run", "coast") else "",
                    "value": run.value if run and self.phase in ("run", "coast") else 0.0,
                    "x": x, "y": y, "z": z, "psi": continuous, "u_z": step.u_z, "u": step.u_left + step.u_right,
                    "v": step.u_left - step.u_right}
        return step

    @property
    def progress(self) -> str:
        if self.phase == "done":
            return f"done: {len(self.runs)} runs"
        run = self.runs[self.index] if self.index >= 0 else None
        what = f"{run.kind} {run.value:+g}" if run and self.phase != "position" else "to home"
        return f"run {max(self.index, 0) + 1}/{len(self.runs)}: {what} ({self.phase})"
