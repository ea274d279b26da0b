"""Compiled (numba) read-outs of a wheel IMU's filter state: the history row of an epoch and the filter at
a WMINet window start, each in one call.

Why: the Tracker records ~15 history epochs and ~5 window marks per second of data; as numpy expressions
(:func:`filters.history.record_epoch`'s generic path, :func:`filters.measurements.vehicle_yaw_jacobian`)
each costs tens of small-array calls. These compute the same quantities (same formulas; round-off only)
from :func:`filters.kernels.point_position_wheel` and :func:`filters.kernels.d_vehicle_times_wheel`; the
tests compare them with the numpy models.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from filters.kernels import d_vehicle_times_wheel, point_position_wheel
from filters.small import NUMBA_OPTIONS as _NB
from filters.small import dcm1


@numba.njit(**_NB)
def history_row_wheel(row: np.ndarray, t: float, dt: float, p_n: np.ndarray, v_n: np.ndarray,
                      q_nb: np.ndarray, b_a: np.ndarray, b_g: np.ndarray, P: np.ndarray, lever_b: np.ndarray,
                      axle_b: np.ndarray, L_v: np.ndarray) -> None:
    """One history epoch of a wheel IMU written into ``row`` (the layout of
    :data:`filters.history.HIST_COLUMNS`: t, reference point moved on by ``v_n dt`` (3), its covariance
    ``H P H^T`` (9), v_n (3), vehicle yaw, q_nb (4), b_a (3), b_g (3), diag P (15), IMU position (3),
    aligning = 0): what :func:`filters.history.record_epoch` computes for any IMU, in one call. ``L_v``:
    the reference point relative to the tracked point in the vehicle frame (see
    :func:`point_position_wheel`)."""
    p, H, C_nv = point_position_wheel(p_n, q_nb, lever_b, axle_b, L_v)
    row[0] = t
    for i in range(3):
        row[1 + i] = p[i] + v_n[i] * dt
        row[13 + i] = v_n[i]
        row[21 + i] = b_a[i]
        row[24 + i] = b_g[i]
        row[42 + i] = p_n[i]
    HP = np.zeros((3, 15))
    for r in range(3):
        for j in range(15):
            acc = 0.0
            for k in range(15):
                acc += H[r, k] * P[k, j]
            HP[r, j] = acc
    for r in range(3):
        for c in range(3):
            acc = 0.0
            for k in range(15):
                acc += HP[r, k] * H[c, k]
            row[4 + 3 * r + c] = acc
    row[16] = math.atan2(C_nv[1, 0], C_nv[0, 0])
    for i in range(4):
        row[17 + i] = q_nb[i]
    for i in range(15):
        row[27 + i] = P[i, i]
    row[45] = 0.0


@numba.njit(**_NB)
def window_mark_wheel(p_n: np.ndarray, v_n: np.ndarray, q_nb: np.ndarray, P: np.ndarray,
                      lever_b: np.ndarray, axle_b: np.ndarray, dt: float) -> np.ndarray:
    """The filter at a WMINet window start for a wheel IMU (:class:`filters.displacements.Mark`), packed
    (8,): the wheel centre's east, north moved on by ``v_n dt`` (2), the vehicle yaw [rad], its variance
    ``J P J^T`` (J: :func:`filters.measurements.vehicle_yaw_jacobian`, attitude columns only) and the
    wheel centre's horizontal covariance ``H P H^T`` (2, 2) row-major (4)."""
    p, H, C_nv = point_position_wheel(p_n, q_nb, lever_b, axle_b, np.zeros(3))
    out = np.empty(8)
    out[0] = p[0] + v_n[0] * dt
    out[1] = p[1] + v_n[1] * dt
    x0, x1 = C_nv[0, 0], C_nv[1, 0]
    out[2] = math.atan2(x1, x0)
    e_x = np.zeros(3)
    e_x[0] = 1.0
    D = d_vehicle_times_wheel(dcm1(q_nb), axle_b, e_x)
    r2 = x0 * x0 + x1 * x1
    j = np.empty(3)
    for c in range(3):
        j[c] = (x0 * D[1, c] - x1 * D[0, c]) / r2
    var = 0.0
    for a in range(3):
        for b in range(3):
            var += j[a] * P[6 + a, 6 + b] * j[b]
    out[3] = var
    for r in range(2):
        for c in range(2):
            acc = 0.0
            for k in range(15):
                row = 0.0
                for m in range(15):
                    row += H[r, m] * P[m, k]
                acc += row * H[c, k]
            out[4 + 2 * r + c] = acc
    return out
