"""The floor every multi-process figure is divided by: a zenoh-python ping-pong
between two processes through a router in a third, as the deployment's nodes talk (peers connected to
the router), with a State-sized payload. The pinger puts, the ponger's callback puts it back, the
pinger's callback takes it: per round trip each side does one put and handles one delivery, which is
the least a node does for one message of the chain before any of our code runs.

    python bench/floor.py [--rate 100] [--count 2000]   writes results/floor.json

Figures: round-trip time (p50, p99) at `rate` and flat out (the next ping as soon as the pong came),
and the CPU of the two sides per round trip (getrusage of each process, Zenoh's threads included;
the router's apart): `cpu_us_per_message` is the CPU one message costs its sender and its receiver,
half of both sides' CPU per round trip.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import threading

import zenoh

from common import ROOT, free_port, percentiles
from raw_hop import payload_size
from results_io import save

from blimp_core.base import config
from blimp_core.bus.session import zenoh_config
from blimp_core.base.timing import RateLoop, WallClock, elapsed

ROUTER = ("import sys, threading\n"
          "from blimp_core.base import config\n"
          "from blimp_core.bus.session import open_router\n"
          "dep = config.load(sys.argv[1], sys.argv[2:])\n"
          "r = open_router(dep['zenoh'])\n"
          "print('up', flush=True)\n"
          "sys.stdin.read()\n"
          "r.close()\n")
PONGER = ("import resource, sys, threading, zenoh\n"
          "from blimp_core.base import config\n"
          "from blimp_core.bus.session import zenoh_config\n"
          "dep = config.load(sys.argv[1], sys.argv[2:])\n"
          "s = zenoh.open(zenoh_config(dep['zenoh']))\n"
          "pub = s.declare_publisher('bench/pong')\n"
          "sub = s.declare_subscriber('bench/ping', lambda sample: pub.put(sample.payload.to_bytes()))\n"
          "print('up', flush=True)\n"
          "sys.stdin.readline()\n"
          "u = resource.getrusage(resource.RUSAGE_SELF)\n"
          "print(u.ru_utime + u.ru_stime, flush=True)\n"
          "sys.stdin.readline()\n"
          "u = resource.getrusage(resource.RUSAGE_SELF)\n"
          "print(u.ru_utime + u.ru_stime, flush=True)\n"
          "s.close()\n")


def cpu_self() -> float:
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def ping_pong(rate: float | None, count: int) -> dict:
    """`count` round trips at `rate` Hz (None: flat out): RTT percentiles, CPU per round trip each side."""
    sets = [f'zenoh.connect=["tcp/127.0.0.1:{free_port()}"]', 'zenoh.namespace="floor"']
    deploy = str(ROOT / "deploy/sim.toml")
    router = subprocess.Popen([sys.executable, "-c", ROUTER, deploy, *sets], cwd=ROOT, stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    router.stdout.readline()
    ponger = subprocess.Popen([sys.executable, "-c", PONGER, deploy, *sets], cwd=ROOT, stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    ponger.stdout.readline()
    dep = config.load(deploy, sets)
    session = zenoh.open(zenoh_config(dep["zenoh"]))
    pad = bytes(payload_size())
    came = threading.Event()
    sub = session.declare_subscriber("bench/pong", lambda sample: came.set())
    pub = session.declare_publisher("bench/ping")
    for _ in range(200):  # until the route is up, and warm
        came.clear()
        pub.put(pad)
        came.wait(1.0)
    ponger.stdin.write("\n")
    ponger.stdin.flush()
    pong_before = float(ponger.stdout.readline())
    before = cpu_self()
    loop = RateLoop(WallClock(), 1.0 / rate, threading.Event()) if rate else None
    trips = []
    for _ in range(count):
        if loop is not None:
            loop.sleep()
        came.clear()
        sent = elapsed()
        pub.put(pad)
        if came.wait(1.0):
            trips.append(elapsed() - sent)
    pinger_cpu = cpu_self() - before
    ponger.stdin.write("\n")
    ponger.stdin.flush()
    ponger_cpu = float(ponger.stdout.readline()) - pong_before
    sub.undeclare()
    session.close()
    for child in (ponger, router):
        child.stdin.close()
        child.wait(30)
    n = max(1, len(trips))
    return {"rate_hz": rate or "flat out", "round_trips": len(trips), "rtt": percentiles(trips),
            "pinger_cpu_us_per_round_trip": round(1e6 * pinger_cpu / n, 1),
            "ponger_cpu_us_per_round_trip": round(1e6 * ponger_cpu / n, 1),
            "cpu_us_per_message": round(1e6 * (pinger_cpu + ponger_cpu) / (2 * n), 1)}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rate", type=float, default=100.0)
    parser.add_argument("--count", type=int, default=2000)
    args = parser.parse_args(argv)
    paced, flat = ping_pong(args.rate, args.count), ping_pong(None, args.count)
    result = save({"name": "floor", "payload_bytes": payload_size(), "paced": paced, "flat_out": flat,
                   "note": "the two sides' CPU per round trip each include one put and one delivered callback; the "
                           "router's CPU is not counted"})
    for run in (paced, flat):
        print(f"ping-pong {run['rate_hz']}{' Hz' if run is paced else ''}: RTT p50 {run['rtt'].get('p50_ms')} ms, p99 "
              f"{run['rtt'].get('p99_ms')} ms; CPU per round trip {run['pinger_cpu_us_per_round_trip']} us (pinger), "
              f"{run['ponger_cpu_us_per_round_trip']} us (ponger); {run['cpu_us_per_message']} us per message")
    print(json.dumps({"written": "floor.json"}))
    return result


if __name__ == "__main__":
    main()
