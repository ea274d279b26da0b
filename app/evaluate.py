"""Evaluation: the paper's Tables I / II, the variants a reviewer asks for, outages, Monte Carlo.

What is compared (:data:`app.presets.PRESETS`, the columns of every table):

- ``ekf``       EKF, GNSS position updates only (the paper's baseline).
- ``wekf``      the paper's WEKF: + WMINet *absolute* position updates (the filter's wheel-centre position at
                the window start plus the network's displacement), R inflated by the factor ``K``.
- ``wekf-rel``  + WMINet *relative* displacement updates against a cloned window-start state.
- ``ekf-nhc``   EKF + non-holonomic constraint + wheel speed (Wheel-INS-style classical baseline).
- ``wekf-nhc``  the paper's WEKF + NHC + wheel speed.

Protocol (what keeps the numbers honest):

- Every variant is scored by :func:`app.scoring.score_run` (the same function ``wekf replay`` prints) on
  one common uniform grid (``eval_rate_hz``, from the filter start to the end of the truth), the
  estimate linearly interpolated from the filter's per-epoch history, so no variant is favoured by
  being sampled right after its own updates; inside a hole of the history (> ``hold_after_s``, e.g. a
  lost filter) the last estimate is held and the time counts (reported as seconds without estimate).
  PRMSE / TDE are the paper's definitions (horizontal; TDE = PRMSE / D x 100, D = horizontal truth path
  length over the scored span). Per run also: mean horizontal NEES, NIS per dof per update kind, the
  lost / GNSS-alignment event counts.
- The initial heading is the Tracker's default (GNSS course, what a user gets); ``heading="truth"`` in
  ``tracker_options`` is the oracle.
- GNSS noise is regenerated per Monte Carlo seed from the truth antenna track with the one GNSS error
  model (:func:`regnss`); the WMINet fixes do not depend on GNSS and are computed once per recording.
- The R-inflation factor of every WEKF variant is chosen by :func:`select_r_scales` on *validation*
  cases only (recordings held out from the network's training, never a test recording); the function
  refuses a validation set that shares a recording name with the test set.
- GNSS outages: the filter is snapshotted at the outage start, GNSS is switched off for the outage
  length, the errors are recorded, and the snapshot is restored (so outages at many positions cost only
  their own length and the main run is outage-free). Drift = the largest horizontal error during the
  outage, in % of the horizontal distance travelled during it (:func:`outage_drift`, the Wheel-INS metric).

Pure helpers (no I/O) are tested on hand-made cases; the tables and file outputs are in
:mod:`app.eval_tables`.
"""

from __future__ import annotations

import json
import logging
import math
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from filters.metrics import HOLD_AFTER_S, SCORE_RATE_HZ, held_estimate, score_grid
from recordings.conventions import quat_to_dcm
from recordings.gnss_model import GnssErrorModel, apply_gnss_model
from recordings.model import GroundTruth, Recording
from recordings.ops import interp_vector, path_length

from .executor import Executor, Parallel, Plan, SerialExecutor, Task, one_step, run_plans
from .presets import PRESETS

log = logging.getLogger(__name__)


# --- variants --------------------------------------------------------------------------------------


#: The compared variants are the run presets (:data:`app.presets.PRESETS`), in table-column order.
VARIANT_ORDER: tuple[str, ...] = tuple(PRESETS)
BASELINE = "ekf"


# --- configuration and results ---------------------------------------------------------------------


@dataclass(frozen=True)
class EvalConfig:
    """What to evaluate and how. Validated at construction (``ValueError`` names the field)."""

    variants: tuple[str, ...] = VARIANT_ORDER
    seeds: int = 5  # Monte Carlo GNSS-noise seeds on the test cases
    val_seeds: int = 1  # GNSS-noise seeds per validation case in the R sweep
    gnss: GnssErrorModel = field(default_factory=GnssErrorModel)
    r_scales: tuple[float, ...] = (0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0)
    outage_lengths: tuple[float, ...] = (10.0, 30.0, 60.0)
    outage_positions: int = 3  # per length and recording (fewer when the recording is too short)
    outage_settle_s: float = 20.0  # no outage starts earlier than this after the filter start
    outage_min_distance: float = 1.0  # [m] outages with less travel are reported without a % drift
    eval_rate_hz: float = SCORE_RATE_HZ
    hold_after_s: float = HOLD_AFTER_S  # history holes longer than this are held, counted as no estimate
    fit_noise: bool = False  # leave-one-trial-out: fit the noise per fold (filters.tuning.fit_noise)
    tracker_options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        bad = [v for v in self.variants if v not in PRESETS]
        if bad or not self.variants:
            raise ValueError(f"EvalConfig.variants: unknown {bad} (known: {', '.join(PRESETS)})")
        if BASELINE not in self.variants:
            raise ValueError(f"EvalConfig.variants must include the baseline {BASELINE!r}")
        for name in ("seeds", "val_seeds", "outage_positions"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < (0 if name == "outage_positions" else 1):
                raise ValueError(f"EvalConfig.{name} must be a positive integer, got {v!r}")
        if not self.r_scales or any(not (math.isfinite(r) and r > 0) for r in self.r_scales):
            raise ValueError(f"EvalConfig.r_scales must be finite numbers > 0, got {self.r_scales!r}")
        if any(not (math.isfinite(x) and x > 0) for x in self.outage_lengths):
            raise ValueError(f"EvalConfig.outage_lengths must be > 0 [s], got {self.outage_lengths!r}")
        for name in ("outage_settle_s", "outage_min_distance", "eval_rate_hz", "hold_after_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0) or (name == "eval_rate_hz" and v <= 0):
                raise ValueError(f"EvalConfig.{name} must be finite and >= 0, got {v!r}")
        object.__setattr__(self, "tracker_options", dict(self.tracker_options))


@dataclass
class Case:
    """One recording to evaluate: the recording, its WMINet fixes (or None) and the filter IMU (the
    fixes belong to that IMU's wheel)."""

    recording: Recording
    displacements: Any | None
    imu_id: str

    @property
    def name(self) -> str:
        return self.recording.name


@dataclass
class OutageResult:
    variant: str
    recording: str
    seed: int
    t0: float
    length: float
    distance_m: float
    drift_m: float  # largest horizontal error during the outage
    end_error_m: float  # horizontal error when GNSS returns
    drift_pct: float  # 100 drift / distance (NaN below outage_min_distance)


@dataclass
class ScoredRun:
    """One variant on one recording with one GNSS-noise seed, scored (a row of the tables; the
    replayed track itself is an :class:`app.results.RunResult`)."""

    variant: str
    recording: str
    seed: int
    r_scale: float
    prmse: float
    tde: float
    distance_m: float
    n_epochs: int
    counts: dict[str, dict[str, int]] = field(default_factory=dict)
    outages: list[OutageResult] = field(default_factory=list)
    series: dict[str, np.ndarray] | None = None  # t, err_en (N, 2), hist_t, hist_p, hist_P (seed 0 only)
    diverged: str = ""  # the filter's divergence message (PRMSE / TDE are then inf)
    imu: str = ""  # the mechanized filter IMU
    no_estimate_s: float = 0.0  # seconds of the scored span without an estimate (held, counted)
    nees_h: float = float("nan")  # mean horizontal NEES at the history epochs (2 expected)
    nis_dof: dict[str, float] = field(default_factory=dict)  # per update kind: sum NIS / sum dof
    lost: int = 0  # "filter lost" events
    aligned: int = 0  # GNSS heading alignments (first and re-alignments)
    smoothed_prmse: float = float("nan")  # the RTS-smoothed track's (filters.smoother), same scoring
    smoothed_tde: float = float("nan")


@dataclass
class SweepRow:
    variant: str
    r_scale: float
    prmse: float  # mean over the validation cases and seeds
    recordings: tuple[str, ...]


@dataclass
class EvalResult:
    config: EvalConfig
    runs: list[ScoredRun]
    sweep: list[SweepRow]
    chosen_r: dict[str, float]
    test_names: tuple[str, ...]
    val_names: tuple[str, ...]
    title: str = ""
    notes: list[str] = field(default_factory=list)


# --- metrics (the paper's definitions live in filters.metrics) -------------------------------------


def improvement_pct(baseline: float, value: float) -> float:
    """Improvement of ``value`` over ``baseline`` in percent (positive = smaller error)."""
    if not (math.isfinite(baseline) and math.isfinite(value)) or baseline <= 0:
        return float("nan")
    return 100.0 * (baseline - value) / baseline


def outage_drift(
    t: np.ndarray, err_en: np.ndarray, p_truth_en: np.ndarray, t0: float, t1: float, min_distance: float = 1.0
) -> tuple[float, float, float, float]:
    """Wheel-INS outage metric on a scored series: (drift [m], end error [m], distance [m], drift [%]).

    ``t`` (N,), ``err_en`` (N, 2) horizontal estimate-minus-truth, ``p_truth_en`` (N, 2) truth, for the
    run with GNSS off during ``[t0, t1]``. Drift is the largest horizontal error inside the window, the
    end error the one at its last sample, the distance the horizontal truth path length inside it; the
    percentage is NaN when the vehicle travelled less than ``min_distance`` (a parked vehicle has no
    meaningful drift per distance).
    """
    t = np.asarray(t, float)
    sel = (t >= t0) & (t <= t1)
    if sel.sum() < 2:
        raise ValueError(f"outage [{t0}, {t1}] holds fewer than 2 scored samples")
    e = np.hypot(*np.asarray(err_en, float)[sel].T)
    dist = path_length(np.asarray(p_truth_en, float)[sel])
    drift = float(np.max(e))
    pct = 100.0 * drift / dist if dist >= min_distance else float("nan")
    return drift, float(e[-1]), dist, pct


def outage_windows(
    t_first: float, t_last: float, length: float, n: int, settle_s: float = 0.0
) -> list[float]:
    """Up to ``n`` outage start times, evenly spread over ``[t_first + settle_s, t_last - length]``.

    Empty when an outage of ``length`` does not fit. Windows may overlap: each one is run from its own
    snapshot of the outage-free filter.
    """
    a, b = t_first + settle_s, t_last - length
    if n <= 0 or b < a:
        return []
    if n == 1 or b - a < 1e-9:
        return [float(0.5 * (a + b))]
    return [float(x) for x in np.linspace(a, b, n)]


def choose_r_scale(sweep: Mapping[float, float]) -> float:
    """The R-inflation factor with the smallest validation PRMSE (ties: the smaller factor)."""
    finite = {k: v for k, v in sweep.items() if math.isfinite(v)}
    if not finite:
        raise ValueError("choose_r_scale: no finite validation PRMSE in the sweep")
    return float(min(sorted(finite), key=lambda k: finite[k]))


# --- recordings ------------------------------------------------------------------------------------


def truth_yaw(truth: GroundTruth) -> np.ndarray:
    """Truth yaw [rad] (unwrapped) from ``yaw`` or ``q_nv``."""
    if truth.yaw is not None:
        return np.unwrap(np.asarray(truth.yaw, float))
    if truth.q_nv is not None:
        C = quat_to_dcm(np.asarray(truth.q_nv, float))
        return np.unwrap(np.arctan2(C[:, 1, 0], C[:, 0, 0]))
    raise ValueError("truth has neither yaw nor q_nv")


def antenna_track(truth: GroundTruth, antenna_v: np.ndarray) -> np.ndarray:
    """(N, 3) true antenna positions: reference point + C_nv antenna_v (full attitude if known)."""
    a = np.asarray(antenna_v, float)
    if truth.q_nv is not None:
        C = quat_to_dcm(np.asarray(truth.q_nv, float))
    else:
        yaw = truth_yaw(truth)
        c, s = np.cos(yaw), np.sin(yaw)
        C = np.zeros((len(yaw), 3, 3))
        C[:, 0, 0], C[:, 0, 1], C[:, 1, 0], C[:, 1, 1], C[:, 2, 2] = c, -s, s, c, 1.0
    return np.asarray(truth.p_n, float) + np.einsum("nij,j->ni", C, a)


def noise_seed(seed: int, name: str) -> list[int]:
    """Seed sequence of the GNSS noise of one recording and Monte Carlo seed (independent per name)."""
    return [int(seed), zlib.crc32(name.encode())]


def regnss(recording: Recording, model: GnssErrorModel, seed: int) -> Recording:
    """A shallow copy of ``recording`` whose GNSS stream is the truth antenna track corrupted by ``model``."""
    if recording.truth is None or recording.origin is None:
        raise ValueError(f"recording {recording.name!r}: regenerating GNSS needs truth and a geodetic origin")
    tr = recording.truth
    t = np.asarray(tr.t, float)
    keep = np.concatenate([[True], np.diff(t) > 0])
    p_ant = antenna_track(tr, recording.platform.gnss_antenna_v)[keep]
    rng = np.random.default_rng(noise_seed(seed, recording.name))
    g = apply_gnss_model(t[keep], p_ant, recording.origin, model, rng)
    return replace(recording, gnss=g)


def truth_displacements(recording: Recording, imu_id: str, dt: float = 0.2, sigma: float = 0.0,
                        seed: int = 0) -> Any:
    """Oracle displacement fixes from truth: the wheel centre of ``imu_id`` over consecutive ``dt`` windows
    (navigation frame), plus white noise of ``sigma`` per axis. For tests and as an upper bound."""
    from filters.tracker import DisplacementFixes

    tr = recording.truth
    if tr is None:
        raise ValueError("truth_displacements needs ground truth")
    spec = recording.platform.imu(imu_id)
    if spec.wheel is None:
        raise ValueError(f"{imu_id!r} is not a wheel IMU")
    c_v = recording.platform.wheel(spec.wheel).center_v
    t = np.arange(float(tr.t[0]) + dt, float(tr.t[-1]), dt)
    wc = antenna_track(tr, c_v)[:, :2]
    p = interp_vector(tr.t, wc, t)
    d = np.diff(p, axis=0)
    rng = np.random.default_rng(seed)
    d = d + sigma * rng.standard_normal(d.shape)
    cov = np.tile(np.eye(2) * max(sigma, 0.02) ** 2, (len(d), 1, 1))
    return DisplacementFixes(t_start=t[:-1], t_end=t[1:], d=d, frame="n", cov=cov)


# --- running the filter ----------------------------------------------------------------------------


def _errors(
    t_hist: np.ndarray, p_hist: np.ndarray, truth: GroundTruth, t: np.ndarray, hold_after_s: float
) -> tuple[np.ndarray, np.ndarray]:
    p_est, _ = held_estimate(t_hist, p_hist[:, :2], t, hold_after_s)
    p_tru = interp_vector(truth.t, truth.p_n[:, :2], t, outside="clamp")
    return p_est - p_tru, p_tru


def run_variant(
    case: Case,
    variant: str,
    cfg: EvalConfig,
    *,
    seed: int = 0,
    r_scale: float = 1.0,
    outages: Sequence[tuple[float, float]] = (),
    keep_series: bool = False,
) -> ScoredRun:
    """Run one variant over ``case`` (GNSS already set for ``seed``); outages from snapshots."""
    from filters.esekf import FilterDivergence
    from filters.tracker import Tracker

    from .scoring import score_run

    recording = case.recording
    if recording.truth is None:
        raise ValueError(f"recording {recording.name!r} has no ground truth: it cannot be scored")
    spec = PRESETS[variant]
    if spec.wminet and case.displacements is None:
        raise ValueError(f"variant {variant!r} needs WMINet fixes for {recording.name!r}")
    tc = spec.tracker_config(case.imu_id, wminet_r_scale=r_scale, **cfg.tracker_options)
    tc = replace(tc, store_smoother=True)  # the smoothed PRMSE / TDE beside the filtered ones
    trk = Tracker(recording, tc, wminet=case.displacements if spec.wminet else None)
    t_grid = score_grid(trk.t_estimates, float(recording.truth.t[-1]), cfg.eval_rate_hz)
    out_res: list[OutageResult] = []
    try:
        for t0, length in sorted(outages):
            t1 = t0 + length
            if t0 < trk.t_start or t1 > float(recording.truth.t[-1]):
                continue
            trk.advance_to(t0)
            snap = trk.snapshot()
            trk.set_switch("gnss_outage", True)
            try:
                trk.advance_to(t1)
            except FilterDivergence as exc:  # a divergence during the outage: unbounded drift
                log.warning("%s on %s: outage at %.1f s: %s", variant, recording.name, t0, exc)
                dist = path_length(
                    interp_vector(recording.truth.t, recording.truth.p_n[:, :2],
                                  t_grid[(t_grid >= t0) & (t_grid <= t1)])
                )
                inf = float("inf")
                out_res.append(
                    OutageResult(variant, recording.name, seed, float(t0), float(length), dist, inf, inf, inf)
                )
                trk.restore(snap)
                continue
            h = trk.history
            sel = (t_grid >= t0) & (t_grid <= t1)
            e, p_tru = _errors(h.t, h.p_n, recording.truth, t_grid[sel], cfg.hold_after_s)
            drift, end, dist, pct = outage_drift(t_grid[sel], e, p_tru, t0, t1, cfg.outage_min_distance)
            out_res.append(
                OutageResult(variant, recording.name, seed, float(t0), float(length), dist, drift, end, pct)
            )
            trk.restore(snap)
        trk.run()
    except FilterDivergence as exc:
        log.warning("%s on %s (seed %d, K %g) diverged: %s", variant, recording.name, seed, r_scale, exc)
        inf = float("inf")
        return ScoredRun(
            variant,
            recording.name,
            seed,
            float(r_scale),
            inf,
            inf,
            float("nan"),
            len(trk.history.t),
            trk.counts(),
            out_res,
            None,
            diverged=str(exc),
            imu=case.imu_id,
        )
    sc = score_run(trk, recording.truth, rate_hz=cfg.eval_rate_hz, hold_after_s=cfg.hold_after_s)
    sm = score_run(trk, recording.truth, rate_hz=cfg.eval_rate_hz, hold_after_s=cfg.hold_after_s,
                   history=trk.smoothed_history())
    assert sc.track is not None
    series = None
    if keep_series:
        h = trk.history
        series = {
            "t": sc.track.t,
            "err_en": sc.track.err_en,
            "hist_t": h.t,
            "hist_p": h.p_n,
            "hist_P": h.P_pp,
        }
    return ScoredRun(
        variant,
        recording.name,
        seed,
        float(r_scale),
        sc.prmse,
        sc.tde,
        sc.distance_m,
        int(trk.n_epochs),
        trk.counts(),
        out_res,
        series,
        imu=case.imu_id,
        no_estimate_s=sc.no_estimate_s,
        nees_h=sc.nees_h,
        nis_dof=sc.nis_dof,
        lost=sc.lost,
        aligned=sc.aligned,
        smoothed_prmse=sm.prmse,
        smoothed_tde=sm.tde,
    )


def _wekf_variants(cfg: EvalConfig) -> list[str]:
    return [v for v in cfg.variants if PRESETS[v].wminet]


def _run_cost(case: Case, cfg: EvalConfig, test: bool) -> float:
    """A run's estimated cost for the scheduler (:attr:`app.executor.Task.priority`): the recording's
    seconds, plus a test run's outages (each re-runs its own length from a snapshot)."""
    t = getattr(getattr(case.recording, "truth", None), "t", None)
    span = float(t[-1] - t[0]) if t is not None and len(t) else 0.0
    return span + (cfg.outage_positions * sum(cfg.outage_lengths) if test else 0.0)


def _test_tasks(cases: Sequence[Case], cfg: EvalConfig, ex: Executor, runs: Sequence[tuple[int, int, str]],
                chosen: Mapping[str, float]) -> list[Task]:
    """The test-run tasks of ``runs`` (case index, seed, variant), variant ``v`` with K ``chosen[v]``."""
    from . import tasks

    todo = []
    for i, s, v in runs:
        c, k = cases[i], chosen.get(v, 1.0)
        todo.append(Task(f"{v} on {c.name} (IMU {c.imu_id}, seed {s}, K {k:g})", tasks.variant_run,
                         _shared_case(ex, c), dict(imu=c.imu_id, variant=v, cfg=cfg, seed=s, r_scale=k,
                                                   test=True, keep_series=(s == 0)),
                         priority=_run_cost(c, cfg, True)))
    return todo


def _swept_tests(val_cases: Sequence[Case], test_cases: Sequence[Case], cfg: EvalConfig, ex: Executor,
                 runs: Sequence[tuple[int, int, str]]) -> Plan:
    """The R sweep, then the test runs that need its choice; returns (chosen, sweep rows, those runs)."""
    waiting = max((_run_cost(test_cases[i], cfg, True) for i, _, _ in runs), default=0.0)
    chosen, sweep = yield from _sweep_plan(val_cases, cfg, ex, tuple(c.name for c in test_cases),
                                           waiting=waiting)
    done = yield "evaluate", _test_tasks(test_cases, cfg, ex, runs, chosen)
    return chosen, sweep, done


def _shared_case(ex: Executor, case: Case) -> tuple[Any, Any]:
    """The executor's handles of a case's recording and WMINet fixes (each object shipped once)."""
    return (ex.share(case.recording, case.name),
            ex.share(case.displacements, f"WMINet fixes of {case.name} ({case.imu_id})"))


def select_r_scales(
    val_cases: Sequence[Case],
    cfg: EvalConfig,
    *,
    test_names: Iterable[str] = (),
    progress: bool = False,
    runner: Callable[..., ScoredRun] | None = None,
    executor: Executor | None = None,
) -> tuple[dict[str, float], list[SweepRow]]:
    """Choose each WEKF variant's R-inflation factor by mean PRMSE on the validation cases only.

    One task per variant x factor x validation case x seed (:func:`app.tasks.variant_run`, on
    ``executor``, default serial; ``runner`` replaces :func:`run_variant`). Raises ``ValueError`` when a
    validation case shares its name with a test recording, or when there is no validation case (then
    there is nothing honest to choose on).
    """
    ex = executor or SerialExecutor()
    return run_plans(ex, [_sweep_plan(val_cases, cfg, ex, test_names, runner)], progress)[0]


def _sweep_plan(val_cases: Sequence[Case], cfg: EvalConfig, ex: Executor, test_names: Iterable[str],
                runner: Callable[..., ScoredRun] | None = None, waiting: float = 0.0) -> Plan:
    """:func:`select_r_scales` as a plan (:func:`app.executor.run_plans`): one step, the sweep's tasks;
    ``waiting``: the estimated work waiting for its choice (added to the tasks' priority)."""
    from . import tasks

    names = tuple(c.name for c in val_cases)
    clash = sorted(set(names) & set(test_names))
    if clash:
        raise ValueError(
            f"validation cases {clash} are test recordings: the R scale would be chosen on test data"
        )
    variants = _wekf_variants(cfg)
    if not variants:
        return {}, []
    if not val_cases:
        raise ValueError("select_r_scales needs at least one validation case")
    todo = [
        Task(f"R sweep: {v} on {c.name} (IMU {c.imu_id}, seed {1000 + s}, K {k:g})", tasks.variant_run,
             _shared_case(ex, c), dict(imu=c.imu_id, variant=v, cfg=cfg, seed=1000 + s, r_scale=k,
                                       runner=runner), priority=_run_cost(c, cfg, False) + waiting)
        for v in variants
        for k in cfg.r_scales
        for c in val_cases
        for s in range(cfg.val_seeds)
    ]
    prmse = iter(r.prmse for r in (yield "R sweep", todo))
    chosen: dict[str, float] = {}
    rows: list[SweepRow] = []
    for v in variants:
        sweep: dict[float, float] = {}
        for k in cfg.r_scales:
            vals = [next(prmse) for _ in range(len(val_cases) * cfg.val_seeds)]
            sweep[float(k)] = float(np.mean(vals))
            rows.append(SweepRow(v, float(k), sweep[float(k)], names))
        try:
            chosen[v] = choose_r_scale(sweep)
        except ValueError:  # every factor diverged on validation: take the least trusting one
            chosen[v] = float(max(cfg.r_scales))
            log.warning("R sweep for %s: every factor diverged on validation; using K = %g", v, chosen[v])
        log.info(
            "R scale for %s: %g (validation PRMSE %.3f m on %s)",
            v,
            chosen[v],
            sweep[chosen[v]],
            ", ".join(names),
        )
    return chosen, rows


def evaluate(
    test_cases: Sequence[Case],
    val_cases: Sequence[Case],
    cfg: EvalConfig,
    *,
    progress: bool = True,
    chosen_r: Mapping[str, float] | None = None,
    title: str = "",
    executor: Executor | None = None,
) -> EvalResult:
    """The whole study: R sweep on validation, then every variant x test case x seed (with outages), each
    run a task on ``executor`` (default serial), merged in that fixed order."""
    ex = executor or SerialExecutor()
    return run_plans(ex, [evaluation(test_cases, val_cases, cfg, ex, chosen_r=chosen_r, title=title)],
                     progress)[0]


def evaluation(
    test_cases: Sequence[Case],
    val_cases: Sequence[Case],
    cfg: EvalConfig,
    ex: Executor,
    *,
    chosen_r: Mapping[str, float] | None = None,
    title: str = "",
) -> Plan:
    """:func:`evaluate` as a plan (:func:`app.executor.run_plans`, which runs several side by side): the R
    sweep's tasks, then the test runs that need its K, and beside both the test runs that do not (every
    run in the serial order in the result); returns the :class:`EvalResult`."""
    test_names = tuple(c.name for c in test_cases)
    if len(set(test_names)) != len(test_names):
        raise ValueError(f"test recordings need distinct names, got {test_names}")
    notes: list[str] = []
    has_displacements = all(c.displacements is not None for c in [*test_cases, *val_cases])
    variants = [v for v in cfg.variants if not PRESETS[v].wminet or has_displacements]
    skipped = sorted(set(cfg.variants) - set(variants), key=VARIANT_ORDER.index)
    if skipped:
        notes.append(f"variants {skipped} skipped: no WMINet fixes (no network) for every recording")
    cfg = replace(cfg, variants=tuple(variants))
    order = [(i, s, v) for i in range(len(test_cases)) for s in range(cfg.seeds) for v in variants]
    val_names = tuple(c.name for c in val_cases)
    if chosen_r is not None:
        notes.append("R-inflation factors were given, not chosen by a sweep: " + json.dumps(dict(chosen_r)))
        runs = yield "evaluate", _test_tasks(test_cases, cfg, ex, order, chosen_r)
        return EvalResult(cfg, runs, [], dict(chosen_r), test_names, val_names, title, notes)
    if _wekf_variants(cfg) and not val_cases:
        raise ValueError("WEKF variants need validation cases to choose the R-inflation factor")
    # the test runs that need the sweep's K wait for it; the others (no WMINet) run beside the sweep
    late = [r for r in order if PRESETS[r[2]].wminet]
    early = [r for r in order if not PRESETS[r[2]].wminet]
    (chosen, sweep, late_runs), early_runs = yield Parallel([
        _swept_tests(val_cases, test_cases, cfg, ex, late),
        one_step("evaluate", _test_tasks(test_cases, cfg, ex, early, {}))])
    got = dict(zip(late, late_runs, strict=True)) | dict(zip(early, early_runs, strict=True))
    runs = [got[r] for r in order]  # the serial order, whatever ran first
    return EvalResult(cfg, runs, sweep, chosen, test_names, val_names, title, notes)


def outage_plan(case: Case, cfg: EvalConfig) -> list[tuple[float, float]]:
    """The (start, length) GNSS outages of a test run on ``case`` (its GNSS already set for the seed):
    :func:`outage_windows` of every length after the filter start."""
    t_first = _filter_start(case, cfg)
    t_last = float(case.recording.truth.t[-1])  # type: ignore[union-attr]
    return [(t0, L) for L in cfg.outage_lengths
            for t0 in outage_windows(t_first, t_last, L, cfg.outage_positions, cfg.outage_settle_s)]


def _filter_start(case: Case, cfg: EvalConfig) -> float:
    from filters.tracker import Tracker

    return Tracker(case.recording,
                   PRESETS[BASELINE].tracker_config(case.imu_id, **cfg.tracker_options)).t_start
