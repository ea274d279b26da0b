"""The Tracker's outputs over time: the per-epoch :class:`History` and the :class:`Event` log.

:class:`HistoryBuffer` holds the history as one preallocated float table (a row per epoch);
:func:`record_epoch` appends one epoch (reference point, its covariance, velocity, yaw, biases) computed
from the filter state, for a wheel IMU in one compiled call
(:func:`filters.output_kernels.history_row_wheel`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from filters.measurements import ImuGeometry, point_position, vehicle_dcm
from filters.output_kernels import history_row_wheel
from filters.small import dcm1
from filters.state import N_ERR, YAW, NominalState

UNKNOWN_YAW_VAR = math.pi**2 / 3.0
"""Variance of a heading uniform on the circle [rad^2]: what the history reports while it is unknown."""

#: Machine-readable :attr:`Event.tag` values (counted per run by :func:`count_tags`).
TAG_ALIGNED = "aligned"  # the heading was aligned from GNSS (the first alignment and every re-alignment)
TAG_LOST = "lost"  # the filter declared itself lost (GNSS rejected too often) and re-aligns
EVENT_TAGS = (TAG_ALIGNED, TAG_LOST)


@dataclass
class Event:
    """A human-readable event (toggle, rejected update, outage, initialization); ``tag`` marks the ones
    that are counted (:data:`EVENT_TAGS`)."""

    t: float
    text: str
    level: str = "INFO"
    tag: str | None = None


def count_tags(events: list[Event]) -> dict[str, int]:
    """How many events carry each of :data:`EVENT_TAGS` (every tag present, 0 when absent)."""
    out = dict.fromkeys(EVENT_TAGS, 0)
    for e in events:
        if e.tag in out:
            out[e.tag] += 1
    return out


@dataclass
class History:
    """Per-epoch arrays (copies of the :class:`HistoryBuffer`)."""

    t: np.ndarray
    p_n: np.ndarray  # (N, 3) reference point (vehicle-frame origin) [m]
    P_pp: np.ndarray  # (N, 3, 3) its covariance [m^2]
    v_n: np.ndarray  # (N, 3) IMU velocity [m/s]
    yaw: np.ndarray  # (N,) vehicle yaw from the axle [rad]
    q_nb: np.ndarray  # (N, 4)
    b_a: np.ndarray  # (N, 3)
    b_g: np.ndarray  # (N, 3)
    P_diag: np.ndarray  # (N, 15)
    p_imu: np.ndarray  # (N, 3) IMU position [m]
    aligning: np.ndarray  # (N,) bool: the heading is unknown (being aligned); p_n, P_pp from GNSS alone


HIST_FIELDS = ("t", "p_n", "P_pp", "v_n", "yaw", "q_nb", "b_a", "b_g", "P_diag", "p_imu", "aligning")
HIST_SHAPES = {"t": (), "p_n": (3,), "P_pp": (3, 3), "v_n": (3,), "yaw": (), "q_nb": (4,), "b_a": (3,),
                "b_g": (3,), "P_diag": (N_ERR,), "p_imu": (3,), "aligning": ()}
HIST_DTYPES = {"aligning": bool}


def _columns() -> tuple[dict[str, slice], int]:
    out, c = {}, 0
    for k in HIST_FIELDS:
        w = math.prod(HIST_SHAPES[k])
        out[k] = slice(c, c + w)
        c += w
    return out, c


#: Each field's columns in a :class:`HistoryBuffer` row (in ``HIST_FIELDS`` order; ``aligning`` stored as
#: 0.0 / 1.0) and the row width, 46 (:func:`filters.output_kernels.history_row_wheel` writes this layout).
HIST_COLUMNS, HIST_WIDTH = _columns()


class HistoryBuffer:
    """The per-epoch history as one preallocated (capacity, ``HIST_WIDTH``) float table that grows by
    doubling (TLIO's buffer); field ``k`` of epoch ``i`` is ``row(i)[HIST_COLUMNS[k]]``.

    Appending writes one row (no per-epoch array objects, one compiled call for a wheel IMU); slices,
    truncation (restore) and pickling (parallel replay) are array operations.
    """

    def __init__(self, capacity: int = 1024) -> None:
        self.n = 0
        self._f = np.empty((capacity, HIST_WIDTH))

    def __len__(self) -> int:
        return self.n

    @property
    def last_t(self) -> float | None:
        """Time of the newest epoch (None when empty)."""
        return float(self._f[self.n - 1, 0]) if self.n else None

    def append(self) -> np.ndarray:
        """Make room for one more epoch; returns its row (a view, ``HIST_WIDTH`` floats) to write it into."""
        if self.n == self._f.shape[0]:
            f = np.empty((2 * self.n, HIST_WIDTH))
            f[: self.n] = self._f[: self.n]
            self._f = f
        self.n += 1
        return self._f[self.n - 1]

    def truncate(self, n: int) -> None:
        self.n = max(0, min(self.n, n))

    def field(self, k: str, a: int, b: int) -> np.ndarray:
        """A copy of field ``k`` of epochs ``a:b`` (within what exists), in its :data:`HIST_SHAPES` shape."""
        cols = self._f[a:b, HIST_COLUMNS[k]]
        if k in HIST_DTYPES:
            return (cols[:, 0] != 0.0).astype(HIST_DTYPES[k])
        return cols.reshape((b - a,) + HIST_SHAPES[k]).copy()

    def slice(self, a: int, b: int, fields: tuple[str, ...] = HIST_FIELDS) -> dict[str, np.ndarray]:
        """Copies of epochs ``a:b`` (clamped to what exists) of the named fields."""
        b = min(b, self.n)
        a = min(max(0, a), b)
        return {k: self.field(k, a, b) for k in fields}

    def __getstate__(self) -> dict[str, Any]:
        return {"n": self.n, "f": self._f[: self.n].copy()}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.n = int(state["n"])
        self._f = np.empty((max(1024, self.n), HIST_WIDTH))
        self._f[: self.n] = state["f"]


def record_epoch(buf: HistoryBuffer, t: float, x: NominalState, P: np.ndarray, dt: float,
                 geom: ImuGeometry, gnss_ref: tuple[np.ndarray, np.ndarray] | None = None) -> None:
    """Append the epoch at ``t`` from the state ``x`` / covariance ``P`` (``dt`` = t - state time; the
    reference point is moved on at the current velocity).

    ``gnss_ref`` (while the heading is unknown): the reference point and its covariance from GNSS alone
    (:meth:`filters.heading.HeadingAligner.gnss_reference`) replace the filter's, whose dead-reckoned
    position is in an arbitrarily rotated frame; the IMU position is moved with it, the epoch is marked
    ``aligning`` and its yaw variance is that of an unknown heading (``UNKNOWN_YAW_VAR``)."""
    row = buf.append()
    if geom.role == "wheel":  # the whole row in one compiled call (the same quantities as below)
        history_row_wheel(row, t, dt, x.p_n, x.v_n, x.q_nb, x.b_a, x.b_g, P, geom.lever_b, geom.axle_b,
                          -geom.point_v)
    else:
        p_ref, H = point_position(x, geom, np.zeros(3))
        C_nv = vehicle_dcm(dcm1(x.q_nb), geom)
        c = HIST_COLUMNS
        row[0] = t
        row[c["p_n"]] = p_ref + x.v_n * dt
        row[c["P_pp"]] = (H @ P @ H.T).reshape(9)
        row[c["v_n"]] = x.v_n
        row[c["yaw"]] = math.atan2(C_nv[1, 0], C_nv[0, 0])
        row[c["q_nb"]] = x.q_nb
        row[c["b_a"]] = x.b_a
        row[c["b_g"]] = x.b_g
        row[c["P_diag"]] = P.diagonal()
        row[c["p_imu"]] = x.p_n
        row[c["aligning"]] = 0.0
    if gnss_ref is not None:
        c = HIST_COLUMNS
        row[c["p_imu"]] = x.p_n + gnss_ref[0] - row[c["p_n"]]
        row[c["p_n"]] = gnss_ref[0]
        row[c["P_pp"]] = np.asarray(gnss_ref[1], dtype=float).reshape(9)
        row[c["P_diag"].start + YAW] = UNKNOWN_YAW_VAR
        row[c["aligning"]] = 1.0
