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
    with pytest.raises(ValueError):
        ShedPolicy(up_s=(2.0,), down_s=(3.0,))


def test_live_plan_sends_less_at_each_level():
    from dataclasses import astuple

    # (level, send every [s], IMU stride, IMU plots, ellipses, error rows a second)
    assert astuple(live_plan(0, 1.0)) == (0, 1.0, 1, True, True, 20.0)
    assert astuple(live_plan(1, 1.0)) == (1, 2.0, 4, True, True, 10.0)
    assert astuple(live_plan(2, 1.0)) == (2, 4.0, 1, False, False, 5.0)
    assert astuple(live_plan(3, 1.0)) == (3, 8.0, 1, False, False, 5.0)
    assert astuple(live_plan(5, 0.5)) == (5, 4.0, 1, False, False, 5.0)


class _Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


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
    sh = Shedder(m, live_log_s=1.0)
    assert [sh.after_send("r1", 19.0).level for _ in range(4)] == [1, 2, 2, 2]  # 7 s: above 4, not 8
    m.report([ViewerRecording("Recording:wekf:r1", 0.0, 19.0, 19.0)], viewer="late")  # it has loaded
    assert m.backlog_s("r1") == 0.0
    m.page_requested()  # a request that never becomes a viewer
    clk.now += 61.0
    m.report([ViewerRecording("Recording:wekf:r1", 0.0, 19.0, 19.0)], viewer="first")
    assert m.backlog_s("r1") == 0.0


def test_shedder_escalates_while_the_viewer_falls_behind_and_recovers():
    clk = _Clock()
    m = BacklogMeter(clock=clk)
    sh = Shedder(m, live_log_s=1.0)
    levels = []
    for k in range(12):
        clk.now += 1.0
        # the viewer ingests a fifth of real time until k = 8 (falls behind), then catches up
        m.report([ViewerRecording("Recording:wekf:g0", 0.0, 0.2 * k if k < 8 else k - 1.0, None)])
        levels.append(sh.after_send("g0", float(k)).level)
    # the viewer lacks the sends of 0, 0, 1, 2, 3, 3, 4, 5 s ago, then none: up above 2 s and above
    # 4 s (4.0 itself is not above), down one level per send once it has everything
    assert [h[1] for h in sh.history] == [0.0, 0.0, 1.0, 2.0, 3.0, 3.0, 4.0, 5.0, 0.0, 0.0, 0.0, 0.0]
    assert levels == [0, 0, 0, 0, 1, 1, 1, 2, 1, 0, 0, 0]
    off = Shedder(BacklogMeter(clock=clk), live_log_s=1.0, enabled=False)
    for k in range(1, 12):
        clk.now += 1.0
        off.meter.report([ViewerRecording("Recording:wekf:g0", 0.0, 0.0, None)])  # a stuck viewer
        assert off.after_send("g0", float(k)).level == 0  # measures, never sheds
    assert off.history[-1][1] == pytest.approx(10.0)  # lacks the send of t=1, made 10 s ago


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
