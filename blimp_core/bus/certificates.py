"""The deployment's TLS certificates, checked before anything connects.

Zenoh says nothing useful when a certificate is wrong: the client gives up with "Timeout!", the
router listens anyway. So each identity is checked here the way the TLS link will use it, by a real
handshake in memory (Python's ssl, OpenSSL) with the identity's certificate and key on both ends:
the key matches the certificate, it chains to the deployment's CA (tls_root_ca), it is valid now,
its common name is the identity (what the router's ACL grants rights to), the router's is a server's,
valid for every host name or address in the endpoints the nodes connect to, and every other is a
client's that could not pass for the router's. Each problem names the file,
what is wrong, and the command that remakes it.
"""

from __future__ import annotations

import os
import socket
import ssl
import tempfile
from dataclasses import dataclass
from pathlib import Path

from blimp_core.base.config import Deployment
from blimp_core.base.timing import epoch_seconds

EXPIRY_WARNING = 30 * 86400  # s: doctor warns when a certificate expires sooner


@dataclass(frozen=True)
class Finding:
    identity: str
    ok: bool
    detail: str  # what holds, or what is wrong
    fix: str = ""
    expiring: bool = False  # valid, but for less than EXPIRY_WARNING: doctor says so, a launch goes on


def identities(deployment: Deployment, host: str | None = None) -> list[str]:
    """The certificate identities a launcher on `host` (None: every host) needs: its processes' apps, the
    launcher's own, and the operator's (the blimp CLI's)."""
    apps = [spec["app"] for spec in deployment.processes.values() if host is None or spec["host"] == host]
    return list(dict.fromkeys(apps + ["launcher", "operator"]))


def router_hosts(deployment: Deployment) -> list[str]:
    """The host names and addresses the nodes reach the router by (those its certificate must name)."""
    hosts = []
    for endpoint in deployment["zenoh"]["connect"]:
        if endpoint.startswith("tls/"):
            address = endpoint[4:].split("#", 1)[0].split("?", 1)[0]
            host = address.rsplit(":", 1)[0].strip("[]")
            hosts.append(host)
    return list(dict.fromkeys(hosts))


def _remake(deployment: Deployment) -> str:
    z = deployment["zenoh"]
    hosts = "".join(f" --host {h}" for h in router_hosts(deployment) if h not in ("localhost", "127.0.0.1"))
    return f"deploy/make-certs.sh {z['tls_identity_dir']}{hosts} --force (then copy each host its files: docs/security.md)"


def check(deployment: Deployment, names: list[str], now: float | None = None) -> list[Finding]:
    """One Finding per identity in `names` (the router's also checked against router_hosts)."""
    z = deployment["zenoh"]
    if not z["tls_root_ca"]:
        return []
    now = epoch_seconds() if now is None else now
    ca = Path(z["tls_root_ca"])
    if not ca.is_file():
        return [Finding("ca", False, f"[zenoh] tls_root_ca: no file {ca}", _remake(deployment))]
    out = []
    for name in names:
        out.append(_check_one(deployment, ca, name, router_hosts(deployment) if name == "router" else [], now))
    return out


def problems(deployment: Deployment, names: list[str]) -> list[str]:
    """The failed checks as error lines (empty: all good); each says what to do. A certificate that
    merely expires soon is no error here (doctor warns of it)."""
    out = []
    for f in check(deployment, names):
        if not f.ok and not f.expiring:
            out.append(f"certificate of {f.identity}: {f.detail}; fix: {f.fix}")
    return out


def launch_problems(deployment: Deployment, host: str | None = None) -> list[str]:
    """What a launcher on `host` checks before it starts anything: its processes' identities and its
    own; the operator's too when it is on this machine (the launcher serves the operator's session)."""
    names = identities(deployment, host)
    operator = Path(deployment["zenoh"]["tls_identity_dir"] or ".") / "operator.pem"
    if not operator.is_file():
        names.remove("operator")
    return problems(deployment, names)


def _check_one(deployment: Deployment, ca: Path, name: str, hosts: list[str], now: float) -> Finding:
    """The router's certificate checked as the nodes' TLS sees it (a server's, valid at each of `hosts`);
    any other as the router sees it (a client's), and refused when it could also pass for the router's
    (server use and the router's host names: its holder could pose as the router to every node)."""
    folder = Path(deployment["zenoh"]["tls_identity_dir"] or ".")
    cert, key = folder / f"{name}.pem", folder / f"{name}.key"
    fix = _remake(deployment)
    for path in (cert, key):
        if not path.is_file():
            return Finding(name, False, f"no file {path}", fix)
    router = name == "router"
    try:
        server = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        server.load_cert_chain(cert, key)
        client = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        if router:  # the client verifies it: chain, dates, server use, host names
            client.load_verify_locations(ca)
        else:  # the router verifies it: chain, dates, client use
            server.verify_mode = ssl.CERT_REQUIRED
            server.load_verify_locations(ca)
            client.check_hostname = False
            client.verify_mode = ssl.CERT_NONE
            client.load_cert_chain(cert, key)
    except ssl.SSLError as err:
        why = "its key does not match it" if "KEY_VALUES_MISMATCH" in str(err) else f"not usable ({err.reason or err})"
        return Finding(name, False, f"{cert}: {why}", fix)
    except OSError as err:
        return Finding(name, False, f"cannot read {cert} or {key} ({err.strerror})", fix)
    peer = None
    for host in (hosts or [None]) if router else [None]:
        client.check_hostname = router and host is not None
        error, peer = _handshake(server, client, host, seen_by_client=router)
        if error:
            if "expired" in error or "not yet valid" in error:
                error = f"{error} (valid {_dates(peer or _decode(cert))})"
            if "local issuer" in error or "self-signed" in error or "self signed" in error:
                error = f"{error}: it is not signed by the CA {ca}"
            if "mismatch" in error:
                error = f"{error}; the nodes connect to the router at {host} ([zenoh] connect)"
            if "unsupported certificate purpose" in error:
                error = f"{error}: it is not a {'server' if router else 'client'}'s certificate"
            return Finding(name, False, f"{cert}: {error}", fix)
    if not router and _passes_for_router(deployment, ca, cert, key):
        return Finding(name, False, f"{cert}: it could pass for the router's (server use and the router's host "
                       f"names): whoever holds it could pose as the router to every node", fix)
    subject = dict(pair[0] for pair in peer.get("subject", ()))
    if subject.get("commonName") != name:
        return Finding(name, False, f"{cert}: common name {subject.get('commonName')!r}, the ACL knows this identity as "
                       f"{name!r}", fix)
    expires = ssl.cert_time_to_seconds(peer["notAfter"])
    days = (expires - now) / 86400
    detail = f"{cert}: signed by {ca.name}, valid until {peer['notAfter']} ({days:.0f} days), " + (
        f"the router's, for {', '.join(hosts)}" if router and hosts else "the router's" if router else "a client's")
    if expires - now < EXPIRY_WARNING:
        return Finding(name, False, f"{cert} expires in {days:.1f} days ({peer['notAfter']})", fix, expiring=True)
    return Finding(name, True, detail)


def _passes_for_router(deployment: Deployment, ca: Path, cert: Path, key: Path) -> bool:
    """Whether a node's TLS would take this certificate for the router's at the router's address."""
    server = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    server.load_cert_chain(cert, key)
    client = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    client.load_verify_locations(ca)
    return any(not _handshake(server, client, host, seen_by_client=True)[0]
               for host in router_hosts(deployment) or ["localhost"])


def _handshake(server_ctx: ssl.SSLContext, client_ctx: ssl.SSLContext, host: str | None,
               seen_by_client: bool = True) -> tuple[str, dict | None]:
    """A TLS handshake between the two contexts in memory: ("", the certificate one end saw of the
    other: the server's as the client saw it, or the client's as the server did) or (what failed, None)."""
    c_in, c_out, s_in, s_out = ssl.MemoryBIO(), ssl.MemoryBIO(), ssl.MemoryBIO(), ssl.MemoryBIO()
    client = client_ctx.wrap_bio(c_in, c_out, server_hostname=host or "blimp")
    server = server_ctx.wrap_bio(s_in, s_out, server_side=True)
    done = {"client": False, "server": False}
    for _ in range(20):
        for side, obj in (("client", client), ("server", server)):
            if done[side]:
                continue
            try:
                obj.do_handshake()
                done[side] = True
            except (ssl.SSLWantReadError, ssl.SSLWantWriteError):
                pass
            except ssl.SSLCertVerificationError as err:
                return (err.verify_message or str(err)).rstrip("."), None
            except ssl.SSLError as err:
                return f"the TLS handshake fails ({err.reason or err})", None
        s_in.write(c_out.read())
        c_in.write(s_out.read())
        if all(done.values()):
            return "", (client if seen_by_client else server).getpeercert()
    return "the TLS handshake does not finish", None


def router_problem(section: dict) -> str | None:
    """Why a node's TLS refuses what answers at the router's tls/ endpoints of a [zenoh] section: a
    certificate that is not a server's of the deployment's CA valid at that address (another identity's,
    shown by something posing as the router). None when nothing answers, or what answers would be taken."""
    for endpoint in section["connect"]:
        if not endpoint.startswith("tls/"):
            continue
        host, _, port = endpoint[4:].split("#", 1)[0].split("?", 1)[0].rpartition(":")
        host = host.strip("[]")
        context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        try:
            context.load_verify_locations(section["tls_root_ca"])
            with socket.create_connection((host, int(port)), timeout=2.0) as raw:
                with context.wrap_socket(raw, server_hostname=host):
                    pass
        except ssl.SSLCertVerificationError as err:
            return (f"{endpoint} answers with the certificate of {_shown(host, int(port))!r}, which no node takes for "
                    f"the router's ({(err.verify_message or str(err)).rstrip('.')}): whatever listens there poses as "
                    "the router, so stop it; or the certificates are from an older deploy/make-certs.sh, which made "
                    "every identity a server: remake them (docs/security.md)")
        except (ssl.SSLError, OSError, ValueError):  # nothing there, or the router (it wants our certificate)
            continue
    return None


def _shown(host: str, port: int) -> str:
    """The common name of the certificate a TLS server shows (unverified: to name what it claims to be)."""
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    context.check_hostname = False
    context.verify_mode = ssl.CERT_NONE
    try:
        with socket.create_connection((host, port), timeout=2.0) as raw:
            with context.wrap_socket(raw, server_hostname=host) as tls:
                der = tls.getpeercert(binary_form=True)
    except (ssl.SSLError, OSError):
        return "?"
    with tempfile.NamedTemporaryFile("w", suffix=".pem", delete=False) as pem:
        pem.write(ssl.DER_cert_to_PEM_cert(der))
    try:
        info = _decode(Path(pem.name))
    finally:
        os.unlink(pem.name)
    return dict(pair[0] for pair in info.get("subject", ())).get("commonName", "?")


def _decode(cert: Path) -> dict:
    try:
        return ssl._ssl._test_decode_cert(str(cert))  # CPython's own PEM reader (the ssl tests use it)
    except (ssl.SSLError, AttributeError, OSError):
        return {}


def _dates(info: dict) -> str:
    return f"{info.get('notBefore', '?')} to {info.get('notAfter', '?')}"
