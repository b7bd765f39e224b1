"""Real time: the cores it takes to fly one blimp at 100 Hz (`blimp sim --realtime`, the hold mission),
for the seven processes of deploy/sim.toml and the composed deploy/sim-composed.toml and
deploy/sim-compact.toml: the user + system time of every process of the run (from /proc)
over a window in steady flight, divided by the window's wall time.

    python bench/realtime_cpu.py [--window 10]    prints the figures, writes results/realtime_cpu.json
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

from common import WHAT_WOULD_FIX_IT, ROOT, isolation
from results_io import save

from blimp_core.base.timing import elapsed

CONFIGS = ("sim", "sim-composed", "sim-compact")
TICK = os.sysconf("SC_CLK_TCK")


def descendants(root: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    found, todo = [], [root]
    while todo:
        pid = todo.pop()
        found.append(pid)
        todo += children.get(pid, [])
    return found


def process_name(pid: int) -> str:
    """The deployment's name of a process (its --process argument)."""
    try:
        args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return str(pid)
    return args[args.index(b"--process") + 1].decode() if b"--process" in args else str(pid)


def cpu_seconds(pids: list[int]) -> dict[int, float]:
    out = {}
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[pid] = (int(fields[11]) + int(fields[12])) / TICK  # utime, stime
    return out


def measure(config: str, window: float, settle: float, tmp: Path) -> dict:
    run = tmp / config
    args = [sys.executable, "-m", "apps.cli.main", "sim", "--config", f"deploy/{config}.toml", "--realtime",
            "--mission", "deploy/missions/hold.toml", "--out", str(run)]
    for item in isolation(tmp / "runs") + [f"sim.duration={settle + window + 5.0}"]:
        args += ["--set", item]
    sim = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    pause = threading.Event()
    try:
        pause.wait(settle)  # started, flying steadily
        pids = descendants(sim.pid)
        names = {pid: process_name(pid) for pid in pids if pid != sim.pid}
        before, start = cpu_seconds(pids), elapsed()
        pause.wait(window)
        after, wall = cpu_seconds(pids), elapsed() - start
    finally:
        sim.wait(timeout=120)
    used = {p: after[p] - before[p] for p in after if p in before}
    cpu = sum(used.values())
    return {"config": config, "processes": len([p for p in after if p != sim.pid]), "window_s": round(wall, 1),
            "cpu_s": round(cpu, 2), "cores": round(cpu / wall, 3),
            "cores_by_process": {names.get(p, "launcher"): round(c / wall, 3) for p, c in sorted(used.items())}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--window", type=float, default=10.0)
    parser.add_argument("--settle", type=float, default=12.0, help="s from the start to the window (start-up, takeoff)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        runs = [measure(config, args.window, args.settle, Path(tmp)) for config in CONFIGS]
    for r in runs:
        print(f"  {r['config']:13s} {r['cores']:.3f} cores ({r['processes']} processes, {r['cpu_s']} CPU s in "
              f"{r['window_s']} s)", flush=True)
    save({"name": "realtime_cpu", "rate_hz": 100.0, "targets": {"sim": 0.25, "sim-composed": 0.10}, "runs": runs,
          "note": "the blimp sim process itself (the launcher) included; its children are the deployment's processes",
          "where_the_time_goes": "cores_by_process: at 100 Hz each node handles a few samples a step, each costing "
                                 "its Python decode, validation, step and encode plus Zenoh's hand-over (composed "
                                 "nodes skip the hand-over and the decode); the simulator steps the 6-DOF plant, "
                                 "the board's firmware core and the emulated XBees every 10 ms",
          "what_would_fix_it": WHAT_WOULD_FIX_IT})


if __name__ == "__main__":
    main()
