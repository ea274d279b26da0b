"""The wheels around the mechanized one: which ones give speed rows, their speed tables, the odometry pair,
and the update records of a stacked wheel epoch.

The Tracker's wheel epoch (:meth:`filters.tracker.Tracker._wheel_epoch`) stacks the own wheel speed, the NHC
and every other wheel's speed into one update (:func:`filters.wheel_kernels.wheel_epoch`); this module holds
what that needs besides the filter itself, as functions of the recording and the configuration, so the Tracker
only schedules and applies.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from filters.config import TrackerConfig
from filters.esekf import ESEKF, UpdateRecord
from filters.history import Event
from filters.measurements import ImuGeometry, OtherWheel
from filters.odometry import axle_tilt, default_pair, rest_spin_speed
from filters.state import N_ERR
from filters.wheel_kernels import wheel_epoch
from filters.wheel_scale import TOE_KEY, ensure_scale, extend_rows
from recordings.model import Recording

_EMPTY = np.zeros(0)
_GATES: dict[tuple[tuple[str, ...], float], np.ndarray] = {}  # (row kinds, gate) -> the gate of every row
_NO_TILT = (np.zeros((0, 3)), _EMPTY, np.arange(N_ERR, dtype=np.int64))  # tilt arguments: none
_NO_OTHERS = (_EMPTY, _EMPTY, np.zeros(1, dtype=np.int64), _EMPTY, np.zeros((0, 3)), np.zeros(0, dtype=bool),
              _EMPTY)  # the other-wheel arguments of filters.wheel_kernels.wheel_epoch without other wheels


@dataclass(frozen=True)
class OtherStreams:
    """The other wheels' speed samples for :func:`filters.wheel_kernels.read_rates` and their geometry."""

    t: np.ndarray  # all streams' sample times, concatenated
    z: np.ndarray  # their speeds r a . (w - b_rest) [m/s]
    starts: np.ndarray  # (k + 1,) stream k is [starts[k], starts[k + 1])
    max_dt: np.ndarray  # (k,) a longer sample interval is a gap
    d_v: np.ndarray  # (k, 3)
    steered: np.ndarray  # (k,)
    radius: np.ndarray  # (k,)
    row_kinds: dict[tuple[bool, bool], tuple[str, ...]]  # (own speed, NHC) -> the kind of every row


def other_wheels(recording: Recording, cfg: TrackerConfig, geom: ImuGeometry) -> tuple[OtherWheel, ...]:
    """The other wheels whose spin is a speed update (``cfg.wheel_speed_imus``; None: the hub IMU, named by
    its wheel, of every other non-steered wheel that has a stream: a steered wheel's model neglects its tyre
    slip angle and, on a car, the front-drive slip; list it to use it anyway)."""
    if geom.role != "wheel":
        if cfg.wheel_speed_imus:
            raise ValueError("wheel_speed_imus needs a wheel-mounted filter IMU")
        return ()
    platform = recording.platform
    own = platform.imu(cfg.imu_id).wheel
    if cfg.wheel_speed_imus is None:
        ids = [w.position for w in platform.wheels if w.position != own and not w.steered
               and w.position in recording.imus and platform.imu(w.position).role == "wheel"]
    else:
        ids = list(cfg.wheel_speed_imus)
        missing = [i for i in ids if i not in recording.imus]
        if missing:
            raise ValueError(f"wheel_speed_imus: recording {recording.name!r} has no IMU stream {missing} "
                             f"(has {sorted(recording.imus)})")
    return tuple(OtherWheel.from_platform(platform, cfg.imu_id, i) for i in ids)


def other_streams(recording: Recording, cfg: TrackerConfig, others: tuple[OtherWheel, ...], t_rest: float,
                  n_nhc: int) -> OtherStreams:
    """The other wheels' speeds ``r a . (w - b_rest)`` per sample, one flat table for
    :func:`filters.wheel_kernels.read_rates`. ``b_rest``: the mean axle rate over the rest window from
    ``t_rest`` (the filter IMU's first sample, ``align_s`` long; as ``gyro_bias_from_rest`` does for the
    filter IMU). ``n_nhc``: the NHC rows of a wheel epoch (1 lateral, or 2 with the vertical one)."""
    ts, zs, max_dt = [], [], []
    for o in others:
        st = recording.imus[o.imu_id]
        t = np.asarray(st.t, dtype=float)
        ts.append(t)
        zs.append(rest_spin_speed(t, st.w_s, o.axle_s, o.radius, t_rest, cfg.align_s,
                                  cfg.gyro_bias_from_rest))
        dt = np.diff(t)
        max_dt.append(cfg.imu_gap_factor * float(np.median(dt)) if dt.size else 0.0)
    starts = np.concatenate([[0], np.cumsum([len(t) for t in ts])]).astype(np.int64)

    def cat(xs: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(xs) if xs else np.zeros(0)

    k = len(others)
    nhc = ("nhc",) * n_nhc
    other = tuple(f"wheel_speed:{o.imu_id}" for o in others)
    kinds = {(True, True): ("wheel_speed", *nhc, *other), (True, False): ("wheel_speed", *other),
             (False, True): nhc, (False, False): ()}
    return OtherStreams(cat(ts), cat(zs), starts, np.array(max_dt, dtype=float),
                        np.array([o.d_v for o in others], dtype=float).reshape(k, 3),
                        np.array([o.steered for o in others], dtype=bool),
                        np.array([o.radius for o in others], dtype=float), kinds)


def odometry_pair(recording: Recording, cfg: TrackerConfig, geom: ImuGeometry) -> tuple[str, str] | None:
    """The wheel pair of the odometry heading increment, or None when it is off (``cfg.odometry_yaw``;
    None: on where :func:`filters.odometry.default_pair` finds a pair)."""
    if cfg.odometry_yaw is False or geom.role != "wheel":
        if cfg.odometry_yaw:
            raise ValueError("odometry_yaw needs a wheel-mounted filter IMU")
        return None
    pair = cfg.odometry_yaw_imus or default_pair(recording.platform, recording.imus)
    if pair is None and cfg.odometry_yaw:
        raise ValueError(f"odometry_yaw: platform {recording.platform.name!r} has no default wheel "
                         "pair (a steered platform's rear hub IMUs): name it in odometry_yaw_imus")
    return pair


def record_rows(updates: list[UpdateRecord], events: list[Event], rejects: dict[str, int],
                gate_prob: float | None, t: float, k: str, z: np.ndarray, y: np.ndarray, S: np.ndarray | None,
                accepted: bool, nis: float, gate: float) -> None:
    """The update record of one kind's rows of a stacked update (``accepted``: all its rows passed the
    gate; ``nis``: ``y^T S^-1 y`` of its rows), its rejection count and events."""
    m = z.size
    g = None if gate == math.inf else gate
    if S is None:
        updates.append(UpdateRecord(t, k, z, y, np.full((m, m), math.nan), math.nan, False, m, g,
                                    reason="non-finite measurement"))
        events.append(Event(t, f"{k} update rejected (non-finite measurement)", "WARN"))
        return
    updates.append(UpdateRecord(t, k, z, y, S, nis, accepted, m, g))
    n_rej = rejects.get(k, 0)
    if g is None and gate_prob is not None:
        events.append(Event(t, f"{k}: {n_rej} consecutive rejections, gate re-opened", "WARN"))
    if accepted:
        if n_rej:
            rejects[k] = 0
    else:
        rejects[k] = n_rej + 1
        events.append(Event(t, f"{k} update rejected (NIS {nis:.1f} > {gate:.1f} per row)", "WARN"))


def stacked_update(ekf: ESEKF, cfg: TrackerConfig, geom: ImuGeometry, o: OtherStreams, nhc_vars: np.ndarray,
                   gate1: float, rejects: dict[str, int], speed: bool, constrain: bool, t: float,
                   updates: list[UpdateRecord], events: list[Event], drain: Callable[[], None]) -> None:
    """One wheel epoch: the own wheel speed (``speed``), the NHC (``constrain``) and the other wheels'
    speeds as one update gated per row (:func:`filters.wheel_kernels.wheel_epoch`,
    :meth:`filters.esekf.ESEKF.apply_rows`); one update record per kind (:func:`record_rows`).
    ``drain`` moves the filter's repair notes into the event log right after the update."""
    x = ekf.x
    kinds = o.row_kinds[(speed, constrain)]
    src = (o.t, o.z, o.starts, o.max_dt, o.d_v, o.steered, o.radius) if speed else _NO_OTHERS
    if not kinds:
        return
    n_max = cfg.gate_max_rejects
    if max(rejects.values(), default=0) < n_max:  # every gate closed (the rule): one cached array
        gate = _GATES.get((kinds, gate1))
        if gate is None:
            gate = _GATES[(kinds, gate1)] = np.full(len(kinds), gate1)
    else:
        gate = np.array([gate1 if rejects.get(k, 0) < n_max else math.inf for k in kinds])
    std = cfg.wheel_speed_std
    t_o, z_o, starts, max_dt, d_v, steered, r_o = src
    tilt = axle_tilt(ekf, geom) if cfg.axle_tilt_models else None
    basis, eps, cols = _NO_TILT if tilt is None else (tilt.basis, tilt.eps, np.r_[_NO_TILT[2], tilt.cols])
    toe = _EMPTY
    if constrain and cfg.wheel_toe_std > 0.0:  # the mechanized wheel's toe: filters.wheel_scale
        col_t = ensure_scale(ekf, cfg.wheel_toe_std, cfg.wheel_toe_time_s, 1.0 / cfg.wheel_rate_hz, TOE_KEY)
        toe = ekf.clone_index(TOE_KEY)[1].value
        cols = np.r_[cols, col_t]
    # the axle's uncertainty as white R on the other wheels' rows, unless the tilt is a state (then in P)
    misalign = cfg.axle_misalignment_rad if tilt is None else 0.0
    z, h, H, R, y, S, keep, ok, finite = wheel_epoch(
        ekf.t, t_o, z_o, starts, max_dt, x.v_n, x.q_nb, x.b_g, ekf.w_prev, geom.lever_b, geom.axle_b,
        geom.radius, std * std if speed else 0.0, nhc_vars if constrain else _EMPTY, d_v, steered,
        r_o, std, cfg.rest_gyro_bias_std, cfg.wheel_radius_rel_std, misalign, basis, eps, toe, cols,
        ekf.kf.P, gate)
    ok_l = ok.tolist()
    if False in ok_l:  # a wheel without a value at this time has no row
        n_fix = z.size - sum(ok_l)
        kinds = kinds[:n_fix] + tuple(k for k, on in zip(kinds[n_fix:], ok_l, strict=True) if on)
        gate = np.concatenate([gate[:n_fix], gate[n_fix:][ok]])
    if finite and speed and cfg.wheel_scale_std > 0.0:  # the common rolling-radius scale: filters.wheel_scale
        col = ensure_scale(ekf, cfg.wheel_scale_std, cfg.wheel_scale_time_s, 1.0 / cfg.wheel_rate_hz)
        rows = np.array([k.startswith("wheel_speed") for k in kinds], dtype=bool)
        y, H, S, keep = extend_rows(ekf, col, rows, z, y, H, R, S, gate,
                                    None if H.shape[1] == N_ERR else cols)
    elif finite and H.shape[1] > N_ERR:
        Hf = np.zeros((H.shape[0], ekf.dim))
        Hf[:, cols] = H
        H = Hf
    if finite:
        ekf.apply_rows(y, H, R, keep, "wheel epoch", t)
        drain()
        y_l, s_l, keep_l = y.tolist(), S.diagonal().tolist(), keep.tolist()
    else:
        S = None
    gate_l = gate.tolist()
    r, m = 0, len(kinds)
    while r < m:  # one record per kind (its rows are consecutive)
        k = kinds[r]
        e = r + 1
        while e < m and kinds[e] == k:
            e += 1
        if S is None:
            record_rows(updates, events, rejects, cfg.gate_prob, t, k, z[r:e], y[r:e], None, False, math.nan,
                        gate_l[r])
        else:
            yk, Sk = y[r:e], S[r:e, r:e]
            nis = y_l[r] * y_l[r] / s_l[r] if e == r + 1 else float(yk @ np.linalg.solve(Sk, yk))
            record_rows(updates, events, rejects, cfg.gate_prob, t, k, z[r:e], yk, Sk, all(keep_l[r:e]), nis,
                        gate_l[r])
        r = e
