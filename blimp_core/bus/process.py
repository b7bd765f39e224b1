"""The entry point of every process the launcher starts (`python -m apps.<app>`): the standard
arguments, the deployment loaded and checked (a bad one said, exit 2), the node made, built and run."""

from __future__ import annotations

import argparse
import logging
import sys
from typing import Any, Callable

from blimp_core.base import config as configmod
from blimp_core.bus.certificates import problems as certificate_problems
from blimp_core.bus.node import Node
from blimp_core.bus.stopping import end_process


def process_arguments(app: str, argv: list[str] | None, process: str | None = None
                      ) -> tuple[argparse.Namespace, configmod.Deployment]:
    """The standard arguments of a process the launcher starts (--config, --process, --set), logging set
    up, and the deployment loaded and validated (a bad one: the error said, exit 2). process: the
    default --process (the app's name; None: required)."""
    parser = argparse.ArgumentParser(prog=f"python -m apps.{app}")
    parser.add_argument("--config", required=True, help="deployment file (deploy/*.toml)")
    parser.add_argument("--process", required=process is None, default=process,
                        help="process name in the deployment's [processes]")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        return args, configmod.load(args.config, args.set)
    except configmod.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


def app_main(app: str, build: Callable[[Node, dict[str, Any]], None], argv: list[str] | None = None, *,
             follows_clock: bool) -> None:
    """Entry point of every `python -m apps.<app>`: parse the standard arguments, load and validate
    the deployment, make the node, let `build` declare its inputs/outputs, run, exit (2 when the deployment,
    or what `build` finds in it, cannot run: a ConfigError, said). `follows_clock`:
    the module's FOLLOWS_CLOCK, which the composer and the in-process graph read too."""
    args, deployment = process_arguments(app, argv, process=app)
    proc = deployment.processes.get(args.process)
    vehicle = proc["vehicle"] if proc else deployment.vehicles[0]
    bad = certificate_problems(deployment, [proc["app"] if proc else app])
    if bad:  # said here, not as Zenoh's "Timeout!" after 15 s (and no restart would mend it)
        print("\n".join(f"error: {line}" for line in bad), file=sys.stderr)
        sys.exit(2)
    try:
        node = Node(args.process, deployment, vehicle, follows_clock=follows_clock)
    except configmod.ConfigError as err:  # e.g. a TLS certificate missing
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    try:
        build(node, deployment.sections.get(app, {}))
        code = node.run()
    except configmod.ConfigError as err:  # what the node's own section names cannot run (a script, a mission)
        print(f"error: {err}", file=sys.stderr)
        code = 2
    finally:
        node.close()
    end_process(code)
