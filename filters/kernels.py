"""Compiled (numba) kernels for the filter's hot path: one IMU block's mechanization and covariance terms.

Why compiled: between two 5 Hz epochs a 120 Hz wheel IMU delivers 24 samples; the vectorized numpy
version of this block (:func:`filters.mechanization.mechanize_block`, ``first_order_block``,
``compose``) is dominated by numpy call overhead on (24, 15, 15) arrays, which bounds the replay speed
(measured costs: docs/filter.md). This kernel computes exactly the same quantities (same formulas, same
order of operations per sample; only round-off differs, ~1e-15 relative) without that overhead.

Scope: the default configuration only: increment samples (:mod:`filters.mechanization`), the paper's
first-order ``Phi_k = I + F_k dt_k``, a diagonal per-sample process noise (isotropic accelerometer and
gyro white noise; per-axis bias walks allowed) plus the gyro-scale term, no Earth rate or gravity
gradient. :class:`filters.esekf.ESEKF` uses the numpy path for every other setting, and the tests
compare the two.

The composition runs forward, sample by sample, and uses the sparsity of ``F_k`` (15 x 15 with 30
non-zeros): left-multiplying by ``I + F_k dt`` only adds ``dt`` times the velocity rows to the position
rows, ``-[f_n x] dt`` times the attitude rows plus ``C_nb dt`` times the accelerometer-bias rows to the
velocity rows, and ``C_nb dt`` times the gyro-bias rows to the attitude rows. The result equals
``compose`` of the per-sample ``(Phi_k, Q_k)``: ``Phi = Phi_n ... Phi_1``, ``Q`` the covariance the
block adds from a zero start.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from filters.small import NUMBA_OPTIONS as _NB
from filters.small import dcm1, dcm_to_quat1, normalize_quat1, quat_mul1, rotvec_to_quat1


@numba.njit(**_NB)
def _left_mult(M: np.ndarray, dt: float, Fv: np.ndarray, C: np.ndarray) -> None:
    """``M <- (I + F dt) M`` in place for the error-state F (rows 0:15 of M; M may have more columns).

    ``Fv`` (3, 3) is ``-[f_n x] dt`` and ``C`` (3, 3) is ``C_nb dt``; row order matters: position rows
    read the old velocity rows, velocity rows the old attitude rows, attitude rows the (constant)
    gyro-bias rows.
    """
    m = M.shape[1]
    for j in range(m):
        v0, v1, v2 = M[3, j], M[4, j], M[5, j]
        f0, f1, f2 = M[6, j], M[7, j], M[8, j]
        a0, a1, a2 = M[9, j], M[10, j], M[11, j]
        g0, g1, g2 = M[12, j], M[13, j], M[14, j]
        M[0, j] += dt * v0
        M[1, j] += dt * v1
        M[2, j] += dt * v2
        for r in range(3):
            M[3 + r, j] += (Fv[r, 0] * f0 + Fv[r, 1] * f1 + Fv[r, 2] * f2
                            + C[r, 0] * a0 + C[r, 1] * a1 + C[r, 2] * a2)
        for r in range(3):
            M[6 + r, j] += C[r, 0] * g0 + C[r, 1] * g1 + C[r, 2] * g2


@numba.njit(**_NB)
def _right_mult_t(M: np.ndarray, dt: float, Fv: np.ndarray, C: np.ndarray) -> None:
    """``M <- M (I + F dt)^T`` in place (the column version of :func:`_left_mult`, M square 15 x 15)."""
    m = M.shape[0]
    for i in range(m):
        v0, v1, v2 = M[i, 3], M[i, 4], M[i, 5]
        f0, f1, f2 = M[i, 6], M[i, 7], M[i, 8]
        a0, a1, a2 = M[i, 9], M[i, 10], M[i, 11]
        g0, g1, g2 = M[i, 12], M[i, 13], M[i, 14]
        M[i, 0] += dt * v0
        M[i, 1] += dt * v1
        M[i, 2] += dt * v2
        for r in range(3):
            M[i, 3 + r] += (Fv[r, 0] * f0 + Fv[r, 1] * f1 + Fv[r, 2] * f2
                            + C[r, 0] * a0 + C[r, 1] * a1 + C[r, 2] * a2)
        for r in range(3):
            M[i, 6 + r] += C[r, 0] * g0 + C[r, 1] * g1 + C[r, 2] * g2


@numba.njit(**_NB)
def _exp_so3(x: float, y: float, z: float, out: np.ndarray) -> None:
    """Rodrigues' formula for one rotation vector, written like :func:`filters.small.rodrigues`."""
    th2 = x * x + y * y + z * z
    th = math.sqrt(th2) + 1e-300
    sh = math.sin(0.5 * th) / (0.5 * th)
    a = math.sin(th) / th
    b = 0.5 * sh * sh
    d = 1.0 - b * th2
    out[0, 0] = b * x * x + d
    out[0, 1] = b * x * y - a * z
    out[0, 2] = b * x * z + a * y
    out[1, 0] = b * y * x + a * z
    out[1, 1] = b * y * y + d
    out[1, 2] = b * y * z - a * x
    out[2, 0] = b * z * x - a * y
    out[2, 1] = b * z * y + a * x
    out[2, 2] = b * z * z + d


@numba.njit(**_NB)
def _matmul3(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@numba.njit(**_NB)
def increment_block(
    p_n: np.ndarray,
    v_n: np.ndarray,
    C_nb: np.ndarray,
    b_a: np.ndarray,
    b_g: np.ndarray,
    t: np.ndarray,
    t_prev: float,
    f_s: np.ndarray,
    w_s: np.ndarray,
    w_lp: np.ndarray,
    gravity: float,
    q_diag: np.ndarray,
    gyro_scale_rate: float,
    gyro_scale_tau: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mechanize a block of increment samples and compose its first-order covariance terms.

    Inputs: the nominal state at the sample before the block (``p_n``, ``v_n`` (3,), ``C_nb`` (3, 3),
    biases ``b_a``, ``b_g``), the block's sample times ``t`` (n,) after ``t_prev`` (the state's time; they
    must increase, else ``ValueError``), raw samples ``f_s``, ``w_s`` (n, 3), the low-passed raw gyro rate
    ``w_lp`` (3,) of the gyro-scale term (updated in place), gravity [m/s^2], the white-noise densities
    ``q_diag`` (15,) (``Q_k = diag(q_diag) dt_k``), ``gyro_scale_rate`` (``2 s^2 / tau``) and
    ``gyro_scale_tau`` (``tau``): ``Q_k`` gains ``gyro_scale_rate |w_k - w_lp|^2 dt_k`` on the gyro-bias
    diagonal (:func:`filters.state.gyro_scale_step`, same formula).

    Returns ``(p_end, v_end, q_end, Phi, Q)`` (``q_end`` the normalized end attitude quaternion).
    """
    n = t.shape[0]
    p = p_n.copy()
    v = v_n.copy()
    C = C_nb.copy()
    Phi = np.eye(15)
    Q = np.zeros((15, 15))
    E = np.empty((3, 3))
    Cm = np.empty((3, 3))
    Cn = np.empty((3, 3))
    Fv = np.empty((3, 3))
    Cdt = np.empty((3, 3))
    wl0, wl1, wl2 = w_lp[0], w_lp[1], w_lp[2]
    t_last = t_prev
    for k in range(n):
        h = t[k] - t_last
        t_last = t[k]
        if not h > 0.0:
            raise ValueError("IMU times must increase past the filter time")
        # attitude: half increment E, midpoint C E, end C E E
        _exp_so3((w_s[k, 0] - b_g[0]) * (0.5 * h), (w_s[k, 1] - b_g[1]) * (0.5 * h),
                 (w_s[k, 2] - b_g[2]) * (0.5 * h), E)
        _matmul3(C, E, Cm)
        _matmul3(Cm, E, Cn)
        # specific force in n at the midpoint, velocity and position (trapezoid)
        fb0, fb1, fb2 = f_s[k, 0] - b_a[0], f_s[k, 1] - b_a[1], f_s[k, 2] - b_a[2]
        fn0 = Cm[0, 0] * fb0 + Cm[0, 1] * fb1 + Cm[0, 2] * fb2
        fn1 = Cm[1, 0] * fb0 + Cm[1, 1] * fb1 + Cm[1, 2] * fb2
        fn2 = Cm[2, 0] * fb0 + Cm[2, 1] * fb1 + Cm[2, 2] * fb2
        vx, vy, vz = v[0], v[1], v[2]
        v[0] = vx + fn0 * h
        v[1] = vy + fn1 * h
        v[2] = vz + (fn2 - gravity) * h
        p[0] += 0.5 * (vx + v[0]) * h
        p[1] += 0.5 * (vy + v[1]) * h
        p[2] += 0.5 * (vz + v[2]) * h
        # Phi_k = I + F_k h with F_k at the midpoint: -[f_n x] and C_nb blocks
        a0, a1, a2 = fn0 * h, fn1 * h, fn2 * h
        Fv[0, 0] = 0.0
        Fv[0, 1] = a2
        Fv[0, 2] = -a1
        Fv[1, 0] = -a2
        Fv[1, 1] = 0.0
        Fv[1, 2] = a0
        Fv[2, 0] = a1
        Fv[2, 1] = -a0
        Fv[2, 2] = 0.0
        for i in range(3):
            for j in range(3):
                Cdt[i, j] = Cm[i, j] * h
        _left_mult(Phi, h, Fv, Cdt)
        _left_mult(Q, h, Fv, Cdt)
        _right_mult_t(Q, h, Fv, Cdt)
        for i in range(15):
            Q[i, i] += q_diag[i] * h
        if gyro_scale_rate > 0.0:
            d0, d1, d2 = w_s[k, 0] - wl0, w_s[k, 1] - wl1, w_s[k, 2] - wl2
            qs = gyro_scale_rate * (d0 * d0 + d1 * d1 + d2 * d2) * h
            Q[12, 12] += qs
            Q[13, 13] += qs
            Q[14, 14] += qs
            a = h / (gyro_scale_tau + h)
            wl0 += a * d0
            wl1 += a * d1
            wl2 += a * d2
        for i in range(3):
            for j in range(3):
                C[i, j] = Cn[i, j]
    w_lp[0], w_lp[1], w_lp[2] = wl0, wl1, wl2
    return p, v, dcm_to_quat1(C), Phi, Q


@numba.njit(**_NB)
def healthy(P: np.ndarray, p_n: np.ndarray, v_n: np.ndarray, q_nb: np.ndarray, b_a: np.ndarray,
            b_g: np.ndarray) -> int:
    """Health of the filter state: 0 all finite and ``P`` positive-definite (Cholesky succeeds),
    1 all finite but ``P`` not positive-definite, 2 something non-finite.

    The Cholesky factorization (lower, on a scratch copy) is the textbook one; a NaN fails its pivot test.
    """
    s = 0.0
    for i in range(3):
        s += p_n[i] + v_n[i] + b_a[i] + b_g[i]
    for i in range(4):
        s += q_nb[i]
    d = P.shape[0]
    for i in range(d):
        for j in range(d):
            s += P[i, j]
    if not math.isfinite(s):
        return 2
    L = np.empty((d, d))
    for j in range(d):
        acc = P[j, j]
        for k in range(j):
            acc -= L[j, k] * L[j, k]
        if not acc > 0.0:
            return 1
        ljj = math.sqrt(acc)
        L[j, j] = ljj
        for i in range(j + 1, d):
            acc = P[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            L[i, j] = acc / ljj
    return 0


@numba.njit(**_NB)
def attitude_reset(P: np.ndarray, a0: float, a1: float, a2: float) -> np.ndarray:
    """``G P G^T`` (symmetrized) for the reset Jacobian G: identity but the attitude block
    ``A = I - [a x]`` with ``a = psi_hat / 2`` (:func:`filters.state.reset_jacobian`); only the attitude
    rows and columns (6:9) change."""
    d = P.shape[0]
    A = np.array([[1.0, a2, -a1], [-a2, 1.0, a0], [a1, -a0, 1.0]])
    out = P.copy()
    for j in range(d):  # rows: A P[6:9, :]
        x0, x1, x2 = P[6, j], P[7, j], P[8, j]
        for r in range(3):
            out[6 + r, j] = A[r, 0] * x0 + A[r, 1] * x1 + A[r, 2] * x2
    for i in range(d):  # columns: (A P) A^T
        x0, x1, x2 = out[i, 6], out[i, 7], out[i, 8]
        for r in range(3):
            out[i, 6 + r] = A[r, 0] * x0 + A[r, 1] * x1 + A[r, 2] * x2
    for i in range(d):
        for j in range(i + 1, d):
            m = 0.5 * (out[i, j] + out[j, i])
            out[i, j] = m
            out[j, i] = m
    return out


@numba.njit(**_NB)
def inject_nominal(p_n: np.ndarray, v_n: np.ndarray, q_nb: np.ndarray, b_a: np.ndarray, b_g: np.ndarray,
                   dx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`filters.state.inject` on the state's arrays (the same operations, bit-identical): one call
    per update instead of a dozen small numpy ones."""
    phi = np.empty(3)
    phi[0], phi[1], phi[2] = -dx[6], -dx[7], -dx[8]
    q = normalize_quat1(quat_mul1(rotvec_to_quat1(phi), q_nb))
    return p_n - dx[0:3], v_n - dx[3:6], q, b_a + dx[9:12], b_g + dx[12:15]


# --- vehicle geometry of a wheel IMU (see filters.measurements for the definitions) ---------------------
@numba.njit(**_NB)
def vehicle_dcm_wheel(C_nb: np.ndarray, axle_b: np.ndarray) -> np.ndarray:
    """``C_nv`` from the axle: ``y_v = a_n``, ``x_v = a_n x e_z / |.|`` (level), ``z_v = x_v x y_v``."""
    ax = C_nb[0, 0] * axle_b[0] + C_nb[0, 1] * axle_b[1] + C_nb[0, 2] * axle_b[2]
    ay = C_nb[1, 0] * axle_b[0] + C_nb[1, 1] * axle_b[1] + C_nb[1, 2] * axle_b[2]
    az = C_nb[2, 0] * axle_b[0] + C_nb[2, 1] * axle_b[1] + C_nb[2, 2] * axle_b[2]
    nu = math.hypot(ay, ax)
    x0, x1 = ay / nu, -ax / nu
    C = np.empty((3, 3))
    C[0, 0], C[0, 1], C[0, 2] = x0, ax, x1 * az
    C[1, 0], C[1, 1], C[1, 2] = x1, ay, -x0 * az
    C[2, 0], C[2, 1], C[2, 2] = 0.0, az, x0 * ay - x1 * ax
    return C


@numba.njit(**_NB)
def _axle_frame_derivs(C_nb: np.ndarray, axle_b: np.ndarray) -> tuple:
    """The axle ``a`` in n and the non-zero entries of ``dx = d x_v / d a`` and ``dz = d z_v / d a``:
    ``dx = (I - x x^T) [e_z x] (-1/|a_h|)`` (zero third row and column), ``dz = -[a x] dx + [x x]``."""
    ax = C_nb[0, 0] * axle_b[0] + C_nb[0, 1] * axle_b[1] + C_nb[0, 2] * axle_b[2]
    ay = C_nb[1, 0] * axle_b[0] + C_nb[1, 1] * axle_b[1] + C_nb[1, 2] * axle_b[2]
    az = C_nb[2, 0] * axle_b[0] + C_nb[2, 1] * axle_b[1] + C_nb[2, 2] * axle_b[2]
    inv = 1.0 / math.hypot(ay, ax)
    x0, x1 = ay * inv, -ax * inv
    dx00, dx01 = x0 * x1 * inv, (1.0 - x0 * x0) * inv
    dx10, dx11 = -(1.0 - x1 * x1) * inv, -x1 * x0 * inv
    dz00, dz01, dz02 = az * dx10, az * dx11, x1
    dz10, dz11, dz12 = -az * dx00, -az * dx01, -x0
    dz20, dz21 = ay * dx00 - ax * dx10 - x1, ay * dx01 - ax * dx11 + x0
    return (ax, ay, az, dx00, dx01, dx10, dx11, dz00, dz01, dz02, dz10, dz11, dz12, dz20, dz21)


@numba.njit(**_NB)
def times_axle_skew(D: np.ndarray, ax: float, ay: float, az: float) -> np.ndarray:
    """``D [a x]`` for a (3, 3) ``D``: the chain rule through ``da / dpsi = -[a x]`` (sign folded in)."""
    out = np.empty((3, 3))
    for i in range(3):
        r0, r1, r2 = D[i, 0], D[i, 1], D[i, 2]
        out[i, 0] = r1 * az - r2 * ay
        out[i, 1] = r2 * ax - r0 * az
        out[i, 2] = r0 * ay - r1 * ax
    return out


@numba.njit(**_NB)
def vehicle_times_da(C_nb: np.ndarray, axle_b: np.ndarray, L_v: np.ndarray) -> tuple:
    """``(D, a)``: ``D = d(C_nv L_v) / d a_n = L0 dx + L1 I + L2 dz`` (3, 3) and the axle ``a_n``."""
    ax, ay, az, dx00, dx01, dx10, dx11, dz00, dz01, dz02, dz10, dz11, dz12, dz20, dz21 = \
        _axle_frame_derivs(C_nb, axle_b)
    l0, l1, l2 = L_v[0], L_v[1], L_v[2]
    D = np.empty((3, 3))
    D[0, 0], D[0, 1], D[0, 2] = l0 * dx00 + l1 + l2 * dz00, l0 * dx01 + l2 * dz01, l2 * dz02
    D[1, 0], D[1, 1], D[1, 2] = l0 * dx10 + l2 * dz10, l0 * dx11 + l1 + l2 * dz11, l2 * dz12
    D[2, 0], D[2, 1], D[2, 2] = l2 * dz20, l2 * dz21, l1
    return D, ax, ay, az


@numba.njit(**_NB)
def d_vehicle_times_wheel(C_nb: np.ndarray, axle_b: np.ndarray, L_v: np.ndarray) -> np.ndarray:
    """Jacobian (3, 3) of ``C_nv L_v`` with respect to the attitude error psi (wheel IMU):
    ``(L0 dx + L1 I + L2 dz) [a x]``."""
    D, ax, ay, az = vehicle_times_da(C_nb, axle_b, L_v)
    return times_axle_skew(D, ax, ay, az)


@numba.njit(**_NB)
def vehicle_transpose_times_da(C_nb: np.ndarray, axle_b: np.ndarray, w_n: np.ndarray) -> tuple:
    """``(D, a)``: ``D = d(C_nv^T w_n) / d a_n = [w^T dx; w^T; w^T dz]`` (3, 3) and the axle ``a_n``."""
    ax, ay, az, dx00, dx01, dx10, dx11, dz00, dz01, dz02, dz10, dz11, dz12, dz20, dz21 = \
        _axle_frame_derivs(C_nb, axle_b)
    w0, w1, w2 = w_n[0], w_n[1], w_n[2]
    D = np.empty((3, 3))
    D[0, 0], D[0, 1], D[0, 2] = w0 * dx00 + w1 * dx10, w0 * dx01 + w1 * dx11, 0.0
    D[1, 0], D[1, 1], D[1, 2] = w0, w1, w2
    D[2, 0] = w0 * dz00 + w1 * dz10 + w2 * dz20
    D[2, 1] = w0 * dz01 + w1 * dz11 + w2 * dz21
    D[2, 2] = w0 * dz02 + w1 * dz12
    return D, ax, ay, az


@numba.njit(**_NB)
def d_vehicle_transpose_times_wheel(C_nb: np.ndarray, axle_b: np.ndarray, w_n: np.ndarray) -> np.ndarray:
    """Jacobian (3, 3) of ``C_nv^T w_n`` (``w_n`` held fixed) with respect to psi (wheel IMU):
    ``[w^T dx; w^T; w^T dz] [a x]``."""
    D, ax, ay, az = vehicle_transpose_times_da(C_nb, axle_b, w_n)
    return times_axle_skew(D, ax, ay, az)


# --- the axle tilt of the mechanized wheel IMU (filters.measurements.AxleTilt) -------------------------
@numba.njit(**_NB)
def tilted_axle(axle_b: np.ndarray, basis: np.ndarray, eps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The true axle ``a_t = (a_b + E^T eps) / |.|`` (3,) for the tilt ``eps`` (k,) along the rows of
    ``basis`` ``E`` (k, 3), and ``d a_t / d eps`` as rows (k, 3): ``(I - a_t a_t^T) e_i / |a_b + E^T eps|``.
    ``k = 0``: ``axle_b`` itself (no tilt)."""
    k = basis.shape[0]
    dA = np.zeros((k, 3))
    if k == 0:
        return axle_b.copy(), dA
    s = axle_b.copy()
    for i in range(k):
        for j in range(3):
            s[j] += eps[i] * basis[i, j]
    nrm = math.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
    a = s / nrm
    for i in range(k):
        ae = a[0] * basis[i, 0] + a[1] * basis[i, 1] + a[2] * basis[i, 2]
        for j in range(3):
            dA[i, j] = (basis[i, j] - a[j] * ae) / nrm
    return a, dA


@numba.njit(**_NB)
def axle_n_derivs(C: np.ndarray, dA: np.ndarray) -> np.ndarray:
    """``d a_n / d eps`` as rows (k, 3): ``C dA_i``."""
    k = dA.shape[0]
    out = np.empty((k, 3))
    for i in range(k):
        for j in range(3):
            out[i, j] = C[j, 0] * dA[i, 0] + C[j, 1] * dA[i, 1] + C[j, 2] * dA[i, 2]
    return out


@numba.njit(**_NB)
def point_position_wheel(p_n: np.ndarray, q_nb: np.ndarray, lever_b: np.ndarray, axle_b: np.ndarray,
                         L_v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position (3,) of the vehicle point ``c + C_nv L_v`` of a wheel IMU, its Jacobian (3, 15) and
    ``C_nv`` (see :func:`filters.measurements.point_position`)."""
    C = dcm1(q_nb)
    w = np.empty(3)
    for i in range(3):
        w[i] = C[i, 0] * lever_b[0] + C[i, 1] * lever_b[1] + C[i, 2] * lever_b[2]
    p = p_n - w
    H = np.zeros((3, 15))
    H[0, 0] = H[1, 1] = H[2, 2] = -1.0
    H[0, 7], H[0, 8] = w[2], -w[1]
    H[1, 6], H[1, 8] = -w[2], w[0]
    H[2, 6], H[2, 7] = w[1], -w[0]
    C_nv = vehicle_dcm_wheel(C, axle_b)
    if L_v[0] != 0.0 or L_v[1] != 0.0 or L_v[2] != 0.0:
        D = d_vehicle_times_wheel(C, axle_b, L_v)
        for i in range(3):
            p[i] += C_nv[i, 0] * L_v[0] + C_nv[i, 1] * L_v[1] + C_nv[i, 2] * L_v[2]
            for j in range(3):
                H[i, 6 + j] += D[i, j]
    return p, H, C_nv


@numba.njit(**_NB)
def point_position_wheel_tilted(p_n: np.ndarray, q_nb: np.ndarray, lever_b: np.ndarray, axle_b: np.ndarray,
                                basis: np.ndarray, eps: np.ndarray, L_v: np.ndarray
                                ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`point_position_wheel` with the true axle of the tilt ``eps`` along ``basis``
    (:func:`tilted_axle`): position (3,) and Jacobian (3, 15 + k), the last ``k`` columns those of the
    tilt (its error estimate - truth: ``-d p / d eps``)."""
    a, dA = tilted_axle(axle_b, basis, eps)
    p, H15, _ = point_position_wheel(p_n, q_nb, lever_b, a, L_v)
    k = basis.shape[0]
    H = np.zeros((3, 15 + k))
    H[:, :15] = H15
    if L_v[0] != 0.0 or L_v[1] != 0.0 or L_v[2] != 0.0:
        C = dcm1(q_nb)
        D, _, _, _ = vehicle_times_da(C, a, L_v)
        da_n = axle_n_derivs(C, dA)
        for i in range(k):
            for r in range(3):
                H[r, 15 + i] = -(D[r, 0] * da_n[i, 0] + D[r, 1] * da_n[i, 1] + D[r, 2] * da_n[i, 2])
    return p, H
