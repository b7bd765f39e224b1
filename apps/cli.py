"""The `blimp` command."""

from __future__ import annotations

import argparse
import sys

from blimp_core import __version__
from blimp_core import config as configmod


def _load(args) -> configmod.Deployment:
    try:
        return configmod.load(args.config, args.set)
    except configmod.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


def cmd_launch(args) -> int:
    from apps.launcher import Launcher, new_run_dir

    deployment = _load(args)
    run_dir = new_run_dir(deployment, args.out)
    return Launcher(deployment, run_dir).run()


def cmd_status(args) -> int:
    from apps.status import NoStack, collect, format_table

    deployment = _load(args)
    try:
        print(format_table(collect(deployment, args.timeout)))
    except NoStack as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    return 0


def cmd_version(args) -> int:
    import importlib.metadata as md

    deps = ", ".join(f"{name} {md.version(name)}" for name in ("eclipse-zenoh", "rerun-sdk", "numpy", "msgpack"))
    print(f"blimp {__version__} ({deps})")
    return 0


def _with_config(p: argparse.ArgumentParser, default: str | None) -> None:
    if default is None:
        p.add_argument("config", help="deployment file, e.g. deploy/demo.toml")
    else:
        p.add_argument("--config", default=default, help=f"deployment file (default {default})")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one value of the deployment file (repeatable)")


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="blimp", description="Indoor blimp control stack")
    sub = top.add_subparsers(dest="command", required=True)
    p = sub.add_parser("launch", help="start a deployment's processes and supervise them")
    _with_config(p, None)
    p.add_argument("--out", help="run directory (default: a new one under [deployment] run_root)")
    p.set_defaults(func=cmd_launch)
    p = sub.add_parser("status", help="table of the live nodes of a running deployment")
    _with_config(p, "deploy/demo.toml")
    p.add_argument("--timeout", type=float, default=1.0, help="s to wait for answers")
    p.set_defaults(func=cmd_status)
    p = sub.add_parser("version", help="print the versions")
    p.set_defaults(func=cmd_version)
    return top


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    sys.exit(args.func(args))


if __name__ == "__main__":
    main()
