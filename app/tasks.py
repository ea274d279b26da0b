"""The evaluation's task functions: each a pure function of picklable inputs, run by :mod:`app.executor`.

The grain (what one :class:`app.executor.Task` is):

- :func:`variant_run`: one variant on one recording, one GNSS-noise seed, one R-inflation factor K: a point
  of the R sweep on a validation recording, or a test run. A test run's GNSS outages (every length and
  position) stay inside its task: each is a snapshot of that one filter run, restored afterwards, so an
  outage costs only its own length; a task per outage would re-run the filter up to every outage start.
- :func:`train_network`: one network training (sequential by nature: one task), and :func:`fold_options`:
  one fold's noise fit; both leave-one-trial-out steps run side by side as tasks.

The recording and the WMINet fixes come first, as the executor's shared objects (shipped once, not per
task); the GNSS noise of the seed is regenerated inside the task (cheap, deterministic).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from recordings.model import Recording

from . import evaluate as ev


def variant_run(recording: Recording, displacements: Any, *, imu: str, variant: str, cfg: ev.EvalConfig,
                seed: int, r_scale: float, test: bool = False, keep_series: bool = False,
                runner: Callable[..., ev.ScoredRun] | None = None) -> ev.ScoredRun:
    """:func:`app.evaluate.run_variant` of ``variant`` on ``recording`` with the GNSS of ``seed``; a
    ``test`` run adds the outages (:func:`app.evaluate.outage_plan`). ``runner`` replaces
    ``run_variant`` (tests)."""
    case = ev.Case(ev.regnss(recording, cfg.gnss, seed), displacements, imu)
    run = runner or ev.run_variant
    if not test:
        return run(case, variant, cfg, seed=seed, r_scale=r_scale)
    return run(case, variant, cfg, seed=seed, r_scale=r_scale, outages=ev.outage_plan(case, cfg),
               keep_series=keep_series)


def train_network(*recordings: Recording, train: Callable[[list[Recording]], Any]) -> Any:
    """``train(list(recordings))``: one network training (``train`` picklable for a process / Ray)."""
    return train(list(recordings))


def fold_options(*train: Recording, imu: str, cfg: ev.EvalConfig,
                 fit: Callable[..., dict[str, Any]]) -> dict[str, Any]:
    """One fold's Tracker options: ``fit(train, imu, cfg)`` (:func:`app.study.fold_tracker_options`)."""
    return fit(list(train), imu, cfg)
