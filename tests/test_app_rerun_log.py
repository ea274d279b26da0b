"""The Rerun logger: what a logged file holds when read back, deferring and holding rows."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader
from test_app_fixtures import tiny_recording

from app import rerun_blueprint as B
from app import rerun_log as L
from app.export import write_rrd


def _read(path, entity, component):
    out_t, out_v = [], []
    for ch in RrdReader(path).stream():
        if ch.entity_path != entity or ch.is_static:
            continue
        b = ch.to_record_batch()
        names = b.schema.names
        col = next(n for n in names if n.endswith(component))
        out_t.append(b.column("time").cast(pa.int64()).to_numpy() / 1e9)
        out_v.extend(b.column(col).to_pylist())
    order = np.argsort(np.concatenate(out_t), kind="stable")
    return np.concatenate(out_t)[order], [out_v[i] for i in order]


def test_incremental_logging_reads_back(tmp_path):
    R = tiny_recording(duration=12.0)
    runs = ("ekf",)
    t = R.truth.t
    p = R.truth.p_n + [0.3, -0.4, 0.0]
    P = np.tile(np.diag([1.0, 0.25, 1.0]), (t.size, 1, 1))

    def fill(rec):
        lg = L.RerunLogger(rec, R, runs)
        lg.log_static()
        for a, b in ((0, 137), (137, 300), (300, t.size)):  # uneven live-like slices
            lg.log_recording(float(t[b - 1]))
            lg.log_run("ekf", t[a:b], p[a:b], P[a:b])
        lg.log_recording(R.t_end)

    s = write_rrd(tmp_path / "x.rrd", fill, blueprint=B.blueprint(R, runs))
    assert s.rows["/imu/RL/acc"] == len(R.imus["RL"])
    assert s.rows["/world/gnss"] == len(R.gnss)
    assert s.rows["/errors/ekf"] == t.size
    et, ev = _read(s.path, "/errors/ekf", "scalars")
    assert np.allclose(et, t, atol=1e-9)
    assert np.allclose(np.concatenate(ev), 0.5, atol=1e-9)  # |(0.3, -0.4)|
    # the track pieces join up into the full polyline, without gaps or repeats beyond the joints
    tt, strips = _read(s.path, "/world/runs/ekf/track", "strips")
    pieces = [np.asarray(st[0]) for st in strips]
    pts = np.concatenate([pieces[0]] + [q[1:] for q in pieces[1:]])  # pieces share their joints
    assert np.allclose(pts, p.astype(np.float32), atol=1e-4)
    assert tt[-1] == t[-1]
    # ellipses at 5 Hz over 12 s, each 3-sigma: E semi-axis 3 m
    ct, cs = _read(s.path, "/world/runs/ekf/cov", "strips")
    assert len(ct) == 60
    e0 = np.asarray(cs[0][0])
    assert np.isclose(e0[:, 0].max() - e0[:, 0].min(), 6.0, atol=1e-3)
    # map layer present because the recording has an origin
    assert s.rows["/map/gnss"] == len(R.gnss)


class _CountingStream:
    """Records every ``send_columns`` (entity, rows); offers the flush-hook protocol when asked to."""

    def __init__(self, hooks: bool):
        self.sent: list[tuple[str, int]] = []
        if hooks:
            self._hooks = []
            self.add_flush_hook = self._hooks.append

    def log(self, *a, **k):
        pass

    def send_columns(self, path, indexes, columns, strict=None):
        self.sent.append((path, len(indexes[0].as_arrow_array())))

    def flush(self):
        for h in getattr(self, "_hooks", []):
            h()


def _slices(lg, R, P, width):
    """Feed a logger the way the engine does: consecutive slices of ``width`` seconds."""
    t, p = R.truth.t, R.truth.p_n + [0.3, -0.4, 0.0]
    edges = np.arange(R.t_start, R.t_end + width, width)
    errs = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        lg.log_recording(min(b, R.t_end))
        m = (t > a) & (t <= b) if a > R.t_start else (t >= a) & (t <= b)
        if m.any():
            errs.append(lg.log_run("ekf", t[m], p[m], P[m]))
            tu = t[m][::10]
            lg.log_updates("ekf", tu, np.array(["gnss"] * tu.size), np.ones(tu.size), np.full(tu.size, 2))
    return np.concatenate(errs)


def test_deferring_stream_holds_rows_until_flush_or_batch():
    R = tiny_recording(duration=12.0)
    P = np.tile(np.diag([1.0, 0.25, 1.0]), (R.truth.t.size, 1, 1))
    live, deferred = _CountingStream(hooks=False), _CountingStream(hooks=True)
    lg_live = L.RerunLogger(live, R, ("ekf",))
    lg_def = L.RerunLogger(deferred, R, ("ekf",), L.LayoutConfig(defer_batch_s=5.0))
    assert not lg_live.deferred and lg_def.deferred
    err_live = _slices(lg_live, R, P, 0.5)
    err_def = _slices(lg_def, R, P, 0.5)
    # the error series is returned at once either way (the engine keeps it), and is the same
    assert np.array_equal(err_live, err_def) and np.allclose(err_def, 0.5, atol=1e-9)
    n_before = len(deferred.sent)
    deferred.flush()
    assert len(deferred.sent) > n_before  # the tail after the last full batch was held back
    deferred.flush()
    n_after = len(deferred.sent)
    deferred.flush()
    assert len(deferred.sent) == n_after  # nothing is sent twice

    def per_entity(sent):
        out: dict[str, list[int]] = {}
        for path, n in sent:
            out.setdefault(path, []).append(n)
        return out

    a, b = per_entity(live.sent), per_entity(deferred.sent)
    assert set(a) == set(b)
    for path in a:
        if path.endswith("/track") or path in ("world/gt", "map/gt", "map/runs/ekf"):
            continue  # pieces are also cut at send boundaries: fewer pieces when deferring
        assert sum(a[path]) == sum(b[path]), path  # same rows ...
    # ... in 24 half-second calls live, in 12 s / 5 s -> 3 batches deferred
    assert len(a["imu/RL/acc"]) == 24 and len(b["imu/RL/acc"]) == 3
    assert len(b["errors/ekf"]) == 3 and len(b["nis/ekf/gnss"]) == 3


def test_deferred_file_equals_immediate_file(tmp_path):
    """write_rrd's deferring stream and a plain stream give the same rows; tracks join to the same line."""
    R = tiny_recording(duration=12.0)
    P = np.tile(np.array([[1.0, 0.3, 0.0], [0.3, 0.25, 0.0], [0.0, 0.0, 1.0]]), (R.truth.t.size, 1, 1))

    def fill(rec):
        lg = L.RerunLogger(rec, R, ("ekf",))
        lg.log_static()
        _slices(lg, R, P, 0.7)
        lg.log_recording(R.t_end)

    s_def = write_rrd(tmp_path / "d.rrd", fill)
    s_imm = write_rrd(tmp_path / "i.rrd", fill, deferred=False)
    assert s_def.entities == s_imm.entities
    tracks = ("/world/gt", "/map/gt", "/world/runs/ekf/track", "/map/runs/ekf")
    for ent in s_imm.entities:
        if ent in tracks:
            assert s_def.rows[ent] == 12 < s_imm.rows[ent]  # one piece per second vs cut every 0.7 s
            continue
        assert s_def.rows[ent] == s_imm.rows[ent], ent
    for ent, comp in (("/errors/ekf", "scalars"), ("/world/runs/ekf/cov", "strips"),
                      ("/imu/RR/gyro", "scalars"), ("/world/runs/ekf/position", "positions"),
                      ("/nis/ekf/gnss_bound95", "scalars")):
        td, vd = _read(s_def.path, ent, comp)
        ti, vi = _read(s_imm.path, ent, comp)
        assert np.array_equal(td, ti) and vd == vi, ent
    bound = np.concatenate(_read(s_def.path, "/nis/ekf/gnss_bound95", "scalars")[1])
    assert np.allclose(bound, 5.991, atol=1e-3)
    for ent, comp in (("/world/runs/ekf/track", "strips"), ("/map/gt", "line_strings")):
        joined = []
        for path in (s_def.path, s_imm.path):
            pieces = [np.asarray(st[0]) for st in _read(path, ent, comp)[1]]
            joined.append(np.concatenate([pieces[0]] + [q[1:] for q in pieces[1:]]))
        a, b = joined
        keep = np.concatenate([[True], np.any(np.diff(b, axis=0) != 0, axis=1)])  # drop extra joints
        assert np.array_equal(a, b[keep]), ent


class _RowStream:
    """Records every ``send_columns`` as (entity, times [s], archetype of its first column)."""

    def __init__(self):
        self.rows: list[tuple[str, np.ndarray, str]] = []

    def log(self, *a, **k):
        pass

    def send_columns(self, path, indexes, columns, strict=None):
        t = indexes[0].as_arrow_array().cast(pa.int64()).to_numpy() / 1e9
        self.rows.append((path, t, list(columns)[0].component_descriptor().archetype))


def test_shed_imu_stretch_is_a_gap_not_a_line():
    """Live shedding at level 2 sends no IMU plots; when they resume, each IMU series gets one Clear
    inside the shed stretch (rerun 0.41's scalar plots break their line at a Clear), so the plot shows a
    hole instead of a straight line across data that was never sent. Level 1 (coarser) makes no gap."""
    from app.live_backlog import live_plan

    R = tiny_recording(duration=12.0)
    s = _RowStream()
    lg = L.RerunLogger(s, R, ("ekf",), L.LayoutConfig(imu_decimation=1))
    levels = {0: 0, 1: 1, 2: 1, 3: 2, 4: 2, 5: 2, 6: 0, 7: 0, 8: 2, 9: 1, 10: 0, 11: 0}  # per second
    for k in range(12):
        p = live_plan(levels[k], 1.0)
        lg.imu_stride, lg.imu_plots = p.imu_stride, p.imu_plots
        lg.log_recording(float(k + 1))
    acc = [(t, a) for path, t, a in s.rows if path == "imu/RL/acc"]
    clears = np.concatenate([t for t, a in acc if a.endswith("Clear")])
    data = np.concatenate([t for t, a in acc if a.endswith("Scalars")])
    # shed (level 2) over (3, 6] and (8, 9]: no samples there, one clear in each stretch
    assert not ((data > 3.0) & (data <= 6.0)).any() and not ((data > 8.0) & (data <= 9.0)).any()
    assert clears.size == 2
    assert 3.0 < clears[0] < 6.0 and 8.0 < clears[1] < 9.0
    # ... between the last sample before and the first one after each stretch
    for c in clears:
        assert data[data < c].max() <= np.floor(c) and data[data > c].min() > np.floor(c)
    # level 1 (coarser, 4x) is no gap: samples every 4th over (1, 3]
    mid = data[(data > 1.0) & (data <= 3.0)]
    assert mid.size > 0 and np.allclose(np.diff(mid), 4 / 100.0)
    gyro_clears = [t for path, t, a in s.rows if path == "imu/RR/gyro" and a.endswith("Clear")]
    assert len(gyro_clears) == 2  # every IMU series, acc and gyro


def test_live_map_rows_are_held_for_live_map_s_and_all_arrive(tmp_path):
    """Live (``hold``), the map's rows go out once they span ``live_map_s`` (and at the recording's end)
    instead of with every send: far fewer messages, the same rows, and the track pieces still join."""
    import rerun as rr

    R = tiny_recording(duration=12.0)
    assert R.origin is not None
    runs = ("ekf",)
    t = R.truth.t
    p = R.truth.p_n + [0.3, -0.4, 0.0]
    P = np.tile(np.diag([1.0, 0.25, 1.0]), (t.size, 1, 1))
    out = {}
    for name, live_map_s in (("every", 0.0), ("held", 5.0)):
        path = tmp_path / f"{name}.rrd"
        stream = rr.RecordingStream("wekf-test", recording_id=name)
        stream.save(str(path))
        lg = L.RerunLogger(stream, R, runs, config=L.LayoutConfig(live_map_s=live_map_s), hold=True)
        lg.log_static()
        edges = np.searchsorted(t, np.arange(float(t[0]) + 1.0, float(t[-1]), 1.0))  # 1 s live sends
        for a, b in zip(np.r_[0, edges], np.r_[edges, t.size], strict=True):
            lg.log_recording(float(t[b - 1]) if b < t.size else float(R.t_end))
            lg.log_run("ekf", t[a:b], p[a:b], P[a:b])
            lg.flush()
        stream.flush()
        stream.disconnect()
        out[name] = path
    for entity, comp in (("/map/runs/ekf", "line_strings"), ("/map/gt", "line_strings"),
                         ("/map/gnss", "positions")):
        chunks = {k: sum(1 for ch in RrdReader(v).stream() if ch.entity_path == entity and not ch.is_static)
                  for k, v in out.items()}
        assert chunks["every"] >= 11 and chunks["held"] <= 3, (entity, chunks)  # 12 sends vs 12 s / 5 s
        (t1, v1), (t2, v2) = (_read(out[k], entity, comp) for k in ("every", "held"))
        assert np.array_equal(t1, t2) and len(v1) == len(v2)
        assert all(np.allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
                   for a, b in zip(v1, v2, strict=True))
    # the held track pieces join up into the run's whole polyline, as the world view's do
    _, strips = _read(out["held"], "/map/runs/ekf", "line_strings")
    pieces = [np.asarray(st[0]) for st in strips]
    assert sum(len(q) for q in pieces) - (len(pieces) - 1) == t.size


def test_live_update_rows_held_and_bounds_once_file_complete():
    """Live (``hold``) with ``updates_every_s`` (shedding level 2), the NIS rows and WMINet fixes go out
    once they span that much recording time (and at the recording's end): fewer messages, every row; a
    NIS bound goes out only for the first run (the one the default blueprint shows). Without ``hold``
    (a file) every run's bound and every row is sent with its slice."""
    R = tiny_recording(duration=12.0)
    runs = ("ekf", "wekf")
    t_u = np.arange(0.1, 12.0, 0.2)  # 5 Hz GNSS updates of both runs, WMINet fixes of wekf at 1 Hz
    t_w = np.arange(0.5, 12.0, 1.0)
    sent = {}
    for name, hold, every in (("file", False, 0.0), ("live", True, 4.0)):
        s = _RowStream()
        lg = L.RerunLogger(s, R, runs, L.LayoutConfig(), hold=hold, updates_every_s=every)
        for k in range(12):
            t1 = float(R.t_end) if k == 11 else float(k + 1)
            lg.log_recording(t1)
            for run in runs:
                sel = (t_u > k) & (t_u <= t1)
                lg.log_updates(run, t_u[sel], np.full(sel.sum(), "gnss"), np.full(sel.sum(), 1.5),
                               np.full(sel.sum(), 2))
            sel = (t_w > k) & (t_w <= t1)
            z = np.column_stack([t_w[sel], -t_w[sel], np.zeros(sel.sum())])
            lg.log_updates("wekf", t_w[sel], np.full(sel.sum(), "wminet"), np.full(sel.sum(), 2.0),
                           np.full(sel.sum(), 3), z)
            if hold:
                lg.flush()
        sent[name] = s.rows
    def rows(name, path):
        return [t for p, t, _ in sent[name] if p == path]
    for path in ("nis/ekf/gnss", "nis/wekf/gnss", "nis/wekf/wminet", "world/runs/wekf/wminet"):
        f, v = rows("file", path), rows("live", path)
        assert np.array_equal(np.concatenate(f), np.concatenate(v)), path  # every row, in order
        assert len(f) == 12 and len(v) <= 4, (path, len(f), len(v))  # 12 sends vs 12 s / 4 s
    assert np.array_equal(np.concatenate(rows("file", "nis/ekf/gnss_bound95")),
                          np.concatenate(rows("live", "nis/ekf/gnss_bound95")))
    assert len(rows("file", "nis/wekf/gnss_bound95")) == len(rows("file", "nis/wekf/wminet_bound95")) == 12
    assert rows("live", "nis/wekf/gnss_bound95") == [] and rows("live", "nis/wekf/wminet_bound95") == []
    # a pause, a jump or a new generation sends what is held at once (engine: _send_held(everything))
    s = _RowStream()
    lg = L.RerunLogger(s, R, runs, L.LayoutConfig(), hold=True, updates_every_s=4.0)
    lg.log_updates("ekf", t_u[:3], np.full(3, "gnss"), np.full(3, 1.5), np.full(3, 2))
    lg.flush()
    assert [p for p, _, _ in s.rows if p.startswith("nis/")] == []
    lg.flush(everything=True)
    assert [p for p, _, _ in s.rows if p.startswith("nis/")] == ["nis/ekf/gnss", "nis/ekf/gnss_bound95"]
