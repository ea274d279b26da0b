"""Simulator: a wheeled vehicle with wheel-mounted and chassis IMUs and a GNSS receiver.

``simulate(SimConfig(...)) -> Recording``; deterministic per seed; pure (no I/O).

Kinematics (planar, level ground, Earth rate neglected as in :mod:`recordings.conventions`)
---------------------------------------------------------------------------------------------
The vehicle origin follows forward speed ``u(t)`` and yaw rate ``r(t)`` from
:mod:`recordings.trajectories` with no lateral velocity. Heading, position and wheel angles are
integrated on a uniform fine grid (>= 1 kHz, a multiple of every IMU and truth rate, so all sample
instants are grid points); the trapezoid rule's global error there is ``h^2/12`` times the change of
the derivative: ~1e-7 m / rad, far below anything measured.

- ``kinematics="skid"`` (skid-steer, default): wheels keep their axle direction; wheel-centre velocity
  in the vehicle frame is ``(u - r y_w, r x_w)``. The lateral part ``r x_w`` is the physical skid of a
  skid-steer wheel and is kept. The truth stays this rigid body; only the spins differ from rolling.
  With :class:`SkidSlipModel` (default; not with ``ideal``) the spin follows the ICR kinematics of
  skid steering (Mandow et al. 2007): ``theta_dot = (1 + slip + k_a du/dt) (u - r y_ICR) / radius``,
  ``y_ICR = chi y_w`` (the side's instantaneous centre of rotation lies ``chi`` >= 1 times farther out
  than the wheel), ``k_a du/dt`` the longitudinal slip under acceleration. Without it (``skid_slip=None``
  or ``ideal``) ``theta_dot = (1 + slip) (u - r y_w) / radius``: exact rolling.
- ``kinematics="ackermann"``: every wheel steers to align with its own velocity
  (``delta = atan2(r x_w, u - r y_w)``, held at standstill; for the car's rear-axle origin only the
  front wheels steer), so
  ``theta_dot = (1 + slip) |v_wheel| / radius``, and the steering rate adds to the wheel's angular rate.

A wheel IMU's attitude is ``C_ns = C_nv Rz(delta) C_aw(theta) C_ws``, its position the wheel centre
plus ``C_nw @ lever_arm``, its velocity the wheel-centre velocity plus ``w_w x (C_nw lever_arm)``
(centripetal and tangential terms follow exactly). ``C_ws`` includes a random mounting misalignment.

What an IMU sample is
---------------------
Sample ``k`` at ``t_k`` describes the interval ``(t_{k-1}, t_k]`` (``t_k = t0 + k / rate``, k >= 1):

- gyro ``w_k = Log(C_ns(t_{k-1})^T C_ns(t_k)) / dt``: the exact attitude increment as a rotation vector
  per second (coning included: do NOT add coning corrections);
- accelerometer ``f_k = C_mn (v_n(t_k) - v_n(t_{k-1}) - g_n dt) / dt``: the exact velocity increment
  minus gravity, resolved in the interval's mid-attitude frame ``C_nm = C_ns(t_{k-1}) Exp(w_k dt / 2)``
  (rotation and sculling included).

So the mechanization ``q_k = q_{k-1} Exp(w_k dt)``, ``v_k = v_{k-1} + C_ns(k-1) Exp(w_k dt/2) f_k dt +
g_n dt``, ``p_k = p_{k-1} + (v_{k-1} + v_k) dt / 2`` reproduces the true sensor attitude and velocity
exactly at the sample instants and the position to ~1e-5 m over minutes (tested). Both are within
O((w dt)^2) (< 0.5 % at 30 rad/s spin and 120 Hz) of the plain interval averages of rate and specific
force, so consumers that treat samples as averages are fine too.

``SimConfig(imu_samples="instantaneous")`` instead gives the instantaneous rate and specific force at
``t_k`` (``C_sn w_n`` and ``C_sn (a_n - g_n)``, ``a_n`` by a 4th-order central difference of the exact
velocity on the fine grid), like a sampled rate sensor; integrate those with coning/sculling-aware
("rate") mechanizations.

Sensor errors: :mod:`recordings.sim_errors` (:class:`~recordings.sim_errors.ImuErrorModel`, applied to
the ideal samples); wheel slip: :mod:`recordings.sim_slip`.
"""

from __future__ import annotations

import logging
import math
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Literal

import numpy as np

from recordings.conventions import (
    G0,
    dcm_to_quat,
    gravity_n,
    quat_to_rotvec,
    rotvec_to_dcm,
    wheel_dcm,
    wrap_angle,
)
from recordings.gnss_model import GNSS_PAPER_LIKE, GnssErrorModel, apply_gnss_model
from recordings.model import (
    GeodeticOrigin,
    GroundTruth,
    ImuSpec,
    ImuStream,
    Platform,
    Provenance,
    Recording,
    to_jsonable,
)
from recordings.platforms import rosbot_xl
from recordings.sim_errors import ImuErrorModel, apply_imu_errors, dot_class, ideal_imu
from recordings.sim_slip import SkidSlipModel, SlipModel, wheel_slip_ratio
from recordings.trajectories import Segment, TrajectorySpec, periodic_mix, single

log = logging.getLogger(__name__)

DEFAULT_ORIGIN = GeodeticOrigin(lat_deg=32.7614, lon_deg=35.0195, h_m=150.0)
"""ENU origin of simulated recordings (University of Haifa area, like the WID trials)."""

MIN_FINE_RATE_HZ = 1000.0
PAD = 2  # fine-grid steps simulated beyond each end of the recording
MAX_FINE_RATE_HZ = 50000.0


def _default_trajectory() -> TrajectorySpec:
    return single("weave", speed=0.8, amplitude=0.5, period=6.0)


@dataclass(frozen=True)
class SimConfig:
    """Everything a simulation depends on. Validated at construction (``ValueError``).

    imu_errors: one model for every IMU, or a mapping IMU id -> model (missing ids get ``dot_class()``).
    ideal:      noiseless IMUs (no errors, exact mounting) regardless of ``imu_errors``.
    imu_ids:    which of the platform's IMUs to simulate (None = all).
    gnss:       GNSS error model, or None for no GNSS stream.
    imu_samples: "increment" (default, exact strapdown increments per second) or "instantaneous"
                (values at the sample instant); see the module docstring.
    skid_slip:  skid-steer slip of the wheel spins (:class:`SkidSlipModel`, default on); used only with
                ``kinematics="skid"`` and not when ``ideal``; None = exact rolling.
    """

    platform: Platform = field(default_factory=rosbot_xl)
    trajectory: TrajectorySpec = field(default_factory=_default_trajectory)
    duration: float = 60.0
    seed: int = 0
    imu_errors: ImuErrorModel | Mapping[str, ImuErrorModel] = field(default_factory=dot_class)
    ideal: bool = False
    imu_ids: tuple[str, ...] | None = None
    gnss: GnssErrorModel | None = GNSS_PAPER_LIKE
    truth_rate_hz: float = 120.0
    slip: SlipModel = field(default_factory=SlipModel)
    skid_slip: SkidSlipModel | None = field(default_factory=SkidSlipModel)
    kinematics: Literal["skid", "ackermann"] = "skid"
    origin: GeodeticOrigin = DEFAULT_ORIGIN
    p0_n: tuple[float, float] = (0.0, 0.0)
    t0: float = 0.0
    random_wheel_angles: bool = True
    imu_samples: Literal["increment", "instantaneous"] = "increment"
    name: str = ""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration) and self.duration > 0.0):
            raise ValueError(f"SimConfig.duration must be > 0 [s], got {self.duration!r}")
        if not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"SimConfig.seed must be a non-negative integer, got {self.seed!r}")
        if not (math.isfinite(self.truth_rate_hz) and self.truth_rate_hz >= 100.0):
            raise ValueError(f"SimConfig.truth_rate_hz must be >= 100 Hz, got {self.truth_rate_hz!r}")
        if self.kinematics not in ("skid", "ackermann"):
            raise ValueError(f"SimConfig.kinematics must be 'skid' or 'ackermann', got {self.kinematics!r}")
        if self.imu_samples not in ("increment", "instantaneous"):
            raise ValueError(
                f"SimConfig.imu_samples must be 'increment' or 'instantaneous', got {self.imu_samples!r}"
            )
        if not math.isfinite(self.t0):
            raise ValueError("SimConfig.t0 must be finite")
        if self.skid_slip is not None and not isinstance(self.skid_slip, SkidSlipModel):
            raise ValueError(f"SimConfig.skid_slip must be a SkidSlipModel or None, got {self.skid_slip!r}")
        known = [s.id for s in self.platform.imus]
        if self.imu_ids is not None:
            object.__setattr__(self, "imu_ids", tuple(self.imu_ids))
            bad = [i for i in self.imu_ids if i not in known]
            if bad or not self.imu_ids:
                raise ValueError(
                    f"SimConfig.imu_ids {bad or '()'} not in platform {self.platform.name!r} {known}"
                )
        if isinstance(self.imu_errors, Mapping):
            bad = [i for i in self.imu_errors if i not in known]
            if bad:
                raise ValueError(f"SimConfig.imu_errors names unknown IMUs {bad}; platform has {known}")
        elif not isinstance(self.imu_errors, ImuErrorModel):
            raise ValueError("SimConfig.imu_errors must be an ImuErrorModel or a mapping id -> ImuErrorModel")
        self.trajectory.durations(self.duration)  # raises if the segments do not fit
        fine_rate(self._rates())  # raises on incommensurate rates

    def _rates(self) -> list[float]:
        return [s.rate_hz for s in self.selected_imus()] + [self.truth_rate_hz]

    def selected_imus(self) -> list[ImuSpec]:
        ids = self.imu_ids
        return [s for s in self.platform.imus if ids is None or s.id in ids]

    def active_skid_slip(self) -> SkidSlipModel | None:
        """The skid-steer slip actually simulated: ``skid_slip`` for skid kinematics, else None."""
        if self.ideal or self.kinematics != "skid":
            return None
        return self.skid_slip

    def error_model(self, imu_id: str) -> ImuErrorModel:
        if self.ideal:
            return ideal_imu()
        if isinstance(self.imu_errors, Mapping):
            return self.imu_errors.get(imu_id, dot_class())
        return self.imu_errors


def fine_rate(rates: list[float]) -> int:
    """Integration grid rate: the least common multiple of the (integer) rates, times k, >= 1 kHz."""
    ints = []
    for r in rates:
        ri = int(round(r))
        if abs(r - ri) > 1e-9 or ri <= 0:
            raise ValueError(f"simulated rates must be whole numbers of Hz, got {r!r}")
        ints.append(ri)
    base = math.lcm(*ints)
    f = base * max(1, math.ceil(MIN_FINE_RATE_HZ / base))
    if f > MAX_FINE_RATE_HZ:
        raise ValueError(
            f"rates {ints} need an integration grid of {f} Hz (> {MAX_FINE_RATE_HZ:.0f}); "
            "use commensurate rates"
        )
    return f


def _rng(seed: int, key: str) -> np.random.Generator:
    """Independent stream per (seed, purpose): adding an IMU does not change the others' noise."""
    return np.random.default_rng([int(seed), zlib.crc32(key.encode())])


def _cumtrapz(y: np.ndarray, h: float) -> np.ndarray:
    out = np.empty_like(y)
    out[0] = 0.0
    np.cumsum(0.5 * h * (y[1:] + y[:-1]), axis=0, out=out[1:])
    return out


def _hold_undefined(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Hold the last valid value over invalid stretches (the first valid one before it; 0 if none).

    Used for steering angles at standstill, where the wheel keeps its last direction.
    """
    if not np.any(valid):
        return np.zeros_like(x)
    idx = np.where(valid, np.arange(x.size), 0)
    np.maximum.accumulate(idx, out=idx)
    idx[: int(np.argmax(valid))] = int(np.argmax(valid))
    return x[idx]


def _rz(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    out[..., 2, 2] = 1.0
    return out


def _mv(C: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", C, x)


def _cross_z(r: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``(r e_z) x x`` for scalar rates r (N,) and vectors x (N, 3)."""
    return np.stack([-r * x[:, 1], r * x[:, 0], np.zeros_like(r)], axis=-1)


@dataclass
class SensorTruth:
    """True pose of one IMU at its nominal sample instants ``t`` (t[0] = t0, then every sample)."""

    t: np.ndarray  # (N+1,)
    p_n: np.ndarray  # (N+1, 3)
    v_n: np.ndarray  # (N+1, 3)
    C_ns: np.ndarray  # (N+1, 3, 3)
    C_mount_true: np.ndarray  # (3, 3) the misaligned mounting actually simulated


@dataclass
class WheelTruth:
    """True state of one wheel on the truth grid."""

    t: np.ndarray
    theta: np.ndarray  # wheel angle about +y [rad]
    theta_dot: np.ndarray  # spin rate [rad/s]
    steer: np.ndarray  # steering angle delta [rad] (0 for skid-steer)
    p_n: np.ndarray  # wheel-centre position (N, 3)
    v_n: np.ndarray  # wheel-centre velocity (N, 3)


@dataclass
class SimTruth:
    """Detailed truth beyond the Recording (for tests and dataset targets)."""

    sensors: dict[str, SensorTruth]
    wheels: dict[str, WheelTruth]
    fine_rate_hz: int


def _ideal_samples(C_ns: np.ndarray, v_n: np.ndarray, dt: float, g: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact increment samples (see module doc) from attitudes and velocities at N+1 instants."""
    C_prev, C_next = C_ns[:-1], C_ns[1:]
    C_rel = np.einsum("nji,njk->nik", C_prev, C_next)
    dtheta = quat_to_rotvec(dcm_to_quat(C_rel))
    C_nm = C_prev @ rotvec_to_dcm(0.5 * dtheta)
    dv = v_n[1:] - v_n[:-1] - gravity_n(g) * dt
    f_s = np.einsum("nji,nj->ni", C_nm, dv) / dt
    return dtheta / dt, f_s


def simulate_with_truth(config: SimConfig) -> tuple[Recording, SimTruth]:
    """Run the simulation; return the Recording and the detailed truth (:class:`SimTruth`)."""
    cfg = config
    plat = cfg.platform
    g = G0
    F = fine_rate(cfg._rates())
    h = 1.0 / F
    n_f = int(round(cfg.duration * F))
    # The fine grid extends PAD steps beyond both ends (for the central differences of the
    # instantaneous samples); fine index PAD is t0.
    t_f = cfg.t0 + (np.arange(n_f + 1 + 2 * PAD) - PAD) * h

    def integral(y: np.ndarray) -> np.ndarray:
        """Cumulative trapezoid, zero at t0."""
        c = _cumtrapz(y, h)
        return c - c[PAD]

    # Vehicle origin: speed, yaw rate -> yaw, velocity, position on the fine grid.
    u, r = cfg.trajectory.evaluate(t_f - cfg.t0, cfg.duration)
    yaw = cfg.trajectory.yaw0 + integral(r)
    v_v = np.stack([u * np.cos(yaw), u * np.sin(yaw), np.zeros_like(u)], axis=-1)
    p_v = integral(v_v)
    p_v[:, 0] += cfg.p0_n[0]
    p_v[:, 1] += cfg.p0_n[1]

    # Wheels: steering, spin, wheel angle on the fine grid.
    positions = [w.position for w in plat.wheels]
    slip = {pos: wheel_slip_ratio(cfg.slip, t_f - cfg.t0, _rng(cfg.seed, f"slip/{pos}")) for pos in positions}
    rng_w = _rng(cfg.seed, "wheel_angles")
    theta0 = (
        rng_w.uniform(0.0, 2.0 * math.pi, len(positions))
        if cfg.random_wheel_angles
        else np.zeros(len(positions))
    )
    skid = cfg.active_skid_slip()
    accel_slip = 0.0 if skid is None else skid.accel_slip * np.gradient(u, h, edge_order=2)
    y_scale = 1.0 if skid is None else skid.icr_expansion  # y_ICR / y_w of the spin kinematics
    wheel_state: dict[str, dict[str, np.ndarray]] = {}
    for i, w in enumerate(plat.wheels):
        cx, cy = float(w.center_v[0]), float(w.center_v[1])
        vx, vy = u - r * cy, r * cx
        if cfg.kinematics == "ackermann":
            delta = _hold_undefined(np.arctan2(vy, vx), np.hypot(vx, vy) > 1e-6)
            roll = vx * np.cos(delta) + vy * np.sin(delta)
            delta_dot = np.gradient(delta, h, edge_order=2)
        else:
            delta = np.zeros_like(u)
            roll = u - r * (y_scale * cy)  # the side's tread speed about its ICR (= vx without slip)
            delta_dot = np.zeros_like(u)
        theta_dot = (1.0 + slip[w.position] + accel_slip) * roll / w.radius
        theta = theta0[i] + integral(theta_dot)
        wheel_state[w.position] = {
            "delta": delta,
            "delta_dot": delta_dot,
            "theta": theta,
            "theta_dot": theta_dot,
        }

    def pose_wheel_centre(idx: np.ndarray, wspec: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        Cnv = _rz(yaw[idx])
        c_n = _mv(Cnv, np.broadcast_to(wspec.center_v, (idx.size, 3)))
        p_c = p_v[idx] + c_n
        v_c = v_v[idx] + _cross_z(r[idx], c_n)
        return Cnv, p_c, v_c

    def sensor_state(
        spec: ImuSpec, C_mount: np.ndarray, idx: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Attitude C_ns, position, velocity and angular rate (nav frame) of an IMU at fine indices."""
        lever = np.broadcast_to(np.asarray(spec.lever_arm, dtype=float), (idx.size, 3))
        if spec.role == "wheel":
            wspec = plat.wheel(str(spec.wheel))
            ws = wheel_state[wspec.position]
            Cnv, p_c, v_c = pose_wheel_centre(idx, wspec)
            C_nA = Cnv @ _rz(ws["delta"][idx])
            C_nw = C_nA @ wheel_dcm(ws["theta"][idx])
            r_s = _mv(C_nw, lever)
            w_n = ws["theta_dot"][idx, None] * C_nA[:, :, 1]
            w_n[:, 2] += r[idx] + ws["delta_dot"][idx]
            return C_nw @ C_mount, p_c + r_s, v_c + np.cross(w_n, r_s), w_n
        Cnv = _rz(yaw[idx])
        r_s = _mv(Cnv, lever)
        w_n = np.zeros((idx.size, 3))
        w_n[:, 2] = r[idx]
        return Cnv @ C_mount, p_v[idx] + r_s, v_v[idx] + _cross_z(r[idx], r_s), w_n

    imus: dict[str, ImuStream] = {}
    sensors: dict[str, SensorTruth] = {}
    sim_truth_info: dict[str, Any] = {}
    for spec in cfg.selected_imus():
        step = int(round(F / spec.rate_hz))
        idx = PAD + np.arange(0, n_f + 1, step)
        if idx.size < 3:
            raise ValueError(f"duration {cfg.duration} s too short for IMU {spec.id} at {spec.rate_hz} Hz")
        em = cfg.error_model(spec.id)
        rng = _rng(cfg.seed, f"imu/{spec.id}")
        dmount = rng.standard_normal(3) * em.mount_misalignment_sigma
        C_mount = spec.C_mount @ rotvec_to_dcm(dmount)
        C_ns, p_s, v_s, w_n = sensor_state(spec, C_mount, idx)
        dt = 1.0 / spec.rate_hz
        if cfg.imu_samples == "increment":
            w_ideal, f_ideal = _ideal_samples(C_ns, v_s, dt, g)
        else:
            # Instantaneous values at t_k: rate C_sn w_n; specific force C_sn (a_n - g_n) with a_n from a
            # 4th-order central difference of the exact velocity on the fine grid (error ~h^4 v^(5)/30).
            k = idx[1:]
            v_m2, v_m1 = sensor_state(spec, C_mount, k - 2)[2], sensor_state(spec, C_mount, k - 1)[2]
            v_p1, v_p2 = sensor_state(spec, C_mount, k + 1)[2], sensor_state(spec, C_mount, k + 2)[2]
            a_n = (v_m2 - 8.0 * v_m1 + 8.0 * v_p1 - v_p2) / (12.0 * h)
            C_sn = np.swapaxes(C_ns[1:], -1, -2)
            w_ideal = _mv(C_sn, w_n[1:])
            f_ideal = _mv(C_sn, a_n - gravity_n(g))
        t_s = t_f[idx[1:]]
        w_meas, gi = apply_imu_errors(w_ideal, dt, "gyro", em, rng)
        f_meas, ai = apply_imu_errors(f_ideal, dt, "accel", em, rng)
        if em.timestamp_jitter_s > 0.0:
            jit = np.clip(rng.standard_normal(t_s.shape) * em.timestamp_jitter_s, -0.4 * dt, 0.4 * dt)
            t_s = t_s + jit
        imus[spec.id] = ImuStream(imu_id=spec.id, t=t_s, f_s=f_meas, w_s=w_meas)
        sensors[spec.id] = SensorTruth(t=t_f[idx], p_n=p_s, v_n=v_s, C_ns=C_ns, C_mount_true=C_mount)
        if gi["saturated_values"] or ai["saturated_values"]:
            log.warning(
                "IMU %s: %d gyro / %d accel values saturated",
                spec.id,
                gi["saturated_values"],
                ai["saturated_values"],
            )
        sim_truth_info[spec.id] = {
            "mount_misalignment_rotvec": dmount.tolist(),
            "gyro": gi,
            "accel": ai,
        }

    # Ground truth of the vehicle origin on the truth grid.
    step_t = int(round(F / cfg.truth_rate_hz))
    it = PAD + np.arange(0, n_f + 1, step_t)
    yaw_t = yaw[it]
    q_nv = np.stack(
        [np.cos(0.5 * yaw_t), np.zeros_like(yaw_t), np.zeros_like(yaw_t), np.sin(0.5 * yaw_t)], -1
    )
    q_nv = np.where(q_nv[:, :1] < 0.0, -q_nv, q_nv)
    truth = GroundTruth(t=t_f[it], p_n=p_v[it].copy(), v_n=v_v[it].copy(), yaw=wrap_angle(yaw_t), q_nv=q_nv)

    wheels: dict[str, WheelTruth] = {}
    for w in plat.wheels:
        ws = wheel_state[w.position]
        _, p_c, v_c = pose_wheel_centre(it, w)
        wheels[w.position] = WheelTruth(
            t=t_f[it],
            theta=ws["theta"][it],
            theta_dot=ws["theta_dot"][it],
            steer=ws["delta"][it],
            p_n=p_c,
            v_n=v_c,
        )

    gnss = None
    if cfg.gnss is not None:
        p_ant = p_v[it] + _mv(_rz(yaw_t), np.broadcast_to(plat.gnss_antenna_v, (it.size, 3)))
        gnss = apply_gnss_model(t_f[it], p_ant, cfg.origin, cfg.gnss, _rng(cfg.seed, "gnss"))

    name = cfg.name or f"sim-{plat.name}-seed{cfg.seed}"
    prov = Provenance(
        source="simulated",
        created="",
        notes=[
            "wekf simulator (recordings.simulate): exact planar kinematics; IMU sample k covers"
            " (t_{k-1}, t_k]:"
            " gyro = attitude-increment rotation vector / dt, accel = velocity increment minus gravity in the"
            " interval's mid-attitude frame / dt (coning and sculling included).",
            f"IMU samples: {cfg.imu_samples}; kinematics {cfg.kinematics}; skid slip {skid!r}; "
            f"integration grid {F} Hz; "
            "Earth rate neglected; level ground.",
            "truth = vehicle origin; GNSS = antenna at platform.gnss_antenna_v"
            + ("" if cfg.gnss is None else f" with {cfg.gnss!r}"),
        ],
        estimates={
            "sim_truth": {
                "imus": sim_truth_info,
                "wheel_angle0_rad": {p: float(a) for p, a in zip(positions, theta0, strict=True)},
            }
        },
        config=config_to_dict(cfg),
    )
    rec = Recording(
        name=name, platform=plat, imus=imus, gnss=gnss, truth=truth, origin=cfg.origin, provenance=prov
    )
    return rec, SimTruth(sensors=sensors, wheels=wheels, fine_rate_hz=F)


def simulate(config: SimConfig) -> Recording:
    """Simulate a recording (see the module docstring for the physics and the sample definition)."""
    return simulate_with_truth(config)[0]


def config_to_dict(cfg: SimConfig) -> dict[str, Any]:
    """JSON-serializable description of a config (platform by name; inf written as "inf")."""
    d = {f.name: getattr(cfg, f.name) for f in fields(cfg) if f.name != "platform"}
    out = to_jsonable(d, nonfinite="str")
    out["platform"] = cfg.platform.name
    return out


# --- Data sets -----------------------------------------------------------------------------------------

_DATASET_SEED = 20_260_518
_TRAIN_KINDS = ("weave", "zigzag", "figure8", "circles", "mixed", "weave_stops")


def _dataset_trajectory(kind: str, rng: np.random.Generator, duration: float) -> TrajectorySpec:
    """Random but feasible periodic trajectory of one family (robot speeds 0.3-1.2 m/s)."""
    speed = float(rng.uniform(0.3, 1.2))
    period = float(rng.uniform(3.0, 10.0))
    direction = int(rng.choice([-1, 1]))
    yaw0 = float(rng.uniform(-math.pi, math.pi))

    def amp(shape: str) -> float:
        # Lateral half-width: 25-75 % of the feasible maximum for this speed and period, capped at 2 m.
        from recordings.trajectories import _lateral_span

        a_max = speed * period / (4.0 * math.pi) * _lateral_span(math.pi / 2.0, shape, 3.0)
        return float(min(2.0, rng.uniform(0.25, 0.75) * a_max))

    lead_in = float(rng.uniform(2.0, 5.0))
    lead_out = 2.0
    radius = float(rng.uniform(0.4, 2.0))  # circles
    lobe = float(rng.uniform(0.8, 2.5))  # figure-eight lobe half-width (tightest turn radius 0.42 x lobe)
    if kind in ("weave", "zigzag"):
        main = (Segment(kind, None, speed=speed, amplitude=amp(kind), period=period, direction=direction),)
    elif kind == "figure8":
        main = (Segment("figure8", None, speed=speed, amplitude=lobe, direction=direction),)
    elif kind == "circles":
        main = (
            Segment("circles", None, speed=speed, amplitude=radius, direction=direction),
            Segment("straight", 5.0, speed=speed),
            Segment("circles", 20.0, speed=speed, amplitude=radius * 1.5, direction=-direction),
        )
    elif kind == "mixed":
        third = (duration - lead_in - lead_out) / 3.0
        main = (
            Segment("weave", third, speed=speed, amplitude=amp("weave"), period=period, direction=direction),
            Segment(
                "zigzag", third, speed=speed, amplitude=amp("zigzag"), period=period, direction=-direction
            ),
            Segment("figure8", None, speed=speed, amplitude=lobe, direction=direction),
        )
    elif kind == "weave_stops":
        a = amp("weave")
        half = (duration - lead_in - lead_out - 4.0) / 2.0
        main = (
            Segment("weave", half, speed=speed, amplitude=a, period=period, direction=direction),
            Segment("stop", 4.0),
            Segment("weave", None, speed=speed, amplitude=a, period=period, direction=-direction),
        )
    else:
        raise ValueError(f"unknown dataset trajectory family {kind!r}")
    return TrajectorySpec((Segment("stop", lead_in), *main, Segment("stop", lead_out)), yaw0=yaw0)


def periodic_dataset(split: str) -> list[SimConfig]:
    """Seeded simulated robot trajectories for WMINet: ``"train"`` (24) or ``"test"`` (2 held out).

    Families (train cycles through them): weave, zig-zag, figure-eight, circles (+ straight),
    weave/zig-zag/figure-eight mix, weave with a stop; speeds 0.3-1.2 m/s, periods 3-10 s, lateral
    amplitudes 25-75 % of the feasible maximum (<= 2 m), circle radii 0.4-2 m, figure-eight lobes
    0.8-2.5 m, 90-120 s each, 5 IMUs,
    paper-like GNSS, DOT-class IMU errors, skid-steer slip (:class:`SkidSlipModel` defaults; pass
    ``dataclasses.replace(cfg, skid_slip=None)`` for exact rolling). Test trajectories use separate
    seeds: test 1 is a mix, test 2 a weave with a stop. Deterministic: the same list on every call
    and machine.
    """
    if split == "train":
        n, base, kinds = 24, 1000, _TRAIN_KINDS
    elif split == "test":
        n, base, kinds = 2, 9000, ("mixed", "weave_stops")
    else:
        raise ValueError(f"periodic_dataset split must be 'train' or 'test', got {split!r}")
    out = []
    for i in range(n):
        rng = np.random.default_rng([_DATASET_SEED, base + i])
        kind = kinds[i % len(kinds)]
        duration = float(round(rng.uniform(90.0, 120.0))) if split == "train" else 120.0
        traj = _dataset_trajectory(kind, rng, duration)
        out.append(
            SimConfig(
                trajectory=traj,
                duration=duration,
                seed=base + i,
                name=f"sim-{split}-{i + 1:02d}-{kind}",
            )
        )
    return out


def cli_trajectory(
    kind: str,
    *,
    duration: float,
    speed: float,
    amplitude: float | None,
    period: float | None,
    radius: float | None = None,
) -> TrajectorySpec:
    """Trajectory for ``wekf simulate --trajectory KIND`` (``radius``: periodic's figure-eight loops)."""
    if kind == "periodic":
        return periodic_mix(
            speed=speed,
            amplitude=0.5 if amplitude is None else amplitude,
            period=6.0 if period is None else period,
            radius=radius,
            duration_s=duration,
        )
    return single(kind, speed=speed, amplitude=amplitude, period=period)
