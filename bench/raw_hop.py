"""Raw Zenoh: the latency of one hop between two processes through the deployment's router, with
the payload size of a State sample, at a given rate: the physical limit the pipeline is compared to.

    python bench/raw_hop.py [--rate 100] [--seconds 10]    prints p50/p99/max, writes results/raw_hop.json
"""

from __future__ import annotations

import argparse
import struct
import subprocess
import sys
import threading

import zenoh

from common import ROOT, free_port
from results_io import save

from blimp_core.base import config
from blimp_core.bus.session import open_router, zenoh_config
from blimp_core.base.messages import State
from blimp_core.base.timing import elapsed



def payload_size() -> int:
    s = State(seq=123456, stamp=1234.56, pose_seq=123456, x=0.1, y=0.2, z=1.5, psi=0.3, x_dot=0.01, y_dot=0.02,
              z_dot=0.03, psi_dot=0.04, s=0.15, r=0.25, s_dot=0.01, r_dot=0.02, stale=False, age=0.0)
    return len(s.encode())


def measure(rate: float, seconds: float) -> dict:
    from common import percentiles

    sets = [f'zenoh.connect=["tcp/127.0.0.1:{free_port()}"]', 'zenoh.namespace="rawhop"']
    dep = config.load(ROOT / "deploy/sim.toml", sets)
    router = open_router(dep["zenoh"])
    session = zenoh.open(zenoh_config(dep["zenoh"]))
    size = payload_size()
    delays: list[float] = []
    done = threading.Event()
    count = int(rate * seconds)

    def on_sample(sample) -> None:
        raw = sample.payload.to_bytes()
        (sent,) = struct.unpack_from("<d", raw)
        delays.append(elapsed() - sent)
        if len(delays) >= count:
            done.set()

    sub = session.declare_subscriber("bench/hop", on_sample)
    code = ("import struct, sys, threading, zenoh\n"
            "from blimp_core.base import config\n"
            "from blimp_core.bus.session import zenoh_config\n"
            "from blimp_core.base.timing import RateLoop, WallClock, elapsed\n"
            f"dep = config.load({str(ROOT / 'deploy/sim.toml')!r}, {sets!r})\n"
            "s = zenoh.open(zenoh_config(dep['zenoh']))\n"
            "pub = s.declare_publisher('bench/hop', congestion_control=zenoh.CongestionControl.DROP)\n"
            "threading.Event().wait(1.0)\n"  # let the route come up before the first timed sample
            f"loop = RateLoop(WallClock(), {1.0 / rate}, threading.Event())\n"
            f"pad = bytes({size} - 8)\n"
            f"for _ in range({count + 200}):\n"
            "    loop.sleep()\n"
            "    pub.put(struct.pack('<d', elapsed()) + pad)\n"
            "s.close()\n")
    child = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT)
    done.wait(seconds + 30)
    child.wait(30)
    sub.undeclare()
    session.close()
    router.close()
    return {"rate_hz": rate, "payload_bytes": size, **percentiles(delays[100:])}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rate", type=float, default=100.0)
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args(argv)
    result = save({"name": "raw_hop", **measure(args.rate, args.seconds)})
    print(f"raw Zenoh hop at {args.rate:.0f} Hz, {result['payload_bytes']} B: p50 {result['p50_ms']} ms, "
          f"p99 {result['p99_ms']} ms, max {result['max_ms']} ms")
    return result


if __name__ == "__main__":
    main()
