"""Raw Zenoh: the CPU one put costs the publishing process (its Zenoh threads included), without a
subscriber and with one in another session, for a payload of a State's size (is an
output nobody subscribes to worth keeping off Zenoh?), and what reading the publisher's matching
status costs.

    python bench/put_cost.py [--puts 20000]    prints the figures, writes results/put_cost.json
"""

from __future__ import annotations

import argparse
import json
import time

import zenoh

from common import free_port
from results_io import save

from blimp_core.base.timing import elapsed


def session(port: int, listen: bool) -> zenoh.Session:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"] if listen else []))
    c.insert_json5("connect/endpoints", json.dumps([] if listen else [f"tcp/127.0.0.1:{port}"]))
    return zenoh.open(c)


def cpu_per_put(pub, payload: bytes, puts: int) -> float:
    cpu = time.process_time()  # the whole process: the put's own call and the Zenoh threads that send it
    for _ in range(puts):
        pub.put(payload)
    return (time.process_time() - cpu) / puts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--puts", type=int, default=20000)
    args = parser.parse_args()
    port = free_port()
    a, b = session(port, True), session(port, False)
    pause = 1.0  # s for the sessions (and then the subscriber) to be routed
    start = elapsed()
    while elapsed() - start < pause:
        a.liveliness().get("nothing/*", timeout=0.1)
    pub = a.declare_publisher("bench/put_cost")
    payload = bytes(224)  # a State sample's size (bench/raw_hop.py)
    alone = cpu_per_put(pub, payload, args.puts)
    got = [0]
    sub = b.declare_subscriber("bench/put_cost", lambda s: got.__setitem__(0, got[0] + 1))
    while not pub.matching_status.matching:
        a.liveliness().get("nothing/*", timeout=0.1)
    matched = cpu_per_put(pub, payload, args.puts)
    start = elapsed()
    for _ in range(args.puts):
        pub.matching_status.matching
    matching = (elapsed() - start) / args.puts
    sub.undeclare()
    a.close()
    b.close()
    result = {"name": "put_cost", "puts": args.puts, "payload_bytes": len(payload),
              "cpu_us_per_put_no_subscriber": round(alone * 1e6, 2),
              "cpu_us_per_put_one_subscriber": round(matched * 1e6, 2),
              "us_per_matching_status": round(matching * 1e6, 2)}
    print(json.dumps(save(result), indent=2))


if __name__ == "__main__":
    main()
