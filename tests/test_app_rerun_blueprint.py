"""The default blueprint: live following, time ranges, legends, axis ranges."""

from __future__ import annotations

import math

import pytest

from app import rerun_blueprint as B
from app import rerun_log as L


def test_live_blueprint_follows_and_scrolls_the_imu_plots():
    from recordings.default import default_recording

    rec = default_recording()

    def imu_views(bp):
        return [v for tab in imu_tabs(bp) for v in tab.contents]

    live = B.blueprint(rec, ("ekf", "wekf"), live=True)
    assert str(live.time_panel.play_state).lower().endswith("following")
    views = imu_views(live)
    assert len(views) == 2 * len(rec.imus)
    assert all("VisibleTimeRanges" in (v.properties or {}) for v in views)
    file_bp = B.blueprint(rec, ("ekf", "wekf"))
    assert file_bp.time_panel.play_state is None
    assert not any("VisibleTimeRanges" in (v.properties or {}) for v in imu_views(file_bp))

    # live, the top-down view, the error and the NIS plots show the last 120 s (a software-rendered
    # viewer gets slower with everything drawn since the start); the file, and history_s=None, all of it
    def start_s(view):  # the start boundary relative to the cursor [s]; -inf when infinite
        rng = view.properties["VisibleTimeRanges"].ranges.as_arrow_array().to_pylist()
        start = rng[0]["range"]["start"]
        return -math.inf if start is None else start / 1e9

    def history_views(bp):
        world = bp.root_container.contents[0].contents[0]  # left: tabs of top-down and map
        return [world, *bp.root_container.contents[1].contents[:2]]

    assert [start_s(v) for v in history_views(live)] == [-120.0] * 3
    full = B.blueprint(rec, ("ekf", "wekf"), live=True, live_history_s=None)
    for bp in (file_bp, full):
        world, errors, nis = history_views(bp)
        assert start_s(world) == -math.inf  # everything up to the cursor
        assert "VisibleTimeRanges" not in {**(errors.properties or {}), **(nis.properties or {})}


def test_blueprint_plot_legends_and_error_axis():
    """Error and NIS legends sit in a corner, the IMU plots have none; the error axis starts at five
    GNSS sigmas (a diverged run does not squash the others); live IMU plots are decimated to ~20 Hz."""
    from recordings.default import default_recording

    rec = default_recording()
    assert B.error_axis_m(rec) == pytest.approx(5 * 2.5)  # the default's GNSS: 2.5 m per axis
    assert L.live_imu_decimation(rec) == 6  # 120 Hz -> 20 Hz
    bp = B.blueprint(rec, ("ekf", "wekf"))
    errors, nis, imu_tabs = bp.root_container.contents[1].contents[:3]

    def prop(view, archetype, field):
        return getattr(view.properties[archetype], field).as_arrow_array().to_pylist()

    assert prop(errors, "ScalarAxis", "range") == [[0.0, 12.5]]
    assert prop(nis, "ScalarAxis", "range") == [[0.0, B.NIS_AXIS_MAX]]
    assert prop(errors, "PlotLegend", "corner") == prop(nis, "PlotLegend", "corner") == [2]  # right top
    for tab in imu_tabs.contents:
        for view in tab.contents:
            assert prop(view, "PlotLegend", "visible") == [False]


def imu_tabs(bp):
    """The IMU tabs (one vertical container of two plots per IMU) of a blueprint: in a file, the right
    column is errors, NIS, IMU tabs, events; live, errors, NIS, and one tab container whose first tab is
    the events view."""
    import rerun.blueprint as rrb

    tabs = bp.root_container.contents[1].contents[2]
    return [t for t in tabs.contents if not isinstance(t, rrb.TextLogView)]


def test_live_imu_plots_are_tabs_behind_the_events():
    """Live, the IMU plots are not on screen by default: the events view is the active tab of the lower
    right container and every IMU's plots are further tabs of it (four views drawn per frame instead of
    six); a file, and live_imu_behind_events=False, keep the IMU tabs and the events view apart."""
    import rerun.blueprint as rrb

    from recordings.default import default_recording

    rec = default_recording()
    live = B.blueprint(rec, ("ekf", "wekf"), live=True)
    right = live.root_container.contents[1].contents
    assert [type(v).__name__ for v in right] == ["TimeSeriesView", "TimeSeriesView", "Tabs"]
    lower = right[2]
    assert isinstance(lower.contents[0], rrb.TextLogView) and lower.active_tab == 0
    assert [t.name for t in lower.contents[1:]] == [f"IMU {i}" for i in rec.imus]
    for bp in (B.blueprint(rec, ("ekf", "wekf")),
               B.blueprint(rec, ("ekf", "wekf"), live=True, live_imu_behind_events=False)):
        right = bp.root_container.contents[1].contents
        assert [type(v).__name__ for v in right] == ["TimeSeriesView", "TimeSeriesView", "Tabs",
                                                     "TextLogView"]
        assert [t.name for t in right[2].contents] == [f"IMU {i}" for i in rec.imus]


def test_every_plot_view_carries_a_time_axis_range():
    """No plot takes its time axis from the data (before Play a live viewer holds only the first instant):
    live, the IMU plots span the last 20 s up to the cursor and the error / NIS plots the last 120 s (from
    the recording's start with history_s=None); in a file, every plot spans the whole recording."""
    from recordings.default import default_recording

    rec = default_recording()

    def plots(bp):
        right = bp.root_container.contents[1].contents
        return right[:2], [v for tab in imu_tabs(bp) for v in tab.contents]

    def axis(view):
        rng = view.properties["TimeAxis"].view_range.as_arrow_array()
        start, end = rng.field("start"), rng.field("end")
        kinds = [b.type.field(b.type_codes[0].as_py()).name for b in (start, end)]
        return kinds, rng.to_pylist()[0]

    history, imu = plots(B.blueprint(rec, ("ekf", "wekf"), live=True))
    assert len(imu) == 2 * len(rec.imus)
    for v in imu:
        assert axis(v) == (["CursorRelative", "CursorRelative"], {"start": -20_000_000_000, "end": 0})
    for v in history:
        assert axis(v) == (["CursorRelative", "CursorRelative"], {"start": -120_000_000_000, "end": 0})
    history, _ = plots(B.blueprint(rec, ("ekf",), live=True, live_history_s=None))
    for v in history:
        assert axis(v) == (["Absolute", "CursorRelative"], {"start": int(rec.t_start * 1e9), "end": 0})
    history, imu = plots(B.blueprint(rec, ("ekf",)))
    for v in (*history, *imu):
        assert axis(v) == (["Absolute", "Absolute"],
                           {"start": int(rec.t_start * 1e9), "end": int(rec.t_end * 1e9)})
        assert v.properties["TimeAxis"].zoom_lock.as_arrow_array().to_pylist() == [False]


@pytest.mark.parametrize("live", [True, False])
def test_top_down_view_frames_the_truth_track(live):
    """The top-down view's eye (live and in a file) looks straight down on the recording's extent: what
    it shows with the viewer's 55 degree field of view contains every truth point and GNSS fix, and the
    track fills at least half of the framed height or width (not a blob in an empty view)."""
    import dataclasses

    import numpy as np

    from recordings.default import default_recording

    rec = default_recording()
    # move the drive far from the origin, as a real ENU track that starts elsewhere would be
    rec = dataclasses.replace(
        rec, truth=dataclasses.replace(rec.truth, p_n=rec.truth.p_n + [300.0, -120.0, 0.0]),
        gnss=dataclasses.replace(rec.gnss, p_n=rec.gnss.p_n + [300.0, -120.0, 0.0]))
    bp = B.blueprint(rec, ("ekf", "wekf"), live=live)
    world = bp.root_container.contents[0].contents[0]
    eye = world.properties["EyeControls3D"]
    pos = eye.position.as_arrow_array().to_pylist()[0]
    target = eye.look_target.as_arrow_array().to_pylist()[0]
    assert abs(pos[0] - target[0]) < 1e-2 and abs(pos[1] - target[1]) < 1e-2 and pos[2] > 0  # straight down
    e0, e1, n0, n1 = B.top_down_footprint(pos)
    pts = np.concatenate([rec.truth.p_n[:, :2], rec.gnss.p_n[:, :2]])
    assert (pts[:, 0] > e0).all() and (pts[:, 0] < e1).all()
    assert (pts[:, 1] > n0).all() and (pts[:, 1] < n1).all()
    span = pts.max(axis=0) - pts.min(axis=0)
    assert max(span[0] / (e1 - e0), span[1] / (n1 - n0)) > 0.5


def test_the_served_blueprint_read_back_bounds_every_live_time_range(tmp_path):
    """The blueprint ``wekf serve`` sends (ServeConfig's history), saved and read back: every view and
    override time range on ``time`` starts a bounded span before the cursor (history views
    ``history_s``, IMU plots 20 s), none from the beginning of time: a frame's cost stays flat however
    long the session."""
    from rerun.chunk import RrdReader

    from app.serve import ServeConfig
    from recordings.default import default_recording

    rec = default_recording()
    history = ServeConfig().history_s
    assert history is not None and history <= 60.0
    starts: dict[str, list[float | None]] = {}
    for name, kw in (("live", {"live": True, "live_history_s": history}), ("file", {})):
        path = tmp_path / f"{name}.rbl"
        B.blueprint(rec, ("ekf", "wekf"), **kw).save("wekf", str(path))
        reader = RrdReader(path)
        starts[name] = []
        for store in reader.blueprints():
            for ch in reader.stream(store=store):
                if not ch.entity_path.endswith("VisibleTimeRanges"):
                    continue
                for row in ch.to_record_batch().column("VisibleTimeRanges:ranges").to_pylist():
                    for r in row or []:
                        assert r["timeline"] == "time"
                        assert r["range"]["end"] == 0  # up to the cursor
                        s = r["range"]["start"]
                        starts[name].append(None if s is None else s / 1e9)
    live = starts["live"]
    # top-down, errors, NIS, two plots per IMU (and the map's entities)
    assert len(live) >= 3 + 2 * len(rec.imus)
    assert all(s is not None and -history <= s <= 0.0 for s in live), live
    assert sorted(set(live)) == [-history, -20.0]
    assert None in starts["file"]  # a file shows everything up to the cursor


def views_on_screen(path):
    """The views a viewer draws by default with the blueprint in ``path`` (an ``.rbl``, or an ``.rrd``
    holding a blueprint), read back from its chunks: (view class, origin) of every view reached from the
    viewport's root container, entering only the active tab of a tab container (its first without an
    ``active_tab``)."""
    import uuid

    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    rows: dict[str, dict] = {}
    for store in reader.blueprints():
        for ch in reader.stream(store=store):
            batch = ch.to_record_batch()
            row = rows.setdefault(ch.entity_path.lstrip("/"), {})
            for name in batch.schema.names:
                if ":" in name:
                    values = batch.column(name).to_pylist()
                    row[name.split(":", 1)[1]] = values[-1]  # the latest row: a list
    # the viewport's root container id: the 16 bytes of a UUID
    root = f"container/{uuid.UUID(bytes=bytes(rows['viewport']['root_container'][0]))}"
    tabs_kind = 1  # ContainerKind: 1 tabs, 2 horizontal, 3 vertical, 4 grid
    drawn = []

    def walk(path: str) -> None:
        row = rows[path]
        if path.startswith("view/"):
            drawn.append((row["class_identifier"][0], row["space_origin"][0]))
            return
        contents = row.get("contents") or []
        if row["container_kind"] == [tabs_kind] and contents:
            contents = (row.get("active_tab") or contents)[:1]
        for child in contents:
            walk(child)

    walk(root)
    return drawn


def test_the_live_blueprint_read_back_draws_four_views_the_file_six(tmp_path):
    """Saved and read back: live, a viewer draws the top-down view, the error and NIS plots and the
    events (4 views: no IMU plot on screen); the file's blueprint keeps the first IMU's two plots on
    screen (6 views)."""
    from recordings.default import default_recording

    rec = default_recording()
    drawn = {}
    for name, kw in (("live", {"live": True, "live_history_s": 60.0}), ("file", {})):
        path = tmp_path / f"{name}.rbl"
        B.blueprint(rec, ("ekf", "wekf"), **kw).save("wekf", str(path))
        drawn[name] = views_on_screen(path)
    assert drawn["live"] == [("3D", "world"), ("TimeSeries", "errors"), ("TimeSeries", "nis"),
                             ("TextLog", "events")]
    first = rec.imus[0] if isinstance(rec.imus, (list, tuple)) else next(iter(rec.imus))
    assert drawn["file"] == [("3D", "world"), ("TimeSeries", "errors"), ("TimeSeries", "nis"),
                             ("TimeSeries", f"imu/{first}/acc"), ("TimeSeries", f"imu/{first}/gyro"),
                             ("TextLog", "events")]
