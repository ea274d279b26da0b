"""The wheel constraints' R from the training recordings' truth: inflated until the position is consistent.

Why: the NHC's errors are not white. A tyre's slip angle in a turn, the toe of a rear wheel and the hub
IMU's axle tilt (0.8-1.3 deg on the WID car's rear DOTs) give the wheel centre a lateral velocity of
``v sin(angle)`` that lasts seconds to the whole drive. At 10 Hz the filter's lateral velocity follows
the constraint, so the NHC innovations stay tiny (NIS/dof 0.03-0.3) and the NIS-based fit of
:func:`filters.tuning.fit_measurement_noise` shrinks R further, while the integrated lateral error becomes
a cross-track position error the covariance does not contain (WID trial 02, IMU RR, seed 0: cross-track
error +0.7..+0.95 m for 40 s, along-track -0.2..0; horizontal NEES 10-16). Innovations cannot reveal an
error the state absorbs; the truth of the training recordings can.

Method: run the filter on the training recordings (which carry truth: RTK on the WID car) and scale the
R variance of the chosen kinds (default NHC) by ``step^i`` (i = 0 .. ``max_steps``), the first that makes
the horizontal NEES consistent: the median over the recordings of each one's mean horizontal NEES after
the estimates begin <= ``2 (1 + tol)`` (2 dof), or, where the scan's lowest statistic is within 0.22 of
that or above it, the smallest factor within the target's own tolerance (``tol`` x target, 0.22) of
that lowest one (it scans until the target is reached, the statistic rises past ``rise`` x its minimum,
or the range ends). Fold 08 RR, with the axle-tilt states, crept from 2.37 at 256x to 2.196 at 16384x:
"the first factor <= 2.2" took the NHC off (sigma 4.4 m/s, 08 RR 0.38 -> 0.46 m over 3 seeds). On the WID
folds the statistic falls from ~7-9 to ~2.4-2.5 by 512-1024x, then creeps down or up by hundredths over
the next 64x (the NHC as good as off). Two earlier rules read that flat tail wrongly (docs/filter.md,
"Zero-velocity update"): "the smallest factor within 5 % of the lowest statistic" moved fold 08's factor
512x -> 8192x between two curves equal to 0.02, and a knee rule ("the first factor whose next doubling
buys < 2 %") stopped at 1x on a curve whose first doubling bought 1.5 %. The median, so that
one training recording with a poor truth (WID trial 06's RTK has metre-level jumps) does not drive the
fit. Inflation only: a filter already consistent keeps its R. The result is the white-noise equivalent of
the persistent errors over the training drives; it is a property of the car and its sensors, so it
carries over to drives the fit never saw (leave-one-trial-out checks exactly that).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from filters.config import TrackerConfig
from filters.consistency import horizontal_nees
from filters.tracker import Tracker
from recordings.model import Recording

NEES_KINDS = ("wheel_speed", "nhc")
"""The update kinds whose R :func:`fit_nees_inflation` can inflate."""


@dataclass(frozen=True)
class NeesFit:
    """Result of :func:`fit_nees_inflation`: ``config`` with the inflated R, the variance ``factor``
    (1: none), ``trace`` the NEES statistic of each factor tried (factor ``step^i`` at index i)."""

    config: TrackerConfig
    factor: float
    trace: list[float]


def mean_nees_h(recording: Recording, cfg: TrackerConfig) -> float:
    """Mean horizontal NEES (2 dof) of one run of ``cfg`` on ``recording`` against its truth, over the
    history epochs after the estimates begin (NaN without truth or finite epochs)."""
    tr = recording.truth
    if tr is None:
        return math.nan
    trk = Tracker(recording, cfg).run()
    h = trk.history
    ne = horizontal_nees(h.t, h.p_n, h.P_pp, tr.t, tr.p_n, mask=h.t >= trk.t_estimates)
    return float(np.nanmean(ne)) if np.isfinite(ne).any() else math.nan


def _inflated(cfg: TrackerConfig, kinds: Sequence[str], var_scale: float) -> TrackerConfig:
    r = math.sqrt(var_scale)
    if "wheel_speed" in kinds:
        cfg = replace(cfg, wheel_speed_std=cfg.wheel_speed_std * r)
    if "nhc" in kinds:
        cfg = replace(cfg, nhc_std=(cfg.nhc_std[0] * r, cfg.nhc_std[1] * r))
    return cfg


def fit_nees_inflation(
    recordings: Sequence[Recording],
    base: TrackerConfig,
    *,
    kinds: Sequence[str] = ("nhc",),
    tol: float = 0.1,
    step: float = 2.0,
    max_steps: int = 16,
    rise: float = 1.25,
) -> NeesFit:
    """Inflate the R variance of ``kinds`` by ``step^i`` until the training NEES is consistent (module doc).

    ``recordings``: training recordings with truth (those without are skipped), GNSS as the filter will
    see it; ``base``: the configuration (its other noise already fitted). Returns the first factor whose
    statistic is <= ``2 (1 + tol)``. When none is (the kinds' R cannot explain all of the overconfidence:
    the statistic falls to a floor), :func:`choose_step` over the scan, which stops once the statistic
    exceeds ``rise`` x its minimum (past the floor) or at the end of the range. ``ValueError`` for an
    unknown kind, bad settings or no recording with truth.
    """
    bad = [k for k in kinds if k not in NEES_KINDS]
    if bad or not kinds:
        raise ValueError(f"fit_nees_inflation: kinds must be among {NEES_KINDS}, got {tuple(kinds)!r}")
    if not (
        tol > 0.0
        and step > 1.0
        and isinstance(max_steps, int)
        and max_steps >= 0
        and rise > 1.0
    ):
        raise ValueError(
            "fit_nees_inflation: tol > 0, step > 1, an int max_steps >= 0 and rise > 1 required"
        )
    recs = [r for r in recordings if r.truth is not None]
    if not recs:
        raise ValueError("fit_nees_inflation needs at least one training recording with truth")
    target = 2.0 * (1.0 + tol)
    trace: list[float] = []
    for i in range(max_steps + 1):
        stat = float(np.nanmedian([mean_nees_h(r, _inflated(base, kinds, step**i)) for r in recs]))
        if not math.isfinite(stat):
            break
        trace.append(stat)
        if stat <= target or stat > rise * min(trace):
            break
    if not trace:
        return NeesFit(base, 1.0, trace)
    i = choose_step(trace, target, tol)
    return NeesFit(_inflated(base, kinds, step**i), step**i, trace)


def choose_step(trace: Sequence[float], target: float, tol: float) -> int:
    """The step chosen from a scan's statistics (``trace[i]`` at factor ``step^i``): the first one within
    ``tol x target`` of the lowest, or <= ``target`` if that is higher (module doc): a statistic that
    creeps below the target only in the flat tail does not pull the choice there."""
    level = max(target, min(trace) + tol * target)
    return next(i for i, x in enumerate(trace) if x <= level)
