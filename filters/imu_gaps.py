"""IMU stream faults: non-finite samples (skipped, their neighbours integrated across them) and gaps
(not integrated: the filter coasts over them).

:class:`ImuSamples` holds the usable samples of one IMU stream and where its faults are; it grows by
:meth:`ImuSamples.append` (samples pushed one at a time or in blocks by a live source) or is built from
a whole stream at once (:meth:`ImuSamples.scan`): both give the same arrays. :func:`coast` bridges a gap.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from filters.esekf import ESEKF
from filters.history import Event
from filters.measurements import ImuGeometry, vehicle_dcm
from filters.small import dcm1
from filters.state import TILT, NominalState
from recordings.conventions import dcm_to_quat, quat_to_dcm, rotvec_to_quat

log = logging.getLogger(__name__)


class ImuSamples:
    """The usable samples ``t`` (n,), ``f`` / ``w`` (n, 3) of one IMU stream and its faults.

    ``gap_idx``: indices of the first sample after each gap (an interval > ``gap_factor`` x the sample
    period ``period``); ``skip_idx`` / ``skip_n`` / ``skip_t``: dropped non-finite samples (index of the
    next usable sample, how many, first time). ``period`` is the median interval of a whole stream
    (:meth:`scan`) or, for pushed samples, given at construction.
    """

    def __init__(self, imu_id: str, period: float, gap_factor: float, capacity: int = 4096) -> None:
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"IMU {imu_id!r}: sample period must be > 0, got {period!r}")
        self.imu_id = imu_id
        self.period = float(period)
        self.gap_factor = float(gap_factor)
        self.n = 0
        self._t = np.empty(capacity)
        self._f = np.empty((capacity, 3))
        self._w = np.empty((capacity, 3))
        self.gap_idx = np.zeros(0, dtype=int)
        self.skip_idx = np.zeros(0, dtype=int)
        self.skip_n = np.zeros(0, dtype=int)
        self.skip_t = np.zeros(0)
        self._views()

    def _views(self) -> None:
        """``t``, ``f``, ``w``: the filled part of the buffers (plain attributes: read on the hot path)."""
        self.t, self.f, self.w = self._t[: self.n], self._f[: self.n], self._w[: self.n]

    def __len__(self) -> int:
        return self.n

    @classmethod
    def scan(cls, imu_id: str, t: np.ndarray, f: np.ndarray, w: np.ndarray, gap_factor: float,
             log_drops: bool = True) -> ImuSamples:
        """A whole stream at once: non-finite samples dropped, the period its median interval."""
        good = np.isfinite(t) & np.isfinite(f).all(axis=1) & np.isfinite(w).all(axis=1)
        n_good = int(good.sum())
        if n_good < 2:
            raise ValueError(f"IMU stream {imu_id!r} has fewer than 2 usable samples")
        tg = t if good.all() else t[good]
        s = cls(imu_id, float(np.median(np.diff(tg))), gap_factor, capacity=0)
        if good.all():
            s._t, s._f, s._w = t, f, w
        else:
            n_before = np.cumsum(good) - good
            bad = np.flatnonzero(~good)
            s.skip_idx, first, s.skip_n = np.unique(n_before[bad], return_index=True, return_counts=True)
            s._t, s._f, s._w = tg, f[good], w[good]
            t_bad = t[bad[first]]
            t_next = tg[np.minimum(s.skip_idx, n_good - 1)]
            s.skip_t = np.where(np.isfinite(t_bad), t_bad, t_next)
            if log_drops:
                log.warning("IMU %s: %d non-finite samples dropped", imu_id, bad.size)
        s.n = n_good
        s._views()
        s.gap_idx = np.flatnonzero(np.diff(tg) > gap_factor * s.period) + 1
        return s

    def append(self, t: np.ndarray, f: np.ndarray, w: np.ndarray) -> None:
        """Add samples after the last one (times (m,), f / w (m, 3)); non-finite ones are skipped as in
        :meth:`scan`, a gap is marked where an interval exceeds ``gap_factor`` x ``period``."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        f = np.asarray(f, dtype=float).reshape(-1, 3)
        w = np.asarray(w, dtype=float).reshape(-1, 3)
        if not (len(t) == len(f) == len(w)):
            raise ValueError(f"IMU {self.imu_id!r}: t, f_s, w_s must have the same length")
        for k in range(len(t)):
            tk = float(t[k])
            if not (math.isfinite(tk) and np.isfinite(f[k]).all() and np.isfinite(w[k]).all()):
                if self.skip_idx.size and self.skip_idx[-1] == self.n:
                    self.skip_n[-1] += 1
                else:
                    t_skip = tk if math.isfinite(tk) else math.nan
                    self.skip_idx = np.append(self.skip_idx, self.n)
                    self.skip_n = np.append(self.skip_n, 1)
                    self.skip_t = np.append(self.skip_t, t_skip)
                continue
            if self.n and not tk > self._t[self.n - 1]:
                raise ValueError(f"IMU {self.imu_id!r}: sample at {tk:.6f} s is not after the last "
                                 f"({self._t[self.n - 1]:.6f} s)")
            if self.skip_t.size and math.isnan(self.skip_t[-1]) and self.skip_idx[-1] == self.n:
                self.skip_t[-1] = tk  # a skipped run without a finite time: logged at the next sample
            if self.n and tk - self._t[self.n - 1] > self.gap_factor * self.period:
                self.gap_idx = np.append(self.gap_idx, self.n)
            if self.n == self._t.shape[0]:
                cap = max(2 * self.n, 1024)
                for name in ("_t", "_f", "_w"):
                    a = getattr(self, name)
                    b = np.empty((cap,) + a.shape[1:])
                    b[: self.n] = a[: self.n]
                    setattr(self, name, b)
            self._t[self.n], self._f[self.n], self._w[self.n] = tk, f[k], w[k]
            self.n += 1
        self._views()

    def skip_events(self, i: int, j: int) -> list[Event]:
        """Events for the dropped non-finite samples just before usable samples i..j-1."""
        si = self.skip_idx
        out = []
        for a in range(int(np.searchsorted(si, i)), int(np.searchsorted(si, j))):
            n = int(self.skip_n[a])
            out.append(Event(float(self.skip_t[a]), f"IMU {self.imu_id}: {n} non-finite "
                             f"sample{'s' if n > 1 else ''} skipped (bridged by its neighbours)", "WARN"))
        return out


def yaw_rate_before(C_nb: np.ndarray, axle_b: np.ndarray, t: np.ndarray, w: np.ndarray,
                    b_g: np.ndarray) -> float:
    """The vehicle's mean yaw rate [rad/s] over a wheel IMU's samples ``t`` (m,), ``w`` (m, 3) that end
    at the attitude ``C_nb`` (the filter's, at the last sample).

    The spin about the axle is removed from each rate first (on a wheel at 15 rad/s a 1 deg tilt of the
    axle would otherwise read as 0.26 rad/s of yaw), the rest is turned back to the last sample's wheel
    angle (the spin integrated between them) and its vertical component averaged over the window, which
    averages the gyro noise of one sample away."""
    a = axle_b / np.linalg.norm(axle_b)
    wb = w - b_g
    s = wb @ a
    w_perp = wb - s[:, None] * a
    inc = 0.5 * (s[1:] + s[:-1]) * np.diff(t)
    ang = -np.concatenate([np.cumsum(inc[::-1])[::-1], [0.0]])  # wheel angle of sample k minus the last
    w_last = w_perp * np.cos(ang)[:, None] + np.cross(a, w_perp) * np.sin(ang)[:, None]
    return float(np.mean(w_last @ C_nb[2]))


def coast(ekf: ESEKF, geom: ImuGeometry, t: float, accel_std: float, att_rate_std: float,
          tilt_std: float, resume: tuple[np.ndarray, np.ndarray] | None = None,
          yaw_rate: float = 0.0, gap_s: float | None = None) -> None:
    """Bridge an IMU gap up to ``t`` (an epoch inside it) or, with ``resume`` = (f_s, w_s) of the sample
    at ``t``, to that sample.

    Wheel IMU: the wheel centre moves at constant speed along a constant turn (``yaw_rate``, the mean
    before the gap: :func:`yaw_rate_before`), the heading turns with it and the IMU position / velocity
    follow from the centre with the lever arm. The wheel angle after a gap is unknown (the wheel turned
    on by an unknown amount), so at ``resume`` the speed becomes the resumed spin's, the position gets
    the constant acceleration between the spins at the gap's two ends over the whole gap (``gap_s`` from
    the last sample before it: epochs inside it were bridged at constant speed), and the attitude (wheel
    angle) is re-levelled from that sample's specific force about the axle, whose direction is kept
    (turned with the heading: :func:`wheel_angle_triad`; its variance about the axle ``tilt_std``): the
    centripetal and tangential parts of the lever arm are removed and the reference is the specific force
    the wheel centre feels, gravity plus the vehicle's mean forward acceleration over the gap and the
    centripetal acceleration of the turn. Chassis IMU: constant velocity and body rate. The covariance
    grows with the unknown vehicle acceleration ``accel_std`` / attitude rate ``att_rate_std`` over the
    gap.
    """
    T = t - ekf.t
    x = ekf.x
    x_new = None
    if geom.role == "wheel" and T > 0.0:
        C = dcm1(x.q_nb)
        l_b = geom.lever_b
        a_b = geom.axle_b / np.linalg.norm(geom.axle_b)
        w_b = ekf.w_prev - x.b_g
        p_c = x.p_n - C @ l_b
        v_c = x.v_n - C @ np.cross(w_b, l_b)
        r = float(yaw_rate)
        Rz_half = quat_to_dcm(rotvec_to_quat(np.array([0.0, 0.0, 0.5 * r * T])))
        Rz = Rz_half @ Rz_half
        p_c2, v_c2, C2 = p_c + Rz_half @ v_c * T, Rz @ v_c, Rz @ C
        w2 = w_b
        if resume is not None:
            f_r, w_r = resume
            w2 = w_r - x.b_g
            u0, u1 = geom.radius * float(a_b @ w_b), geom.radius * float(a_b @ w2)
            T_gap = max(T, gap_s or 0.0)
            a_fwd = (u1 - u0) / T_gap
            x_v = Rz_half @ vehicle_dcm(C, geom)[:, 0]
            p_c2 = p_c2 + x_v * (0.5 * a_fwd * T_gap**2)
            v_c2 = v_c2 + Rz @ vehicle_dcm(C, geom)[:, 0] * (u1 - u0)
            f_c = f_r - np.cross(w2, np.cross(w2, l_b)) - np.cross(a_fwd / geom.radius * a_b, l_b)
            C_nv = vehicle_dcm(C2, geom)
            f_n = C_nv @ np.array([a_fwd, r * u1, 0.0]) + np.array([0.0, 0.0, ekf.settings.gravity])
            C2 = wheel_angle_triad(f_c, a_b, C2 @ a_b, f_n)
        x_new = NominalState(p_c2 + C2 @ l_b, v_c2 + C2 @ np.cross(w2, l_b), dcm_to_quat(C2),
                             x.b_a, x.b_g)
    P_tilt = ekf.P[TILT, TILT].copy()
    if gap_s is not None and T > 0.0 and gap_s > T:  # a later part of a gap bridged in parts
        # the unknown rate is held over the whole gap: its attitude variance grows as (rate T_gap)^2, so a
        # part adds the difference of the squares (the parts sum to the whole gap's)
        att_rate_std *= math.sqrt(gap_s**2 - (gap_s - T) ** 2) / T
    ekf.coast(t, accel_std, att_rate_std, x_new)
    if resume is not None:
        ekf.resume(resume[0], resume[1], tilt_std if geom.role == "wheel" else None)
        if geom.role == "wheel":  # re-levelled about the axle only: its tilt keeps its variance from before
            a_n = dcm1(ekf.x.q_nb) @ geom.axle_b
            h = a_n[:2] / max(float(np.linalg.norm(a_n[:2])), 1e-9)
            P = ekf.kf.P.copy()
            P[TILT, TILT] = P_tilt + tilt_std**2 * np.outer(h, h)
            ekf.kf.P = P
            ekf.check(where="IMU gap", t=ekf.t)


def wheel_angle_triad(f_b: np.ndarray, axle_b: np.ndarray, axle_n: np.ndarray,
                      f_n: np.ndarray) -> np.ndarray:
    """C_nb with the axle ``axle_b`` matched exactly to ``axle_n`` and the specific force ``f_b`` to
    ``f_n`` as well as it can be: only the wheel angle about the axle comes from the accelerometer.

    After a gap the wheel angle is unknown, but the axle's direction (its tilt: camber and road bank)
    is not: it turned only with the heading. A spinning wheel IMU's huge spin leaks into the vehicle's
    yaw rate by the axle's tilt error (1 deg at 20 rad/s is 0.35 rad/s), so the tilt must not be taken
    from one noisy accelerometer sample, as a gravity-first TRIAD would."""
    a_b = axle_b / np.linalg.norm(axle_b)
    a_n = axle_n / np.linalg.norm(axle_n)
    t_b = np.cross(a_b, f_b)
    t_b /= np.linalg.norm(t_b)
    t_n = np.cross(a_n, f_n)
    t_n /= np.linalg.norm(t_n)
    Mb = np.column_stack([a_b, t_b, np.cross(a_b, t_b)])
    Mn = np.column_stack([a_n, t_n, np.cross(a_n, t_n)])
    return Mn @ Mb.T


def gap_event(imu_id: str, t_a: float, t_g: float, wheel: bool) -> Event:
    """The event logged when samples resume at ``t_g`` after the last one at ``t_a``."""
    extra = ", attitude re-levelled from the accelerometer" if wheel else ""
    return Event(t_g, f"IMU {imu_id} gap of {t_g - t_a:.2f} s ({t_a:.2f} -> {t_g:.2f} s): not integrated, "
                      f"bridged at constant velocity with inflated covariance{extra}", "WARN")
