"""Studies over several evaluations: every filter-IMU choice, and leave-one-trial-out.

A :class:`Study` is a list of :class:`StudyPart` (one :func:`app.evaluate.evaluation` per filter IMU and, for
leave-one-trial-out, per :class:`Fold`), summarized per trial and written as tables. The folds are the
guard against tuning to the trials the project was built on: no fold's network training, noise fit or
R-inflation choice sees its test trial (:class:`Fold` refuses it).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from recordings.model import Recording, to_jsonable

from . import tasks
from .eval_tables import (
    RUN_FIGURES,
    _fmt,
    _mean,
    _write_triplet,
    markdown_tables,
    regnss,
    results_csv,
    results_json,
    summary,
)
from .evaluate import Case, EvalConfig, EvalResult, evaluation
from .executor import Executor, Parallel, Plan, SerialExecutor, Task, one_step, run_plans
from .presets import PRESETS

log = logging.getLogger(__name__)

#: Outage length [s] whose drift the study tables report per trial.
STUDY_OUTAGE_S = 30.0


# --- studies: every filter-IMU choice, leave-one-trial-out -----------------------------------------


@dataclass(frozen=True)
class Fold:
    """One leave-one-trial-out fold: ``test`` is never fitted on. Everything fitted for the fold (the
    final network, the noise tuning) sees ``train`` only; the R-inflation factor is chosen on ``val``
    with a network trained on ``fit`` (``fit`` + ``val`` = ``train``). Validated at construction."""

    test: str
    train: tuple[str, ...]
    fit: tuple[str, ...]
    val: tuple[str, ...]

    def __post_init__(self) -> None:
        if self.test in (*self.train, *self.fit, *self.val):
            raise ValueError(f"fold of test trial {self.test!r}: it is also a training/validation trial")
        if not self.val or not self.fit or set(self.fit) & set(self.val):
            raise ValueError(f"fold {self.test!r}: fit {self.fit} and val {self.val} must be non-empty and "
                             "disjoint")
        if sorted((*self.fit, *self.val)) != sorted(self.train):
            raise ValueError(f"fold {self.test!r}: fit {self.fit} + val {self.val} != train {self.train}")


def loto_folds(names: Sequence[str]) -> list[Fold]:
    """Leave-one-trial-out over ``names`` (>= 3, distinct): each is tested once, trained on the others;
    the validation trial is the training trial after the test one (cyclically), so each trial
    validates once."""
    names = list(names)
    if len(set(names)) != len(names) or len(names) < 3:
        raise ValueError(f"leave-one-trial-out needs >= 3 distinct trials, got {names}")
    folds = []
    for i, n in enumerate(names):
        train = tuple(names[i + 1:] + names[:i])  # cyclic order after the test trial
        folds.append(Fold(n, train, train[1:], train[:1]))
    return folds


def fold_only(trials: Mapping[str, Recording], names: Sequence[str], fold: Fold) -> list[Recording]:
    """The recordings of ``names`` for fitting in ``fold``; refuses the fold's test trial."""
    if fold.test in names:
        raise ValueError(f"fold {fold.test!r}: its test trial cannot be fitted on")
    return [trials[n] for n in names]


FIT_SEED = 1_000_003  # GNSS-noise seed of the training recordings the noise is fitted on (no test seed)


def fold_tracker_options(train: Sequence[Recording], imu_id: str, cfg: EvalConfig) -> dict[str, Any]:
    """The Tracker options of a fold: ``cfg.tracker_options`` plus, with ``cfg.fit_noise``, the noise
    fitted on the fold's training recordings only (:func:`filters.tuning.fit_noise` on the EKF + NHC +
    wheel speed configuration: the IMU noise profile, wheel-speed and NHC sigmas, as
    ``scripts/noise_loto.py`` transfers them). ``train`` comes from :func:`fold_only`."""
    options = dict(cfg.tracker_options)
    if not cfg.fit_noise:
        return options
    from filters.tuning import fit_noise

    # the fit sees the GNSS the tested filter will see (cfg.gnss, a seed no test run uses), not the
    # recordings' own fixes (RTK on the WID car): the NIS and whiteness it fits on depend on the fixes' noise
    seen = [r if getattr(r, "truth", None) is None or getattr(r, "origin", None) is None
            else regnss(r, cfg.gnss, FIT_SEED) for r in train]
    nf = fit_noise(seen, PRESETS["ekf-nhc"].tracker_config(imu_id, **options))
    fit = nf.config
    log.info("noise fitted on %s (%s): wheel_speed_std %s, nhc_std %s (NEES inflation %g, NEES_h %s)",
             [r.name for r in train], imu_id, fit.wheel_speed_std, fit.nhc_std, nf.nees_inflation,
             nf.nis_per_dof.get("nees_h"))
    return {**options, "noise": fit.noise, "wheel_speed_std": fit.wheel_speed_std, "nhc_std": fit.nhc_std}


@dataclass
class StudyPart:
    """One :func:`evaluate` of a study: its result, the filter IMU of every case, the fold (LOTO)."""

    imu: str
    result: EvalResult
    fold: Fold | None = None


@dataclass
class Study:
    """Several evaluations reported together: one per filter IMU (and per fold for LOTO). ``apart``
    names test recordings reported beside the mean (their truth is poor), never in it."""

    title: str
    parts: list[StudyPart]
    apart: tuple[str, ...] = ()
    notes: list[str] = field(default_factory=list)


def evaluate_imus(
    make_cases: Callable[[str], tuple[Sequence[Case], Sequence[Case]]],
    imus: Sequence[str],
    cfg: EvalConfig,
    *,
    progress: bool = True,
    chosen_r: Mapping[str, float] | None = None,
    title: str = "",
    fold: Fold | None = None,
    executor: Executor | None = None,
) -> list[StudyPart]:
    """:func:`evaluate` once per filter IMU, side by side (:func:`app.executor.run_plans`);
    ``make_cases(imu) -> (test, val)`` builds its cases."""
    ex = executor or SerialExecutor()
    plans = _imu_plans(make_cases, imus, cfg, ex, chosen_r, title)
    return [StudyPart(imu, res, fold) for imu, res in zip(imus, run_plans(ex, plans, progress), strict=True)]


def _imu_plans(make_cases: Callable[[str], tuple[Sequence[Case], Sequence[Case]]], imus: Sequence[str],
               cfg: EvalConfig, ex: Executor, chosen_r: Mapping[str, float] | None, title: str) -> list[Plan]:
    """One :func:`app.evaluate.evaluation` plan per filter IMU."""
    if not imus or len(set(imus)) != len(imus):
        raise ValueError(f"filter IMUs must be distinct and at least one, got {list(imus)}")
    plans = []
    for imu in imus:
        test, val = make_cases(imu)
        bad = [c.name for c in (*test, *val) if c.imu_id != imu]
        if bad:
            raise ValueError(f"cases {bad} do not mechanize {imu!r}")
        t = f"{title}, filter IMU {imu}" if title else f"filter IMU {imu}"
        plans.append(evaluation(test, val, cfg, ex, chosen_r=chosen_r, title=t))
    return plans


#: The priority of a training and of a fold's noise fit: every run of the fold waits for them and they are
#: much longer than a run, so they start first (among themselves in the order they were made).
UPSTREAM = float("inf")


def _train_tasks(ex: Executor, train_sets: Sequence[tuple[str, Sequence[Recording]]],
                 train_network: Callable[[list[Recording]], Any]) -> list[Task]:
    return [Task(f"train a network on {'/'.join(r.name for r in recs)} ({what})", tasks.train_network,
                 tuple(ex.share(r) for r in recs), {"train": train_network}, priority=UPSTREAM)
            for what, recs in train_sets]


def train_networks(ex: Executor, train_sets: Sequence[tuple[str, Sequence[Recording]]],
                   train_network: Callable[[list[Recording]], Any], progress: bool = False) -> list[Any]:
    """One network per ``(what, recordings)``, each training one task on ``ex``, side by side."""
    return ex.map(_train_tasks(ex, train_sets, train_network), desc="trainings", progress=progress)


def run_loto(
    trials: Mapping[str, Recording],
    cfg: EvalConfig,
    *,
    imus: Sequence[str],
    train_network: Callable[[list[Recording]], Any],
    make_case: Callable[[Recording, Any, str], Case],
    progress: bool = True,
    title: str = "",
    executor: Executor | None = None,
) -> list[StudyPart]:
    """Leave-one-trial-out over ``trials`` (id -> recording): per fold, ``train_network`` on the fold's
    ``fit`` (the validation network, R chosen on ``val``) and on its ``train`` trials (the tested
    network; both only when a WMINet variant is evaluated, each reused for every IMU, seed and
    variant), the noise tuning :func:`fold_tracker_options` on ``train``, then every IMU on the test
    trial. ``make_case(recording, network or None, imu)``. Every fold is a plan on ``executor`` (default
    serial), all side by side: its trainings and noise fits are tasks, and its evaluation starts as soon
    as they are done, whatever the other folds' state.
    """
    ex = executor or SerialExecutor()
    folds = loto_folds(list(trials))
    plans = [_fold_plan(trials, f, cfg, imus, ex, train_network, make_case, title) for f in folds]
    return [part for parts in run_plans(ex, plans, progress) for part in parts]


def _fold_plan(trials: Mapping[str, Recording], fold: Fold, cfg: EvalConfig, imus: Sequence[str],
               ex: Executor, train_network: Callable[[list[Recording]], Any],
               make_case: Callable[[Recording, Any, str], Case], title: str) -> Plan:
    """One fold of :func:`run_loto`: its trainings and noise fits side by side, then its evaluations."""
    wminet = any(PRESETS[v].wminet for v in cfg.variants)
    trains = _train_tasks(ex, [(f"fold {fold.test}: {what}", fold_only(trials, names, fold))
                               for what, names in (("validation network", fold.fit), ("tested", fold.train))],
                          train_network) if wminet else []
    fits = [Task(f"noise fit of fold {fold.test} ({imu})", tasks.fold_options,
                 tuple(ex.share(r) for r in fold_only(trials, fold.train, fold)),
                 {"imu": imu, "cfg": cfg, "fit": fold_tracker_options}, priority=UPSTREAM) for imu in imus]
    nets, options = yield Parallel([one_step("trainings", trains), one_step("fold fits", fits)])
    m_val, m_fin = nets if wminet else (None, None)

    def cases(imu: str) -> tuple[list, list]:
        return ([make_case(trials[fold.test], m_fin, imu)],
                [make_case(trials[n], m_val, imu) for n in fold.val])

    plans: list[Plan] = []
    for imu, opts in zip(imus, options, strict=True):
        t = f"{title}: test {fold.test} (trained on {'/'.join(fold.train)}, R chosen on {'/'.join(fold.val)})"
        plans += _imu_plans(cases, [imu], replace(cfg, tracker_options=opts), ex, None, t)
    results = yield Parallel(plans)
    return [StudyPart(imu, res, fold) for imu, res in zip(imus, results, strict=True)]


def study_summary(study: Study) -> dict[str, Any]:
    """The study's numbers (JSON ``study``; keys documented in docs/evaluation.md).

    ``trials[recording][imu][variant]``: mean over seeds of every :data:`RUN_FIGURES` entry,
    ``nis_dof`` per kind, ``drift30_pct`` (mean drift of the 30 s outages), ``r_scale`` (the chosen
    WMINet R-inflation factor; None for the variants without WMINet).
    ``mean[imu][variant]``: the mean and the max PRMSE over the trials not in ``apart``, and the mean
    30 s drift and NEES_h over them. ``spread[variant][recording]``: max - min PRMSE over the IMUs
    (``"mean"``: over the trials not in ``apart``).
    """
    trials: dict[str, dict[str, dict[str, dict[str, Any]]]] = {}
    for part in study.parts:
        res = part.result
        sm = summary(res)
        for n in res.test_names:
            per_v = trials.setdefault(n, {}).setdefault(part.imu, {})
            for v in sm["prmse"]:
                drift = [o.drift_pct for r in res.runs if r.variant == v and r.recording == n
                         for o in r.outages if o.length == STUDY_OUTAGE_S]
                per_v[v] = {**{k: sm[k][v][n] for k in RUN_FIGURES}, "nis_dof": sm["nis_dof"][v][n],
                            "drift30_pct": _mean(drift), "r_scale": res.chosen_r.get(v)}
    imus = list(dict.fromkeys(p.imu for p in study.parts))
    main = [n for n in trials if n not in study.apart]
    mean: dict[str, dict[str, dict[str, float]]] = {}
    spread: dict[str, dict[str, float]] = {}
    variants = list(dict.fromkeys(v for n in trials for i in trials[n] for v in trials[n][i]))
    for imu in imus:
        for v in variants:
            rows = [trials[n][imu][v] for n in main if v in trials[n].get(imu, {})]
            pr = [r["prmse"] for r in rows]
            mean.setdefault(imu, {})[v] = {
                "prmse": _mean(pr), "prmse_max": max((x for x in pr if math.isfinite(x)), default=math.nan),
                "drift30_pct": _mean(r["drift30_pct"] for r in rows),
                "nees_h": _mean(r["nees_h"] for r in rows), "n_trials": len(rows),
                "smoothed_prmse": _mean(r["smoothed_prmse"] for r in rows)}
    for v in variants:
        sp = {}
        for n in trials:
            pr = [trials[n][i][v]["prmse"] for i in imus if v in trials[n].get(i, {})]
            pr = [x for x in pr if math.isfinite(x)]
            sp[n] = max(pr) - min(pr) if len(pr) == len(imus) and len(imus) > 1 else math.nan
        sp["mean"] = _mean(sp[n] for n in main)
        spread[v] = sp
    return {"imus": imus, "apart": list(study.apart), "main_trials": main, "trials": trials, "mean": mean,
            "spread": spread}


def study_markdown(study: Study, details: bool = True) -> str:
    """A table per test trial (every variant x filter IMU), the summary over the trials (those in
    ``apart`` beside it) and the IMU spread; then (``details``) every part's own tables."""
    s = study_summary(study)
    lines = [f"### {study.title}", ""] if study.title else []
    for n, per_imu in s["trials"].items():
        apart = " (reported apart: not in the mean)" if n in study.apart else ""
        lines += [f"**Trial {n}{apart}** (mean over seeds; drift: {STUDY_OUTAGE_S:g} s GNSS outages, % of "
                  "distance; NEES_h 2 and NIS/dof 1 expected)", "",
                  "| variant | IMU | PRMSE [m] | TDE [%] | drift 30 s [%] | NEES_h | NIS/dof | lost "
                  "| aligned | no estimate [s] | K |", "|---" * 11 + "|"]
        for imu, per_v in per_imu.items():
            for v, d in per_v.items():
                nis = ", ".join(f"{k} {_fmt(x)}" for k, x in d["nis_dof"].items()) or "n/a"
                lines.append(f"| {PRESETS[v].label} | {imu} | {_fmt(d['prmse'])} | {_fmt(d['tde'])} | "
                             f"{_fmt(d['drift30_pct'], 1)} | {_fmt(d['nees_h'])} | {nis} | "
                             f"{_fmt(d['lost'], 1)} | {_fmt(d['aligned'], 1)} | "
                             f"{_fmt(d['no_estimate_s'], 1)} | {_fmt(d['r_scale'] or math.nan, 0)} |")
        lines.append("")
    main = "/".join(s["main_trials"])
    lines += [f"**Summary over {main}** (mean PRMSE, worst trial, mean {STUDY_OUTAGE_S:g} s drift and NEES_h"
              + (f"; {'/'.join(study.apart)} apart" if study.apart else "") + ")", "",
              "| variant | IMU | mean PRMSE [m] | max PRMSE [m] | drift 30 s [%] | NEES_h "
              "| smoothed PRMSE [m] |"
              + "".join(f" {n} PRMSE [m] |" for n in study.apart), "|---" * (7 + len(study.apart)) + "|"]
    for imu, per_v in s["mean"].items():
        for v, d in per_v.items():
            ap = "".join(f" {_fmt(s['trials'][n][imu][v]['prmse'])} |" for n in study.apart
                         if v in s["trials"].get(n, {}).get(imu, {}))
            lines.append(f"| {PRESETS[v].label} | {imu} | {_fmt(d['prmse'])} | {_fmt(d['prmse_max'])} | "
                         f"{_fmt(d['drift30_pct'], 1)} | {_fmt(d['nees_h'])} | "
                         f"{_fmt(d['smoothed_prmse'])} |{ap}")
    lines.append("")
    if len(s["imus"]) > 1:
        names = list(s["trials"])
        lines += [f"**Filter-IMU spread** (max - min PRMSE [m] over {'/'.join(s['imus'])})", "",
                  "| variant | " + " | ".join(names) + f" | mean over {main} |",
                  "|---" * (len(names) + 2) + "|"]
        for v, sp in s["spread"].items():
            lines.append(f"| {PRESETS[v].label} | " + " | ".join(_fmt(sp[n]) for n in names)
                         + f" | {_fmt(sp['mean'])} |")
        lines.append("")
    lines += [f"- {n}" for n in study.notes] + ([""] if study.notes else [])
    if details:
        for part in study.parts:
            lines += [markdown_tables(part.result).replace("### ", "#### ", 1), ""]
    return "\n".join(lines)


def study_json(study: Study, extra: Mapping[str, Any] | None = None) -> str:
    """``{"title", "study": study_summary, "parts": [{"imu", "fold", **results_json}], "notes", **extra}``."""
    parts = [{"imu": p.imu, "fold": asdict(p.fold) if p.fold else None, **json.loads(results_json(p.result))}
             for p in study.parts]
    doc = {"title": study.title, "study": study_summary(study), "parts": parts, "notes": study.notes,
           **(dict(extra) if extra else {})}
    return json.dumps(to_jsonable(doc), indent=1)


def write_study(study: Study, out_dir: str | Path, stem: str, extra: Mapping[str, Any] | None = None,
                preamble: str = "") -> dict[str, Path]:
    """The study's ``<stem>.md|.json|.csv`` (the csv: every part's rows, one header)."""
    csvs = [results_csv(p.result).splitlines(keepends=True) for p in study.parts]
    csv_text = "".join(csvs[0][:1] + [row for c in csvs for row in c[1:]]) if csvs else ""
    return _write_triplet(out_dir, stem, study_markdown(study), study_json(study, extra), csv_text, preamble)

