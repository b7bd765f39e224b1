"""Shared test helpers: isolated Zenoh traffic (a free loopback port and a unique namespace per
test), bounded waits for conditions, and a probe session that sees what is on the wire."""

from __future__ import annotations

import contextlib
import io
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Callable

import pytest
import zenoh

from blimp_core.base import config
from blimp_core.bus.session import open_router, zenoh_config
from blimp_core.base.messages import Answer, Health

ROOT = Path(__file__).resolve().parents[1]


FAST_TIER_SHARE = 0.2  # of a property test's examples in the fast tier (`pytest -m "not system"`)
_tier = {"fast": False}


def pytest_configure(config):
    """The fast tier (`-m "not system"`) runs each property test on a share of its examples; the whole
    suite, the full budget."""
    _tier["fast"] = "not system" in (config.option.markexpr or "")


def examples(n: int) -> int:
    """A property test's budget of examples: n in the whole suite, FAST_TIER_SHARE of it in the fast tier.
    Read when the test module is imported, after pytest_configure."""
    return max(10, round(n * FAST_TIER_SHARE)) if _tier["fast"] else n


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate: Callable[[], bool], timeout: float, what: str, poll: float = 0.02) -> None:
    """Wait until predicate() holds; fail the test naming `what` after `timeout` seconds."""
    pause = threading.Event()
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        pause.wait(poll)


class Isolation:
    """Overrides that give a test its own router port, namespace and run directory. Its runs record no
    Rerun file unless `recorded`: a recording costs each process of a run Rerun's import and each step its
    logging, and the run its merge (a short flight here: ~9 s of wall with it, ~6.5 s without); the sample
    logs, truth.csv and summary.json, which the other tests read, are written either way. The tests of
    what a recording holds, the live view, and the flights through the failsafe's transitions (whose
    nodes log them into the recording) ask for it."""

    def __init__(self, tmp_path: Path, recorded: bool = False):
        self.port = free_port()
        self.namespace = f"test-{uuid.uuid4().hex[:12]}"
        self.tmp = tmp_path
        self.overrides = [
            f'zenoh.connect=["tcp/127.0.0.1:{self.port}"]',
            f'zenoh.namespace="{self.namespace}"',
            f'deployment.run_root="{tmp_path / "runs"}"',
        ] + ([] if recorded else ["recording.enabled=false"])

    def sets(self, *extra: str) -> list[str]:
        out = []
        for item in self.overrides + list(extra):
            out += ["--set", item]
        return out

    def deployment(self, path: str | Path, *extra: str) -> config.Deployment:
        return config.load(ROOT / path, self.overrides + list(extra))

    def router(self, path: str | Path = "deploy/demo.toml") -> zenoh.Session:
        """A Zenoh router in the test process where the deployment's nodes connect (as apps/router.py)."""
        return open_router(self.deployment(path)["zenoh"])

    def session(self, path: str | Path = "deploy/demo.toml") -> zenoh.Session:
        """A probe: a real Zenoh peer on the test's network and namespace."""
        return zenoh.open(zenoh_config(self.deployment(path)["zenoh"]))


@pytest.fixture
def iso(tmp_path) -> Isolation:
    return Isolation(tmp_path)


@pytest.fixture
def iso_recorded(tmp_path) -> Isolation:
    """An Isolation whose runs record to Rerun as a user's do."""
    return Isolation(tmp_path, recorded=True)


def blimp(*args: str, timeout: float = 60, **kw) -> subprocess.CompletedProcess:
    """Run the `blimp` command as a user would (same interpreter, project root as cwd)."""
    return subprocess.run([sys.executable, "-m", "apps.cli.main", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, **kw)


def blimp_here(*args: str) -> subprocess.CompletedProcess:
    """The `blimp` command run in this process, for what ends before any process starts (a refusal, an
    error, a synthesis): the same main(), from the project root, its exit code, stdout and stderr as
    blimp() gives them, without the second of a new interpreter's imports."""
    from apps.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.chdir(ROOT), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main(list(args))
            code = 0
        except SystemExit as exit_:
            code = exit_.code if isinstance(exit_.code, int) else 0 if exit_.code is None else 1
    return subprocess.CompletedProcess(["blimp", *args], code, out.getvalue(), err.getvalue())


def health(session: zenoh.Session, node: str, vehicle: str = "v1") -> Health:
    """A node's health, asked for now (its queryable answers from its loop)."""
    replies = list(session.get(f"blimp/{vehicle}/health/{node}", timeout=2.0))
    return Health.decode(next(r.ok.payload.to_bytes() for r in replies if r.ok))


_built: set[tuple[str, str]] = set()


def ask(session: zenoh.Session, sample, key: str = "blimp/v1/mission/command", timeout: float = 5.0) -> list[Answer]:
    """An operator's request (a query carrying `sample`, or raw bytes), every answering node's Answer
    (refusals too)."""
    payload = sample if isinstance(sample, bytes) else sample.encode()
    replies = session.get(key, payload=payload, timeout=timeout, target=zenoh.QueryTarget.ALL,
                          consolidation=zenoh.ConsolidationMode.NONE)
    return [Answer.decode((r.ok or r.err).payload.to_bytes()) for r in replies]


def firmware_build(*targets: str, build: str = "build", defs: str = "", key: Path | None = None) -> Path:
    """`make -C firmware TARGET...` once a session (into firmware/<build>, with BOARD_DEFS=defs, keyed by the
    key file `key`: then into <build>/keyed-<its name>); its build folder. A missing toolchain fails the
    test with what to install (scripts/test installs it)."""
    if key is not None:
        build_dir = f"{build}/keyed-{key.stem}"
    wanted = [t for t in targets if ((build_dir if key else build), t) not in _built]
    if wanted:
        extra = [f"BUILD={build}", f"BOARD_DEFS={defs}"] + ([f"KEY={key}"] if key else []) + (["-B"] if defs or key else [])
        done = subprocess.run(["make", "-C", str(ROOT / "firmware"), *extra, *wanted], capture_output=True,
                              text=True)
        if done.returncode != 0:
            pytest.fail(f"make -C firmware {' '.join(wanted)} failed (the firmware needs Debian's gcc-avr avr-libc "
                        f"gcc-arm-none-eabi libnewlib-arm-none-eabi simavr libsimavr-dev; ./scripts/test installs "
                        f"them):\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    if key is not None:
        build = build_dir
    _built.update((build, t) for t in wanted)
    return ROOT / "firmware" / build


# The fast tier is `pytest -m "not system"` (under a minute): what needs no process of the stack. A test
# is "system" when it starts real processes (a deployment, a radio bridge, simavr, Chromium, the blimp
# command) or real Zenoh traffic, or flies a whole thesis scenario or mission in-process (seconds each):
# its module or its name is listed here, it asks for the `iso` fixture, or it is marked itself.
SYSTEM_MODULES = {"test_access_control", "test_bench", "test_bus", "test_certificates", "test_concurrent_runs", "test_damaged_runs", "test_faults", "test_firmware_avr", "test_fuzz",
                  "test_file_bounds", "test_identify", "test_key_secrecy", "test_lab_path", "test_operator_link", "test_launch_demo", "test_multihost", "test_natnet",
                  "test_prototype_flight",
                  "test_replay", "test_report", "test_sim_flight", "test_supervision"}


SYSTEM_TESTS = {"test_doctor_passes_against_the_emulators_and_says_what_to_fix_without_them",
                "test_doctor_checks_each_blimp_of_a_fleet_through_one_host_xbee",
                "test_planar_2_and_3_hold_the_point", "test_planar_1_estimates_follow_the_steps",
                "test_hold_flight_with_buoyancy_and_pushes", "test_flight_and_planar_scenario_files",
                "test_scenario_command_flies_a_3d_scenario", "test_waypoints_flight",
                "test_the_heading_is_held_once_the_mission_is_done",
                "test_a_push_from_any_direction_is_recovered_within_25_cm_and_10_s",
                "test_a_pipelined_flight_drives_each_command_three_steps_later_and_completes_the_waypoints",
                "test_the_quiet_hold_wanders_under_2_cm", "test_compensation_never_hurts_at_the_noise_configured",
                "test_the_noisy_altitude_scenario_file", "test_the_push_sweep_scenario_file",
                "test_a_square_with_a_90_degree_turn_at_each_corner",
                "test_scenario_command_runs_a_planar_scenario", "test_scenario_command_writes_csv_and_plot",
                "test_blimp_gains_command",
                "test_gains_synthesised_for_an_identified_model_go_into_its_file_and_the_controllers_fly_them"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if (item.module.__name__ in SYSTEM_MODULES or getattr(item, "originalname", item.name) in SYSTEM_TESTS
                or "iso" in getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.system)


class LabBridge:
    """The lab's radio bridge process alone on a serial port, with a router and a probe session (`session`)
    that collects its radio/status samples (`statuses`); close() stops it all and returns its log."""

    def __init__(self, iso: Isolation, port, *sets: str):
        from blimp_core.base.messages import RadioStatus

        self.router = iso.router("deploy/lab.toml")
        self.session = iso.session("deploy/lab.toml")
        self.statuses: list = []
        self.sub = self.session.declare_subscriber(
            "blimp/v1/radio/status", lambda s: self.statuses.append(RadioStatus.decode(s.payload.to_bytes())))
        self.proc = subprocess.Popen([sys.executable, "-m", "apps.radio_bridge", "--config", "deploy/lab.toml",
                                      "--process", "radio", *iso.sets(f'radio_bridge.serial_port="{port}"', *sets,
                                                                      "recording.enabled=false")],
                                     cwd=ROOT, stderr=subprocess.PIPE, text=True)

    def close(self) -> str:
        self.proc.terminate()
        try:
            _, err = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:  # as the launcher does after its stop_timeout (seen once in CI-like runs)
            self.proc.kill()
            _, err = self.proc.communicate(timeout=10)
            err += "\n(the radio bridge did not stop within 10 s of SIGTERM: killed)"
        self.sub.undeclare()
        self.session.close()
        self.router.close()
        return err
