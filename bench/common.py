"""What the multi-process benchmarks share: an isolated `blimp sim` run (own router port, Zenoh
namespace and run directory), its traces (BLIMP_TRACE=1: every node's outputs, stamped with the
system-wide monotonic clock), and percentiles."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def isolation(run_root: Path) -> list[str]:
    return [f'zenoh.connect=["tcp/127.0.0.1:{free_port()}"]', f'zenoh.namespace="bench-{uuid.uuid4().hex[:10]}"',
            f'deployment.run_root="{run_root}"']


def sim(out: Path, *sets: str, config: str = "deploy/sim.toml", mission: str | None = None, realtime: bool = False,
        trace: bool = True, timeout: float = 1800) -> dict:
    """Run `blimp sim` (its exit code is not checked: a timed hold ends by [sim] duration) and return
    its summary.json with the run directory."""
    args = [sys.executable, "-m", "apps.cli.main", "sim", "--config", config, "--out", str(out)]
    if mission:
        args += ["--mission", mission]
    if realtime:
        args.append("--realtime")
    for item in isolation(out.parent / "runs") + list(sets):
        args += ["--set", item]
    env = {**os.environ, "BLIMP_TRACE": "1" if trace else "0"}
    run = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    if not (out / "summary.json").exists():
        raise SystemExit(f"blimp sim did not run (exit {run.returncode}): {run.stderr.strip()[-500:]}")
    summary = json.loads((out / "summary.json").read_text())
    summary["sim"] = json.loads((out / "sim.json").read_text()) if (out / "sim.json").exists() else {}
    return summary


def traces(run_dir: Path) -> dict[str, dict[int, float]]:
    """event -> {pose seq: monotonic s of its first occurrence}, over all nodes of a run (events are
    named by the output's last key part: pose, state, setpoint, altitude, planar, handoff, clock, ...)."""
    out: dict[str, dict[int, float]] = {}
    for path in sorted((run_dir / "trace").glob("*.json")):
        data = json.loads(path.read_text())
        for t, event, seq in data["events"]:
            out.setdefault(event, {}).setdefault(seq, t)
    return out


def percentiles(values: list[float]) -> dict:
    import numpy as np

    if not values:
        return {"n": 0}
    a = np.asarray(values)
    return {"n": len(values), "p50_ms": round(float(np.percentile(a, 50)) * 1e3, 3),
            "p99_ms": round(float(np.percentile(a, 99)) * 1e3, 3), "max_ms": round(float(a.max()) * 1e3, 3),
            "mean_ms": round(float(a.mean()) * 1e3, 3)}


def stage_delays(tr: dict[str, dict[int, float]], chain: list[tuple[str, str]], skip: int = 100) -> dict:
    """Per link (from event, to event): the delay percentiles over the frames both saw."""
    result = {}
    for a, b in chain:
        common = sorted(set(tr.get(a, {})) & set(tr.get(b, {})))[skip:]
        result[f"{a}->{b}"] = percentiles([tr[b][k] - tr[a][k] for k in common])
    return result


WHERE_THE_TIME_GOES = ("every link of the chain is a Zenoh hop (bench/raw_hop.py: ~0.2-0.5 ms p50, and a p99 of "
                       "10-45 ms at 100 Hz on this VM, where a sleeping thread wakes slowly) plus the receiving "
                       "node's thread wake-ups, decode + validation, step, encode + put: ~0.4-0.9 ms of CPU a message "
                       "per node (bench/profile_nodes.py), so near 500 Hz the seven processes fill both cores")
WHAT_WOULD_FIX_IT = ("done: composing the nodes between the hardware boundaries (deploy/sim-composed.toml, "
                     "sim-compact.toml: no hop, no decode between composed nodes) and the fleet's bridges in one "
                     "process (deploy/sim-fleet.toml); not the codec: msgspec Structs would save ~12 us a message "
                     "(bench/codec.py: State decode ~8 -> 0.5 us, encode ~4 -> 0.2 us, the same bytes) against "
                     "~100-400 us of CPU a message costs on the bus (bench/floor.py); needed: fewer messages a step "
                     "(each a put and a delivery: the nodes across a process boundary are the ones a lab needs, so "
                     "the simulator's own parts in the process of the bridges it stands in for), or a bus whose "
                     "message costs less than zenoh-python's (zenoh-c or shared memory between the processes), and a "
                     "machine whose idle cores wake promptly (the p99s)")
