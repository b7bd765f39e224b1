"""`blimp report` and `blimp recover` on damaged run folders: each file of a real run's folder replaced
in turn by something blimp never writes (garbage bytes, cut short, JSON of the wrong shape or types,
JSON nested 200 000 deep, a 20 MB CSV field, a folder where a file was): a report (saying what it
left out) or a clear error naming the file, exit 2, never a traceback."""

from __future__ import annotations

import json
import random
import shutil

import pytest

from apps.cli.main import main
from conftest import ROOT, blimp

pytestmark = pytest.mark.timeout(600)


def _garbage(rng: random.Random, path, original: bytes, kind: str | None = None) -> bytes | None:
    """One damage for `path`, `kind` or one chosen by the seeded rng (None: the file made a folder)."""
    kinds = ["bytes", "cut", "empty", "folder"]
    if path.suffix == ".json":
        kinds += ["list", "types", "deep"]
    if path.suffix == ".csv":
        kinds += ["field", "text"]
    if path.suffix == ".msgpack":
        kinds += ["msgpack"]
    kind = kind or rng.choice(kinds)
    if kind == "bytes":
        return bytes(rng.randrange(256) for _ in range(200))
    if kind == "cut":
        return original[: len(original) // 3]
    if kind == "empty":
        return b""
    if kind == "folder":
        return None
    if kind == "list":
        return b"[1, 2, 3]"
    if kind == "types":  # every value of the map another type
        data = json.loads(original)
        swaps = ["x", 7, [1], {"a": "b"}, None, -1e308, True]
        return json.dumps({k: rng.choice(swaps) for k in data}).encode()
    if kind == "deep":
        return b"[" * 200_000 + b"]" * 200_000
    if kind == "field":
        return original.split(b"\n", 1)[0] + b"\n" + b"1" * (20 << 20) + b"\n"
    if kind == "text":
        return original.split(b"\n", 1)[0] + b"\nnan,abc,,1,2,3\n"
    return b"\x93\x01\x02\xc1" * 50  # msgpack: an array, then a byte msgpack never uses


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    out = tmp_path_factory.mktemp("flown") / "run"
    result = blimp("sim", "--mission", str(ROOT / "tests/golden/short.toml"), "--out", str(out),
                   "--set", 'zenoh.namespace="damaged-runs"', timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return out


def _read_damaged(run: str) -> list[tuple[list[str], int, str, str]]:
    """blimp recover, then blimp report, of one damaged run, in this process: (command, exit code, out, err)."""
    import contextlib
    import io

    said = []
    for command in (["recover", run], ["report", run]):
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                main(command)
                code = 0
            except SystemExit as ended:
                code = ended.code
        said.append((command, code, out.getvalue(), err.getvalue()))
    return said


def test_every_damaged_file_gives_a_report_or_an_error_naming_it(flown, tmp_path):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    rng = random.Random(0)
    files = sorted(p for p in flown.rglob("*") if p.is_file() and p.suffix in (".json", ".csv", ".msgpack"))
    assert len(files) >= 15, files
    health = next(p for p in files if p.parent.name == "health")
    # each file once, damaged as the seeded rng chooses; then the damages found by hand, each for sure
    cases = [(p, None) for p in files] + [(flown / "summary.json", "deep"), (flown / "summary.json", "types"),
                                          (health, "types"), (flown / "truth.csv", "field")]
    runs = {}
    for i, (original_path, kind) in enumerate(cases):
        run = tmp_path / f"run{i}"
        shutil.copytree(flown, run, ignore=shutil.ignore_patterns("report", "rrd"))  # merged already
        target = run / original_path.relative_to(flown)
        damage = _garbage(rng, target, original_path.read_bytes(), kind)
        target.unlink()
        if damage is None:
            target.mkdir()
        else:
            target.write_bytes(damage)
        runs[str(run)] = target
    # both cores: the reports draw their figures (a traceback in matplotlib counts as much as in ours)
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        results = dict(zip(runs, pool.map(_read_damaged, runs)))
    for run, target in runs.items():
        for command, code, out, err in results[run]:
            assert code in (0, 2), (command, target, out, err)
            if code == 2:
                assert err.startswith("error: ") and target.name in err, (command, target, err)
