"""WID car trial loader: a published trial directory -> one :class:`~recordings.model.Recording`.

What it does, in order (details in the helper modules):

1. Parse the nine Xsens DOT files and GNSS.csv as published and repair bad rows
   (:mod:`recordings.wid_csv`); every repair is counted in ``provenance.repairs`` as
   ``"<file>.<rule>"`` (keys with a zero count are left out).
2. Estimate the clocks from the signals (:mod:`recordings.wid_align`): the offset between the two DOT
   sync groups (``t_B = t_A + OFF``, left/right spin-rate fit) and the B-clock time ``T0`` of GNSS row 0
   (GNSS-unit vs CAR yaw rate). The time base of the recording is the **group-B DOT SampleTimeFine in
   seconds** (the clock of IMU3, IMU4, their radial DOTs and CAR); GNSS row ``i`` is at ``T0 + 0.01 i``.
3. Geometry (:mod:`recordings.wid_geometry`): rolling radii, tracks, wheelbase and the antenna's place
   relative to the rear axle, estimated from the trial (``WidConfig.geometry = "estimate"``) or taken
   from the calibrated values below (``"configured"``).
4. Ground truth = the distinct 5 Hz RTK fixes, moved from the antenna to the vehicle-frame origin (centre
   of the rear axle at wheel-centre height). The GNSS measurement stream is a separate object: the fixes
   themselves, or truth degraded by :func:`recordings.gnss_model.apply_gnss_model` (seeded).

IMU ids: IMU1 = "FR", IMU2 = "RR", IMU3 = "FL", IMU4 = "RL" (hub DOTs), ``IMUn_radial`` = "<wheel>_radial"
(off-axis DOT on the same wheel), CAR = "chassis". Hub sensors: z points outboard, so forward rolling is
``w_z > 0`` on the left and ``< 0`` on the right; the in-plane phase (x_s at wheel angle 0) is arbitrary.
"""

from __future__ import annotations

import datetime as _dt
import logging
import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np

from recordings.conventions import geodetic_to_enu
from recordings.gnss_model import GnssErrorModel, apply_gnss_model
from recordings.model import (
    GeodeticOrigin,
    GnssStream,
    GroundTruth,
    ImuStream,
    Platform,
    Provenance,
    Recording,
    RecordingError,
    to_jsonable,
)
from recordings.platforms import WID_CAR_ANTENNA_V, wid_car
from recordings.wid_align import estimate_gnss_start, estimate_group_offset, lowpass_at, scan_lag
from recordings.wid_csv import (
    DOT_STEP_US,
    MAX_FILL_SAMPLES,
    DotClean,
    clean_dot_samples,
    fill_nonfinite,
    gnss_fix_rows,
    read_dot_csv,
    read_gnss_csv,
    snap_fix_rows,
)
from recordings.wid_geometry import (
    chassis_yaw_rate,
    estimate_antenna_offset,
    estimate_radius,
    estimate_track,
    estimate_wheelbase,
    fix_noise_std,
    fix_velocity,
    spin_plane_offset,
    truth_from_fixes,
)

log = logging.getLogger(__name__)

FILE_TO_ID: dict[str, str] = {
    "IMU1": "FR", "IMU2": "RR", "IMU3": "FL", "IMU4": "RL",
    "IMU1_radial": "FR_radial", "IMU2_radial": "RR_radial",
    "IMU3_radial": "FL_radial", "IMU4_radial": "RL_radial",
    "CAR": "chassis",
}
"""DOT file stem -> wekf IMU id (wheel assignment inferred from the signals, see DATA.md)."""
HUB_FILES = ("IMU1", "IMU2", "IMU3", "IMU4")
RADIAL_FILES = ("IMU1_radial", "IMU2_radial", "IMU3_radial", "IMU4_radial")
GROUP_A = frozenset({"IMU1", "IMU2", "IMU1_radial", "IMU2_radial"})
"""DOT sync group A (right side); every other DOT is in group B, whose clock is the time base."""
WHEEL_OF = {"IMU1": "FR", "IMU2": "RR", "IMU3": "FL", "IMU4": "RL"}
GNSS_ROW_DT = 0.01
"""GNSS.csv rows are 100 Hz (the Timestamp column's 0.1 s steps are wrong, see DATA.md)."""
DOT_RATE_HZ = 1e6 / DOT_STEP_US
RTK_NOTE = "RTK fixes as recorded (distinct positions of GNSS.csv); the receiver reports no std or quality"
RTK_STD_FLOOR_M = (0.05, 0.05, 0.10)
"""Smallest 1-sigma E, N, U [m] given to a raw RTK fix (GNSS.csv reports no accuracy).

A fix's std is the loader's measurement of the fixes' noise (:func:`recordings.wid_geometry.fix_noise_std`,
~5 mm per axis on the cm-level trials 02 and 08) but at least this. That measurement sees only the
fast part of the error, and a fix is a fix of the antenna, whose place on the car the recording knows
to ~5 cm horizontally (an antenna estimate is used only with std < 5 cm; trials 02 and 08 put x at
0.51 and 0.33 m) and not at all vertically (z is assumed): a std below that would claim more than the
recording knows. Fix times after snapping to the 5 Hz epochs are good to a few ms (~2 cm at 7 m/s)."""

@dataclass(frozen=True)
class WidConfig:
    """Options of :func:`load_wid_trial` beyond the common keywords.

    geometry:  "estimate" radii / tracks / wheelbase from the trial, or "configured" (values below).
    antenna:   "estimate" the antenna's x / y offset from the rear axle from the trial, or "configured".
    radii:     calibrated effective rolling radii [m] (DATA.md, on path length of 02+04+08).
    rear_track, front_track, wheelbase: [m]; tracks from DATA.md's ranges, wheelbase DATA.md's 2.5 m.
    antenna_v: configured antenna position in the vehicle frame [m]: x, y = the inverse-variance mean
               of this loader's estimates on the cm-level RTK trials 02 (x 0.51 +- 0.04, y -0.21 +- 0.04)
               and 08 (x 0.33 +- 0.08, y -0.18 +- 0.08); z is ASSUMED (roof of a Skoda Roomster, 1.61 m
               high, above wheel centres at 0.29 m) and not estimated in either mode.
    snap_fixes: put fix times on the receiver's regular 5 Hz epoch grid (arrival rows jitter by 1-2
               rows around a fixed phase); see :func:`recordings.wid_csv.snap_fix_rows`.
    fix_latency_s: subtract from every GNSS fix time. The lag of GNSS speed behind the wheel speed is
               estimated and reported either way (``estimates.gnss_fixes.speed_lag``); it is applied only
               when this is set.
    wheelbase_range: an estimated wheelbase outside this range is not used (ill-conditioned fit).
    With ``"estimate"``, each estimate must also pass a plausibility gate (see the loader's code comment:
    small autocorrelation-inflated std, close to the configured value) or the configured value is used.
    """

    geometry: Literal["estimate", "configured"] = "estimate"
    antenna: Literal["estimate", "configured"] = "estimate"
    radii: tuple[tuple[str, float], ...] = (("FR", 0.2886), ("RR", 0.2930), ("FL", 0.2884), ("RL", 0.2926))
    rear_track: float = 1.455
    front_track: float = 1.41
    wheelbase: float = 2.5
    antenna_v: tuple[float, float, float] = WID_CAR_ANTENNA_V
    snap_fixes: bool = True
    fix_latency_s: float = 0.0
    wheelbase_range: tuple[float, float] = (2.2, 3.0)
    lowpass_hz: float = 2.0
    group_search_s: float = 5.0
    gnss_search_s: float = 30.0
    still_spin_dps: float = 3.0
    straight_yaw_rate: float = 0.02
    min_speed: float = 1.0

    def __post_init__(self) -> None:
        if self.geometry not in ("estimate", "configured"):
            raise ValueError(f"WidConfig.geometry must be 'estimate' or 'configured', got {self.geometry!r}")
        if self.antenna not in ("estimate", "configured"):
            raise ValueError(f"WidConfig.antenna must be 'estimate' or 'configured', got {self.antenna!r}")
        radii = dict(self.radii)
        if set(radii) != {"FR", "RR", "FL", "RL"} or not all(0.1 < r < 1.0 for r in radii.values()):
            raise ValueError(f"WidConfig.radii needs FR, RR, FL, RL in (0.1, 1) m, got {self.radii!r}")
        for name in ("rear_track", "front_track", "wheelbase"):
            if not 0.5 < getattr(self, name) < 5.0:
                raise ValueError(f"WidConfig.{name} = {getattr(self, name)!r} m is implausible")
        if len(self.antenna_v) != 3 or not np.all(np.isfinite(self.antenna_v)):
            raise ValueError(f"WidConfig.antenna_v must be 3 finite numbers, got {self.antenna_v!r}")


@dataclass
class _Dot:
    file: str
    clean: DotClean
    t: np.ndarray  # recording time base [s]
    f_s: np.ndarray
    w_s: np.ndarray  # [rad/s]


def _read_dot(trial: Path, stem: str) -> tuple[str, DotClean]:
    path = trial / f"{stem}.csv"
    table = read_dot_csv(path)
    try:
        clean = clean_dot_samples(table.packet, table.stf_us, table.acc, table.gyr_dps, table.status)
    except RecordingError as exc:
        raise RecordingError(exc.problem, file=str(path), stream=FILE_TO_ID[stem]) from exc
    return str(path), clean


def wid_platform(
    radii: dict[str, float],
    rear_track: float,
    front_track: float,
    wheelbase: float,
    antenna_v: np.ndarray,
    spin_offsets: dict[str, tuple[float, float]] | None = None,
    include_radial: bool = True,
    include_car: bool = True,
) -> Platform:
    """The WID car platform of one trial: :func:`recordings.platforms.wid_car` (sensor layout, mounting,
    origin at the rear-axle centre at wheel-centre height) with this trial's geometry put in.

    Replaced: wheel radii and centres (tracks, wheelbase), ``track_width`` (= rear track), the antenna,
    and the in-plane place of each wheel DOT (hub and radial) relative to its axle, ``spin_offsets``:
    IMU id -> (x, y) in its sensor frame (:func:`recordings.wid_geometry.spin_plane_offset`; the profile's
    outboard offset along the axle is kept). The chassis lever arm stays the profile's nominal guess.
    """
    base = wid_car(radial=include_radial, rate_hz=DOT_RATE_HZ)
    centers = {
        "RL": np.array([0.0, rear_track / 2.0, 0.0]),
        "RR": np.array([0.0, -rear_track / 2.0, 0.0]),
        "FL": np.array([wheelbase, front_track / 2.0, 0.0]),
        "FR": np.array([wheelbase, -front_track / 2.0, 0.0]),
    }
    wheels = tuple(replace(w, center_v=centers[w.position], radius=float(radii[w.position]))
                   for w in base.wheels)
    imus = []
    for spec in base.imus:
        if spec.id == "chassis" and not include_car:
            continue
        if spec.role == "wheel" and spin_offsets and spec.id in spin_offsets:
            C = np.asarray(spec.C_mount, dtype=np.float64)
            lever_s = C.T @ np.asarray(spec.lever_arm, dtype=np.float64)  # sensor frame, z = axle
            lever_s[0], lever_s[1] = spin_offsets[spec.id]
            spec = replace(spec, lever_arm=C @ lever_s)
        imus.append(spec)
    return replace(
        base,
        wheels=wheels,
        track_width=float(rear_track),
        wheelbase=float(wheelbase),
        imus=tuple(imus),
        gnss_antenna_v=np.asarray(antenna_v, dtype=np.float64).copy(),
        description=(
            "WID Skoda Roomster, geometry of this trial: radii "
            + " ".join(f"{w} {radii[w]:.4f}" for w in ("FL", "FR", "RL", "RR"))
            + f" m, rear track {rear_track:.3f} m, front track {front_track:.3f} m, wheelbase "
            f"{wheelbase:.3f} m, antenna {np.round(antenna_v, 3).tolist()} m; origin = rear-axle centre at "
            "wheel-centre height; hub + radial DOT per wheel (z outboard), body DOT x right / y forward / "
            "z up (see provenance.estimates.geometry_used for sources)."
        ),
    )


def _axle_tilt(w_s: np.ndarray, min_rate: float = 5.0) -> float:
    """Angle between the sensor z axis and the mean spin axis [rad]."""
    m = np.linalg.norm(w_s, axis=1) > min_rate
    if m.sum() < 50:
        return float("nan")
    u = w_s[m] / np.linalg.norm(w_s[m], axis=1, keepdims=True) * np.sign(w_s[m, 2:3])
    u = u.mean(axis=0)
    return float(np.arccos(np.clip(abs(u[2]) / np.linalg.norm(u), -1.0, 1.0)))


def load_wid_trial(
    trial_dir: str | Path,
    *,
    gnss_model: GnssErrorModel | None = None,
    seed: int = 0,
    include_radial: bool = True,
    include_car: bool = True,
    config: WidConfig | None = None,
) -> Recording:
    """Load one WID car trial directory (as published) into a :class:`Recording`.

    gnss_model:     None: the GNSS stream is the RTK fixes themselves; otherwise truth antenna track
                    degraded by this model with ``np.random.default_rng(seed)``.
    include_radial: add the four off-axis DOTs ("FR_radial", ...). They are read in any case: the clock
                    alignment uses their left/right pairs too, so it does not depend on this flag.
    include_car:    add the body DOT ("chassis"). It is read in any case (alignment, yaw rate).
    config:         :class:`WidConfig` (geometry / antenna estimated or configured, thresholds).
    Raises :class:`RecordingError` naming file, line and problem for missing or malformed input.
    """
    t_start_wall = time.perf_counter()
    cfg = config or WidConfig()
    trial = Path(trial_dir)
    if not trial.is_dir():
        raise RecordingError("not a directory", file=str(trial))
    repairs: dict[str, int] = {}
    notes: list[str] = []

    stems = list(HUB_FILES) + ["CAR"]
    stems += [s for s in RADIAL_FILES if include_radial or (trial / f"{s}.csv").is_file()]
    raw: dict[str, tuple[str, DotClean]] = {s: _read_dot(trial, s) for s in stems}
    for stem, (_, clean) in raw.items():
        for key, n in clean.repairs.items():
            if n:
                repairs[f"{stem}.{key}"] = n
    gnss_path = trial / "GNSS.csv"
    gt = read_gnss_csv(gnss_path)
    gyr_gnss, n_fill = fill_nonfinite(gt.gyr_dps)
    if n_fill:
        repairs["GNSS.nonfinite_imu_rows_interpolated"] = n_fill
    fix_rows, grep = gnss_fix_rows(gt.lat_deg, gt.lon_deg, gt.h_m)
    for key, n in grep.items():
        if n:
            repairs[f"GNSS.{key}"] = n
    if fix_rows.size < 10:
        raise RecordingError(f"only {fix_rows.size} distinct GNSS fixes", file=str(gnss_path))
    t_parse = time.perf_counter() - t_start_wall

    own = {s: c.stf_us.astype(np.float64) * 1e-6 for s, (_, c) in raw.items()}
    w_rad = {s: np.deg2rad(c.gyr_dps) for s, (_, c) in raw.items()}

    # --- clocks -------------------------------------------------------------------------------------
    pairs = {"front": ("IMU3", "IMU1"), "rear": ("IMU4", "IMU2"),
             "front_radial": ("IMU3_radial", "IMU1_radial"), "rear_radial": ("IMU4_radial", "IMU2_radial")}
    pair_data = {name: (own[l_], w_rad[l_][:, 2], own[r_], w_rad[r_][:, 2])
                 for name, (l_, r_) in pairs.items() if l_ in raw and r_ in raw}
    first_diff = float(own["IMU3"][0] - own["IMU1"][0])
    try:
        grp = estimate_group_offset(pair_data, own["CAR"], w_rad["CAR"][:, 2], first_diff,
                                    fs_hz=DOT_RATE_HZ, fc_hz=cfg.lowpass_hz, search_s=cfg.group_search_s)
    except ValueError as exc:
        raise RecordingError(f"group clock offset not estimable: {exc}", file=str(trial)) from exc
    off = grp.offset_s
    if grp.spread_s > 0.02:
        log.warning("%s: group offset pairs disagree by %.1f ms", trial.name, 1e3 * grp.spread_s)
    t_rec = {s: own[s] + (off if s in GROUP_A else 0.0) for s in raw}
    try:
        g0 = estimate_gnss_start(t_rec["CAR"], w_rad["CAR"][:, 2], np.deg2rad(gyr_gnss[:, 2]),
                                 row_dt_s=GNSS_ROW_DT, fs_hz=DOT_RATE_HZ, fc_hz=cfg.lowpass_hz,
                                 search_s=cfg.gnss_search_s)
    except ValueError as exc:
        raise RecordingError(f"GNSS start time not estimable: {exc}", file=str(gnss_path)) from exc
    T0 = g0.lag_s
    t_align = time.perf_counter() - t_start_wall - t_parse

    # --- GNSS fixes (antenna) -----------------------------------------------------------------------
    if cfg.snap_fixes:
        fix_rows_f, snap_info = snap_fix_rows(fix_rows)
        if snap_info["moved"]:
            repairs["GNSS.fix_times_snapped_to_epoch_grid"] = snap_info["moved"]
    else:
        fix_rows_f, snap_info = fix_rows.astype(np.float64), {}
    t_fix = T0 + GNSS_ROW_DT * fix_rows_f - cfg.fix_latency_s
    lat, lon, h = gt.lat_deg[fix_rows], gt.lon_deg[fix_rows], gt.h_m[fix_rows]
    origin = GeodeticOrigin(lat_deg=float(lat[0]), lon_deg=float(lon[0]), h_m=float(h[0]))
    p_ant = geodetic_to_enu(lat, lon, h, origin.lat_deg, origin.lon_deg, origin.h_m)
    fix_dt = np.diff(fix_rows)

    # --- kinematics at the fix times ------------------------------------------------------------------
    t_car = t_rec["CAR"]
    spin_lp = {WHEEL_OF[s]: lowpass_at(t_rec[s], np.abs(w_rad[s][:, 2]), DOT_RATE_HZ, cfg.lowpass_hz)
               for s in HUB_FILES}
    spin_at_car = np.stack([np.interp(t_car, t_rec[s], spin_lp[WHEEL_OF[s]]) for s in HUB_FILES], axis=1)
    still = np.all(spin_at_car < np.deg2rad(cfg.still_spin_dps), axis=1)
    acc_car = raw["CAR"][1].acc
    try:
        cy = chassis_yaw_rate(acc_car, w_rad["CAR"], still)
    except ValueError as exc:
        raise RecordingError(f"no standstill to calibrate the CAR gyro: {exc}", file=str(trial)) from exc
    yaw_lp = lowpass_at(t_car, cy.yaw_rate, DOT_RATE_HZ, cfg.lowpass_hz)
    heading_gyro = np.concatenate([[0.0], np.cumsum(0.5 * (cy.yaw_rate[1:] + cy.yaw_rate[:-1])
                                                   * np.diff(t_car))])
    v_fix = fix_velocity(t_fix, p_ant)
    speed = np.linalg.norm(v_fix, axis=1)
    speed_h = np.hypot(v_fix[:, 0], v_fix[:, 1])
    course = np.arctan2(v_fix[:, 1], v_fix[:, 0])
    in_car = (t_fix >= t_car[0]) & (t_fix <= t_car[-1])
    yaw_f = np.interp(t_fix, t_car, yaw_lp)
    spin_f = {w: np.interp(t_fix, t_rec[s], spin_lp[w]) for s, w in WHEEL_OF.items()}
    in_dots = in_car & np.all([(t_fix >= t_rec[s][0]) & (t_fix <= t_rec[s][-1]) for s in HUB_FILES], axis=0)
    moving = in_dots & (speed > cfg.min_speed)
    straight = moving & (np.abs(yaw_f) < cfg.straight_yaw_rate)
    # Lag of the GNSS speed behind the mean wheel spin rate (fix latency), for provenance.
    speed_lag: dict[str, object] = {}
    if in_dots.sum() > 50:
        try:
            lagfit = scan_lag(t_fix[in_dots], speed[in_dots], t_car, spin_at_car.mean(axis=1), 0.0, 0.2,
                              coarse_step=0.005, fine_half_width=0.01, decimate=1, fine_decimate=1)
            speed_lag = {"lag_s": lagfit.lag_s, "metric": lagfit.metric, "n": lagfit.n}
        except ValueError:
            pass

    est: dict[str, object] = {
        "clock": {
            "time_base": "DOT sync group B SampleTimeFine [s] (clock of IMU3, IMU4, IMU3/4_radial, CAR)",
            "group_offset_s": off,
            "group_offset": grp.as_dict(),
            "gnss_t0_s": T0,
            "gnss_t0": g0.as_dict(),
            "gnss_row_dt_s": GNSS_ROW_DT,
            "fix_latency_s": cfg.fix_latency_s,
        },
        "gnss_fixes": {
            "n": int(fix_rows.size),
            "rows": int(gt.lat_deg.shape[0]),
            "interval_rows_median": float(np.median(fix_dt)),
            "interval_rows_max": int(fix_dt.max()),
            "fraction_19_21_rows": float(np.mean((fix_dt >= 19) & (fix_dt <= 21))),
            "snap": snap_info,
            "speed_lag": speed_lag,
        },
        "chassis_imu": {"up_s": cy.up_s.tolist(), "gyro_bias_rad_s": cy.bias_s.tolist(),
                        "tilt_deg": float(np.rad2deg(cy.tilt_rad)), "n_still": cy.n_still},
    }

    # --- geometry -----------------------------------------------------------------------------------
    noise_n = fix_noise_std(t_fix, p_ant, moving)
    est["gnss_fixes"]["noise_rms_h_m"] = float(np.hypot(noise_n[0], noise_n[1]))  # type: ignore[index]
    est["gnss_fixes"]["noise_rms_enu_m"] = noise_n.tolist()  # type: ignore[index]
    geo: dict[str, object] = {}
    used: dict[str, object] = {}

    # Plausibility gates (std = autocorrelation-inflated 1-sigma): radii std < 0.3 % and within 3 % of
    # the configured value (all four or none); tracks std < 3 cm and within 2 %; wheelbase inside
    # cfg.wheelbase_range with std < 0.1 m; antenna x / y std < 5 cm. A failed gate -> configured value,
    # with a note. The estimates themselves are always in provenance.estimates.geometry.
    def choose(name: str, estimate: float | None, ok: bool, configured: float) -> float:
        """Use the estimate when asked for and plausible; say which in provenance."""
        take = cfg.geometry == "estimate" and estimate is not None and ok
        used[f"{name}_source"] = "estimated" if take else "configured"
        if cfg.geometry == "estimate" and not take:
            notes.append(f"{name}: estimate {estimate!r} failed its plausibility check; configured "
                         f"{configured} used")
        return float(estimate) if take and estimate is not None else float(configured)

    radii_cfg = dict(cfg.radii)
    radii_fit = {}
    for w in ("FR", "RR", "FL", "RL"):
        if straight.sum() > 20:
            fit = estimate_radius(speed[straight], spin_f[w][straight], np.ones(int(straight.sum()), bool))
            radii_fit[w] = fit
            geo[f"radius_{w}"] = fit.as_dict(("r",))
    radii_ok = len(radii_fit) == 4 and all(
        f.std_eff[0] < 0.003 * f.coef[0] and abs(f.coef[0] / radii_cfg[w] - 1.0) < 0.03
        for w, f in radii_fit.items())
    radii = {w: choose(f"radius_{w}", float(radii_fit[w].coef[0]) if w in radii_fit else None, radii_ok,
                       radii_cfg[w]) for w in ("FR", "RR", "FL", "RL")}
    v_w = {w: radii[w] * spin_f[w] for w in spin_f}
    tracks: dict[str, float | None] = {"rear": None, "front": None}
    tracks_ok: dict[str, bool] = {"rear": False, "front": False}
    for axle, (rw, lw) in {"rear": ("RR", "RL"), "front": ("FR", "FL")}.items():
        if moving.sum() > 20:
            tf = estimate_track(v_w[rw], v_w[lw], yaw_f, moving)
            tracks[axle] = float(tf.coef[0])
            cfg_track = cfg.rear_track if axle == "rear" else cfg.front_track
            tracks_ok[axle] = bool(tf.std_eff[0] < 0.03 and abs(tf.coef[0] / cfg_track - 1.0) < 0.02)
            geo[f"track_{axle}"] = tf.as_dict(("s", "c"))
    rear_track = choose("rear_track", tracks["rear"], tracks_ok["rear"], cfg.rear_track)
    front_track = choose("front_track", tracks["front"], tracks_ok["front"], cfg.front_track)
    v_rear = 0.5 * (v_w["RR"] + v_w["RL"])
    v_front = 0.5 * (v_w["FR"] + v_w["FL"])
    L_est, L_ok = None, False
    if moving.sum() > 20:
        L, lfit = estimate_wheelbase(v_front, v_rear, yaw_f, moving)
        L_std = float(lfit.std_eff[0] / (2.0 * L)) if np.isfinite(L) and L > 0 else float("nan")
        geo["wheelbase"] = {"L": L, "L_std": L_std, **lfit.as_dict(("L2", "k"))}
        lo, hi = cfg.wheelbase_range
        L_est, L_ok = L, bool(np.isfinite(L) and lo <= L <= hi and L_std < 0.1)
    wheelbase = choose("wheelbase", L_est, L_ok, cfg.wheelbase)

    ant_moving = moving & (speed_h > 2.0)
    ant_est = None
    if ant_moving.sum() > 30:
        heading_f = np.interp(t_fix, t_car, heading_gyro)
        ant_est = estimate_antenna_offset(t_fix, course, speed_h, heading_f, yaw_f, v_rear, ant_moving)
        geo["antenna"] = {
            "x": ant_est.x, "x_std": ant_est.x_std, "y": ant_est.y, "y_std": ant_est.y_std,
            "heading_fit": ant_est.heading_fit.as_dict(("x", "offset", "drift", "gyro_scale_err")),
            "speed_fit": ant_est.speed_fit.as_dict(("minus_y", "speed_scale_err", "offset")),
        }
    # Each component is used when estimated with std < 5 cm (autocorrelation-inflated) and plausible
    # (|x| < 3 m, |y| < 1 m).
    x_ok = ant_est is not None and ant_est.x_std < 0.05 and abs(ant_est.x) < 3.0
    y_ok = ant_est is not None and ant_est.y_std < 0.05 and abs(ant_est.y) < 1.0
    antenna_v = np.asarray(cfg.antenna_v, dtype=np.float64).copy()
    sources = ["configured", "configured", "configured (assumed: not observable here)"]
    if cfg.antenna == "estimate" and ant_est is not None:
        if x_ok:
            antenna_v[0] = ant_est.x
            sources[0] = "estimated (GNSS course - CAR-gyro heading = x yaw_rate / v)"
        if y_ok:
            antenna_v[1] = ant_est.y
            sources[1] = "estimated (GNSS speed - rear-axle speed = -y yaw_rate)"
        checks = (("x", x_ok, ant_est.x, ant_est.x_std), ("y", y_ok, ant_est.y, ant_est.y_std))
        for axis, ok, val, std in checks:
            if not ok:
                notes.append(f"antenna {axis}: estimate {val:.3f} +- {std:.3f} m failed its plausibility "
                             "check (std < 5 cm, |x| < 3 m, |y| < 1 m): configured value used")
    antenna_source = {"x": sources[0], "y": sources[1], "z": sources[2]}

    # the in-plane place of every wheel DOT relative to its axle, from its own accelerometer (centripetal
    # and tangential terms; no truth): used where plausible (hub within 5 cm of the axle, radial DOT
    # 5-30 cm out), else the profile's nominal place
    spin_offsets: dict[str, tuple[float, float]] = {}
    tilts: dict[str, float] = {}
    for s in raw:
        if s == "CAR":
            continue
        imu_id = FILE_TO_ID[s]
        tilts[imu_id] = float(np.rad2deg(_axle_tilt(w_rad[s])))
        so = spin_plane_offset(w_rad[s], raw[s][1].acc, 1.0 / DOT_RATE_HZ)
        r = math.hypot(so.x, so.y)
        lo, hi = (0.05, 0.3) if s in RADIAL_FILES else (0.0, 0.05)
        if np.isfinite(r) and lo <= r < hi:
            spin_offsets[imu_id] = (so.x, so.y)
        geo[f"spin_offset_{imu_id}"] = {"x": so.x, "y": so.y, "rms": so.rms, "n": so.n,
                                        "used": imu_id in spin_offsets}
    geo["axle_tilt_deg"] = tilts
    est["geometry"] = geo
    est["geometry_used"] = {
        "mode": cfg.geometry,
        "radii": radii, "rear_track": rear_track, "front_track": front_track, "wheelbase": wheelbase,
        **used,
        "antenna_v": antenna_v.tolist(), "antenna_source": antenna_source,
        "spin_offsets": spin_offsets,
    }
    platform = wid_platform(radii, rear_track, front_track, wheelbase, antenna_v, spin_offsets,
                            include_radial=include_radial, include_car=include_car)

    # --- truth and GNSS stream ------------------------------------------------------------------------
    tt = truth_from_fixes(t_fix, p_ant, antenna_v, v_min=cfg.min_speed)
    truth = GroundTruth(t=t_fix.copy(), p_n=tt.p_n, v_n=tt.v_n, yaw=tt.yaw, q_nv=None)
    # No reported accuracy: every fix gets the measured noise, at least RTK_STD_FLOOR_M.
    std_fix = np.fmax(np.nan_to_num(noise_n, nan=0.0), RTK_STD_FLOOR_M)
    est["gnss_std"] = {"std_n_m": std_fix.tolist(),
                       "source": "GNSS.csv reports none: the measured fix noise E/N/U "
                                 + "/".join(f"{x:.3f}" for x in noise_n) + " m, at least "
                                 + "/".join(f"{x:.2f}" for x in RTK_STD_FLOOR_M) + " m (RTK_STD_FLOOR_M)"}
    gnss = GnssStream(t=t_fix.copy(), lat_deg=lat.copy(), lon_deg=lon.copy(), h_m=h.copy(),
                      p_n=p_ant.copy(), std_n=np.tile(std_fix, (t_fix.shape[0], 1)), quality=None)

    # --- IMU streams ----------------------------------------------------------------------------------
    imus: dict[str, ImuStream] = {}
    filled: dict[str, list[list[float]]] = {}
    imu_gaps: list[dict[str, object]] = []
    for s, (_, clean) in raw.items():
        iid = FILE_TO_ID[s]
        if (s in RADIAL_FILES and not include_radial) or (s == "CAR" and not include_car):
            continue
        imus[iid] = ImuStream(imu_id=iid, t=t_rec[s], f_s=clean.acc, w_s=w_rad[s])
        shift = off if s in GROUP_A else 0.0
        if clean.filled_us:
            filled[iid] = [[a * 1e-6 + shift, b * 1e-6 + shift, float(n)] for a, b, n in clean.filled_us]
        for a, b, n in clean.gaps_us:
            # The gap as the stream shows it: from the last sample before to the first sample after.
            t0, t1 = (a - DOT_STEP_US) * 1e-6 + shift, (b + DOT_STEP_US) * 1e-6 + shift
            imu_gaps.append({"stream": iid, "t_start": t0, "duration_s": t1 - t0, "missing_samples": n})
            log.warning("%s %s.csv: %d samples missing (%.2f s gap at t = %.2f s): left as a gap", trial.name,
                        s, n, t1 - t0, t0)
    est["imu_gaps"] = sorted(imu_gaps, key=lambda g: (g["t_start"], g["stream"]))
    est["interpolated_runs"] = filled
    starts = [float(s.t[0]) for s in imus.values()]
    ends = [float(s.t[-1]) for s in imus.values()]
    est["dot_overlap_s"] = [max(starts), min(ends)]
    t_total = time.perf_counter() - t_start_wall
    est["load_time_s"] = {"parse": t_parse, "align": t_align, "total": t_total}

    notes += [
        f"time base: DOT group-B SampleTimeFine seconds; group A (IMU1, IMU2, radials) shifted by "
        f"OFF = {off:.4f} s; GNSS row i at T0 + 0.01 i, T0 = {T0:.4f} s",
        "truth: distinct RTK fixes moved from the antenna to the vehicle origin (rear-axle centre, "
        "wheel-centre height) with C_nv(yaw, pitch from the fix grade, roll 0); yaw = course minus "
        "antenna side-slip while moving > min_speed, interpolated / held otherwise",
        f"gnss: {RTK_NOTE}",
        "gnss_antenna_v z is assumed, not estimated (antenna place on the car is not published)",
        f"IMU samples: a run of at most {MAX_FILL_SAMPLES} missing samples (one bad row, a duplicated "
        "stamp) is filled by linear interpolation (estimates.interpolated_runs); a longer run stays a gap "
        "in the stream, listed in estimates.imu_gaps (the filter bridges it, it never integrates invented "
        "samples)",
        "repairs: only non-zero counts are listed; a key <file>.<rule> counts rows/samples (rules may "
        "overlap, e.g. a NaN row with a duplicated time stamp counts in both)",
        "wheel DOTs' in-plane place relative to the axle (sensor x, y) from their own accelerometers "
        "(estimates.geometry.spin_offset_<imu>, recordings.wid_geometry.spin_plane_offset); the outboard "
        "offsets and the chassis lever arm are the nominal guesses of recordings.platforms.wid_car",
    ]
    log.info("loaded %s in %.2f s (OFF %.4f s, T0 %.4f s, %d fixes)", trial.name, t_total, off, T0,
             fix_rows.size)
    provenance = Provenance(
        source=f"WID car {trial.name} ({trial.resolve()})",
        created=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        repairs=repairs,
        estimates=to_jsonable(est),
        notes=notes,
        config={
            "loader": "recordings.wid.load_wid_trial",
            "wid_config": to_jsonable(asdict(cfg)),
            "file_to_id": {f"{k}.csv": v for k, v in FILE_TO_ID.items()},
            "gnss_model": None,
            "seed": None,
            "include_radial": include_radial,
            "include_car": include_car,
        },
    )
    rec = Recording(name=f"wid_{trial.name}", platform=platform, imus=imus, gnss=gnss, truth=truth,
                    origin=origin, provenance=provenance)
    return rec if gnss_model is None else degrade_gnss(rec, gnss_model, seed)


def degrade_gnss(rec: Recording, model: GnssErrorModel, seed: int = 0) -> Recording:
    """A copy of a WID recording whose GNSS stream is its RTK antenna fixes degraded by ``model``.

    ``rec`` must carry the undegraded RTK fixes (``load_wid_trial`` without a model): they are the true
    antenna track handed to :func:`recordings.gnss_model.apply_gnss_model` with
    ``np.random.default_rng(seed)``. Truth, IMUs and platform are shared with ``rec`` (not copied).
    Cheap: use it to draw several noise seeds from one load.
    """
    if rec.provenance.config.get("gnss_model") is not None:
        raise ValueError("degrade_gnss: the recording's GNSS is already degraded; start from the RTK fixes")
    if rec.gnss is None or rec.origin is None or len(rec.gnss) < 2:
        raise ValueError("degrade_gnss: the recording has no RTK fixes / origin")
    gnss = apply_gnss_model(rec.gnss.t, rec.gnss.p_n, rec.origin, model, np.random.default_rng(seed))
    desc = f"RTK antenna fixes degraded by {model!r}, seed {seed} ({len(gnss)} fixes)"
    notes = [n if not n.startswith("gnss: ") else f"gnss: {desc}" for n in rec.provenance.notes]
    config = {**rec.provenance.config, "gnss_model": to_jsonable(asdict(model)), "seed": seed}
    std = None if gnss.std_n is None else np.median(gnss.std_n, axis=0).tolist()
    estimates = {**rec.provenance.estimates,
                 "gnss_std": {"std_n_m": std, "source": "the degradation model's sigma (known)" if std
                              else "none (the model does not report std)"}}
    prov = replace(rec.provenance, notes=notes, config=config, estimates=estimates)
    return replace(rec, gnss=gnss, provenance=prov)


__all__ = ["FILE_TO_ID", "WidConfig", "degrade_gnss", "load_wid_trial", "wid_platform"]
