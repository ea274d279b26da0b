"""A viewer that connects late to ``wekf serve``'s gRPC proxy gets the recent window, not the session.

A second gRPC client (``app.serve.snapshot_proxy``: a ``rerun --save`` child) connects once the replay
has streamed many times the proxy's memory limit; what it receives is bounded in bytes and messages, it
is the newest part of the session, and it still carries what every viewer needs (the blueprint, the
static styles).
"""

from __future__ import annotations

import math
import time

import pytest

from app.serve import LiveServer, ServeConfig, free_port, snapshot_proxy


def _chunks(path):
    """(temporal chunks, their time range [s], static entity paths, blueprint chunks) of an .rrd."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    temporal, static, t_lo, t_hi = 0, set(), math.inf, -math.inf
    for ch in reader.stream():
        if ch.is_static:
            static.add(ch.entity_path)
            continue
        temporal += 1
        col = ch.to_record_batch().column("time").to_pylist()
        secs = [c.total_seconds() for c in col if c is not None]
        if secs:
            t_lo, t_hi = min(t_lo, min(secs)), max(t_hi, max(secs))
    blueprint = sum(1 for bp in reader.blueprints() for _ in reader.stream(store=bp))
    return temporal, (t_lo, t_hi), static, blueprint


@pytest.mark.slow
def test_a_late_client_gets_only_the_recent_window(tmp_path):
    from test_app_fixtures import short_session

    from app.engine import EngineConfig

    cfg = ServeConfig(viewer="none", grpc_port=free_port("127.0.0.1", 19976),
                      panel_port=free_port("127.0.0.1", 18380), playing=True, speed=20.0)
    # sends every 0.05 s of wall time at x20: a message per entity and second of recording, as live x1
    with LiveServer(short_session(60.0), cfg, engine_config=EngineConfig(live_log_s=0.05)) as server:
        eng = server.engine
        deadline = time.monotonic() + 120.0
        while eng.status.t < eng.status.t_end - 1e-6 and time.monotonic() < deadline:
            time.sleep(0.2)
        st = eng.status
        assert st.t >= st.t_end - 1e-6, "the replay did not finish"
        eng.barrier()
        server._streams[-1].flush(timeout_sec=5.0)
        late = snapshot_proxy(server.grpc_url, tmp_path / "late.rrd", wait_s=4.0)
    size = late.stat().st_size
    temporal, (t_lo, t_hi), static, blueprint = _chunks(late)
    limit = 256 * 1024
    assert cfg.memory_limit == "256KiB"
    # bounded: the proxy's limit (which the blueprint and the static rows count against), a few dozen
    # data messages
    assert size <= limit + 64 * 1024, size
    assert 5 <= temporal <= 150, temporal
    # the newest part of a 60 s session that streamed many times the limit
    assert t_hi >= st.t_end - 1.0 and t_lo >= st.t_start + 40.0, (t_lo, t_hi, st.t_start, st.t_end)
    # what any viewer needs to show it: the layout and the series styles
    assert blueprint >= 1
    assert {"/errors/ekf", "/world"} <= static, static
    # the blueprint as served, read back from the stream: four views on screen, no IMU plot among them
    from test_app_rerun_blueprint import views_on_screen

    assert views_on_screen(late) == [("3D", "world"), ("TimeSeries", "errors"), ("TimeSeries", "nis"),
                                     ("TextLog", "events")]
