"""Render a page in headless Chromium (Debian's ``chromium``) and read back
whether each image loaded, without any browser-driver dependency.

The page is served over http on 127.0.0.1 next to a small checker page that
loads it in an iframe (same origin), waits, and writes each ``<img>``'s state
into its own DOM, which ``chromium --dump-dom`` prints.
"""

from __future__ import annotations

import functools
import http.server
import json
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

__all__ = ["chromium_path", "image_status", "screenshot"]

CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]

_CHECKER = """<html><body><iframe id="f" src="%s" width="1280" height="900"></iframe>
<pre id="result">pending</pre><script>
document.getElementById('f').addEventListener('load', function () {
  var doc = this.contentDocument;
  setTimeout(function () {
    var res = Array.prototype.slice.call(doc.images).map(function (i) {
      return {src: i.getAttribute('src'), ok: i.complete && i.naturalWidth > 0};
    });
    var ext = Array.prototype.slice.call(doc.querySelectorAll('[src],[href]')).map(function (e) {
      return e.getAttribute('src') || e.getAttribute('href');
    }).filter(function (u) { return /^(https?:)?\\/\\//.test(u); });
    document.getElementById('result').textContent = 'RESULT:' + JSON.stringify({images: res, external: ext});
  }, 1000);
});
</script></body></html>"""


def chromium_path() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


def _serve(folder: Path):
    handler = functools.partial(_Quiet, directory=str(folder))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def image_status(html: Path, *, timeout: float = 120.0) -> dict:
    """Load ``html`` in headless Chromium; return ``{"images": [{src, ok}], "external": [...]}``."""
    html = Path(html).resolve()
    checker = html.parent / "__twsbr_check__.html"
    checker.write_text(_CHECKER % html.name, encoding="utf-8")
    server = _serve(html.parent)
    try:
        with tempfile.TemporaryDirectory() as profile:
            url = f"http://127.0.0.1:{server.server_address[1]}/{checker.name}"
            out = subprocess.run(
                [chromium_path(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--virtual-time-budget=10000",
                 "--dump-dom", url],
                capture_output=True, text=True, timeout=timeout,
            ).stdout
    finally:
        server.shutdown()
        checker.unlink()
    marker = out.find("RESULT:")
    if marker < 0:
        raise RuntimeError("chromium did not run the checker page")
    end = out.find("</pre>", marker)
    return json.loads(out[marker + len("RESULT:"):end].replace("&quot;", '"').replace("&amp;", "&"))


def screenshot(html: Path, png: Path, *, width: int = 1280, height: int = 2400, timeout: float = 120.0) -> None:
    """Save a screenshot of ``html`` as rendered by headless Chromium."""
    html = Path(html).resolve()
    server = _serve(html.parent)
    try:
        with tempfile.TemporaryDirectory() as profile:
            subprocess.run(
                [chromium_path(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={width},{height}",
                 "--hide-scrollbars", f"--screenshot={Path(png).resolve()}",
                 f"http://127.0.0.1:{server.server_address[1]}/{html.name}"],
                capture_output=True, timeout=timeout, check=True,
            )
    finally:
        server.shutdown()
