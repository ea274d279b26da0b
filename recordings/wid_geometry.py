"""Geometry and kinematics of the WID car estimated from a trial: pure functions over numpy arrays.

Vehicle frame (see :mod:`recordings.conventions`): x forward, y left, z up, origin at the centre of the
rear axle at wheel-centre height (the rear axle is not steered, so that point has no lateral slip).

- :func:`fix_noise_std` - the fast part of the fixes' noise per axis (local quadratic fits).
- :func:`fix_velocity` - velocity of the antenna from the distinct RTK fixes (central differences,
  kernel-smoothed in time; fixes are 5 Hz with jitter).
- :func:`chassis_yaw_rate` - body yaw rate from the CAR DOT, bias and mounting tilt removed using the
  standstill at the start (gyro projected on the measured "up" axis).
- :func:`estimate_radius` - effective rolling radius: GNSS speed vs spin rate on straight driving.
- :func:`estimate_track` - ``v_R - v_L = s * yaw_rate + c`` while moving.
- :func:`estimate_wheelbase` - ``v_F^2 - v_R^2 = L^2 yaw^2 + k v^2`` (ill-conditioned without turns).
- :func:`estimate_antenna_offset` - the antenna's place relative to the rear axle: a point ``x`` ahead of
  a non-steered rear axle slips sideways at ``yaw_rate * x``, so GNSS course minus integrated gyro
  heading = ``x * yaw_rate / v`` (+ offset, drift and gyro-scale terms); a lateral offset ``y`` makes
  the antenna speed ``v - yaw_rate * y``.
- :func:`truth_from_fixes` - vehicle-origin trajectory (position, velocity, yaw) from the antenna fixes.
- :func:`smoothed_path_length`, :func:`odometry_distance` - the summary numbers of DATA.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recordings.conventions import euler_to_dcm, wrap_angle


def kernel_smooth(t: np.ndarray, x: np.ndarray, sigma_s: float) -> np.ndarray:
    """Gaussian-kernel average of samples ``x`` (N, ...) at their own non-uniform times ``t``."""
    t = np.asarray(t, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    if sigma_s <= 0.0 or t.shape[0] < 2:
        return x.copy()
    out = np.empty_like(x)
    half = 4.0 * sigma_s
    lo = np.searchsorted(t, t - half, side="left")
    hi = np.searchsorted(t, t + half, side="right")
    flat = x.reshape(x.shape[0], -1)
    out_flat = out.reshape(x.shape[0], -1)
    chunk = 256
    for i0 in range(0, t.shape[0], chunk):  # dense weights per chunk of rows (cheap, vectorized)
        i1 = min(i0 + chunk, t.shape[0])
        j0, j1 = int(lo[i0]), int(hi[i1 - 1])
        d = t[None, j0:j1] - t[i0:i1, None]
        w = np.where(np.abs(d) <= half, np.exp(-0.5 * (d / sigma_s) ** 2), 0.0)
        out_flat[i0:i1] = (w @ flat[j0:j1]) / w.sum(axis=1, keepdims=True)
    return out


def fix_velocity(t: np.ndarray, p_n: np.ndarray, sigma_s: float = 0.2) -> np.ndarray:
    """Velocity (N, 3) at the fix times: central differences over neighbouring fixes, then smoothed."""
    t = np.asarray(t, dtype=np.float64)
    p = np.asarray(p_n, dtype=np.float64)
    v = np.zeros_like(p)
    if t.shape[0] < 2:
        return v
    v[1:-1] = (p[2:] - p[:-2]) / (t[2:] - t[:-2])[:, None]
    v[0] = (p[1] - p[0]) / (t[1] - t[0])
    v[-1] = (p[-1] - p[-2]) / (t[-1] - t[-2])
    return kernel_smooth(t, v, sigma_s)


@dataclass
class ChassisYaw:
    """CAR-gyro yaw rate with its calibration from the standstill."""

    yaw_rate: np.ndarray  # (N,) [rad/s]
    up_s: np.ndarray  # (3,) measured up direction in the sensor frame
    bias_s: np.ndarray  # (3,) gyro bias [rad/s]
    tilt_rad: float  # angle between sensor z and up
    n_still: int


def chassis_yaw_rate(f_s: np.ndarray, w_s: np.ndarray, still: np.ndarray) -> ChassisYaw:
    """Yaw rate of a chassis IMU: ``(w_s - bias) . up_s``, bias and up from the ``still`` samples."""
    still = np.asarray(still, dtype=bool)
    if still.sum() < 10:
        raise ValueError("chassis_yaw_rate: fewer than 10 standstill samples")
    up = f_s[still].mean(axis=0)
    up = up / np.linalg.norm(up)
    bias = w_s[still].mean(axis=0)
    tilt = float(np.arccos(np.clip(up[2], -1.0, 1.0)))
    return ChassisYaw(yaw_rate=(w_s - bias) @ up, up_s=up, bias_s=bias, tilt_rad=tilt,
                      n_still=int(still.sum()))


@dataclass
class LinearFit:
    """Least-squares fit result: coefficients, their 1-sigma, RMS residual, sample count.

    ``std`` assumes white residuals. Residuals of smoothed, time-ordered samples are correlated, so
    ``std_eff = std * inflation`` with the AR(1) variance-inflation ``sqrt((1 + rho) / (1 - rho))`` of
    the residuals' lag-1 correlation ``rho`` is the honest uncertainty (used by the loader's gates).
    """

    coef: np.ndarray
    std: np.ndarray
    rms: float
    n: int
    rho: float = 0.0
    inflation: float = 1.0

    @property
    def std_eff(self) -> np.ndarray:
        return self.std * self.inflation

    def as_dict(self, names: tuple[str, ...]) -> dict[str, float]:
        out: dict[str, float] = {"rms": self.rms, "n": float(self.n), "rho": self.rho}
        for k, name in enumerate(names):
            out[name] = float(self.coef[k])
            out[name + "_std"] = float(self.std_eff[k])
            out[name + "_std_white"] = float(self.std[k])
        return out


def linear_fit(A: np.ndarray, y: np.ndarray) -> LinearFit:
    """Ordinary least squares ``y ~ A @ coef`` with coefficient standard errors."""
    A = np.asarray(A, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n, p = A.shape
    if n <= p:
        raise ValueError(f"linear_fit: {n} samples for {p} unknowns")
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    res = y - A @ coef
    s2 = float(res @ res) / (n - p)
    cov = s2 * np.linalg.pinv(A.T @ A)
    rho = 0.0
    if n > p + 2 and np.std(res) > 0:
        rho = float(np.clip(np.corrcoef(res[:-1], res[1:])[0, 1], 0.0, 0.99))
    return LinearFit(coef=coef, std=np.sqrt(np.clip(np.diag(cov), 0.0, None)), rms=float(np.sqrt(s2)), n=n,
                     rho=rho, inflation=float(np.sqrt((1.0 + rho) / (1.0 - rho))))


def estimate_radius(speed: np.ndarray, spin: np.ndarray, straight: np.ndarray) -> LinearFit:
    """Rolling radius ``r`` in ``speed = r |spin|`` over the ``straight`` samples (through the origin)."""
    m = np.asarray(straight, dtype=bool)
    return linear_fit(np.abs(spin[m])[:, None], speed[m])


def estimate_track(v_right: np.ndarray, v_left: np.ndarray, yaw_rate: np.ndarray,
                   moving: np.ndarray) -> LinearFit:
    """Track ``s`` in ``v_R - v_L = s * yaw_rate + c`` (coef = [s, c])."""
    m = np.asarray(moving, dtype=bool)
    A = np.column_stack([yaw_rate[m], np.ones(int(m.sum()))])
    return linear_fit(A, v_right[m] - v_left[m])


def estimate_wheelbase(v_front: np.ndarray, v_rear: np.ndarray, yaw_rate: np.ndarray,
                       moving: np.ndarray) -> tuple[float, LinearFit]:
    """Wheelbase from ``v_F^2 - v_R^2 = L^2 yaw^2 + k v_R^2`` (k absorbs a radius-ratio error)."""
    m = np.asarray(moving, dtype=bool)
    A = np.column_stack([yaw_rate[m] ** 2, v_rear[m] ** 2])
    fit = linear_fit(A, v_front[m] ** 2 - v_rear[m] ** 2)
    L2 = float(fit.coef[0])
    return (float(np.sqrt(L2)) if L2 > 0 else float("nan")), fit


@dataclass
class AntennaFit:
    """Antenna offset from the rear-axle centre, in the vehicle frame [m]."""

    x: float
    x_std: float  # 1-sigma, inflated for residual autocorrelation (LinearFit.std_eff)
    y: float
    y_std: float
    heading_fit: LinearFit  # coef: [x, offset, drift, gyro scale]
    speed_fit: LinearFit  # coef: [-y, speed scale, offset]


def estimate_antenna_offset(
    t: np.ndarray,
    course: np.ndarray,
    speed: np.ndarray,
    heading_gyro: np.ndarray,
    yaw_rate: np.ndarray,
    v_rear: np.ndarray,
    moving: np.ndarray,
) -> AntennaFit:
    """Fit the antenna's longitudinal (x) and lateral (y) offset from the rear-axle centre.

    At the fix times (all arrays (N,)): GNSS course and speed of the antenna, heading integrated from
    the chassis gyro (any start value), the chassis yaw rate, and the rear-axle centre speed from the
    rear wheels. The rear axle does not slip sideways, so the antenna's velocity in the vehicle frame is
    ``(v - w y, w x)`` and ``course - heading = atan2(w x, v - w y) ~ x w / v``.
    """
    m = np.asarray(moving, dtype=bool)
    tm = t[m]
    d = np.unwrap(course[m] - heading_gyro[m])
    h0 = heading_gyro[m] - heading_gyro[m][0]
    A = np.column_stack([yaw_rate[m] / speed[m], np.ones(tm.shape[0]), tm - tm.mean(), h0])
    hfit = linear_fit(A, d)
    B = np.column_stack([yaw_rate[m], v_rear[m], np.ones(tm.shape[0])])
    sfit = linear_fit(B, speed[m] - v_rear[m])
    return AntennaFit(x=float(hfit.coef[0]), x_std=float(hfit.std_eff[0]), y=float(-sfit.coef[0]),
                      y_std=float(sfit.std_eff[0]), heading_fit=hfit, speed_fit=sfit)


@dataclass
class TruthTrack:
    """Vehicle-origin trajectory at the fix times."""

    p_n: np.ndarray  # (N, 3)
    v_n: np.ndarray  # (N, 3)
    yaw: np.ndarray  # (N,) vehicle heading (ENU, from east, CCW) [rad]
    pitch: np.ndarray  # (N,) from the fix track's grade [rad] (roll is not observable: 0)
    course: np.ndarray  # (N,) antenna course [rad]
    moving: np.ndarray  # (N,) bool: yaw taken from the course here; elsewhere interpolated / held


def _fill_angle(t: np.ndarray, a: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Unwrapped angle at all samples: interpolated between ``ok`` samples, held at the ends."""
    if not ok.any():
        return np.zeros_like(a)
    au = np.unwrap(a[ok])
    return np.interp(t, t[ok], au)


def truth_from_fixes(
    t: np.ndarray,
    p_ant_n: np.ndarray,
    antenna_v: np.ndarray,
    *,
    v_min: float = 1.0,
    sigma_s: float = 0.2,
    sigma_yaw_s: float = 0.4,
) -> TruthTrack:
    """Vehicle-origin position, velocity and yaw from the antenna fixes and the antenna lever arm.

    Course and grade come from the fix velocity while the antenna speed exceeds ``v_min`` (the car
    only drives forwards); the heading is the course minus the antenna's side-slip angle
    ``atan2(w x_a, v - w y_a)`` with ``w`` the (smoothed) heading rate. Between moving epochs the heading is
    interpolated, before the first / after the last it is held. ``p = p_ant - C_nv(yaw, pitch, 0) r_a``.
    """
    t = np.asarray(t, dtype=np.float64)
    p = np.asarray(p_ant_n, dtype=np.float64)
    r_a = np.asarray(antenna_v, dtype=np.float64)
    v_ant = fix_velocity(t, p, sigma_s)
    vh = np.hypot(v_ant[:, 0], v_ant[:, 1])
    moving = vh > v_min
    course_raw = np.arctan2(v_ant[:, 1], v_ant[:, 0])
    course_u = _fill_angle(t, course_raw, moving)
    yaw_u = course_u
    # heading = course - slip(yaw rate); the yaw rate is the heading's own rate (not the course rate,
    # which also carries d slip / dt): a few fixed-point iterations.
    for _ in range(4):
        yaw_s = kernel_smooth(t, yaw_u, sigma_yaw_s)
        w = np.gradient(yaw_s, t) if t.shape[0] > 2 else np.zeros_like(t)
        w = np.where(moving, w, 0.0)
        slip = np.where(moving, np.arctan2(w * r_a[0], np.maximum(vh - w * r_a[1], 1e-3)), 0.0)
        yaw_u = _fill_angle(t, course_u - slip, moving)
    pitch_raw = -np.arctan2(v_ant[:, 2], np.maximum(vh, 1e-6))
    pitch = np.interp(t, t[moving], pitch_raw[moving]) if moving.any() else np.zeros_like(t)
    C_nv = euler_to_dcm(np.zeros_like(t), pitch, yaw_u)
    p_o = p - np.einsum("nij,j->ni", C_nv, r_a)
    v_o = fix_velocity(t, p_o, sigma_s)
    return TruthTrack(p_n=p_o, v_n=v_o, yaw=wrap_angle(yaw_u), pitch=pitch, course=wrap_angle(course_u),
                      moving=moving)


def smoothed_path_length(t: np.ndarray, p_n: np.ndarray, window_s: float = 2.0,
                         v_min: float = 0.3) -> float:
    """3D length of the ``window_s``-smoothed (centred moving average) track where it moves faster than
    ``v_min`` [m/s]. Fix noise at standstill would otherwise add length."""
    t = np.asarray(t, dtype=np.float64)
    p = np.asarray(p_n, dtype=np.float64)
    lo = np.searchsorted(t, t - window_s / 2.0, side="left")
    hi = np.searchsorted(t, t + window_s / 2.0, side="right")
    c = np.concatenate([np.zeros((1, 3)), np.cumsum(p, axis=0)])
    ps = (c[hi] - c[lo]) / (hi - lo)[:, None]
    seg = np.linalg.norm(np.diff(ps, axis=0), axis=1)
    dt = np.diff(t)
    return float(seg[seg > v_min * dt].sum())


def odometry_distance(t: np.ndarray, spin: np.ndarray, radius: float, still: np.ndarray,
                      zero_below: float = np.deg2rad(3.0)) -> float:
    """Wheel distance ``sum |w - bias| dt r`` (bias from ``still`` samples, ``|w| < zero_below`` zeroed)."""
    spin = np.asarray(spin, dtype=np.float64)
    bias = float(spin[np.asarray(still, dtype=bool)].mean()) if np.any(still) else 0.0
    w = np.abs(spin - bias)
    w = np.where(w < zero_below, 0.0, w)
    dt = np.diff(np.asarray(t, dtype=np.float64), append=t[-1])
    return float((w * dt).sum() * radius)


def fix_noise_std(t: np.ndarray, p_n: np.ndarray, moving: np.ndarray, window_s: float = 2.0) -> np.ndarray:
    """RMS deviation per ENU axis (3,) [m] of the fixes from a local quadratic fit over ``window_s``
    while moving; NaN where no fix qualifies.

    Its horizontal norm is DATA.md's GNSS-quality "resid": ~1 cm for cm-level RTK, decimetres for
    degraded fixes. It sees the fast (fix-to-fix) part of the error only.
    """
    t = np.asarray(t, dtype=np.float64)
    p = np.asarray(p_n, dtype=np.float64)
    lo = np.searchsorted(t, t - window_s / 2.0, side="left")
    hi = np.searchsorted(t, t + window_s / 2.0, side="right")
    res = []
    for i in np.flatnonzero(moving):
        sl = slice(lo[i], hi[i])
        if hi[i] - lo[i] < 5:
            continue
        dt = t[sl] - t[i]
        A = np.column_stack([np.ones_like(dt), dt, dt * dt])
        coef, *_ = np.linalg.lstsq(A, p[sl], rcond=None)
        res.append(p[i] - coef[0])
    if not res:
        return np.full(3, np.nan)
    r = np.asarray(res)
    return np.sqrt(np.mean(r * r, axis=0))


@dataclass(frozen=True)
class SpinOffset:
    """In-plane place of a wheel IMU's accelerometer relative to its spin axis (sensor x, y; z = axle)."""

    x: float  # [m]
    y: float  # [m]
    rms: float  # residual of the fit [m/s^2] (gravity and the car's acceleration, rotating with the wheel)
    n: int  # samples used


def spin_plane_offset(w_s: np.ndarray, f_s: np.ndarray, dt: float, min_rate: float = 5.0,
                      smooth_s: float = 0.02) -> SpinOffset:
    """Where a wheel IMU's accelerometer sits relative to the axle, from its own samples (no truth).

    A point at ``l = (x, y, .)`` on a body spinning at ``w`` (rad/s, about sensor z) with angular
    acceleration ``alpha`` feels ``w x (w x l) + alpha x l``: in the sensor frame
    ``f_x = -w^2 x - alpha y``, ``f_y = -w^2 y + alpha x``. Gravity and the car's own acceleration turn
    through the sensor frame at the spin rate and average out over the samples spinning faster than
    ``min_rate``; a constant per axis (the accelerometer biases) is fitted too. ``alpha`` is the
    derivative of the spin rate smoothed over ``smooth_s``. At 20 rad/s a 1 cm offset is 4 m/s^2, so a few
    seconds of driving fix it to a millimetre.

    Why it matters: the filter predicts the wheel centre's velocity as the IMU's minus ``w x l``; an
    offset wrong by ``dl`` adds a speed error of amplitude ``w |dl|`` at the wheel's rotation frequency
    (0.3 m/s at 7 m/s for 1.3 cm), which a white wheel-speed R can only represent by being huge.
    """
    w = np.asarray(w_s, dtype=np.float64)
    f = np.asarray(f_s, dtype=np.float64)
    wz = w[:, 2]
    alpha = np.gradient(kernel_smooth(np.arange(wz.size) * dt, wz, smooth_s), dt)
    m = np.abs(wz) > min_rate
    n = int(m.sum())
    if n < 50:
        return SpinOffset(float("nan"), float("nan"), float("nan"), n)
    A = np.zeros((2 * n, 4))
    A[:n, 0] = -wz[m] ** 2
    A[:n, 1] = -alpha[m]
    A[n:, 0] = alpha[m]
    A[n:, 1] = -wz[m] ** 2
    A[:n, 2] = 1.0
    A[n:, 3] = 1.0
    y = np.concatenate([f[m, 0], f[m, 1]])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    rms = float(np.sqrt(np.mean((y - A @ coef) ** 2)))
    return SpinOffset(float(coef[0]), float(coef[1]), rms, n)
