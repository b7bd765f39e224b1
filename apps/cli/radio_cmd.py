"""`blimp radio provision`: a new radio key for a blimp, written for this user alone, and how to build
and flash the board with it."""

from __future__ import annotations

from apps.cli.common import CliError, load_deployment, vehicle_of
from blimp_core.base import config as configmod


def cmd_radio(args) -> int:
    """blimp radio provision: a new radio key for the blimp of a deployment, and how to flash it."""
    import os
    from pathlib import Path

    deployment = load_deployment(args, check_key=False)
    vehicle = vehicle_of(args, deployment)
    path = Path(args.key_file) if args.key_file else configmod.radio_key_path(deployment, vehicle)
    if path is None:
        raise CliError(f"{args.config}: [radio_bridge] key_file is empty: set it (e.g. key_file = "
                       f"\"keys/{vehicle}.key\", relative to the file's folder) or give --key-file")
    if path.exists() and not args.force:
        raise CliError(f"{path} exists: it is the key the blimp is flashed with; --force makes a new one (then "
                       "flash the blimp again)")
    key = os.urandom(16)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # a secret: this user only
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    os.chmod(path, 0o600)
    # the key itself is never printed (a terminal's scroll-back, a shared screen) nor put on a make line
    # (ps shows every user the arguments): the Makefile reads the file
    print(f"radio key written to {path} (mode 600; keep it out of version control)")
    print(f"build the board of {vehicle} with the same key:" if len(deployment.vehicles) > 1 else
          "build the blimp's board with the same key:")
    keyed = f"firmware/build/keyed-{path.stem}"
    print(f"  Fio:  make -C firmware -B avr KEY={path.resolve()}     -> {keyed}/avr/blimp-fio.hex")
    print(f"  V2:   make -C firmware -B stm32 KEY={path.resolve()}   -> {keyed}/stm32f103/blimp-v2.bin")
    print(f"then flash it (firmware/README.md; {keyed} is yours alone, 0700): the radio bridge opens a session "
          "with it at start")
    return 0
