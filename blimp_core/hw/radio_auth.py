"""The radio link's authentication (version 2 of the payload; firmware/PROTOCOL.md has every byte):
SipHash-2-4 MACs under the radio key, the PROBE / CHALLENGE / HELLO / SESSION handshake, and the
authenticated motor command (a session tag and a counter the board holds against replay)."""

from __future__ import annotations

import struct
from dataclasses import dataclass

from blimp_core.hw.radio import FLAG_ARMED, FLAG_ESTOP, FrameError, MAGIC
from blimp_core.hw.siphash import mac

AUTH_VERSION = 2
PROBE_MAGIC, CHALLENGE_MAGIC, HELLO_MAGIC, SESSION_MAGIC = 0x50, 0x43, 0x48, 0x53  # 'P', 'C', 'H', 'S'
AUTH_COMMAND = struct.Struct(">BBIIIB4h")  # 'B' | 2 | session tag | counter | seq | flags | M1..M4 (23 bytes)


def probe() -> bytes:
    """'P' | 2: the host asks the board for its challenge (anyone may: it changes nothing)."""
    return bytes((PROBE_MAGIC, AUTH_VERSION))


def parse_challenge(key: bytes, rf: bytes) -> bytes:
    """The board's challenge (8 bytes) from 'C' | 2 | challenge | MAC (FrameError when it is not one)."""
    if len(rf) != 18 or rf[0] != CHALLENGE_MAGIC or rf[1] != AUTH_VERSION:
        raise FrameError(f"challenge: not a challenge ({len(rf)} bytes)")
    if mac(key, rf[:10]) != rf[10:]:
        raise FrameError("challenge: MAC does not verify (another key?)")
    return bytes(rf[2:10])


def hello(key: bytes, challenge: bytes, nonce: bytes) -> bytes:
    """The host's session request: 'H' | 2 | the board's challenge | nonce (fresh) | MAC."""
    body = bytes((HELLO_MAGIC, AUTH_VERSION)) + challenge + nonce
    return body + mac(key, body)


def parse_session(key: bytes, rf: bytes, nonce: bytes) -> int:
    """The session id from the board's confirmation of our HELLO with `nonce` (FrameError otherwise)."""
    if len(rf) != 26 or rf[0] != SESSION_MAGIC or rf[1] != AUTH_VERSION:
        raise FrameError(f"session: not a session confirmation ({len(rf)} bytes)")
    if mac(key, rf[:18]) != rf[18:]:
        raise FrameError("session: MAC does not verify (another key?)")
    if rf[10:18] != nonce:
        raise FrameError("session: the confirmation of another HELLO")
    return int.from_bytes(rf[2:10], "big")


@dataclass(frozen=True)
class AuthCommand:
    """A command of a session: 'B' | 2 | session tag (its low 32 bits) | counter | seq | flags | M1..M4 |
    MAC over those 23 bytes followed by the whole 64-bit session (big-endian)."""

    session: int
    counter: int
    seq: int
    armed: bool
    estop: bool
    motors: tuple[int, int, int, int]

    def encode(self, key: bytes) -> bytes:
        if not (0 <= self.counter < 2**32 and 0 <= self.seq < 2**32):
            raise ValueError(f"counter {self.counter} / seq {self.seq} do not fit in u32")
        flags = (FLAG_ARMED if self.armed else 0) | (FLAG_ESTOP if self.estop else 0)
        body = AUTH_COMMAND.pack(MAGIC, AUTH_VERSION, self.session & 0xFFFFFFFF, self.counter, self.seq, flags,
                                 *self.motors)
        return body + mac(key, body + self.session.to_bytes(8, "big"))

    @staticmethod
    def seq_of(rf: bytes) -> int | None:
        """The seq of an authenticated command's bytes (unverified: for matching answers to steps)."""
        if len(rf) == 31 and rf[0] == MAGIC and rf[1] == AUTH_VERSION:
            return int.from_bytes(rf[10:14], "big")
        return None


class HostSession:
    """The host's side of a session with one board: PROBE, the board's CHALLENGE, HELLO for it, the board's
    SESSION, then each command with a counter that only grows (a new session before it could wrap).
    `answer(rf)` takes whatever the board sent and returns the next frame to send (or None)."""

    REKEY_AT = 2**31  # commands in one session before a new one is asked for

    def __init__(self, key: bytes):
        if len(key) != 16:
            raise ValueError(f"the radio key has {len(key)} bytes, SipHash-2-4 takes 16")
        self.key = key
        self.session: int | None = None
        self.counter = 0
        self.nonce = b""
        self.probing = False
        self.sessions = 0
        self.unanswered = 0  # our PROBEs whose CHALLENGE has not come

    def start(self) -> bytes:
        """Begin a (new) session: the probe to send."""
        self.nonce, self.probing = b"", True
        self.unanswered = min(self.unanswered + 1, 16)
        return probe()

    def answer(self, rf: bytes) -> bytes | None:
        """The board's CHALLENGE (answered by our HELLO) or SESSION (the session starts: None); FrameError
        for anything else or anything that does not verify."""
        if rf[:1] == bytes((CHALLENGE_MAGIC,)):
            import os

            challenge = parse_challenge(self.key, rf)  # the board's (its MAC): a forgery stops here
            asked, self.unanswered = self.unanswered > 0, max(0, self.unanswered - 1)
            if not self.probing:
                if asked:  # the answer to a PROBE of ours sent again while the first answer was on its way:
                    return None  # the first one is answered already (acting on it again would re-key)
                raise FrameError("challenge: none asked for")  # someone else's PROBE, or a replay
            self.probing = False
            self.nonce = os.urandom(8)
            return hello(self.key, challenge, self.nonce)
        if not self.nonce:
            raise FrameError("session: a confirmation when no HELLO is out")
        self.session = parse_session(self.key, rf, self.nonce)
        self.counter, self.nonce = 0, b""
        self.sessions += 1
        return None

    @property
    def ready(self) -> bool:
        return self.session is not None and self.counter < self.REKEY_AT

    def command(self, seq: int, armed: bool, estop: bool, motors: tuple) -> bytes:
        if not self.ready:
            raise RuntimeError("no session with the board yet (start() first)")
        self.counter += 1
        return AuthCommand(self.session, self.counter, seq, armed, estop, tuple(motors)).encode(self.key)
