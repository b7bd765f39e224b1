"""The failsafe state machine (blimp_core/gnc/failsafe.py): every trigger, the hold, the bound, the latch,
estop and re-arm, and a property: whatever happens, the motors are zero no later than the bound."""

from __future__ import annotations

import pytest
from conftest import examples
from hypothesis import given, settings
from hypothesis import strategies as st

from blimp_core.gnc.failsafe import TRIGGERS, Failsafe, FailsafeConfig

DT = 0.01


def flying(config: FailsafeConfig = FailsafeConfig(), until: float = 1.0) -> Failsafe:
    fs = Failsafe(config)
    t = 0.0
    while t < until:
        fs.on_command(t, 0.0)
        assert fs.step(t) == "armed"
        t += DT
    return fs


def run(fs: Failsafe, start: float, stop: float, fresh: bool = True, pose_age=lambda t: 0.0) -> list[tuple]:
    """Step from start to stop; commands keep coming when fresh. Returns (t, mode) per step."""
    out, t = [], start
    while t < stop - 1e-9:
        if fresh:
            fs.on_command(t, pose_age(t))
        out.append((round(t, 6), fs.step(t)))
        t += DT
    return out


def first(modes, wanted):
    return next(t for t, m in modes if m == wanted)


def test_commands_stop_hold_then_zero_within_the_bound():
    fs = flying()
    modes = run(fs, 1.0, 2.0, fresh=False)
    c = fs.config
    assert first(modes, "hold") == pytest.approx(0.99 + c.command_timeout + DT, abs=DT)
    assert first(modes, "zero") - 0.99 <= fs.bound("command_stale") + DT
    assert [tr.after for tr in fs.transitions] == ["hold", "zero"]
    assert fs.transitions[0].triggers == ("estimator_stale", "command_stale")


def test_a_gap_shorter_than_the_hold_is_ridden_through():
    fs = flying()
    run(fs, 1.0, 1.25, fresh=False)  # 0.25 s without commands: past the timeout, within the hold
    assert fs.mode == "hold"
    modes = run(fs, 1.25, 1.5)
    assert modes[0][1] == "armed" and fs.transitions[-1].why == "cleared within the hold"


def test_mocap_stale_from_the_age_of_the_pose_behind_the_commands():
    fs = flying()
    modes = run(fs, 1.0, 3.0, pose_age=lambda t: max(0.0, t - 1.0) if t < 2.0 else 0.0)  # 1 s of coasting
    onset_to_zero = first(modes, "zero") - 1.0
    assert fs.config.mocap_timeout < onset_to_zero <= fs.bound("mocap_stale") + DT
    assert modes[-1][1] == "armed"  # latch off: resumes when the pose is fresh again
    assert "mocap_stale" in fs.transitions[0].triggers


def test_latch_holds_zero_until_the_operator_rearms():
    fs = flying(FailsafeConfig(latch=True))
    fs.on_link(False)
    assert run(fs, 1.0, 1.2)[-1][1] == "zero"
    fs.on_link(True)
    assert run(fs, 1.2, 2.0)[-1][1] == "latched"  # cleared, but latched
    fs.on_link(False)
    fs.arm()  # refused while a trigger is active
    assert fs.step(2.0) == "latched"
    fs.on_link(True)
    fs.arm()
    assert fs.step(2.01) == "armed"


def test_estop_zeroes_at_once_and_latches_even_without_latch():
    fs = flying()
    fs.estop()
    assert fs.step(1.0) == "latched"
    assert run(fs, 1.0, 2.0)[-1][1] == "latched"
    fs.arm()
    assert fs.step(2.0) == "armed"
    assert fs.bound("estop") == 0.0


def test_a_lost_node_holds_then_zeroes_and_its_return_resumes():
    fs = flying()
    fs.on_node("estimator", False)
    modes = run(fs, 1.0, 1.5)
    assert first(modes, "zero") - 1.0 <= fs.bound("node_lost") + 1e-9
    fs.on_node("estimator", True)
    assert run(fs, 1.5, 1.6)[-1][1] == "armed"


def test_no_hold_time_zeroes_at_once():
    fs = flying(FailsafeConfig(hold_time=0.0))
    fs.on_link(False)
    assert fs.step(1.0) == "zero"


@settings(max_examples=examples(200))
@given(events=st.lists(st.tuples(st.sampled_from(["stop", "go", "age", "young", "link", "unlink", "lose", "back",
                                                  "estop", "arm"]), st.integers(1, 60)), max_size=12),
       latch=st.booleans())
def test_the_motors_are_zero_no_later_than_the_bound(events, latch):
    """Any sequence of faults: at every step where a trigger has been active for hold_time (estop: at
    once), the mode is zero or latched; the machine is armed only when no trigger is active."""
    fs = Failsafe(FailsafeConfig(latch=latch))
    t, fresh, age = 0.0, True, 0.0
    onset: dict[str, float] = {}
    for what, steps in events:
        fresh = {"stop": False, "go": True}.get(what, fresh)
        age = {"age": 1.0, "young": 0.0}.get(what, age)
        {"link": lambda: fs.on_link(True), "unlink": lambda: fs.on_link(False),
         "lose": lambda: fs.on_node("planar", False), "back": lambda: fs.on_node("planar", True),
         "estop": fs.estop, "arm": fs.arm}.get(what, lambda: None)()
        for _ in range(steps):
            if fresh:
                fs.on_command(t, age)
            mode = fs.step(t)
            active = fs.triggers(t)
            for trig in TRIGGERS:
                if trig in active:
                    onset.setdefault(trig, t)
                else:
                    onset.pop(trig, None)
            if mode == "armed":
                assert not active
            for trig, since in onset.items():  # active since `since` (its threshold already passed)
                if trig == "estop" or t - since >= fs.config.hold_time + DT / 2:
                    assert mode in ("zero", "latched"), (trig, since, t, mode)
            t += DT
