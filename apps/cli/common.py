"""What every command of `blimp` shares: one way to load a deployment, to pick its vehicle and to reach
its running stack, and one way to stop with an error (`CliError`: `main` says "error: ..." on stderr and
exits with its code; a ConfigError exits 2 the same way)."""

from __future__ import annotations

from blimp_core.base import config as configmod


class CliError(Exception):
    """A command that cannot go on: the message names what was wrong (and what to do); `code` the exit code."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(message)
        self.code = code


def load_deployment(args, running: bool = False, check_key: bool = True) -> configmod.Deployment:
    """The deployment of --config and --set (a bad one: ConfigError, exit 2); running: as its run on this
    machine uses it (its namespace and router, from the register of apps/cli/runs.py), to talk to that run."""
    from apps.cli.runs import reach

    deployment = configmod.load(args.config, args.set, check_key=check_key)
    return reach(args.config, args.set, deployment) if running else deployment


def vehicle_of(args, deployment: configmod.Deployment) -> str:
    """--vehicle, or the deployment's first; CliError when the deployment has no such vehicle."""
    vehicle = args.vehicle or deployment.vehicles[0]
    if vehicle not in deployment.vehicles:
        raise CliError(f"vehicle {vehicle!r} is not in {deployment.path} (vehicles: {deployment.vehicles})")
    return vehicle


def operator_link(deployment: configmod.Deployment):
    """The operator's way into the running stack (the launcher's socket, else a session of our own);
    CliError (exit 1) when there is none; a ConfigError (exit 2) when the operator's certificate is not good."""
    from apps.cli.operator_link import NoStack, OperatorLink

    try:
        return OperatorLink(deployment)
    except NoStack as err:
        raise CliError(str(err), 1) from None
