"""Fast small-vector helpers for the hot path (numpy's generic ``cross`` has a large per-call overhead
on 3-vectors; docs/filter.md).

Same conventions as :mod:`recordings.conventions`; tested against it.
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: numba options of every compiled helper: cached on disk (only the first run compiles),
#: GIL released, strict IEEE arithmetic (results equal the numpy formulas to round-off).
NUMBA_OPTIONS = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis of (..., 3) arrays (broadcasting), like ``np.cross``."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def cross1(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two (3,) vectors."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def skew1(v: np.ndarray) -> np.ndarray:
    """``[v x]`` of one (3,) vector."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@numba.njit(**NUMBA_OPTIONS)
def dcm1(q: np.ndarray) -> np.ndarray:
    """DCM of one unit quaternion (scalar first); compiled (called several times per filter epoch)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    C = np.empty((3, 3))
    C[0, 0] = 1 - 2 * (y * y + z * z)
    C[0, 1] = 2 * (x * y - w * z)
    C[0, 2] = 2 * (x * z + w * y)
    C[1, 0] = 2 * (x * y + w * z)
    C[1, 1] = 1 - 2 * (x * x + z * z)
    C[1, 2] = 2 * (y * z - w * x)
    C[2, 0] = 2 * (x * z - w * y)
    C[2, 1] = 2 * (y * z + w * x)
    C[2, 2] = 1 - 2 * (x * x + y * y)
    return C


def rodrigues(phi: np.ndarray) -> np.ndarray:
    """Exp of rotation vectors (n, 3) -> DCMs (n, 3, 3), exact for any angle.

    ``C = I + a [phi x] + b [phi x]^2 = (1 - b th^2) I + a [phi x] + b phi phi^T`` with
    ``a = sin(th)/th`` and ``b = (1 - cos th)/th^2 = 0.5 (sin(th/2)/(th/2))^2`` (no cancellation).
    """
    th2 = np.einsum("ij,ij->i", phi, phi)
    th = np.sqrt(th2) + 1e-300
    sines = np.sin(np.stack([0.5 * th, th]))  # one call for both angles
    sh = sines[0] / (0.5 * th)
    a = sines[1] / th
    b = 0.5 * sh * sh
    bp = b[:, None] * phi
    out = bp[:, :, None] * phi[:, None, :]
    d = 1.0 - b * th2
    out[:, 0, 0] += d
    out[:, 1, 1] += d
    out[:, 2, 2] += d
    ap = a[:, None] * phi
    out[:, 0, 1] -= ap[:, 2]
    out[:, 1, 0] += ap[:, 2]
    out[:, 0, 2] += ap[:, 1]
    out[:, 2, 0] -= ap[:, 1]
    out[:, 1, 2] -= ap[:, 0]
    out[:, 2, 1] += ap[:, 0]
    return out


_I3 = np.arange(3)


@numba.njit(**NUMBA_OPTIONS)
def dcm_to_quat1(C: np.ndarray) -> np.ndarray:
    """Unit quaternion (scalar first, w >= 0) of one DCM (Shepperd's method); compiled."""
    tr = C[0, 0] + C[1, 1] + C[2, 2]
    k, best = 0, tr
    for i in range(3):  # the largest of tr, C00, C11, C22 (first one on ties)
        if C[i, i] > best:
            k, best = i + 1, C[i, i]
    q = np.empty(4)
    c = C
    if k == 0:
        q[0], q[1], q[2], q[3] = 1.0 + tr, C[2, 1] - C[1, 2], C[0, 2] - C[2, 0], C[1, 0] - C[0, 1]
    elif k == 1:
        q[0], q[1] = c[2, 1] - c[1, 2], 1.0 + 2.0 * c[0, 0] - tr
        q[2], q[3] = c[0, 1] + c[1, 0], c[0, 2] + c[2, 0]
    elif k == 2:
        q[0], q[1] = c[0, 2] - c[2, 0], c[0, 1] + c[1, 0]
        q[2], q[3] = 1.0 + 2.0 * c[1, 1] - tr, c[1, 2] + c[2, 1]
    else:
        q[0], q[1] = c[1, 0] - c[0, 1], c[0, 2] + c[2, 0]
        q[2], q[3] = c[1, 2] + c[2, 1], 1.0 + 2.0 * c[2, 2] - tr
    n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]) ** 0.5
    if q[0] < 0.0:
        n = -n
    return q / n


def prefix_matmul(M: np.ndarray, inplace: bool = False) -> np.ndarray:
    """Cumulative products ``M_0, M_0 M_1, M_0 M_1 M_2, ...`` of (n, k, k) in log2(n) batched matmuls.

    ``inplace=True`` overwrites ``M`` (a float array the caller owns)."""
    out = M if inplace else np.array(M, dtype=float, copy=True)
    n = out.shape[0]
    s = 1
    while s < n:
        out[s:] = out[:-s] @ out[s:]
        s *= 2
    return out


@numba.njit(**NUMBA_OPTIONS)
def quat_mul1(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product of two (4,) quaternions (scalar first); compiled."""
    pw, px, py, pz = p[0], p[1], p[2], p[3]
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    out = np.empty(4)
    out[0] = pw * qw - px * qx - py * qy - pz * qz
    out[1] = pw * qx + px * qw + py * qz - pz * qy
    out[2] = pw * qy - px * qz + py * qw + pz * qx
    out[3] = pw * qz + px * qy - py * qx + pz * qw
    return out


@numba.njit(**NUMBA_OPTIONS)
def rotvec_to_quat1(phi: np.ndarray) -> np.ndarray:
    """Exponential map of one rotation vector to a unit quaternion (exact, series near zero); compiled."""
    x, y, z = phi[0], phi[1], phi[2]
    a = math.sqrt(x * x + y * y + z * z)
    k = 0.5 - a * a / 48.0 if a < 1e-8 else math.sin(0.5 * a) / a
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = math.cos(0.5 * a), k * x, k * y, k * z
    return out


@numba.njit(**NUMBA_OPTIONS)
def quat_to_rotvec1(q: np.ndarray) -> np.ndarray:
    """Logarithm map of one quaternion (normalized first) to a rotation vector, angle in [0, pi]
    (:func:`recordings.conventions.quat_to_rotvec`); compiled."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[0] < 0.0:  # the same rotation with a non-negative scalar part
        n = -n
    w = min(max(q[0] / n, -1.0), 1.0)
    x, y, z = q[1] / n, q[2] / n, q[3] / n
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-8:
        k = 2.0 / (w if w != 0.0 else 1.0)
    else:
        k = 2.0 * math.atan2(s, w) / s
    out = np.empty(3)
    out[0], out[1], out[2] = k * x, k * y, k * z
    return out


@numba.njit(**NUMBA_OPTIONS)
def normalize_quat1(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with a non-negative scalar part; compiled."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = w / n, x / n, y / n, z / n
    return out


@numba.njit(**NUMBA_OPTIONS)
def _inv_compiled(A: np.ndarray) -> np.ndarray:
    return np.linalg.inv(A)


def inv_small(A: np.ndarray) -> np.ndarray:
    """Inverse of a square matrix: closed form (adjugate / det) up to 3 x 3, ``np.linalg.inv`` otherwise
    (compiled for the stacked wheel epochs of 4 to 8 rows, where the call overhead dominates too).

    Used as filterpy's ``KalmanFilter.inv`` (its documented hook) for the 1-3 element innovation
    covariances of the updates, where ``np.linalg.inv``'s call overhead dominates. A singular or
    non-finite determinant falls back to ``np.linalg.inv`` (which raises ``LinAlgError`` as before).
    """
    m = A.shape[0]
    if m == 1 and A.shape == (1, 1):
        a = float(A[0, 0])
        if a != 0.0 and math.isfinite(a):
            return np.array([[1.0 / a]])
    elif m == 2 and A.shape == (2, 2):
        (a, b), (c, d) = A.tolist()
        det = a * d - b * c
        if det != 0.0 and math.isfinite(det):
            return np.array([[d / det, -b / det], [-c / det, a / det]])
    elif m == 3 and A.shape == (3, 3):
        (a, b, c), (d, e, f), (g, h, i) = A.tolist()
        A0, B0, C0 = e * i - f * h, f * g - d * i, d * h - e * g
        det = a * A0 + b * B0 + c * C0
        if det != 0.0 and math.isfinite(det):
            return np.array([[A0, c * h - b * i, b * f - c * e],
                             [B0, a * i - c * g, c * d - a * f],
                             [C0, b * g - a * h, a * e - b * d]]) / det
    elif 3 < m <= 8 and A.shape == (m, m) and math.isfinite(float(A.sum())):
        return _inv_compiled(np.ascontiguousarray(A, dtype=float))
    return np.linalg.inv(A)
