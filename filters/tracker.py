"""``Tracker``: steps one filter configuration through a recording's events, live-switchable.

The recording's streams become one time-ordered schedule of epochs: GNSS fixes, WMINet displacement
windows (from a plain-array :class:`DisplacementFixes` source: filters never imports wminet), wheel-speed
/ NHC updates at a configured rate and history ticks. Between two epochs all IMU samples are predicted in
one vectorized block (:meth:`filters.esekf.ESEKF.predict`). Switches (:meth:`Tracker.set_switch`) take
effect from the current time on. :meth:`snapshot` / :meth:`restore` copy the full state cheaply (for
seek). Outputs grow as the filter runs: :attr:`history` (per epoch: reference-point position and its
covariance, velocity, yaw, biases), :attr:`updates` (innovation, S, NIS, accepted) and :attr:`events`.

Initialization (after ``align_s`` seconds at the start, assumed at rest): level and wheel angle from the
mean specific force (TRIAD with the axle direction), gyro bias from the mean rate, position from the
latest GNSS fix (antenna lever arm removed), heading from ``heading``: ``"truth"`` (ground truth, an
explicit choice for experiments), ``"given"`` (``initial_yaw``) or ``"gnss"``: the filter starts with
an arbitrary heading, aided by wheel speed + NHC only (heading-invariant updates that keep tilt, wheel
angle and vehicle-frame velocity right); each GNSS fix is paired with the filter's antenna estimate,
and once a 2D rigid fit of that path to the fixes gives the heading offset to ``align_sigma``, the
state and covariance are rotated about the vertical, position and yaw variances reset, and normal
GNSS updates begin. Nothing is recorded in the history before that (``t_start``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from filters.esekf import ESEKF, EsekfSnapshot, UpdateRecord, pack_updates, unpack_updates
from filters.kernels import point_position_wheel
from filters.measurements import (
    ImuGeometry,
    Measurement,
    gnss_position,
    nhc,
    point_position,
    relative_displacement,
    rot2,
    vehicle_dcm,
    vehicle_yaw,
    wheel_centre_xy,
    wheel_speed,
    wminet_position,
    wminet_position_vehicle,
)
from filters.mechanization import Discretization, MechanizationSettings
from filters.small import dcm1
from filters.state import ImuNoise, InitialUncertainty, NominalState
from recordings.conventions import (
    EARTH_RATE,
    G0,
    dcm_to_quat,
    quat_to_dcm,
    rotvec_to_quat,
    wrap_angle,
)
from recordings.model import Recording

log = logging.getLogger(__name__)
_ZERO3 = np.zeros(3)  # the tracked point itself (no vehicle-frame offset); never written

HeadingSource = Literal["truth", "given", "gnss"]
WminetMode = Literal["absolute", "relative"]
MAX_BLOCK = 4096  # samples per vectorized block (bounds memory; blocks are split beyond it)
GNSS_MAX_SPEED = 60.0  # [m/s] faster steps between consecutive fixes are not one drivable path


@dataclass(frozen=True)
class DisplacementFixes:
    """Plain-array displacement measurements of the filter IMU's wheel centre (e.g. from WMINet).

    t_start, t_end (N,): window start / end [s]; d (N, 2): displacement over the window [m], in ``frame``
    ``"n"`` (east, north) or ``"v"`` (forward, left in the level vehicle frame at ``t_frame``, default
    ``t_start``); cov (N, 2, 2) optional 1-sigma^2 in the same frame [m^2].
    """

    t_start: np.ndarray
    t_end: np.ndarray
    d: np.ndarray
    frame: Literal["n", "v"] = "n"
    cov: np.ndarray | None = None
    t_frame: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.t_start)
        if self.frame not in ("n", "v"):
            raise ValueError(f"DisplacementFixes.frame must be 'n' or 'v', got {self.frame!r}")
        if np.shape(self.t_end) != (n,) or np.shape(self.d) != (n, 2):
            raise ValueError("DisplacementFixes: t_start (N,), t_end (N,), d (N, 2) required")
        if n and np.any(np.asarray(self.t_end) <= np.asarray(self.t_start)):
            raise ValueError("DisplacementFixes: every window needs t_end > t_start")
        if self.cov is not None and np.shape(self.cov) != (n, 2, 2):
            raise ValueError("DisplacementFixes.cov must be (N, 2, 2)")
        if self.t_frame is not None and np.shape(self.t_frame) != (n,):
            raise ValueError("DisplacementFixes.t_frame must be (N,)")

    def __len__(self) -> int:
        return len(self.t_start)


@dataclass(frozen=True)
class TrackerConfig:
    """One filter configuration (typed, validated at construction; ``ValueError`` names the field)."""

    imu_id: str = "RL"
    gnss: bool = True
    wminet: bool = True
    wminet_mode: WminetMode = "absolute"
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
    gate_prob: float | None = 0.9999  # chi-square gate probability (None: no gating)
    gate_max_rejects: int = 10  # after this many consecutive rejections of one kind the gate re-opens
    realign: bool = True  # wheel IMUs: after gate_max_rejects rejected GNSS fixes, re-align (see Tracker)
    realign_min_s: float = 5.0  # ... and they drift or span at least this long (Tracker._gnss_lost) [s]
    gnss_outages: tuple[tuple[float, float], ...] = ()  # [t0, t1) windows without GNSS updates
    noise: ImuNoise = field(default_factory=ImuNoise)
    init: InitialUncertainty = field(default_factory=InitialUncertainty)
    heading: HeadingSource = "gnss"
    initial_yaw: float | None = None  # [rad] ENU, for heading == "given"
    align_sigma: float = math.radians(3.0)  # heading == "gnss": align once the fit's sigma is below [rad]
    align_timeout_s: float = 120.0  # ... or after this long if the sigma is below 30 deg
    align_s: float = 1.0  # rest alignment window at the start [s]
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

    def __post_init__(self) -> None:
        pos = {"gnss_r_scale": self.gnss_r_scale, "wminet_r_scale": self.wminet_r_scale,
               "wminet_std": self.wminet_std, "wheel_rate_hz": self.wheel_rate_hz,
               "wheel_speed_std": self.wheel_speed_std, "align_sigma": self.align_sigma,
               "align_timeout_s": self.align_timeout_s,
               "align_s": self.align_s, "gravity": self.gravity, "history_rate_hz": self.history_rate_hz,
               "rest_gyro_bias_std": self.rest_gyro_bias_std, "gap_accel_std": self.gap_accel_std,
               "gap_att_rate_std": self.gap_att_rate_std, "gap_tilt_std": self.gap_tilt_std,
               "realign_min_s": self.realign_min_s}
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
        if not (isinstance(self.gate_max_rejects, int) and self.gate_max_rejects >= 1):
            raise ValueError(f"TrackerConfig.gate_max_rejects must be an int >= 1, "
                             f"got {self.gate_max_rejects!r}")
        if self.gate_prob is not None and not 0.0 < self.gate_prob < 1.0:
            raise ValueError(f"TrackerConfig.gate_prob must be in (0, 1) or None, got {self.gate_prob!r}")
        if self.wminet_mode not in ("absolute", "relative"):
            raise ValueError(f"TrackerConfig.wminet_mode must be absolute/relative, got {self.wminet_mode!r}")
        if self.heading not in ("truth", "given", "gnss"):
            raise ValueError(f"TrackerConfig.heading must be truth/given/gnss, got {self.heading!r}")
        if self.heading == "given" and self.initial_yaw is None:
            raise ValueError("TrackerConfig.heading == 'given' needs initial_yaw")
        if self.imu_samples not in ("increment", "rate"):
            raise ValueError(f"TrackerConfig.imu_samples must be increment/rate, got {self.imu_samples!r}")
        if self.discretization not in ("first", "second", "exact"):
            raise ValueError(f"TrackerConfig.discretization must be first/second/exact, "
                             f"got {self.discretization!r}")
        outages = tuple((float(a), float(b)) for a, b in self.gnss_outages)
        if any(not b > a for a, b in outages):
            raise ValueError(f"TrackerConfig.gnss_outages: windows need t1 > t0, got {outages!r}")
        object.__setattr__(self, "gnss_outages", outages)


@dataclass
class Event:
    """A human-readable event (toggle, rejected update, outage, initialization)."""

    t: float
    text: str
    level: str = "INFO"


SWITCH_NAMES = ("gnss", "wminet", "gnss_r_scale", "wminet_r_scale", "gnss_outage", "wheel_speed", "nhc",
                "wminet_mode")

# schedule kinds, in processing order at equal times
_K_GNSS, _K_WM_END, _K_WHEEL, _K_WM_START, _K_TICK = 0, 1, 2, 3, 4


@dataclass
class History:
    """Per-epoch arrays (copies of the :class:`HistoryBuffer`)."""

    t: np.ndarray
    p_n: np.ndarray  # (N, 3) reference point (vehicle-frame origin) [m]
    P_pp: np.ndarray  # (N, 3, 3) its covariance [m^2]
    v_n: np.ndarray  # (N, 3) IMU velocity [m/s]
    yaw: np.ndarray  # (N,) vehicle yaw from the axle [rad]
    q_nb: np.ndarray  # (N, 4)
    b_a: np.ndarray  # (N, 3)
    b_g: np.ndarray  # (N, 3)
    P_diag: np.ndarray  # (N, 15)
    p_imu: np.ndarray  # (N, 3) IMU position [m]


_HIST_FIELDS = ("t", "p_n", "P_pp", "v_n", "yaw", "q_nb", "b_a", "b_g", "P_diag", "p_imu")
_HIST_SHAPES = {"t": (), "p_n": (3,), "P_pp": (3, 3), "v_n": (3,), "yaw": (), "q_nb": (4,), "b_a": (3,),
                "b_g": (3,), "P_diag": (15,), "p_imu": (3,)}


class HistoryBuffer:
    """The per-epoch history as preallocated arrays that grow by doubling (TLIO's buffer).

    Appending writes one row per field (no per-epoch array objects); slices, truncation (restore) and
    pickling (parallel replay) are array operations.
    """

    def __init__(self, capacity: int = 1024) -> None:
        self.n = 0
        self._a = {k: np.empty((capacity,) + _HIST_SHAPES[k]) for k in _HIST_FIELDS}

    def __len__(self) -> int:
        return self.n

    @property
    def last_t(self) -> float | None:
        """Time of the newest epoch (None when empty)."""
        return float(self._a["t"][self.n - 1]) if self.n else None

    def append(self) -> tuple[int, dict[str, np.ndarray]]:
        """Make room for one more epoch; returns its row index and the field arrays to write it into."""
        if self.n == self._a["t"].shape[0]:
            for k, a in self._a.items():
                b = np.empty((2 * self.n,) + a.shape[1:])
                b[: self.n] = a[: self.n]
                self._a[k] = b
        self.n += 1
        return self.n - 1, self._a

    def truncate(self, n: int) -> None:
        self.n = max(0, min(self.n, n))

    def slice(self, a: int, b: int, fields: tuple[str, ...] = _HIST_FIELDS) -> dict[str, np.ndarray]:
        """Copies of epochs ``a:b`` (clamped to what exists) of the named fields."""
        b = min(b, self.n)
        a = min(max(0, a), b)
        return {k: self._a[k][a:b].copy() for k in fields}

    def __getstate__(self) -> dict[str, Any]:
        return {"n": self.n, "a": {k: v[: self.n] for k, v in self._a.items()}}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.n = int(state["n"])
        cap = max(1024, self.n)
        self._a = {}
        for k in _HIST_FIELDS:
            a = np.empty((cap,) + _HIST_SHAPES[k])
            a[: self.n] = state["a"][k]
            self._a[k] = a


@dataclass
class TrackerSnapshot:
    ekf: EsekfSnapshot | None
    i_imu: int
    i_evt: int
    switches: dict[str, Any]
    n_hist: int
    n_upd: int
    n_evt: int
    marks: dict[int, tuple[np.ndarray, float]]
    started: bool
    in_outage: bool
    rejects: dict[str, int]
    t: float
    aligning: bool
    align_pairs: list
    t_aligned: float | None
    t_align_begin: float
    gnss_rejected: list = field(default_factory=list)


class Tracker:
    """One filter configuration stepped through a :class:`~recordings.model.Recording` (see module doc)."""

    def __init__(self, recording: Recording, config: TrackerConfig | None = None,
                 wminet: DisplacementFixes | None = None) -> None:
        self.rec = recording
        self.cfg = config or TrackerConfig()
        if self.cfg.imu_id not in recording.imus:
            raise ValueError(f"recording {recording.name!r} has no IMU stream {self.cfg.imu_id!r} "
                             f"(has {sorted(recording.imus)})")
        self.geom = ImuGeometry.from_platform(recording.platform, self.cfg.imu_id)
        if (self.cfg.wheel_speed or self.cfg.nhc) and self.geom.role != "wheel":
            raise ValueError("wheel_speed / nhc need a wheel-mounted IMU")
        if self.cfg.heading == "gnss" and self.geom.role != "wheel":
            raise ValueError("heading='gnss' aligns with wheel speed + NHC: it needs a wheel IMU "
                             "(use heading='given' or 'truth' for a chassis IMU)")
        if self.cfg.heading == "gnss" and (recording.gnss is None or len(recording.gnss) < 10):
            raise ValueError("heading='gnss' needs GNSS fixes")
        imu = recording.imus[self.cfg.imu_id]
        self._scan_imu(np.asarray(imu.t, dtype=float), np.asarray(imu.f_s, dtype=float),
                       np.asarray(imu.w_s, dtype=float))
        self.fixes = wminet
        self.switches: dict[str, Any] = {
            "gnss": self.cfg.gnss, "wminet": self.cfg.wminet, "gnss_r_scale": self.cfg.gnss_r_scale,
            "wminet_r_scale": self.cfg.wminet_r_scale, "gnss_outage": False,
            "wheel_speed": self.cfg.wheel_speed, "nhc": self.cfg.nhc, "wminet_mode": self.cfg.wminet_mode,
        }
        lat = recording.origin.lat_deg if recording.origin is not None else 0.0
        omega = None
        if self.cfg.earth_rate:
            phi = math.radians(lat)
            omega = EARTH_RATE * np.array([0.0, math.cos(phi), math.sin(phi)])
        spin = self.geom.axle_b / np.linalg.norm(self.geom.axle_b) if self.geom.role == "wheel" else None
        self.settings = MechanizationSettings(self.cfg.gravity, omega, spin_axis_b=spin,
                                              samples=self.cfg.imu_samples)
        self.ekf: ESEKF | None = None
        self._i_imu = 0
        self._i_evt = 0
        self._hist = HistoryBuffer()
        self._hist_cache: History | None = None
        self._gnss_std_tab: np.ndarray | None = None  # see _gnss_std
        self.updates: list[UpdateRecord] = []
        self.events: list[Event] = []
        self._marks: dict[int, tuple[np.ndarray, float]] = {}
        self._in_outage = False
        self._rejects: dict[str, int] = {}
        self._aligning = False
        self._align_pairs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._t_aligned: float | None = None
        self._align_max_pairs = int(60.0 * 5.0)  # fit over the last ~60 s of 5 Hz fixes
        self._t_align_begin = 0.0
        # consecutive rejected GNSS fixes: t, fix, innovation (horizontal), sigma
        self._gnss_rejected: list[tuple[float, np.ndarray, np.ndarray, float]] = []
        self._wheel_scheduled = bool(self.cfg.wheel_speed or self.cfg.nhc or self.cfg.heading == "gnss")
        self._build_schedule()
        self._t_start = self._start_time()
        self.t = float(self._t_imu[0])

    # --- pickling (parallel replay) ---------------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        """Everything but the recording and the IMU arrays taken from it (see :meth:`reattach`)."""
        state = self.__dict__.copy()
        for k in ("rec", "_t_imu", "_f", "_w"):
            state[k] = None
        state["updates"] = pack_updates(self.updates)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.updates = unpack_updates(state["updates"])

    def reattach(self, recording: Recording) -> None:
        """Give an unpickled Tracker its recording back (the one it was built on) before using it."""
        self.rec = recording
        imu = recording.imus[self.cfg.imu_id]
        self._scan_imu(np.asarray(imu.t, dtype=float), np.asarray(imu.f_s, dtype=float),
                       np.asarray(imu.w_s, dtype=float), log_drops=False)

    # --- IMU stream faults ------------------------------------------------------------------------
    def _scan_imu(self, t: np.ndarray, f: np.ndarray, w: np.ndarray, log_drops: bool = True) -> None:
        """Drop non-finite IMU samples (bridged: the neighbours are integrated across them) and find
        gaps (interval > ``imu_gap_factor`` x the median period: not integrated, see :meth:`_bridge_gap`).

        Sets ``_t_imu``, ``_f``, ``_w`` (the usable samples), ``_gap_idx`` (indices of the first sample
        after each gap) and ``_skip_idx`` / ``_skip_n`` / ``_skip_t`` (dropped samples: index of the next
        usable sample, how many, first time)."""
        good = np.isfinite(t) & np.isfinite(f).all(axis=1) & np.isfinite(w).all(axis=1)
        if good.all():
            self._t_imu, self._f, self._w = t, f, w
            self._skip_idx = np.zeros(0, dtype=int)
            self._skip_n = np.zeros(0, dtype=int)
            self._skip_t = np.zeros(0)
        else:
            n_before = np.cumsum(good) - good
            bad = np.flatnonzero(~good)
            self._skip_idx, first, self._skip_n = np.unique(n_before[bad], return_index=True,
                                                           return_counts=True)
            self._t_imu, self._f, self._w = t[good], f[good], w[good]
            t_bad = t[bad[first]]
            t_next = self._t_imu[np.minimum(self._skip_idx, len(self._t_imu) - 1)]
            self._skip_t = np.where(np.isfinite(t_bad), t_bad, t_next)
            if log_drops:
                log.warning("IMU %s: %d non-finite samples dropped", self.cfg.imu_id, bad.size)
        if len(self._t_imu) < 2:
            raise ValueError(f"IMU stream {self.cfg.imu_id!r} has fewer than 2 usable samples")
        dt = np.diff(self._t_imu)
        self._imu_period = float(np.median(dt))
        self._gap_idx = np.flatnonzero(dt > self.cfg.imu_gap_factor * self._imu_period) + 1

    def _emit_skips(self, i: int, j: int) -> None:
        """Log the dropped non-finite samples just before usable samples i..j-1."""
        si = self._skip_idx
        for a in range(int(np.searchsorted(si, i)), int(np.searchsorted(si, j))):
            n = int(self._skip_n[a])
            self.events.append(Event(float(self._skip_t[a]), f"IMU {self.cfg.imu_id}: {n} non-finite "
                                     f"sample{'s' if n > 1 else ''} skipped (bridged by its neighbours)",
                                     "WARN"))

    def _coast(self, t: float, resume: int | None = None) -> None:
        """Bridge an IMU gap up to ``t`` (an epoch inside it) or, with ``resume``, to that sample.

        Wheel IMU: the wheel centre moves at constant speed along a constant turn (the last yaw rate),
        the heading turns with it and the IMU position / velocity follow from the centre with the
        lever arm; at ``resume`` the attitude (wheel angle, tilt) is re-levelled from that sample's
        specific force (centripetal part of the lever arm removed) at the extrapolated heading, since
        the wheel angle after a gap is unknown. Chassis IMU: constant velocity and body rate. The
        covariance grows with the unknown vehicle acceleration / attitude rate over the gap.
        """
        ekf, cfg, geom = self.ekf, self.cfg, self.geom
        assert ekf is not None
        T = t - ekf.t
        x = ekf.x
        f_r = w_r = None
        if resume is not None:
            f_r, w_r = self._f[resume], self._w[resume]
        x_new = None
        if geom.role == "wheel" and T > 0.0:
            C = dcm1(x.q_nb)
            l_b = geom.lever_b
            w_b = ekf.w_prev - x.b_g
            p_c = x.p_n - C @ l_b
            v_c = x.v_n - C @ np.cross(w_b, l_b)
            r = float((C @ w_b)[2])  # yaw rate [rad/s]
            Rz_half = quat_to_dcm(rotvec_to_quat(np.array([0.0, 0.0, 0.5 * r * T])))
            Rz = Rz_half @ Rz_half
            p_c2, v_c2, C2 = p_c + Rz_half @ v_c * T, Rz @ v_c, Rz @ C
            w2 = w_b
            if resume is not None:
                assert f_r is not None and w_r is not None
                w2 = w_r - x.b_g
                f_grav = f_r - np.cross(w2, np.cross(w2, l_b))
                C_nv = vehicle_dcm(C2, geom)
                C2 = self._triad(f_grav, geom.axle_b, math.atan2(C_nv[1, 0], C_nv[0, 0]))
            x_new = NominalState(p_c2 + C2 @ l_b, v_c2 + C2 @ np.cross(w2, l_b), dcm_to_quat(C2),
                                 x.b_a, x.b_g)
        ekf.coast(t, cfg.gap_accel_std, cfg.gap_att_rate_std, x_new)
        if resume is not None:
            assert f_r is not None and w_r is not None
            ekf.resume(f_r, w_r, cfg.gap_tilt_std if geom.role == "wheel" else None)

    def _bridge_gap(self, g: int) -> None:
        """Samples resume at index g after a gap: bridge to it (see :meth:`_coast`), log the gap."""
        t_g = float(self._t_imu[g])
        t_a = float(self._t_imu[g - 1])
        self._coast(t_g, resume=g)
        extra = ", attitude re-levelled from the accelerometer" if self.geom.role == "wheel" else ""
        self.events.append(Event(t_g, f"IMU {self.cfg.imu_id} gap of {t_g - t_a:.2f} s ({t_a:.2f} -> "
                                      f"{t_g:.2f} s): not integrated, bridged at constant velocity with "
                                      f"inflated covariance{extra}", "WARN"))

    # --- schedule ---------------------------------------------------------------------------------
    def _build_schedule(self) -> None:
        rec, cfg = self.rec, self.cfg
        t0, t1 = float(self._t_imu[0]), float(self._t_imu[-1])
        times, kinds, idx = [], [], []
        if rec.gnss is not None and len(rec.gnss):
            tg = np.asarray(rec.gnss.t, dtype=float)
            times.append(tg)
            kinds.append(np.full(tg.size, _K_GNSS))
            idx.append(np.arange(tg.size))
        if self.geom.role == "wheel" and self._wheel_scheduled:
            tw = np.arange(t0, t1, 1.0 / cfg.wheel_rate_hz)
            times.append(tw)
            kinds.append(np.full(tw.size, _K_WHEEL))
            idx.append(np.arange(tw.size))
        th = np.arange(t0, t1, 1.0 / cfg.history_rate_hz)
        times.append(th)
        kinds.append(np.full(th.size, _K_TICK))
        idx.append(np.arange(th.size))
        if self.fixes is not None and len(self.fixes):
            fx = self.fixes
            n = len(fx)
            times += [np.asarray(fx.t_end, float), np.asarray(fx.t_start, float)]
            kinds += [np.full(n, _K_WM_END), np.full(n, _K_WM_START)]
            idx += [np.arange(n), np.arange(n)]
            if fx.t_frame is not None:
                times.append(np.asarray(fx.t_frame, float))
                kinds.append(np.full(n, _K_WM_START))
                idx.append(np.arange(n) + n)  # marks of the frame times: index + n
        # epochs closer than 1 us are one epoch (0.2 * 3 != 0.6 in floating point)
        t = np.round(np.concatenate(times), 6)
        k = np.concatenate(kinds)
        i = np.concatenate(idx)
        order = np.lexsort((i, k, t))
        self._ev_t, self._ev_k, self._ev_i = t[order], k[order], i[order]

    def _start_time(self) -> float:
        """Time of the first filter state: the end of the rest alignment window."""
        return float(self._t_imu[0]) + self.cfg.align_s

    # --- public API -------------------------------------------------------------------------------
    @property
    def state(self) -> NominalState | None:
        return None if self.ekf is None else self.ekf.x

    @property
    def P(self) -> np.ndarray | None:
        return None if self.ekf is None else self.ekf.P

    @property
    def t_start(self) -> float:
        """When the filter starts producing estimates: the end of the rest window, or for
        ``heading='gnss'`` the moment of the GNSS heading alignment (found by a private dry run when
        this tracker has not got there yet; ``inf`` if it never aligns)."""
        if self.cfg.heading != "gnss":
            return self._t_start
        if self._t_aligned is None:
            dry = Tracker(self.rec, replace(self.cfg, wminet=False), None)
            ev = dry._ev_t
            t = dry._t_start
            while dry._t_aligned is None and t < dry._t_imu[-1]:
                t = min(t + 5.0, float(dry._t_imu[-1]))
                dry.advance_to(t)
            self._t_aligned_dry = dry._t_aligned if dry._t_aligned is not None else math.inf
            del ev
            return self._t_aligned_dry
        return self._t_aligned

    @property
    def finished(self) -> bool:
        return self._i_imu >= len(self._t_imu)

    def set_switch(self, name: str, value: Any) -> None:
        """Change a switch from the current time on: gnss, wminet, gnss_r_scale, wminet_r_scale,
        gnss_outage, wheel_speed, nhc, wminet_mode."""
        if name not in SWITCH_NAMES:
            raise KeyError(f"unknown switch {name!r}; known: {SWITCH_NAMES}")
        if name in ("gnss_r_scale", "wminet_r_scale"):
            value = float(value)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
        elif name == "wminet_mode":
            if value not in ("absolute", "relative"):
                raise ValueError(f"wminet_mode must be 'absolute' or 'relative', got {value!r}")
            if self.ekf is not None:
                self.ekf.drop_all_clones()
        else:
            value = bool(value)
        if (name in ("wheel_speed", "nhc")) and value and self.geom.role != "wheel":
            raise ValueError(f"{name} needs a wheel-mounted IMU")
        old = self.switches.get(name)
        self.switches[name] = value
        if name in ("wheel_speed", "nhc") and value and not self._wheel_scheduled:
            self._wheel_scheduled = True
            self._build_schedule()
            self._i_evt = int(np.searchsorted(self._ev_t, self.t, side="right"))
        if old != value:
            self.events.append(Event(self.t, f"switch {name}: {old} -> {value}"))

    def advance_to(self, t: float) -> None:
        """Process every IMU sample and update epoch with time <= ``t``."""
        t = float(t)
        if self.ekf is None and t >= self._t_start:
            self._initialize()
        if self.ekf is None:
            self.t = max(self.t, min(t, self._t_start))
            return
        ev_t = self._ev_t
        while True:
            j = self._i_evt
            if j < len(ev_t) and ev_t[j] <= t:
                te = float(ev_t[j])
                k = j
                while k < len(ev_t) and ev_t[k] == te:
                    k += 1
                if self._idle_epoch(te, j, k):
                    # nothing to do at te: do not split the IMU block there
                    self._i_evt = k
                    continue
                self._predict_to(te)
                for e in range(j, k):
                    self._apply_event(te, int(self._ev_k[e]), int(self._ev_i[e]))
                self._i_evt = k
                self._record(te)
            else:
                self._predict_to(t)
                break
        self.t = max(self.t, t)

    def _idle_epoch(self, te: float, j: int, k: int) -> bool:
        """True when events j:k at te would change nothing: wheel ticks with wheel aiding off, history
        ticks within one history period of the last recorded epoch."""
        last_t = self._hist.last_t
        for e in range(j, k):
            kind = int(self._ev_k[e])
            if kind == _K_WHEEL:
                if self._aligning or self.switches["wheel_speed"] or self.switches["nhc"]:
                    return False
            elif kind == _K_TICK:
                if self._aligning or last_t is None or te - last_t >= 1.0 / self.cfg.history_rate_hz - 1e-9:
                    return False
            else:
                return False
        return True

    def run(self) -> Tracker:
        """Process the whole recording."""
        self.advance_to(float(self._t_imu[-1]))
        return self

    def snapshot(self) -> TrackerSnapshot:
        return TrackerSnapshot(
            None if self.ekf is None else self.ekf.snapshot(), self._i_imu, self._i_evt, dict(self.switches),
            len(self._hist), len(self.updates), len(self.events),
            {k: (v[0].copy(), v[1]) for k, v in self._marks.items()}, self.ekf is not None, self._in_outage,
            dict(self._rejects), self.t, self._aligning, list(self._align_pairs), self._t_aligned,
            self._t_align_begin, list(self._gnss_rejected),
        )

    def restore(self, s: TrackerSnapshot) -> None:
        if s.ekf is None:
            self.ekf = None
        else:
            if self.ekf is None:
                self._initialize()
            assert self.ekf is not None
            self.ekf.restore(s.ekf)
        self._i_imu, self._i_evt = s.i_imu, s.i_evt
        self.switches = dict(s.switches)
        self._hist.truncate(s.n_hist)
        self._hist_cache = None
        del self.updates[s.n_upd:]
        del self.events[s.n_evt:]
        self._marks = {k: (v[0].copy(), v[1]) for k, v in s.marks.items()}
        self._in_outage = s.in_outage
        self._rejects = dict(s.rejects)
        self._aligning = s.aligning
        self._align_pairs = list(s.align_pairs)
        self._t_aligned = s.t_aligned
        self._t_align_begin = s.t_align_begin
        self._gnss_rejected = list(s.gnss_rejected)
        self.t = s.t

    @property
    def history(self) -> History:
        """Per-epoch arrays (copies); rebuilt only when epochs were added or dropped since the last access."""
        c = self._hist_cache
        if c is None or len(c.t) != len(self._hist):
            self._hist_cache = History(**self._hist.slice(0, len(self._hist)))
        return self._hist_cache

    @property
    def n_epochs(self) -> int:
        """Number of history epochs recorded so far (grows as the tracker advances)."""
        return len(self._hist)

    def history_slice(self, a: int, b: int, fields: tuple[str, ...] = _HIST_FIELDS) -> dict[str, np.ndarray]:
        """Epochs ``a:b`` of the history as arrays, converting only that slice (cheap to poll
        incrementally, unlike :attr:`history`, which materializes everything)."""
        unknown = set(fields) - set(_HIST_FIELDS)
        if unknown:
            raise KeyError(f"unknown history fields {sorted(unknown)}; known: {_HIST_FIELDS}")
        return self._hist.slice(a, b, fields)

    def counts(self) -> dict[str, dict[str, int]]:
        """Accepted and rejected update counts per kind."""
        acc: dict[str, int] = {}
        rej: dict[str, int] = {}
        for u in self.updates:
            d = acc if u.accepted else rej
            d[u.kind] = d.get(u.kind, 0) + 1
        return {"accepted": acc, "rejected": rej}

    # --- internals --------------------------------------------------------------------------------
    def _predict_to(self, t: float) -> None:
        assert self.ekf is not None
        j = int(np.searchsorted(self._t_imu, t, side="right"))
        i = self._i_imu
        gaps = self._gap_idx
        if gaps.size == 0:
            while i < j:
                k = min(j, i + MAX_BLOCK)
                self.ekf.predict(self._t_imu[i:k], self._f[i:k], self._w[i:k])
                i = k
        else:
            while i < j:
                a = int(np.searchsorted(gaps, i))
                g = int(gaps[a]) if a < gaps.size else j
                if g == i:
                    self._bridge_gap(i)
                    i += 1
                    continue
                k = min(j, i + MAX_BLOCK, g)
                self.ekf.predict(self._t_imu[i:k], self._f[i:k], self._w[i:k])
                i = k
            a = int(np.searchsorted(gaps, j))
            if a < gaps.size and gaps[a] == j and t > self.ekf.t:
                self._coast(t)  # an epoch inside a gap
        if self._skip_idx.size:
            self._emit_skips(self._i_imu, j)
        self._i_imu = max(self._i_imu, j)
        self._drain_notes()

    def _gnss_blocked(self, t: float) -> bool:
        in_cfg = any(a <= t < b for a, b in self.cfg.gnss_outages)
        outage = in_cfg or bool(self.switches["gnss_outage"])
        if outage != self._in_outage:
            self._in_outage = outage
            self.events.append(Event(t, "GNSS outage started" if outage else "GNSS outage ended", "WARN"))
        return outage or not self.switches["gnss"]

    def _apply_event(self, t: float, kind: int, i: int) -> None:
        if kind == _K_GNSS:
            if not self._gnss_blocked(t):
                if self._aligning:
                    self._collect_alignment_fix(t, i)
                else:
                    self._update(t, self._gnss_measurement(t, i))
        elif kind == _K_WHEEL:
            if self.switches["wheel_speed"] or self._aligning:
                self._update(t, wheel_speed(self.ekf.x, self.geom, self.ekf.w_prev, self.cfg.wheel_speed_std))
            if self.switches["nhc"] or self._aligning:
                std_v = self.cfg.nhc_std[1] if self.cfg.nhc_vertical else None
                self._update(t, nhc(self.ekf.x, self.geom, self.ekf.w_prev, self.cfg.nhc_std[0], std_v))
        elif kind == _K_WM_START and not self._aligning:
            self._wminet_start(t, i)
        elif kind == _K_WM_END and not self._aligning:
            self._wminet_end(t, i)

    def _update(self, t: float, m: Measurement, kind: str | None = None) -> UpdateRecord | None:
        """Gated update. After ``gate_max_rejects`` consecutive rejections of GNSS fixes a wheel-IMU
        filter is considered lost and re-aligns its heading (see :meth:`_start_realign`); any other
        kind re-opens its gate once."""
        assert self.ekf is not None
        k = kind or m.kind
        n_rej = self._rejects.get(k, 0)
        may_realign = (k == "gnss" and self.geom.role == "wheel" and self.cfg.gate_prob is not None
                       and self.cfg.realign)
        if may_realign and n_rej >= self.cfg.gate_max_rejects and self._gnss_lost(t):
            self._rejects[k] = 0
            self._gnss_rejected = []
            self._start_realign(t, n_rej)
            return None
        gate = self.cfg.gate_prob if n_rej < self.cfg.gate_max_rejects or may_realign else None
        if gate is None and self.cfg.gate_prob is not None:
            self.events.append(Event(t, f"{k}: {n_rej} consecutive rejections, gate re-opened", "WARN"))
        rec = self.ekf.update(k, m.z, m.h, m.H, m.R, gate_prob=gate, t=t)
        self.updates.append(rec)
        self._drain_notes()
        if rec.accepted:
            self._rejects[k] = 0
            if k == "gnss":
                self._gnss_rejected = []
        elif rec.reason:  # refused before gating (NaN/Inf): says nothing about the filter, not counted
            self.events.append(Event(t, f"{rec.kind} update rejected ({rec.reason})", "WARN"))
        else:
            self._rejects[k] = n_rej + 1
            if may_realign:
                sig = math.sqrt(0.5 * (float(m.R[0, 0]) + float(m.R[1, 1])))
                self._gnss_rejected.append((t, rec.z[:2].copy(), rec.innovation[:2].copy(), sig))
                del self._gnss_rejected[:-self._align_max_pairs]
            gate_txt = "no gate" if rec.gate is None else f"> {rec.gate:.1f}"
            self.events.append(Event(t, f"{rec.kind} update rejected (NIS {rec.nis:.1f} {gate_txt})", "WARN"))
        return rec

    def _gnss_lost(self, t: float) -> bool:
        """Evidence that the filter (not GNSS) is wrong, from the consecutive rejected fixes.

        They must be consistent with each other: every step between consecutive ones is drivable (at
        most ``GNSS_MAX_SPEED`` plus 4 sigma of the two fixes), so they describe one path rather than
        scattered outliers. Then the filter is lost when its innovations drift (mean of the last three
        vs the first three differ by > 6 sigma of a fix: the filter runs away from that path), or when
        the rejections have lasted ``realign_min_s`` (a constant offset: a GNSS jump shorter than that
        is bridged by dead reckoning, a longer one is taken as the filter's error)."""
        rej = self._gnss_rejected
        if len(rej) < 6:
            return False
        tt = np.array([r[0] for r in rej])
        Z = np.array([r[1] for r in rej])
        Y = np.array([r[2] for r in rej])
        sig = np.array([r[3] for r in rej])
        step = np.linalg.norm(np.diff(Z, axis=0), axis=1)
        allowed = GNSS_MAX_SPEED * np.diff(tt) + 4.0 * np.sqrt(2.0) * np.hypot(sig[1:], sig[:-1])
        if not np.all(step <= allowed):
            return False
        drift = float(np.linalg.norm(Y[-3:].mean(axis=0) - Y[:3].mean(axis=0)))
        return drift > 6.0 * float(sig.mean()) or t - tt[0] >= self.cfg.realign_min_s

    def _drain_notes(self) -> None:
        """Move the ESEKF's repair notes (covariance repairs) into the event log."""
        assert self.ekf is not None
        if self.ekf.notes:
            self.events.extend(Event(t, text, "WARN") for t, text in self.ekf.notes)
            self.ekf.notes.clear()

    def _gnss_std(self, i: int) -> np.ndarray:
        """1-sigma E, N, U of fix i [m]: the config's, else the fix's own when valid, else the default;
        times sqrt of the current R inflation. The per-fix choice is made once for all fixes."""
        tab = self._gnss_std_tab
        if tab is None:
            g = self.rec.gnss
            assert g is not None
            n = len(g)
            if self.cfg.gnss_std is not None:
                tab = np.broadcast_to(np.asarray(self.cfg.gnss_std, dtype=float), (n, 3)).copy()
            else:
                tab = np.broadcast_to(np.asarray(self.cfg.gnss_default_std, dtype=float), (n, 3)).copy()
                if g.std_n is not None:
                    own = np.asarray(g.std_n, dtype=float)
                    ok = np.all(np.isfinite(own) & (own > 0), axis=1)
                    tab[ok] = own[ok]
            self._gnss_std_tab = tab
        return tab[i] * math.sqrt(self.switches["gnss_r_scale"])

    def _gnss_measurement(self, t: float, i: int) -> Measurement:
        g = self.rec.gnss
        assert g is not None and self.ekf is not None
        return gnss_position(self.ekf.x, self.geom, g.p_n[i], self._gnss_std(i), dt=t - self.ekf.t)

    def _wminet_R(self, i: int, yaw: float | None) -> np.ndarray:
        fx = self.fixes
        assert fx is not None
        R = np.asarray(fx.cov[i], dtype=float) if fx.cov is not None else np.eye(2) * self.cfg.wminet_std**2
        if yaw is not None:
            C = rot2(yaw)
            R = C @ R @ C.T
        return R * self.switches["wminet_r_scale"]

    def _wminet_start(self, t: float, i: int) -> None:
        """Remember the wheel centre (and yaw) at a window start; clone it in relative mode."""
        assert self.ekf is not None
        x = self.ekf.x
        geom = self.geom
        if geom.role == "wheel":  # centre, its Jacobian and C_nv in one compiled call
            p_c, H_c, C_nv = point_position_wheel(x.p_n, x.q_nb, geom.lever_b, geom.axle_b, _ZERO3)
            p_xy, H = p_c[:2], H_c[:2]
        else:
            p_xy, H = wheel_centre_xy(x, geom)
            C_nv = vehicle_dcm(dcm1(x.q_nb), geom)
        dt = t - self.ekf.t
        p_xy = p_xy + x.v_n[:2] * dt
        yaw = math.atan2(C_nv[1, 0], C_nv[0, 0])
        self._marks[i] = (p_xy, yaw)
        fx = self.fixes
        assert fx is not None
        if i < len(fx) and self.switches["wminet"] and self.switches["wminet_mode"] == "relative":
            key = f"wm{i}"
            self.ekf.add_clone(key, p_xy, -H, {"t": t})

    def _frame_yaw(self, i: int, start_mark: tuple[np.ndarray, float]) -> float | None:
        """Filter yaw at the frame time of fix i (its window start unless ``t_frame`` is given)."""
        fx = self.fixes
        assert fx is not None
        if fx.frame == "n":
            return None
        if fx.t_frame is None:
            return start_mark[1]
        mark = self._marks.get(i + len(fx))
        return None if mark is None else mark[1]

    def _wminet_end(self, t: float, i: int) -> None:
        assert self.ekf is not None and self.fixes is not None
        fx = self.fixes
        key = f"wm{i}"
        has_clone = any(c.key == key for c in self.ekf.clones)
        mark = self._marks.pop(i, None)
        try:
            if not self.switches["wminet"] or mark is None:
                return
            yaw = self._frame_yaw(i, mark)
            if fx.frame == "v" and yaw is None:
                return
            d = np.asarray(fx.d[i], dtype=float)
            d_n = d if yaw is None else rot2(yaw) @ d
            R = self._wminet_R(i, yaw)
            x = self.ekf.x
            dt = t - self.ekf.t
            if self.switches["wminet_mode"] == "relative":
                if not has_clone:
                    return
                col, c = self.ekf.clone_index(key)
                m = relative_displacement(x, self.geom, c.value, col, self.ekf.dim, d_n, R)
                m.h = m.h + x.v_n[:2] * dt
                self._update(t, m)
            elif yaw is None:  # frame "n": the paper's plain position update
                m = wminet_position(x, self.geom, mark[0] + d_n, R)
                m.h = m.h + x.v_n[:2] * dt
                m.H[0, 3] -= dt
                m.H[1, 4] -= dt
                self._update(t, m)
            else:  # frame "v": the fix depends on the heading, so H carries the attitude term
                dyaw = vehicle_yaw(x.q_nb, self.geom) - yaw
                m = wminet_position_vehicle(x, self.geom, mark[0], d, dyaw, R)
                m.h = m.h + x.v_n[:2] * dt
                m.H[0, 3] -= dt
                m.H[1, 4] -= dt
                self._update(t, m)
        finally:
            if has_clone:
                self.ekf.drop_clone(key)
            if fx.t_frame is not None:
                self._marks.pop(i + len(fx), None)

    def _record(self, t: float) -> None:
        assert self.ekf is not None
        h = self._hist
        if self._aligning or (h.n and h.last_t >= t):
            return
        x = self.ekf.x
        geom = self.geom
        if geom.role == "wheel":  # the reference point, its Jacobian and C_nv in one compiled call
            p_ref, H, C_nv = point_position_wheel(x.p_n, x.q_nb, geom.lever_b, geom.axle_b, -geom.point_v)
        else:
            p_ref, H = point_position(x, geom, np.zeros(3))
            C_nv = vehicle_dcm(dcm1(x.q_nb), geom)
        dt = t - self.ekf.t
        P = self.ekf.P
        k, a = h.append()
        a["t"][k] = t
        a["p_n"][k] = p_ref + x.v_n * dt
        a["P_pp"][k] = H @ P @ H.T
        a["v_n"][k] = x.v_n
        a["yaw"][k] = math.atan2(C_nv[1, 0], C_nv[0, 0])
        a["q_nb"][k] = x.q_nb
        a["b_a"][k] = x.b_a
        a["b_g"][k] = x.b_g
        a["P_diag"][k] = P.diagonal()
        a["p_imu"][k] = x.p_n

    # --- initialization ---------------------------------------------------------------------------
    def _truth_yaw(self, t: float) -> float:
        tr = self.rec.truth
        if tr is None:
            raise ValueError("heading='truth' needs ground truth in the recording")
        if tr.yaw is not None:
            yaw = np.unwrap(np.asarray(tr.yaw, float))
        elif tr.q_nv is not None:
            C = quat_to_dcm(np.asarray(tr.q_nv, float))
            yaw = np.unwrap(np.arctan2(C[:, 1, 0], C[:, 0, 0]))
        else:
            raise ValueError("heading='truth' needs truth yaw or q_nv")
        return float(wrap_angle(np.interp(t, tr.t, yaw)))

    def _initialize(self) -> None:
        cfg, geom = self.cfg, self.geom
        t_imu = self._t_imu
        k_al = int(np.searchsorted(t_imu, t_imu[0] + cfg.align_s, side="right"))
        k_al = max(k_al, 1)
        f_mean = self._f[:k_al].mean(axis=0)
        w_mean = self._w[:k_al].mean(axis=0)
        if np.linalg.norm(self._w[:k_al] - w_mean, axis=1).max() > 0.2:
            self.events.append(Event(float(t_imu[k_al - 1]), "alignment window is not at rest", "WARN"))
        b_g = w_mean.copy() if cfg.gyro_bias_from_rest else np.zeros(3)
        k0 = k_al - 1
        yaw_std = cfg.init.yaw_std
        if cfg.heading == "gnss":
            yaw0 = 0.0  # arbitrary until the GNSS alignment (see _try_align)
            self._aligning = True
            self._t_align_begin = float(t_imu[k0])
        elif cfg.heading == "truth":
            yaw0 = self._truth_yaw(float(t_imu[k0]))
        else:
            yaw0 = float(cfg.initial_yaw)  # type: ignore[arg-type]
        C_nb = self._triad(f_mean, geom.axle_b if geom.role == "wheel" else geom.C_bv[:, 1], yaw0)
        q_nb = dcm_to_quat(C_nb)
        x = NominalState(np.zeros(3), np.zeros(3), q_nb, np.zeros(3), b_g)
        p_fix = self._initial_fix(float(t_imu[k0]))
        if p_fix is not None:
            p_ant, _ = point_position(x, geom, geom.antenna_v)
            x.p_n = p_fix - p_ant
        elif self.rec.truth is not None:
            tr = self.rec.truth
            p_ref = np.array([np.interp(t_imu[k0], tr.t, tr.p_n[:, a]) for a in range(3)])
            x.p_n = p_ref - point_position(x, geom, np.zeros(3))[0]
            self.events.append(Event(float(t_imu[k0]), "no GNSS fix: position from truth", "WARN"))
        init = replace(cfg.init, yaw_std=max(yaw_std, 1e-6))
        P0 = init.P0()
        if cfg.gyro_bias_from_rest:
            P0[12:15, 12:15] = np.eye(3) * cfg.rest_gyro_bias_std**2
        self.ekf = ESEKF(x, P0, float(t_imu[k0]), self._f[k0], self._w[k0], cfg.noise, self.settings,
                         cfg.discretization, repair_indefinite=True)
        self._i_imu = k0 + 1
        self._i_evt = int(np.searchsorted(self._ev_t, t_imu[k0], side="right"))
        self.t = float(t_imu[k0])
        if self._aligning:
            self.events.append(Event(self.t, "filter initialized, heading unknown: aligning with GNSS "
                                             "(wheel speed + NHC aiding until aligned)"))
        else:
            msg = f"{math.degrees(yaw0):.1f} deg, sigma {math.degrees(yaw_std):.1f} deg"
            self.events.append(Event(self.t, f"filter initialized ({cfg.heading} heading {msg})"))
            self._t_aligned = self.t
        self._record(self.t)

    def _start_realign(self, t: float, n_rej: int) -> None:
        """The filter lost GNSS (fixes rejected ``n_rej`` times in a row, e.g. after a long outage of a
        GNSS-only configuration): reset velocity to the wheel speed along the current axle heading,
        inflate P and redo the GNSS heading alignment (wheel speed + NHC aided; no history meanwhile)."""
        assert self.ekf is not None
        x = self.ekf.x
        C_nb = dcm1(x.q_nb)
        C_nv = vehicle_dcm(C_nb, self.geom)
        u = self.geom.radius * float(self.geom.axle_b @ (self.ekf.w_prev - x.b_g))
        x.v_n = C_nv @ np.array([u, 0.0, 0.0])
        P = self.ekf.P.copy()
        P[0:6, :] = 0.0
        P[:, 0:6] = 0.0
        P[0:3, 0:3] = np.eye(3) * 100.0**2
        P[3:6, 3:6] = np.eye(3) * 0.5**2
        P[8, :] = 0.0
        P[:, 8] = 0.0
        P[8, 8] = 1.0
        self.ekf.drop_all_clones()
        self.ekf.kf.P = P
        self.ekf.check("re-alignment", t)
        self._aligning = True
        self._align_pairs = []
        self._t_align_begin = t
        self.events.append(Event(t, f"GNSS rejected {n_rej} times in a row: filter lost, re-aligning the "
                                    "heading with GNSS (wheel speed + NHC aiding)", "WARN"))

    # --- heading alignment from GNSS ----------------------------------------------------------------
    def _collect_alignment_fix(self, t: float, i: int) -> None:
        """While aligning: pair the fix with the filter's (yaw-unknown) antenna estimate; try to align."""
        assert self.ekf is not None and self.rec.gnss is not None
        x = self.ekf.x
        q, _ = point_position(x, self.geom, self.geom.antenna_v)
        q = q + x.v_n * (t - self.ekf.t)
        self._align_pairs.append((q, np.asarray(self.rec.gnss.p_n[i], dtype=float), self._gnss_std(i)))
        if len(self._align_pairs) > self._align_max_pairs:
            del self._align_pairs[0]
        self._try_align(t)

    def _try_align(self, t: float) -> None:
        """2D rigid fit (Kabsch) of the dead-reckoned antenna path to the fixes; align when good enough.

        Wheel speed + NHC keep the filter's velocity right in the vehicle frame during alignment, so its
        path is the true path rotated by the unknown heading offset. The fit gives the rotation ``delta``
        and its 1-sigma ``sigma_h / sqrt(sum |q_i - q_mean|^2)``.
        """
        assert self.ekf is not None
        pairs = self._align_pairs
        if len(pairs) < 10:
            return
        Q = np.array([a for a, _, _ in pairs])
        Pf = np.array([b for _, b, _ in pairs])
        sig_h = float(np.mean([s[0] for _, _, s in pairs]))
        keep = np.ones(len(Q), dtype=bool)
        for _ in range(2):  # fit, drop fixes more than 4 sigma off the fitted path, refit
            qm, pm = Q[keep].mean(axis=0), Pf[keep].mean(axis=0)
            qc = Q[keep, :2] - qm[:2]
            pc = Pf[keep, :2] - pm[:2]
            spread2 = float(np.sum(qc * qc))
            if spread2 <= 0.0:
                return
            H = qc.T @ pc
            delta = math.atan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1])
            R3 = quat_to_dcm(rotvec_to_quat(np.array([0.0, 0.0, delta])))
            T = pm - R3 @ qm
            res = np.linalg.norm((Q @ R3.T + T - Pf)[:, :2], axis=1)
            new_keep = res < 4.0 * math.sqrt(2.0) * sig_h
            if new_keep.sum() < 10 or np.array_equal(new_keep, keep):
                break
            keep = new_keep
        sigma = sig_h / math.sqrt(spread2)
        timeout = t - self._t_align_begin > self.cfg.align_timeout_s
        if sigma > self.cfg.align_sigma and not (timeout and sigma < math.radians(30.0)):
            return
        x = self.ekf.x
        speed = float(np.linalg.norm(x.v_n[:2]))
        x_new = NominalState(R3 @ x.p_n + T, R3 @ x.v_n, dcm_to_quat(R3 @ dcm1(x.q_nb)), x.b_a, x.b_g)
        Rb = np.eye(15)
        for sl in (slice(0, 3), slice(3, 6), slice(6, 9)):
            Rb[sl, sl] = R3
        P = Rb @ self.ekf.P @ Rb.T
        P[0:3, :] = 0.0
        P[:, 0:3] = 0.0
        P[8, :] = 0.0
        P[:, 8] = 0.0
        std = pairs[-1][2]
        P[0:3, 0:3] = np.diag(std**2)
        P[8, 8] = sigma**2
        P[3:5, 3:5] += np.eye(2) * (sigma * speed) ** 2
        self.ekf.x = x_new
        self.ekf.kf.P = 0.5 * (P + P.T)
        self.ekf.drop_all_clones()
        self.ekf.check("GNSS heading alignment", t)
        self._aligning = False
        self._align_pairs = []
        if self._t_aligned is None:
            self._t_aligned = t
        used = f"{int(keep.sum())} of {len(Q)} fixes"
        self.events.append(Event(t, f"heading aligned from GNSS: rotated {math.degrees(delta):.1f} deg, "
                                    f"sigma {math.degrees(sigma):.1f} deg ({used})"))

    def _initial_fix(self, t: float) -> np.ndarray | None:
        g = self.rec.gnss
        if g is None or len(g) == 0:
            return None
        tg = np.asarray(g.t, float)
        k = int(np.searchsorted(tg, t, side="right")) - 1
        if k < 0:
            k = 0
        return np.asarray(g.p_n[k], dtype=float)

    @staticmethod
    def _triad(f_b: np.ndarray, axle_b: np.ndarray, yaw: float) -> np.ndarray:
        """C_nb from the up direction (mean specific force at rest) and the axle (horizontal, left of yaw)."""
        u_b = f_b / np.linalg.norm(f_b)
        t2b = np.cross(u_b, axle_b)
        t2b /= np.linalg.norm(t2b)
        Mb = np.column_stack([u_b, t2b, np.cross(u_b, t2b)])
        u_n = np.array([0.0, 0.0, 1.0])
        a_n = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        t2n = np.cross(u_n, a_n)
        t2n /= np.linalg.norm(t2n)
        Mn = np.column_stack([u_n, t2n, np.cross(u_n, t2n)])
        return Mn @ Mb.T
