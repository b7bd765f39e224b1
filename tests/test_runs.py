"""A run's own namespace and the register the CLI finds it by (apps/cli/runs.py), in-process."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from apps.cli import runs
from blimp_core.base import config
from blimp_core.base.config import ConfigError
from conftest import ROOT


@pytest.fixture
def runtime(tmp_path, monkeypatch):
    session = tmp_path / "xdg"  # as a login manager makes it
    session.mkdir(mode=0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(session))
    return session / "blimp"


def test_a_run_gets_its_own_namespace_unless_one_is_pinned_or_it_spans_machines():
    sim = config.load(ROOT / "deploy/sim.toml")
    sets: list[str] = []
    run_id = runs.new_run_id(sim)
    assert runs.new_run_id(sim) != run_id  # each run its own
    isolated = runs.isolate(ROOT / "deploy/sim.toml", sets, sim, run_id)
    assert isolated["zenoh"]["namespace"] == runs.namespace_of(run_id) == "run-" + run_id.replace("-", "")[:16]
    assert sets == [f'zenoh.namespace="{runs.namespace_of(run_id)}"']
    for pin in ('zenoh.namespace="mine"', 'zenoh.namespace=""'):  # "" too: the bare keys, chosen
        pinned = config.load(ROOT / "deploy/sim.toml", [pin])
        assert runs.isolate(ROOT / "deploy/sim.toml", [pin], pinned, run_id) is pinned
    multihost = config.load(ROOT / "deploy/multihost.toml")  # every machine's launcher must agree on it
    assert runs.isolate(ROOT / "deploy/multihost.toml", [], multihost, run_id) is multihost
    # and on the run id its nodes tag their samples with: each machine's launcher derives the same one
    assert runs.new_run_id(multihost) == runs.new_run_id(config.load(ROOT / "deploy/multihost.toml"))


def test_the_cli_reaches_the_one_run_of_its_file_and_asks_when_there_are_two(runtime, tmp_path):
    path = ROOT / "deploy/sim.toml"
    first = config.load(path, ['zenoh.namespace="run-aaaa"', 'zenoh.connect=["tcp/127.0.0.1:40001"]'])
    plain = config.load(path)
    assert runs.reach(path, [], plain) is plain  # nothing runs: as the file says (the CLI then says no stack)
    entry = runs.Registration(first, "id-a", tmp_path / "a")
    reached = runs.reach(path, [], plain)
    assert (reached["zenoh"]["namespace"], reached["zenoh"]["connect"]) == ("run-aaaa", ["tcp/127.0.0.1:40001"])
    assert runs.reach(ROOT / "deploy/sim-compact.toml", [], config.load(ROOT / "deploy/sim-compact.toml"))[
        "zenoh"]["namespace"] == ""  # another file's run is not this one's
    second = config.load(path, ['zenoh.namespace="run-bbbb"'])
    runs.Registration(second, "id-b", tmp_path / "b")
    with pytest.raises(ConfigError, match=r"2 runs of it are running here; choose one \(.*a: --set "
                                          r"zenoh.namespace=run-aaaa; .*b: --set zenoh.namespace=run-bbbb\)"):
        runs.reach(path, [], plain)
    pinned = config.load(path, ['zenoh.namespace="run-bbbb"'])
    assert runs.reach(path, ['zenoh.namespace="run-bbbb"'], pinned) is pinned
    entry.withdraw()
    assert runs.reach(path, [], plain)["zenoh"]["namespace"] == "run-bbbb"


def test_a_run_whose_launcher_is_gone_is_not_reached(runtime, tmp_path):
    path = ROOT / "deploy/sim.toml"
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    runs.Registration(config.load(path, ['zenoh.namespace="run-dead"']), "id-dead", tmp_path)
    entry = runtime / runs.REGISTER / "id-dead.json"
    data = json.loads(entry.read_text())
    entry.write_text(json.dumps({**data, "pid": int(gone.stdout)}))  # a SIGKILLed launcher leaves its entry
    assert runs.reach(path, [], config.load(path))["zenoh"]["namespace"] == ""


def test_a_runtime_folder_another_user_may_enter_is_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    folder = tmp_path / "blimp"
    folder.mkdir(mode=0o755)
    os.chmod(folder, 0o755)
    with pytest.raises(runs.UnsafeFolder, match=r"blimp \(XDG_RUNTIME_DIR\) is not this user's alone .*mode 755"):
        runs.runtime_folder()
    folder.rmdir()
    (tmp_path / "elsewhere").mkdir(mode=0o700)
    folder.symlink_to(tmp_path / "elsewhere")
    with pytest.raises(runs.UnsafeFolder, match="is not a folder but a link or a file"):
        runs.runtime_folder()
