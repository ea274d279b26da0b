"""Compiled (numba) kernels of the stacked wheel epoch: the own wheel speed, the NHC and every other wheel's
speed as one update (:func:`wheel_epoch`: read the other streams, the rows, the per-row gate).

The vehicle geometry of a wheel IMU they use is :mod:`filters.kernels`'; the readable numpy models of the
same rows are :mod:`filters.measurements` (the tests compare them). Called by
:func:`filters.wheel_epoch.stacked_update`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from filters.kernels import (
    axle_n_derivs,
    tilted_axle,
    times_axle_skew,
    vehicle_dcm_wheel,
    vehicle_transpose_times_da,
)
from filters.small import NUMBA_OPTIONS as _NB
from filters.small import dcm1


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
def _attitude_columns(C_nv: np.ndarray, C: np.ndarray, a_t: np.ndarray, x: np.ndarray, sign: float,
                      y: np.ndarray, M: np.ndarray, J: np.ndarray) -> np.ndarray:
    """The attitude columns of ``J`` (6:9) set to ``C_nv^T (sign [x ×])`` plus the axle-derived vehicle
    frame's own change applied to ``y`` (``d(C_nv^T) y``); returns that frame derivative for ``y``, which
    the tilt columns reuse. ``M`` is scratch (3, 3)."""
    M[0, 0], M[0, 1], M[0, 2] = 0.0, -sign * x[2], sign * x[1]
    M[1, 0], M[1, 1], M[1, 2] = sign * x[2], 0.0, -sign * x[0]
    M[2, 0], M[2, 1], M[2, 2] = -sign * x[1], sign * x[0], 0.0
    _rows_t_times(C_nv, M, J, 6)
    Dy, ax, ay, az = vehicle_transpose_times_da(C, a_t, y)
    D = times_axle_skew(Dy, ax, ay, az)
    for i in range(3):
        for j in range(3):
            J[i, 6 + j] += D[i, j]
    return Dy


@numba.njit(**_NB)
def wheel_epoch_rows(
    v_n: np.ndarray, q_nb: np.ndarray, b_g: np.ndarray, w_raw: np.ndarray, lever_b: np.ndarray,
    axle_b: np.ndarray, radius: float, own_var: float, nhc_vars: np.ndarray, d_v: np.ndarray,
    steered: np.ndarray, z_other: np.ndarray, radius_other: np.ndarray, std: float, bias_std: float,
    radius_rel_std: float, axle_misalignment: float, tilt_basis: np.ndarray, tilt: np.ndarray,
    toe: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The stacked rows ``(z, h, H (m, 15 + k + t), R_diag)`` of one wheel epoch, in this order: the own wheel
    speed (if ``own_var > 0``), the NHC rows (one per entry of ``nhc_vars``: lateral, then vertical) and
    one row per other wheel (``d_v`` (k, 3), ``steered`` (k,), speeds ``z_other``, radii; variances from
    :func:`wheel_speed_variance` with ``std``, ``bias_std`` and ``radius_rel_std`` plus the vehicle-rate
    term of ``axle_misalignment``).

    The axle: the true axle of the tilt ``tilt`` (k,) along the rows of ``tilt_basis`` (k, 3)
    (:func:`tilted_axle`, :class:`filters.measurements.AxleTilt`), with its ``k`` columns after the 15
    (``-dh / d eps``); ``k = 0``: the nominal ``axle_b``, the same numbers as without the tilt. The own
    wheel's ``z = r a_b . w_raw`` stays the nominal reading (a measurement does not depend on the state):
    its forward speed ``r a_t . (w_raw - b_g)`` is ``z - r (a_t - a_b) . w_raw + r a_t . b_g``, so the
    difference goes to ``h``.

    The toe: ``toe`` (t = 0 or 1,) the mechanized wheel's toe [rad] (:mod:`filters.wheel_scale`): its
    centre moves across its own axle at ``toe`` times its forward speed, so the lateral NHC row is
    ``h = u_y - toe u_x`` with the column ``+u_x`` after the tilt's (error estimate - truth).

    The same formulas as :func:`filters.measurements.wheel_speed`, :func:`~filters.measurements.nhc` and
    :func:`~filters.measurements.other_wheel_speed` without a tilt (the tests compare them), computed once
    for all rows.
    """
    n_own = 1 if own_var > 0.0 else 0
    n_nhc = nhc_vars.size
    k = d_v.shape[0]
    ka = tilt_basis.shape[0]
    nt = toe.size
    m = n_own + n_nhc + k
    z = np.zeros(m)
    h = np.zeros(m)
    H = np.zeros((m, 15 + ka + nt))
    R = np.zeros(m)
    C = dcm1(q_nb)
    a_t, dA = tilted_axle(axle_b, tilt_basis, tilt)
    C_nv = vehicle_dcm_wheel(C, a_t)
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
    Dv = _attitude_columns(C_nv, C, a_t, s, -1.0, v_c, M, J0)
    for i in range(3):  # -C [l x]
        M[i, 0] = -(C[i, 1] * l2 - C[i, 2] * l1)
        M[i, 1] = -(C[i, 2] * l0 - C[i, 0] * l2)
        M[i, 2] = -(C[i, 0] * l1 - C[i, 1] * l0)
    _rows_t_times(C_nv, M, J0, 12)
    u = np.empty(3)
    for i in range(3):
        u[i] = C_nv[0, i] * v_c[0] + C_nv[1, i] * v_c[1] + C_nv[2, i] * v_c[2]
    da_n = axle_n_derivs(C, dA)  # (ka, 3)
    du = np.empty((ka, 3))  # d u / d eps_i = Dv da_n_i
    for e in range(ka):
        for i in range(3):
            du[e, i] = Dv[i, 0] * da_n[e, 0] + Dv[i, 1] * da_n[e, 1] + Dv[i, 2] * da_n[e, 2]
    r = 0
    if n_own:
        z[0] = radius * (axle_b[0] * w_raw[0] + axle_b[1] * w_raw[1] + axle_b[2] * w_raw[2])
        h[0] = u[0] + radius * (a_t[0] * b_g[0] + a_t[1] * b_g[1] + a_t[2] * b_g[2])
        if ka:
            h[0] -= radius * ((a_t[0] - axle_b[0]) * w_raw[0] + (a_t[1] - axle_b[1]) * w_raw[1]
                              + (a_t[2] - axle_b[2]) * w_raw[2])
        for j in range(15):
            H[0, j] = J0[0, j]
        for j in range(3):
            H[0, 12 + j] += radius * a_t[j]
        for e in range(ka):
            H[0, 15 + e] = -(du[e, 0] - radius * (dA[e, 0] * wb0 + dA[e, 1] * wb1 + dA[e, 2] * wb2))
        R[0] = own_var
        r = 1
    for q in range(n_nhc):
        h[r] = u[1 + q]
        for j in range(15):
            H[r, j] = J0[1 + q, j]
        for e in range(ka):
            H[r, 15 + e] = -du[e, 1 + q]
        if q == 0 and nt:  # the toe's lateral velocity
            tq = toe[0]
            h[r] -= tq * u[0]
            for j in range(15):
                H[r, j] -= tq * J0[0, j]
            for e in range(ka):
                H[r, 15 + e] += tq * du[e, 0]
            H[r, 15 + ka] = u[0]
        R[r] = nhc_vars[q]
        r += 1
    if k == 0:
        return z, h, H, R
    # vehicle rate omega_n = C Pa w_b (Pa = I - a a^T), d omega / d psi = [omega x], d / d b_g = -C Pa
    aw = a_t[0] * wb0 + a_t[1] * wb1 + a_t[2] * wb2
    p0, p1, p2 = wb0 - aw * a_t[0], wb1 - aw * a_t[1], wb2 - aw * a_t[2]
    om = np.empty(3)
    for i in range(3):
        om[i] = C[i, 0] * p0 + C[i, 1] * p1 + C[i, 2] * p2
    Jo = np.zeros((3, 15))  # d(C_nv^T omega_n): attitude C_nv^T [om x] + DT(om), bias -C_nv^T C Pa
    Do = _attitude_columns(C_nv, C, a_t, om, 1.0, om, M, Jo)
    for i in range(3):
        for j in range(3):
            M[i, j] = -(C[i, j] - (C[i, 0] * a_t[0] + C[i, 1] * a_t[1] + C[i, 2] * a_t[2]) * a_t[j])
    _rows_t_times(C_nv, M, Jo, 12)
    om_v = np.empty(3)
    for i in range(3):
        om_v[i] = C_nv[0, i] * om[0] + C_nv[1, i] * om[1] + C_nv[2, i] * om[2]
    dov = np.empty((ka, 3))  # d omega_v / d eps_i = Do da_n_i + C_nv^T C dPa_i w_b
    for e in range(ka):
        dw = dA[e, 0] * wb0 + dA[e, 1] * wb1 + dA[e, 2] * wb2
        q0 = -(dA[e, 0] * aw + a_t[0] * dw)  # dPa_i w_b = -(dA_i (a . w_b) + a (dA_i . w_b))
        q1 = -(dA[e, 1] * aw + a_t[1] * dw)
        q2 = -(dA[e, 2] * aw + a_t[2] * dw)
        dn0 = C[0, 0] * q0 + C[0, 1] * q1 + C[0, 2] * q2
        dn1 = C[1, 0] * q0 + C[1, 1] * q1 + C[1, 2] * q2
        dn2 = C[2, 0] * q0 + C[2, 1] * q1 + C[2, 2] * q2
        for i in range(3):
            dov[e, i] = (Do[i, 0] * da_n[e, 0] + Do[i, 1] * da_n[e, 1] + Do[i, 2] * da_n[e, 2]
                         + C_nv[0, i] * dn0 + C_nv[1, i] * dn1 + C_nv[2, i] * dn2)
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
            for e in range(ka):
                ex = du[e, 0] + dov[e, 1] * d2 - dov[e, 2] * d1
                ey = du[e, 1] + dov[e, 2] * d0 - dov[e, 0] * d2
                H[r, 15 + e] = -f * (ux * ex + uy * ey)
            g0, g2 = f * (-uy * d2), f * (-ux * d1 + uy * d0)
        else:
            h[r] = ux
            for j in range(15):
                H[r, j] = J0[0, j] + d2 * Jo[1, j] - d1 * Jo[2, j]
            for e in range(ka):
                H[r, 15 + e] = -(du[e, 0] + dov[e, 1] * d2 - dov[e, 2] * d1)
        R[r] = (wheel_speed_variance(abs(z_other[w]), std, bias_std, radius_other[w], radius_rel_std)
                + rate_var * (g0 * g0 + g2 * g2))
        r += 1
    return z, h, H, R


@numba.njit(**_NB)
def row_gate(P: np.ndarray, H: np.ndarray, R_diag: np.ndarray, y: np.ndarray, gate: np.ndarray,
             cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-row gating of a stacked update with diagonal R: ``S = H P H^T + diag(R)`` (m, m) and the rows
    whose normalized innovation ``y_i^2 / S_ii`` is within ``gate[i]`` (a chi-square(1) bound; ``inf``:
    no gate). ``H`` (m, c) covers the states ``cols`` (c,) of ``P`` (which may be larger: clones), e.g.
    the first 15 and the axle tilt's columns."""
    m, c = H.shape
    PH = np.zeros((c, m))
    for i in range(c):
        ci = cols[i]
        for r in range(m):
            acc = 0.0
            for j in range(c):
                acc += P[ci, cols[j]] * H[r, j]
            PH[i, r] = acc
    S = np.empty((m, m))
    keep = np.empty(m, dtype=np.bool_)
    for a in range(m):
        for b in range(a, m):
            acc = 0.0
            for i in range(c):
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
    axle_misalignment: float, tilt_basis: np.ndarray, tilt: np.ndarray, toe: np.ndarray, cols: np.ndarray,
    P: np.ndarray, gate: np.ndarray,
) -> tuple:
    """One wheel epoch in one call: the other wheels' speeds at ``t_state`` (:func:`read_rates`; a wheel
    without a value there has no row), the stacked rows (:func:`wheel_epoch_rows`, with the axle tilt
    ``tilt`` along ``tilt_basis`` and the toe ``toe``) and their per-row gate (:func:`row_gate`; ``gate``
    has one entry per possible row: own, NHC, every other wheel; ``cols`` the states of ``H``'s
    columns).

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
                                  axle_misalignment, tilt_basis, tilt, toe)
    y = z - h
    S, keep = row_gate(P, H, R, y, g, cols)
    finite = math.isfinite(y.sum() + H.sum() + R.sum())
    return z, h, H, R, y, S, keep, ok, finite
