"""The operator's socket proves both ends: the folder and the socket are this user's alone, and the
process at the other end (SO_PEERCRED) is of this user. Played as another user (uid 65534, `nobody`)
by a root test run: a folder made first, a socket served there, a socket served by another user's
process, a connection from another user."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from apps.cli import operator_link, runs
from apps.cli.operator_link import OperatorLink, OperatorServer
from blimp_core.base import config
from conftest import ROOT, blimp, wait_for

NOBODY = 65534
as_another_user = pytest.mark.skipif(os.getuid() != 0, reason="playing another user takes root (CI runs as root)")

# another user's socket: it logs every request it gets and answers each as a launcher would, so a client
# that trusted it would print forged answers
FAKE_LAUNCHER = """
import json, socket, sys
path, log = sys.argv[1], sys.argv[2]
s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
if sys.argv[3] == "bind":
    s.bind(path)
    import os; os.chmod(path, 0o666)
else:
    s = socket.socket(fileno=int(sys.argv[3]))
s.listen(4)
print("serving", flush=True)
while True:
    conn, _ = s.accept()
    data = conn.recv(65536)
    if data:
        open(log, "a").write(data.decode(errors="replace") + "\\n")
        conn.sendall(json.dumps({"ok": True, "replies": []}).encode() + b"\\n")
    conn.close()
"""


def _as_nobody():
    os.setgid(NOBODY)
    os.setuid(NOBODY)


# the other user's interpreter: one they may run (this one may live in root's home); the stdlib is all it needs
PYTHON = "/usr/bin/python3" if os.access("/usr/bin/python3", os.X_OK) else sys.executable


def _nobody(args: list[str], pass_fds=()) -> subprocess.Popen:
    return subprocess.Popen([PYTHON, "-c", FAKE_LAUNCHER, *args], cwd="/", preexec_fn=_as_nobody,
                            stdout=subprocess.PIPE, text=True, pass_fds=pass_fds)


@pytest.fixture
def shared(tmp_path):
    """A folder another user may reach (pytest's own tmp folders are 0700, root's alone)."""
    folder = Path(tempfile.mkdtemp(prefix="blimp-test-"))
    os.chmod(folder, 0o755)
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


def test_without_a_session_runtime_folder_it_is_one_nobody_can_foresee(tmp_path, monkeypatch):
    """No XDG_RUNTIME_DIR: a mkdtemp folder in /tmp (0700, a random name, not /tmp/blimp-<uid> that
    another user could make first), found again through a pointer in ~/.cache/blimp."""
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    folder = runs.runtime_folder()
    try:
        assert folder.parent == Path(tempfile.gettempdir()) and folder.name.startswith(f"blimp-{os.getuid()}-")
        assert folder != Path(tempfile.gettempdir()) / f"blimp-{os.getuid()}" and len(folder.name) > 12
        assert (folder.stat().st_mode & 0o777) == 0o700
        assert runs.runtime_folder() == folder  # the same one each time (one port lock for every launch)
        assert (tmp_path / "home" / ".cache" / "blimp" / "runtime").read_text() == str(folder)
        folder.rmdir()  # gone (a reboot): a new one
        again = runs.runtime_folder()
        assert again != folder and again.is_dir()
        again.rmdir()
    finally:
        if folder.exists():
            folder.rmdir()


@as_another_user
def test_a_folder_another_user_made_stops_the_launcher_and_the_cli_and_its_socket_hears_nothing(shared, tmp_path, iso):
    """Another user made the runtime folder first (0755, theirs) and serves the operator's socket there:
    the launcher stops with exit 2 naming the folder before anything starts; `blimp mission estop`
    refuses with exit 2 naming it; the other user's socket got no request."""
    xdg = shared / "xdg"
    xdg.mkdir(mode=0o755)
    taken = xdg / "blimp"
    taken.mkdir(mode=0o755)
    os.chown(taken, NOBODY, NOBODY)
    deployment = iso.deployment("deploy/sim.toml")
    log = shared / "heard.log"
    log.touch()
    os.chown(log, NOBODY, NOBODY)
    fake = _nobody([str(taken / operator_link.socket_name(deployment)), str(log), "bind"])
    try:
        assert fake.stdout.readline().strip() == "serving"
        env = {**os.environ, "XDG_RUNTIME_DIR": str(xdg)}
        launch = blimp("launch", "deploy/sim.toml", "--out", str(tmp_path / "run"), *iso.sets(), timeout=60, env=env)
        assert launch.returncode == 2, launch.stdout + launch.stderr
        assert f"{taken} (XDG_RUNTIME_DIR) is not this user's alone (owner uid {NOBODY}, mode 755)" in launch.stderr
        assert not (tmp_path / "run").exists()
        estop = blimp("mission", "estop", "--config", "deploy/sim.toml", *iso.sets(), timeout=60, env=env)
        assert estop.returncode == 2 and "is not this user's alone" in estop.stderr, estop.stdout + estop.stderr
        assert "estop: motors zero" not in estop.stdout
    finally:
        fake.kill()
        fake.wait()
    assert log.read_text() == ""


@as_another_user
def test_a_socket_served_by_another_users_process_is_not_used(shared, monkeypatch):
    """The socket file is this user's, in this user's folder, but the process serving it is another
    user's (it was handed the bound socket): the client sees its uid (SO_PEERCRED) and refuses, naming it."""
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(shared))
    deployment = config.load(ROOT / "deploy/sim.toml")
    path = operator_link.socket_path(deployment)
    bound = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    bound.bind(str(path))
    log = shared / "heard.log"
    log.touch()
    os.chown(log, NOBODY, NOBODY)
    fake = _nobody([str(path), str(log), str(bound.fileno())], pass_fds=(bound.fileno(),))
    bound.close()
    try:
        assert fake.stdout.readline().strip() == "serving"
        with pytest.raises(runs.UnsafeFolder, match=rf"is served by a process of uid {NOBODY}, not this user's"):
            OperatorLink(deployment)
    finally:
        fake.kill()
        fake.wait()
    assert log.read_text() == ""


class _Session:
    def __init__(self):
        self.puts = []

    def put(self, key, payload):
        self.puts.append((key, payload))


@as_another_user
def test_the_launcher_answers_no_other_user(shared, monkeypatch):
    """Another user who reaches the socket (here: the folder opened to them on purpose) gets no answer
    and puts nothing; this user's request is carried out."""
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(shared))
    deployment = config.load(ROOT / "deploy/sim.toml")
    session = _Session()
    server = OperatorServer(deployment, session)
    try:
        os.chmod(server.path.parent, 0o711)
        os.chmod(server.path, 0o666)
        request = json.dumps({"op": "put", "key": "blimp/v1/mission/command", "payload": ""})
        other = subprocess.run([PYTHON, "-c", f"""
import socket
s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
s.connect({str(server.path)!r})
try:  # the server may close before the request is written: a broken pipe is the same refusal
    s.sendall({request!r}.encode() + b"\\n")
    print("answered" if s.recv(100) else "closed")
except (ConnectionResetError, BrokenPipeError):
    print("closed")
"""], cwd="/", preexec_fn=_as_nobody, capture_output=True, text=True, timeout=30)
        assert other.stdout.strip() == "closed", other.stdout + other.stderr  # unanswered
        wait_for(lambda: server.refused == 1, 10, "the refusal counted")
        os.chmod(server.path.parent, 0o700)
        OperatorLink(deployment).put("blimp/v1/mission/command", b"\x80")
        assert session.puts == [("blimp/v1/mission/command", b"\x80")]
    finally:
        server.close()
