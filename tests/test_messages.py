"""Message schemas: round trips, and that nothing but a valid sample or DecodeError comes out."""

from __future__ import annotations

import math

import msgpack
import pytest
from conftest import examples
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from blimp_core.base import messages as m


def kind_strategy(kind: m.Kind) -> st.SearchStrategy:
    if isinstance(kind, m.Real):
        return st.floats(kind.lo, kind.hi, allow_nan=False, allow_infinity=False)
    if isinstance(kind, m.Int):
        return st.integers(kind.lo, kind.hi)
    if isinstance(kind, m.Flag):
        return st.booleans()
    if isinstance(kind, m.Text):
        return st.sampled_from(kind.choices) if kind.choices else st.text(max_size=min(kind.max_len, 40))
    if isinstance(kind, m.Array):
        return st.lists(kind_strategy(kind.item), min_size=kind.length, max_size=kind.length).map(tuple)
    if isinstance(kind, m.Counts):
        return st.dictionaries(st.text(max_size=30), st.integers(0, m.MAX_SEQ), max_size=6)
    if isinstance(kind, m.Maybe):
        return st.none() | kind_strategy(kind.inner)
    raise AssertionError(f"no strategy for {kind}")


@st.composite
def valid_sample(draw, schema: type[m.Sample]) -> m.Sample:
    values = {name: draw(kind_strategy(kind)) for name, kind in m.kinds(schema).items()}
    if schema is m.Pose:  # a unit quaternion
        q = [draw(st.floats(-1, 1)) for _ in range(4)]
        norm = math.sqrt(sum(c * c for c in q))
        q = [c / norm for c in q] if norm > 1e-3 else [0.0, 0.0, 0.0, 1.0]
        values.update(qx=q[0], qy=q[1], qz=q[2], qw=q[3])
    if schema is m.MissionCommand:
        if values["command"] == "goto" and values["target"] is None:
            values["target"] = (0.0, 0.0, 1.0)
        if values["command"] == "load" and values["mission"] is None:
            values["mission"] = "[mission]"
    if schema is m.Setpoint:  # flat with mode exact, and only then
        if values["mode"] == "exact" and values["flat"] is None:
            values["flat"] = (0.0,) * m.FLAT_LENGTH
        elif values["mode"] != "exact":
            values["flat"] = None
    return schema(**values)


any_value = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**64) + 1, 2**64 - 1) | st.floats() | st.text(max_size=20)
    | st.binary(max_size=20),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=5),
    max_leaves=10,
)

SCHEMAS = list(m.ALL_SCHEMAS)


@pytest.mark.parametrize("schema", SCHEMAS, ids=lambda s: s.__name__)
@given(data=st.data())
@settings(max_examples=examples(60), suppress_health_check=[HealthCheck.too_slow])
def test_round_trip(schema, data):
    sample = data.draw(valid_sample(schema))
    decoded = schema.decode(sample.encode())
    assert decoded == schema.decode(decoded.encode())
    for f in m.kinds(schema):
        a, b = getattr(sample, f), getattr(decoded, f)
        assert a == b or (isinstance(a, float) and a == pytest.approx(b)), f


@pytest.mark.parametrize("schema", SCHEMAS, ids=lambda s: s.__name__)
@given(payload=st.binary(max_size=200))
@settings(max_examples=examples(150))
def test_arbitrary_bytes_give_sample_or_decode_error(schema, payload):
    try:
        sample = schema.decode(payload)
    except m.DecodeError as err:
        assert err.field and err.reason
    else:
        assert isinstance(sample, schema)


@pytest.mark.parametrize("schema", SCHEMAS, ids=lambda s: s.__name__)
@given(data=st.data())
@settings(max_examples=examples(100), suppress_health_check=[HealthCheck.too_slow])
def test_arbitrary_maps_give_sample_or_decode_error(schema, data):
    names = ["v", *m.kinds(schema)]
    obj = data.draw(st.dictionaries(st.sampled_from(names) | st.text(max_size=6), any_value, max_size=12))
    _decodes_or_names_field(schema, obj)


@pytest.mark.parametrize("schema", SCHEMAS, ids=lambda s: s.__name__)
@given(data=st.data())
@settings(max_examples=examples(150), suppress_health_check=[HealthCheck.too_slow])
def test_one_corrupted_field_is_named(schema, data):
    good = data.draw(valid_sample(schema)).to_map()
    name = data.draw(st.sampled_from(sorted(good)))
    if data.draw(st.booleans()):
        del good[name]
    else:
        good[name] = data.draw(any_value)
    _decodes_or_names_field(schema, good)


def _decodes_or_names_field(schema, obj):
    try:
        payload = msgpack.packb(obj, use_bin_type=True)
    except (TypeError, ValueError, OverflowError):
        return  # not representable in msgpack at all
    try:
        sample = schema.decode(payload)
    except m.DecodeError as err:
        assert str(err).startswith(f"{schema.__name__}.{err.field}: ")
    else:
        assert isinstance(sample, schema)
        assert schema.decode(sample.encode()) == sample


def _pose(**changes) -> dict:
    base = m.Pose(seq=3, stamp=1.25, x=0.6, y=-0.5, z=3.0, qx=0.0, qy=0.0, qz=0.0, qw=1.0, valid=True).to_map()
    base.update(changes)
    return base


@pytest.mark.parametrize("obj, field, reason", [
    (_pose(x=float("nan")), "x", "finite"),
    (_pose(z=float("inf")), "z", "finite"),
    (_pose(y="1.0"), "y", "expected a number"),
    (_pose(valid=1), "valid", "true/false"),
    (_pose(seq=-1), "seq", "outside"),
    (_pose(x=5000.0), "x", "outside"),
    (_pose(v=7), "v", "unknown schema version 7"),
    (_pose(qw=0.5), "qw", "quaternion"),
    (_pose(extra=1), "extra", "unexpected field"),
    ({k: v for k, v in _pose().items() if k != "stamp"}, "stamp", "missing"),
    ({k: v for k, v in _pose().items() if k != "v"}, "v", "missing"),
    ([1, 2, 3], "payload", "expected a map"),
])
def test_decode_errors_name_field_and_reason(obj, field, reason):
    with pytest.raises(m.DecodeError) as info:
        m.Pose.decode(msgpack.packb(obj))
    assert info.value.field == field
    assert reason in info.value.reason
    assert str(info.value).startswith(f"Pose.{field}: ")


def test_truncated_and_non_bytes_payloads():
    payload = m.Clock(seq=1, stamp=0.01, step=1, dt=0.01).encode()
    for cut in range(len(payload)):
        with pytest.raises(m.DecodeError) as info:
            m.Clock.decode(payload[:cut])
        assert info.value.field in ("payload", "seq", "stamp", "step", "dt", "v")
    with pytest.raises(m.DecodeError, match="expected bytes"):
        m.Clock.decode("not bytes")
    with pytest.raises(m.DecodeError, match="bytes is more than"):
        m.Clock.decode(b"\x00" * (m.MAX_PAYLOAD + 1))


def test_encode_refuses_invalid_samples():
    with pytest.raises(ValueError, match=r"Pose\.x: must be finite"):
        m.Pose(seq=0, stamp=0.0, x=float("nan"), y=0, z=0, qx=0, qy=0, qz=0, qw=1, valid=True).encode()
    with pytest.raises(ValueError, match=r"Motors\.commands: item 2: 1001 outside"):
        m.Motors(seq=0, stamp=0.0, state_seq=0, commands=(0, 0, 1001, 0), armed=True, failsafe="").encode()
    with pytest.raises(ValueError, match=r"MissionCommand\.target: goto needs a target"):
        m.MissionCommand(seq=0, stamp=0.0, command="goto").encode()


def test_every_key_of_the_design_has_a_schema():
    from blimp_core.base import topics

    expected = {"pose", "state", "setpoint", "cmd/altitude", "cmd/planar", "motors", "radio/status",
                "mission/status", "mission/command", "sim/mocap", "sim/truth", "health"}
    assert expected <= set(topics.TOPICS)
    assert topics.schema("health/estimator") is m.Health and topics.schema("radio/frame") is topics.RAW
    with pytest.raises(KeyError, match="no topic 'pose/x'"):
        topics.schema("pose/x")
    assert set(topics.TOPICS.values()) - {topics.RAW} <= set(m.ALL_SCHEMAS)
    assert {s.__name__ for s in m.ALL_SCHEMAS} >= {"Pose", "State", "Setpoint", "AltitudeCommand", "PlanarCommand",
                                                   "Motors", "RadioStatus", "MissionStatus", "MissionCommand",
                                                   "Health", "Clock", "Truth"}
