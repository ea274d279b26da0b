"""Heading increments against a cloned vehicle yaw: the wheel pair's odometry yaw and the chassis gyro.

One core (:class:`HeadingIncrement`) and two sources (issue 13, docs/filter.md "Odometry heading
increment" and "Chassis gyro heading increment"). Over an interval ``[t0, t1]`` a source integrates its
raw samples (trapezoid, through cumulative tables: an interval costs two interpolations per table) into a
heading change ``z``. The filter side is a stochastic clone (as the relative WMINet update): at ``t0``
the vehicle yaw is cloned (``ESEKF.add_clone``), at ``t1``

``h = yaw(t1) - yaw_clone + c L``  (innovation wrapped to (-pi, pi])

with ``c`` the source's own bias, an augmented state (``ESEKF.add_parameter``: a random constant with a
random walk), and ``L`` its lever over the interval. An interval that contains a gap in a stream (an
interval between samples longer than ``imu_gap_factor`` x its median) or reaches outside it gives no
measurement: nothing is bridged. The sources use raw data, never the state's gyro bias: the measurement
does not correlate with the mechanized IMU's bias estimate.

**Odometry yaw** (:class:`OdometryYaw`, kind ``odometry_yaw``). A left/right wheel pair rolling without
lateral slip turns the vehicle by

``dpsi = (D_R - D_L) / track``,  ``D_j = integral of r_j a_j . (w_j - b_j) dt``

(y left, ENU yaw counter-clockwise: a faster right wheel turns the vehicle left, ``dpsi > 0``), each wheel's
speed from its own IMU stream (spin about the axle times the radius, the rest bias removed as for the
other wheels' speed updates). ``L = D = (D_L + D_R) / 2``, the distance of the interval, and ``c = beta``
[rad/m] the pair's per-metre yaw bias (the left/right effective radius mismatch ``eps`` gives
``beta = eps / track``; 0.05-0.14 deg/m on the WID trials; key :data:`BIAS_KEY`, prior
``sigma = wheel_radius_rel_std / track``, regained by its walk in ``odometry_yaw_bias_time_s``). As white
noise in R it would cost the update most of its weight (0.5 % of 7 m over 1.45 m is 1.4 deg per second).
R (per interval ``T``, distance ``D``, radius ``r``):
- spin noise of both wheel gyros integrated: ``2 (r gyro_arw)^2 T / track^2``;
- residual rest bias of each wheel gyro over the interval: ``2 (r rest_gyro_bias_std T)^2 / track^2``;
- the part of the radius mismatch that is not constant (load transfer in turns, road camber):
  ``(odometry_yaw_white_rel_std D / track)^2``.

**Chassis gyro** (:class:`ChassisYaw`, kind ``chassis_yaw``). A body-fixed gyro turns with the vehicle:

``dpsi = integral of up_s . (w_s - b_s) dt``

``up_s`` the sensor's vertical from its own rest window at the start (the direction of the mean specific
force over the filter's rest window; the platform's nominal ``C_mount`` may be off by the mounting tilt,
6 deg on WID, and the rest vector does not need it), ``b_s`` the mean rate over that window (with
``gyro_bias_from_rest``, else 0). ``L = T`` and ``c = b`` [rad/s], the residual bias about ``up_s``.
The residual is a *state*, not white R: it is one constant for the drive (the DOT's bias instability,
10 deg/h, is far below the 0.1 deg/s the rest-window residual is declared with), so as white noise per
interval the filter would believe ``N`` intervals average it down by ``sqrt(N)`` while it really adds
up ``N`` times; as a state the GNSS-aided heading calibrates it. Prior sigma ``rest_gyro_bias_std``
(the same declared figure as the mechanized gyro's bias after rest alignment;
``InitialUncertainty.gyro_bias_std`` without the rest estimate), random walk
``chassis_noise.gyro_bias_rw`` (the datasheet's bias instability). R:
- white noise: ``chassis_noise.gyro_arw^2 T``;
- scale factor and axis misalignment (``chassis_noise.gyro_scale_sigma``, constant but of the sign of the
  turn, so it averages over a drive's left and right turns; white here): ``(s dpsi)^2``;
- the fixed up vector: the body pitches and rolls against its rest attitude by up to ``theta``
  (``chassis_tilt_rad``: road grade, roll in turns, pitch in braking). With ``up(t) = up_s + delta``,
  ``|delta| <= theta``, the rate error is ``w . delta``: the tilt rates ``w_perp`` (the rate across
  ``up_s``) times ``theta``, plus the turn's own ``(1 - cos theta) ~ theta^2 / 2``; the Euler yaw rate
  differs from the rate about the vertical by the same ``w_perp theta`` order. So
  ``sigma = theta integral |w_perp| dt + theta^2 |dpsi| / 2``, ``integral |w_perp|`` from the same samples
  (a second cumulative table).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from filters.config import TrackerConfig
from filters.esekf import ESEKF
from filters.history import Event
from filters.measurements import AxleTilt, ImuGeometry, Measurement, vehicle_yaw_jacobian
from filters.small import dcm1, skew1
from filters.state import PHI, ImuNoise
from recordings.model import Platform, Recording

CLONE_KEY = "odo_yaw"  # the cloned heading at the odometry interval's start
BIAS_KEY = "odo_beta"  # the per-metre yaw bias of the pair [rad/m]
CHASSIS_CLONE_KEY = "chassis_yaw"  # the cloned heading at the chassis interval's start
CHASSIS_BIAS_KEY = "chassis_bg"  # the chassis gyro's residual bias about its up vector [rad/s]
AXLE_KEYS = ("axle_tilt_1", "axle_tilt_2")  # the mechanized wheel IMU's axle tilt, two components [rad]
MIN_REST_SAMPLES = 10  # a chassis IMU's up vector and bias need this many samples in the rest window


def rest_spin_speed(t: np.ndarray, w_s: np.ndarray, axle_s: np.ndarray, radius: float, t0: float,
                    align_s: float, from_rest: bool) -> np.ndarray:
    """A wheel's speed per sample ``r a . (w - b_rest)`` [m/s]; ``b_rest``: the mean axle rate over the
    rest window ``[t0, t0 + align_s]`` (when ``from_rest``; 0 otherwise or without samples there)."""
    spin = np.asarray(w_s, dtype=float) @ axle_s
    rest = (t >= t0) & (t <= t0 + align_s)
    b = float(spin[rest].mean()) if from_rest and rest.any() else 0.0
    return radius * (spin - b)


def default_pair(platform: Platform, recording_imus: set[str] | dict) -> tuple[str, str] | None:
    """The rear hub IMUs ``(RL, RR)`` when the platform steers with other wheels (a car: its rear wheels
    roll along the vehicle's heading) and both have a stream; ``None`` otherwise. A skid-steer platform
    (no steered wheel) scrubs its wheels sideways in a turn: its speed difference over the track is not
    its yaw rate (the effective track is larger and load dependent), so it gets no default pair."""
    if not any(w.steered for w in platform.wheels):
        return None
    pos = {w.position: w for w in platform.wheels}
    if not all(p in pos and not pos[p].steered for p in ("RL", "RR")):
        return None
    ids = []
    for p in ("RL", "RR"):
        hub = [s.id for s in platform.imus if s.role == "wheel" and s.wheel == p and s.id == p]
        if not hub or hub[0] not in recording_imus:
            return None
        ids.append(hub[0])
    return ids[0], ids[1]


def axle_tilt(ekf: ESEKF, geom: ImuGeometry) -> AxleTilt | None:
    """The axle tilt states (:data:`AXLE_KEYS`) of the filter as the measurement models take them, None
    when the filter has none (e.g. before the first heading interval, after a reset, or with
    ``axle_misalignment_rad`` 0)."""
    cols, eps = [], []
    for c_key in AXLE_KEYS:
        try:
            col, c = ekf.clone_index(c_key)
        except KeyError:
            return None
        cols.append(col)
        eps.append(float(c.value[0]))
    return AxleTilt(geom.tilt_basis, np.array(eps), np.array(cols, dtype=np.int64), ekf.dim)


def axle_yaw_lever(q_nb: np.ndarray, axle_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``g = a_b x (C_nb^T e_z)``: a true axle ``a_b + eps`` turns the vehicle yaw derived from the nominal
    axle ``a_b`` by ``eps . g`` (module doc); and ``dg / dpsi`` (3, 3) for the attitude error ``psi``
    (injection ``C_nb <- Exp(-psi) C_nb``: ``d(C_nb^T e_z) = -C_nb^T [e_z x] psi``)."""
    a = axle_b / np.linalg.norm(axle_b)
    C = dcm1(q_nb)
    return np.cross(a, C[2, :]), -skew1(a) @ C.T @ skew1(np.array([0.0, 0.0, 1.0]))


def rest_up_and_bias(t: np.ndarray, f_s: np.ndarray, w_s: np.ndarray, t0: float, align_s: float,
                     from_rest: bool) -> tuple[np.ndarray, np.ndarray] | None:
    """A body IMU's vertical ``up_s`` (the direction of its mean specific force) and gyro bias ``b_s`` (its
    mean rate when ``from_rest``, else 0) over the rest window ``[t0, t0 + align_s]``; None with fewer than
    :data:`MIN_REST_SAMPLES` there."""
    rest = (t >= t0) & (t <= t0 + align_s)
    if rest.sum() < MIN_REST_SAMPLES:
        return None
    f = np.asarray(f_s, dtype=float)[rest].mean(axis=0)
    b = np.asarray(w_s, dtype=float)[rest].mean(axis=0) if from_rest else np.zeros(3)
    return f / np.linalg.norm(f), b


def chassis_imu(recording: Recording, cfg: TrackerConfig, geom: ImuGeometry) -> str | None:
    """The chassis IMU of the chassis heading increment, or None when it is off (``cfg.chassis_yaw``; None:
    on where the recording has a chassis IMU stream that is not the mechanized one, with a wheel IMU
    mechanized; the first such IMU of the platform)."""
    if cfg.chassis_yaw is False:
        return None
    ids = [s.id for s in recording.platform.imus if s.role == "chassis" and s.id in recording.imus
           and s.id != cfg.imu_id]
    if geom.role != "wheel" or not ids:
        if cfg.chassis_yaw:
            raise ValueError(f"chassis_yaw needs a wheel-mounted filter IMU and a chassis IMU stream besides "
                             f"it (recording {recording.name!r} has {sorted(recording.imus)})")
        return None
    return ids[0]


@dataclass(frozen=True)
class _Cumulative:
    """One per-sample rate's cumulative integral ``S`` and gap count ``G`` at each sample. The integral
    follows what a sample means (``TrackerConfig.imu_samples``, :mod:`filters.mechanization`): an
    ``"increment"`` sample ``k`` is the mean rate over ``(t_{k-1}, t_k]`` (a step; ``S`` between two
    samples is then exactly linear), a ``"rate"`` sample the value at ``t_k`` (trapezoid). Integrating
    increments by the trapezoid would delay the integral by half a sample: ``dt / 2`` times the change of
    the rate over the interval, 0.14 deg for a 34 deg/s change at 120 Hz."""

    t: np.ndarray
    S: np.ndarray
    G: np.ndarray

    @classmethod
    def from_rate(cls, t: np.ndarray, v: np.ndarray, gap_factor: float, samples: str) -> _Cumulative:
        dt = np.diff(t)
        gap = dt > gap_factor * float(np.median(dt)) if dt.size else np.zeros(0, dtype=bool)
        mean = v[1:] if samples == "increment" else 0.5 * (v[1:] + v[:-1])
        step = np.where(gap, 0.0, mean * dt)
        return cls(t, np.concatenate([[0.0], np.cumsum(step)]),
                   np.concatenate([[0], np.cumsum(gap)]).astype(np.int64))

    def integral(self, a: float, b: float) -> float | None:
        """The integral over ``[a, b]``; None across a gap or outside the samples."""
        t = self.t
        if t.size < 2 or a < t[0] or b > t[-1]:
            return None
        ia = int(np.searchsorted(t, a, side="right")) - 1
        ib = int(np.searchsorted(t, b, side="left"))
        if self.G[ib] != self.G[ia]:
            return None
        return float(np.interp(b, t, self.S) - np.interp(a, t, self.S))


def _finite(t: np.ndarray, *xs: np.ndarray) -> tuple[np.ndarray, ...]:
    """The samples whose time and values are finite (a dropped sample is an interval the gap test sees)."""
    good = np.isfinite(t)
    for x in xs:
        good &= np.isfinite(x).all(axis=1)
    return (t[good], *(x[good] for x in xs))


class HeadingIncrement:
    """The core of a heading-increment update (see the module doc): the clone at the interval start, the
    source's bias state, the measurement at the end. A source sets the keys, ``kind``, ``bias_var0`` (the
    bias prior's variance), ``bias_q`` (its random walk per second) and implements :meth:`measure`.

    Its state lives in the filter: the clone (``data["t"]``: the interval start) and the bias state. So
    snapshots of the ESEKF carry an open interval, and a reset (which drops clones) ends it; the bias is
    then re-added with its prior.
    """

    kind: str
    clone_key: str
    bias_key: str
    geom: ImuGeometry
    bias_var0: float
    bias_q: float
    axle_std: float = 0.0  # prior sigma of each axle-tilt component (0: no axle states) [rad]

    def measure(self, a: float, b: float) -> tuple[float, float, float] | None:
        """``(z, L, R)`` over ``[a, b]``: the heading change, the bias lever, the variance; None: no data."""
        raise NotImplementedError

    def open(self, ekf: ESEKF) -> None:
        """Start an interval at the state's time: clone the vehicle yaw (and add the bias state and the
        axle-tilt states once)."""
        keys = {c.key for c in ekf.clones}
        if self.bias_key not in keys:
            ekf.add_parameter(self.bias_key, 0.0, self.bias_var0)
        if self.axle_std > 0.0:
            for k in AXLE_KEYS:
                if k not in keys:
                    ekf.add_parameter(k, 0.0, self.axle_std**2)
        if self.clone_key in keys:
            ekf.drop_clone(self.clone_key)
        yaw, J = vehicle_yaw_jacobian(ekf.x, self.geom)
        ekf.add_clone(self.clone_key, np.array([yaw]), -J[None, :],
                      {"t": ekf.t, "g": axle_yaw_lever(ekf.x.q_nb, self.geom.axle_b)[0]})

    def close(self, ekf: ESEKF) -> Measurement | None:
        """The measurement of the open interval ending at the state's time (None: no interval open, or
        no data over it); the clone is dropped by :meth:`open` of the next interval (or a reset). The bias
        state's random walk over the interval is added first."""
        if not any(c.key == self.clone_key for c in ekf.clones):
            return None
        col_c, c = ekf.clone_index(self.clone_key)
        t0 = float(c.data["t"])
        T = ekf.t - t0
        got = self.measure(t0, ekf.t) if T > 0 else None
        if got is None:
            return None
        col_b, cb = ekf.clone_index(self.bias_key)
        ekf.inflate(col_b, self.bias_q * T)
        z, L, var = got
        yaw, J = vehicle_yaw_jacobian(ekf.x, self.geom)
        pred = yaw - float(c.value[0]) + float(cb.value[0]) * L
        H = np.zeros((1, ekf.dim))
        H[0, : J.size] = J
        H[0, col_c] = 1.0
        H[0, col_b] = -L
        if self.axle_std > 0.0 and any(k.key == AXLE_KEYS[0] for k in ekf.clones):
            g1, dg1 = axle_yaw_lever(ekf.x.q_nb, self.geom.axle_b)
            dg = g1 - c.data["g"]  # the clone's g is a number (its attitude error: second order)
            for k, e in zip(AXLE_KEYS, self.geom.tilt_basis, strict=True):
                col_a, ca = ekf.clone_index(k)
                eps = float(ca.value[0])
                pred -= eps * float(e @ dg)
                H[0, col_a] = float(e @ dg)
                H[0, PHI] -= eps * (e @ dg1)
        y = math.remainder(z - pred, 2.0 * math.pi)
        return Measurement(self.kind, np.array([z]), np.array([z - y]), H, np.array([[var]]))


class OdometryYaw(HeadingIncrement):
    """The heading increment of one left/right wheel pair (module doc)."""

    kind, clone_key, bias_key = "odometry_yaw", CLONE_KEY, BIAS_KEY

    def __init__(self, recording: Recording, geom: ImuGeometry, pair: tuple[str, str], *, t_rest: float,
                 align_s: float, from_rest: bool, gap_factor: float, gyro_arw: float, rest_bias_std: float,
                 radius_rel_std: float, white_rel_std: float, bias_time_s: float,
                 samples: str = "increment") -> None:
        plat = recording.platform
        specs = [plat.imu(i) for i in pair]
        if any(s.role != "wheel" or s.wheel is None for s in specs):
            raise ValueError(f"odometry_yaw_imus {pair!r}: both must be wheel IMUs")
        missing = [i for i in pair if i not in recording.imus]
        if missing:
            raise ValueError(f"odometry_yaw_imus: recording {recording.name!r} has no IMU stream {missing}")
        wl, wr = (plat.wheel(s.wheel) for s in specs)
        track = float(wl.center_v[1] - wr.center_v[1])
        if not track > 0:
            raise ValueError(f"odometry_yaw_imus {pair!r}: the first must be the left wheel, the second the "
                             f"right (y left: {wl.position} y {wl.center_v[1]:.3f}, {wr.position} "
                             f"y {wr.center_v[1]:.3f})")
        self.geom, self.pair, self.track = geom, pair, track
        wheels = []
        for s, w in zip(specs, (wl, wr), strict=True):
            st = recording.imus[s.id]
            t = np.asarray(st.t, dtype=float)
            axle_s = np.asarray(s.C_mount, dtype=float).T @ np.array([0.0, 1.0, 0.0])
            v = rest_spin_speed(t, st.w_s, axle_s, float(w.radius), t_rest, align_s, from_rest)
            wheels.append(_Cumulative.from_rate(t, v, gap_factor, samples))
        self._left, self._right = wheels
        r = 0.5 * (float(wl.radius) + float(wr.radius))
        self._var_t = 2.0 * (r * gyro_arw) ** 2 / track**2  # per second of interval
        self._var_t2 = 2.0 * (r * rest_bias_std) ** 2 / track**2  # per second^2
        self._var_d2 = (white_rel_std / track) ** 2  # per metre^2
        self.bias_var0 = (radius_rel_std / track) ** 2
        self.bias_q = self.bias_var0 / bias_time_s  # its random walk, per second [rad^2/m^2/s]

    @classmethod
    def from_config(cls, recording: Recording, cfg: TrackerConfig, geom: ImuGeometry, pair: tuple[str, str],
                    t_rest: float) -> OdometryYaw:
        return cls(recording, geom, pair, t_rest=t_rest, align_s=cfg.align_s,
                   from_rest=cfg.gyro_bias_from_rest, gap_factor=cfg.imu_gap_factor,
                   gyro_arw=cfg.noise.gyro_arw, rest_bias_std=cfg.rest_gyro_bias_std,
                   radius_rel_std=cfg.wheel_radius_rel_std, white_rel_std=cfg.odometry_yaw_white_rel_std,
                   bias_time_s=cfg.odometry_yaw_bias_time_s, samples=cfg.imu_samples)

    def increment(self, a: float, b: float) -> tuple[float, float] | None:
        """``(dpsi_odo, D)`` over ``[a, b]``, or None (a gap or outside either stream)."""
        dl, dr = self._left.integral(a, b), self._right.integral(a, b)
        if dl is None or dr is None:
            return None
        return (dr - dl) / self.track, 0.5 * (dl + dr)

    def variance(self, T: float, D: float) -> float:
        return self._var_t * T + self._var_t2 * T * T + self._var_d2 * D * D

    def measure(self, a: float, b: float) -> tuple[float, float, float] | None:
        inc = self.increment(a, b)
        return None if inc is None else (inc[0], inc[1], self.variance(b - a, inc[1]))


class ChassisYaw(HeadingIncrement):
    """The heading increment of a chassis (body-fixed) gyro (module doc). ``ValueError`` when the stream
    has fewer than :data:`MIN_REST_SAMPLES` in the rest window (no up vector)."""

    kind, clone_key, bias_key = "chassis_yaw", CHASSIS_CLONE_KEY, CHASSIS_BIAS_KEY

    def __init__(self, recording: Recording, geom: ImuGeometry, imu_id: str, *, t_rest: float,
                 align_s: float, from_rest: bool, gap_factor: float, noise: ImuNoise, bias_std: float,
                 tilt_rad: float, samples: str = "increment") -> None:
        spec = recording.platform.imu(imu_id)
        if spec.role != "chassis" or imu_id not in recording.imus:
            raise ValueError(f"chassis_yaw: {imu_id!r} is not a chassis IMU stream of {recording.name!r}")
        st = recording.imus[imu_id]
        t, f_s, w_s = _finite(*(np.asarray(a, dtype=float) for a in (st.t, st.f_s, st.w_s)))
        rest = rest_up_and_bias(t, f_s, w_s, t_rest, align_s, from_rest)
        if rest is None:
            raise ValueError(f"chassis_yaw: IMU {imu_id!r} has fewer than {MIN_REST_SAMPLES} samples in the "
                             f"rest window [{t_rest:.3f}, {t_rest + align_s:.3f}] s (no up vector)")
        self.geom, self.imu_id = geom, imu_id
        self.up_s, self.b_s = rest
        w = w_s - self.b_s
        rate = w @ self.up_s
        perp = np.linalg.norm(w - np.outer(rate, self.up_s), axis=1)
        self._rate = _Cumulative.from_rate(t, rate, gap_factor, samples)
        self._perp = _Cumulative.from_rate(t, perp, gap_factor, samples)
        self._arw2, self._scale, self._tilt = noise.gyro_arw**2, noise.gyro_scale_sigma, tilt_rad
        self.bias_var0 = bias_std**2
        self.bias_q = noise.gyro_bias_rw**2

    @classmethod
    def from_config(cls, recording: Recording, cfg: TrackerConfig, geom: ImuGeometry, imu_id: str,
                    t_rest: float) -> ChassisYaw:
        bias_std = cfg.rest_gyro_bias_std if cfg.gyro_bias_from_rest else cfg.init.gyro_bias_std
        return cls(recording, geom, imu_id, t_rest=t_rest, align_s=cfg.align_s,
                   from_rest=cfg.gyro_bias_from_rest, gap_factor=cfg.imu_gap_factor, noise=cfg.chassis_noise,
                   bias_std=bias_std, tilt_rad=cfg.chassis_tilt_rad, samples=cfg.imu_samples)

    def variance(self, T: float, dpsi: float, tilt_turn: float) -> float:
        """R of an increment ``dpsi`` over ``T`` during which the rate across ``up_s`` integrates to
        ``tilt_turn`` [rad]."""
        th = self._tilt
        return self._arw2 * T + (self._scale * dpsi) ** 2 + (th * tilt_turn + 0.5 * th * th * abs(dpsi)) ** 2

    def measure(self, a: float, b: float) -> tuple[float, float, float] | None:
        dpsi, turn = self._rate.integral(a, b), self._perp.integral(a, b)
        if dpsi is None or turn is None:
            return None
        return dpsi, b - a, self.variance(b - a, dpsi, turn)


def end_intervals(ekf: ESEKF) -> None:
    """Drop the open intervals' clones (e.g. when an IMU gap is bridged with the same streams): the next
    interval starts at its source's next tick."""
    for key in (CLONE_KEY, CHASSIS_CLONE_KEY):
        if any(c.key == key for c in ekf.clones):
            ekf.drop_clone(key)


def heading_increments(recording: Recording, cfg: TrackerConfig, geom: ImuGeometry,
                       pair: tuple[str, str] | None, chassis: str | None, t_rest: float,
                       events: list[Event]) -> tuple[tuple[HeadingIncrement, int], ...]:
    """The Tracker's heading-increment sources and the wheel epochs per interval of each: the odometry
    pair (``pair``), the chassis gyro (``chassis``). A chassis IMU without rest samples is left out with a
    warning when ``chassis_yaw`` is None (``ValueError`` when it is True)."""
    out: list[tuple[HeadingIncrement, int]] = []
    if pair is not None:
        out.append((OdometryYaw.from_config(recording, cfg, geom, pair, t_rest),
                    round(cfg.odometry_yaw_interval_s * cfg.wheel_rate_hz)))
    if chassis is not None:
        try:
            src = ChassisYaw.from_config(recording, cfg, geom, chassis, t_rest)
        except ValueError as e:
            if cfg.chassis_yaw:
                raise
            events.append(Event(t_rest, f"{e}: chassis_yaw off", "WARN"))
        else:
            out.append((src, round(cfg.chassis_yaw_interval_s * cfg.wheel_rate_hz)))
    for src, _ in out:  # the spinning IMU's axle tilt in its derived vehicle yaw (module doc)
        src.axle_std = cfg.axle_misalignment_rad if geom.role == "wheel" else 0.0
    return tuple(out)
