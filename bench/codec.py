"""The codec: what decoding, validating and encoding a State costs with our hand-written checks
(blimp_core/base/messages.py) against msgspec Structs with the same limits (msgspec was asked
for; this measures what it would save before the project takes on the dependency).

    python bench/codec.py      writes results/codec.json (needs msgspec installed for its half)

The figures are compared with what one message costs on the bus (floor.json: one put and one delivered
callback, ~100-400 us of CPU on this VM) and with the messages a node handles a step.
"""

from __future__ import annotations

import math

from results_io import save, seconds_per_call

from blimp_core.base.messages import MAX_ANGLE, MAX_POSITION, MAX_RATE, MAX_SEQ, MAX_STAMP, State

SAMPLE = State(seq=123456, stamp=1234.56, pose_seq=123456, x=0.1, y=0.2, z=1.5, psi=0.3, x_dot=0.01, y_dot=0.02,
               z_dot=0.03, psi_dot=0.04, s=0.15, r=0.25, s_dot=0.01, r_dot=0.02, stale=False, age=0.0)


def msgspec_state():
    """State as a msgspec Struct: the same fields, order and limits (the schema version v first, as ours)."""
    from typing import Annotated

    import msgspec

    def real(lo, hi):
        return Annotated[float, msgspec.Meta(ge=lo, le=hi)]

    pos, rate, ang = real(-MAX_POSITION, MAX_POSITION), real(-MAX_RATE, MAX_RATE), real(-MAX_ANGLE, MAX_ANGLE)
    count = Annotated[int, msgspec.Meta(ge=0, le=MAX_SEQ)]
    fields = [("v", Annotated[int, msgspec.Meta(ge=1, le=1)]), ("seq", count), ("stamp", real(0.0, MAX_STAMP)), ("pose_seq", count), ("x", pos), ("y", pos),
              ("z", pos), ("psi", ang), ("x_dot", rate), ("y_dot", rate), ("z_dot", rate), ("psi_dot", rate),
              ("s", pos), ("r", pos), ("s_dot", rate), ("r_dot", rate), ("stale", bool), ("age", real(0.0, MAX_STAMP))]
    return msgspec.defstruct("State", fields, forbid_unknown_fields=True), msgspec


def main() -> dict:
    raw = SAMPLE.encode()
    ours = {"decode_us": 1e6 * seconds_per_call(lambda k: State.decode(raw), 20000),
            "encode_us": 1e6 * seconds_per_call(lambda k: SAMPLE.encode(), 20000)}
    result = {"name": "codec", "payload_bytes": len(raw), "ours": {k: round(v, 2) for k, v in ours.items()}}
    try:
        Struct, msgspec = msgspec_state()
    except ImportError:
        result["msgspec"] = "not installed (pip install msgspec)"
    else:
        decoder, encoder = msgspec.msgpack.Decoder(Struct), msgspec.msgpack.Encoder()
        value = decoder.decode(raw)
        same_bytes = encoder.encode(value) == raw
        # msgspec's limits take NaN (no comparison holds for it): a finite check is still ours to add
        theirs = {"decode_us": 1e6 * seconds_per_call(lambda k: math.isfinite(decoder.decode(raw).x), 20000),
                  "encode_us": 1e6 * seconds_per_call(lambda k: encoder.encode(value), 20000)}
        result["msgspec"] = {**{k: round(v, 2) for k, v in theirs.items()}, "version": msgspec.__version__,
                             "same_bytes": same_bytes}
        saved = ours["decode_us"] + ours["encode_us"] - theirs["decode_us"] - theirs["encode_us"]
        result["saved_us_per_message"] = round(saved, 2)
    result["where_the_time_goes"] = ("a message costs its sender and receiver ~100-400 us of CPU on the bus before any "
                                     "of our code (floor.json); the codec's share is the figures here")
    save(result)
    print(f"State, {len(raw)} bytes: ours decode {result['ours']['decode_us']} us, encode {result['ours']['encode_us']} "
          f"us; msgspec {result['msgspec']}")
    return result


if __name__ == "__main__":
    main()
