"""The Rerun web viewer's page, served through a small proxy that lets the viewer report what it holds.

``wekf serve`` hands out this page instead of the ``rerun`` child's own: every request is forwarded to
the child's web server unchanged, except the viewer's ``index.html``, which gets one extra script
(:data:`PROBE_JS`). Once a second it reads the wasm viewer's own state (``window._handle.
viewer_state()``, the encoded viewer-control ``GetStateResponse`` of rerun-sdk 0.41, computed without
waiting for a frame) and posts the bytes to ``/wekf/viewer-state?viewer=<id>`` (a random id per page
load) on the same origin, where
:class:`ViewerProbe` decodes them into a :class:`app.live_backlog.BacklogMeter`. Nothing else in the
viewer changes; a page that cannot run the script (no ``_handle`` yet) simply reports nothing.

Why a proxy: the gRPC proxy of the ``rerun`` child does not implement the viewer-control service (it
answers ``Unimplemented``), and a page on another port cannot read the viewer's state (another origin).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import urllib.error
import urllib.parse
import urllib.request
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from .live_backlog import BacklogMeter, decode_viewer_state

log = logging.getLogger(__name__)

STATE_PATH = "/wekf/viewer-state"
MAX_STATE_BYTES = 1 << 20

PROBE_JS = """<script>
(function () {
  // wekf: report the viewer's own state (what it has ingested) once a second; see app/viewer_probe.py
  let busy = false;
  const id = Math.random().toString(36).slice(2, 12);  // this page's viewer (a reload is a new one)
  setInterval(function () {
    const h = window._handle;
    if (busy || !h || typeof h.viewer_state !== "function") return;
    let bytes;
    try { bytes = h.viewer_state(); } catch (e) { return; }
    busy = true;
    fetch("STATE_PATH?viewer=" + id,
          {method: "POST", body: bytes, headers: {"Content-Type": "application/octet-stream"}})
      .catch(function () {}).finally(function () { busy = false; });
  }, 1000);
})();
</script>
""".replace("STATE_PATH", STATE_PATH)


def inject_probe(html: bytes) -> bytes:
    """``html`` with :data:`PROBE_JS` before ``</body>`` (appended when there is none)."""
    tag = b"</body>"
    js = PROBE_JS.encode()
    i = html.rfind(tag)
    return html + js if i < 0 else html[:i] + js + html[i:]


class ViewerProbe:
    """An HTTP server on ``host:port`` forwarding to ``upstream`` (``http://host:port`` of the rerun
    child's web viewer) and feeding viewer reports into ``meter``. :meth:`close` stops it."""

    def __init__(self, host: str, port: int, upstream: str, meter: BacklogMeter) -> None:
        self.upstream = upstream.rstrip("/")
        self.meter = meter
        probe = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the stdlib's name
                log.debug("viewer page: " + format, *args)

            def do_POST(self) -> None:  # noqa: N802 - the stdlib's name
                path, _, query = self.path.partition("?")
                if path != STATE_PATH:
                    self._reply(404, b"")
                    return
                viewer = urllib.parse.parse_qs(query).get("viewer", [""])[0][:32]
                n = int(self.headers.get("Content-Length") or 0)
                if not 0 <= n <= MAX_STATE_BYTES:
                    self._reply(413, b"")
                    return
                body = self.rfile.read(n)
                try:
                    probe.meter.report(decode_viewer_state(body), viewer)
                except ValueError as exc:
                    log.debug("undecodable viewer state (%d bytes): %s", len(body), exc)
                self._reply(204, b"")

            def do_GET(self) -> None:  # noqa: N802 - the stdlib's name
                try:
                    with urllib.request.urlopen(probe.upstream + self.path, timeout=30.0) as up:
                        body = up.read()
                        ctype = up.headers.get("Content-Type", "application/octet-stream")
                        status = up.status
                except urllib.error.HTTPError as exc:
                    self._reply(exc.code, exc.read() or b"")
                    return
                except OSError:
                    self._reply(502, b"the rerun web viewer is not reachable")
                    return
                path = self.path.split("?", 1)[0]
                if path in ("/", "/index.html") and "html" in ctype:
                    body = inject_probe(body)
                    probe.meter.page_requested()  # a viewer is loading: see BacklogMeter.backlog_s
                self._reply(status, body, ctype)

            def _reply(self, status: int, body: bytes, ctype: str = "text/plain") -> None:
                self.send_response(status)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-cache")
                self.end_headers()
                with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                    self.wfile.write(body)

        self._server = ThreadingHTTPServer((host, port), Handler)
        self._server.daemon_threads = True
        self.port = int(self._server.server_address[1])
        self._thread = threading.Thread(target=self._server.serve_forever, name="wekf-viewer-page",
                                        daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(timeout=5.0)
