"""Every process stops within STOP_WITHIN s of SIGTERM, whatever its threads are doing: a clean stop is
not cut short, a process whose main thread is stuck in native code (where CPython's signal handlers
never run) is ended by the watchdog naming where it was stuck, and each node type of a flight, SIGTERMed
in the middle of it, is gone within the bound with its clean exit and its last health written."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from blimp_core.bus import rundir
from blimp_core.bus.stopping import STOP_WITHIN
from conftest import ROOT, Isolation, wait_for

# a process that installs the stop as every node does, says it is ready, then does `STUCK`
PROCESS = """
import os, sys, threading, time
from blimp_core.bus.stopping import stop_on_signals
stopped = threading.Event()
stop_on_signals(stopped.set, "a test process")
def stuck_reading():  # a read nobody answers: retried after EINTR (PEP 475), the handler's turn never comes
    os.read(os.pipe()[0], 1)
{stuck}
"""
MAIN_STUCK = """
threading.Thread(target=stuck_reading, name="reader").start()  # not a daemon: shutdown would wait for it too
print("ready", flush=True)
stuck_reading()
"""
CLEAN = """
print("ready", flush=True)
stopped.wait()
time.sleep(1.0)  # the close's work: files written, session closed
print("closed", flush=True)
"""


def _start(stuck: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", PROCESS.format(stuck=stuck)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == "ready\n", proc.stderr.read()
    return proc


def test_a_process_stuck_in_native_code_ends_within_its_bound_naming_where():
    """Its main thread blocked in a read (and a second thread too): SIGTERM, then a second one, are not
    handled in Python; the watchdog ends it STOP_WITHIN s after the first, exit 128 + 15, and its stderr
    says so with every thread's stack."""
    proc = _start(MAIN_STUCK)
    sent = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=STOP_WITHIN + 10)
    took = time.monotonic() - sent
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert STOP_WITHIN - 0.2 <= took <= STOP_WITHIN + 2.0, took
    assert f"a test process: did not stop within {STOP_WITHIN:g} s of SIGTERM; its threads were:" in err, err
    assert err.count("in stuck_reading") == 2, err  # the main thread and the reader, each where it is stuck


def test_a_clean_stop_is_not_cut_short():
    """SIGINT sets the stop; the process's own close (1 s here) runs to its end, exit 0, no watchdog."""
    proc = _start(CLEAN)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=STOP_WITHIN + 10)
    assert (proc.returncode, out, err) == (0, "closed\n", ""), err


# a process whose Zenoh callback is still in Python when its main thread is done (a sample taken as the
# session closed): the interpreter's teardown would wait on that native thread, or abort under it
CALLBACK_AT_THE_END = """
import sys, threading, time, zenoh
from blimp_core.bus.stopping import end_process
config = zenoh.Config()
config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
config.insert_json5("scouting/multicast/enabled", "false")
session = zenoh.open(config)
inside = threading.Event()
def taken(sample):
    inside.set()
    time.sleep(600)
subscriber = session.declare_subscriber("stopping-test/sample", taken)
session.put("stopping-test/sample", b"1")
assert inside.wait(30)
session.close()
print("closed")  # not flushed here: end_process must
{end}
"""


@pytest.mark.parametrize("end", ["end_process(3)", "end_process('the run failed')"])
def test_a_process_ends_with_its_code_whatever_zenoh_threads_still_do(end):
    """The end every process of the stack takes (stopping.end_process): its code (a message: said, exit 1)
    and its output, at once, with a Zenoh callback still running; sys.exit there waits on it for ever."""
    proc = subprocess.run([sys.executable, "-c", CALLBACK_AT_THE_END.format(end=end)], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    code, said = (3, "") if end == "end_process(3)" else (1, "the run failed\n")
    assert (proc.returncode, proc.stdout, proc.stderr) == (code, "closed\n", said), proc.stderr


def test_every_entry_point_ends_through_end_process():
    """The `blimp` command, `python -m apps.cli` and every node's process end through end_process."""
    import tomllib

    from apps.cli import main as cli
    from blimp_core.bus import process

    assert tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]["blimp"] == "apps.cli.main:entry"
    assert "entry()" in (ROOT / "apps/cli/__main__.py").read_text() and "end_process" in cli.entry.__code__.co_names
    assert "end_process" in process.app_main.__code__.co_names
    for module in ("compose", "router"):
        assert "end_process" in (ROOT / f"apps/{module}.py").read_text(), module


def _exited(pid: int) -> bool:
    """Whether process `pid` has ended (gone, or a zombie its parent, the launcher, has not reaped yet)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


# the processes of deploy/sim.toml, in the order this test stops them: the chain, each while the others
# fly on, SPACING simulated s apart; then the router and last the simulator (the run's main process)
ORDER = ["planar", "altitude", "sequencer", "estimator", "mocap", "radio", "router", "sim"]
SPACING = 3.0


@pytest.mark.system
@pytest.mark.timeout(300)
def test_each_process_of_a_flight_stops_within_its_bound_of_sigterm(tmp_path):
    """`blimp sim` flying the hold mission: each of its processes SIGTERMed in turn, SPACING simulated s
    apart, is gone within STOP_WITHIN s with its own exit code (the watchdog's 143 would say it was
    stuck; a process that exited 0 is not restarted; the run's summary says how each ended)."""
    iso = Isolation(tmp_path)
    run = tmp_path / "run"
    sim = subprocess.Popen([sys.executable, "-m", "apps.cli.main", "sim", "--out", str(run), "--mission",
                            str(ROOT / "deploy" / "missions" / "hold.toml"), *iso.sets("sim.duration=200")],
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_for(lambda: len(_processes(iso.namespace)) == len(ORDER), 120, "the run's processes to start")
        pids = _processes(iso.namespace)
        took = {}
        for k, name in enumerate(ORDER):
            wait_for(lambda: _sim_time(run) >= SPACING * (k + 1), 120, f"simulated {SPACING * (k + 1)} s")
            sent = time.monotonic()
            os.kill(pids[name], signal.SIGTERM)
            wait_for(lambda: _exited(pids[name]), STOP_WITHIN + 5, f"{name} to stop after SIGTERM")
            took[name] = time.monotonic() - sent
        out = sim.communicate(timeout=60)[0]
    finally:
        if sim.poll() is None:
            sim.kill()
    processes = json.loads((run / rundir.SUMMARY).read_text())["processes"]
    for name in ORDER:
        assert took[name] <= STOP_WITHIN, (name, took[name], out)
        # the simulator stopped before the mission's end exits 3, its "not completed" (apps/plant_sim.py)
        ended = {"state": "failed", "exit_code": 3} if name == "sim" else {"state": "exited", "exit_code": 0}
        assert processes[name] == {**ended, "restarts": 0}, (name, processes[name], out)


def _processes(namespace: str) -> dict[str, int]:
    """The pids of the processes whose command line carries this test's namespace, by --process name."""
    found = {}
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            args = cmdline.read_bytes().decode().split("\0")
        except OSError:  # gone meanwhile
            continue
        if "--process" in args and any(namespace in a for a in args):
            found[args[args.index("--process") + 1]] = int(cmdline.parent.name)
    return found


def _sim_time(run: Path) -> float:
    """The simulator's clock, from its health file (written whole each second while it flies)."""
    return max((json.loads(path.read_text())["clock"] for path in (run / "health").glob("sim.*.json")), default=0.0)
