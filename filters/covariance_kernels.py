"""Compiled (numba) covariance steps of :class:`filters.esekf.ESEKF`: the Joseph-form update and the
block predict of an augmented covariance.

Why compiled: with every update on (GNSS, WMINet, the stacked wheel epoch) the filter runs ~20 updates and
~11 block predicts per second of data on 15-25 states; filterpy's ``KalmanFilter.update`` / ``predict``
spend most of their time in numpy call overhead and bookkeeping (copies of x and P, a deepcopy of z) on
matrices this small. The kernels compute the same quantities as filterpy (same equations; only the
floating-point round-off differs, ~1e-15 relative per step); filterpy's ``KalmanFilter`` still owns the
covariance (``kf.P``) and the (zero, closed-loop) error-state mean, and stays the reference: the tests run
both and compare them (tests/test_filters_covariance_kernels.py). The costs: docs/filter.md.

Both are generic over the state dimension ``d`` (15 IMU error states plus clones and parameters, see
:meth:`filters.esekf.ESEKF.add_clone` / ``add_parameter``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from filters.kernels import attitude_reset, healthy, increment_block, inject_nominal
from filters.small import NUMBA_OPTIONS as _NB


@numba.njit(**_NB)
def _inv_spd(S: np.ndarray) -> np.ndarray:
    """Inverse of a small symmetric positive-definite ``S`` (the innovation covariance) by Gauss-Jordan
    elimination without pivoting (the pivots of an SPD matrix are positive); a zero or non-finite pivot
    gives a non-finite result, which the health check after the update reports."""
    m = S.shape[0]
    A = S.copy()
    inv = np.eye(m)
    for k in range(m):
        piv = 1.0 / A[k, k]
        for j in range(m):
            A[k, j] *= piv
            inv[k, j] *= piv
        for i in range(m):
            if i != k:
                f = A[i, k]
                if f != 0.0:
                    for j in range(m):
                        A[i, j] -= f * A[k, j]
                        inv[i, j] -= f * inv[k, j]
    return inv


@numba.njit(**_NB)
def joseph_update(P: np.ndarray, H: np.ndarray, R: np.ndarray, y: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The Kalman update of a zero-mean error state: ``dx = K y`` and the Joseph form
    ``P+ = (I - K H) P (I - K H)^T + K R K^T`` with ``K = P H^T S^-1``, ``S = H P H^T + R``
    (filterpy's ``KalmanFilter.update`` with ``x = 0``).

    ``P`` (d, d), ``R`` (m, m), ``y`` (m,); ``H`` (m, c) with ``c <= d`` covers the first ``c`` states
    (its other columns are zero: an IMU-state measurement needs no padding to the clones). Computed as
    ``A = P - K (H P)``, ``P+ = A - (A H^T) K^T + K R K^T`` (the same product, O(d^2 m) instead of
    O(d^3)). Returns ``(dx (d,), P+ (d, d))``; ``P`` is not written.
    """
    d = P.shape[0]
    m, c = H.shape
    PHT = np.zeros((d, m))
    HP = np.zeros((m, d))
    for r in range(m):
        for i in range(d):
            acc = 0.0
            acc2 = 0.0
            for j in range(c):
                acc += P[i, j] * H[r, j]
                acc2 += H[r, j] * P[j, i]
            PHT[i, r] = acc
            HP[r, i] = acc2
    S = np.empty((m, m))
    for a in range(m):
        for b in range(m):
            acc = R[a, b]
            for j in range(c):
                acc += H[a, j] * PHT[j, b]
            S[a, b] = acc
    SI = _inv_spd(S)
    K = np.zeros((d, m))
    dx = np.zeros(d)
    for i in range(d):
        for r in range(m):
            acc = 0.0
            for q in range(m):
                acc += PHT[i, q] * SI[q, r]
            K[i, r] = acc
            dx[i] += acc * y[r]
    A = P.copy()
    for i in range(d):
        for j in range(d):
            acc = 0.0
            for r in range(m):
                acc += K[i, r] * HP[r, j]
            A[i, j] -= acc
    AHT = np.zeros((d, m))
    for i in range(d):
        for r in range(m):
            acc = 0.0
            for j in range(c):
                acc += A[i, j] * H[r, j]
            AHT[i, r] = acc
    KR = np.zeros((d, m))
    for i in range(d):
        for r in range(m):
            acc = 0.0
            for q in range(m):
                acc += K[i, q] * R[q, r]
            KR[i, r] = acc
    out = A
    for i in range(d):
        for j in range(d):
            acc = 0.0
            for r in range(m):
                acc += (KR[i, r] - AHT[i, r]) * K[j, r]
            out[i, j] += acc
    return dx, out


@numba.njit(**_NB)
def predict_augmented(P: np.ndarray, Phi: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """``Phi_a P Phi_a^T + Q_a`` for ``Phi_a = blockdiag(Phi, I)``, ``Q_a = blockdiag(Q, 0)`` with ``Phi``,
    ``Q`` (n, n) over the first ``n`` of ``d`` states (the IMU block; clones and parameters are held):
    filterpy's ``KalmanFilter.predict(F=Phi_a, Q=Q_a)`` on the covariance, without building the augmented
    matrices. Returns a new (d, d) array."""
    d = P.shape[0]
    n = Phi.shape[0]
    T = np.empty((n, d))  # Phi P[:n, :]
    for i in range(n):
        for j in range(d):
            acc = 0.0
            for k in range(n):
                acc += Phi[i, k] * P[k, j]
            T[i, j] = acc
    out = P.copy()
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += T[i, k] * Phi[j, k]
            out[i, j] = acc + Q[i, j]
        for j in range(n, d):
            out[i, j] = T[i, j]
    for i in range(n, d):  # P[d:, :n] Phi^T
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += P[i, k] * Phi[j, k]
            out[i, j] = acc
    return out


@numba.njit(**_NB)
def innovation_covariance(P: np.ndarray, H: np.ndarray, R: np.ndarray, y: np.ndarray
                          ) -> tuple[np.ndarray, bool]:
    """``S = H P H^T + R`` (``H`` (m, c) over the first ``c`` states) and whether ``y``, ``H`` and ``R`` are
    all finite (their sum is: one test for NaN and Inf, as :meth:`filters.esekf.ESEKF.update` refuses)."""
    m, c = H.shape
    tot = 0.0
    for r in range(m):
        tot += y[r]
        for j in range(c):
            tot += H[r, j]
        for j in range(m):
            tot += R[r, j]
    S = np.empty((m, m))
    if not math.isfinite(tot):
        S[:] = math.nan
        return S, False
    HP = np.zeros((m, c))
    for r in range(m):
        for i in range(c):
            acc = 0.0
            for j in range(c):
                acc += H[r, j] * P[j, i]
            HP[r, i] = acc
    for a in range(m):
        for b in range(m):
            acc = R[a, b]
            for j in range(c):
                acc += HP[a, j] * H[b, j]
            S[a, b] = acc
    return S, True


@numba.njit(**_NB)
def closed_loop_update(P: np.ndarray, H: np.ndarray, R: np.ndarray, y: np.ndarray, p_n: np.ndarray,
                       v_n: np.ndarray, q_nb: np.ndarray, b_a: np.ndarray, b_g: np.ndarray) -> tuple:
    """One closed-loop ESEKF correction in one call: :func:`joseph_update`, the injection of ``dx`` into the
    nominal state (:func:`filters.kernels.inject_nominal`), the attitude reset of the covariance
    (:func:`filters.kernels.attitude_reset` with ``a = dx_phi / 2``) and the health of the result
    (:func:`filters.kernels.healthy`: 0 fine, 1 P not positive-definite, 2 non-finite).

    Returns ``(xd, P, health)`` with ``xd = [p_n, v_n, q_nb, b_a, b_g, dx]`` (16 + d,) packed in one array
    (every returned array costs ~1 us of boxing; slices of one are cheaper); the clones' part of ``dx``
    (beyond the first 15) is the caller's to apply."""
    dx, Pj = joseph_update(P, H, R, y)
    p, v, q, ba, bg = inject_nominal(p_n, v_n, q_nb, b_a, b_g, dx)
    Pr = attitude_reset(Pj, 0.5 * dx[6], 0.5 * dx[7], 0.5 * dx[8])
    xd = np.empty(16 + dx.size)
    xd[0:3] = p
    xd[3:6] = v
    xd[6:10] = q
    xd[10:13] = ba
    xd[13:16] = bg
    xd[16:] = dx
    return xd, Pr, healthy(Pr, p, v, q, ba, bg)


@numba.njit(**_NB)
def predict_block(P: np.ndarray, p_n: np.ndarray, v_n: np.ndarray, C_nb: np.ndarray, b_a: np.ndarray,
                  b_g: np.ndarray, t: np.ndarray, t_prev: float, f_s: np.ndarray, w_s: np.ndarray,
                  w_lp: np.ndarray, gravity: float, q_diag: np.ndarray, gyro_scale_rate: float,
                  gyro_scale_tau: float) -> tuple:
    """One IMU block in one call: :func:`filters.kernels.increment_block` (same arguments after ``P``),
    the covariance predict :func:`predict_augmented` with its ``(Phi, Q)``, and the health of the result
    (:func:`filters.kernels.healthy`). Returns ``(x, P, health)`` with ``x = [p_n, v_n, q_nb]`` (10,)
    at the block's end (biases held)."""
    p, v, q, Phi, Q = increment_block(p_n, v_n, C_nb, b_a, b_g, t, t_prev, f_s, w_s, w_lp, gravity, q_diag,
                                      gyro_scale_rate, gyro_scale_tau)
    Pn = predict_augmented(P, Phi, Q)
    x = np.empty(10)
    x[0:3] = p
    x[3:6] = v
    x[6:10] = q
    return x, Pn, healthy(Pn, p, v, q, b_a, b_g)


@numba.njit(**_NB)
def closed_loop_update_rows(P: np.ndarray, H: np.ndarray, R_diag: np.ndarray, y: np.ndarray, keep: np.ndarray,
                            p_n: np.ndarray, v_n: np.ndarray, q_nb: np.ndarray, b_a: np.ndarray,
                            b_g: np.ndarray) -> tuple:
    """:func:`closed_loop_update` with the rows ``keep`` (m,) of a stacked measurement with diagonal R
    (``R_diag`` (m,)): the rows a per-row gate passed (:meth:`filters.esekf.ESEKF.apply_rows`)."""
    n = 0
    for i in range(keep.size):
        if keep[i]:
            n += 1
    c = H.shape[1]
    Hs = np.empty((n, c))
    ys = np.empty(n)
    Rs = np.zeros((n, n))
    r = 0
    for i in range(keep.size):
        if keep[i]:
            ys[r] = y[i]
            Rs[r, r] = R_diag[i]
            for j in range(c):
                Hs[r, j] = H[i, j]
            r += 1
    return closed_loop_update(P, Hs, Rs, ys, p_n, v_n, q_nb, b_a, b_g)
