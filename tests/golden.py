"""Flights recorded before a change, for the tests that prove a refactor changed nothing.

A golden file (tests/golden/<name>.json) holds what a flight produced when it was recorded: the sha256
of truth.csv (every tenth row of it kept too), each sample log's sample count and the sha256 of its
samples, and the numeric libraries it was computed with. `assert_same_flight` checks a new flight against it byte for byte.

Bytes are only comparable from the same numpy and scipy (a release may change the last bit of a sin),
so with other versions the flight is compared to 1e-6 and the sample logs by their counts, and the
failure names the versions. Re-record (`BLIMP_GOLDEN=write pytest ...`) only on a commit before the
change under test, and say so in the commit: a golden written after the change proves nothing.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
from pathlib import Path

import numpy as np
import scipy

from blimp_core.bus import rundir
from blimp_core.base.messages import FailsafeStatus

GOLDEN = Path(__file__).resolve().parent / "golden"


def _versions() -> dict[str, str]:
    return {"numpy": np.__version__, "scipy": scipy.__version__}


def _samples(path: Path) -> list[bytes]:
    """A sample log's samples as the flight decides them: the failsafe's periodic status (sent each
    wall second) left out."""
    samples = rundir.read_sample_log(path)
    if path.name.endswith(".failsafe.msgpack"):
        samples = [s for s in samples if FailsafeStatus.decode(s).why != "periodic"]
    return samples


def _digest(samples: list[bytes]) -> str:
    h = hashlib.sha256()
    for s in samples:
        h.update(len(s).to_bytes(4, "little") + s)
    return h.hexdigest()


def flight_record(run_dir: Path) -> dict:
    """What a `blimp sim` run directory holds of its flight. A log's last sample is kept out of its
    digest: the answer to the last pose may or may not leave the chain before the simulator stops."""
    truth = (run_dir / "truth.csv").read_text()
    logs = {}
    for path in sorted((run_dir / "samples").glob("*.msgpack")):
        samples = _samples(path)
        logs[path.name] = {"count": len(samples), "sha256_but_last": _digest(samples[:-1])}
    return {"versions": _versions(), "truth_sha256": _sha(truth), "truth_csv": _thinned(truth), "samples": logs}


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def _thinned(text: str) -> str:
    """The header and every tenth row: enough to tell the same flight to 1e-6, a tenth of the bytes."""
    lines = text.splitlines(keepends=True)
    return "".join(lines[:1] + lines[1::10])


def _rows(text: str) -> np.ndarray:
    reader = csv.reader(io.StringIO(text))
    next(reader)
    return np.array([[float(v) for v in row] for row in reader])


def _record(name: str, now: dict) -> dict | None:
    """The recorded flight, or None after writing `now` as it (BLIMP_GOLDEN=write)."""
    path = GOLDEN / f"{name}.json"
    if os.environ.get("BLIMP_GOLDEN") == "write":
        path.parent.mkdir(exist_ok=True)
        path.write_text(json.dumps(now, indent=1) + "\n")
        return None
    return json.loads(path.read_text())


def _close_rows(now: dict, was: dict, column: str, name: str) -> None:
    a, b = _rows(now[column]), _rows(was[column])
    assert a.shape == b.shape and np.allclose(a, b, rtol=0, atol=1e-6, equal_nan=True), (
        f"the flight differs from tests/golden/{name}.json beyond 1e-6 (recorded with {was['versions']}, "
        f"this is {now['versions']})")


def assert_same_flight(run_dir: Path, name: str) -> None:
    """The flight in run_dir is the one recorded in tests/golden/<name>.json, byte for byte."""
    now = flight_record(run_dir)
    was = _record(name, now)
    if was is None:
        return
    # every recorded log, and no other but empty ones (an output added since that this flight never put:
    # the battery of a simulation without a pack)
    assert sorted(k for k, v in now["samples"].items() if v["count"] or k in was["samples"]) == sorted(was["samples"]), \
        "the flight's sample logs are not the recorded ones"
    same_libraries = now["versions"] == was["versions"]
    for log, figures in was["samples"].items():
        samples = _samples(run_dir / "samples" / log)
        assert abs(len(samples) - figures["count"]) <= 1, (log, len(samples), figures["count"])
        if same_libraries:  # the recorded head: all but the recorded last sample (this run has at least that)
            assert _digest(samples[:figures["count"] - 1]) == figures["sha256_but_last"], (
                f"{log}: its samples differ from the flight recorded in tests/golden/{name}.json")
    if same_libraries:
        assert now["truth_sha256"] == was["truth_sha256"], f"truth.csv differs from tests/golden/{name}.json"
    else:  # other numeric libraries: the same flight to 1e-6
        _close_rows(now, was, "truth_csv", name)


def assert_same_rows(text: str, name: str) -> None:
    """An in-process flight's CSV is the one recorded in tests/golden/<name>.json, byte for byte."""
    now = {"versions": _versions(), "sha256": _sha(text), "csv": _thinned(text)}
    was = _record(name, now)
    if was is None:
        return
    if now["versions"] == was["versions"]:
        assert now["sha256"] == was["sha256"], f"the flight differs from the one recorded in tests/golden/{name}.json"
    else:
        _close_rows(now, was, "csv", name)


def assert_same_truth(text: str, name: str) -> None:
    """A truth.csv (an in-process flight's) is the one of the flight recorded in tests/golden/<name>.json
    by the processes, byte for byte (read only: the processes' run records it)."""
    was = json.loads((GOLDEN / f"{name}.json").read_text())
    text = text.replace("\r\n", "\n")  # as flight_record reads the file (read_text: universal newlines)
    now = {"versions": _versions(), "truth_sha256": _sha(text), "truth_csv": _thinned(text)}
    if now["versions"] == was["versions"]:
        assert now["truth_sha256"] == was["truth_sha256"], f"truth.csv differs from tests/golden/{name}.json"
    else:
        _close_rows(now, was, "truth_csv", name)
