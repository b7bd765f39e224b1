"""The authenticated radio link (firmware/PROTOCOL.md 3.2), against the board's C core: SipHash-2-4
checked against the reference implementation (the `siphash24` package) and the published vector; a
session opened by PROBE, CHALLENGE, HELLO, SESSION; forged, replayed, out-of-session, another key's,
seq 2^32-1, replayed HELLOs and the old one-frame lock-out: none turns a motor or locks the real
controller out."""

from __future__ import annotations

import os

import pytest
from conftest import examples
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from siphash24 import siphash24 as reference_siphash

from apps.cli.inprocess import run_flight
from blimp_core.hw import radio, radio_auth, siphash
from blimp_core.hw.board import Board, siphash24
from blimp_core.hw.radio import MotorPayload
from blimp_core.hw.radio_auth import AuthCommand, HostSession
from blimp_core.hw.xbee_link import HOST16, HOST64, receive_frame

KEY = bytes.fromhex("3f1a9c0d5e7b2846a1c3e5f7092b4d6e")


def uart(rf: bytes) -> bytes:
    """What the blimp's XBee hands the board for RF data from the host (DigiMesh, API 1)."""
    return receive_frame("digimesh", rf, HOST64, HOST16, False)


def answer_of(board: Board, t: float) -> bytes:
    """The RF data of what the board sent back (its CHALLENGE or SESSION)."""
    out = board.take_output(t)
    return radio.parse_api_frame(out)[14:] if out else b""


def opened(board: Board, host: HostSession, t: float = 1.0, heard: list | None = None) -> None:
    """The handshake; every frame the host sends is also `heard` (by an attacker on the channel)."""
    rf = host.start()
    while rf is not None:
        if heard is not None:
            heard.append(rf)
        board.receive(t, uart(rf))
        rf = host.answer(answer_of(board, t))


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 15, 16, 23, 31, 64])
def test_siphash_is_the_reference_one(n):
    key = bytes(range(16))
    data = bytes(range(n))
    want = int.from_bytes(reference_siphash(data, key=key).digest(), "little")
    assert siphash24(key, data) == want == siphash.siphash24(key, data)
    if n == 0:
        assert want == 0x726FDB47DD0E0E31  # the first vector of the SipHash paper's vectors.h


def test_a_session_then_commands_drive_the_motors():
    board, host = Board(key=KEY), HostSession(KEY)
    assert not board.receive(1.0, uart(MotorPayload(1, True, False, (500, 0, 0, 0)).encode()))
    assert board.rejected["unauthenticated"] == 1  # a keyed board takes no open command
    assert board.session_tag == 0
    opened(board, host)
    assert board.session_tag == host.session & 0xFFFFFFFF
    assert board.receive(1.01, uart(host.command(7, True, False, (600, -400, 0, 1000))))
    assert board.motors(1.01) == (600.0, -400.0, 0.0, 1000.0) and board.session_tag == host.session & 0xFFFFFFFF
    assert board.stats.sessions == 1 and board.payload.seq == 7
    assert board.receive(1.02, uart(host.command(7, False, False, (0, 0, 0, 0))))  # a disarm: a fresh counter
    assert board.motors(1.02) == (0.0, 0.0, 0.0, 0.0)


def test_forged_replayed_other_key_and_out_of_session_frames_are_refused():
    board, host = Board(key=KEY), HostSession(KEY)
    opened(board, host)
    first = host.command(1, True, False, (100, 100, 100, 100))
    assert board.receive(1.0, uart(first))
    session = host.session
    forged = bytearray(AuthCommand(session, 2, 2, True, False, (1000,) * 4).encode(KEY))
    forged[-8:] = os.urandom(8)  # no key: a guessed MAC
    assert not board.receive(1.01, uart(bytes(forged)))
    other = AuthCommand(session, 3, 3, True, False, (1000,) * 4).encode(os.urandom(16))
    assert not board.receive(1.02, uart(other))
    assert not board.receive(1.03, uart(first))  # replayed: its counter is not newer
    top = bytearray(AuthCommand(session, 2**32 - 1, 2**32 - 1, True, False, (1000,) * 4).encode(KEY))
    top[-1] ^= 1  # seq and counter 2^32-1, but not from the key's holder
    assert not board.receive(1.04, uart(bytes(top)))
    lockout = MotorPayload(10**9, True, False, (1000,) * 4).encode()  # the old one-frame lock-out
    assert not board.receive(1.05, uart(lockout))
    assert board.rejected == {"mac": 3, "replay": 1, "unauthenticated": 1}
    assert board.motors(1.05) == (100.0, 100.0, 100.0, 100.0)  # still the real command, never a rogue one
    assert board.receive(1.06, uart(host.command(4, True, False, (200, 200, 200, 200))))  # not locked out
    assert board.motors(1.06) == (200.0, 200.0, 200.0, 200.0)


def test_recorded_sessions_cannot_be_replayed_not_even_after_a_reboot():
    board, host = Board(key=KEY, boot_id=1), HostSession(KEY)
    handshake: list[bytes] = []
    opened(board, host, 1.0, handshake)
    recorded = [host.command(k, True, False, (300, 300, 300, 300)) for k in range(1, 6)]
    for i, rf in enumerate(recorded):
        assert board.receive(1.0 + 0.01 * i, uart(rf))
    opened(board, host, 2.0)  # the real host's next session
    assert board.receive(2.0, uart(host.command(10, True, False, (50, 50, 50, 50))))
    assert not any(board.receive(2.1, uart(rf)) for rf in recorded)  # the old session is gone
    assert board.rejected["session"] == len(recorded)
    for rf in handshake:  # the recorded handshake: its HELLO answered an old challenge
        board.receive(2.2, uart(rf))
    assert board.rejected["replay"] == 1
    assert board.receive(2.21, uart(host.command(11, True, False, (60, 60, 60, 60))))  # the real one goes on
    assert not any(board.receive(2.3, uart(rf)) for rf in recorded)
    rebooted = Board(key=KEY, boot_id=2)  # the board restarted: the handshake and commands replayed in order
    for rf in handshake + recorded:
        rebooted.receive(3.0, uart(rf))
    assert rebooted.accepted == 0 and rebooted.motors(3.0) == (0.0, 0.0, 0.0, 0.0)
    assert rebooted.rejected == {"replay": 1, "session": len(recorded)}


def test_a_challenge_or_confirmation_from_another_key_or_to_another_hello_is_not_taken():
    stranger, host = Board(key=os.urandom(16)), HostSession(KEY)
    stranger.receive(1.0, uart(host.start()))
    with pytest.raises(radio.FrameError, match="another key"):
        host.answer(answer_of(stranger, 1.0))  # a board (or a fake) without our key
    board, other = Board(key=KEY), HostSession(KEY)
    board.receive(1.0, uart(other.start()))
    board.receive(1.0, uart(other.answer(answer_of(board, 1.0))))
    confirmation = answer_of(board, 1.0)
    host.start()
    with pytest.raises(radio.FrameError, match="no HELLO is out"):
        host.answer(confirmation)  # a confirmation recorded earlier, of someone else's HELLO
    board.receive(1.1, uart(host.start()))
    board.receive(1.1, uart(host.answer(answer_of(board, 1.1))))
    with pytest.raises(radio.FrameError, match="another HELLO"):
        host.answer(confirmation)


ATTACKS = st.sampled_from(["forge", "replay", "hello replay", "v1 lockout", "other key", "top counter"])


@settings(max_examples=examples(80), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(st.tuples(st.just("genuine"), st.integers(-1000, 976)),  # 977: the attacker's mark
                          st.tuples(st.just("new session"), st.none()),
                          st.tuples(ATTACKS, st.integers(0, 10**6))), min_size=1, max_size=40))
def test_no_attack_drives_a_motor_or_locks_the_real_controller_out(events):
    """Whatever an attacker with a radio on the channel sends (everything it has heard, replayed; guesses;
    another key), the motors are zero or the real controller's latest command, and each of the real
    controller's commands is taken."""
    board, host = Board(key=KEY, boot_id=7), HostSession(KEY)
    heard: list[bytes] = []
    t, seq, latest = 1.0, 0, None
    opened(board, host, t, heard)
    for kind, value in events:
        t += 0.01
        if kind == "genuine":
            seq += 1
            rf = host.command(seq, True, False, (value, value, 0, 0))
            heard.append(rf)
            assert board.receive(t, uart(rf)), "a real command refused"
            latest = (float(value), float(value), 0.0, 0.0)
        elif kind == "new session":
            opened(board, host, t, heard)
        else:
            if kind == "forge":
                rf = AuthCommand(host.session, value, value, True, False, (977,) * 4).encode(os.urandom(16))
            elif kind == "replay" or kind == "hello replay":
                pool = [h for h in heard if (h[0] == radio_auth.HELLO_MAGIC) == (kind == "hello replay")]
                rf = pool[value % len(pool)] if pool else b""
            elif kind == "v1 lockout":
                rf = MotorPayload(2**32 - 1 - value % 10, True, False, (977,) * 4).encode()
            elif kind == "other key":
                rf = AuthCommand(host.session, 2**31 + value, 2**31, True, False, (977,) * 4).encode(os.urandom(16))
            else:
                body = bytearray(AuthCommand(host.session, 2**32 - 1, 2**32 - 1, True, False, (977,) * 4).encode(KEY))
                body[-8:] = value.to_bytes(8, "little")
                rf = bytes(body)
            if rf:
                board.receive(t, uart(rf))
                board.take_output(t)  # (what the board answers goes to whoever listens)
        motors = board.motors(t)
        assert motors == (0.0,) * 4 or motors == latest
        assert 977.0 not in motors


@pytest.mark.system
@pytest.mark.timeout(400)
def test_an_authenticated_flight_under_attack_is_the_flight_without_one(tmp_path):
    """`blimp sim` with a radio key while a rogue peer on the network puts, on the board's radio key, the old
    one-frame lock-out (full thrust, seq 10^9), forged commands of the current session, replays of what it
    heard (commands, PROBEs, HELLOs): the board refuses every one, the flight completes and equals, step for
    step, the same flight composed in one process."""
    import csv
    import json
    import math
    import subprocess
    import sys
    import threading
    from dataclasses import replace

    from blimp_core.analysis.scenario_files import NAMED
    from conftest import ROOT, Isolation

    (tmp_path / "blimp.key").write_text(os.urandom(16).hex() + "\n")
    mission = tmp_path / "short.toml"
    mission.write_text('[mission]\nname = "short"\nspeed = 0.1\n[[waypoint]]\nname = "A"\n'
                       'position = [0.3, 0.1, 1.7]\nthreshold = 0.1\nhold = 5.0\n')
    iso = Isolation(tmp_path)
    run = tmp_path / "run"
    sim = subprocess.Popen([sys.executable, "-m", "apps.cli.main", "sim", "--mission", str(mission), "--out", str(run),
                            *iso.sets(f'radio_bridge.key_file="{tmp_path / "blimp.key"}"')], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    attacker = iso.session("deploy/sim.toml")
    heard: list[bytes] = []
    sub = attacker.declare_subscriber("blimp/v1/radio/frame", lambda s: heard.append(s.payload.to_bytes()))
    pub = attacker.declare_publisher("blimp/v1/radio/frame")
    sent = {"lockout": 0, "forged": 0, "replayed": 0}
    stop = threading.Event()

    def attack():  # every 20 ms of wall time: some hundreds of each kind over the flight, however fast it flies
        while not stop.wait(0.02):
            commands = [h for h in heard if radio_auth.AuthCommand.seq_of(radio.parse_api_frame(h)[14:]) is not None]
            pub.put(radio.motor_frame(MotorPayload(10**9, True, False, (1000,) * 4)))
            sent["lockout"] += 1
            if commands:
                tag = radio.parse_api_frame(commands[-1])[14:][2:6]  # the session tag it heard
                # (seq 2^31: a seq of a step to come would only make the lockstep simulator step before the
                # real answer came, which no real radio has; the board refuses the frame whatever its seq)
                forged = (bytes((radio.MAGIC, 2)) + tag + (2**31).to_bytes(4, "big") + (2**31).to_bytes(4, "big")
                          + b"\x01" + struct_motors() + os.urandom(8))
                pub.put(radio.transmit_request(forged))
                sent["forged"] += 1
            if len(heard) > 60:
                pub.put(heard[len(heard) // 2])  # a frame heard a while ago
                pub.put(heard[0])  # the first it heard: the host's PROBE or HELLO
                sent["replayed"] += 2

    def struct_motors() -> bytes:
        return b"".join(v.to_bytes(2, "big", signed=True) for v in (1000, 1000, 1000, 1000))

    rogue = threading.Thread(target=attack, daemon=True)
    rogue.start()
    try:
        out, _ = sim.communicate(timeout=360)
    finally:
        stop.set()
        rogue.join(2)
        sub.undeclare()
        attacker.close()
        if sim.poll() is None:
            sim.kill()
    assert sim.returncode == 0, out
    assert sent["lockout"] > 50 and sent["forged"] > 50 and sent["replayed"] > 50
    v1 = json.loads((run / "sim.json").read_text())["vehicles"]["v1"]
    refused = v1["board_rejections"]
    # refused for what each is (those sent after the simulator stopped reach no board)
    assert refused.get("unauthenticated", 0) > 50 and refused.get("mac", 0) > 50 and refused.get("replay", 0) > 0
    assert v1["sessions"] == 1  # no replayed handshake made a session
    (sim_health,) = [json.loads(p.read_text()) for p in (run / "health").glob("sim.*.json")]
    # every refusal of the board counted where the operator sees attacks, the replayed handshakes too
    assert sim_health["events"]["board_refused"] >= sum(refused.values()) > 150, (sim_health["events"], refused)
    from apps.cli.report_cmd import security_line

    assert "sim: board_refused" in security_line(run)  # the report's attacks line (the board's refusals)
    rows, _ = run_flight(replace(NAMED["waypoints"], mission=str(mission)))
    with open(run / "truth.csv") as f:
        truth = [[float(v) for v in row] for row in list(csv.reader(f))[1:]]
    assert len(truth) > 500 and abs(len(rows) - len(truth)) <= 1
    assert max(math.dist((r["x"], r["y"], r["z"]), row[1:4]) for r, row in zip(rows, truth)) < 0.001


@pytest.mark.system
def test_a_captured_keyed_flight_replayed_into_a_new_run_changes_nothing(tmp_path):
    """Every radio frame of a keyed flight, captured, then replayed at 200 frames a second into a new run of
    the same key and seed: the board refuses each (another session's, or replayed), and the simulator steps
    only on a frame its board takes, so a replayed frame carrying the current step's seq is no answer:
    the new flight is byte for byte the recorded one, as if nobody had replayed anything."""
    import json
    import subprocess
    import sys
    import threading

    from conftest import ROOT, Isolation, wait_for
    from golden import GOLDEN, assert_same_flight

    key = tmp_path / "blimp.key"
    key.write_text("00112233445566778899aabbccddeeff\n")

    def fly(name: str):
        iso = Isolation(tmp_path / name)
        sim = subprocess.Popen([sys.executable, "-m", "apps.cli.main", "sim", "--mission", str(GOLDEN / "short.toml"),
                                "--out", str(tmp_path / name / "run"), *iso.sets(f'radio_bridge.key_file="{key}"')],
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        return iso, sim

    iso, sim = fly("captured")
    listener = iso.session("deploy/sim.toml")
    captured: list[bytes] = []
    sub = listener.declare_subscriber("blimp/v1/radio/frame", lambda s: captured.append(s.payload.to_bytes()))
    out = sim.communicate(timeout=300)[0]
    sub.undeclare()
    listener.close()
    assert sim.returncode == 0, out
    assert len(captured) > 500

    from apps.sim.vehicle import seq_of
    from blimp_core.base.messages import Pose

    by_step = {seq_of(raw): raw for raw in captured}  # the captured answer to each step's pose
    iso, sim = fly("replayed")
    attacker = iso.session("deploy/sim.toml")
    pub = attacker.declare_publisher("blimp/v1/radio/frame")
    stop, sent = threading.Event(), [0]

    def on_pose(sample) -> None:  # each new pose answered at once with the captured answer to its step
        raw = by_step.get(Pose.decode(sample.payload.to_bytes()).seq)
        if raw is not None:
            pub.put(raw)
            sent[0] += 1

    poses = attacker.declare_subscriber("blimp/v1/sim/mocap", on_pose)

    def replay():
        while not stop.wait(0.005):  # and 200 frames a second, the captured flight over and over
            pub.put(captured[sent[0] % len(captured)])
            sent[0] += 1

    wait_for(lambda: (tmp_path / "replayed" / "run" / "launch.json").exists(), 60, "the new run to start")
    rogue = threading.Thread(target=replay, daemon=True)
    rogue.start()
    try:
        out = sim.communicate(timeout=300)[0]
    finally:
        stop.set()
        rogue.join(2)
        poses.undeclare()
        attacker.close()
    assert sim.returncode == 0, out
    assert sent[0] > 1000, sent
    replayed = json.loads((tmp_path / "replayed" / "run" / "sim.json").read_text())["vehicles"]["v1"]
    assert sum(replayed["board_rejections"].values()) > 300, replayed["board_rejections"]
    assert (tmp_path / "replayed" / "run" / "truth.csv").read_bytes() == (tmp_path / "captured" / "run" / "truth.csv").read_bytes()
    assert_same_flight(tmp_path / "replayed" / "run", "short-flight")  # and the flight without a key, recorded


def test_a_probe_flood_never_takes_the_place_of_the_session_confirmation():
    """PROBEs (anyone may send them) arriving after the host's HELLO and before the board has sent its
    answer: the SESSION confirmation still goes out first, the host's session opens, and the flood gets
    one CHALLENGE a frame the board sends, not one each. Every time, in 50 handshakes; and the bound: the
    confirmation is the first frame the board sends after the HELLO, however many PROBEs came between."""
    board = Board(key=KEY)
    for attempt in range(50):
        host, t = HostSession(KEY), 1.0 + attempt
        board.receive(t, uart(host.start()))
        hello = host.answer(answer_of(board, t))
        board.receive(t, uart(hello))
        for _ in range(1 + attempt % 7 * 10):  # 1 to 61 PROBEs between the HELLO and the board's answer
            board.receive(t, uart(radio_auth.probe()))
        assert host.answer(answer_of(board, t)) is None and host.session is not None, attempt  # SESSION first
        assert board.session_tag == host.session & 0xFFFFFFFF
        challenges = 0
        while (rf := answer_of(board, t)) and rf[:1] == bytes((radio_auth.CHALLENGE_MAGIC,)):
            challenges += 1
        assert challenges == 1, (attempt, challenges)  # the flood's one answer, after the confirmation
        assert board.receive(t, uart(host.command(attempt + 1, True, False, (300, 0, 0, 0))))
    assert board.stats.sessions == 50


def test_a_probe_sent_again_before_its_answer_came_opens_one_session_and_refuses_nothing():
    """The host re-sends its PROBE when the board's CHALLENGE is late (a loaded host): both PROBEs are
    answered; the first CHALLENGE is taken, the second is the answer to our own PROBE and changes nothing
    (not counted as refused); a CHALLENGE nobody of ours asked for still is."""
    board, host = Board(key=KEY, boot_id=3), HostSession(KEY)
    board.receive(1.0, uart(host.start()))
    first = answer_of(board, 1.0)
    board.receive(1.2, uart(host.start()))  # 0.2 s later, no answer yet: asked again
    second = answer_of(board, 1.2)
    hello_rf = host.answer(first)
    board.receive(1.3, uart(hello_rf))
    assert host.answer(second) is None  # our own PROBE's answer, after the first was taken: nothing to do
    assert host.answer(answer_of(board, 1.3)) is None and host.ready  # the SESSION confirmation
    assert board.session_tag == host.session & 0xFFFFFFFF
    with pytest.raises(radio.FrameError, match="none asked for"):
        host.answer(first)  # a replay of it, with none of our PROBEs out
