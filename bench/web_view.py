"""Latency of the live view (`blimp sim --web`): how old the newest sample the web viewer holds is,
while the waypoints fly at real time, in headless Chromium (SwiftShader: no GPU here) at two window
sizes. Read through the viewer's own API (save_recording of its WebHandle): the newest /v1/altitude/z
by its log time (the wall clock when the estimator logged it), against the wall clock of the read.
The read itself costs the viewer a little (the whole recording is encoded), so reads are 4 s apart.
Target: under a second.

    python bench/web_view.py [--seconds 40]   prints the figures, writes bench/results/web_view.json
"""

from __future__ import annotations

import argparse
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pyarrow.compute as pc
from results_io import save

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))  # the DevTools client the browser test uses
from browser import DevTools, viewer_recording  # noqa: E402

from rerun.chunk import RrdReader  # noqa: E402


def newest_log_time(rrd: Path, entity: str) -> float | None:
    try:
        chunks = list(RrdReader(str(rrd)).stream().to_chunks())
    except ValueError:  # no recording yet
        return None
    times = [pc.max(c.to_record_batch().column("log_time")).value / 1e9 for c in chunks
             if str(c.entity_path) == entity and c.num_rows]
    return max(times, default=None)


def watch(size: tuple[int, int], seconds: float, tmp: Path, sets: list[str]) -> list[float]:
    """Latencies (s) read every 4 s over `seconds` of a waypoints flight at real time."""
    out = tmp / f"run-{size[0]}"
    sim = subprocess.Popen([sys.executable, "-m", "apps.cli.main", "sim", "--web", "--out", str(out), *sets], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    url = None
    while url is None:
        line = sim.stdout.readline()
        if not line:
            raise SystemExit("blimp sim --web printed no URL")
        found = re.match(r"live view: (http\S+)", line)
        url = found and found.group(1)
    page = DevTools(url, *size)
    latencies = []
    try:
        end = time.monotonic() + seconds
        while time.monotonic() < end and sim.poll() is None:
            time.sleep(4.0)
            data = viewer_recording(page)
            read_at = time.time()
            if data is None:
                continue
            (tmp / "viewer.rrd").write_bytes(data)
            newest = newest_log_time(tmp / "viewer.rrd", "/v1/altitude/z")
            if newest is not None:
                latencies.append(round(read_at - newest, 2))
    finally:
        page.close()
        sim.send_signal(signal.SIGINT)  # as Ctrl-C: the launcher stops its processes before the folder goes
        sim.communicate(timeout=60)
    return latencies


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=40.0, help="wall s watched at each size")
    parser.add_argument("--set", action="append", default=[], help="passed to blimp sim (e.g. recording.live_rate=10)")
    args = parser.parse_args(argv)
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for size in ((800, 600), (1280, 800)):
            latencies = watch(size, args.seconds, Path(tmp), [a for s in args.set for a in ("--set", s)])
            settled = latencies[1:] or latencies  # the first read includes the viewer's start
            runs.append({"window": f"{size[0]}x{size[1]}", "latencies_s": latencies,
                         "median_s": sorted(settled)[len(settled) // 2] if settled else None,
                         "max_s": max(settled, default=None)})
            print(f"{size[0]}x{size[1]}: latencies {latencies} s")
    return save({"name": "web_view", "target_s": 1.0, "runs": runs,
                 "note": "headless Chromium, SwiftShader WebGL (no GPU), the stack paced at real time; "
                         "[recording] live_rate 5 Hz (the default)"})


if __name__ == "__main__":
    main()
