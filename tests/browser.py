"""Open a page in headless Chromium (Debian's /usr/bin/chromium, which scripts/test installs) and read
back what it rendered: each <img> with its natural size (0 x 0: the browser could not draw it).

The page's folder is served on 127.0.0.1 (an ephemeral port) with one extra page that loads the
report in an iframe and, on load, writes the images' state into its DOM; --dump-dom prints it."""

from __future__ import annotations

import functools
import json
import re
import shutil
import struct
import subprocess
import tempfile
import threading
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
