"""``wekf serve``'s "smooth so far" button (app.engine_smooth): it smooths a snapshot of every run in the
background while the live engine keeps stepping, equals the offline smoother on the same epochs, logs the
``replay --smooth`` entities, draws the tracks in the panel, and drops a job overtaken by a seek back."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from test_app_fixtures import short_session
from test_app_replay import _columns

from app.engine import EngineConfig
from app.engine_smooth import SmoothProgress, progress_text, smoothing_specs
from app.panel import ControlPanel
from app.serve import free_port
from app.sources import Session


@pytest.fixture(scope="module")
def session():
    s = short_session(20.0)
    return Session(s.recording, smoothing_specs(s.specs), s.displacements, s.layout)


def _rrd_sink(path, prefix):
    """A ``rerun_factory`` for the engine that saves every generation's stream to ``path`` (recording id
    ``<prefix>-<generation>``), and the list of the streams it made (to close with :func:`_close`)."""
    import rerun as rr

    streams = []

    def factory(gen):
        s = rr.RecordingStream("wekf-test", recording_id=f"{prefix}-{gen}")
        s.save(str(path))
        streams.append(s)
        return s

    return factory, streams


def _close(streams):
    """Flush and disconnect the streams of :func:`_rrd_sink` (the .rrd is complete afterwards)."""
    for s in streams:
        s.flush()
        s.disconnect()


def _hold_after_first_run(panel, until):
    """Wrap the panel's progress callback: the worker, having smoothed its first run, waits until
    ``until()`` holds (at most 60 s); returns the list of progress seen and whether the wait succeeded."""
    seen: list[SmoothProgress] = []
    held: list[bool] = []
    shown = panel.smoother.on_progress

    def on_progress(p):
        shown(p)
        seen.append(p)
        if p.state == "smoothing" and p.runs_done == 1 and threading.current_thread().name == "wekf-smoother":
            ok = threading.Event()
            for _ in range(600):
                if until():
                    ok.set()
                    break
                ok.wait(0.1)
            held.append(ok.is_set())

    panel.smoother.on_progress = on_progress
    return seen, held


def test_button_smooths_in_the_background_equal_to_offline(session, tmp_path):
    rrd = tmp_path / "live.rrd"
    factory, streams = _rrd_sink(rrd, "smooth")
    eng = session.engine(rerun_factory=factory, config=EngineConfig(layout=session.layout, tick_s=0.02))
    panel = ControlPanel(eng, port=free_port("127.0.0.1", 18190), refresh_s=3600)
    try:
        eng.seek_now(eng.t_start + 8.0)
        job_t = []
        seen, held = _hold_after_first_run(
            panel, lambda: panel.smoother.job is not None and eng.status.t > panel.smoother.job.t + 1.0)
        eng.start(playing=True)
        eng.set_speed(4.0)
        wall_press = len(eng.step_log)
        panel._on_smooth(None)  # what a click on "smooth so far" runs (viser's callback thread)
        assert panel.smoother.wait(120.0)
        steps_during = len(eng.step_log) - wall_press
        eng.pause()
        eng.barrier()
        job_t.append(panel.smoother.job.t)
    finally:
        eng.stop()
    try:
        p = panel.smoother.progress
        assert p.state == "done", p
        assert held == [True]  # the engine replayed on (> 1 s further) while the worker held its result
        assert steps_during > 5
        assert [s.runs_done for s in seen if s.state == "smoothing"][-1] == 2
        job = panel.smoother.job
        assert job.t >= eng.t_start + 8.0 - 1e-9 and eng.status.t > job.t + 1.0
        assert panel.handles["smooth_progress"].value == pytest.approx(100.0)
        assert "smoothed up to" in panel.handles["smooth_text"].content
        assert set(panel.scene._smoothed) == {"ekf", "wekf"}
        # the same epochs smoothed offline: a fresh Tracker filtered to the capture time
        for spec in session.specs:
            trk = session.make_tracker(spec)
            trk.advance_to(job.t)
            off, filt = trk.smoothed_history(), trk.history
            got = job.smoothed[spec.name]
            assert len(got.t) == len(off.t) > 30
            np.testing.assert_array_equal(got.t, off.t)
            np.testing.assert_allclose(got.p_n, off.p_n, rtol=0, atol=1e-9)
            np.testing.assert_allclose(got.P_pp, off.P_pp, rtol=1e-6, atol=1e-12)
            assert np.abs(got.p_n[:, :2] - filt.p_n[:, :2]).max() > 1e-3  # smoothing changed the track
        _close(streams)
        cols = _columns(rrd)
        for name, h in job.smoothed.items():
            static, _ = _rrd_rows(rrd, f"/world/runs/{name}/smoothed")  # a press logs the track static
            pieces = [np.asarray(q) for q in [s for s in static if "strips" in s][-1]["strips"][0]]
            pts = np.concatenate([pieces[0]] + [q[1:] for q in pieces[1:]])
            np.testing.assert_allclose(pts[:, :2], h.p_n[:, :2], rtol=1e-6, atol=1e-3)
            t_err, _ = cols[f"/errors/{name}/smoothed/0"]
            np.testing.assert_allclose(t_err, h.t, atol=1e-9)
    finally:
        panel.close()


def test_a_seek_back_during_smoothing_drops_the_job(session):
    eng = session.engine(config=EngineConfig(layout=session.layout, tick_s=0.02))
    panel = ControlPanel(eng, port=free_port("127.0.0.1", 18195), refresh_s=3600)
    try:
        eng.seek_now(eng.t_start + 10.0)
        refused = []

        def seek_back():
            refused.append(panel.smoother.start())  # a second press while the job runs
            return eng.seek(eng.t_start + 2.0).done.wait(30.0)

        _, held = _hold_after_first_run(panel, seek_back)
        eng.start(playing=False)
        panel._on_smooth(None)
        assert panel.smoother.wait(120.0)
        eng.barrier()
        p = panel.smoother.progress
        assert held == [True] and refused == [False]
        assert p.state == "dropped" and "seeked back" in progress_text(p, eng.t_start)
        assert eng.status.generation == panel.smoother.job.generation + 1
        assert panel.scene._smoothed == {}
        # a new press smooths the new generation
        panel.smoother.on_progress = lambda _p: None
        assert panel.smoother.start() and panel.smoother.wait(120.0)
        assert panel.smoother.progress.state == "done"
        assert panel.smoother.job.t == pytest.approx(eng.t_start + 2.0)
    finally:
        eng.stop()
        panel.close()


def test_progress_text():
    assert "not run" in progress_text(SmoothProgress(), 0.0)
    p = SmoothProgress(state="smoothing", t=12.0, runs_done=1, runs_total=3)
    assert progress_text(p, 2.0) == "<small>smoothing up to t = 10.0 s: run 2 of 3…</small>"
    assert p.fraction == pytest.approx(1 / 3) and p.busy
    done = SmoothProgress(state="done", t=12.0, runs_done=3, runs_total=3, epochs=300, seconds=0.5)
    assert done.fraction == 1.0 and not done.busy and "300 epochs" in progress_text(done, 2.0)


def _rrd_rows(path, entity):
    """(static rows, temporal (times [s], rows)) of one entity's main data column in an .rrd."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    static, ts, vs = [], [], []
    for ch in RrdReader(path).stream():
        if ch.entity_path != entity:
            continue
        b = ch.to_record_batch()
        names = b.schema.names
        if ch.is_static:
            static.append({n.split(":")[-1]: b.column(n).to_pylist() for n in names})
            continue
        data = [n for n in names if n.split(":")[-1] in ("strips", "scalars")]
        if "time" in names and data:
            ts.extend((b.column("time").cast(pa.int64()).to_numpy() / 1e9).tolist())
            vs.extend(b.column(data[0]).to_pylist())
    return static, (np.asarray(ts), vs)


def test_a_second_press_replaces_the_first_tracks(session, tmp_path):
    """Two presses in one generation (the second after replaying further): the .rrd read back holds the
    second press's track as the only (static) world / map track, the ellipses at the same bucket times
    (latest-at shows the second press's), and its own error series with the first press's hidden."""
    rrd = tmp_path / "two.rrd"
    factory, streams = _rrd_sink(rrd, "two")
    eng = session.engine(rerun_factory=factory, config=EngineConfig(layout=session.layout, tick_s=0.02))
    panel = ControlPanel(eng, port=free_port("127.0.0.1", 18197), refresh_s=3600)
    jobs = []
    try:
        eng.seek_now(eng.t_start + 6.0)
        eng.start(playing=False)
        for t in (6.0, 12.0):
            eng.seek(eng.t_start + t).done.wait(60.0)
            assert panel.smoother.start() and panel.smoother.wait(120.0)
            assert panel.smoother.progress.state == "done"
            jobs.append(panel.smoother.job)
        eng.barrier()
    finally:
        eng.stop()
        panel.close()
    assert jobs[0].generation == jobs[1].generation and jobs[1].t > jobs[0].t + 5.0
    _close(streams)
    for name in jobs[1].smoothed:
        first, second = jobs[0].smoothed[name], jobs[1].smoothed[name]
        assert len(second.t) > len(first.t) + 20
        static, (t_tr, _) = _rrd_rows(rrd, f"/world/runs/{name}/smoothed")
        assert t_tr.size == 0  # no temporal track rows: nothing of the first press can show through
        strips = [s for s in static if "strips" in s]
        assert len(strips) == 2  # one per press; the store keeps the newest static row only
        pts = [np.asarray(p) for p in strips[-1]["strips"][0]]
        got = np.concatenate([pts[0]] + [q[1:] for q in pts[1:]])
        np.testing.assert_allclose(got[:, :2], second.p_n[:, :2], rtol=1e-6, atol=1e-3)
        # ellipses: every press logs at the same bucket times, the second covers the first's
        _, (t0, _) = _rrd_rows(rrd, f"/world/runs/{name}/smoothed/cov")
        t_b = np.unique(t0)
        n_first = np.sum(np.diff(np.floor(first.t * 5.0)) != 0) + 1
        assert np.allclose(t_b * 5.0, np.round(t_b * 5.0), atol=1e-6)
        assert t0.size == len(t_b) + n_first  # the first press's bucket times are all logged again
        # error series: the second press's own, the first's hidden
        st0, (te0, _) = _rrd_rows(rrd, f"/errors/{name}/smoothed/0")
        st1, (te1, v1) = _rrd_rows(rrd, f"/errors/{name}/smoothed/1")
        np.testing.assert_allclose(te0, first.t, atol=1e-9)
        np.testing.assert_allclose(te1, second.t, atol=1e-9)
        assert any(s.get("visible_series") == [[False]] for s in st0)
        assert not any(s.get("visible_series") == [[False]] for s in st1)
        assert np.isfinite(np.concatenate(v1)).all()


@pytest.mark.slow
def test_worker_smooths_a_gnss_aligned_run_through_its_alignment():
    """A run whose heading was aligned from GNSS: the job's worker runs the hindsight second pass from
    the captured inputs and gets the offline smoother's track (Tracker.smoothed_history) exactly."""
    from types import SimpleNamespace

    from test_filters_smoother import _sim

    from app.engine_smooth import LiveSmoother, SmoothJob
    from filters.smoother_align import hindsight_inputs
    from filters.tracker import Tracker

    rec, cfg = _sim(4, 60.0, ("RL", "RR"), heading="gnss", wheel_speed=True, nhc=True, store_smoother=True)
    trk = Tracker(rec, cfg)
    trk.advance_to(rec.t_start + 50.0)
    submitted = []
    eng = SimpleNamespace(specs=(SimpleNamespace(config=cfg),), status=SimpleNamespace(generation=0),
                          submit=submitted.append)
    sm = LiveSmoother(eng)
    job = SmoothJob(generation=0, t=trk.t, inputs={"ekf-nhc": (trk.smoother_store.frozen(), trk.history,
                                                               trk.geom, hindsight_inputs(trk))})
    sm._smooth(job)
    assert len(submitted) == 1 and sm.progress.runs_done == 1
    ref = trk.smoothed_history()
    got = job.smoothed["ekf-nhc"]
    assert not got.aligning.any() and len(got.t) > len(trk.history.t)
    np.testing.assert_array_equal(got.p_n, ref.p_n)
