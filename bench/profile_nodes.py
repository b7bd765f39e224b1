"""Where the time of a node goes: a free-running hold at --rate Hz, and py-spy sampling the
estimator and the altitude controller while they hold the GIL (Python's own work), summarised by
function (self time). py-spy is a tool, not a dependency: `pip install py-spy` first.

    python bench/profile_nodes.py [--rate 500] [--seconds 6]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import threading
from collections import Counter
from pathlib import Path

from common import ROOT, isolation
from results_io import save

NODES = ("estimator", "altitude_controller", "radio_bridge")


def pids() -> dict[str, int]:
    found = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        for node in NODES:
            if f"apps.{node}".encode() in cmd and b"bench-" in b" ".join(cmd):
                found[node] = int(proc.name)
    return found


def summarise(raw: Path, top: int = 12) -> dict:
    self_time, total = Counter(), 0
    for line in raw.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        total += int(n)
        self_time[stack.split(";")[-1]] += int(n)
    return {"samples": total, "self": [{"share": round(n / total, 3), "frame": f} for f, n in self_time.most_common(top)]}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rate", type=float, default=500.0)
    parser.add_argument("--seconds", type=float, default=6.0)
    args = parser.parse_args(argv)
    spy = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
    if not Path(spy).exists():
        print("py-spy is not installed: pip install py-spy")
        return {}
    profiles = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "apps.cli.main", "sim", "--realtime", "--mission", "deploy/missions/hold.toml", "--out",
               str(out)]
        for item in isolation(Path(tmp) / "runs") + [f"sim.rate={args.rate}", f"controllers.rate={args.rate}",
                                                     f"sim.duration={args.seconds + 15}", "recording.enabled=false"]:
            cmd += ["--set", item]
        run = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        threading.Event().wait(10.0)  # started and flying
        found = pids()
        print(f"profiling {found}", flush=True)
        spies = {node: subprocess.Popen([spy, "record", "-p", str(pid), "-d", str(int(args.seconds)), "-r", "250", "--gil",
                                         "-f", "raw", "-o", f"{tmp}/{node}.txt", "--nonblocking"],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                 for node, pid in found.items()}
        for node, p in spies.items():
            _, err = p.communicate(timeout=args.seconds + 30)
            if p.returncode:
                print(f"py-spy on {node}: {err.strip()[:300]}")
            if Path(f"{tmp}/{node}.txt").exists():
                profiles[node] = summarise(Path(f"{tmp}/{node}.txt"))
        run.wait(120)
    result = save({"name": "profile_nodes", "rate_hz": args.rate, "seconds": args.seconds,
                   "note": "self time while holding the GIL, 250 samples/s: a node fully busy gives 250 x seconds",
                   "profiles": profiles})
    for node, prof in profiles.items():
        busy = prof["samples"] / (250 * args.seconds)
        print(f"{node}: Python busy {100 * busy:.0f} % of the time; top: " +
              ", ".join(f"{e['frame'].split(' (')[0]} {100 * e['share']:.0f}%" for e in prof["self"][:5]))
    return result


if __name__ == "__main__":
    main()
