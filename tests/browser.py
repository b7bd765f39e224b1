"""Open a page in headless Chromium (Debian's /usr/bin/chromium, which scripts/test installs) and read
back what it rendered: each <img> with its natural size (0 x 0: the browser could not draw it); or
drive a live page (the Rerun web viewer) over the DevTools protocol (DevTools).

The page's folder is served on 127.0.0.1 (an ephemeral port) with one extra page that loads the
report in an iframe and, on load, writes the images' state into its DOM; --dump-dom prints it."""

from __future__ import annotations

import base64
import functools
import json
import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import tempfile
import threading
import time
import urllib.request
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

CHECK = "/__render_check.html"
CHECK_PAGE = """<!DOCTYPE html><html><body><pre id="result">pending</pre><iframe id="f" src="{page}"></iframe>
<script>
document.getElementById("f").onload = function () {{
  const d = this.contentDocument;
  const images = [...d.images].map(i => ({{src: i.getAttribute("src"), complete: i.complete,
                                          width: i.naturalWidth, height: i.naturalHeight}}));
  document.getElementById("result").textContent = JSON.stringify({{title: d.title, images: images,
    tables: d.querySelectorAll("table").length}});
}};
</script></body></html>"""
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync")


def chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    assert path, ("headless Chromium is needed for this test: apt-get install chromium (scripts/test installs it "
                  "when run as root)")
    return path


def png_size(path: Path) -> tuple[int, int]:
    data = Path(path).read_bytes()[:24]
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path}: not a PNG"
    return struct.unpack(">II", data[16:24])


def rendered(page: Path, timeout: float = 60.0) -> dict:
    """What Chromium drew of the page: {title, images: [{src, complete, width, height}], tables}."""
    page = Path(page).resolve()

    class Handler(SimpleHTTPRequestHandler):
        def do_GET(self):
            if self.path == CHECK:
                body = CHECK_PAGE.format(page=page.name).encode()
                self.send_response(200)
                self.send_header("Content-Type", "text/html")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)
            else:
                super().do_GET()

        def log_message(self, *args):
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Handler, directory=str(page.parent)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        with tempfile.TemporaryDirectory() as profile:
            out = subprocess.run([chromium(), *FLAGS, f"--user-data-dir={profile}", "--virtual-time-budget=10000",
                                  "--dump-dom", f"http://127.0.0.1:{server.server_address[1]}{CHECK}"],
                                 capture_output=True, text=True, timeout=timeout)
    finally:
        server.shutdown()
        server.server_close()
    found = re.search(r'<pre id="result">(.*?)</pre>', out.stdout, re.S)
    assert found and found.group(1) != "pending", f"Chromium did not load the page: {out.stderr[-2000:]}"
    return json.loads(found.group(1).replace("&quot;", '"').replace("&lt;", "<").replace("&gt;", ">")
                      .replace("&amp;", "&"))


# ---------------------------------------------------------------- a live page, through the DevTools protocol


class DevTools:
    """Headless Chromium on one page, driven over the Chrome DevTools Protocol (a WebSocket client of
    the standard library's sockets: RFC 6455 frames, text only, the client's frames masked)."""

    def __init__(self, url: str, width: int = 1280, height: int = 800, timeout: float = 30.0,
                 answer_within: float = 180.0):
        """timeout: for Chromium to start and take the connection; answer_within: for each answer after
        (the page's main thread renders with SwiftShader on the CPU, and on a machine busy with other tests
        an answer can wait long behind its frames; the test's own timeout bounds the whole)."""
        self.profile = tempfile.TemporaryDirectory()
        # SwiftShader: the Rerun viewer needs WebGL, and the machine has no GPU
        self.process = subprocess.Popen(
            [chromium(), *FLAGS, "--enable-unsafe-swiftshader", f"--window-size={width},{height}",
             "--remote-debugging-port=0", f"--user-data-dir={self.profile.name}", url],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True)  # its own group: close() ends the renderer and GPU processes too
        port_file = Path(self.profile.name) / "DevToolsActivePort"
        deadline = time.monotonic() + timeout
        while not (port_file.exists() and port_file.read_text().strip()):
            assert self.process.poll() is None and time.monotonic() < deadline, "Chromium did not start"
            time.sleep(0.05)
        port, _ = port_file.read_text().split("\n", 1)
        with urllib.request.urlopen(f"http://127.0.0.1:{int(port)}/json", timeout=timeout) as answer:
            (target,) = [t for t in json.loads(answer.read()) if t["type"] == "page"]
        self._connect(target["webSocketDebuggerUrl"], timeout)
        self.sock.settimeout(answer_within)
        self.ids = 0

    def _connect(self, ws_url: str, timeout: float) -> None:
        host, path = ws_url[len("ws://"):].split("/", 1)
        name, port = host.rsplit(":", 1)
        self.sock = socket.create_connection((name, int(port)), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(f"GET /{path} HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                          f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n".encode())
        head = b""
        while not head.endswith(b"\r\n\r\n"):
            head += self._exactly(1)
        assert head.split(b" ", 2)[1] == b"101", head

    def _exactly(self, n: int) -> bytes:
        data = b""
        while len(data) < n:
            chunk = self.sock.recv(n - len(data))
            if not chunk:
                raise ConnectionError("Chromium closed the DevTools connection")
            data += chunk
        return data

    def _send(self, text: str) -> None:
        data, mask = text.encode(), os.urandom(4)
        n = len(data)
        size = bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n) if n < 1 << 16 \
            else bytes([0x80 | 127]) + struct.pack(">Q", n)
        self.sock.sendall(b"\x81" + size + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def _receive(self) -> dict:
        message = b""
        while True:
            first, second = self._exactly(2)
            n = second & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._exactly(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._exactly(8))[0]
            message += self._exactly(n)
            if first & 0x80:  # FIN: the last fragment
                return json.loads(message)

    def call(self, method: str, **params) -> dict:
        self.ids += 1
        self._send(json.dumps({"id": self.ids, "method": method, "params": params}))
        while True:
            answer = self._receive()
            if answer.get("id") == self.ids:  # (events in between are not asked for here)
                assert "error" not in answer, answer["error"]
                return answer["result"]

    def evaluate(self, expression: str):
        """The value of a JavaScript expression in the page (a promise awaited); raises PageError."""
        result = self.call("Runtime.evaluate", expression=expression, awaitPromise=True, returnByValue=True)
        if "exceptionDetails" in result:
            details = result["exceptionDetails"]
            raise PageError(details.get("exception", {}).get("value") or details.get("text"))
        return result["result"].get("value")

    def screenshot(self, path: Path) -> Path:
        Path(path).write_bytes(base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"]))
        return Path(path)

    def close(self) -> None:
        self.sock.close()
        try:
            os.killpg(self.process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.process.wait()
        self.profile.cleanup()


class PageError(RuntimeError):
    """A script in the page threw (its message)."""


# What the Rerun web viewer holds, from its own API: the page keeps its WebHandle in window._handle, and
# save_recording() encodes the active recording as .rrd bytes (base64 here, for the JSON of CDP).
VIEWER_RECORDING = """(() => { const b = window._handle.save_recording(); let s = "";
  for (let i = 0; i < b.length; i += 32768) s += String.fromCharCode.apply(null, b.subarray(i, i + 32768));
  return btoa(s); })()"""
VIEWER_BLUEPRINT = VIEWER_RECORDING.replace("save_recording", "save_blueprint")


def viewer_recording(page: DevTools, what: str = VIEWER_RECORDING) -> bytes | None:
    """The .rrd bytes the viewer holds now (None while it has no recording, or has not started)."""
    try:
        return base64.b64decode(page.evaluate(what))
    except PageError:
        return None
