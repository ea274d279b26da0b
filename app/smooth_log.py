"""Logging the RTS-smoothed track of each run (``wekf replay --smooth``) next to the filtered one.

The smoothed history (:meth:`filters.tracker.Tracker.smoothed_history`) exists only once a run has
been filtered to its end, so it is logged in one go after the replay, through ``send_columns`` on the
same stream and timeline as :mod:`app.rerun_log` (reusing :mod:`app.rerun_paths`' pure helpers).
Entities (documented in docs/rerun-layout.md):

- ``world/runs/<run>/smoothed``: the smoothed reference-point track, 1 s line-strip pieces;
- ``world/runs/<run>/smoothed/cov``: its k-sigma horizontal covariance ellipses (latest-at in the
  blueprint, like the filtered ones);
- ``map/runs/<run>/smoothed``: the track in WGS-84 (when the recording has a geodetic origin);
- ``errors/<run>/smoothed``: the horizontal error against ground truth at the history epochs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.rerun_log import LayoutConfig, _list_array, _list_types
from app.rerun_paths import (
    decimate_times,
    ellipse_points,
    flat,
    map_smoothed,
    piece_indices,
    segment_bounds,
    smoothed_color,
    smoothed_cov,
    smoothed_error,
    smoothed_track,
)
from recordings.conventions import enu_to_geodetic
from recordings.model import Recording


def horizontal_error(recording: Recording, t: np.ndarray, p_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Epoch times inside the truth span and the horizontal error there (truth interpolated linearly)."""
    gt = recording.truth
    if gt is None or len(gt) < 2:
        return np.zeros(0), np.zeros(0)
    inside = (t >= gt.t[0]) & (t <= gt.t[-1])
    tt = t[inside]
    e = np.stack([np.interp(tt, gt.t, gt.p_n[:, a]) for a in range(2)], axis=-1) - p_n[inside, :2]
    return tt, np.hypot(e[:, 0], e[:, 1])


def press_error_path(run: str, press: int) -> str:
    """The smoothed error series of ``wekf serve``'s press number ``press`` (0, 1, ...): a time series
    cannot be overwritten in Rerun (a range query returns every row), so each press has its own series
    and the one before is hidden."""
    return f"{smoothed_error(run)}/{press}"


def log_smoothed(rr_stream: Any, recording: Recording, run: str, index: int, t: np.ndarray, p_n: np.ndarray,
                 P_pp: np.ndarray, layout: LayoutConfig | None = None, press: int | None = None) -> None:
    """Log one run's smoothed history (``t`` (N,), ``p_n`` (N, 3), ``P_pp`` (N, 3, 3)): styles, track,
    map track, covariance ellipses and error series (see the module doc).

    ``press`` (``wekf serve``'s "smooth so far", counted per recording from 0): the tracks are logged
    as one static row each (a new press replaces the previous one whole), the ellipses at the start
    of their ``1 / cov_rate_hz`` bucket (every press logs the same times, and latest-at shows the
    newest row), the error series at :func:`press_error_path` with the previous press's hidden."""
    import rerun as rr

    cfg = layout or LayoutConfig()
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return
    c = smoothed_color(index)
    geo = recording.origin is not None
    live = press is not None
    err_path = smoothed_error(run) if press is None else press_error_path(run, press)
    if not live:
        rr_stream.log(smoothed_track(run), rr.LineStrips3D.from_fields(colors=[c], radii=[0.05]), static=True)
    rr_stream.log(smoothed_cov(run), rr.LineStrips3D.from_fields(colors=[c], radii=[0.02]), static=True)
    rr_stream.log(err_path, rr.SeriesLines(names=[f"{run} smoothed horizontal error [m]"], colors=[c]),
                  static=True)
    if press:
        rr_stream.log(press_error_path(run, press - 1), rr.SeriesLines.from_fields(visible_series=[False]),
                      static=True)
    if geo and not live:
        rr_stream.log(map_smoothed(run), rr.GeoLineStrings.from_fields(colors=[c], radii=[2.0]), static=True)

    def send(path: str, times: np.ndarray, columns: Any) -> None:
        rr_stream.send_columns(path, indexes=[rr.TimeColumn("time", duration=times)], columns=columns,
                               strict=True)

    # track: 1 s pieces that join (each starts at the previous piece's last point)
    p2 = flat(p_n)
    ends = segment_bounds(t, cfg.track_segment_s)
    idx, offsets = piece_indices(ends, False)
    pts = p2[idx]
    ones = np.ones(len(ends), dtype=np.int64)
    strip_t, geo_t = _list_types()
    if geo:
        o = recording.origin
        assert o is not None
        lat, lon, _ = enu_to_geodetic(pts, o.lat_deg, o.lon_deg, o.h_m)
        ll = np.stack([lat, lon], axis=-1)
    if live:  # the whole track, static: the next press overwrites it
        pieces = np.split(pts, offsets[1:-1])
        rr_stream.log(smoothed_track(run), rr.LineStrips3D(pieces, colors=[c], radii=[0.05]), static=True)
        if geo:
            strings = np.split(ll, offsets[1:-1])
            rr_stream.log(map_smoothed(run), rr.GeoLineStrings(lat_lon=strings, colors=[c], radii=[2.0]),
                          static=True)
    else:
        send(smoothed_track(run), t[ends - 1],
             rr.LineStrips3D.columns(strips=_list_array(pts, offsets, strip_t, np.float32)).partition(ones))
        if geo:
            send(map_smoothed(run), t[ends - 1],
                 rr.GeoLineStrings.columns(line_strings=_list_array(ll, offsets, geo_t, np.float64)
                                           ).partition(ones))
    # covariance ellipses
    sel = decimate_times(t, cfg.cov_rate_hz, -np.inf)
    if sel.size:
        P2 = np.asarray(P_pp, dtype=float)[sel, :2, :2]
        e2 = ellipse_points(np.asarray(p_n, dtype=float)[sel, :2], P2, cfg.k_sigma, cfg.ellipse_points)
        m, k = e2.shape[:2]
        e3 = np.zeros((m * k, 3), dtype=np.float32)
        e3[:, :2] = e2.reshape(-1, 2)
        strips = _list_array(e3, np.arange(m + 1) * k, strip_t, np.float32)
        t_ell = np.floor(t[sel] * cfg.cov_rate_hz) / cfg.cov_rate_hz if live else t[sel]
        send(smoothed_cov(run), t_ell,
             rr.LineStrips3D.columns(strips=strips).partition(np.ones(m, np.int64)))
    # error against ground truth
    et, err = horizontal_error(recording, t, np.asarray(p_n, dtype=float))
    if et.size:
        send(err_path, et, rr.Scalars.columns(scalars=err))


def smoothed_histories(trackers: dict[str, Any]) -> dict[str, Any]:
    """Every run's :meth:`~filters.tracker.Tracker.smoothed_history`, by run name, one after the other
    (a run aligned from GNSS runs its hindsight second pass only to the alignment and splices it onto its
    own store, :mod:`filters.smoother_align`: too short to be worth a forked worker)."""
    return {n: trk.smoothed_history() for n, trk in trackers.items()}


def log_smoothed_runs(rr_stream: Any, recording: Recording, trackers: dict[str, Any],
                      layout: LayoutConfig | None = None) -> dict[str, Any]:
    """Smooth every run's Tracker (recorded with ``store_smoother``; :func:`smoothed_histories`) and log
    it; returns the smoothed histories by run name (in the order of ``trackers``, which gives the
    colours)."""
    out = smoothed_histories(trackers)
    for i, (name, h) in enumerate(out.items()):
        log_smoothed(rr_stream, recording, name, i, h.t, h.p_n, h.P_pp, layout)
    return out


def smoothed_blueprint_paths(runs: tuple[str, ...]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The smoothed entities the blueprint must treat like the filtered ones: (latest-at in the world
    view: the ellipses; accumulating on the map: the map tracks)."""
    return tuple(smoothed_cov(r) for r in runs), tuple(map_smoothed(r) for r in runs)
