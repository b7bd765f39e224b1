"""Zenoh sessions as a deployment's [zenoh] section makes them: the configuration (mode, endpoints,
namespace, lease, mutual TLS with a process's identity), the router's session with its access control,
and Zenoh's errors said for a person."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import zenoh

from blimp_core.base import config as configmod
from blimp_core.bus.certificates import router_problem


def zenoh_config(section: dict[str, Any], *, mode: str | None = None, listen: list[str] | None = None,
                 connect: list[str] | None = None, namespace: bool = True, identity: str = "operator",
                 wait_for_router: float = 0.0) -> zenoh.Config:
    """A zenoh.Config from the deployment's [zenoh] section (values are JSON5 in Zenoh's API). With
    tls_root_ca set, every link is mutual TLS with the certificate of `identity` (the common name
    the router's access control knows it by). A client waits up to `wait_for_router` s for the
    router (processes started with it); 0: fails at once (a CLI asking a stack that is not there)."""
    mode = mode or section["mode"]
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    if mode != "client":
        cfg.insert_json5("listen/endpoints", json.dumps(section["listen"] if listen is None else listen))
    cfg.insert_json5("connect/endpoints", json.dumps(section["connect"] if connect is None else connect))
    if mode == "client" and wait_for_router > 0:
        cfg.insert_json5("connect/timeout_ms", json.dumps(int(wait_for_router * 1000)))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(section["multicast_scouting"]))
    cfg.insert_json5("transport/link/tx/lease", json.dumps(section["lease_ms"]))
    if namespace and section["namespace"]:
        cfg.insert_json5("namespace", json.dumps(section["namespace"]))
    if section["tls_root_ca"]:
        tls = "transport/link/tls/"
        cfg.insert_json5(tls + "root_ca_certificate", json.dumps(_tls_file(section["tls_root_ca"], "tls_root_ca")))
        cfg.insert_json5(tls + "enable_mtls", "true")
        folder = Path(section["tls_identity_dir"] or ".")
        cert = _tls_file(str(folder / f"{identity}.pem"), "tls_identity_dir")
        key = _tls_file(str(folder / f"{identity}.key"), "tls_identity_dir")
        for side in ("connect", "listen") if mode != "client" else ("connect",):
            cfg.insert_json5(tls + f"{side}_certificate", json.dumps(cert))
            cfg.insert_json5(tls + f"{side}_private_key", json.dumps(key))
    return cfg


def _tls_file(path: str, key: str) -> str:
    if not Path(path).is_file():
        raise configmod.ConfigError(f"[zenoh] {key}: no file {path} (make the certificates with deploy/make-certs.sh)")
    return str(Path(path).resolve())


def open_router(section: dict[str, Any], listen: list[str] | None = None, acl: str = "") -> zenoh.Session:
    """A Zenoh router session for the deployment's [zenoh] section: listening where the nodes connect
    (or on `listen`), connecting nowhere, without a namespace of its own (it routes the nodes'); with
    `acl`, a JSON5 file of Zenoh's access_control block, enforced on every message through it."""
    cfg = zenoh_config(section, mode="router", listen=listen or section["connect"], connect=[], namespace=False,
                       identity="router")
    if acl:
        try:
            cfg.insert_json5("access_control", Path(acl).read_text())
        except OSError as err:
            raise configmod.ConfigError(f"[router] acl: cannot read {acl} ({err.strerror})") from None
        except zenoh.ZError as err:
            raise configmod.ConfigError(f"[router] acl: {acl} is not a valid access_control block: "
                                        f"{zenoh_message(err)}") from None
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as err:
        if not acl or "Access control" not in str(err):
            raise
        raise configmod.ConfigError(f"[router] acl: {acl}: {zenoh_message(err)}") from None


ROUTER_WAIT = 15.0  # s a client node or the launcher waits for the router started just before it


def open_session(section: dict[str, Any], **options: Any) -> zenoh.Session:
    """zenoh.open(zenoh_config(section, **options)); on mutual TLS, a session that cannot open because
    what answers at the router's endpoints is not the router (its certificate refused) is a ConfigError
    saying so (Zenoh itself says only "Timeout!")."""
    try:
        return zenoh.open(zenoh_config(section, **options))
    except zenoh.ZError:
        why = router_problem(section) if section["tls_root_ca"] else None
        if why is None:
            raise
        raise configmod.ConfigError(f"refused the router: {why}") from None


def zenoh_message(err: Exception) -> str:
    """A Zenoh error for a person: without the Rust source location it ends with (" at /root/.cargo/git/
    checkouts/zenoh-.../orchestrator.rs:447.")."""
    return re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(err)).strip()
