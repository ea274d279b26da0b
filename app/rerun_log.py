"""Bulk logging of wekf's recording and runs into Rerun through ``send_columns``.

The entity layout is in :mod:`app.rerun_paths` (documented in ``docs/rerun-layout.md``), the default
blueprint in :mod:`app.rerun_blueprint`. Every time-varying row is on the one timeline ``"time"`` (a
duration: seconds of recording time). Logging is incremental:
:class:`RerunLogger` appends the rows of a time slice, so the same code serves the headless replay
(one slice: the whole recording) and live streaming (many small slices). Every call goes through
``send_columns`` on an explicit :class:`rerun.RecordingStream` -- there is no per-sample ``log`` and
no reliance on the thread-local time context.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from recordings.conventions import enu_to_geodetic
from recordings.model import Recording

from .rerun_paths import (
    EVENTS,
    GNSS_COLOR,
    GNSS_POINTS,
    GT_COLOR,
    GT_TRACK,
    MAP_GNSS,
    MAP_GT,
    TIMELINE,
    WMINET_COLOR,
    WORLD,
    chi2_bound,
    decimate_times,
    ellipse_points,
    flat,
    imu_acc,
    imu_gyro,
    map_run,
    piece_indices,
    run_color,
    run_cov,
    run_error,
    run_nis,
    run_nis_bound,
    run_position,
    run_track,
    run_wminet,
    segment_bounds,
)

log = logging.getLogger(__name__)

# --- arrow fast paths ------------------------------------------------------------------------------
# Many strips per batch: building the arrow list array from one flat point array and its offsets costs
# a few numpy calls, where Rerun's generic converter walks the strips one by one in Python.


@functools.cache
def _list_types() -> tuple[Any, Any]:
    """Arrow types of ``LineStrip3D`` (list of f32 x3) and ``GeoLineString`` (list of f64 x2) batches.

    Taken from Rerun's own converters once, so a hand-built array is accepted as-is by the archetypes.
    """
    import rerun as rr

    strip = rr.components.LineStrip3DBatch([np.zeros((2, 3))]).as_arrow_array().type
    geo = rr.components.GeoLineStringBatch([np.zeros((2, 2))]).as_arrow_array().type
    return strip, geo


def _list_array(points: np.ndarray, offsets: np.ndarray, list_type: Any, dtype: type) -> Any:
    """An arrow list-of-fixed-size-list array: strip j is ``points[offsets[j]:offsets[j+1]]``."""
    import pyarrow as pa

    pts = np.ascontiguousarray(points, dtype=dtype)
    inner = pa.FixedSizeListArray.from_arrays(pa.array(pts.reshape(-1)), type=list_type.value_type)
    return pa.ListArray.from_arrays(pa.array(np.asarray(offsets, dtype=np.int32)), inner, type=list_type)


# --- the logger ------------------------------------------------------------------------------------


LIVE_IMU_HZ = 20.0
"""Display rate [Hz] of the IMU plots in a live session (``wekf serve``): a plot a person watches needs
no more, and a software-rendered viewer draws every sample it has. ``wekf replay`` keeps every sample."""


def live_imu_decimation(recording: Recording) -> int:
    """Every how many IMU samples a live session logs one (the fastest IMU at about :data:`LIVE_IMU_HZ`)."""
    rates = [1.0 / float(np.median(np.diff(s.t))) for s in recording.imus.values() if len(s.t) >= 2]
    return max(1, round(max(rates) / LIVE_IMU_HZ)) if rates else 1


@dataclass(frozen=True)
class LayoutConfig:
    """What is drawn and how densely."""

    k_sigma: float = 3.0  # covariance ellipse scale
    cov_rate_hz: float = 5.0  # covariance ellipses per second of recording time
    position_rate_hz: float = 20.0  # current-position marker rate
    track_segment_s: float = 1.0  # a track is logged as line-strip pieces of this span
    imu_decimation: int = 1  # log every k-th IMU sample (1: all)
    ellipse_points: int = 36
    # On a deferring stream (``write_rrd``): send buffered rows once they span this much recording time
    # (bounds the memory held back; larger batches mean fewer, cheaper ``send_columns`` calls).
    defer_batch_s: float = 120.0
    # Live (``hold``): the map's rows (a tab not shown by default) go out once they span this much
    # recording time, and at the recording's end, not with every send: 4 of ~25 messages a send fewer
    # for a viewer whose ingest is bounded in messages (docs/rerun-layout.md "Live stream"). 0: every send.
    live_map_s: float = 10.0

    def __post_init__(self) -> None:
        if self.k_sigma <= 0 or self.cov_rate_hz <= 0 or self.position_rate_hz <= 0:
            raise ValueError("k_sigma, cov_rate_hz and position_rate_hz must be positive")
        if self.track_segment_s <= 0 or self.imu_decimation < 1:
            raise ValueError("track_segment_s must be positive and imu_decimation >= 1")
        if not self.defer_batch_s > 0:
            raise ValueError("defer_batch_s must be positive")
        if not self.live_map_s >= 0:
            raise ValueError("live_map_s must be >= 0")


@dataclass
class _Cursor:
    """Per-stream logging progress (what has been sent already)."""

    last_point: np.ndarray | None = None  # last track point (continuity between pieces)
    last_cov_t: float = -np.inf
    last_pos_t: float = -np.inf
    last_err_t: float = -np.inf


@dataclass
class _Pending:
    """Rows held back on a deferring stream, in call order (consecutive slices)."""

    rec_until: float | None = None  # log_recording target not sent yet
    runs: dict[str, list[tuple[np.ndarray, ...]]] = field(default_factory=dict)  # t, p_n, P_pp, err_t, err
    updates: dict[str, list[tuple[Any, ...]]] = field(default_factory=dict)  # t, kind, nis, dof, z_n
    events: list[tuple[np.ndarray, list[str], list[str]]] = field(default_factory=list)
    t_hi: float = -np.inf  # newest time held back

    def empty(self) -> bool:
        return self.rec_until is None and not self.runs and not self.updates and not self.events


@dataclass
class _MapRows:
    """Live map rows held back (``LayoutConfig.live_map_s``), per entity, in call order."""

    points: dict[str, list[tuple[np.ndarray, np.ndarray]]] = field(default_factory=dict)  # t, (lat, lon)
    lines: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = field(default_factory=dict)
    t_lo: float = np.inf  # oldest / newest time held
    t_hi: float = -np.inf

    def note(self, t: np.ndarray) -> None:
        if t.size:
            self.t_lo, self.t_hi = min(self.t_lo, float(t.min())), max(self.t_hi, float(t.max()))


@dataclass
class RerunLogger:
    """Logs one recording and several named runs into a :class:`rerun.RecordingStream`.

    Call :meth:`log_static` once, then :meth:`log_recording` / :meth:`log_run` / :meth:`log_updates`
    / :meth:`log_events` with consecutive, non-overlapping time slices. Not thread safe: the engine
    thread owns it.

    Deferring: on a stream that offers ``add_flush_hook`` (the file stream of
    :func:`app.export.write_rrd`, which nobody watches while it is written), the logger registers
    :meth:`flush` there and holds rows back, sending them as a few large batches: every
    ``config.defer_batch_s`` of recording time and when the stream is flushed: each ``send_columns``
    call has a fixed cost, which small slices would pay many times. The rows are the same either way,
    except that track pieces are no longer cut at slice boundaries.

    Holding (``hold``, live viewing): data rows are held the same way until the owner calls
    :meth:`flush`, but events (:meth:`log_events`) are sent at once. Every send is one message per
    entity, and the Rerun viewer ingests messages for only a few milliseconds per frame it draws: a
    slow (software-rendered) web viewer falls behind without bound when it gets many small messages a
    second, and an event queued behind them shows up seconds late (figures in
    docs/results/design-timings.md). On any other stream every call sends at once.
    """

    rr_stream: Any  # rerun.RecordingStream
    recording: Recording
    runs: tuple[str, ...]
    config: LayoutConfig = field(default_factory=LayoutConfig)
    hold: bool = False  # live: hold data rows until flush(), send events at once (see above)
    # live shedding (app.live_backlog.LivePlan, set by the engine): coarser or no IMU plots, no ellipses
    imu_stride: int = 1
    imu_plots: bool = True
    ellipses: bool = True
    error_rate_hz: float = 0.0  # > 0: the error plot's rows decimated to this rate (0: every epoch)
    # live (hold): NIS, bounds and WMINet fixes held until they span this much recording time (0: each send)
    updates_every_s: float = 0.0
    _rec_t: float = field(default=-np.inf, init=False)  # recording streams sent up to here
    _imu_shed_from: float | None = field(default=None, init=False)  # IMU plots not sent after this time
    _cursors: dict[str, _Cursor] = field(default_factory=dict, init=False)

    def __post_init__(self) -> None:
        self._cursors = {name: _Cursor() for name in (*self.runs, "__gt__")}
        self._nis_bound_cache: dict[int, float] = {}
        self._styled: set[tuple[str, str]] = set()
        self._rec_req = -np.inf  # recording streams requested up to here (== _rec_t unless deferring)
        self._pending = _Pending()
        self._map = _MapRows()
        self._slow: dict[str, list[tuple[Any, ...]]] = {}  # live updates held for updates_every_s, per run
        self._gt_en: tuple[np.ndarray, np.ndarray] | None = None
        try:  # held-back rows are measured from here
            self._drained_t = float(self.recording.t_start)
        except ValueError:  # a recording without any samples
            self._drained_t = -np.inf
        hook = getattr(self.rr_stream, "add_flush_hook", None)
        self._file_deferred = callable(hook)
        if self._file_deferred:
            hook(self.flush)

    @property
    def deferred(self) -> bool:
        """Whether data rows are held back until :meth:`flush` (a file stream's hook, or ``hold``)."""
        return self._file_deferred or self.hold

    # -- helpers
    def _tcol(self, t: np.ndarray) -> Any:
        import rerun as rr

        return rr.TimeColumn(TIMELINE, duration=np.asarray(t, dtype=float))

    def _send(self, path: str, t: np.ndarray, columns: Any) -> None:
        """One ``send_columns`` on the timeline, strict: a malformed batch raises instead of warning."""
        self.rr_stream.send_columns(path, indexes=[self._tcol(t)], columns=columns, strict=True)

    @property
    def has_geo(self) -> bool:
        return self.recording.origin is not None

    def _geo(self, p_n: np.ndarray) -> np.ndarray:
        o = self.recording.origin
        assert o is not None
        lat, lon, _ = enu_to_geodetic(p_n, o.lat_deg, o.lon_deg, o.h_m)
        return np.stack([lat, lon], axis=-1)

    def _hold(self, t_hi: float) -> None:
        """Note the newest held-back time; send everything once the held rows span a whole batch."""
        self._pending.t_hi = max(self._pending.t_hi, t_hi)
        if self._pending.t_hi - self._drained_t >= self.config.defer_batch_s:
            self.flush()

    def flush(self, everything: bool = False) -> None:
        """Send every held-back row (no-op when not deferring or nothing is held); live, the update rows
        of ``updates_every_s`` only once they span it, or with ``everything``."""
        pend = self._pending
        if pend.empty() and not (everything and self._slow):
            return
        self._pending = _Pending()
        if np.isfinite(pend.t_hi):
            self._drained_t = pend.t_hi
        if pend.rec_until is not None:
            self._send_recording(pend.rec_until)
        for run, parts in pend.runs.items():
            t, p, P, et, e = (np.concatenate([x[i] for x in parts]) for i in range(5))
            self._send_run(run, t, p, P, et, e)
        for run, uparts in self._due_updates(pend.updates, everything).items():
            t, kind, nis, dof = (np.concatenate([x[i] for x in uparts]) for i in range(4))
            if all(x[4] is None for x in uparts):
                z = None
            else:
                z = np.concatenate([x[4] if x[4] is not None else np.full((len(x[0]), 3), np.nan)
                                    for x in uparts])
            self._send_updates(run, t, kind, nis, dof, z)
        if pend.events:
            self._send_events(np.concatenate([e[0] for e in pend.events]),
                              [s for e in pend.events for s in e[1]], [s for e in pend.events for s in e[2]])
        self._flush_map()

    def _at_end(self) -> bool:
        """The recording streams have been requested up to the recording's end."""
        try:
            return self._rec_req >= float(self.recording.t_end) - 1e-9
        except ValueError:
            return True

    def _due_updates(self, new: dict[str, list[tuple[Any, ...]]],
                     everything: bool = False) -> dict[str, list[tuple[Any, ...]]]:
        """The update rows to send now: live with ``updates_every_s``, ``new`` joins the held ones, which
        go out once they span that much recording time (or the recording has been sent to its end);
        otherwise everything held and ``new``."""
        for run, parts in new.items():
            self._slow.setdefault(run, []).extend(parts)
        if self.hold and self.updates_every_s > 0 and not (everything or self._at_end()):
            ts = [float(x[0][i]) for ps in self._slow.values() for x in ps if len(x[0]) for i in (0, -1)]
            if not ts or max(ts) - min(ts) < self.updates_every_s:
                return {}
        due, self._slow = self._slow, {}
        return due

    # -- the map (live: held for live_map_s)
    def _map_held(self) -> bool:
        return self.hold and self.config.live_map_s > 0

    def _send_geo_points(self, path: str, t: np.ndarray, latlon: np.ndarray) -> None:
        import rerun as rr

        if self._map_held():
            self._map.points.setdefault(path, []).append((t, latlon))
            self._map.note(t)
        else:
            self._send(path, t, rr.GeoPoints.columns(positions=latlon))

    def _send_geo_lines(self, path: str, times: np.ndarray, pts: np.ndarray, offsets: np.ndarray) -> None:
        """Line strings ``pts[offsets[j]:offsets[j+1]]`` [(lat, lon)], one per row of ``times``."""
        import rerun as rr

        if self._map_held():
            self._map.lines.setdefault(path, []).append((times, pts, offsets))
            self._map.note(times)
            return
        geo = _list_array(pts, offsets, _list_types()[1], np.float64)
        ones = np.ones(len(times), dtype=np.int64)
        self._send(path, times, rr.GeoLineStrings.columns(line_strings=geo).partition(ones))

    def _flush_map(self) -> None:
        """Send the held map rows once they span ``live_map_s`` or the recording has been sent to its end."""
        m = self._map
        if not (m.points or m.lines):
            return
        if not (self._at_end() or m.t_hi - m.t_lo >= self.config.live_map_s):
            return
        self._map = _MapRows()
        held, self.hold = self.hold, False  # send now
        try:
            for path, parts in m.points.items():
                self._send_geo_points(path, np.concatenate([p[0] for p in parts]),
                                      np.concatenate([p[1] for p in parts]))
            for path, lparts in m.lines.items():
                shift = np.cumsum([0] + [len(p[1]) for p in lparts[:-1]])
                offsets = np.concatenate([[0]] + [p[2][1:] + k for p, k in zip(lparts, shift, strict=True)])
                self._send_geo_lines(path, np.concatenate([p[0] for p in lparts]),
                                     np.concatenate([p[1] for p in lparts]), offsets)
        finally:
            self.hold = held

    # -- static
    def log_static(self) -> None:
        """Coordinate system, series styles and names: everything that does not change with time."""
        import rerun as rr

        rr_stream = self.rr_stream
        rr_stream.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for imu in self.recording.imus:
            for path, unit in ((imu_acc(imu), "m/s²"), (imu_gyro(imu), "rad/s")):
                rr_stream.log(path, rr.SeriesLines(names=[f"x [{unit}]", f"y [{unit}]", f"z [{unit}]"],
                                             colors=[(220, 50, 50), (50, 170, 50), (50, 80, 220)],
                                             widths=[1.0, 1.0, 1.0]), static=True)
        # Colours and sizes are static components next to temporal positions (a different component).
        rr_stream.log(GT_TRACK, rr.LineStrips3D.from_fields(colors=[GT_COLOR], radii=[0.04]), static=True)
        rr_stream.log(GNSS_POINTS, rr.Points3D.from_fields(colors=[GNSS_COLOR], radii=[0.12]), static=True)
        if self.has_geo:
            rr_stream.log(MAP_GT, rr.GeoLineStrings.from_fields(colors=[GT_COLOR], radii=[2.0]), static=True)
            rr_stream.log(MAP_GNSS, rr.GeoPoints.from_fields(colors=[GNSS_COLOR], radii=[2.0]), static=True)
        for i, run in enumerate(self.runs):
            c = run_color(i)
            rr_stream.log(run_track(run), rr.LineStrips3D.from_fields(colors=[c], radii=[0.06]), static=True)
            rr_stream.log(run_cov(run), rr.LineStrips3D.from_fields(colors=[c], radii=[0.03]), static=True)
            rr_stream.log(run_position(run), rr.Points3D.from_fields(colors=[c], radii=[0.3]), static=True)
            rr_stream.log(run_wminet(run), rr.Points3D.from_fields(colors=[WMINET_COLOR], radii=[0.08]),
                    static=True)
            if self.has_geo:
                rr_stream.log(map_run(run), rr.GeoLineStrings.from_fields(colors=[c], radii=[2.0]),
                              static=True)
            rr_stream.log(run_error(run), rr.SeriesLines(names=[f"{run} horizontal error [m]"], colors=[c]),
                    static=True)
            for kind in ("gnss", "wminet"):
                self._style_nis(run, kind)

    def _style_nis(self, run: str, kind: str) -> None:
        """Series names / colours of one run's NIS of one update kind (once per kind)."""
        import rerun as rr

        if (run, kind) in self._styled:
            return
        self._styled.add((run, kind))
        c = run_color(self.runs.index(run))
        cc = c if kind == "gnss" else tuple(int(0.6 * x) for x in c) if kind.startswith("wminet") \
            else tuple(int(0.5 * x + 110) for x in c)
        self.rr_stream.log(run_nis(run, kind),
                           rr.SeriesPoints(names=[f"{run} NIS {kind}"], colors=[cc], marker_sizes=[2.0]),
                           static=True)
        self.rr_stream.log(run_nis_bound(run, kind),
                           rr.SeriesLines(names=[f"{run} {kind} χ² 95%"], colors=[cc], widths=[0.5]),
                           static=True)

    # -- recording streams
    def log_recording(self, t_until: float) -> None:
        """GT, GNSS fixes and every IMU's signals with time in (previous call, ``t_until``]."""
        if t_until <= self._rec_req:
            return
        self._rec_req = t_until
        if self.deferred:
            self._pending.rec_until = t_until
            self._hold(t_until)
        else:
            self._send_recording(t_until)

    def _send_recording(self, t_until: float) -> None:
        import rerun as rr

        t0 = self._rec_t
        if t_until <= t0:
            return
        R = self.recording
        step = self.config.imu_decimation * max(1, self.imu_stride)
        if not self.imu_plots:  # shed: remember where the plots stop
            if self._imu_shed_from is None and R.imus:
                self._imu_shed_from = t0
        elif self._imu_shed_from is not None:  # plots resume: break their lines over the shed stretch
            t_gap = 0.5 * (max(self._imu_shed_from, float(R.t_start)) + t0)
            for imu_id in R.imus:
                for path in (imu_acc(imu_id), imu_gyro(imu_id)):
                    self._send(path, np.array([t_gap]), rr.Clear.columns(is_recursive=[False]))
            self._imu_shed_from = None
        for imu_id, s in R.imus.items() if self.imu_plots else ():
            a, b = np.searchsorted(s.t, [t0, t_until], side="right")
            sel = np.arange(a, b)
            if step > 1:
                sel = sel[(sel % step) == 0]
            if sel.size == 0:
                continue
            ts = s.t[sel]
            self._send(imu_acc(imu_id), ts, rr.Scalars.columns(scalars=s.f_s[sel]))
            self._send(imu_gyro(imu_id), ts, rr.Scalars.columns(scalars=s.w_s[sel]))
        g = R.gnss
        if g is not None:
            sel = np.flatnonzero((g.t > t0) & (g.t <= t_until))
            if sel.size:
                self._send(GNSS_POINTS, g.t[sel], rr.Points3D.columns(positions=flat(g.p_n[sel])))
                if self.has_geo:
                    latlon = np.stack([g.lat_deg[sel], g.lon_deg[sel]], axis=-1)
                    self._send_geo_points(MAP_GNSS, g.t[sel], latlon)
        gt = R.truth
        if gt is not None:
            sel = np.flatnonzero((gt.t > t0) & (gt.t <= t_until))
            if sel.size:
                self._log_track(GT_TRACK, MAP_GT if self.has_geo else None, "__gt__", gt.t[sel], gt.p_n[sel])
        self._rec_t = t_until

    def _log_track(self, path: str, geo_path: str | None, key: str, t: np.ndarray, p_n: np.ndarray) -> None:
        """A horizontal polyline in pieces of ``track_segment_s``, each logged at its last point's time."""
        import rerun as rr

        cur = self._cursors[key]
        p2 = flat(p_n)
        ends = segment_bounds(t, self.config.track_segment_s)
        has_prev = cur.last_point is not None
        idx, offsets = piece_indices(ends, has_prev)
        Q = np.vstack([cur.last_point[None, :], p2]) if cur.last_point is not None else p2
        pts = Q[idx]
        cur.last_point = p2[-1].copy()
        times = t[ends - 1]
        ones = np.ones(len(ends), dtype=np.int64)  # one strip per row
        strips = _list_array(pts, offsets, _list_types()[0], np.float32)
        self._send(path, times, rr.LineStrips3D.columns(strips=strips).partition(ones))
        if geo_path is not None:  # GeoLineStrings take (lat, lon) pairs; one line string per piece
            self._send_geo_lines(geo_path, times, self._geo(pts), offsets)

    # -- runs
    def log_run(self, run: str, t: np.ndarray, p_n: np.ndarray, P_pp: np.ndarray) -> np.ndarray | None:
        """A slice of one run's per-epoch history: track, position marker, covariance, error vs GT.

        ``t`` (N,), ``p_n`` (N, 3), ``P_pp`` (N, 3, 3) or (N, 2, 2) position covariance.
        Returns the horizontal error series that was (or, deferring, will be) logged, or ``None``
        without truth.
        """
        t = np.array(t, dtype=float)  # copies: held-back rows must not change with the caller's arrays
        if t.size == 0:
            return None
        p_n = np.array(p_n, dtype=float)
        P_pp = np.array(np.asarray(P_pp, dtype=float)[:, :2, :2])
        ee = self._error(t, p_n)
        et, err = ee if ee is not None else (np.zeros(0), np.zeros(0))
        if self.deferred:
            self._pending.runs.setdefault(run, []).append((t, p_n, P_pp, et, err))
            self._hold(float(t[-1]))
        else:
            self._send_run(run, t, p_n, P_pp, et, err)
        return None if ee is None else err

    def _error(self, t: np.ndarray, p_n: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Epoch times inside the truth span and the horizontal error there (truth interpolated)."""
        gt = self.recording.truth
        if gt is None or len(gt) < 2:
            return None
        inside = (t >= gt.t[0]) & (t <= gt.t[-1])
        if not inside.any():
            return None
        tt = t[inside]
        if self._gt_en is None:  # contiguous E and N columns once (np.interp copies strided ones per call)
            self._gt_en = (np.ascontiguousarray(gt.p_n[:, 0], dtype=float),
                           np.ascontiguousarray(gt.p_n[:, 1], dtype=float))
        e = np.stack([np.interp(tt, gt.t, col) for col in self._gt_en], axis=-1) - p_n[inside, :2]
        return tt, np.hypot(e[:, 0], e[:, 1])

    def _send_run(self, run: str, t: np.ndarray, p_n: np.ndarray, P_pp: np.ndarray, err_t: np.ndarray,
                  err: np.ndarray) -> None:
        import rerun as rr

        cur = self._cursors[run]
        cfg = self.config
        self._log_track(run_track(run), map_run(run) if self.has_geo else None, run, t, p_n)
        # current position marker
        idx = decimate_times(t, cfg.position_rate_hz, cur.last_pos_t)
        if idx.size:
            self._send(run_position(run), t[idx], rr.Points3D.columns(positions=flat(p_n[idx])))
            cur.last_pos_t = float(t[idx[-1]])
        # covariance ellipses (horizontal, k-sigma, rotated), one closed strip per row
        idx = decimate_times(t, cfg.cov_rate_hz, cur.last_cov_t)
        if idx.size and self.ellipses:
            pts2 = ellipse_points(p_n[idx, :2], P_pp[idx, :2, :2], cfg.k_sigma, cfg.ellipse_points)
            m, k = pts2.shape[:2]
            pts3 = np.zeros((m * k, 3), dtype=np.float32)
            pts3[:, :2] = pts2.reshape(-1, 2)
            strips = _list_array(pts3, np.arange(m + 1) * k, _list_types()[0], np.float32)
            ones = np.ones(m, dtype=np.int64)
            self._send(run_cov(run), t[idx], rr.LineStrips3D.columns(strips=strips).partition(ones))
            cur.last_cov_t = float(t[idx[-1]])
        # horizontal error against GT (live: at most error_rate_hz rows a second, a plot's display rate)
        if err_t.size and self.error_rate_hz > 0:
            idx = decimate_times(err_t, self.error_rate_hz, cur.last_err_t)
            if idx.size:
                self._send(run_error(run), err_t[idx], rr.Scalars.columns(scalars=err[idx]))
                cur.last_err_t = float(err_t[idx[-1]])
        elif err_t.size:
            self._send(run_error(run), err_t, rr.Scalars.columns(scalars=err))

    def log_updates(self, run: str, t: np.ndarray, kind: np.ndarray, nis: np.ndarray, dof: np.ndarray,
                    z_n: np.ndarray | None = None) -> None:
        """NIS of each update (with its chi-square 95% bound); WMINet fixes as points if ``z_n`` given.

        ``kind`` holds ``"gnss"`` / ``"wminet"`` (other kinds are logged under their own name);
        ``z_n`` (N, 3) positions to draw for WMINet updates (NaN rows are skipped).
        """
        t = np.array(t, dtype=float)
        if t.size == 0:
            return
        kind = np.array(kind)
        nis = np.array(nis, dtype=float)
        dof = np.array(dof, dtype=int)
        z = None if z_n is None else np.array(z_n, dtype=float).reshape(-1, 3)
        if not (kind.shape == nis.shape == dof.shape == t.shape and (z is None or len(z) == t.size)):
            raise ValueError(f"log_updates({run!r}): t, kind, nis, dof (and z_n) need one row per update")
        if self.deferred:
            self._pending.updates.setdefault(run, []).append((t, kind, nis, dof, z))
            self._hold(float(t.max()))
        else:
            self._send_updates(run, t, kind, nis, dof, z)

    def _send_updates(self, run: str, t: np.ndarray, kind: np.ndarray, nis: np.ndarray, dof: np.ndarray,
                      z_n: np.ndarray | None) -> None:
        import rerun as rr

        for k in np.unique(kind):
            sel = np.flatnonzero((kind == k) & np.isfinite(nis))
            if sel.size == 0:
                continue
            self._style_nis(run, str(k))
            dofs, inv = np.unique(dof[sel], return_inverse=True)
            bounds = np.array([self._bound(int(d)) for d in dofs])[inv]
            self._send(run_nis(run, str(k)), t[sel], rr.Scalars.columns(scalars=nis[sel]))
            # live, only the bounds the default blueprint shows (the first run's: a bound depends only on
            # the update's dof, so every run's is the same line); a file has every run's
            if not self.hold or run == self.runs[0]:
                self._send(run_nis_bound(run, str(k)), t[sel], rr.Scalars.columns(scalars=bounds))
        if z_n is not None:
            sel = np.flatnonzero((kind == "wminet") & np.all(np.isfinite(z_n), axis=-1))
            if sel.size:
                self._send(run_wminet(run), t[sel], rr.Points3D.columns(positions=flat(z_n[sel])))

    def _bound(self, dof: int) -> float:
        if dof not in self._nis_bound_cache:
            self._nis_bound_cache[dof] = chi2_bound(dof)
        return self._nis_bound_cache[dof]

    def log_events(self, t: np.ndarray, text: list[str], level: list[str] | None = None) -> None:
        """Text log rows (toggles, rejected updates, outages) at their recording times."""
        t = np.array(t, dtype=float)
        if t.size == 0:
            return
        lv = list(level) if level is not None else ["INFO"] * len(text)
        if self._file_deferred:
            self._pending.events.append((t, list(text), lv))
            self._hold(float(t.max()))
        else:
            self._send_events(t, list(text), lv)

    def _send_events(self, t: np.ndarray, text: list[str], level: list[str]) -> None:
        import rerun as rr

        self._send(EVENTS, t, rr.TextLog.columns(text=text, level=level))
