"""The Rerun web viewer's page, served through a small proxy that lets the viewer report what it holds.

``wekf serve`` hands out this page instead of the ``rerun`` child's own: every request is forwarded to
the child's web server unchanged, except the viewer's ``index.html``, which gets one extra script
(:data:`PROBE_JS`). Once a second it reads the wasm viewer's own state (``window._handle.
viewer_state()``, the encoded viewer-control ``GetStateResponse`` of rerun-sdk 0.41, computed without
waiting for a frame) and posts the bytes to ``/wekf/viewer-state?viewer=<id>`` (a random id per page
load) on the same origin, where
:class:`ViewerProbe` decodes them into a :class:`app.live_backlog.BacklogMeter`. Nothing else in the
viewer changes; a page that cannot run the script (no ``_handle`` yet) simply reports nothing.

The page is also changed so that a browser compiles the viewer's ~43 MB wasm once, not once per tab
(:func:`patch_viewer_page`): rerun's ``index.html`` deletes ``WebAssembly.instantiateStreaming`` (a
workaround for ``file://`` pages) and hands the wasm to ``wasm-bindgen`` through a synthetic
``Response`` (for its progress bar), and either way V8 compiles from bytes, with no cache. The probe
serves the viewer's JS and wasm under versioned URLs (``?v=`` a hash of their contents, kept in memory
for the life of the ``rerun`` child) with ``Cache-Control: immutable``, and the page fetches the wasm
itself and passes that response on, so Chromium compiles it while streaming and keeps the compiled code
with its HTTP cache entry: a second tab or a reload of the same browser profile skips the compile
(numbers: docs/rerun-layout.md "Live stream"). When rerun's page does not have the expected lines
(another rerun version), it is served as it is, with only the probe added.

Why a proxy: the gRPC proxy of the ``rerun`` child does not implement the viewer-control service (it
answers ``Unimplemented``), and a page on another port cannot read the viewer's state (another origin).
"""

from __future__ import annotations

import contextlib
import hashlib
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


VIEWER_JS = "/re_viewer.js"
VIEWER_WASM = "/re_viewer_bg.wasm"
IMMUTABLE = "public, max-age=31536000, immutable"


def patch_viewer_page(html: bytes, version: str) -> bytes:
    """rerun 0.41's viewer ``index.html`` with the viewer's JS and wasm under ``?v=version`` and the wasm
    compiled from its own fetched response (streaming, cacheable), not from a copy made for the progress
    bar; ``html`` unchanged unless every one of the four edits finds its place."""
    js_tag = b'<script src="re_viewer.js"></script>'
    fetch = b'fetch("./re_viewer_bg.wasm")'
    delete = b"delete WebAssembly.instantiateStreaming;"
    start, end = b"const res = new Response(", b"wasm_bindgen(res)"
    i, j = html.find(start), html.find(end)
    if not (html.count(js_tag) == html.count(fetch) == html.count(delete) == 1 and 0 <= i < j):
        return html
    v = version.encode()
    out = html[:i] + b"const res = response;  // wekf: streamed, cached\n          " + html[j:]
    return (out.replace(delete, b"/* wekf: instantiateStreaming kept (served over HTTP) */")
            .replace(js_tag, b'<script src="re_viewer.js?v=' + v + b'"></script>')
            .replace(fetch, b'fetch("./re_viewer_bg.wasm?v=' + v + b'")'))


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
        # the viewer's JS and wasm (path -> body, content type) and their version, fetched once
        self._assets: dict[str, tuple[bytes, str]] = {}
        self._version = ""
        self._assets_lock = threading.Lock()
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
                path, _, query = self.path.partition("?")
                if path in (VIEWER_JS, VIEWER_WASM) and query.startswith("v="):
                    version = probe.version()
                    if version and query == "v=" + version:
                        body, ctype = probe._assets[path]
                        self._reply(200, body, ctype, cache=IMMUTABLE)
                        return
                try:
                    status, body, ctype = probe.fetch(self.path)
                except OSError:
                    self._reply(502, b"the rerun web viewer is not reachable")
                    return
                if path in ("/", "/index.html") and "html" in ctype and status == 200:
                    version = probe.version()
                    body = inject_probe(patch_viewer_page(body, version) if version else body)
                    probe.meter.page_requested()  # a viewer is loading: see BacklogMeter.backlog_s
                self._reply(status, body, ctype)

            def _reply(self, status: int, body: bytes, ctype: str = "text/plain",
                       cache: str = "no-cache") -> None:
                self.send_response(status)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", cache)
                self.end_headers()
                with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                    self.wfile.write(body)

        self._server = ThreadingHTTPServer((host, port), Handler)
        self._server.daemon_threads = True
        self.port = int(self._server.server_address[1])
        self._thread = threading.Thread(target=self._server.serve_forever, name="wekf-viewer-page",
                                        daemon=True)
        self._thread.start()

    def fetch(self, path: str) -> tuple[int, bytes, str]:
        """``(status, body, content type)`` of ``path`` from the rerun child's web server (``OSError``
        when it cannot be reached)."""
        try:
            with urllib.request.urlopen(self.upstream + path, timeout=30.0) as up:
                return up.status, up.read(), up.headers.get("Content-Type", "application/octet-stream")
        except urllib.error.HTTPError as exc:
            return exc.code, exc.read() or b"", "text/plain"

    def version(self) -> str:
        """A hash of the viewer's JS and wasm, fetched from the child once and kept in memory ("" when
        they cannot be fetched: the page is then served as rerun has it)."""
        with self._assets_lock:
            if not self._version:
                try:
                    got = {p: self.fetch(p) for p in (VIEWER_JS, VIEWER_WASM)}
                except OSError:
                    return ""
                if all(st == 200 for st, _, _ in got.values()):
                    h = hashlib.sha256()
                    for p, (_, body, ctype) in got.items():
                        h.update(body)
                        self._assets[p] = (body, ctype)
                    self._version = h.hexdigest()[:16]
            return self._version

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(timeout=5.0)
