"""Smoothing through the GNSS heading alignment: a hindsight second pass (offline only).

While the heading is aligned from GNSS (``heading="gnss"``, :class:`filters.heading.HeadingAligner`)
the filter runs with an arbitrary heading, the history holds GNSS-only positions, and the alignment
re-initializes the filter: the RTS chain of that forward pass cannot reach the aligning span. Once the
alignment is known, though, so is the heading at the first epoch: the alignment rotates the whole
dead-reckoned path (rigid while aligning) by ``delta`` about the vertical, and the filter started with
heading 0, so the first epoch's heading is ``delta``. The second pass is the same configuration run
again from the start with that heading given (``heading="given"``, the store on), so every GNSS fix
is an ordinary update from the first epoch on, nothing re-initializes the filter, and the
backward pass (:func:`filters.smoother.smooth_history`) covers the whole run. The switch changes of
the first pass (``Tracker.switch_changes``) are replayed at their times; pushed IMU samples are
pushed again.

The prior of that heading: the fit's ``sigma`` was computed from the same fixes that the second pass
now uses as updates, so a prior that tight would count them twice. The second pass therefore takes the
widest heading uncertainty the alignment itself hands to the filter (``align_timeout_max_sigma_rad``,
30 deg by default; the filter's error-state updates are built to converge from there) or the fit's
sigma if larger: the hindsight heading serves as the linearization point and the information comes
from the fixes once (with a 30 deg prior and a 1-3 deg fit the prior adds ~1 % to the heading
information). Why a second pass rather than linking the first pass's aligning segment (rotating its
stored rows by the fit's ``R3``, ``T``): that segment had no GNSS update and the alignment replaces
P (position from one fix, heading from the fit, correlations zeroed), which is no Kalman step from the
segment's last epoch, so no RTS gain links across it; a segment linked by hand would be the rigid fit
of the dead-reckoned path again (what the filtered ``aligning`` rows already show), not a smoother.
Cost: one more forward pass with the store (docs/filter.md, "RTS smoother").

The causal (filtered) track, its numbers and its alignment are untouched: the second pass is a
separate Tracker. A later re-alignment (the filter lost) still breaks the second pass's chain there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from filters.config import TrackerConfig
from filters.displacements import DisplacementFixes
from filters.esekf import FilterDivergence
from filters.heading import AlignmentFit
from filters.history import History
from filters.smoother import smooth_history
from recordings.conventions import wrap_angle
from recordings.model import Recording


@dataclass(frozen=True)
class PushedImu:
    """Pushed IMU samples of a live Tracker (copies), to push again."""

    period: float
    t: np.ndarray
    f: np.ndarray
    w: np.ndarray


@dataclass(frozen=True)
class HindsightInputs:
    """What the second pass needs, captured from a first pass (cheap: no filter state is copied)."""

    recording: Recording
    config: TrackerConfig  # the second pass's: heading given, store on
    displacements: DisplacementFixes | None
    changes: tuple[tuple[float, str, Any], ...]  # the first pass's switch changes (t, name, value)
    t_end: float  # the first pass's time: the second pass goes as far
    alignment: AlignmentFit
    pushed: PushedImu | None = None


def hindsight_yaw_std(cfg: TrackerConfig, fit: AlignmentFit) -> float:
    """The second pass's prior heading sigma [rad] (module doc: wide, so the fixes count once)."""
    return max(float(cfg.align_timeout_max_sigma_rad), float(fit.sigma))


def hindsight_config(cfg: TrackerConfig, fit: AlignmentFit) -> TrackerConfig:
    """``cfg`` with the first epoch's heading given from the alignment ``fit`` (module doc)."""
    return replace(cfg, heading="given", initial_yaw=float(wrap_angle(fit.delta)),
                   init=replace(cfg.init, yaw_std=hindsight_yaw_std(cfg, fit)), store_smoother=True)


def hindsight_inputs(tracker: Any) -> HindsightInputs | None:
    """The second pass's inputs from a :class:`~filters.tracker.Tracker` whose heading was aligned from
    GNSS; None when there is nothing to redo (heading known from the start, or not aligned yet)."""
    fit = tracker.heading.s.first
    if tracker.cfg.heading != "gnss" or fit is None:
        return None
    pushed = None
    if tracker.pushed:
        imu = tracker.imu
        pushed = PushedImu(imu.period, imu.t.copy(), imu.f.copy(), imu.w.copy())
    return HindsightInputs(tracker.recording, hindsight_config(tracker.cfg, fit), tracker.displacements,
                           tuple(tracker.switch_changes), float(tracker.t), fit, pushed)


def second_pass(inputs: HindsightInputs, tracker_cls: type) -> Any:
    """Run the second pass (a ``tracker_cls``, i.e. :class:`~filters.tracker.Tracker`) to ``t_end``,
    replaying the switch changes at their times."""
    p = inputs.pushed
    if p is None:
        trk = tracker_cls(inputs.recording, inputs.config, inputs.displacements)
        for t, name, value in inputs.changes:
            trk.advance_to(t)
            trk.set_switch(name, value)
        trk.advance_to(inputs.t_end)
        return trk
    trk = tracker_cls(inputs.recording, inputs.config, inputs.displacements, imu_period_s=p.period)
    i = 0
    for t, name, value in (*inputs.changes, (math.inf, "", None)):
        j = int(np.searchsorted(p.t, t, side="right"))
        if j > i:
            trk.push_imu(p.t[i:j], p.f[i:j], p.w[i:j])
            i = j
        if name:
            trk.set_switch(name, value)
    return trk


def smooth_tracker(tracker: Any, through_alignment: bool = True) -> History:
    """A Tracker's smoothed history (:meth:`filters.tracker.Tracker.smoothed_history`): of the hindsight
    second pass after a GNSS heading alignment (``through_alignment``), else, or when that pass diverged,
    of the Tracker's own store (:func:`filters.smoother.smooth_history`)."""
    inputs = hindsight_inputs(tracker) if through_alignment else None
    h = None if inputs is None else smooth_hindsight(inputs, type(tracker))
    return smooth_history(tracker.smoother_store, tracker.history, tracker.geom) if h is None else h


def smooth_hindsight(inputs: HindsightInputs, tracker_cls: type) -> History | None:
    """The smoothed history of the second pass (module doc); None when it diverged (the caller falls
    back to the first pass's own smoother)."""
    try:
        trk = second_pass(inputs, tracker_cls)
    except FilterDivergence:
        return None
    return smooth_history(trk.smoother_store, trk.history, trk.geom)
