"""Windows of raw wheel-IMU data and their ground-truth displacement targets, from any Recording.

Steps (all pure numpy):

1. :func:`imu_grid` puts the two input IMUs on ONE uniform time grid at ``config.imu_rate_hz``
   (linear interpolation; needed on WID, where left and right DOTs have different sample instants).
   Grid points whose source samples are more than 2.5 nominal periods apart are flagged as gaps, and
   windows touching a gap are dropped rather than filled.
2. :func:`make_windows` cuts windows of ``window_samples`` samples every ``stride_samples`` and, when
   the recording has ground truth, computes per sub-interval the horizontal displacement of each input
   wheel's centre: ``p_wheel = p_n + C_nv(yaw) center_v`` (level approximation: yaw only), expressed in
   the output frame (``"n"`` ENU, or ``"v"`` level vehicle frame at the window start).
3. :class:`Normalization` holds per-channel input mean/std and a target scale, fitted on training
   windows only and saved with the model.
4. :func:`split_by_trajectory` splits recordings (never windows) into train and validation.

Array layout: ``x`` is ``(W, T, 12)`` float32: columns 0-5 are the specific force of IMU 0 then IMU 1
(sensor frames, m/s^2), columns 6-11 their angular rates (rad/s).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from recordings.model import Recording, RecordingError

from .config import WMINetConfig

log = logging.getLogger(__name__)

N_CHANNELS = 12
_RATE_TOL = 0.02  # a recording's IMU rate may differ from the config's by this fraction
_GAP_PERIODS = 2.5


@dataclass
class WindowSet:
    """Windows of one recording, with targets when the recording has truth."""

    name: str  # recording name: the trajectory id for the train/validation split
    x: np.ndarray  # (W, T, 12) float32 raw IMU samples (see module docstring)
    t_start: np.ndarray  # (W, n_sub) sub-interval start times [s]
    t_end: np.ndarray  # (W, n_sub) sub-interval end times [s]
    frame: str  # "n" or "v"
    imu_ids: tuple[str, str]
    track: float  # horizontal distance between the two wheel centres [m]
    b0: np.ndarray | None  # (W, 2) wheel1 - wheel0 centre at the window start, in `frame` [m]
    target: np.ndarray | None  # (W, n_sub, 2 wheels, 2) displacement per sub-interval [m]
    yaw0: np.ndarray | None  # (W,) truth yaw at the window start [rad] (for evaluation)
    p0: np.ndarray | None  # (W, 2 wheels, 2) truth wheel-centre positions at the window start, ENU [m]
    # (W,) index of each window's first sample on the common IMU grid: x[w] = grid[starts[w] : + T].
    # Lets inference share the conv work of overlapping windows (wminet.inference.NumpyWMINet).
    starts: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.x.shape[0])


def _stream_rate(t: np.ndarray) -> float:
    dt = np.diff(t)
    return float(1.0 / np.median(dt)) if dt.size else float("nan")


def imu_grid(recording: Recording, config: WMINetConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Common uniform grid for the two input IMUs.

    Returns ``(t, x, gap)``: grid times (N,), samples (N, 12) float64 in the layout of the module
    docstring, and a boolean (N,) flag marking grid points that fall inside a data gap.
    """
    streams = []
    for imu_id in config.imu_ids:
        if imu_id not in recording.imus:
            raise RecordingError(
                f"WMINet needs IMU {imu_id!r}; recording has {sorted(recording.imus)}", stream=imu_id
            )
        s = recording.imus[imu_id]
        if len(s) < config.window_samples:
            raise RecordingError(
                f"only {len(s)} samples, a window needs {config.window_samples}", stream=imu_id
            )
        rate = _stream_rate(s.t)
        if abs(rate / config.imu_rate_hz - 1.0) > _RATE_TOL:
            raise RecordingError(
                f"IMU rate {rate:.3f} Hz does not match the WMINet config's {config.imu_rate_hz} Hz "
                "(train a model for this rate or resample the recording)",
                stream=imu_id,
            )
        streams.append(s)
    dt = 1.0 / config.imu_rate_hz
    t0 = max(s.t[0] for s in streams)
    t1 = min(s.t[-1] for s in streams)
    n = int(np.floor((t1 - t0) / dt + 1e-9)) + 1
    if n < config.window_samples:
        raise RecordingError("the two input IMUs overlap for less than one window")
    t = t0 + dt * np.arange(n)
    x = np.empty((n, N_CHANNELS))
    gap = np.zeros(n, dtype=bool)
    for j, s in enumerate(streams):
        for c in range(3):
            x[:, 3 * j + c] = np.interp(t, s.t, s.f_s[:, c])
            x[:, 6 + 3 * j + c] = np.interp(t, s.t, s.w_s[:, c])
        k = np.clip(np.searchsorted(s.t, t, side="right"), 1, len(s) - 1)
        gap |= (s.t[k] - s.t[k - 1]) > _GAP_PERIODS * dt
    if not np.all(np.isfinite(x)):
        bad = ~np.all(np.isfinite(x), axis=1)
        gap |= bad
        x[bad] = 0.0
    return t, x, gap


def wheel_centres_v(recording: Recording, config: WMINetConfig) -> np.ndarray:
    """(2, 3) vehicle-frame centres of the wheels carrying the two input IMUs."""
    out = []
    for imu_id in config.imu_ids:
        try:
            spec = recording.platform.imu(imu_id)
        except KeyError as exc:
            raise RecordingError(str(exc), stream=imu_id) from None
        if spec.role != "wheel" or spec.wheel is None:
            raise RecordingError(f"IMU {imu_id!r} is not wheel-mounted", stream=imu_id)
        out.append(np.asarray(recording.platform.wheel(spec.wheel).center_v, dtype=float))
    return np.stack(out)


def _rot2(yaw: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (..., 2, 2)


def truth_yaw(recording: Recording) -> np.ndarray:
    """Truth yaw (unwrapped) at the truth epochs, from ``yaw`` or else ``q_nv``."""
    tr = recording.truth
    if tr is None:
        raise RecordingError("recording has no ground truth", stream="truth")
    if tr.yaw is not None:
        yaw = np.asarray(tr.yaw, dtype=float)
    elif tr.q_nv is not None:
        from recordings.conventions import dcm_to_euler, quat_to_dcm

        yaw = dcm_to_euler(quat_to_dcm(tr.q_nv))[2]
    else:
        raise RecordingError(
            "ground truth has neither yaw nor q_nv: cannot place the wheel centres", stream="truth"
        )
    return np.unwrap(yaw)


def truth_wheel_positions(
    recording: Recording, centres_v: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal ENU positions of wheel centres at times ``t`` and the truth yaw there.

    ``p_wheel = p_n[:2] + R(yaw) center_v[:2]`` (level approximation).
    Returns ``((len(t), K, 2), (len(t),))``.
    """
    tr = recording.truth
    assert tr is not None
    yaw = np.interp(t, tr.t, truth_yaw(recording))
    p = np.stack([np.interp(t, tr.t, tr.p_n[:, c]) for c in range(2)], axis=-1)
    R = _rot2(yaw)  # (N, 2, 2)
    pw = p[:, None, :] + np.einsum("nij,kj->nki", R, centres_v[:, :2])
    return pw, yaw


def make_windows(recording: Recording, config: WMINetConfig, targets: bool = True) -> WindowSet:
    """All complete, gap-free windows of ``recording``; with truth targets if ``targets`` and truth exists.

    With targets, only windows entirely inside the truth time span are kept.
    """
    t, x, gap = imu_grid(recording, config)
    T, S, st = config.window_samples, config.sub_samples, config.stride_samples
    starts = np.arange(0, len(t) - T + 1, st)
    if starts.size == 0:
        raise RecordingError("recording is shorter than one WMINet window")
    gap_cum = np.concatenate([[0], np.cumsum(gap)])
    ok = (gap_cum[starts + T] - gap_cum[starts]) == 0
    if (~ok).any():
        log.info(
            "%s: dropped %d of %d windows touching IMU data gaps",
            recording.name,
            int((~ok).sum()),
            starts.size,
        )
    dt = 1.0 / config.imu_rate_hz
    t_win0 = t[starts]
    with_truth = targets and recording.truth is not None and len(recording.truth) >= 2
    if with_truth:
        tr = recording.truth
        assert tr is not None
        inside = (t_win0 >= tr.t[0]) & (t_win0 + config.window_s <= tr.t[-1])
        log.debug("%s: %d windows outside the truth span", recording.name, int((ok & ~inside).sum()))
        ok &= inside
    starts, t_win0 = starts[ok], t_win0[ok]
    idx = starts[:, None] + np.arange(T)[None, :]
    xw = x[idx].astype(np.float32)  # (W, T, 12)
    k = np.arange(config.n_sub)
    t_start = t_win0[:, None] + k[None, :] * S * dt
    t_end = t_start + S * dt
    centres = wheel_centres_v(recording, config)
    track = float(np.linalg.norm(centres[1, :2] - centres[0, :2]))
    b0 = target = yaw0 = p0 = None
    if config.frame == "v":
        b0 = np.broadcast_to(centres[1, :2] - centres[0, :2], (len(starts), 2)).copy()
    if with_truth and len(starts):
        # positions at every sub-interval boundary: (W, n_sub + 1)
        tb = np.concatenate([t_start, t_end[:, -1:]], axis=1)
        pw, yaw = truth_wheel_positions(recording, centres, tb.ravel())
        pw = pw.reshape(len(starts), config.n_sub + 1, 2, 2)
        yaw = yaw.reshape(len(starts), config.n_sub + 1)
        d_n = np.diff(pw, axis=1)  # (W, n_sub, 2, 2)
        yaw0, p0 = yaw[:, 0], pw[:, 0]
        if config.frame == "n":
            target = d_n
            b0 = pw[:, 0, 1] - pw[:, 0, 0]
        else:
            Rt = np.swapaxes(_rot2(yaw0), -1, -2)  # n -> v0
            target = np.einsum("wij,wskj->wski", Rt, d_n)
    return WindowSet(
        name=recording.name,
        x=xw,
        t_start=t_start,
        t_end=t_end,
        frame=config.frame,
        imu_ids=tuple(config.imu_ids),
        track=track,
        b0=b0,
        target=target,
        yaw0=yaw0,
        p0=p0,
        starts=starts,
    )


@dataclass(frozen=True)
class Normalization:
    """Per-channel input statistics and the displacement scale; saved with the model."""

    mean: tuple[float, ...]  # (12,)
    std: tuple[float, ...]  # (12,)
    target_scale: float  # [m]: network outputs are multiplied by this

    def __post_init__(self) -> None:
        if len(self.mean) != N_CHANNELS or len(self.std) != N_CHANNELS:
            raise ValueError(f"Normalization needs {N_CHANNELS} means and stds")
        if not all(np.isfinite(self.mean)) or not all(s > 0 and np.isfinite(s) for s in self.std):
            raise ValueError("Normalization: means must be finite and stds positive")
        if not (np.isfinite(self.target_scale) and self.target_scale > 0):
            raise ValueError("Normalization.target_scale must be positive")

    def to_dict(self) -> dict[str, Any]:
        return {"mean": list(self.mean), "std": list(self.std), "target_scale": float(self.target_scale)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Normalization:
        return cls(
            mean=tuple(float(v) for v in d["mean"]),
            std=tuple(float(v) for v in d["std"]),
            target_scale=float(d["target_scale"]),
        )

    @classmethod
    def identity(cls) -> Normalization:
        return cls(mean=(0.0,) * N_CHANNELS, std=(1.0,) * N_CHANNELS, target_scale=1.0)


def fit_normalization(sets: list[WindowSet]) -> Normalization:
    """Input mean/std per channel and the RMS target displacement, over training windows only."""
    xs = [s.x.reshape(-1, N_CHANNELS).astype(np.float64) for s in sets if len(s)]
    if not xs:
        raise ValueError("fit_normalization: no windows")
    x = np.concatenate(xs)
    mean, std = x.mean(axis=0), x.std(axis=0)
    std = np.where(std > 1e-6, std, 1.0)
    tg = [s.target.ravel() for s in sets if s.target is not None and len(s)]
    scale = float(np.sqrt(np.mean(np.concatenate(tg) ** 2))) if tg else 1.0
    if not (np.isfinite(scale) and scale > 1e-6):
        scale = 1.0
    return Normalization(mean=tuple(mean.tolist()), std=tuple(std.tolist()), target_scale=scale)


def split_by_trajectory(
    names: list[str], val_fraction: float = 0.2, seed: int = 0
) -> tuple[list[int], list[int]]:
    """Indices of training and validation recordings: whole trajectories, never single windows.

    At least one recording goes to validation when there are two or more.
    """
    n = len(names)
    if n == 0:
        raise ValueError("split_by_trajectory: no recordings")
    if n == 1:
        return [0], []
    n_val = min(n - 1, max(1, round(val_fraction * n)))
    order = np.random.default_rng(seed).permutation(n)
    val = sorted(int(i) for i in order[:n_val])
    train = sorted(int(i) for i in order[n_val:])
    return train, val
