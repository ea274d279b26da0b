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
P (with the rigid fit's covariance, ``heading.aligned_covariance``), which is no Kalman step from the
segment's last epoch, so no RTS gain links across it; a segment linked by hand would be the rigid fit
of the dead-reckoned path again (what the filtered ``aligning`` rows already show), not a smoother.
Cost: the second pass runs only to the first pass's first epoch after the alignment and is spliced
onto the first pass's own smoother there (:mod:`filters.smoother_splice`: exact for a linear-Gaussian
model); the full second pass runs when the splice's predicted error (:func:`splice_error`) exceeds
:data:`SPLICE_TOL` or the filter estimates an augmented parameter (:data:`PARAMETER_KEYS`), and the
first pass's events say so (docs/filter.md, "RTS smoother").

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
from filters.history import HIST_FIELDS, Event, History
from filters.smoother import _error_row, history_rows, smooth_history
from filters.smoother_splice import splice
from filters.smoother_store import SmootherStore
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


def second_pass(inputs: HindsightInputs, tracker_cls: type, t_stop: float | None = None,
                resume: tuple[Any, float] | None = None) -> Any:
    """Run the second pass (a ``tracker_cls``, i.e. :class:`~filters.tracker.Tracker`) to ``t_end`` (or
    ``t_stop`` when earlier), replaying the switch changes at their times; ``resume``: (a second pass
    already run to a ``t_stop``, that time) to carry on from."""
    t_end = inputs.t_end if t_stop is None else min(inputs.t_end, t_stop)
    t_from = -math.inf if resume is None else resume[1]
    p = inputs.pushed
    if p is None:
        trk = resume[0] if resume else tracker_cls(inputs.recording, inputs.config, inputs.displacements)
        for t, name, value in inputs.changes:
            if t > t_end:
                break
            if t > t_from:
                trk.advance_to(t)
                trk.set_switch(name, value)
        trk.advance_to(t_end)
        return trk
    trk = (tracker_cls(inputs.recording, inputs.config, inputs.displacements, imu_period_s=p.period)
           if resume is None else resume[0])
    i = int(np.searchsorted(p.t, t_from, side="right")) if resume is not None else 0
    n_end = int(np.searchsorted(p.t, t_end, side="right"))
    for t, name, value in (*inputs.changes, (math.inf, "", None)):
        j = min(int(np.searchsorted(p.t, t, side="right")), n_end)
        if j > i:
            trk.push_imu(p.t[i:j], p.f[i:j], p.w[i:j])
            i = j
        if name and t_from < t <= t_end:
            trk.set_switch(name, value)
    return trk


@dataclass(frozen=True)
class FirstPass:
    """What the splice (:mod:`filters.smoother_splice`) needs of the first (causal) pass: its store and
    filtered history (a frozen view of a live one: :meth:`SmootherStore.frozen`)."""

    store: SmootherStore
    history: History


#: The largest :func:`splice_error` [smoothed sigmas] at which the splice stands in for the full second
#: pass (a tenth of a sigma: well inside the smoothed NEES band's width; docs/filter.md).
SPLICE_TOL = 0.1

#: How far past the junction the second pass runs [s] before its epoch there is looked up (its
#: history records the junction epoch when it reaches it; the margin covers a pushed replay's lag).
JUNCTION_MARGIN_S = 1.0
#: How much further the second pass runs between two looks for the junction (find_junction) [s].
JUNCTION_STEP_S = 5.0


def junction_row(history: History) -> int | None:
    """The first pass's first epoch after its first GNSS heading alignment (the splice's junction), or
    None when the history never left (or never had) the aligning state."""
    al = np.asarray(history.aligning, dtype=bool)
    if not al.any():
        return None
    after = np.nonzero(~al[int(np.argmax(al)):])[0]
    return None if after.size == 0 else int(np.argmax(al)) + int(after[0])


def smooth_tracker(tracker: Any, through_alignment: bool = True) -> History:
    """A Tracker's smoothed history (:meth:`filters.tracker.Tracker.smoothed_history`): of the hindsight
    second pass after a GNSS heading alignment (``through_alignment``; spliced onto the Tracker's own
    store at the alignment, :func:`smooth_hindsight`; a fallback to the full second pass is added to the
    Tracker's events), else, or when that pass diverged, of the Tracker's own store
    (:func:`filters.smoother.smooth_history`)."""
    inputs = hindsight_inputs(tracker) if through_alignment else None
    res = None if inputs is None else smooth_hindsight(inputs, type(tracker),
                                                       FirstPass(tracker.smoother_store, tracker.history))
    if res is None:
        return smooth_history(tracker.smoother_store, tracker.history, tracker.geom)
    if res.event is not None:
        tracker.events.append(res.event)
    return res.history


@dataclass(frozen=True)
class HindsightResult:
    """A smoothed history through the alignment; ``spliced_at`` the junction time (None: the full second
    pass ran), ``t_second`` how far the second pass ran, ``event`` a fallback's explanation."""

    history: History
    spliced_at: float | None
    t_second: float
    event: Event | None = None


def splice_error(x_fA: np.ndarray, P_fA: np.ndarray, x_fB: np.ndarray, P_fB: np.ndarray) -> float:
    """The splice's expected deviation from the full second pass in smoothed sigmas
    (:mod:`filters.smoother_splice`): after the junction the two passes linearize at attitudes that
    differ by ``dtheta`` [rad], which changes the Jacobians by a relative ``dtheta``, applied to a
    correction of ``d`` sigmas (the Mahalanobis distance of the two filtered states at the junction):
    ``dtheta * d``. ``dtheta`` is their attitude difference at the junction or, when larger, their
    combined attitude sigma (what the difference may grow to later: both estimate the same attitude)."""
    e = _error_row(np.asarray(x_fA, dtype=float), np.asarray(x_fB, dtype=float))
    d = float(np.sqrt(max(e @ np.linalg.solve(np.asarray(P_fA, dtype=float), e), 0.0)))
    sig = math.sqrt(float(np.trace(np.asarray(P_fA)[6:9, 6:9]) + np.trace(np.asarray(P_fB)[6:9, 6:9])))
    return max(float(np.linalg.norm(e[6:9])), sig) * d


def parameters_agree(par_A: np.ndarray, par_B: np.ndarray, tol: float) -> bool:
    """Whether two passes know the augmented parameters alike at an epoch (rows of
    :meth:`SmootherStore.parameters`, (K, 2) mean and variance): the same ones held, each mean within
    ``tol`` of the second pass's sigma and the variances within a factor ``1 + tol``."""
    held_A, held_B = np.isfinite(par_A[:, 1]), np.isfinite(par_B[:, 1])
    if np.any(held_A != held_B):
        return False
    for (m_a, v_a), (m_b, v_b) in zip(par_A[held_A], par_B[held_B], strict=True):
        if v_a <= 0.0 or v_b <= 0.0 or abs(m_a - m_b) > tol * math.sqrt(v_b):
            return False
        if max(v_a / v_b, v_b / v_a) > 1 + tol:
            return False
    return True


def find_junction(first: FirstPass, j0: int, second: Any, tol: float) -> tuple[int, int] | None:
    """The splice's junction if the second pass's newest epoch will do: an epoch at or after the first
    pass's row ``j0`` that both passes recorded, at which their parameters agree
    (:func:`parameters_agree`) and :func:`splice_error` is within ``tol``. Returns (first pass row,
    second pass row), or None (not yet: the caller runs the second pass further and asks again)."""
    st_B, t_A = second.smoother_store, first.history.t
    n_B = len(st_B)
    if len(first.store) != len(t_A) or not n_B:
        return None
    t_B = st_B.times(n_B - 4)  # the newest epochs' times (the store's: no history rebuilt)
    for i in range(len(t_B) - 1, -1, -1):  # the newest common epoch
        jb = n_B - len(t_B) + i
        ka = int(np.searchsorted(t_A, t_B[i]))
        if ka < j0:
            return None
        if ka < len(t_A) and abs(float(t_A[ka]) - float(t_B[i])) < 1e-9:
            break
    else:
        return None
    if not parameters_agree(first.store.parameters(ka, ka + 1)[0], st_B.parameters(jb, jb + 1)[0], tol):
        return None
    fA, fB = first.store.epochs(ka, ka + 1), st_B.epochs(jb, jb + 1)
    return (ka, jb) if splice_error(fA.x_post[0], fA.P_post[0], fB.x_post[0], fB.P_post[0]) <= tol else None


def smooth_hindsight(inputs: HindsightInputs, tracker_cls: type, first: FirstPass | None = None,
                     tol: float | None = None) -> HindsightResult | None:
    """The smoothed history of the second pass (module doc); None when it diverged (the caller falls
    back to the first pass's own smoother). With the first pass (``first``) the second pass runs only
    until an epoch after the first pass's alignment at which the two passes' parameters agree and the
    splice's predicted error is within ``tol`` (default :data:`SPLICE_TOL`; :func:`find_junction`,
    looked for every :data:`JUNCTION_STEP_S`), and is spliced onto the first pass's smoother there
    (:func:`filters.smoother_splice.splice`); else, or without ``first``, the full second pass (and
    an event that says why)."""
    tol = SPLICE_TOL if tol is None else tol
    j0 = None if first is None else junction_row(first.history)
    why = "" if first is None else "no epoch after the alignment in the first pass"
    try:
        if first is None or j0 is None:
            trk = second_pass(inputs, tracker_cls)
        else:
            t = float(first.history.t[j0]) + JUNCTION_MARGIN_S
            trk = second_pass(inputs, tracker_cls, t_stop=t)
            while True:
                jn = find_junction(first, j0, trk, tol)
                if jn is not None:
                    j_A, j_B = jn
                    if len(trk.history.t) != len(trk.smoother_store):
                        raise ValueError("the second pass's store and history differ in length")
                    x_s, P_s = splice(first.store, j_A, trk.smoother_store, j_B)
                    filtered = concat_histories(trk.history, 0, j_B, first.history, j_A)
                    return HindsightResult(history_rows(x_s, P_s, filtered, trk.geom),
                                           float(first.history.t[j_A]), float(trk.t))
                if t >= inputs.t_end:
                    break
                trk = second_pass(inputs, tracker_cls, t_stop=t + JUNCTION_STEP_S, resume=(trk, t))
                t += JUNCTION_STEP_S
            why = (f"no epoch after the alignment at {float(first.history.t[j0]):.2f} s where the passes "
                   f"agree within {tol:g} sigma")
    except FilterDivergence:
        return None
    h = smooth_history(trk.smoother_store, trk.history, trk.geom)
    ev = None if not why else Event(float(inputs.t_end), f"smoother: full second pass ({why})", "WARN")
    return HindsightResult(h, None, float(trk.t), ev)


def concat_histories(h1: History, a1: int, b1: int, h2: History, a2: int) -> History:
    """Rows ``a1:b1`` of ``h1`` followed by rows ``a2:`` of ``h2``."""
    return History(**{f: np.concatenate([getattr(h1, f)[a1:b1], getattr(h2, f)[a2:]]) for f in HIST_FIELDS})
