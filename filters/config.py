"""The Tracker's configuration and switch names.

:class:`TrackerConfig` holds every setting and tuning constant of :class:`filters.tracker.Tracker` and
its parts (:mod:`filters.heading`, :mod:`filters.imu_gaps`, :mod:`filters.displacements`), with units in
the names, validated at construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, get_args

from filters.mechanization import Discretization
from filters.state import ImuNoise, InitialUncertainty
from recordings.conventions import G0

HeadingSource = Literal["truth", "given", "gnss"]
WminetMode = Literal["absolute", "relative"]
WminetAnchor = Literal["dr", "filter"]
ChainHeading = Literal["filter", "truth"]


@dataclass(frozen=True)
class TrackerConfig:
    """One filter configuration (typed, validated at construction; ``ValueError`` names the field)."""

    imu_id: str = "RL"
    gnss: bool = True
    wminet: bool = True
    wminet_mode: WminetMode = "absolute"
    # absolute mode: what a displacement is added to (filters.displacements): "dr" WMINet's own
    # dead-reckoning chain (the paper's eq. 2dpos21), "filter" the filter's window-start estimate
    wminet_anchor: WminetAnchor = "filter"
    wminet_reanchor_s: float = 0.0  # "dr": restart the chain at the filter every this long [s] (0: never)
    wminet_chain_heading: ChainHeading = "filter"  # "truth": the chain rotated with truth (upper bound only)
    gnss_r_scale: float = 1.0  # multiplies R of GNSS fixes (variance scale)
    wminet_r_scale: float = 1.0  # the paper's R inflation factor for WMINet (variance scale)
    gnss_std: tuple[float, float, float] | None = None  # override the fixes' std_n [m]
    gnss_default_std: tuple[float, float, float] = (1.5, 1.5, 3.0)  # when a fix reports none [m]
    wminet_std: float = 0.1  # per-axis 1-sigma of a displacement without its own cov [m]
    wheel_speed: bool = False
    nhc: bool = False
    wheel_rate_hz: float = 10.0
    wheel_speed_std: float = 0.1  # [m/s]
    nhc_std: tuple[float, float] = (0.1, 0.1)  # lateral, vertical [m/s]
    nhc_vertical: bool = False  # also constrain the vertical velocity (flat ground only: see nhc())
    # other wheels' spin as speed updates with wheel_speed (filters.measurements.other_wheel_speed): the
    # IMU ids, None = the hub IMU of every other non-steered wheel the recording has, () = none
    wheel_speed_imus: tuple[str, ...] | None = None
    wheel_radius_rel_std: float = 0.005  # their radius error relative to the mechanized wheel's (1-sigma)
    # the wheels' common rolling-radius scale, estimated (filters.wheel_scale): prior 1-sigma (0: off) and
    # the time its random walk takes to reach that sigma again [s]
    wheel_scale_std: float = 0.01
    wheel_scale_time_s: float = 600.0
    # the mechanized wheel's toe, estimated (filters.wheel_scale): prior 1-sigma [rad] (0: off; a car's rear
    # toe and the slip of a sloped road) and the time its random walk takes to reach that sigma again [s]
    wheel_toe_std: float = math.radians(0.3)
    wheel_toe_time_s: float = 600.0
    # the mechanized wheel IMU's axle direction is known to this (hub DOTs: 0.3-1.5 deg axle tilt): the
    # prior sigma of the axle-tilt states; without them (before the first heading interval, or with
    # axle_tilt_models False) the white R of its spin leaking into the vehicle rate the other wheels'
    # speeds are predicted with [rad]
    axle_misalignment_rad: float = math.radians(1.0)
    # the axle-tilt states the heading increments estimate (filters.odometry) also enter every model that
    # reads the vehicle frame from the axle: the NHC, the wheel speeds, the GNSS antenna's lever
    # (filters.measurements.AxleTilt). False: those use the nominal axle
    axle_tilt_models: bool = True
    # odometry heading increment (filters.odometry): the integrated left/right speed difference of a wheel
    # pair against the filter's heading change over an interval (a cloned yaw). None: on with wheel_speed
    # where the platform has a default pair (filters.odometry.default_pair: a car's rear hub IMUs)
    odometry_yaw: bool | None = None
    odometry_yaw_interval_s: float = 1.0  # a whole number of wheel epochs (1 / wheel_rate_hz)
    odometry_yaw_imus: tuple[str, str] | None = None  # (left, right) IMU ids; None: the default pair
    odometry_yaw_white_rel_std: float = 0.002  # non-constant left/right radius mismatch (load, camber)
    odometry_yaw_bias_time_s: float = 600.0  # the per-metre yaw bias may change by its prior sigma in this
    # chassis gyro heading increment (filters.odometry.ChassisYaw): a body IMU's integrated rate about its
    # rest-window vertical against the filter's heading change over an interval (a cloned yaw). None: on
    # with wheel_speed where the recording has a chassis IMU stream besides the (wheel) filter IMU
    chassis_yaw: bool | None = None
    chassis_yaw_interval_s: float = 1.0  # a whole number of wheel epochs (1 / wheel_rate_hz)
    chassis_noise: ImuNoise = field(default_factory=ImuNoise)  # the chassis IMU's profile (DOT class)
    # the body's tilt against its rest-window attitude (road grade, roll in turns, pitch in braking): the
    # error of integrating about the fixed rest vertical [rad]
    chassis_tilt_rad: float = math.radians(3.0)
    # zero-velocity update (filters.standstill): while every wheel IMU turns slower than zupt_speed_mps on
    # average over a wheel interval the vehicle stands and its IMU's velocity is zero to zupt_std per axis
    # (engine idle vibration, a creep below the threshold). None: on with wheel speed for a wheel filter IMU
    zupt: bool | None = None
    zupt_speed_mps: float = 0.02
    zupt_std: float = 0.02
    gate_prob: float | None = 0.9999  # chi-square gate probability (None: no gating)
    gate_max_rejects: int = 10  # after this many consecutive rejections of one kind the gate re-opens
    realign: bool = True  # wheel IMUs: after gate_max_rejects rejected GNSS fixes, re-align (see Tracker)
    realign_min_s: float = 5.0  # ... and they drift or span at least this long (heading.lost) [s]
    lost_min_rejects: int = 6  # lost detection needs at least this many consecutive rejected fixes
    lost_drift_sigmas: float = 6.0  # ... whose innovations drift by more than this many fix sigmas
    lost_step_sigmas: float = 4.0  # ... and whose steps are drivable: gnss_max_speed_mps + this many sigmas
    gnss_max_speed_mps: float = 60.0  # faster steps between consecutive fixes are not one drivable path
    realign_pos_std_m: float = 100.0  # position sigma when a re-alignment starts [m]
    realign_vel_std_mps: float = 0.5  # velocity sigma (about the wheel speed) when it starts [m/s]
    realign_yaw_std_rad: float = 1.0  # heading sigma when it starts [rad]
    gnss_outages: tuple[tuple[float, float], ...] = ()  # [t0, t1) windows without GNSS updates
    noise: ImuNoise = field(default_factory=ImuNoise)
    init: InitialUncertainty = field(default_factory=InitialUncertainty)
    heading: HeadingSource = "gnss"
    initial_yaw: float | None = None  # [rad] ENU, for heading == "given"
    align_sigma: float = math.radians(3.0)  # heading == "gnss": align once the fit's sigma is below [rad]
    align_timeout_s: float = 120.0  # ... or after this long if the sigma is below align_timeout_max_sigma_rad
    align_timeout_max_sigma_rad: float = math.radians(30.0)
    align_min_fixes: int = 10  # the heading fit needs at least this many fixes (after outlier removal)
    align_max_fixes: int = 300  # it uses the newest this many (60 s of 5 Hz fixes)
    align_outlier_sigmas: float = 4.0  # fixes this many sigmas (x sqrt 2) off the fit are dropped
    align_min_speed_mps: float = 0.5  # the fit takes fixes while every wheel rolls forward this fast [m/s]
    align_min_baseline_sigmas: float = 10.0  # ... over a driven path of at least this many fix sigmas
    align_fit_prob: float = 0.999  # ... and refuses a path whose residual chi-square exceeds this quantile
    align_s: float = 1.0  # rest alignment window at the start [s]
    rest_max_rate_dev_rps: float = 0.2  # warn if the rest window rotates more [rad/s]
    gyro_bias_from_rest: bool = True
    rest_gyro_bias_std: float = math.radians(0.1)  # P0 gyro bias sigma after rest alignment [rad/s]
    discretization: Discretization = "first"
    imu_samples: Literal["increment", "rate"] = "increment"  # see filters.mechanization
    earth_rate: bool = False
    gravity: float = G0
    history_rate_hz: float = 2.0  # history ticks in addition to the measurement epochs (outages)
    imu_gap_factor: float = 2.5  # an IMU interval > this x the median sample period is a gap (not integrated)
    gap_accel_std: float = 1.0  # unknown vehicle acceleration while bridging a gap [m/s^2]
    gap_att_rate_std: float = math.radians(10.0)  # unknown attitude rate while bridging a gap [rad/s]
    gap_tilt_std: float = math.radians(5.0)  # wheel IMU: tilt / wheel-angle sigma after re-levelling [rad]
    gap_yaw_rate_window_s: float = 0.5  # wheel IMU: the turn carried through a gap is the mean over this [s]
    gap_bridge: bool = True  # wheel speed on: bridge a gap with the other IMUs (filters.gap_bridge)
    store_smoother: bool = False  # record what the RTS smoother needs per epoch (filters.smoother_store)

    def __post_init__(self) -> None:
        pos = {"gnss_r_scale": self.gnss_r_scale, "wminet_r_scale": self.wminet_r_scale,
               "wminet_std": self.wminet_std, "wheel_rate_hz": self.wheel_rate_hz,
               "wheel_speed_std": self.wheel_speed_std, "align_sigma": self.align_sigma,
               "align_timeout_s": self.align_timeout_s,
               "align_s": self.align_s, "gravity": self.gravity, "history_rate_hz": self.history_rate_hz,
               "rest_gyro_bias_std": self.rest_gyro_bias_std, "gap_accel_std": self.gap_accel_std,
               "gap_att_rate_std": self.gap_att_rate_std, "gap_tilt_std": self.gap_tilt_std,
               "gap_yaw_rate_window_s": self.gap_yaw_rate_window_s,
               "realign_min_s": self.realign_min_s, "lost_drift_sigmas": self.lost_drift_sigmas,
               "lost_step_sigmas": self.lost_step_sigmas, "gnss_max_speed_mps": self.gnss_max_speed_mps,
               "realign_pos_std_m": self.realign_pos_std_m, "realign_vel_std_mps": self.realign_vel_std_mps,
               "realign_yaw_std_rad": self.realign_yaw_std_rad,
               "align_timeout_max_sigma_rad": self.align_timeout_max_sigma_rad,
               "align_outlier_sigmas": self.align_outlier_sigmas,
               "align_min_speed_mps": self.align_min_speed_mps,
               "align_min_baseline_sigmas": self.align_min_baseline_sigmas,
               "rest_max_rate_dev_rps": self.rest_max_rate_dev_rps,
               "odometry_yaw_interval_s": self.odometry_yaw_interval_s,
               "odometry_yaw_white_rel_std": self.odometry_yaw_white_rel_std,
               "odometry_yaw_bias_time_s": self.odometry_yaw_bias_time_s,
               "chassis_yaw_interval_s": self.chassis_yaw_interval_s,
               "wheel_scale_time_s": self.wheel_scale_time_s, "zupt_speed_mps": self.zupt_speed_mps,
               "zupt_std": self.zupt_std, "wheel_toe_time_s": self.wheel_toe_time_s}
        for name, v in pos.items():
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"TrackerConfig.{name} must be a finite number > 0, got {v!r}")
        for name in ("gnss_std", "gnss_default_std", "nhc_std"):
            v = getattr(self, name)
            if v is not None and not all(math.isfinite(s) and s > 0 for s in v):
                raise ValueError(f"TrackerConfig.{name} must hold finite values > 0, got {v!r}")
        if not (isinstance(self.imu_gap_factor, int | float) and self.imu_gap_factor > 1.5):
            raise ValueError(f"TrackerConfig.imu_gap_factor must be a number > 1.5, "
                             f"got {self.imu_gap_factor!r}")
        counts = {"gate_max_rejects": (self.gate_max_rejects, 1),
                  "lost_min_rejects": (self.lost_min_rejects, 3),
                  "align_min_fixes": (self.align_min_fixes, 3), "align_max_fixes": (self.align_max_fixes, 3)}
        for name, (v, lo) in counts.items():
            if not (isinstance(v, int) and v >= lo):
                raise ValueError(f"TrackerConfig.{name} must be an int >= {lo}, got {v!r}")
        if self.align_max_fixes < self.align_min_fixes:
            raise ValueError("TrackerConfig.align_max_fixes must be >= align_min_fixes")
        if not 0.0 < self.align_fit_prob < 1.0:
            raise ValueError(f"TrackerConfig.align_fit_prob must be in (0, 1), got {self.align_fit_prob!r}")
        if self.gate_prob is not None and not 0.0 < self.gate_prob < 1.0:
            raise ValueError(f"TrackerConfig.gate_prob must be in (0, 1) or None, got {self.gate_prob!r}")
        if self.wminet_mode not in ("absolute", "relative"):
            raise ValueError(f"TrackerConfig.wminet_mode must be absolute/relative, got {self.wminet_mode!r}")
        for name, allowed in (("wminet_anchor", get_args(WminetAnchor)),
                              ("wminet_chain_heading", get_args(ChainHeading))):
            value = getattr(self, name)
            if value not in allowed:
                raise ValueError(f"TrackerConfig.{name} must be one of {allowed}, got {value!r}")
        if not (isinstance(self.wminet_reanchor_s, int | float) and math.isfinite(self.wminet_reanchor_s)
                and self.wminet_reanchor_s >= 0):
            raise ValueError(f"TrackerConfig.wminet_reanchor_s must be a finite number >= 0 (0: never), "
                             f"got {self.wminet_reanchor_s!r}")
        if self.heading not in ("truth", "given", "gnss"):
            raise ValueError(f"TrackerConfig.heading must be truth/given/gnss, got {self.heading!r}")
        if self.heading == "given" and self.initial_yaw is None:
            raise ValueError("TrackerConfig.heading == 'given' needs initial_yaw")
        if self.imu_samples not in ("increment", "rate"):
            raise ValueError(f"TrackerConfig.imu_samples must be increment/rate, got {self.imu_samples!r}")
        if self.discretization not in ("first", "second", "exact"):
            raise ValueError(f"TrackerConfig.discretization must be first/second/exact, "
                             f"got {self.discretization!r}")
        for name in ("wheel_radius_rel_std", "axle_misalignment_rad", "wheel_scale_std", "wheel_toe_std"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"TrackerConfig.{name} must be finite and >= 0, got {v!r}")
        if not isinstance(self.axle_tilt_models, bool):
            raise ValueError(f"TrackerConfig.axle_tilt_models must be True or False, "
                             f"got {self.axle_tilt_models!r}")
        if self.wheel_speed_imus is not None:
            ids = tuple(self.wheel_speed_imus)
            if not all(isinstance(i, str) for i in ids) or len(set(ids)) != len(ids):
                raise ValueError(f"TrackerConfig.wheel_speed_imus must be distinct IMU ids, got {ids!r}")
            object.__setattr__(self, "wheel_speed_imus", ids)
        for name in ("odometry_yaw", "chassis_yaw"):
            n_epochs = getattr(self, f"{name}_interval_s") * self.wheel_rate_hz
            if not (round(n_epochs) >= 1 and abs(n_epochs - round(n_epochs)) < 1e-6):
                raise ValueError(f"TrackerConfig.{name}_interval_s must be a whole number (>= 1) of wheel "
                                 f"epochs (1 / wheel_rate_hz = {1.0 / self.wheel_rate_hz:g} s), "
                                 f"got {getattr(self, f'{name}_interval_s')!r}")
            if getattr(self, name) not in (None, True, False):
                raise ValueError(f"TrackerConfig.{name} must be None, True or False, "
                                 f"got {getattr(self, name)!r}")
        if self.zupt not in (None, True, False):
            raise ValueError(f"TrackerConfig.zupt must be None, True or False, got {self.zupt!r}")
        if not (isinstance(self.chassis_tilt_rad, int | float) and 0 <= self.chassis_tilt_rad < math.pi / 4):
            raise ValueError(f"TrackerConfig.chassis_tilt_rad must be in [0, pi/4) [rad], "
                             f"got {self.chassis_tilt_rad!r}")
        if self.odometry_yaw_imus is not None:
            pair = tuple(self.odometry_yaw_imus)
            if len(pair) != 2 or not all(isinstance(i, str) for i in pair) or pair[0] == pair[1]:
                raise ValueError(f"TrackerConfig.odometry_yaw_imus must be two distinct IMU ids "
                                 f"(left, right), got {pair!r}")
            object.__setattr__(self, "odometry_yaw_imus", pair)
        outages = tuple((float(a), float(b)) for a, b in self.gnss_outages)
        if any(not b > a for a, b in outages):
            raise ValueError(f"TrackerConfig.gnss_outages: windows need t1 > t0, got {outages!r}")
        object.__setattr__(self, "gnss_outages", outages)


SWITCH_NAMES = ("gnss", "wminet", "gnss_r_scale", "wminet_r_scale", "gnss_outage", "wheel_speed", "nhc",
                "wminet_mode", "wminet_anchor")
#: The switches that take one of a fixed set of strings (the panel shows them as dropdowns).
SWITCH_CHOICES: dict[str, tuple[str, ...]] = {"wminet_mode": get_args(WminetMode),
                                              "wminet_anchor": get_args(WminetAnchor)}
