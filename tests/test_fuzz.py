"""Bad input on every key the chain's nodes subscribe to: the real processes under
the launcher, hypothesis-made malformed samples on each input; nothing crashes, nothing is passed
on, every sample is counted by every node that subscribes to it. The same for the simulator's own
inputs (radio frames, faults, mission and radio status): counted, and no bad frame turns a motor."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
from collections import Counter
from pathlib import Path

import msgpack
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from blimp_core.base import messages as m
from conftest import ROOT, Isolation, ask, health, wait_for

pytestmark = pytest.mark.timeout(300)

# key -> (schema, the nodes that subscribe to it)
INPUTS = {
    "blimp/v1/sim/mocap": (m.Pose, ["mocap"]),
    "blimp/v1/pose": (m.Pose, ["estimator"]),
    "blimp/v1/state": (m.State, ["sequencer", "altitude", "planar", "radio"]),
    "blimp/v1/setpoint": (m.Setpoint, ["altitude", "planar"]),
    "blimp/v1/failsafe": (m.FailsafeStatus, ["altitude", "planar"]),
    "blimp/v1/cmd/altitude": (m.AltitudeCommand, ["radio"]),
    "blimp/v1/cmd/planar": (m.PlanarCommand, ["radio"]),
    "blimp/v1/battery": (m.Battery, ["sequencer"]),
}
# requests (queries carrying a sample) -> (schema, the nodes that answer them)
REQUESTS = {"blimp/v1/mission/command": (m.MissionCommand, ["sequencer", "radio"])}
# what the nodes publish (a valid sample there is a node's output: the test's own garbage never decodes)
OUTPUTS = {"pose": m.Pose, "state": m.State, "setpoint": m.Setpoint, "cmd/altitude": m.AltitudeCommand,
           "cmd/planar": m.PlanarCommand, "motors": m.Motors, "radio/frame": None, "mission/status": m.MissionStatus}
NODES = ["mocap", "estimator", "sequencer", "altitude", "planar", "radio"]
VALID = {
    m.Pose: m.Pose(seq=1, stamp=1.0, x=0.0, y=0.0, z=1.0, qx=0.0, qy=0.0, qz=0.0, qw=1.0, valid=True),
    m.State: m.State(seq=1, stamp=1.0, pose_seq=1, x=0.0, y=0.0, z=1.0, psi=0.0, x_dot=0.0, y_dot=0.0, z_dot=0.0,
                     psi_dot=0.0, s=0.05, r=0.0, s_dot=0.0, r_dot=0.0, stale=False, age=0.0),
    m.Setpoint: m.Setpoint(seq=1, stamp=1.0, state_seq=1, mode="position", s=0.0, r=0.0, z=1.0, psi=0.0, s_dot=0.0,
                           r_dot=0.0, z_dot=0.0, s_ddot=0.0, r_ddot=0.0, z_ddot=0.0),
    m.MissionCommand: None,
    m.Battery: m.Battery(seq=1, stamp=1.0, voltage=7.4, filtered=7.4, per_cell=3.7, cells=2, level="ok", since=-1.0),
    m.FailsafeStatus: m.FailsafeStatus(seq=1, stamp=1.0, mode="armed", previous="armed", triggers="", why=""),
    m.AltitudeCommand: m.AltitudeCommand(seq=1, stamp=1.0, state_seq=1, u_z=10.0, z_hat=1.0, z_dot_hat=0.0, d_z_hat=0.0,
                                         d_z_pred=0.0, sigma_hat=1, state_age=0.0),
    m.PlanarCommand: m.PlanarCommand(seq=1, stamp=1.0, state_seq=1, mode="position", u=0.0, v_spin=0.0, d_s_hat=0.0,
                                     d_r_hat=0.0, d_psi_hat=0.0, state_age=0.0),
}
BAD_VALUES = [float("nan"), float("inf"), -1e300, None, "text", b"\x00", [1, 2], {"a": 1}, 2**64 - 1, -2**63, -1, True]
sent: Counter = Counter()  # malformed samples put on each key


def malformed(schema):
    """Payloads that are not a valid `schema` sample: noise, other msgpack, one field spoiled."""
    noise = st.binary(max_size=200)
    other = st.recursive(st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats() | st.text(max_size=10),
                         lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                                     max_size=4),
                         max_leaves=10).map(msgpack.packb)
    strategies = [noise, other]
    valid = VALID.get(schema)
    if valid is not None:
        fields = sorted(valid.to_map())
        strategies.append(st.tuples(st.sampled_from(fields), st.sampled_from(BAD_VALUES)).map(
            lambda fv: msgpack.packb({**valid.to_map(), fv[0]: fv[1]})))
        strategies.append(st.sampled_from(fields).map(
            lambda f: msgpack.packb({k: v for k, v in valid.to_map().items() if k != f})))
    return st.one_of(strategies)


def is_valid(schema, payload: bytes) -> bool:
    try:
        schema.decode(payload)
        return True
    except m.DecodeError:
        return False


def without_processes(config: Path, *names: str) -> Path:
    """deploy/sim.toml without the [processes.<name>] sections named, written to `config`."""
    text = (ROOT / "deploy/sim.toml").read_text()
    config.write_text(re.sub(rf"^\[processes\.({'|'.join(names)})\]$.*?(?=^\[|\Z)", "", text, flags=re.S | re.M))
    return config


def launch(config, iso: Isolation, *sets: str) -> subprocess.Popen:
    """`blimp launch` of a cut-down deployment, into iso.tmp/run, its output in iso.tmp/launcher.out."""
    return subprocess.Popen([sys.executable, "-m", "apps.cli.main", "launch", str(config), "--out", str(iso.tmp / "run"),
                             *iso.sets(*sets)], cwd=ROOT, stdout=open(iso.tmp / "launcher.out", "w"),
                            stderr=subprocess.STDOUT)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    """The chain without a simulator, on wall time: nothing moves unless a valid input comes."""
    tmp = tmp_path_factory.mktemp("fuzz")
    iso = Isolation(tmp)
    config = without_processes(tmp / "chain.toml", "sim")
    launcher = launch(config, iso, 'time.mode="wall"', "recording.enabled=false")
    session = iso.session("deploy/sim.toml")
    seen: Counter = Counter()
    lock = threading.Lock()

    def counter(schema):
        def on_output(sample):
            if schema is None or is_valid(schema, sample.payload.to_bytes()):
                with lock:
                    seen[str(sample.key_expr)] += 1
        return on_output

    subs = [session.declare_subscriber(f"blimp/v1/{k}", counter(schema)) for k, schema in OUTPUTS.items()]
    alive: set = set()
    tokens = session.liveliness().declare_subscriber(
        "blimp/*/alive/*", lambda s: alive.add(str(s.key_expr)) if s.kind == zenoh.SampleKind.PUT
        else alive.discard(str(s.key_expr)), history=True)
    wait_for(lambda: {f"blimp/v1/alive/{n}" for n in NODES} <= alive, 60, "the six nodes alive")
    pubs = {key: session.declare_publisher(key) for key in INPUTS}
    pids = {node: health(session, node).pid for node in NODES}
    yield {"session": session, "pubs": pubs, "seen": seen, "alive": alive, "launcher": launcher, "pids": pids}
    del subs, tokens
    session.close()
    launcher.terminate()
    launcher.wait(60)


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_malformed_samples_on_every_input(stack, data):
    for key, (schema, _) in INPUTS.items():
        payload = data.draw(malformed(schema), label=key)
        if is_valid(schema, payload):
            continue  # a well-formed sample by chance is not bad input
        stack["pubs"][key].put(payload)
        sent[key] += 1
    for key, (schema, nodes) in REQUESTS.items():
        payload = data.draw(malformed(schema), label=key)
        if is_valid(schema, payload):
            continue
        refused(stack["session"], key, payload, schema, len(nodes))
        sent[key] += 1


def refused(session: zenoh.Session, key: str, payload: bytes, schema, answering: int) -> None:
    """A malformed request is refused by every node that answers it, each naming what was wrong."""
    answers = ask(session, payload, key, timeout=10.0)
    assert len(answers) == answering, answers
    for answer in answers:
        assert not answer.accepted and answer.text.startswith(f"refused: {schema.__name__}."), answer


def test_every_malformed_sample_was_counted_and_none_passed_on(stack):
    assert sum(sent.values()) > 300
    session = stack["session"]
    for key, (_, nodes) in {**INPUTS, **REQUESTS}.items():
        for node in nodes:
            wait_for(lambda: health(session, node).rejected.get(key, 0) == sent[key], 20,
                     f"{node} counting the {sent[key]} bad samples on {key}")
    threading.Event().wait(0.5)
    assert sum(stack["seen"].values()) == 0, stack["seen"]  # no output came from bad input
    assert {f"blimp/v1/alive/{n}" for n in NODES} <= stack["alive"]  # nothing crashed
    assert stack["launcher"].poll() is None
    assert {node: health(session, node).pid for node in NODES} == stack["pids"]  # and none was restarted


# ---------------------------------------------------------------- the simulator's own inputs

SIM_INPUTS = {  # key -> schema (None: raw radio frames, which the board's firmware emulator checks)
    "blimp/v1/radio/frame": None,
    "blimp/v1/mission/status": m.MissionStatus,
    "blimp/v1/radio/status": m.RadioStatus,
}
SIM_FAULTS = "blimp/v1/sim/fault"  # a request (blimp fault), answered by the simulator
VALID.update({
    m.FaultCommand: m.FaultCommand(seq=1, stamp=1.0, kind="radio_outage", duration=1.0, value=0.0),
    m.MissionStatus: m.MissionStatus(seq=1, stamp=1.0, state="done", waypoint=-1, waypoints=1, target=(0.0, 0.0, 1.0),
                                     distance=0.0, completed=True, message="", flying="mission", triggers=""),
    m.RadioStatus: m.RadioStatus(seq=1, stamp=1.0, link_up=True, sent=1, acked=1, failed=0, rejected=0),
})
sim_sent: Counter = Counter()


def bad_frames():
    """Radio frames that must not drive the motors: noise; an armed full-thrust frame with one byte
    changed; its payload spoiled (magic, version, flags, length) under a correct CRC and checksum."""
    from blimp_core.hw import radio

    good = radio.MotorPayload(seq=5, armed=True, estop=False, motors=(900, 900, 900, 900))
    frame = radio.motor_frame(good)
    flipped = st.tuples(st.integers(0, len(frame) - 1), st.integers(1, 255)).map(
        lambda ix: frame[:ix[0]] + bytes((frame[ix[0]] ^ ix[1],)) + frame[ix[0] + 1:])

    def rewrapped(spoil):
        magic, version, flags, extra = spoil
        body = radio.PAYLOAD.pack(magic, version, 5, flags, 900, 900, 900, 900) + extra
        return radio.transmit_request(body + radio.crc16_ccitt(body).to_bytes(2, "big"))

    spoiled = st.one_of(
        st.tuples(st.integers(0, 255).filter(lambda b: b != radio.MAGIC), st.just(1), st.just(1), st.just(b"")),
        st.tuples(st.just(radio.MAGIC), st.integers(0, 255).filter(lambda b: b != 1), st.just(1), st.just(b"")),
        st.tuples(st.just(radio.MAGIC), st.just(1), st.integers(4, 255), st.just(b"")),
        st.tuples(st.just(radio.MAGIC), st.just(1), st.just(1), st.binary(min_size=1, max_size=4)),
    ).map(rewrapped)
    return st.one_of(st.binary(max_size=64), flipped, spoiled)


@pytest.fixture(scope="module")
def simulator(tmp_path_factory):
    """The simulator alone (no chain answers it: each step waits step_timeout, then flies no frame)."""
    tmp = tmp_path_factory.mktemp("fuzz-sim")
    iso = Isolation(tmp)
    config = without_processes(tmp / "sim-only.toml", "mocap", "estimator", "sequencer", "altitude", "planar", "radio")
    launcher = launch(config, iso, "sim.step_timeout=0.02", "recording.enabled=false")
    session = iso.session("deploy/sim.toml")
    wait_for(lambda: any(r.ok for r in session.get("blimp/v1/health/sim", timeout=1.0)), 60, "the simulator alive")
    pubs = {key: session.declare_publisher(key) for key in SIM_INPUTS}
    yield {"session": session, "pubs": pubs, "launcher": launcher, "pid": health(session, "sim").pid,
           "run": tmp / "run"}
    session.close()
    if launcher.poll() is None:
        launcher.terminate()
        launcher.wait(60)


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_malformed_samples_and_frames_on_the_simulators_inputs(simulator, data):
    for key, schema in SIM_INPUTS.items():
        payload = data.draw(bad_frames() if schema is None else malformed(schema), label=key)
        if schema is not None and is_valid(schema, payload):
            continue
        simulator["pubs"][key].put(payload)
        sim_sent[key] += 1
    payload = data.draw(malformed(m.FaultCommand), label=SIM_FAULTS)
    if not is_valid(m.FaultCommand, payload):
        refused(simulator["session"], SIM_FAULTS, payload, m.FaultCommand, 1)
        sim_sent[SIM_FAULTS] += 1


def test_the_simulator_counted_every_bad_input_and_flew_none(simulator):
    import csv
    import json

    session = simulator["session"]
    assert sim_sent["blimp/v1/radio/frame"] >= 50 and sum(sim_sent.values()) > 150
    for key, schema in {**SIM_INPUTS, SIM_FAULTS: m.FaultCommand}.items():
        if schema is not None:
            wait_for(lambda: health(session, "sim").rejected.get(key, 0) == sim_sent[key], 20,
                     f"the simulator counting the {sim_sent[key]} bad samples on {key}")
    wait_for(lambda: health(session, "sim").events.get("v1_frames_rejected", 0) == sim_sent["blimp/v1/radio/frame"],
             20, "the board's firmware refusing every bad frame")
    assert health(session, "sim").pid == simulator["pid"]  # nothing crashed or restarted it
    simulator["launcher"].terminate()
    assert simulator["launcher"].wait(60) == 0
    figures = json.loads((simulator["run"] / "sim.json").read_text())["vehicles"]["v1"]
    # every frame reached the board's firmware and was refused there, none taken; no motor ever turned
    assert figures["frames_accepted"] == 0 and figures["frames_rejected"] == sim_sent["blimp/v1/radio/frame"]
    with open(simulator["run"] / "truth.csv") as f:
        rows = list(csv.reader(f))[1:]
    assert len(rows) >= 3 and all(row[5:] == ["0.0"] * 4 for row in rows)
