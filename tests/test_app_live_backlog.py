"""The live stream's backlog: decoding the viewer's report, measuring the lag, deciding what to shed."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.live_backlog import (
    BacklogMeter,
    Shedder,
    ShedPolicy,
    ViewerRecording,
    decode_viewer_state,
    live_plan,
    shed_level,
    wire_fields,
)

DATA = Path(__file__).parent / "data"


def test_decode_a_real_viewer_state():
    """Bytes that the rerun 0.41 web viewer's ``WebHandle.viewer_state()`` returned in headless Chromium
    for a recording ``exp1`` of 1,000 scalars at t = 1696.00 ... 1705.99 s (cursor at the end)."""
    recs = decode_viewer_state((DATA / "viewer_state_rerun_0.41.bin").read_bytes())
    assert len(recs) == 1
    r = recs[0]
    assert r.store_id == "Recording:exp:exp1"
    assert r.t_first == pytest.approx(1696.0)
    assert r.t_last == pytest.approx(1705.99)
    assert r.t_cursor == pytest.approx(1705.99)


def test_wire_fields_rejects_truncated_messages():
    assert wire_fields(b"\x08\x96\x01") == {1: [150]}  # the protobuf docs' example varint
    with pytest.raises(ValueError):
        wire_fields(b"\x0a\x05abc")  # a 5-byte string with 3 bytes
    with pytest.raises(ValueError):
        decode_viewer_state(b"\x1a\x80")


def test_shed_level_steps_up_and_down_with_hysteresis():
    pol = ShedPolicy(up_s=(2.0, 4.0), down_s=(1.0, 2.0))
    assert shed_level(None, 2, pol) == 0  # no measurement: nothing shed
    assert shed_level(float("nan"), 1, pol) == 0
    assert shed_level(1.9, 0, pol) == 0
    assert shed_level(2.1, 0, pol) == 1
    assert shed_level(30.0, 0, pol) == 1  # one level per measurement
    assert shed_level(30.0, 1, pol) == 2
    assert shed_level(30.0, 2, pol) == 2  # the top level stays
    assert shed_level(1.5, 2, pol) == 1  # below 2 s: down one
    assert shed_level(1.5, 1, pol) == 1  # between 1 and 2 s at level 1: hold (hysteresis)
    assert shed_level(0.5, 1, pol) == 0
    # a viewer drawing a frame every 2 s lacks up to 2 s of sends while keeping up: thresholds beyond that
    assert shed_level(3.9, 0, pol, frame_s=2.0) == 0
    assert shed_level(4.1, 0, pol, frame_s=2.0) == 1
    assert shed_level(2.9, 1, pol, frame_s=2.0) == 0  # below 2 + 1 s
    assert shed_level(3.5, 1, pol, frame_s=2.0) == 1  # between 3 and 6 s: hold
    assert shed_level(6.1, 1, pol, frame_s=2.0) == 2
    assert shed_level(13.0, 0, pol, frame_s=60.0) == 1  # the frame interval counts up to max_frame_s (10 s)
    assert shed_level(11.9, 0, pol, frame_s=float("nan")) == 1  # no frame estimate: 0
    with pytest.raises(ValueError):
        ShedPolicy(up_s=(2.0,), down_s=(3.0,))
    with pytest.raises(ValueError):
        ShedPolicy(max_frame_s=-1.0)


def test_live_plan_sends_less_at_each_level():
    from dataclasses import astuple

    # (level, send every [s], IMU stride, IMU plots, ellipses, error rows a second, NIS/WMINet every [s])
    assert astuple(live_plan(0, 1.0)) == (0, 1.0, 1, True, True, 20.0, 0.0)
    assert astuple(live_plan(1, 1.0)) == (1, 2.0, 4, True, True, 10.0, 0.0)
    # level 2 cuts entities per send, not the batch interval (which is what the newest data lags by)
    assert astuple(live_plan(2, 1.0)) == (2, 2.0, 1, False, False, 5.0, 8.0)
    assert astuple(live_plan(3, 1.0)) == (3, 4.0, 1, False, False, 5.0, 8.0)
    assert astuple(live_plan(5, 0.5)) == (5, 2.0, 1, False, False, 5.0, 4.0)
    assert ShedPolicy().max_level == 3


class _Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_shedder_starts_cautious_and_steps_down_after_the_dwell():
    """A viewer's first measurement starts at start_level (2); while it keeps up (no backlog) the level
    steps down one per dwell (max(5 s, 3 frames) = 6 s at 2 s frames), not one per send; a backlog
    above the step-up threshold goes up at the next send; a viewer gone (no report) is level 0 and
    a viewer back starts at 2 again."""
    clk = _Clock()
    m = BacklogMeter(clock=clk)
    sh = Shedder(m, live_log_s=1.0)
    levels = []
    for k in range(20):  # one send a second; the viewer reports every 2 s and holds everything
        clk.now += 1.0
        if k % 2 == 0:
            m.report([ViewerRecording("Recording:wekf:g0", 0.0, float(k), None)])
        levels.append(sh.after_send("g0", float(k)).level)
    # 2 from the first send; frame 2 s from k=2; low from k=0: down at k=6 (6 s low); at level 1 low
    # from k=7 (the send after the change): down at k=13
    assert levels[:6] == [2] * 6 and levels[6:13] == [1] * 7 and levels[13:] == [0] * 7, levels
    for k in range(20, 25):  # it stops ingesting: lacks the sends from k=20 on
        clk.now += 1.0
        m.report([ViewerRecording("Recording:wekf:g0", 0.0, 19.0, None)])
        levels.append(sh.after_send("g0", float(k)).level)
    # backlog 0, 1, 2, 3, 4 s after the sends; the frame interval follows the reports (now every
    # second): the median of the spacings 2, 2, 2, 2, 1, 1, 1, 1 is 1.5 at k=24, and 4 > 1.5 + 1.5
    assert levels[20:] == [0, 0, 0, 0, 1], levels[20:]
    clk.now += 40.0  # the viewer is gone: its report goes stale, nothing is measured -> level 0
    assert sh.after_send("g0", 25.0).level == 0
    m.report([ViewerRecording("Recording:wekf:g0", 0.0, 25.0, None)], viewer="back")
    assert sh.after_send("g0", 26.0).level == 2  # a viewer again: from start_level
    assert shed_level(0.1, 2, ShedPolicy(), frame_s=2.0, low_for_s=5.9) == 2  # the dwell: 3 x 2 s
    assert shed_level(0.1, 2, ShedPolicy(), frame_s=2.0, low_for_s=6.0) == 1
    assert shed_level(0.1, 2, ShedPolicy(), frame_s=1.0, low_for_s=5.0) == 1  # at least dwell_s = 5 s


def test_a_level_the_viewer_cannot_take_is_retried_ever_later():
    """A viewer that keeps up at level 1 but ingests nothing at level 0: each try of level 0 fails within
    a few sends, and the dwell before the next try doubles (5, 10, 20, 40 s; capped at 8x), so it spends
    ever less of the session flooded."""
    from itertools import groupby

    clk = _Clock()
    m = BacklogMeter(ShedPolicy(dwell_s=5.0, dwell_frames=0.0, start_level=1), clock=clk)
    sh = Shedder(m, live_log_s=1.0)
    levels, held = [], 0.0
    for k in range(150):
        clk.now += 1.0
        if sh.plan.level >= 1:
            held = k - 0.5  # has (part of) the newest send
        m.report([ViewerRecording("Recording:wekf:g0", 0.0, held, None)])
        levels.append(sh.after_send("g0", float(k)).level)
    runs = [(lv, len(list(g))) for lv, g in groupby(levels)]
    assert [n for lv, n in runs if lv == 1][:5] == [5, 11, 21, 41, 41], runs  # dwell 5 s, x2, x4, x8, x8
    assert all(n == 4 for lv, n in runs if lv == 0)  # each try: up once the backlog passes 1 + 1.5 s
    assert sh._backoff == {0: Shedder.MAX_BACKOFF}


def test_backlog_meter_is_the_age_of_the_first_send_the_viewer_lacks():
    clk = _Clock()
    m = BacklogMeter(ShedPolicy(stale_s=5.0), clock=clk)
    assert m.backlog_s("r1") is None  # nothing sent, nothing reported
    for k in range(10):  # one send a second, data up to t = 10, 11, ... 19
        m.sent("r1", 10.0 + k)
        clk.now += 1.0
    # now = 110; the viewer holds up to t = 13 -> it lacks the send of t = 14, made at wall 104
    m.report([ViewerRecording("Recording:wekf:r1", 0.0, 13.0, 13.0)])
    assert m.backlog_s("r1") == pytest.approx(6.0)
    m.report([ViewerRecording("Recording:wekf:r1", 0.0, 19.0, 19.0)])
    assert m.backlog_s("r1") == 0.0  # has everything
    assert m.backlog_s("other") is None  # another generation: no report for it
    clk.now += 6.0
    assert m.backlog_s("r1") is None  # the report went stale (viewer closed or hidden)


def test_ingest_backlog_does_not_count_the_batch_interval():
    """Sends every 4 s (a shed level): a viewer holding rows newer than the previous send's time has
    (some of) the newest send: no ingest backlog, while its latency (what the benchmark reads: how
    stale the newest data it shows is) counts the time since that send; one that holds only the
    previous send's rows lacks the newest one."""
    clk = _Clock()
    m = BacklogMeter(ShedPolicy(stale_s=5.0), clock=clk)
    for k in range(5):  # data up to t = 4, 8, ... 20, sent at wall 100, 104, ... 116
        m.sent("r1", 4.0 * (k + 1))
        clk.now += 4.0
    clk.now -= 1.0  # now = 119, 3 s after the last send
    m.report([ViewerRecording("Recording:wekf:r1", 0.0, 19.96, 19.96)])  # the last row of t <= 20
    assert m.ingest_backlog_s("r1") == 0.0
    assert m.latency_s("r1", 19.96) == pytest.approx(3.0)  # shows data from the send 3 s ago
    m.report([ViewerRecording("Recording:wekf:r1", 0.0, 15.9, 15.9)])  # only up to the send of t=16
    assert m.ingest_backlog_s("r1") == pytest.approx(3.0)  # lacks the send made at wall 116
    assert m.latency_s("r1", 15.9) == pytest.approx(7.0)  # ... and counts from the one before
    m.report([ViewerRecording("Recording:wekf:r1", 0.0, 16.0, 16.0)])  # exactly up to t = 16
    assert m.ingest_backlog_s("r1") == pytest.approx(3.0)


def test_frame_interval_is_the_slowest_viewers_median_report_spacing():
    clk = _Clock()
    m = BacklogMeter(ShedPolicy(stale_s=5.0), clock=clk)
    assert m.frame_s() == 0.0
    for dt in (1.0, 3.0, 2.0, 2.5, 9.0):  # one long frame does not move the median
        clk.now += dt
        m.report([], viewer="slow")
    clk.now += 1.0
    m.report([], viewer="fast")
    clk.now += 1.0
    m.report([], viewer="fast")
    assert m.frame_s() == pytest.approx(2.75)  # spacings 3, 2, 2.5, 9 of the slow page: median 2.75
    clk.now += 6.0  # the slow page's last report is 8 s old: fresh for 3 of its frames (8.25 s)
    assert m.frame_s() == pytest.approx(2.75)
    clk.now += 2.0  # 10 s old: stale
    m.report([], viewer="fast")
    assert m.frame_s() == pytest.approx(4.5)  # only the fast page's 1 and 8 s


def test_a_slow_viewers_report_stays_fresh_for_three_of_its_frames():
    """A viewer that reports every 4 s (it reports only between its frames) still counts 8 s after its
    last report (3 x 4 s = 12 s > stale_s), so a slow viewer is not taken for a closed one and flooded
    at level 0; 13 s after, it no longer counts; the window is capped at max_stale_s."""
    clk = _Clock()
    m = BacklogMeter(ShedPolicy(stale_s=5.0, stale_frames=3.0, max_stale_s=30.0), clock=clk)
    for k in range(10):
        m.sent("r1", 10.0 + k)
        clk.now += 1.0
    for _ in range(3):  # holds up to t = 13 (lacks the send of t = 14, made at wall 104)
        m.report([ViewerRecording("Recording:wekf:r1", 0.0, 13.0, 13.0)], viewer="slow")
        clk.now += 4.0
    clk.now -= 4.0  # the last report now; frame interval 4 s
    assert m.frame_s() == pytest.approx(4.0)
    clk.now += 8.0
    assert m.ingest_backlog_s("r1") == pytest.approx(clk.now - 104.0)
    assert m.frame_s() == pytest.approx(4.0)
    clk.now += 5.0  # 13 s after the last report
    assert m.ingest_backlog_s("r1") is None and m.frame_s() == 0.0
    m2 = BacklogMeter(ShedPolicy(stale_s=5.0, stale_frames=3.0, max_stale_s=20.0), clock=clk)
    m2.sent("r1", 10.0)
    for _ in range(3):  # a viewer reporting every 10 s: fresh for 20 s (the cap), not 30
        m2.report([ViewerRecording("Recording:wekf:r1", 0.0, 10.0, 10.0)], viewer="v")
        clk.now += 10.0
    clk.now += 9.0  # 19 s after the last report
    assert m2.ingest_backlog_s("r1") == 0.0
    clk.now += 2.0
    assert m2.ingest_backlog_s("r1") is None
    with pytest.raises(ValueError):
        ShedPolicy(stale_s=5.0, max_stale_s=4.0)


def test_backlog_is_the_slowest_fresh_viewers():
    """Two pages open: the backlog is the larger one whichever reported last; a page that stopped
    reporting (closed, hidden) stops counting after stale_s; a page without the recording (still
    loading, another generation) does not count."""
    clk = _Clock()
    m = BacklogMeter(ShedPolicy(stale_s=5.0), clock=clk)
    for k in range(10):  # data up to t = 10 ... 19, sent at wall 100 ... 109
        m.sent("r1", 10.0 + k)
        clk.now += 1.0
    m.report([ViewerRecording("Recording:wekf:r1", 0.0, 13.0, 13.0)], viewer="slow")  # lacks t=14 (wall 104)
    m.report([ViewerRecording("Recording:wekf:r1", 0.0, 19.0, 19.0)], viewer="fast")  # has everything
    m.report([ViewerRecording("Recording:wekf:old", 0.0, 5.0, 5.0)], viewer="other")
    assert m.backlog_s("r1") == pytest.approx(6.0)  # the slow one, although the fast one reported last
    clk.now += 3.0
    m.report([ViewerRecording("Recording:wekf:r1", 0.0, 19.0, 19.0)], viewer="fast")
    assert m.backlog_s("r1") == pytest.approx(9.0)  # the slow page's report is 3 s old: still counts
    clk.now += 3.0
    assert m.backlog_s("r1") == 0.0  # 6 s old: stale, only the fast page counts
    m.report([ViewerRecording("Recording:wekf:r1", 0.0, 15.0, 15.0)], viewer="slow")  # it caught up a bit
    assert m.backlog_s("r1") == pytest.approx(clk.now - 106.0)
    for i in range(2 * BacklogMeter.MAX_VIEWERS):  # many reloads: the ids are bounded
        m.report([], viewer=f"reload{i}")
    assert len(m._viewers) == BacklogMeter.MAX_VIEWERS


def test_a_loading_viewer_counts_as_behind_until_it_reports():
    """A page handed out and not reported yet (its wasm still compiling) is behind by its age, so the
    engine sends fewer, larger batches for it to catch up on; its first report ends that, and a page
    that never reports stops counting after load_s."""
    clk = _Clock()
    m = BacklogMeter(ShedPolicy(stale_s=5.0, load_s=60.0), clock=clk)
    for k in range(10):  # data up to t = 10 ... 19, sent at wall 100 ... 109
        m.sent("r1", 10.0 + k)
        clk.now += 1.0
    m.report([ViewerRecording("Recording:wekf:r1", 0.0, 19.0, 19.0)], viewer="first")
    assert m.backlog_s("r1") == 0.0
    m.page_requested()  # at wall 110
    clk.now += 7.0
    m.report([ViewerRecording("Recording:wekf:r1", 0.0, 19.0, 19.0)], viewer="first")  # not the new one
    assert m.backlog_s("r1") == pytest.approx(7.0)
    for _ in range(2):  # the first page reports once a second: its frame interval is 1 s
        clk.now += 1.0
        m.report([ViewerRecording("Recording:wekf:r1", 0.0, 19.0, 19.0)], viewer="first")
    assert m.frame_s() == pytest.approx(1.0)  # the median of its report spacings 7, 1, 1
    assert m.ingest_backlog_s("r1") == pytest.approx(9.0)  # the loading page, requested 9 s ago
    sh = Shedder(m, live_log_s=1.0)  # default thresholds 1 + (1.5, 3, 5) s: 9 s is above all three
    # a first measurement starts at level 2 (start_level), and 9 s is above level 2's 1 + 5 s
    assert [sh.after_send("r1", 19.0).level for _ in range(4)] == [3, 3, 3, 3]
    m.report([ViewerRecording("Recording:wekf:r1", 0.0, 19.0, 19.0)], viewer="late")  # it has loaded
    assert m.backlog_s("r1") == 0.0
    m.page_requested()  # a request that never becomes a viewer
    clk.now += 61.0
    m.report([ViewerRecording("Recording:wekf:r1", 0.0, 19.0, 19.0)], viewer="first")
    assert m.backlog_s("r1") == 0.0


def test_shedder_escalates_while_the_viewer_falls_behind_and_recovers():
    clk = _Clock()
    m = BacklogMeter(ShedPolicy(start_level=0, dwell_s=0.0, dwell_frames=0.0), clock=clk)
    sh = Shedder(m, live_log_s=1.0)
    levels = []
    for k in range(16):
        clk.now += 1.0
        # one report a second (frame interval 1 s); the viewer ingests a fifth of real time until k = 10
        # (falls behind), then holds part of the newest send
        m.report([ViewerRecording("Recording:wekf:g0", 0.0, 0.2 * k if k < 11 else k - 0.5, None)])
        levels.append(sh.after_send("g0", float(k)).level)
    # the oldest send it has nothing of: made 0, 0, 0, 1, 2, 3, 3, 4, 5, 6, 7 s ago, then none
    assert [h[1] for h in sh.history] == [0, 0, 0, 1.0, 2.0, 3.0, 3.0, 4.0, 5.0, 6.0, 7.0, 0, 0, 0, 0, 0]
    assert [h[3] for h in sh.history][:3] == [0.0, 1.0, 1.0]  # one report: no frame interval yet
    # up above 1 s (the frame) + 1.5 / 3 / 5 s (4.0 is not above 4), down below 1 + 0.5 / 1.5 / 3 s, one
    # level per send
    assert levels == [0, 0, 0, 0, 0, 1, 1, 1, 2, 2, 3, 2, 1, 0, 0, 0]
    off = Shedder(BacklogMeter(clock=clk), live_log_s=1.0, enabled=False)
    for k in range(1, 12):
        clk.now += 1.0
        off.meter.report([ViewerRecording("Recording:wekf:g0", 0.0, 0.0, None)])  # a stuck viewer
        assert off.after_send("g0", float(k)).level == 0  # measures, never sheds
    # it holds a row of the first send (t <= 1): it lacks the one of t=2, made 9 s ago
    assert off.history[-1][1] == pytest.approx(9.0)


def test_viewer_probe_serves_the_page_with_the_probe_and_takes_reports():
    """The proxy forwards the viewer's files, adds the probe script to index.html only, and feeds a
    posted viewer state into the meter."""
    import threading
    import urllib.request
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    from app.viewer_probe import PROBE_JS, STATE_PATH, ViewerProbe

    class Upstream(BaseHTTPRequestHandler):
        def log_message(self, *a):
            pass

        def do_GET(self):
            html = self.path.split("?")[0] in ("/", "/index.html")
            body = b"<html><body>viewer</body></html>" if html else b"\x00wasm\x01"
            self.send_response(200)
            self.send_header("Content-Type", "text/html" if html else "application/wasm")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

    up = ThreadingHTTPServer(("127.0.0.1", 0), Upstream)
    threading.Thread(target=up.serve_forever, daemon=True).start()
    meter = BacklogMeter()
    probe = ViewerProbe("127.0.0.1", 0, f"http://127.0.0.1:{up.server_address[1]}", meter)
    try:
        base = f"http://127.0.0.1:{probe.port}"
        page = urllib.request.urlopen(base + "/?url=rerun%2Bhttp%3A%2F%2Fx", timeout=10).read()
        assert page == b"<html><body>viewer" + PROBE_JS.encode() + b"</body></html>"
        assert len(meter._loading) == 1  # a viewer is loading
        assert urllib.request.urlopen(base + "/re_viewer_bg.wasm", timeout=10).read() == b"\x00wasm\x01"
        state = (DATA / "viewer_state_rerun_0.41.bin").read_bytes()
        req = urllib.request.Request(base + STATE_PATH + "?viewer=page1", data=state, method="POST")
        assert urllib.request.urlopen(req, timeout=10).status == 204
        assert meter.reports == 1 and list(meter._viewers) == ["page1"]  # the page's own id
        assert meter._loading == []  # ... and it has loaded
        meter.sent("exp1", 1705.99)
        assert meter.backlog_s("exp1") == 0.0
    finally:
        probe.close()
        up.shutdown()
        up.server_close()


RERUN_INDEX = b"""<html><head><script>
      delete WebAssembly.instantiateStreaming;
    </script>
    <script src="re_viewer.js"></script></head><body><script>
        async function wasm_with_progress() {
          const response = await fetch("./re_viewer_bg.wasm");
          let loaded = 0;
          const res = new Response(new ReadableStream({}), {status: response.status});
          for (const [key, value] of response.headers.entries()) {
            res.headers.set(key, value);
          }
          wasm_bindgen(res)
            .then(() => on_wasm_loaded());
        }
</script></body></html>"""


def test_patch_viewer_page_streams_the_wasm_from_versioned_urls():
    """rerun's page (its lines as in rerun-sdk 0.41) gets versioned asset URLs, keeps
    instantiateStreaming and hands wasm-bindgen the fetched response itself; a page without those lines
    is left as it is."""
    from app.viewer_probe import patch_viewer_page

    out = patch_viewer_page(RERUN_INDEX, "abc123")
    assert b"delete WebAssembly.instantiateStreaming" not in out
    assert b'<script src="re_viewer.js?v=abc123"></script>' in out
    assert b'fetch("./re_viewer_bg.wasm?v=abc123")' in out
    assert b"new Response(" not in out and b"res.headers.set" not in out  # no synthetic copy
    assert b"const res = response;" in out and b"wasm_bindgen(res)" in out
    assert out.endswith(b"on_wasm_loaded());\n        }\n</script></body></html>")
    other = RERUN_INDEX.replace(b"delete WebAssembly.instantiateStreaming;", b"")
    assert patch_viewer_page(other, "abc123") == other  # not all four places: unchanged
    assert patch_viewer_page(b"<html><body>viewer</body></html>", "v") == b"<html><body>viewer</body></html>"


def test_viewer_probe_serves_versioned_viewer_files_as_immutable():
    """The page names the JS and wasm under ?v=<hash of their contents>; those URLs are answered from
    memory with an immutable cache header (a second tab reuses the compiled wasm), others as before."""
    import hashlib
    import threading
    import urllib.request
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    from app.viewer_probe import IMMUTABLE, ViewerProbe

    hits: list[str] = []
    files = {"/re_viewer.js": (b"js()", "text/javascript"),
             "/re_viewer_bg.wasm": (b"\x00asm-1", "application/wasm")}

    class Upstream(BaseHTTPRequestHandler):
        def log_message(self, *a):
            pass

        def do_GET(self):
            hits.append(self.path)
            body, ctype = files.get(self.path, (RERUN_INDEX, "text/html"))
            self.send_response(200)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

    up = ThreadingHTTPServer(("127.0.0.1", 0), Upstream)
    threading.Thread(target=up.serve_forever, daemon=True).start()
    probe = ViewerProbe("127.0.0.1", 0, f"http://127.0.0.1:{up.server_address[1]}", BacklogMeter())
    try:
        base = f"http://127.0.0.1:{probe.port}"
        v = hashlib.sha256(b"js()" + b"\x00asm-1").hexdigest()[:16]
        page = urllib.request.urlopen(base + "/", timeout=10).read()
        assert f'fetch("./re_viewer_bg.wasm?v={v}")'.encode() in page
        n_up = len(hits)
        for _ in range(2):  # a second tab: from memory, not from the child again
            with urllib.request.urlopen(base + f"/re_viewer_bg.wasm?v={v}", timeout=10) as r:
                assert r.read() == b"\x00asm-1"
                assert r.headers["Cache-Control"] == IMMUTABLE
                assert r.headers["Content-Type"] == "application/wasm"
        assert len(hits) == n_up
        with urllib.request.urlopen(base + "/re_viewer_bg.wasm?v=stale", timeout=10) as r:
            assert r.headers["Cache-Control"] == "no-cache"  # another version: forwarded, not cached
        with urllib.request.urlopen(base + "/favicon.ico", timeout=10) as r:
            assert r.headers["Cache-Control"] == "no-cache"
    finally:
        probe.close()
        up.shutdown()
        up.server_close()
