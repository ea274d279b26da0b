"""Noise from training recordings: the scale-factor process noise and the R of each update kind.

:func:`fit_noise` is the one call for a leave-one-trial-out fold: :func:`fit_process_noise` (the
profile's datasheet-less scale-factor sigmas, scaled until the GNSS-only filter's GNSS innovations are
white over 10 s windows), then :func:`fit_measurement_noise` (below), neither of which uses truth,
then, where the training recordings have truth, the NHC's R inflated until their horizontal NEES is
consistent (:mod:`filters.nees_tuning`: stage 3, for the lateral errors no innovation shows).

Why: the innovation ``y`` of an update has covariance ``S = H P H^T + R`` when the filter is right, so
the mean of ``NIS / dof = y^T S^-1 y / dof`` is 1. It needs no truth, hence it can be fitted on any
recording, and with leave-one-trial-out on the training trials only (the evaluation calls
:func:`fit_measurement_noise` inside each fold). Method (a fixed-point iteration, a moment-matching form
of the EM / covariance-matching estimators of adaptive Kalman filtering): run the filter on every
training recording, pool ``sum NIS / sum dof`` per kind, scale that kind's R variance, rerun; stop
when every ratio is within ``tol`` of 1 or after ``iterations``. Scaling R moves NIS less than in
proportion (``H P H^T`` responds too), so the step is Newton's in log space: the first scales R by
the NIS/dof itself (slope -1 of log NIS over log R), later ones use the slope measured between the last
two iterations (clamped to [-1, -0.1]); every step's scale is bounded to ``[1/max_step, max_step]`` so
one bad run cannot throw R far.

Stage 2, for the wheel kinds: their errors are not white (a wheel-radius error is a constant speed
scale, a mounting misalignment a constant lateral velocity), so a white R fitted to NIS/dof ~ 1 lets the
filter average them away and grow overconfident in position (horizontal NEES 10-20 on the WID car
trials with NIS/dof ~ 1 everywhere). Averaged over windows, the GNSS innovations then stop being white:
:func:`filters.consistency.windowed_nis` rises above 1. One common factor on the wheel kinds' R
variance is fitted (a doubling search, inflation only) until it is ~1: the white-noise equivalent of
the persistent errors, fitted without truth on the training recordings.

Fitted per kind: ``wheel_speed`` (``wheel_speed_std``), ``nhc`` (``nhc_std``, both axes by the same
factor) when the base config uses them, and ``gnss`` (``gnss_r_scale``) only when the training fixes do
not report their std (a reported std is the receiver's word, not a tuning knob). WMINet's R inflation
has its own fit in the evaluation.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from filters.config import TrackerConfig
from filters.consistency import nis_per_kind, windowed_nis
from filters.nees_tuning import fit_nees_inflation
from filters.tracker import Tracker
from recordings.model import Recording

KINDS = ("wheel_speed", "nhc", "gnss")
"""The update kinds whose R :func:`fit_measurement_noise` can fit."""
WINDOWED = "gnss_windowed"
"""Key of the windowed GNSS NIS (:func:`filters.consistency.windowed_nis`) in traces."""


@dataclass(frozen=True)
class NoiseFit:
    """Result of :func:`fit_measurement_noise`.

    config: the base config with the fitted values; fitted: kind -> the fitted setting (std [m/s] or
    the GNSS variance scale); nis_per_dof: kind -> pooled NIS/dof of each round's runs, and
    ``"gnss_windowed"`` -> the windowed GNSS NIS of stage 2 (the last entry of each is the residual of
    the values before the last step); iterations: rounds run (each runs every recording once);
    wheel_inflation: stage 2's variance factor on the wheel kinds' R (1: none); process_inflation:
    :func:`fit_process_noise`'s variance factor on the scale-factor noise (1: none or not fitted);
    nees_inflation: :func:`filters.nees_tuning.fit_nees_inflation`'s variance factor on the NHC's R
    (1: none or not fitted).
    """

    config: TrackerConfig
    fitted: dict[str, float | tuple[float, float]]
    nis_per_dof: dict[str, list[float]]
    iterations: int
    wheel_inflation: float = 1.0
    process_inflation: float = 1.0
    nees_inflation: float = 1.0


def _fitted_kinds(recs: Sequence[Recording], base: TrackerConfig) -> list[str]:
    kinds = []
    if base.wheel_speed:
        kinds.append("wheel_speed")
    if base.nhc:
        kinds.append("nhc")
    if base.gnss and base.gnss_std is None and all(r.gnss is None or r.gnss.std_n is None for r in recs):
        kinds.append("gnss")
    return kinds


def _run_stats(recs: Sequence[Recording], cfg: TrackerConfig, window_s: float | None) -> dict[str, float]:
    """Pooled NIS/dof per kind over the runs, and (``window_s``) the mean windowed GNSS NIS."""
    num: dict[str, float] = {}
    den: dict[str, float] = {}
    wn = []
    for rec in recs:
        trk = Tracker(rec, cfg).run()
        for kind, s in nis_per_kind(trk.updates).items():
            if s.n:
                num[kind] = num.get(kind, 0.0) + s.per_dof * s.n
                den[kind] = den.get(kind, 0.0) + s.n
        if window_s is not None:
            wn.append(windowed_nis(trk.updates, "gnss", window_s))
    out = {k: num[k] / den[k] for k in num}
    if window_s is not None:
        out[WINDOWED] = float(np.nanmean(wn)) if np.isfinite(wn).any() else math.nan
    return out


def _scaled(cfg: TrackerConfig, kind: str, var_scale: float) -> TrackerConfig:
    r = math.sqrt(var_scale)
    if kind == "wheel_speed":
        return replace(cfg, wheel_speed_std=cfg.wheel_speed_std * r)
    if kind == "nhc":
        return replace(cfg, nhc_std=(cfg.nhc_std[0] * r, cfg.nhc_std[1] * r))
    return replace(cfg, gnss_r_scale=cfg.gnss_r_scale * var_scale)


def _value(cfg: TrackerConfig, kind: str) -> float | tuple[float, float]:
    return {"wheel_speed": cfg.wheel_speed_std, "nhc": cfg.nhc_std, "gnss": cfg.gnss_r_scale}[kind]


class _LogNewton:
    """Per target, the log-space Newton step towards a statistic of 1 (see the module doc).

    ``stuck`` once a step moved the statistic by less than 20 % of a proportional response (a 10x R
    moves NIS by less than 1.6x): R has little leverage left (``H P H^T`` dominates S, e.g. the process
    noise is pessimistic), so it is left where it is rather than driven to zero or infinity.
    """

    def __init__(self, max_step: float) -> None:
        self.max_log = math.log(max_step)
        self.trace: list[float] = []
        self.last = 0.0
        self.stuck = False

    def step(self, value: float) -> float:
        """The log variance scale for the newest statistic ``value`` (> 0); 0 once stuck."""
        slope = -1.0
        if len(self.trace) > 1 and self.last != 0.0:
            slope = (math.log(self.trace[-1]) - math.log(self.trace[-2])) / self.last
            if slope > -0.2:
                self.stuck = True
            slope = min(max(slope, -1.0), -0.1)
        if self.stuck:
            self.last = 0.0
            return 0.0
        self.last = min(max(-math.log(value) / slope, -self.max_log), self.max_log)
        return self.last


def _whitening_search(recs: Sequence[Recording], make: Callable[[float], TrackerConfig], window_s: float,
                      tol: float, max_doublings: int, first: float | None = None
                      ) -> tuple[float, TrackerConfig, list[float], int]:
    """The factor ``2^i`` (i = 0 .. ``max_doublings``) whose config ``make(2^i)`` makes the windowed GNSS
    NIS <= 1 + ``tol`` first, else the one closest to 1 (in log). The windowed NIS need not be monotone
    in the factor (without wheel updates the GNSS-only filter's own correlated errors remain), hence a
    search, not Newton. ``first``: the statistic of ``make(1)`` when already known. Returns the factor,
    its config, the statistics seen and the number of rounds run."""
    best = (math.inf, 1.0, make(1.0))
    seen: list[float] = []
    runs = 0
    for i in range(max_doublings + 1):
        f = 2.0**i
        c = make(f)
        if i == 0 and first is not None:
            w = first
        else:
            w = _run_stats(recs, c, window_s).get(WINDOWED, math.nan)
            runs += 1
        if not (math.isfinite(w) and w > 0.0):
            break
        seen.append(w)
        if abs(math.log(w)) < best[0]:
            best = (abs(math.log(w)), f, c)
        if w <= 1.0 + tol:
            break
    return best[1], best[2], seen, runs


def fit_process_noise(
    recordings: Sequence[Recording],
    base: TrackerConfig,
    *,
    window_s: float = 10.0,
    tol: float = 0.1,
    max_doublings: int = 6,
) -> tuple[TrackerConfig, float, list[float]]:
    """Fit the scale-factor part of the process noise on training recordings (no truth).

    The IMU profile's white noise and bias instability come from the datasheet; its scale-factor /
    misalignment sigmas (:class:`filters.state.ImuNoise`) do not, and on a real wheel they stand for
    every rate- and gravity-dependent error the 15 states lack. They are scaled by ``sqrt(2^i)`` (the
    variances they produce by ``2^i``) until the GNSS-only filter's GNSS innovations are white over
    ``window_s`` windows (:func:`filters.consistency.windowed_nis` <= 1 + ``tol``; GNSS-only so that no
    wheel update hides the IMU's errors; the GNSS heading alignment still uses them). Returns ``base``
    with the scaled noise, the variance factor and the windowed NIS of each factor tried.
    """
    if not recordings:
        raise ValueError("fit_process_noise needs at least one training recording")
    n0 = base.noise

    def make(f: float) -> TrackerConfig:
        r = math.sqrt(f)
        return replace(base, noise=replace(n0, gyro_scale_sigma=n0.gyro_scale_sigma * r,
                                           accel_scale_sigma=n0.accel_scale_sigma * r))

    f, _, seen, _ = _whitening_search(recordings, lambda x: replace(make(x), wheel_speed=False, nhc=False),
                                      window_s, tol, max_doublings)
    return make(f), f, seen


def fit_noise(recordings: Sequence[Recording], base: TrackerConfig, *, nees: bool = True,
              **kw: float) -> NoiseFit:
    """Everything fitted on training recordings, in order: :func:`fit_process_noise`, then
    :func:`fit_measurement_noise` with that process noise (``kw`` go to the latter), then (``nees``,
    NHC on and a training recording with truth) the NHC's R inflated until the training recordings'
    horizontal NEES is consistent (:func:`filters.nees_tuning.fit_nees_inflation`: the NHC's persistent
    lateral errors the innovations cannot show). The one call for a leave-one-trial-out fold:
    ``fit_noise(training_recordings, cfg).config``."""
    cfg, q_factor, q_trace = fit_process_noise(recordings, base)
    fit = fit_measurement_noise(recordings, cfg, **kw)  # type: ignore[arg-type]
    fit = replace(fit, process_inflation=q_factor, nis_per_dof={**fit.nis_per_dof, "process": q_trace})
    if not (nees and base.nhc and any(r.truth is not None for r in recordings)):
        return fit
    nf = fit_nees_inflation(recordings, fit.config)
    fitted = {**fit.fitted, "nhc": nf.config.nhc_std}
    return replace(fit, config=nf.config, fitted=fitted, nees_inflation=nf.factor,
                   nis_per_dof={**fit.nis_per_dof, "nees_h": nf.trace})


def fit_measurement_noise(
    recordings: Sequence[Recording],
    base: TrackerConfig,
    *,
    iterations: int = 6,
    tol: float = 0.1,
    max_step: float = 10.0,
    whiteness_window_s: float | None = 10.0,
    max_doublings: int = 6,
) -> NoiseFit:
    """Fit the R of the update kinds ``base`` uses on ``recordings`` (training data only).

    ``recordings``: the training recordings, GNSS as the filter will see it (e.g. degraded, one per
    seed); ``base``: the filter configuration to tune (its switches say which kinds are fitted, see the
    module doc; its values are the starting point). Stage 1 fits each kind's R to NIS/dof ~ 1
    (``iterations`` rounds at most); stage 2 (wheel speed or NHC fitted and ``whiteness_window_s`` not
    None) then inflates the R variance of both wheel kinds by one common factor 2^i (i = 0 ..
    ``max_doublings``), the first that makes the GNSS innovations white over ``whiteness_window_s``
    windows (:func:`filters.consistency.windowed_nis` <= 1 + ``tol``), else the one closest to white:
    the variance of the persistent wheel errors (radius, slip, mounting) a white R cannot represent.
    Each round runs ``Tracker(rec, cfg)`` on every recording. Returns :class:`NoiseFit` (its ``config``
    is ``base`` with the fitted values). ``ValueError`` for no recordings, bad settings, and when a fitted
    kind produced no accepted update (nothing to fit it on).
    """
    if not recordings:
        raise ValueError("fit_measurement_noise needs at least one training recording")
    if iterations < 1 or not tol > 0.0 or not max_step > 1.0:
        raise ValueError("fit_measurement_noise: iterations >= 1, tol > 0 and max_step > 1 required")
    if whiteness_window_s is not None and not whiteness_window_s > 0.0:
        raise ValueError("fit_measurement_noise: whiteness_window_s must be > 0 or None")
    kinds = _fitted_kinds(recordings, base)
    wheel = [k for k in kinds if k in ("wheel_speed", "nhc")]
    window = whiteness_window_s if wheel else None
    cfg = base
    newton = {k: _LogNewton(max_step) for k in kinds}
    trace: dict[str, list[float]] = {k: newton[k].trace for k in kinds}
    done = 0
    stats: dict[str, float] = {}
    for _ in range(iterations):
        stats = _run_stats(recordings, cfg, window)
        done += 1
        missing = [k for k in kinds if not (math.isfinite(stats.get(k, math.nan)) and stats[k] > 0.0)]
        if missing:
            raise ValueError(f"fit_measurement_noise: no accepted {', '.join(missing)} update to fit on")
        for k in kinds:
            trace[k].append(stats[k])
        if all(abs(stats[k] - 1.0) <= tol or newton[k].stuck for k in kinds):
            break
        for k in kinds:
            cfg = _scaled(cfg, k, math.exp(newton[k].step(stats[k])))
        if all(newton[k].stuck for k in kinds):
            break
    inflation = 1.0
    if window is not None:
        def inflated(f: float) -> TrackerConfig:
            c = cfg
            for k in wheel:
                c = _scaled(c, k, f)
            return c

        inflation, cfg, trace[WINDOWED], n = _whitening_search(recordings, inflated, window, tol,
                                                               max_doublings, stats.get(WINDOWED))
        done += n
    return NoiseFit(cfg, {k: _value(cfg, k) for k in kinds}, trace, done, inflation)
