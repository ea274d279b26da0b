"""Bridging an IMU gap of the mechanized wheel with the other IMUs that keep reporting (issue 13).

While the mechanized IMU is silent its own motion is unknown, but the vehicle's is not: the other wheel
IMUs still spin (each one's wheel-centre speed ``r a . (w - b_rest)``, as the other wheels' speed rows
use it) and a chassis IMU's gyro, a spinning wheel IMU's own gyro or a left/right pair of wheels still
gives the yaw rate. Over the gap
``[t_a, t_b]`` those are integrated into the vehicle origin's odometry in the level vehicle frame at
``t_a`` (dead reckoning, sample by sample):

``psi' = omega``,  ``p' = v_o (cos psi, sin psi)``,  ``v_o = mean_j (v_j + omega y_j)``

(``y_j`` the lateral place of wheel ``j``'s centre: a non-steered wheel rolls at ``v_o - omega y_j``;
``omega`` from a chassis gyro ``(w - b_rest) . up_s``; else from a reporting wheel IMU's gyro, the
spin removed and its rate taken along the vehicle's up direction fitted from its accelerometer
(:func:`wheel_yaw_rate`); else the least-squares fit of ``v_j = v_o - omega y_j`` over wheels at two
or more lateral places, not on a skid-steer platform, whose wheels scrub sideways in a turn, as
:func:`filters.odometry.default_pair` says). The result is a
relative-pose measurement ``z = (dx, dy, dpsi)`` of the vehicle origin against a stochastic clone of its
position and yaw at ``t_a`` (:data:`CLONE_KEY`, taken when the gap begins):

``h = (R(psi_a)^T (p_o(t_b) - p_a), psi(t_b) - psi_a)``  (innovation of the yaw wrapped)

applied once, when samples resume (after :func:`filters.imu_gaps.coast`, whose inflated covariance is the
prior). Its covariance is that of the dead reckoning: the error state ``(dx, dy, dpsi, k, b, beta)``
(a common speed scale ``k``, a yaw-rate bias ``b`` and, for a wheel pair, a per-metre yaw bias ``beta``)
is propagated with white speed, yaw-rate and lateral-slip noise (see :func:`odometry_covariance`).

Without a yaw-rate source (e.g. one other wheel turning too slowly for its gyro) the bridge measures
the distance alone: the
wheels' rolled distance against the origin's displacement along the filter's own mean heading over the
gap (:meth:`GapBridge._distance`); the heading is then the coast's.

Nothing is invented: the mechanized IMU's gap stays a gap (no samples are made for it), the other
streams are used where they have samples over the whole gap; without any reporting wheel there is no
bridge and the gap is coasted as before. While a bridge is open the wheel epochs are
skipped: their other-wheel rows would count the same samples twice, and the own wheel's row would
repeat the last spin before the gap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from filters.config import TrackerConfig
from filters.esekf import ESEKF
from filters.measurements import ImuGeometry, Measurement, point_position, vehicle_yaw_jacobian
from filters.odometry import rest_spin_speed, rest_up_and_bias
from filters.wheel_scale import skid_steers
from recordings.model import Recording

CLONE_KEY = "gap_bridge"  # the vehicle origin's (x, y) and yaw when the gap began
WHEEL_GYRO_LEAD_S = 1.0
"""A wheel IMU as the yaw-rate source: its samples this long before the gap join its fit (more turns)."""
WHEEL_GYRO_MIN_TURNS = 2.0
"""... and the wheel must turn this many revolutions over the fit (the up direction and the axle are
found by averaging over its angle: fewer turns leave them to the vehicle's own motion)."""
_ORIGIN_V = np.zeros(3)  # the vehicle origin, in the vehicle frame


@dataclass(frozen=True)
class _Stream:
    """One reporting stream's per-sample value (wheel-centre speed [m/s] or yaw rate [rad/s])."""

    imu_id: str
    t: np.ndarray
    value: np.ndarray
    max_dt: float  # a longer interval is a gap in this stream

    def covers(self, a: float, b: float) -> bool:
        """Samples around ``a`` and ``b`` and no gap between them."""
        t = self.t
        if t.size < 2 or a < t[0] or b > t[-1]:
            return False
        i = max(int(np.searchsorted(t, a, side="right")) - 1, 0)
        j = min(int(np.searchsorted(t, b, side="left")), t.size - 1)
        return bool(j <= i or np.diff(t[i : j + 1]).max() <= self.max_dt)


@dataclass(frozen=True)
class BridgeNoise:
    """The dead reckoning's error model (all 1-sigma)."""

    speed_white: float  # white speed noise [m/s/sqrt(Hz)]
    rate_white: float  # white yaw-rate noise [rad/s/sqrt(Hz)]
    lateral_white: float  # white lateral slip of the vehicle origin [m/s/sqrt(Hz)]
    scale: float  # common speed scale (rolling radius) [-]
    rate_bias: float  # yaw-rate bias [rad/s]
    per_metre: float  # per-metre yaw bias of a wheel pair [rad/m] (0 with a gyro)


def odometry_path(t: np.ndarray, v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Dead-reckoned ``(x, y, psi)`` (n, 3) on the grid ``t`` (n,) from speed ``v`` and yaw rate ``w``
    (midpoint heading per step), in the frame of the first point."""
    dt = np.diff(t)
    psi = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * dt)])
    psi_m = 0.5 * (psi[1:] + psi[:-1])
    vm = 0.5 * (v[1:] + v[:-1])
    x = np.concatenate([[0.0], np.cumsum(vm * np.cos(psi_m) * dt)])
    y = np.concatenate([[0.0], np.cumsum(vm * np.sin(psi_m) * dt)])
    return np.column_stack([x, y, psi])


def odometry_covariance(t: np.ndarray, v: np.ndarray, path: np.ndarray, y_ref: float,
                        noise: BridgeNoise) -> np.ndarray:
    """Covariance (3, 3) of the end of :func:`odometry_path`.

    Error state ``e = (dx, dy, dpsi, k, b, beta)``; per step ``dt`` at heading ``psi`` and speed ``v``:
    ``dpsi += (b + beta v) dt + n_w``, ``d(x, y) += ((cos, sin) psi) (k v + y_ref (b + beta v)) dt +
    ((-sin, cos) psi) n_lat - v ((sin, -cos) psi) dpsi dt + ((cos, sin) psi) n_v`` (``y_ref``: the mean
    lateral place of the speed wheels, whose speed carries ``y_ref`` times the yaw-rate error).
    """
    P = np.zeros((6, 6))
    P[3, 3] = noise.scale**2
    P[4, 4] = noise.rate_bias**2
    P[5, 5] = noise.per_metre**2
    for k in range(t.size - 1):
        dt = float(t[k + 1] - t[k])
        vk = 0.5 * float(v[k] + v[k + 1])
        psi = 0.5 * float(path[k, 2] + path[k + 1, 2])
        c, s = math.cos(psi), math.sin(psi)
        F = np.eye(6)
        F[0, 2], F[1, 2] = -vk * s * dt, vk * c * dt
        F[0, 3], F[1, 3] = c * vk * dt, s * vk * dt
        F[0, 4], F[1, 4] = c * y_ref * dt, s * y_ref * dt
        F[0, 5], F[1, 5] = c * y_ref * vk * dt, s * y_ref * vk * dt
        F[2, 4], F[2, 5] = dt, vk * dt
        Q = np.zeros((6, 6))
        qv, ql = noise.speed_white**2 * dt, noise.lateral_white**2 * dt
        Q[:2, :2] = qv * np.array([[c * c, c * s], [c * s, s * s]]) + ql * np.array([[s * s, -c * s],
                                                                                       [-c * s, c * c]])
        Q[2, 2] = noise.rate_white**2 * dt
        P = F @ P @ F.T + Q
    return 0.5 * (P[:3, :3] + P[:3, :3].T)


def wheel_yaw_rate(t: np.ndarray, f_s: np.ndarray, w_s: np.ndarray,
                   axle_s: np.ndarray) -> tuple[np.ndarray, float] | None:
    """The vehicle's yaw rate (n,) [rad/s] from a spinning wheel IMU's samples ``t`` (n,), specific force
    ``f_s`` and bias-corrected rate ``w_s`` (n, 3), and the variance [rad^2] its axle's residual
    misalignment adds to the integrated heading change; None when the wheel turns less than
    :data:`WHEEL_GYRO_MIN_TURNS`.

    In the wheel plane the vehicle's up direction turns backwards with the wheel angle ``theta`` (the
    integrated spin), so the specific force there is ``c0 + s^2 c1 + s' c2 + Rot(-theta) g0``: constant
    terms of the lever arm (centripetal, tangential) fixed in the sensor and gravity (plus the forward
    acceleration) turning: a linear least-squares fit gives ``g0``, hence the up direction ``u(t)`` at
    every sample, and the yaw rate is the rate off the axle along it, ``w_perp . u``. The axle is the
    mean rate's direction over the fit (the spin dominates and the vehicle's rates turn with the wheel
    and average out): the nominal mount's 1 deg leaks 0.35 rad/s of a 20 rad/s spin into the plane. What
    is left of that leak, at most the mean of the turning rates ``2 |w_perp| / (s T)`` over the spin, adds
    an oscillating heading error whose variance is returned."""
    wm = w_s.mean(axis=0)
    a = wm / max(float(np.linalg.norm(wm)), 1e-12)
    if a @ axle_s < 0:
        a = -a
    s = w_s @ a
    dt = np.diff(t)
    theta = np.concatenate([[0.0], np.cumsum(0.5 * (s[1:] + s[:-1]) * dt)])
    if t.size < 8 or abs(theta[-1]) < 2.0 * math.pi * WHEEL_GYRO_MIN_TURNS:
        return None
    e1 = np.cross(a, (1.0, 0.0, 0.0) if abs(a[0]) < 0.9 else (0.0, 1.0, 0.0))
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    c, sn = np.cos(theta), np.sin(theta)
    one, zero = np.ones_like(t), np.zeros_like(t)
    s_dot = np.gradient(s, t)
    A = np.block([[np.column_stack([one, zero, s * s, zero, s_dot, zero, c, sn])],
                  [np.column_stack([zero, one, zero, s * s, zero, s_dot, -sn, c])]])
    sol = np.linalg.lstsq(A, np.concatenate([f_s @ e1, f_s @ e2]), rcond=None)[0]
    g0 = sol[6:] / max(float(np.linalg.norm(sol[6:])), 1e-12)
    u1, u2 = c * g0[0] + sn * g0[1], -sn * g0[0] + c * g0[1]
    omega = (w_s @ e1) * u1 + (w_s @ e2) * u2
    leak = 2.0 * float(np.abs(omega).max()) / (float(np.mean(np.abs(s))) ** 2 * float(t[-1] - t[0]))
    return omega, leak * leak


def is_open(ekf: ESEKF) -> bool:
    """A bridge is open: the gap began and its clone waits for the samples to resume."""
    return any(c.key == CLONE_KEY for c in ekf.clones)


class GapBridge:
    """The reporting streams of one recording around the mechanized IMU (see the module doc)."""

    def __init__(self, recording: Recording, cfg: TrackerConfig, geom: ImuGeometry, t_rest: float) -> None:
        plat = recording.platform
        self.geom = geom
        self.skid = skid_steers(plat)  # its wheels scrub in a turn: their speed difference is no yaw rate
        self.wheels: list[tuple[_Stream, float]] = []  # (speed, lateral place of the wheel centre)
        self.gyros: list[_Stream] = []
        self.raw: dict[str, tuple[np.ndarray, ...]] = {}  # a wheel's t, f_s, w_s - b_rest, nominal axle
        seen: set[str] = set()
        radius = []
        for spec in plat.imus:
            if spec.id == cfg.imu_id or spec.id not in recording.imus:
                continue
            st = recording.imus[spec.id]
            t, f_s, w_s = (np.asarray(a, dtype=float) for a in (st.t, st.f_s, st.w_s))
            good = np.isfinite(t) & np.isfinite(f_s).all(axis=1) & np.isfinite(w_s).all(axis=1)
            if good.sum() < 2:
                continue
            if not good.all():  # a dropped non-finite sample is an interval the coverage test sees
                t, f_s, w_s = t[good], f_s[good], w_s[good]
            max_dt = cfg.imu_gap_factor * float(np.median(np.diff(t)))
            rest = (t >= t_rest) & (t <= t_rest + cfg.align_s)
            C = np.asarray(spec.C_mount, dtype=float)
            if spec.role == "wheel" and spec.wheel is not None:
                w = plat.wheel(spec.wheel)
                if w.steered or w.position in seen:  # one stream per non-steered wheel
                    continue
                seen.add(w.position)
                axle = C.T @ np.array([0.0, 1.0, 0.0])
                v = rest_spin_speed(t, w_s, axle, float(w.radius), t_rest, cfg.align_s,
                                    cfg.gyro_bias_from_rest)
                b = w_s[rest].mean(axis=0) if cfg.gyro_bias_from_rest and rest.any() else np.zeros(3)
                self.raw[spec.id] = (t, f_s, w_s - b, axle)
                self.wheels.append((_Stream(spec.id, t, v, max_dt), float(w.center_v[1])))
                radius.append(float(w.radius))
            elif spec.role == "chassis":
                # up from the rest window's specific force where there is one (a body IMU's mount tilt
                # is rarely known), else the mount's vehicle z; the rest bias removed as for the wheels
                got = rest_up_and_bias(t, f_s, w_s, t_rest, cfg.align_s, cfg.gyro_bias_from_rest)
                up, b = got or (C.T @ np.array([0.0, 0.0, 1.0]), np.zeros(3))
                self.gyros.append(_Stream(spec.id, t, (w_s - b) @ up, max_dt))
        r = float(np.mean(radius)) if radius else 0.0
        arw, bias = cfg.noise.gyro_arw, cfg.rest_gyro_bias_std
        lat = np.array([y for _, y in self.wheels])
        self.track = float(lat.max() - lat.min()) if lat.size else 0.0
        common = dict(speed_white=math.hypot(r * arw, cfg.wheel_speed_std / math.sqrt(cfg.wheel_rate_hz)),
                      lateral_white=cfg.nhc_std[0] / math.sqrt(cfg.wheel_rate_hz),
                      scale=cfg.wheel_radius_rel_std)
        self.gyro_noise = BridgeNoise(rate_white=arw, rate_bias=bias, per_metre=0.0, **common)
        tr = max(self.track, 1e-9)
        self.pair_noise = BridgeNoise(
            rate_white=math.sqrt(2.0) * r * arw / tr, rate_bias=math.sqrt(2.0) * r * bias / tr,
            per_metre=math.hypot(cfg.wheel_radius_rel_std, cfg.odometry_yaw_white_rel_std) / tr, **common)
        self.step = min([s.max_dt / cfg.imu_gap_factor for s, _ in self.wheels] or [0.01])

    def sources(self, a: float, b: float) -> tuple[list[tuple[_Stream, float]], _Stream | None, bool, float]:
        """The wheels and the gyro that report over ``[a, b]``, whether they give the yaw rate and the
        variance the gyro's own misalignment adds to the heading change [rad^2]. The yaw rate: a chassis
        gyro, else a spinning wheel IMU's (:func:`wheel_yaw_rate`), else wheels at two lateral places on a
        platform that does not skid-steer (their speed difference)."""
        wheels = [(s, y) for s, y in self.wheels if s.covers(a, b)]
        gyro = next((g for g in self.gyros if g.covers(a, b)), None)
        if gyro is not None:
            return wheels, gyro, True, 0.0
        for st, _ in wheels:
            t, f_s, w_s, axle = self.raw[st.imu_id]
            a0 = max(a - WHEEL_GYRO_LEAD_S, float(t[0]))
            if not st.covers(a0, b):
                continue
            i, j = int(np.searchsorted(t, a0)), int(np.searchsorted(t, b, side="right"))
            i, j = max(i - 1, 0), min(j + 1, t.size)
            yr = wheel_yaw_rate(t[i:j], f_s[i:j], w_s[i:j], axle)
            if yr is not None:
                return wheels, _Stream(st.imu_id, t[i:j], yr[0], st.max_dt), True, yr[1]
        lat = [y for _, y in wheels]
        pair = not self.skid and len(lat) >= 2 and max(lat) - min(lat) > 0.1 * self.track
        return wheels, None, pair, 0.0

    def rates(self, t: np.ndarray, wheels: list[tuple[_Stream, float]],
              gyro: _Stream | None) -> tuple[np.ndarray, np.ndarray, float]:
        """Vehicle-origin speed and yaw rate on ``t``, and the lateral place the speed refers to (0 for
        a wheel fit; the wheels' mean place with a gyro: its speed carries that lever of the rate error)."""
        V = np.stack([np.interp(t, s.t, s.value) for s, _ in wheels])
        y = np.array([y for _, y in wheels])
        if gyro is not None:
            w = np.interp(t, gyro.t, gyro.value)
            return (V + np.outer(y, w)).mean(axis=0), w, float(y.mean())
        A = np.column_stack([np.ones(y.size), -y])  # v_j = v_o - omega y_j
        sol = np.linalg.lstsq(A, V, rcond=None)[0]
        return sol[0], sol[1], 0.0

    def mean_yaw_rate(self, a: float, b: float) -> float | None:
        """The reporting sources' mean yaw rate over ``[a, b]`` (for the coast's nominal turn)."""
        if not b > a:
            return None
        wheels, gyro, turn, _ = self.sources(a, b)
        if not (wheels and turn):
            return None
        t = np.linspace(a, b, max(int(math.ceil((b - a) / self.step)) + 1, 2))
        return float(np.mean(self.rates(t, wheels, gyro)[1]))

    def open(self, ekf: ESEKF) -> bool:
        """The gap begins at the state's time: clone the vehicle origin and yaw if some source reports
        there (False: no bridge, coast as before)."""
        if is_open(ekf):
            ekf.drop_clone(CLONE_KEY)
        t = ekf.t
        if not self.sources(t - self.step, t + self.step)[0]:
            return False
        p, Hp = point_position(ekf.x, self.geom, _ORIGIN_V)
        yaw, J = vehicle_yaw_jacobian(ekf.x, self.geom)
        ekf.add_clone(CLONE_KEY, np.array([p[0], p[1], yaw]), -np.vstack([Hp[:2], J[None, :]]), {"t": t})
        return True

    def close(self, ekf: ESEKF) -> Measurement | None:
        """The relative-pose measurement of the open bridge up to the state's time (samples resumed), or
        None (no bridge open, or a source stopped reporting during the gap). The clone stays until
        :func:`drop_bridge` (after the update)."""
        if not is_open(ekf):
            return None
        col, c = ekf.clone_index(CLONE_KEY)
        a, b = float(c.data["t"]), ekf.t
        wheels, gyro, turn, var_gyro = self.sources(a, b)
        if not wheels or not b > a:
            return None
        t = np.linspace(a, b, max(int(math.ceil((b - a) / self.step)) + 1, 2))
        p, Hp = point_position(ekf.x, self.geom, _ORIGIN_V)
        yaw, J = vehicle_yaw_jacobian(ekf.x, self.geom)
        if not turn:
            return self._distance(ekf, t, wheels, col, c.value, p, Hp, yaw, J)
        v, w, y_ref = self.rates(t, wheels, gyro)
        path = odometry_path(t, v, w)
        R = odometry_covariance(t, v, path, y_ref, self.gyro_noise if gyro is not None else self.pair_noise)
        R[2, 2] += var_gyro
        psi_a = float(c.value[2])
        cs, sn = math.cos(psi_a), math.sin(psi_a)
        Rt = np.array([[cs, sn], [-sn, cs]])
        h_xy = Rt @ (p[:2] - c.value[:2])
        z = path[-1]
        y_psi = math.remainder(float(z[2]) - (yaw - psi_a), 2.0 * math.pi)
        H = np.zeros((3, ekf.dim))
        H[:2, : Hp.shape[1]] = Rt @ Hp[:2]
        H[2, : J.size] = J
        H[:2, col : col + 2] = Rt  # the clone's errors enter with the opposite sign (see ESEKF.add_clone)
        H[:2, col + 2] = (-h_xy[1], h_xy[0])
        H[2, col + 2] = 1.0
        h = np.array([h_xy[0], h_xy[1], float(z[2]) - y_psi])
        return Measurement("gap_bridge", z.copy(), h, H, R)

    def _distance(self, ekf: ESEKF, t: np.ndarray, wheels: list[tuple[_Stream, float]], col: int,
                  clone: np.ndarray, p: np.ndarray, Hp: np.ndarray, yaw: float, J: np.ndarray) -> Measurement:
        """Without a yaw rate: the distance the reporting wheels rolled, ``z = D = integral mean_j v_j``
        (negative reversing), against the vehicle origin's displacement along the filter's mean heading
        over the gap, made an arc with the filter's own heading change ``dpsi`` (a constant turn: the
        chord is the arc times ``sinc(dpsi / 2)``, along the mean heading ``psi_m``), minus what the
        wheels' lateral place ``y`` adds: ``h = (p_o(t_b) - p_a) . e(psi_m) / sinc(dpsi / 2) - y dpsi``.
        R: the white speed noise and the speed scale over ``D``, and the constant-turn assumption,
        ``D (dpsi^2 + var) / 24`` (the chord's relative shortfall at the filter's ``dpsi`` and its
        variance)."""
        v = np.stack([np.interp(t, s.t, s.value) for s, _ in wheels]).mean(axis=0)
        y_ref = float(np.mean([y for _, y in wheels]))
        D = float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t)))
        n = self.gyro_noise
        dpsi = math.remainder(yaw - float(clone[2]), 2.0 * math.pi)
        g = np.zeros(ekf.dim)  # the filter's dpsi = yaw - clone yaw: its H row
        g[: J.size] = J
        g[col + 2] = 1.0
        var_psi = float(g @ ekf.kf.P @ g)
        psi_m = float(clone[2]) + 0.5 * dpsi
        e = np.array([math.cos(psi_m), math.sin(psi_m)])
        d = p[:2] - clone[:2]
        q = float(d @ e)
        q_perp = float(d @ (-e[1], e[0]))  # d q / d psi_m
        x = 0.5 * dpsi
        if abs(x) > 1e-6:
            inv, dinv = x / math.sin(x), 0.5 * (math.sin(x) - x * math.cos(x)) / math.sin(x) ** 2
        else:
            inv, dinv = 1.0 + x * x / 6.0, x / 6.0
        Hq = np.zeros(ekf.dim)
        Hq[: Hp.shape[1]] = e @ Hp[:2] + 0.5 * q_perp * J
        Hq[col : col + 2] = e
        Hq[col + 2] = -0.5 * q_perp
        H = (inv * Hq + (q * dinv - y_ref) * g)[None, :]
        R = (n.speed_white**2 * float(t[-1] - t[0]) + (n.scale * D) ** 2
             + (abs(D) * (dpsi * dpsi + var_psi) / 24.0) ** 2)
        h = q * inv - y_ref * dpsi
        return Measurement("gap_bridge", np.array([D]), np.array([h]), H, np.array([[R]]))


def drop_bridge(ekf: ESEKF) -> None:
    """End the bridge (after its update, or when there is none)."""
    if is_open(ekf):
        ekf.drop_clone(CLONE_KEY)
