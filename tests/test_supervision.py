"""Process supervision in flight: during one waypoints flight each of the six processes
between the simulator and the motors is SIGKILLed in turn with `blimp fault kill` (the launcher kills
it and restarts it); meanwhile the failsafe has the motors at zero within its bound, the restarted
node starts afresh and the mission carries on to completion. A run-time latency spike (`blimp fault
latency`) is injected in the same flight: the late frames are not flown on; so are a radio outage,
corrupted frames, lost frames and mocap outliers, each from `blimp fault` between two kills.
Asserted from truth.csv (the motors the board drove) and the simulator's sim.json."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest

from apps.radio_bridge import FAILSAFE_TICK
from blimp_core.bus import recording, rundir
from blimp_core.base.messages import AltitudeCommand, Clock, FailsafeStatus, Motors, PlanarCommand
from conftest import ROOT, Isolation, blimp, health, wait_for

pytestmark = pytest.mark.timeout(600)

KILLS = ["mocap", "estimator", "sequencer", "altitude", "planar", "radio"]
# simulated s. A chain made afresh in flight (every kill restarts the altitude chain: its states go stale or
# its bridge's failsafe zeroes the motors) swings d_z-hat by +-140 and lags the climb by ~20 cm before it
# settles, within ~7 s on the V2 (in one process with a mocap dropout at 6.4 s); kills 8 s apart, with a
# run-time fault between each, compounded those swings into a +-0.7 m oscillation that took the hull
# through the ceiling. 10 s apart each settles first.
FIRST_KILL, SPACING = 5.0, 10.0
SPIKE = (2.0, 0.5)  # duration, delay (s)
# the other run-time faults of `blimp fault`, one between each of the first kills and the next (the
# node back, the flight steady again, over before the next kill): kind, duration (s), value
RUN_TIME = [("radio-outage", 1.0, 0.0), ("corruption", 2.0, 0.5), ("frame-loss", 2.0, 0.3), ("outliers", 2.0, 0.2)]
AFTER_KILL = 5.0  # simulated s
HOLD_TIME = 0.1  # [failsafe] hold_time
LINK_TIMEOUT = 0.3  # the board's own bound when the radio bridge itself is gone
# the simulator's and the radio bridge's clocks when each learns of the same death (liveliness, ~2 ms)
NOTICED = 0.05
# While a node is down the simulator paces the wall: the bridge's frame reaches the board as late (in
# simulated time) as the bridge runs behind the clock, a host matter (two cores, the launcher starting
# the dead node again: ~1 s of imports). The failsafe's own timing is checked exactly, on its stamps.
HOST_LAG = 0.1
PERIOD = 0.01  # the simulator's step


@pytest.fixture(scope="module")
def supervised_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("supervision")
    iso = Isolation(tmp, recorded=True)  # the failsafe's transitions in the recording, as a user's run has them
    run = tmp / "run"
    # the blimp's XBee in transparent mode: the payloads in their own envelope on the board's UART. A room
    # 0.5 m higher than deploy/sim.toml's: the simulated V2 is lighter than air, and with its motors zero for
    # the ~1.5 s a killed node is down it rises ~0.3 m, so at W2 (its hull 9 cm under a 3.5 m ceiling) the
    # hull goes through the ceiling and the hard fence lands it (tests/test_fence.py); here the mission must
    # go on through every kill
    sim = subprocess.Popen([sys.executable, "-m", "apps.cli.main", "sim", "--out", str(run),
                            *iso.sets('sim.board_xbee="transparent"', "flight.volume_max=[3.0, 3.0, 4.0]")],
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    session = iso.session("deploy/sim.toml")
    now = [0.0]
    sub = session.declare_subscriber("blimp/clock", lambda s: now.__setitem__(0, Clock.decode(s.payload.to_bytes()).stamp))
    statuses: list[FailsafeStatus] = []
    fs_sub = session.declare_subscriber("blimp/v1/failsafe",
                                        lambda s: statuses.append(FailsafeStatus.decode(s.payload.to_bytes())))
    answers = []

    def until(t: float, what: str) -> None:
        """Wait for simulated t; a run that ended first fails here with what it said."""
        wait_for(lambda: now[0] >= t or sim.poll() is not None, 240, what)
        assert sim.poll() is None, f"the run ended before {what} (t = {now[0]:.2f} s):\n{sim.communicate()[0]}"

    try:
        for i, name in enumerate(KILLS):
            until(FIRST_KILL + i * SPACING, f"simulated t = {FIRST_KILL + i * SPACING} s")
            answers.append(blimp("fault", "kill", name, *iso.sets()))
            if i < len(RUN_TIME):
                kind, duration, value = RUN_TIME[i]
                until(FIRST_KILL + i * SPACING + AFTER_KILL, f"the time of the {kind}")
                answers.append(blimp("fault", kind, "--duration", str(duration), "--value", str(value), *iso.sets()))
        until(FIRST_KILL + len(KILLS) * SPACING, "the time of the latency spike")
        answers.append(blimp("fault", "latency", "--duration", str(SPIKE[0]), "--value", str(SPIKE[1]), *iso.sets()))
        out, _ = sim.communicate(timeout=400)
    finally:
        if sim.poll() is None:
            sim.kill()
            print(f"blimp sim, killed at t = {now[0]:.2f} s:\n{sim.communicate()[0]}")  # shown when the fixture fails
        sub.undeclare()
        fs_sub.undeclare()
        session.close()
    with open(run / "truth.csv") as f:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    return sim.returncode, out, answers, json.loads((run / "sim.json").read_text()), rows, run, statuses


def zero_motors(r) -> bool:
    return r["m1"] == r["m2"] == r["m3"] == r["m4"] == 0.0


def between(rows, a, b):
    return [r for r in rows if a <= r["t"] < b]


def test_the_mission_completes_with_every_process_killed_once(supervised_run):
    code, out, answers, figures, rows, run, _ = supervised_run
    assert code == 0, out
    for answer in answers:
        assert answer.returncode == 0, answer.stdout + answer.stderr
    assert figures["completed"] and json.loads((run / "summary.json").read_text())["completed"]
    assert [x["node"] for x in figures["chain_losses"]] == KILLS
    assert all(x["back"] is not None and x["back"] > x["lost"] for x in figures["chain_losses"])
    health = [json.loads(p.read_text()) for p in (run / "health").glob("*.json")]
    for name in KILLS:
        assert f"{name} died (signal 9); restart 1/" in out
        # the SIGKILLed process left its figures too (written each second, not only at a clean close)
        assert len({h["pid"] for h in health if h["node"] == name}) == 2, (name, health)
    assert figures["degraded_steps"] > 0  # real-time pacing while a node was down


def failsafe_transitions(run) -> list[FailsafeStatus]:
    """The radio bridge's failsafe transitions, as its sample log has them (stamps on its clock)."""
    logged = rundir.read_sample_log(rundir.sample_log_path(run, "v1", "failsafe"))
    return [s for s in map(FailsafeStatus.decode, logged) if s.why != "periodic"]


def hold_then_zero(transitions, after: float, *triggers: str) -> tuple[FailsafeStatus, FailsafeStatus]:
    """The first armed -> hold on one of `triggers` stamped from `after` on, and the transition after it,
    checked to be hold -> zero once hold_time was over (within one step of the machine)."""
    i = next(i for i, s in enumerate(transitions) if s.stamp >= after and (s.previous, s.mode) == ("armed", "hold")
             and set(triggers) & set(s.triggers.split(",")))
    hold, zero = transitions[i], transitions[i + 1]
    assert (zero.previous, zero.mode) == ("hold", "zero"), (hold, zero)
    assert HOLD_TIME - 1e-6 <= zero.stamp - hold.stamp <= HOLD_TIME + FAILSAFE_TICK + 1e-6, (hold, zero)
    return hold, zero


def all_zero(rows, a: float, b: float, what: str) -> None:
    """Every row from a until b, the step at b itself left out: b is a step's time (k * 0.01, with its
    rounding) and what ends there (an outage, a node down) ends with that step's frame."""
    down = between(rows, a, b - PERIOD / 2)
    late = [r["t"] for r in down if not zero_motors(r)]
    assert down and not late, f"{what}: motors not zero from t = {a:.2f} s to {b:.2f} s: at {late[:3]}..{late[-3:]}"


def test_the_motors_are_zero_while_a_process_is_down(supervised_run):
    _, _, _, figures, rows, run, _ = supervised_run
    transitions = failsafe_transitions(run)
    for loss in figures["chain_losses"]:
        before = between(rows, loss["lost"] - 1.0, loss["lost"] - 0.05)
        assert any(not zero_motors(r) for r in before), f"{loss['node']}: not flying before the kill"
        if loss["node"] == "radio":  # the bridge itself: the board's link_timeout, on the simulated clock
            all_zero(rows, loss["lost"] + LINK_TIMEOUT + 0.02, loss["back"], "radio")
            # restarted, it flies on nothing it got before its first clock sample (aged from t = 0, that
            # was a hold on estimator_stale,command_stale at once): it comes back armed, no transition
            assert not [s for s in transitions if loss["back"] - NOTICED <= s.stamp <= loss["back"] + 1.0], transitions
            continue
        hold, zero = hold_then_zero(transitions, loss["lost"] - NOTICED, "node_lost")
        assert hold.stamp <= loss["lost"] + NOTICED, (loss, hold)
        armed = next(s for s in transitions if s.stamp >= zero.stamp and s.mode == "armed")
        assert armed.previous == "zero" and armed.stamp > loss["back"] - NOTICED, (loss, armed)
        all_zero(rows, zero.stamp + HOST_LAG, min(loss["back"], armed.stamp), loss["node"])


def test_the_flight_resumes_after_each_restart(supervised_run):
    _, _, _, figures, rows, _, _ = supervised_run
    for loss in figures["chain_losses"]:
        after = between(rows, loss["back"], loss["back"] + 5.0)
        assert any(not zero_motors(r) for r in after), f"{loss['node']}: still zero 5 s after its restart"
        # fresh state, no jump: the first commands after the restart are not saturated
        first = next(r for r in after if not zero_motors(r))
        assert max(abs(first[m]) for m in ("m1", "m2", "m3", "m4")) < 1000, (loss["node"], first)


def test_every_failsafe_transition_is_published_and_recorded(supervised_run):
    _, out, _, figures, _, run, statuses = supervised_run
    transitions = [s for s in statuses if s.why != "periodic"]
    lost = [s for s in transitions if s.mode == "hold" and "node_lost" in s.triggers.split(",")]
    assert len(lost) == len(KILLS) - 1  # each kill but the radio bridge's own (the board's timeout acts then)
    assert {(s.previous, s.mode) for s in transitions} >= {("armed", "hold"), ("hold", "zero"), ("zero", "armed")}
    assert "/v1/failsafe" in recording.entity_paths(run / "recording.rrd")
    # and in the sample log (blimp report's table), the radio bridge's own SIGKILL notwithstanding
    held = [s for s in failsafe_transitions(run) if (s.previous, s.mode) == ("armed", "hold")
            and "node_lost" in s.triggers.split(",")]
    assert len(held) == len(KILLS) - 1


def test_a_latency_spike_is_not_flown_on(supervised_run):
    _, _, _, figures, rows, run, _ = supervised_run
    (spike,) = [f for f in figures["faults_injected"] if f["kind"] == "latency"]
    assert (spike["duration"], spike["value"]) == SPIKE
    start = spike["t"]
    # no frame for `delay`: no state nor command pair for their timeouts (0.2 s), the hold, then zero
    # until frames `delay` old are refused (mocap stale) to the end of the spike
    hold, zero = hold_then_zero(failsafe_transitions(run), start, "command_stale", "estimator_stale")
    assert start + 0.2 - PERIOD <= hold.stamp <= start + 0.2 + FAILSAFE_TICK + PERIOD + 1e-6, (start, hold)
    all_zero(rows, zero.stamp + HOST_LAG, start + spike["duration"], "latency spike")
    assert any(not zero_motors(r) for r in between(rows, start + spike["duration"] + spike["value"],
                                                   start + spike["duration"] + 5.0))


def test_the_other_run_time_faults_take_effect(supervised_run):
    _, _, _, figures, rows, _, _ = supervised_run
    injected = {f["kind"]: f for f in figures["faults_injected"]}
    for kind, duration, value in RUN_TIME:
        f = injected[kind.replace("-", "_")]
        assert (f["duration"], f["value"]) == (duration, value), kind
    outage = injected["radio_outage"]  # no frame reaches the board: its link timeout zeroes the motors
    all_zero(rows, outage["t"] + LINK_TIMEOUT + 0.02, outage["t"] + outage["duration"], "radio outage")
    assert any(not zero_motors(r) for r in between(rows, outage["t"] + outage["duration"], outage["t"] + 3.0))
    v1 = figures["vehicles"]["v1"]
    assert v1["frames_corrupted_injected"] > 50 and v1["corrupted_accepted_altered"] == 0  # ~100 of 200 frames
    _, _, _, _, _, run, _ = supervised_run  # what the board refused is counted where blimp status shows it
    (sim_health,) = (run / "health").glob("sim.*.json")
    assert json.loads(sim_health.read_text())["events"]["board_refused"] >= v1["frames_corrupted_injected"] // 2
    assert v1["frames_lost_injected"] > 30  # ~60 of 200 frames: ridden through, the board keeps the last command
    outliers = injected["outliers"]  # a fifth of the poses displaced: refused by the gate, not flown on, no failsafe
    during = between(rows, outliers["t"], outliers["t"] + outliers["duration"])
    assert during and not any(zero_motors(r) for r in during)


def test_a_bridge_started_mid_run_ages_nothing_from_before_its_first_clock_sample(tmp_path):
    """A radio bridge restarted mid-run may get a command pair before its first clock sample: aged
    from t = 0 at the first tick (t = 48 s here), it would trigger command_stale and hold. It is
    not flown on: the failsafe stays armed through the first ticks and the commands that follow."""
    iso = Isolation(tmp_path)
    router = iso.router("deploy/sim.toml")
    session = iso.session("deploy/sim.toml")
    transitions: list[FailsafeStatus] = []
    motors: list[Motors] = []
    subs = [session.declare_subscriber("blimp/v1/failsafe", lambda s: transitions.append(FailsafeStatus.decode(
                s.payload.to_bytes()))),
            session.declare_subscriber("blimp/v1/motors", lambda s: motors.append(Motors.decode(s.payload.to_bytes())))]
    clock, alt, planar = (session.declare_publisher(k) for k in ("blimp/clock", "blimp/v1/cmd/altitude",
                                                                    "blimp/v1/cmd/planar"))
    bridge = subprocess.Popen([sys.executable, "-m", "apps.radio_bridge", "--config", "deploy/sim.toml", "--process",
                               "radio", *iso.sets("recording.enabled=false")], cwd=ROOT, stderr=subprocess.PIPE,
                              text=True)

    def pair(k: int, stamp: float) -> None:
        alt.put(AltitudeCommand(seq=k, stamp=stamp, state_seq=k, u_z=300.0, z_hat=3.0, z_dot_hat=0.0, d_z_hat=0.0,
                                d_z_pred=0.0, sigma_hat=1, state_age=0.0).encode())
        planar.put(PlanarCommand(seq=k, stamp=stamp, state_seq=k, mode="position", u=100.0, v_spin=20.0,
                                 d_s_hat=0.0, d_r_hat=0.0, d_psi_hat=0.0, state_age=0.0).encode())

    try:
        wait_for(lambda: any(r.ok for r in session.liveliness().get("blimp/v1/alive/radio", timeout=1.0)), 30,
                 "the radio bridge alive")
        pair(1, 47.99)  # before any clock sample
        wait_for(lambda: health(session, "radio").received.get("blimp/v1/cmd/planar", 0) == 1, 10,
                 "the early pair handled")
        # the first ticks alone (the failsafe's timer steps it), then a pair each tick; each step awaited,
        # as the simulator does (a burst could be dropped on the way: Zenoh's congestion control)
        for k in range(2, 40):
            t = 48.0 + 0.01 * (k - 2)
            clock.put(Clock(seq=k, stamp=t, step=k, dt=0.01).encode())
            if k < 10:
                wait_for(lambda: health(session, "radio").clock >= t - 1e-9, 10, f"the tick t = {t:.2f} s")
            else:
                pair(k, t)
                wait_for(lambda: any(m.state_seq == k for m in motors), 10, f"the answer to pair {k}")
    finally:
        bridge.terminate()
        _, err = bridge.communicate(timeout=10)
        for sub in subs:
            sub.undeclare()
        session.close()
        router.close()
    assert not [s for s in transitions if s.why != "periodic"], err
    answers = [m for m in motors if m.state_seq >= 10]
    assert [m.state_seq for m in answers] == list(range(10, 40))
    assert all(m.armed and m.failsafe == "" and m.commands == (40, 300, 60, 300) for m in answers), answers[:3]
    assert 1 not in [m.state_seq for m in motors]  # the early pair: no frame, not flown on
