"""Bad input on every key the chain's nodes subscribe to (issue 8, item 4): the real processes under
the launcher, hypothesis-made malformed samples on each input; nothing crashes, nothing is passed
on, every sample is counted by every node that subscribes to it."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
from collections import Counter

import msgpack
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from blimp_core import messages as m
from conftest import ROOT, Isolation, wait_for

pytestmark = pytest.mark.timeout(300)

# key -> (schema, the nodes that subscribe to it)
INPUTS = {
    "blimp/v1/sim/mocap": (m.Pose, ["mocap"]),
    "blimp/v1/pose": (m.Pose, ["estimator"]),
    "blimp/v1/state": (m.State, ["sequencer", "altitude", "planar", "radio"]),
    "blimp/v1/setpoint": (m.Setpoint, ["altitude", "planar"]),
    "blimp/v1/mission/command": (m.MissionCommand, ["sequencer", "radio"]),
    "blimp/v1/failsafe": (m.FailsafeStatus, ["altitude", "planar"]),
    "blimp/v1/cmd/altitude": (m.AltitudeCommand, ["radio"]),
    "blimp/v1/cmd/planar": (m.PlanarCommand, ["radio"]),
}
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


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    """The chain without a simulator, on wall time: nothing moves unless a valid input comes."""
    tmp = tmp_path_factory.mktemp("fuzz")
    iso = Isolation(tmp)
    config = tmp / "chain.toml"
    text = (ROOT / "deploy/sim.toml").read_text()
    config.write_text(re.sub(r"\[processes\.sim\].*?(?=\[processes\.)", "", text, flags=re.S))
    launcher = subprocess.Popen([sys.executable, "-m", "apps.cli", "launch", str(config), "--out", str(tmp / "run"),
                                 *iso.sets('time.mode="wall"', "recording.enabled=false")],
                                cwd=ROOT, stdout=open(tmp / "launcher.out", "w"), stderr=subprocess.STDOUT)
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


def health(session, node: str) -> m.Health:
    replies = list(session.get(f"blimp/v1/health/{node}", timeout=2.0))
    return m.Health.decode(next(r.ok.payload.to_bytes() for r in replies if r.ok))


def test_every_malformed_sample_was_counted_and_none_passed_on(stack):
    assert sum(sent.values()) > 300
    session = stack["session"]
    for key, (_, nodes) in INPUTS.items():
        for node in nodes:
            wait_for(lambda: health(session, node).rejected.get(key, 0) == sent[key], 20,
                     f"{node} counting the {sent[key]} bad samples on {key}")
    threading.Event().wait(0.5)
    assert sum(stack["seen"].values()) == 0, stack["seen"]  # no output came from bad input
    assert {f"blimp/v1/alive/{n}" for n in NODES} <= stack["alive"]  # nothing crashed
    assert stack["launcher"].poll() is None
    assert {node: health(session, node).pid for node in NODES} == stack["pids"]  # and none was restarted
