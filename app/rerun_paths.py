"""The Rerun entity paths of wekf, its colours, and the pure geometry helpers the logger draws with.

The layout is designed once here and documented in ``docs/rerun-layout.md``: every time-varying row
is on the one timeline :data:`TIMELINE` (a duration: seconds of recording time). The helpers
(:func:`ellipse_points`, :func:`segment_bounds`, :func:`piece_indices`, :func:`decimate_times`,
:func:`chi2_bound`) have no side effects and are tested on their own.
"""

from __future__ import annotations

import numpy as np

TIMELINE = "time"

# --- entity paths (see docs/rerun-layout.md) -------------------------------------------------------
WORLD = "world"
GT_TRACK = "world/gt"
GNSS_POINTS = "world/gnss"
MAP = "map"
MAP_GT = "map/gt"
MAP_GNSS = "map/gnss"
EVENTS = "events"


def run_track(run: str) -> str:
    return f"world/runs/{run}/track"


def run_position(run: str) -> str:
    return f"world/runs/{run}/position"


def run_cov(run: str) -> str:
    return f"world/runs/{run}/cov"


def run_wminet(run: str) -> str:
    return f"world/runs/{run}/wminet"


def map_run(run: str) -> str:
    return f"map/runs/{run}"


def run_error(run: str) -> str:
    return f"errors/{run}"


def run_nis(run: str, kind: str) -> str:
    return f"nis/{run}/{kind}"


def run_nis_bound(run: str, kind: str) -> str:
    return f"nis/{run}/{kind}_bound95"


def imu_acc(imu_id: str) -> str:
    return f"imu/{imu_id}/acc"


def imu_gyro(imu_id: str) -> str:
    return f"imu/{imu_id}/gyro"


# Colours: GT black-ish, GNSS green, WMINet magenta, runs from a palette in order.
GT_COLOR = (30, 30, 30)
GNSS_COLOR = (40, 170, 60)
WMINET_COLOR = (200, 60, 200)
RUN_PALETTE = ((230, 120, 20), (30, 110, 230), (200, 30, 40), (120, 80, 200), (20, 160, 160))


def run_color(index: int) -> tuple[int, int, int]:
    return RUN_PALETTE[index % len(RUN_PALETTE)]


def smoothed_track(run: str) -> str:
    return f"world/runs/{run}/smoothed"


def smoothed_cov(run: str) -> str:
    return f"world/runs/{run}/smoothed/cov"


def map_smoothed(run: str) -> str:
    return f"map/runs/{run}/smoothed"


def smoothed_error(run: str) -> str:
    return f"errors/{run}/smoothed"


def smoothed_color(index: int) -> tuple[int, int, int]:
    """The run's colour, lightened (the smoothed track sits on top of the filtered one)."""
    return tuple(int(0.55 * c + 0.45 * 255) for c in run_color(index))  # type: ignore[return-value]


# --- pure helpers ----------------------------------------------------------------------------------


def ellipse_points(center_en: np.ndarray, P_en: np.ndarray, k_sigma: float, n: int = 36) -> np.ndarray:
    """Closed k-sigma ellipses of 2x2 covariances, as polylines.

    ``center_en`` (M, 2), ``P_en`` (M, 2, 2) symmetric PSD -> (M, n + 1, 2) points (first == last).
    The principal axes come from the eigen-decomposition, so correlated (rotated) covariances are
    drawn correctly, which ``Ellipses2D`` cannot do.
    """
    center_en = np.asarray(center_en, dtype=float).reshape(-1, 2)
    P = np.asarray(P_en, dtype=float).reshape(-1, 2, 2)
    P = 0.5 * (P + np.swapaxes(P, -1, -2))
    w, V = np.linalg.eigh(P)  # (M, 2), (M, 2, 2); columns of V are the axes
    radii = k_sigma * np.sqrt(np.clip(w, 0.0, None))  # (M, 2)
    ang = np.linspace(0.0, 2.0 * np.pi, n + 1)
    unit = np.stack([np.cos(ang), np.sin(ang)], axis=-1)  # (n+1, 2)
    scaled = unit[None, :, :] * radii[:, None, :]  # (M, n+1, 2)
    pts = scaled @ np.swapaxes(V, -1, -2) + center_en[:, None, :]  # rows: V @ scaled point
    pts[:, -1] = pts[:, 0]
    return pts


def flat(p_n: np.ndarray) -> np.ndarray:
    """Positions projected onto the horizontal plane (E, N, 0): the top-down view shows no height."""
    out = np.array(p_n, dtype=float, copy=True).reshape(-1, 3)
    out[:, 2] = 0.0
    return out


def segment_bounds(t: np.ndarray, seg_dt: float) -> np.ndarray:
    """Indices splitting a sorted time vector into pieces of at most ``seg_dt`` seconds of span.

    Returns ``ends`` (K,) such that piece j is ``[ends[j-1], ends[j])`` with ``ends[-1] == len(t)``;
    pieces break where ``floor(t / seg_dt)`` changes. Empty input -> empty array.
    """
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return np.zeros(0, dtype=np.int64)
    bucket = np.floor(t / seg_dt).astype(np.int64)
    breaks = np.flatnonzero(np.diff(bucket)) + 1
    return np.concatenate([breaks, [t.size]]).astype(np.int64)


def chi2_bound(dof: int, prob: float = 0.95) -> float:
    """The ``prob`` quantile of the chi-square distribution with ``dof`` degrees of freedom."""
    from scipy.stats import chi2

    return float(chi2.ppf(prob, dof))


def decimate_times(t: np.ndarray, rate_hz: float, last_t: float) -> np.ndarray:
    """Indices of samples that start a new ``1/rate_hz`` bucket after time ``last_t``."""
    t = np.asarray(t, dtype=float)
    if t.size == 0 or rate_hz <= 0:
        return np.zeros(0, dtype=np.int64)
    b = np.floor(t * rate_hz)
    prev = np.concatenate([[np.floor(last_t * rate_hz) if np.isfinite(last_t) else -np.inf], b[:-1]])
    return np.flatnonzero(b != prev).astype(np.int64)


def piece_indices(ends: np.ndarray, has_prev: bool) -> tuple[np.ndarray, np.ndarray]:
    """Point indices and offsets of track pieces that join up.

    Points are indexed in ``Q = [prev, p0, p1, ...]`` if ``has_prev`` else ``Q = [p0, p1, ...]``.
    Piece j covers samples ``[ends[j-1], ends[j])`` and starts with the sample (or ``prev``) before it,
    so consecutive pieces share their joint. Returns ``(idx, offsets)``: piece j is
    ``Q[idx[offsets[j]:offsets[j+1]]]``.
    """
    ends = np.asarray(ends, dtype=np.int64)
    a = np.concatenate([[0], ends[:-1]])
    if has_prev:
        starts, stops = a, ends + 1
    else:
        starts, stops = np.maximum(a - 1, 0), ends
    lengths = stops - starts
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    idx = np.arange(offsets[-1]) + np.repeat(starts - offsets[:-1], lengths)
    return idx, offsets
