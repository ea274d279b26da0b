"""The default Rerun blueprint of wekf: which view shows which entities, over which time range.

The entity layout it arranges is in :mod:`app.rerun_paths` (documented in ``docs/rerun-layout.md``);
``wekf replay`` writes it into the ``.rrd`` and ``wekf serve`` sends it with every live recording.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from recordings.model import Recording

from .rerun_paths import (
    EVENTS,
    MAP,
    MAP_GNSS,
    MAP_GT,
    TIMELINE,
    WORLD,
    map_run,
    run_cov,
    run_nis,
    run_nis_bound,
    run_position,
)

NIS_AXIS_MAX = 25.0
"""Top of the NIS plot's initial range (three times the 95 % chi-square bound of a 3-dof update)."""


def error_axis_m(recording: Recording) -> float:
    """Top of the error plot's initial range [m]: five times the GNSS fixes' median horizontal 1-sigma
    (10 m without it), at least 1 m; a diverged run leaves the others readable (zoom out to see it)."""
    g = recording.gnss
    std = None if g is None else g.std_n
    if std is None or not len(std):
        return 10.0
    sigma_h = float(np.median(np.hypot(std[:, 0], std[:, 1]) / np.sqrt(2.0)))
    return max(1.0, 5.0 * sigma_h) if np.isfinite(sigma_h) else 10.0


def scene_bounds(recording: Recording) -> tuple[np.ndarray, np.ndarray]:
    """Centre (E, N) and half-extents (E, N) [m] of the horizontal scene: ground truth and GNSS fixes,
    known before the replay starts (at least 5 m each way; 10 m around the origin without either)."""
    pts = []
    if recording.truth is not None and len(recording.truth):
        pts.append(recording.truth.p_n[:, :2])
    if recording.gnss is not None and len(recording.gnss):
        pts.append(recording.gnss.p_n[:, :2])
    allp = np.concatenate(pts) if pts else np.zeros((0, 2))
    allp = allp[np.isfinite(allp).all(axis=1)]
    if not len(allp):
        return np.zeros(2), np.full(2, 10.0)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    return 0.5 * (lo + hi), np.maximum(0.5 * (hi - lo), 5.0)


VIEWER_FOV_Y_RAD = math.radians(55.0)
"""The vertical field of view of a Rerun 3D view (``Eye::DEFAULT_FOV_Y`` of rerun 0.41's viewer; the
blueprint's ``EyeControls3D`` cannot set it)."""
TOP_DOWN_ASPECT = 1.0
"""Width / height the top-down view is framed for: the default layout gives it ~1.2 (3/5 of a 16:9
window); framing for 1.0 keeps the scene inside a view as narrow as it is tall."""
FRAME_MARGIN = 1.1
"""Scene half-extent -> framed half-extent (10 % of margin at the edges)."""


def top_down_eye(center_en: np.ndarray, half_en: np.ndarray, aspect: float = TOP_DOWN_ASPECT,
                 fov_y_rad: float = VIEWER_FOV_Y_RAD) -> tuple[list[float], list[float]]:
    """Eye position and look target [m, (E, N, U)] of a camera straight above ``center_en`` that frames
    the half-extents ``half_en`` (with :data:`FRAME_MARGIN`) in a view of ``aspect``: at height h the
    view shows ``h tan(fov/2)`` north and ``aspect`` times that east of the centre. The eye sits a
    millimetre-scale step south of the vertical, so "up" on screen (north) is well defined."""
    t = math.tan(0.5 * fov_y_rad)
    h = FRAME_MARGIN * max(float(half_en[1]), float(half_en[0]) / aspect) / t
    e, n = float(center_en[0]), float(center_en[1])
    return [e, n - 1e-4 * h, h], [e, n, 0.0]


def top_down_footprint(position: list[float], aspect: float = TOP_DOWN_ASPECT,
                       fov_y_rad: float = VIEWER_FOV_Y_RAD) -> tuple[float, float, float, float]:
    """What a camera at ``position`` looking straight down shows on the ground: (E min, E max, N min,
    N max) [m] (the inverse of :func:`top_down_eye`; tests check the framing with it)."""
    hn = position[2] * math.tan(0.5 * fov_y_rad)
    he = aspect * hn
    return position[0] - he, position[0] + he, position[1] - hn, position[1] + hn


def plot_axis(recording: Recording, trailing_s: float | None) -> Any:
    """A time plot's horizontal axis: the last ``trailing_s`` seconds up to the time cursor (live; an
    infinite ``trailing_s``: from the recording's start to the cursor), or the whole recording
    (``None``: a file). Zooming stays possible (``zoom_lock`` off)."""
    import rerun as rr
    import rerun.blueprint as rrb

    bound = rrb.TimeRangeBoundary
    try:
        t0, t1 = float(recording.t_start), float(recording.t_end)
    except ValueError:  # a recording without any samples
        t0 = t1 = 0.0
    if trailing_s is None:
        rng = rr.TimeRange(start=bound.absolute(seconds=t0), end=bound.absolute(seconds=max(t1, t0 + 1.0)))
    elif math.isinf(trailing_s):
        rng = rr.TimeRange(start=bound.absolute(seconds=t0), end=bound.cursor_relative())
    else:
        rng = rr.TimeRange(start=bound.cursor_relative(seconds=-trailing_s), end=bound.cursor_relative())
    return rrb.TimeAxis(view_range=rng, zoom_lock=False)


def blueprint(recording: Recording, runs: tuple[str, ...], live: bool = False,
              live_window_s: float = 20.0, live_history_s: float | None = 120.0,
              extra_paths: tuple[tuple[str, ...], tuple[str, ...]] = ((), ()),
              live_imu_behind_events: bool = True) -> Any:
    """The default layout: top-down view (and map, as a tab) left; errors, NIS, IMU tabs, events right.

    ``live`` (``wekf serve``): the time panel follows the newest data (a viewer opened mid-session
    would otherwise play from the start), the IMU plots scroll over the last ``live_window_s``
    seconds, and the top-down view, the map, the error and the NIS plots show the last
    ``live_history_s`` seconds (``None``: everything since the start; the viewer's time-range setting
    of a view widens it). Why: everything drawn since the start makes each frame of a
    software-rendered web viewer slower as the session goes on, while a bounded trail keeps the frame
    time flat (docs/results/design-timings.md), and a slower viewer ingests less of the live stream
    per second (see :class:`RerunLogger`) until it falls behind for good. The ``.rrd`` of
    ``wekf replay`` shows the whole history. ``extra_paths``: further (latest-at world entities, map
    tracks), e.g. the smoothed ones (:func:`app.smooth_log.smoothed_blueprint_paths`).
    ``live_imu_behind_events`` (live only): the IMU plots are tabs behind the events view (the active
    tab) rather than a row of their own: each view on screen costs such a viewer a share of every frame
    (docs/rerun-layout.md "Live layout"). A file keeps the IMU plots on screen.
    """
    import rerun.blueprint as rrb

    eye_pos, eye_target = top_down_eye(*scene_bounds(recording))

    def trailing(seconds: float) -> Any:
        return rrb.VisibleTimeRanges(
            timeline=TIMELINE, start=rrb.TimeRangeBoundary.cursor_relative(seconds=-seconds),
            end=rrb.TimeRangeBoundary.cursor_relative())

    up_to_cursor = rrb.VisibleTimeRanges(
        timeline=TIMELINE, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative()
    )
    history = trailing(live_history_s) if live and live_history_s is not None else up_to_cursor
    latest = rrb.VisibleTimeRanges(
        timeline=TIMELINE, start=rrb.TimeRangeBoundary.cursor_relative(),
        end=rrb.TimeRangeBoundary.cursor_relative()
    )
    # Tracks and fixes accumulate up to the time cursor; the ellipse and the marker show the latest row.
    overrides: dict[str, Any] = {f"/{run_cov(r)}": [latest] for r in runs}
    overrides.update({f"/{run_position(r)}": [latest] for r in runs})
    overrides.update({f"/{p}": [latest] for p in extra_paths[0]})
    # framed on the whole recording's extent (truth and GNSS, known up front), live and in a file
    eye = rrb.EyeControls3D(position=eye_pos, look_target=eye_target, eye_up=[0.0, 1.0, 0.0])
    world = rrb.Spatial3DView(origin=WORLD, name="top-down (E, N)", time_ranges=history,
                              overrides=overrides, eye_controls=eye)
    left: list[Any] = [world]
    if recording.origin is not None:
        # MapView has no view-wide time range: give each accumulating entity its own.
        map_over: dict[str, Any] = {f"/{p}": [history] for p in (MAP_GT, MAP_GNSS)}
        map_over.update({f"/{p}": [history] for p in (*map(map_run, runs), *extra_paths[1])})
        left.append(rrb.MapView(origin=MAP, name="map (no tiles offline)", overrides=map_over))
    imu_range: dict[str, Any] = {"time_ranges": trailing(live_window_s)} if live else {}
    plot_range: dict[str, Any] = {"time_ranges": history} if live and live_history_s is not None else {}
    # the plots' time axes: fixed spans, never the data's own (before Play a live viewer holds little
    # more than the first instant, and the axis would run over whatever span that happens to give)
    imu_range["axis_x"] = plot_axis(recording, live_window_s if live else None)
    plot_range["axis_x"] = plot_axis(recording, (live_history_s or math.inf) if live else None)
    # legends in a corner (the error and NIS plots: which run is which) or off (the IMU plots: x/y/z)
    corner = rrb.PlotLegend(corner="righttop")
    no_legend = rrb.PlotLegend(visible=False)
    imu_views = [
        rrb.Vertical(
            rrb.TimeSeriesView(origin=f"imu/{i}/acc", name=f"{i} specific force", plot_legend=no_legend,
                               **imu_range),
            rrb.TimeSeriesView(origin=f"imu/{i}/gyro", name=f"{i} angular rate", plot_legend=no_legend,
                               **imu_range),
            name=f"IMU {i}",
        )
        for i in recording.imus
    ]
    left_view = rrb.Tabs(*left, name="world") if len(left) > 1 else left[0]
    # GNSS and WMINet NIS of every run; the bounds depend only on the dof: shown once
    kinds = ("gnss", "wminet", "wminet_rel")
    nis_contents = [f"+ /{run_nis(r, k)}" for r in runs for k in kinds]
    nis_contents += [f"+ /{run_nis_bound(runs[0], k)}" for k in kinds] if runs else []
    events = rrb.TextLogView(origin=EVENTS, name="events")
    if live and live_imu_behind_events:
        # the IMU plots as tabs behind the events: a view not on screen costs a software-rendered
        # viewer nothing per frame (docs/rerun-layout.md "Live layout")
        lower = [rrb.Tabs(events, *imu_views, name="events / wheel IMUs", active_tab=0)]
    else:
        lower = [rrb.Tabs(*imu_views, name="wheel IMUs") if imu_views else rrb.TextLogView(origin=EVENTS),
                 events]
    right = rrb.Vertical(
        rrb.TimeSeriesView(origin="errors", name="horizontal position error vs GT [m]", plot_legend=corner,
                           axis_y=rrb.ScalarAxis(range=(0.0, error_axis_m(recording)), zoom_lock=False),
                           **plot_range),
        rrb.TimeSeriesView(origin="nis", name="NIS of GNSS / WMINet updates, χ² 95% bound",
                           contents=nis_contents, plot_legend=corner,
                           axis_y=rrb.ScalarAxis(range=(0.0, NIS_AXIS_MAX), zoom_lock=False), **plot_range),
        *lower,
    )
    return rrb.Blueprint(
        rrb.Horizontal(left_view, right, column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", **({"play_state": "following"} if live else {})),
        collapse_panels=False,
    )
