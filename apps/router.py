"""The Zenoh router of a deployment: every node connects here (Zenoh's wheel runs in router mode;
no zenohd binary is packaged). Peers learn each other through it and then talk directly."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from blimp_core import config as configmod
from blimp_core.bus import open_router


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m apps.router")
    parser.add_argument("--config", required=True)
    parser.add_argument("--process", default="router")
    parser.add_argument("--set", action="append", default=[])
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        deployment = configmod.load(args.config, args.set)
    except configmod.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    listen = deployment["router"]["listen"] or deployment["zenoh"]["connect"]
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = open_router(deployment["zenoh"], listen, deployment["router"]["acl"])
    except configmod.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    logging.getLogger("blimp.router").info("router listening on %s%s", ", ".join(listen),
                                           f", access control {deployment['router']['acl']}"
                                           if deployment["router"]["acl"] else "")
    try:
        while not stop.wait(0.5):  # a timeout keeps signal delivery prompt
            pass
    finally:
        session.close()


if __name__ == "__main__":
    main()
