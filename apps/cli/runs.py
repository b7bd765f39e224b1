"""Each run on a network of its own: its own Zenoh namespace, and the register that lets the CLI find it.

Two stacks whose nodes share a router and a namespace hear each other: two simulators' poses reach one
estimator, two chains' commands one board. So every run a launcher starts gets a Zenoh namespace made
from its run id (`run-<16 hex>`: every key on the wire is then `run-<id>/blimp/...`), unless the user
pins one (a non-empty [zenoh] namespace in the file, or --set zenoh.namespace=..., "" for the bare keys
an outside tool may want). A deployment over several machines keeps the file's namespace: each
machine's launcher must use the same one, and the router's port, taken by one stack only, keeps two such
deployments apart.

While it runs, the launcher keeps a file in this user's private runtime folder saying where its run
listens (namespace, router endpoints, run directory). `blimp status`, `blimp mission` and `blimp fault`
read it to reach the run of the deployment file they are given, so the namespace (and a router port
moved because the file's was taken) is never typed; with two runs of one file they ask which.
"""

from __future__ import annotations

import fcntl
import json
import os
import stat
import tempfile
import uuid
from pathlib import Path

from blimp_core.base import config as configmod
from blimp_core.base.config import ConfigError, Deployment, parse_override

REGISTER = "runs"  # the folder of the register, inside the runtime folder


class UnsafeFolder(PermissionError):
    """The runtime folder is not this user's alone (the CLI says so and exits 2)."""


def runtime_folder() -> Path:
    """This user's private folder for the port lock, the operator's sockets and the register of runs.

    $XDG_RUNTIME_DIR/blimp when the session has one (the login manager makes it, 0700, for this user
    alone). Else a folder in /tmp under a random name (mkdtemp), found again through a pointer file in
    ~/.cache/blimp: a fixed name in /tmp (/tmp/blimp-<uid>) is one another user can make first and serve a
    socket in. Whichever it is, it is checked at each use: a real folder (no symbolic link), owned by this
    user, mode 0700; UnsafeFolder, naming it and how to mend it, when it is not."""
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg:
        folder = Path(xdg) / "blimp"
        try:
            folder.mkdir(mode=0o700, exist_ok=True)
        except OSError as err:
            raise UnsafeFolder(f"cannot make {folder} ({err.strerror}): set XDG_RUNTIME_DIR to a folder of yours") from None
        return private(folder, "XDG_RUNTIME_DIR")
    return _temporary_folder()


def private(folder: Path, where: str) -> Path:
    """`folder`, when it is a real folder of this user's that nobody else may enter; else UnsafeFolder."""
    try:
        info = folder.lstat()
    except OSError as err:
        raise UnsafeFolder(f"{folder} ({where}): {err.strerror}") from None
    if stat.S_ISLNK(info.st_mode) or not stat.S_ISDIR(info.st_mode):
        raise UnsafeFolder(f"{folder} ({where}) is not a folder but a link or a file; remove it")
    if info.st_uid != os.getuid() or stat.S_IMODE(info.st_mode) & 0o077:
        raise UnsafeFolder(f"{folder} ({where}) is not this user's alone (owner uid {info.st_uid}, mode "
                           f"{stat.S_IMODE(info.st_mode):o}): another user could serve a socket there; remove it, "
                           "or set XDG_RUNTIME_DIR to a private folder")
    return folder


def _temporary_folder() -> Path:
    """The mkdtemp folder this user's pointer names, made (and the pointer written) under a lock when
    there is none or it is gone (a reboot empties /tmp)."""
    home = Path.home() / ".cache" / "blimp"
    try:
        home.mkdir(mode=0o700, parents=True, exist_ok=True)
        private(home, "the pointer's folder")
        with open(home / "runtime.lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # two launches at once must agree on one folder (one port lock)
            pointer = home / "runtime"
            try:
                named = Path(pointer.read_text().strip())
                if named.is_absolute() and named.parent == Path(tempfile.gettempdir()) and named.exists():
                    return private(named, f"named in {pointer}")
            except FileNotFoundError:
                pass
            folder = Path(tempfile.mkdtemp(prefix=f"blimp-{os.getuid()}-"))  # 0700, a name nobody can foresee
            partial = pointer.with_suffix(".part")
            partial.write_text(str(folder))
            partial.replace(pointer)
            return folder
    except OSError as err:
        if isinstance(err, UnsafeFolder):
            raise
        raise UnsafeFolder(f"cannot keep this user's runtime folder under {home} ({err.strerror}); set "
                           "XDG_RUNTIME_DIR to a private folder") from None


def new_run_id(deployment: Deployment) -> str:
    """A run's id: new for each run, but for a deployment over several machines, whose launchers (one a
    machine) fly one run: the id each of them derives alike from the deployment's name, namespace and
    router endpoints, so every node of it takes the others' samples as its run's."""
    if several_hosts(deployment):
        z = deployment["zenoh"]
        return str(uuid.uuid5(uuid.NAMESPACE_URL, json.dumps([deployment.name, z["namespace"], z["connect"]])))
    return str(uuid.uuid4())


def namespace_of(run_id: str) -> str:
    """The Zenoh namespace of a run (a key chunk: letters, digits and '-')."""
    return "run-" + run_id.replace("-", "")[:16]


def namespace_pinned(deployment: Deployment) -> bool:
    """Whether the user chose the namespace: in the file (non-empty) or with --set (any value)."""
    return bool(deployment["zenoh"]["namespace"]) or any(
        parse_override(text)[0] == ["zenoh", "namespace"] for text in deployment.overrides)


def several_hosts(deployment: Deployment) -> bool:
    return len({spec["host"] for spec in deployment.started().values()}) > 1


def isolate(config_path: str | Path, sets: list[str], deployment: Deployment, run_id: str) -> Deployment:
    """The deployment on the run's own namespace (appended to `sets`), unless the user pinned one or it
    runs over several machines (then as it is)."""
    if namespace_pinned(deployment) or several_hosts(deployment):
        return deployment
    sets.append(f'zenoh.namespace="{namespace_of(run_id)}"')
    return configmod.load(config_path, sets)


class Registration:
    """The register's entry of one running run, removed when it stops (a SIGKILLed launcher leaves it:
    readers skip an entry whose launcher is gone)."""

    def __init__(self, deployment: Deployment, run_id: str, run_dir: Path):
        self.path = None
        try:
            folder = runtime_folder() / REGISTER
            folder.mkdir(mode=0o700, exist_ok=True)
        except PermissionError:  # said by the port lock and the operator's socket, which need the folder
            return
        self.path = folder / f"{run_id}.json"
        entry = {"pid": os.getpid(), "config": str(Path(deployment.path).resolve()), "deployment": deployment.name,
                 "namespace": deployment["zenoh"]["namespace"], "connect": list(deployment["zenoh"]["connect"]),
                 "run_dir": str(Path(run_dir).resolve()), "run_id": run_id}
        partial = self.path.with_suffix(".part")
        partial.write_text(json.dumps(entry))
        partial.replace(self.path)  # whole or absent for a reader

    def withdraw(self) -> None:
        if self.path is not None:
            self.path.unlink(missing_ok=True)
            self.path = None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def running(deployment: Deployment) -> list[dict]:
    """The register's entries of the runs of this deployment file now running on this machine."""
    try:
        folder = runtime_folder() / REGISTER
    except PermissionError:
        return []
    config = str(Path(deployment.path).resolve())
    found = []
    for path in sorted(folder.glob("*.json")):
        try:
            entry = json.loads(path.read_text())
            mine = entry["config"] == config
            pid = int(entry["pid"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if mine and _alive(pid):
            found.append(entry)
    return found


def reach(config_path: str | Path, sets: list[str], deployment: Deployment) -> Deployment:
    """The deployment as its running run on this machine uses it (namespace and router endpoints from the
    register), for the CLI's requests; as it is when the user pinned the namespace or none runs here
    (another machine's stack, or none: the CLI then says so). ConfigError when several run and the user
    must choose."""
    if namespace_pinned(deployment):
        return deployment
    runs = running(deployment)
    if not runs:
        return deployment
    if len(runs) > 1:
        listed = "; ".join(f"{r['run_dir']}: --set zenoh.namespace={r['namespace']}" for r in runs)
        raise ConfigError(f"{deployment.path}: {len(runs)} runs of it are running here; choose one ({listed})")
    entry = runs[0]
    extra = [f"zenoh.namespace={json.dumps(entry['namespace'])}"]
    if not any(parse_override(text)[0] == ["zenoh", "connect"] for text in sets):
        extra.append(f"zenoh.connect={json.dumps(entry['connect'])}")
    return configmod.load(config_path, list(sets) + extra)
