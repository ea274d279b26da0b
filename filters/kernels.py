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
def _times_axle_skew(D: np.ndarray, ax: float, ay: float, az: float) -> np.ndarray:
    """``D [a x]`` for a (3, 3) ``D``: the chain rule through ``da / dpsi = -[a x]`` (sign folded in)."""
    out = np.empty((3, 3))
    for i in range(3):
        r0, r1, r2 = D[i, 0], D[i, 1], D[i, 2]
        out[i, 0] = r1 * az - r2 * ay
        out[i, 1] = r2 * ax - r0 * az
        out[i, 2] = r0 * ay - r1 * ax
    return out


@numba.njit(**_NB)
def d_vehicle_times_wheel(C_nb: np.ndarray, axle_b: np.ndarray, L_v: np.ndarray) -> np.ndarray:
    """Jacobian (3, 3) of ``C_nv L_v`` with respect to the attitude error psi (wheel IMU):
    ``(L0 dx + L1 I + L2 dz) [a x]``."""
    ax, ay, az, dx00, dx01, dx10, dx11, dz00, dz01, dz02, dz10, dz11, dz12, dz20, dz21 = \
        _axle_frame_derivs(C_nb, axle_b)
    l0, l1, l2 = L_v[0], L_v[1], L_v[2]
    D = np.empty((3, 3))
    D[0, 0], D[0, 1], D[0, 2] = l0 * dx00 + l1 + l2 * dz00, l0 * dx01 + l2 * dz01, l2 * dz02
    D[1, 0], D[1, 1], D[1, 2] = l0 * dx10 + l2 * dz10, l0 * dx11 + l1 + l2 * dz11, l2 * dz12
    D[2, 0], D[2, 1], D[2, 2] = l2 * dz20, l2 * dz21, l1
    return _times_axle_skew(D, ax, ay, az)


@numba.njit(**_NB)
def d_vehicle_transpose_times_wheel(C_nb: np.ndarray, axle_b: np.ndarray, w_n: np.ndarray) -> np.ndarray:
    """Jacobian (3, 3) of ``C_nv^T w_n`` (``w_n`` held fixed) with respect to psi (wheel IMU):
    ``[w^T dx; w^T; w^T dz] [a x]``."""
    ax, ay, az, dx00, dx01, dx10, dx11, dz00, dz01, dz02, dz10, dz11, dz12, dz20, dz21 = \
        _axle_frame_derivs(C_nb, axle_b)
    w0, w1, w2 = w_n[0], w_n[1], w_n[2]
    D = np.empty((3, 3))
    D[0, 0], D[0, 1], D[0, 2] = w0 * dx00 + w1 * dx10, w0 * dx01 + w1 * dx11, 0.0
    D[1, 0], D[1, 1], D[1, 2] = w0, w1, w2
    D[2, 0] = w0 * dz00 + w1 * dz10 + w2 * dz20
    D[2, 1] = w0 * dz01 + w1 * dz11 + w2 * dz21
    D[2, 2] = w0 * dz02 + w1 * dz12
    return _times_axle_skew(D, ax, ay, az)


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


# --- the wheel epoch: own wheel speed, NHC and every other wheel's speed as one stacked update -----------
@numba.njit(**_NB)
def wheel_speed_variance(speed: float, std: float, bias_std: float, radius: float,
                         radius_rel_std: float) -> float:
    """Variance [m^2/s^2] of another wheel's speed ``r a . (w - b_rest)``: the wheel-speed noise ``std``,
    its gyro's residual bias about the axle (``bias_std`` [rad/s], not in the state) times the radius,
    and its radius error relative to the mechanized wheel's (``radius_rel_std``: a speed-proportional
    error, the per-metre yaw bias of a left/right speed difference)."""
    return std * std + (radius * bias_std) ** 2 + (radius_rel_std * speed) ** 2


@numba.njit(**_NB)
def read_rates(t: float, t_flat: np.ndarray, z_flat: np.ndarray, starts: np.ndarray,
               max_dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each stream's value at time ``t``, linearly interpolated between its two samples around ``t``.

    Stream k is ``t_flat[starts[k]:starts[k + 1]]`` (increasing) with values ``z_flat[...]``. A stream
    gives no value (``ok[k]`` False) outside its span or where its two samples are more than
    ``max_dt[k]`` apart (a gap: nothing is read across it)."""
    n = starts.size - 1
    z = np.zeros(n)
    ok = np.zeros(n, dtype=np.bool_)
    for k in range(n):
        a, b = starts[k], starts[k + 1]
        if b - a < 1:
            continue
        j = a + np.searchsorted(t_flat[a:b], t)  # first sample at or after t
        if j < b and t_flat[j] == t:
            z[k] = z_flat[j]
            ok[k] = True
        elif a < j < b:
            t0, t1 = t_flat[j - 1], t_flat[j]
            if t1 - t0 <= max_dt[k]:
                u = (t - t0) / (t1 - t0)
                z[k] = z_flat[j - 1] + u * (z_flat[j] - z_flat[j - 1])
                ok[k] = True
    return z, ok


@numba.njit(**_NB)
def _rows_t_times(C: np.ndarray, M: np.ndarray, out: np.ndarray, c0: int) -> None:
    """``out[:, c0:c0 + 3] = C^T M`` for (3, 3) ``C`` and ``M``."""
    for i in range(3):
        for j in range(3):
            out[i, c0 + j] = C[0, i] * M[0, j] + C[1, i] * M[1, j] + C[2, i] * M[2, j]


@numba.njit(**_NB)
def wheel_epoch_rows(
    v_n: np.ndarray, q_nb: np.ndarray, b_g: np.ndarray, w_raw: np.ndarray, lever_b: np.ndarray,
    axle_b: np.ndarray, radius: float, own_var: float, nhc_vars: np.ndarray, d_v: np.ndarray,
    steered: np.ndarray, z_other: np.ndarray, radius_other: np.ndarray, std: float, bias_std: float,
    radius_rel_std: float, axle_misalignment: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The stacked rows ``(z, h, H (m, 15), R_diag)`` of one wheel epoch, in this order: the own wheel
    speed (if ``own_var > 0``), the NHC rows (one per entry of ``nhc_vars``: lateral, then vertical) and
    one row per other wheel (``d_v`` (k, 3), ``steered`` (k,), speeds ``z_other``, radii; variances from
    :func:`wheel_speed_variance` with ``std``, ``bias_std`` and ``radius_rel_std`` plus the vehicle-rate
    term of ``axle_misalignment``).

    The same formulas as :func:`filters.measurements.wheel_speed`, :func:`~filters.measurements.nhc` and
    :func:`~filters.measurements.other_wheel_speed` (the tests compare them), computed once for all rows.
    """
    n_own = 1 if own_var > 0.0 else 0
    n_nhc = nhc_vars.size
    k = d_v.shape[0]
    m = n_own + n_nhc + k
    z = np.zeros(m)
    h = np.zeros(m)
    H = np.zeros((m, 15))
    R = np.zeros(m)
    C = dcm1(q_nb)
    C_nv = vehicle_dcm_wheel(C, axle_b)
    wb0, wb1, wb2 = w_raw[0] - b_g[0], w_raw[1] - b_g[1], w_raw[2] - b_g[2]
    l0, l1, l2 = lever_b[0], lever_b[1], lever_b[2]
    c0, c1, c2 = wb1 * l2 - wb2 * l1, wb2 * l0 - wb0 * l2, wb0 * l1 - wb1 * l0  # w_b x l_b
    s = np.empty(3)
    v_c = np.empty(3)
    for i in range(3):
        s[i] = C[i, 0] * c0 + C[i, 1] * c1 + C[i, 2] * c2
        v_c[i] = v_n[i] - s[i]
    # J0 = d(C_nv^T v_c): velocity block -C_nv^T, attitude C_nv^T (-[s x]) + DT(v_c), bias -C_nv^T C [l x]
    J0 = np.zeros((3, 15))
    M = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            J0[i, 3 + j] = -C_nv[j, i]
    M[0, 0], M[0, 1], M[0, 2] = 0.0, s[2], -s[1]
    M[1, 0], M[1, 1], M[1, 2] = -s[2], 0.0, s[0]
    M[2, 0], M[2, 1], M[2, 2] = s[1], -s[0], 0.0
    _rows_t_times(C_nv, M, J0, 6)
    D = d_vehicle_transpose_times_wheel(C, axle_b, v_c)
    for i in range(3):
        for j in range(3):
            J0[i, 6 + j] += D[i, j]
    for i in range(3):  # -C [l x]
        M[i, 0] = -(C[i, 1] * l2 - C[i, 2] * l1)
        M[i, 1] = -(C[i, 2] * l0 - C[i, 0] * l2)
        M[i, 2] = -(C[i, 0] * l1 - C[i, 1] * l0)
    _rows_t_times(C_nv, M, J0, 12)
    u = np.empty(3)
    for i in range(3):
        u[i] = C_nv[0, i] * v_c[0] + C_nv[1, i] * v_c[1] + C_nv[2, i] * v_c[2]
    r = 0
    if n_own:
        z[0] = radius * (axle_b[0] * w_raw[0] + axle_b[1] * w_raw[1] + axle_b[2] * w_raw[2])
        h[0] = u[0] + radius * (axle_b[0] * b_g[0] + axle_b[1] * b_g[1] + axle_b[2] * b_g[2])
        for j in range(15):
            H[0, j] = J0[0, j]
        for j in range(3):
            H[0, 12 + j] += radius * axle_b[j]
        R[0] = own_var
        r = 1
    for q in range(n_nhc):
        h[r] = u[1 + q]
        for j in range(15):
            H[r, j] = J0[1 + q, j]
        R[r] = nhc_vars[q]
        r += 1
    if k == 0:
        return z, h, H, R
    # vehicle rate omega_n = C Pa w_b (Pa = I - a a^T), d omega / d psi = [omega x], d / d b_g = -C Pa
    aw = axle_b[0] * wb0 + axle_b[1] * wb1 + axle_b[2] * wb2
    p0, p1, p2 = wb0 - aw * axle_b[0], wb1 - aw * axle_b[1], wb2 - aw * axle_b[2]
    om = np.empty(3)
    for i in range(3):
        om[i] = C[i, 0] * p0 + C[i, 1] * p1 + C[i, 2] * p2
    Jo = np.zeros((3, 15))  # d(C_nv^T omega_n): attitude C_nv^T [om x] + DT(om), bias -C_nv^T C Pa
    M[0, 0], M[0, 1], M[0, 2] = 0.0, -om[2], om[1]
    M[1, 0], M[1, 1], M[1, 2] = om[2], 0.0, -om[0]
    M[2, 0], M[2, 1], M[2, 2] = -om[1], om[0], 0.0
    _rows_t_times(C_nv, M, Jo, 6)
    D = d_vehicle_transpose_times_wheel(C, axle_b, om)
    for i in range(3):
        for j in range(3):
            Jo[i, 6 + j] += D[i, j]
    for i in range(3):
        for j in range(3):
            M[i, j] = -(C[i, j] - (C[i, 0] * axle_b[0] + C[i, 1] * axle_b[1] + C[i, 2] * axle_b[2])
                        * axle_b[j])
    _rows_t_times(C_nv, M, Jo, 12)
    om_v = np.empty(3)
    for i in range(3):
        om_v[i] = C_nv[0, i] * om[0] + C_nv[1, i] * om[1] + C_nv[2, i] * om[2]
    rate_var = (axle_misalignment * aw) ** 2  # the spin leaking into the wheel-plane rate axes
    for w in range(k):
        d0, d1, d2 = d_v[w, 0], d_v[w, 1], d_v[w, 2]
        # u_j = u + om_v x d; J_j = J0 - [d x] Jo: rows x and y
        ux = u[0] + om_v[1] * d2 - om_v[2] * d1
        uy = u[1] + om_v[2] * d0 - om_v[0] * d2
        z[r] = z_other[w]
        g0, g2 = 0.0, -d1  # dh / d omega_v, its x and z components (the wheel plane)
        if steered[w]:
            nrm = math.hypot(ux, uy)
            sg = 1.0 if ux >= 0.0 else -1.0
            h[r] = sg * nrm
            f = sg / max(nrm, 1e-9)
            for j in range(15):
                jx = J0[0, j] + d2 * Jo[1, j] - d1 * Jo[2, j]
                jy = J0[1, j] + d0 * Jo[2, j] - d2 * Jo[0, j]
                H[r, j] = f * (ux * jx + uy * jy)
            g0, g2 = f * (-uy * d2), f * (-ux * d1 + uy * d0)
        else:
            h[r] = ux
            for j in range(15):
                H[r, j] = J0[0, j] + d2 * Jo[1, j] - d1 * Jo[2, j]
        R[r] = (wheel_speed_variance(abs(z_other[w]), std, bias_std, radius_other[w], radius_rel_std)
                + rate_var * (g0 * g0 + g2 * g2))
        r += 1
    return z, h, H, R


@numba.njit(**_NB)
def row_gate(P: np.ndarray, H: np.ndarray, R_diag: np.ndarray, y: np.ndarray, gate: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """Per-row gating of a stacked update with diagonal R: ``S = H P H^T + diag(R)`` (m, m) and the rows
    whose normalized innovation ``y_i^2 / S_ii`` is within ``gate[i]`` (a chi-square(1) bound; ``inf``:
    no gate). ``P`` may be larger than 15 (clones): ``H`` (m, 15) covers its first 15 states."""
    m = H.shape[0]
    PH = np.zeros((15, m))
    for i in range(15):
        for r in range(m):
            acc = 0.0
            for j in range(15):
                acc += P[i, j] * H[r, j]
            PH[i, r] = acc
    S = np.empty((m, m))
    keep = np.empty(m, dtype=np.bool_)
    for a in range(m):
        for b in range(a, m):
            acc = 0.0
            for i in range(15):
                acc += H[a, i] * PH[i, b]
            S[a, b] = acc
            S[b, a] = acc
        S[a, a] += R_diag[a]
        keep[a] = y[a] * y[a] <= gate[a] * S[a, a]
    return S, keep


@numba.njit(**_NB)
def wheel_epoch(
    t_state: float, t_flat: np.ndarray, z_flat: np.ndarray, starts: np.ndarray, max_dt: np.ndarray,
    v_n: np.ndarray, q_nb: np.ndarray, b_g: np.ndarray, w_raw: np.ndarray, lever_b: np.ndarray,
    axle_b: np.ndarray, radius: float, own_var: float, nhc_vars: np.ndarray, d_v: np.ndarray,
    steered: np.ndarray, radius_other: np.ndarray, std: float, bias_std: float, radius_rel_std: float,
    axle_misalignment: float, P: np.ndarray, gate: np.ndarray,
) -> tuple:
    """One wheel epoch in one call: the other wheels' speeds at ``t_state`` (:func:`read_rates`; a wheel
    without a value there has no row), the stacked rows (:func:`wheel_epoch_rows`) and their per-row
    gate (:func:`row_gate`; ``gate`` has one entry per possible row: own, NHC, every other wheel).

    Returns ``(z, h, H, R_diag, y, S, keep, ok, finite)`` with ``ok`` (k,) the other wheels that have a
    row and ``finite`` False when any of ``y``, ``H``, ``R`` is not (then nothing may be applied)."""
    z_o, ok = read_rates(t_state, t_flat, z_flat, starts, max_dt)
    n_fix = (1 if own_var > 0.0 else 0) + nhc_vars.size
    k = int(ok.sum())
    sel = np.empty(k, dtype=np.int64)
    g = np.empty(n_fix + k)
    g[:n_fix] = gate[:n_fix]
    j = 0
    for i in range(ok.size):
        if ok[i]:
            sel[j] = i
            g[n_fix + j] = gate[n_fix + i]
            j += 1
    z, h, H, R = wheel_epoch_rows(v_n, q_nb, b_g, w_raw, lever_b, axle_b, radius, own_var, nhc_vars, d_v[sel],
                                  steered[sel], z_o[sel], radius_other[sel], std, bias_std, radius_rel_std,
                                  axle_misalignment)
    y = z - h
    S, keep = row_gate(P, H, R, y, g)
    finite = math.isfinite(y.sum() + H.sum() + R.sum())
    return z, h, H, R, y, S, keep, ok, finite
