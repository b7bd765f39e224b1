"""The live view in a browser (blimp sim --web, blimp launch --web): Rerun's gRPC server and web viewer
on this machine's loopback, the run's nodes streaming to it, the project's layout sent first.

`rerun --serve-web` (the binary of the rerun-sdk wheel) holds the stream for any page that opens
later and serves the viewer's page; the nodes add a gRPC sink to their recording files
([recording] viewer), and the blueprint of blimp_core/bus/recording.py goes to the server as the
application's default, so the page opens with the run's layout, not Rerun's guess. Loopback only: the
stream carries the whole flight and has no access control (another machine reaches it with an SSH
tunnel of the two ports). The view ends with the run; the recording stays (rerun RUN/recording.rrd).
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
import urllib.parse
from pathlib import Path

import rerun as rr

from apps.cli.ports import free_port, listening
from blimp_core.bus.recording import APPLICATION_ID, blueprint, rerun_cli
from blimp_core.base.timing import elapsed

HOST = "127.0.0.1"
START_TIMEOUT = 20.0  # s for the server to listen (it starts in ~0.3 s here)


class WebViewError(RuntimeError):
    """The web viewer did not start (its port taken, the rerun binary missing)."""


class WebView:
    """A running `rerun --serve-web`: grpc_url for the nodes, url for the browser; close() stops it."""

    def __init__(self, vehicles: list[str], log_path: Path, web_port: int = 0):
        grpc_port = free_port(HOST)
        web_port = web_port or free_port(HOST)
        self.grpc_url = f"rerun+http://{HOST}:{grpc_port}/proxy"
        self.url = f"http://{HOST}:{web_port}/?url={urllib.parse.quote(self.grpc_url, safe='')}"
        self.log_path = log_path
        log_path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.process = subprocess.Popen(
                [rerun_cli(), "--serve-web", "--bind", HOST, "--port", str(grpc_port), "--web-viewer-port",
                 str(web_port)], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=open(log_path, "w"),
                start_new_session=True)  # .venv/bin/rerun is a wrapper that starts the binary: stop them both
        except OSError as err:
            raise WebViewError(f"cannot start the rerun binary ({err}): pip install rerun-sdk in this venv") from None
        deadline = elapsed() + START_TIMEOUT
        while not (listening(HOST, grpc_port) and listening(HOST, web_port)):
            if self.process.poll() is not None or elapsed() > deadline:
                self.close()
                tail = log_path.read_text()[-500:].strip()
                raise WebViewError(f"rerun --serve-web did not start on ports {grpc_port} and {web_port} "
                                   f"({tail or 'no output'}); choose another with --web PORT")
            time.sleep(0.05)
        layout = rr.RecordingStream(APPLICATION_ID)
        layout.set_sinks(rr.GrpcSink(self.grpc_url))
        layout.send_blueprint(blueprint(vehicles), make_active=True, make_default=True)
        layout.flush()
        layout.disconnect()

    def close(self) -> None:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(self.process.pid, sig)  # the group: the wrapper and the server it started
            except ProcessLookupError:
                break
            try:
                self.process.wait(5)
            except subprocess.TimeoutExpired:
                continue
            if not _group_alive(self.process.pid):
                break


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True
