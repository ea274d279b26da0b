"""The score of one filter run against ground truth: what ``wekf replay`` and ``wekf evaluate`` print.

:func:`score_run` is the one place a run is scored (both commands call it, so they print the same
number for the same run): PRMSE / TDE on the uniform truth grid of :func:`filters.metrics.score_track`
(time without an estimate held and counted), the seconds without an estimate, the mean horizontal NEES
at the history epochs and NIS per degree of freedom per update kind (:mod:`filters.consistency`), and
the counted events (lost,
GNSS heading alignments).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from filters import metrics as fm
from filters.consistency import horizontal_nees, nis_per_kind
from filters.history import History, count_tags
from recordings.model import GroundTruth


@dataclass(frozen=True)
class RunScore:
    """A run scored against truth (horizontal); ``track`` holds the grid series."""

    prmse: float  # [m] on the uniform grid, held estimate counted
    tde: float  # [%] PRMSE / D x 100
    distance_m: float  # D: horizontal truth path length over the scored span
    no_estimate_s: float  # seconds of the scored span without an estimate (held)
    nees_h: float  # mean horizontal NEES at the history epochs (2 expected)
    nis_dof: dict[str, float] = field(default_factory=dict)  # per update kind: sum NIS / sum dof
    lost: int = 0  # "filter lost" events
    aligned: int = 0  # GNSS heading alignments (first and re-alignments)
    track: fm.ScoredTrack | None = None


def score_run(tracker: Any, truth: GroundTruth, *, t_until: float | None = None,
              rate_hz: float = fm.SCORE_RATE_HZ, hold_after_s: float = fm.HOLD_AFTER_S,
              history: History | None = None) -> RunScore:
    """Score a :class:`~filters.tracker.Tracker` (its history, updates and events so far) against
    ``truth`` from the first estimate (``t_estimates``) to the end of the truth (or ``t_until``, for a
    live readout). ``history``: score that one instead of the tracker's (its smoothed history,
    :meth:`~filters.tracker.Tracker.smoothed_history`; NIS and events stay the tracker's)."""
    h = tracker.history if history is None else history
    tags = count_tags(tracker.events)
    nis = {k: v.per_dof for k, v in sorted(nis_per_kind(tracker.updates).items())}
    if len(h.t) == 0 or (t_until is not None and t_until - tracker.t_estimates < 1.0 / rate_hz):
        nan = float("nan")
        return RunScore(nan, nan, nan, nan, nan, nis, tags["lost"], tags["aligned"])
    track = fm.score_track(h.t, h.p_n, truth.t, truth.p_n, tracker.t_estimates, t_end=t_until,
                           rate_hz=rate_hz, hold_after_s=hold_after_s)
    nees = horizontal_nees(h.t, h.p_n, h.P_pp, truth.t, truth.p_n, mask=h.t >= tracker.t_estimates)
    nees_h = float(np.nanmean(nees)) if np.isfinite(nees).any() else float("nan")
    return RunScore(track.prmse, track.tde, track.distance_m, track.no_estimate_s, nees_h, nis,
                    tags["lost"], tags["aligned"], track)
