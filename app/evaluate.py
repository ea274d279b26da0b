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

Pure helpers (no I/O) are tested on hand-made cases; the file outputs are :func:`write_results`,
:func:`plot_error_figure` and :func:`write_error_rrd` (the only side effects here).
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from filters.metrics import HOLD_AFTER_S, SCORE_RATE_HZ, held_estimate, score_grid
from recordings.conventions import quat_to_dcm
from recordings.gnss_model import GnssErrorModel, apply_gnss_model
from recordings.model import GroundTruth, Recording, to_jsonable
from recordings.ops import interp_vector, path_length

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


def _progress(total: int, enabled: bool, desc: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, disable=not enabled, desc=desc, unit="run", dynamic_ncols=True)


def select_r_scales(
    val_cases: Sequence[Case],
    cfg: EvalConfig,
    *,
    test_names: Iterable[str] = (),
    progress: bool = False,
    runner: Callable[..., ScoredRun] = run_variant,
) -> tuple[dict[str, float], list[SweepRow]]:
    """Choose each WEKF variant's R-inflation factor by mean PRMSE on the validation cases only.

    Raises ``ValueError`` when a validation case shares its name with a test recording, or when there is
    no validation case (then there is nothing honest to choose on).
    """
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
    chosen: dict[str, float] = {}
    rows: list[SweepRow] = []
    bar = _progress(len(variants) * len(cfg.r_scales) * len(val_cases) * cfg.val_seeds, progress, "R sweep")
    noisy = {
        (c.name, s): replace(c, recording=regnss(c.recording, cfg.gnss, 1000 + s))
        for c in val_cases
        for s in range(cfg.val_seeds)
    }
    try:
        for v in variants:
            sweep: dict[float, float] = {}
            for k in cfg.r_scales:
                vals = []
                for (_, _s), case in noisy.items():
                    vals.append(runner(case, v, cfg, seed=1000 + _s, r_scale=k).prmse)
                    bar.update(1)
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
    finally:
        bar.close()
    return chosen, rows


def evaluate(
    test_cases: Sequence[Case],
    val_cases: Sequence[Case],
    cfg: EvalConfig,
    *,
    progress: bool = True,
    chosen_r: Mapping[str, float] | None = None,
    title: str = "",
) -> EvalResult:
    """The whole study: R sweep on validation, then every variant x test case x seed (with outages)."""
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
    if chosen_r is None:
        if _wekf_variants(cfg) and not val_cases:
            raise ValueError("WEKF variants need validation cases to choose the R-inflation factor")
        chosen, sweep = select_r_scales(val_cases, cfg, test_names=test_names, progress=progress)
    else:
        chosen, sweep = dict(chosen_r), []
        notes.append("R-inflation factors were given, not chosen by a sweep: " + json.dumps(chosen))
    runs: list[ScoredRun] = []
    bar = _progress(len(variants) * len(test_cases) * cfg.seeds, progress, "evaluate")
    try:
        for case in test_cases:
            for s in range(cfg.seeds):
                noisy = replace(case, recording=regnss(case.recording, cfg.gnss, s))
                t_first = _filter_start(noisy, cfg)
                outages = [
                    (t0, L)
                    for L in cfg.outage_lengths
                    for t0 in outage_windows(
                        t_first,
                        float(case.recording.truth.t[-1]),
                        L,  # type: ignore[union-attr]
                        cfg.outage_positions,
                        cfg.outage_settle_s,
                    )
                ]
                for v in variants:
                    r = chosen.get(v, 1.0)
                    runs.append(
                        run_variant(noisy, v, cfg, seed=s, r_scale=r, outages=outages, keep_series=(s == 0))
                    )
                    bar.update(1)
    finally:
        bar.close()
    return EvalResult(cfg, runs, sweep, chosen, test_names, tuple(c.name for c in val_cases), title, notes)


def _filter_start(case: Case, cfg: EvalConfig) -> float:
    from filters.tracker import Tracker

    return Tracker(case.recording,
                   PRESETS[BASELINE].tracker_config(case.imu_id, **cfg.tracker_options)).t_start


# --- summaries and tables --------------------------------------------------------------------------


def _mean(x: Iterable[float]) -> float:
    a = np.array([v for v in x if math.isfinite(v)], float)
    return float(a.mean()) if a.size else float("nan")


def _std(x: Iterable[float]) -> float:
    a = np.array([v for v in x if math.isfinite(v)], float)
    return float(a.std(ddof=1)) if a.size > 1 else float("nan")


#: The per-run figures of :class:`ScoredRun` that :func:`summary` averages per variant and recording.
RUN_FIGURES = ("prmse", "tde", "no_estimate_s", "nees_h", "lost", "aligned", "smoothed_prmse",
               "smoothed_tde")


def summary(result: EvalResult) -> dict[str, Any]:
    """Per variant and test recording (and "Average" over them): the mean over seeds of every
    :data:`RUN_FIGURES` entry, the PRMSE std, NIS/dof per update kind, diverged runs; outage drift per
    length (over every test recording)."""
    out: dict[str, Any] = {k: {} for k in (*RUN_FIGURES, "prmse_std", "nis_dof", "outage", "diverged")}
    variants = [v for v in result.config.variants if any(r.variant == v for r in result.runs)]
    for v in variants:
        rs = [r for r in result.runs if r.variant == v]
        div = {n: sum(1 for r in rs if r.recording == n and r.diverged) for n in result.test_names}
        div["Average"] = sum(div.values())
        out["diverged"][v] = div
        for key in RUN_FIGURES:
            per = {n: _mean(float(getattr(r, key)) for r in rs if r.recording == n)
                   for n in result.test_names}
            per["Average"] = _mean(per[n] for n in result.test_names)
            out[key][v] = per
        kinds = sorted({k for r in rs for k in r.nis_dof})
        out["nis_dof"][v] = {
            n: {k: _mean(r.nis_dof.get(k, math.nan) for r in rs if r.recording == n) for k in kinds}
            for n in result.test_names
        }
        per_std = {n: _std(r.prmse for r in rs if r.recording == n) for n in result.test_names}
        # std of the per-seed average over recordings
        seeds = sorted({r.seed for r in rs})
        avg_per_seed = [_mean(r.prmse for r in rs if r.seed == s) for s in seeds]
        per_std["Average"] = _std(avg_per_seed)
        out["prmse_std"][v] = per_std
        drift: dict[str, dict[str, float]] = {}
        for L in result.config.outage_lengths:
            os_ = [o for r in rs for o in r.outages if o.length == L]
            pct = [o.drift_pct for o in os_]
            drift[f"{L:g}"] = {
                "mean_pct": _mean(pct),
                "std_pct": _std(pct),
                "n": int(sum(math.isfinite(p) for p in pct)),
                "diverged": int(sum(math.isinf(p) for p in pct)),
                "mean_drift_m": _mean(o.drift_m for o in os_),
            }
        out["outage"][v] = drift
    return out


def _fmt(x: float, nd: int = 2) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.{nd}f}"


def _div(s: Mapping[str, Any], variant: str, row: str) -> str:
    k = s["diverged"][variant][row]
    return f" ({k} diverged)" if k else ""


def _pct(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:+.1f}%"


def markdown_tables(result: EvalResult) -> str:
    """The paper's Tables I (PRMSE) and II (TDE) with every variant, Monte Carlo, outages, R sweep."""
    s = summary(result)
    variants = list(s["prmse"])
    labels = [PRESETS[v].label for v in variants]
    rows_names = [*result.test_names, "Average"]
    n_seeds = result.config.seeds
    lines: list[str] = []
    if result.title:
        lines += [f"### {result.title}", ""]

    def table(key: str, unit: str, caption: str, nd: int) -> None:
        lines.append(f"**{caption}** (mean over {n_seeds} GNSS-noise seed{'s' if n_seeds > 1 else ''})")
        lines.append("")
        lines.append(f"| {unit} | " + " | ".join(labels) + " |")
        lines.append("|---" * (len(labels) + 1) + "|")
        for n in rows_names:
            lines.append(
                f"| {n} | " + " | ".join(_fmt(s[key][v][n], nd) + _div(s, v, n) for v in variants) + " |"
            )
        base = s[key].get(BASELINE, {}).get("Average", float("nan"))
        lines.append(
            "| improvement vs EKF (avg) | "
            + " | ".join(_pct(improvement_pct(base, s[key][v]["Average"])) for v in variants)
            + " |"
        )
        lines.append("")

    table("prmse", "PRMSE [m]", "Table I: PRMSE per test trajectory", 2)
    table("tde", "TDE [%]", "Table II: TDE per test trajectory", 2)
    table("smoothed_prmse", "PRMSE [m]", "RTS-smoothed PRMSE per test trajectory (offline review)", 2)
    lines.append(f"**Monte Carlo: PRMSE mean +- std over {n_seeds} GNSS-noise seeds [m]**")
    lines.append("")
    lines.append("| PRMSE [m] | " + " | ".join(labels) + " |")
    lines.append("|---" * (len(labels) + 1) + "|")
    for n in rows_names:
        lines.append(
            f"| {n} | "
            + " | ".join(f"{_fmt(s['prmse'][v][n])} +- {_fmt(s['prmse_std'][v][n])}" for v in variants)
            + " |"
        )
    lines.append("")
    lines.append(
        "**Consistency and robustness** (mean over seeds: horizontal NEES at the filter epochs, 2 expected; "
        "NIS per dof of the accepted updates, 1 expected; lost / GNSS heading-alignment events; seconds of "
        "the scored span without an estimate, held and counted in the PRMSE)"
    )
    lines.append("")
    lines.append("| trajectory | variant | NEES_h | NIS/dof | lost | aligned | no estimate [s] |")
    lines.append("|---|---|---|---|---|---|---|")
    for n in result.test_names:
        for v in variants:
            nis = ", ".join(f"{k} {_fmt(x)}" for k, x in s["nis_dof"][v][n].items()) or "n/a"
            lines.append(
                f"| {n} | {PRESETS[v].label} | {_fmt(s['nees_h'][v][n])} | {nis} | "
                f"{_fmt(s['lost'][v][n], 1)} | {_fmt(s['aligned'][v][n], 1)} | "
                f"{_fmt(s['no_estimate_s'][v][n], 1)} |"
            )
    lines.append("")
    if result.config.outage_lengths:
        lines.append(
            "**GNSS outages: largest horizontal drift in % of the distance travelled during the outage** "
            "(mean +- std over positions x seeds; n = outages with >= "
            f"{result.config.outage_min_distance:g} m of travel)"
        )
        lines.append("")
        lines.append("| outage | " + " | ".join(labels) + " |")
        lines.append("|---" * (len(labels) + 1) + "|")
        for L in result.config.outage_lengths:
            k = f"{L:g}"
            cells = []
            for v in variants:
                d = s["outage"][v][k]
                c = f"{_fmt(d['mean_pct'], 1)} +- {_fmt(d['std_pct'], 1)} (n={d['n']})" if d["n"] else "n/a"
                cells.append(c + (f", {d['diverged']} diverged" if d["diverged"] else ""))
            lines.append(f"| {k} s | " + " | ".join(cells) + " |")
        lines.append("")
    if result.sweep:
        scales = sorted({r.r_scale for r in result.sweep})
        sv = sorted({r.variant for r in result.sweep}, key=VARIANT_ORDER.index)
        lines.append(
            "**R-inflation sweep on validation data** (mean PRMSE [m] on "
            + ", ".join(result.val_names)
            + "; chosen factor in bold; never the test set)"
        )
        lines.append("")
        lines.append("| K | " + " | ".join(PRESETS[v].label for v in sv) + " |")
        lines.append("|---" * (len(sv) + 1) + "|")
        for k in scales:
            cells = []
            for v in sv:
                val = next((r.prmse for r in result.sweep if r.variant == v and r.r_scale == k), float("nan"))
                c = _fmt(val, 3)
                cells.append(f"**{c}**" if result.chosen_r.get(v) == k else c)
            lines.append(f"| {k:g} | " + " | ".join(cells) + " |")
        lines.append("")
    for n in result.notes:
        lines.append(f"- {n}")
    if result.notes:
        lines.append("")
    return "\n".join(lines)



# --- file outputs (side effects) -------------------------------------------------------------------


def results_json(result: EvalResult, extra: Mapping[str, Any] | None = None) -> str:
    cfg = result.config
    doc = {
        "title": result.title,
        "config": {
            **{
                k: getattr(cfg, k)
                for k in (
                    "variants",
                    "seeds",
                    "val_seeds",
                    "r_scales",
                    "outage_lengths",
                    "outage_positions",
                    "outage_settle_s",
                    "outage_min_distance",
                    "eval_rate_hz",
                    "hold_after_s",
                    "fit_noise",
                )
            },
            "gnss": cfg.gnss,
            "tracker_options": {k: repr(v) for k, v in cfg.tracker_options.items()},
        },
        "test": result.test_names,
        "validation": result.val_names,
        "chosen_r_scale": result.chosen_r,
        "summary": summary(result),
        "sweep": [asdict(r) for r in result.sweep],
        "runs": [{k: v for k, v in asdict(r).items() if k not in ("series", "outages")} for r in result.runs],
        "outages": [asdict(o) for r in result.runs for o in r.outages],
        "notes": result.notes,
        **(dict(extra) if extra else {}),
    }
    return json.dumps(to_jsonable(doc), indent=1)


def results_csv(result: EvalResult) -> str:
    """One row per run (variant x recording x seed) and one per outage."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(
        [
            "kind",
            "variant",
            "recording",
            "imu",
            "seed",
            "r_scale",
            "prmse_m",
            "tde_pct",
            "distance_m",
            "outage_t0",
            "outage_length_s",
            "drift_m",
            "end_error_m",
            "drift_pct",
        ]
    )
    for r in result.runs:
        w.writerow(
            [
                "run",
                r.variant,
                r.recording,
                r.imu,
                r.seed,
                r.r_scale,
                f"{r.prmse:.4f}",
                f"{r.tde:.4f}",
                f"{r.distance_m:.2f}",
                "",
                "",
                "",
                "",
                "",
            ]
        )
    for r in result.runs:
        for o in r.outages:
            w.writerow(
                [
                    "outage",
                    o.variant,
                    o.recording,
                    r.imu,
                    o.seed,
                    r.r_scale,
                    "",
                    "",
                    f"{o.distance_m:.2f}",
                    f"{o.t0:.2f}",
                    f"{o.length:g}",
                    f"{o.drift_m:.3f}",
                    f"{o.end_error_m:.3f}",
                    f"{o.drift_pct:.3f}" if math.isfinite(o.drift_pct) else "",
                ]
            )
    return buf.getvalue()


def write_results(
    result: EvalResult,
    out_dir: str | Path,
    stem: str,
    extra: Mapping[str, Any] | None = None,
    preamble: str = "",
) -> dict[str, Path]:
    """``<stem>.md``, ``<stem>.json`` and ``<stem>.csv`` in ``out_dir`` (atomic writes)."""
    return _write_triplet(out_dir, stem, markdown_tables(result), results_json(result, extra),
                          results_csv(result), preamble)


def _write_triplet(out_dir: str | Path, stem: str, md: str, js: str, csv_text: str,
                   preamble: str) -> dict[str, Path]:
    from app.export import atomic_write_text

    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    paths = {"md": d / f"{stem}.md", "json": d / f"{stem}.json", "csv": d / f"{stem}.csv"}
    if preamble and md.startswith("### "):  # keep the title first
        title, _, rest = md.partition("\n\n")
        md = f"{title}\n\n{preamble}{rest}"
    else:
        md = preamble + md
    atomic_write_text(paths["md"], md)
    atomic_write_text(paths["json"], js)
    atomic_write_text(paths["csv"], csv_text)
    return paths


def series_runs(result: EvalResult, recording: str) -> list[ScoredRun]:
    """The seed-0 runs of one recording that kept their series, in variant order."""
    rs = [r for r in result.runs if r.recording == recording and r.series is not None]
    return sorted(rs, key=lambda r: VARIANT_ORDER.index(r.variant))


def plot_error_figure(result: EvalResult, recording: str, path: str | Path) -> Path:
    """The paper's Fig. 5: east / north / horizontal position error over time per variant (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from app.export import atomic_path

    runs = series_runs(result, recording)
    if not runs:
        raise ValueError(f"no kept series for {recording!r}")
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    t_ref = float(runs[0].series["t"][0]) if runs[0].series is not None else 0.0
    for r in runs:
        assert r.series is not None
        t, e = r.series["t"] - t_ref, r.series["err_en"]
        lab = f"{PRESETS[r.variant].label} ({r.prmse:.2f} m)"
        lw = 1.6 if r.variant in (BASELINE, "wekf") else 1.0
        axes[0].plot(t, e[:, 0], lw=lw, label=lab)
        axes[1].plot(t, e[:, 1], lw=lw, label=lab)
        axes[2].plot(t, np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-3), lw=lw, label=lab)
    for ax in axes[:2]:
        ax.set_yscale("symlog", linthresh=1.0)  # linear within +-1 m, logarithmic beyond
    axes[2].set_yscale("log")
    for ax, name in zip(axes, ("east error [m]", "north error [m]", "horizontal error [m]"), strict=True):
        ax.set_ylabel(name)
        ax.grid(True, which="both", alpha=0.3)
    axes[2].set_xlabel("time since the filter start [s]")
    fig.suptitle(result.title or "evaluation", fontsize=9)
    axes[0].set_title(f"{recording}, GNSS-noise seed 0 (legend: PRMSE of this run)", fontsize=9)
    axes[2].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(target, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return target


def write_error_rrd(result: EvalResult, case: Case, path: str | Path) -> Any:
    """The same seed-0 series in an ``.rrd``: recording streams, every variant's track, covariance and
    horizontal error against truth (the app's entity layout, :mod:`app.rerun_paths`)."""
    from app.export import write_rrd
    from app.rerun_blueprint import blueprint
    from app.rerun_log import RerunLogger

    runs = series_runs(result, case.name)
    names = tuple(r.variant for r in runs)
    recording = regnss(case.recording, result.config.gnss, 0)

    def fill(stream: Any) -> None:
        lg = RerunLogger(stream, recording, names)
        lg.log_static()
        lg.log_recording(recording.t_end)
        for r in runs:
            assert r.series is not None
            lg.log_run(r.variant, r.series["hist_t"], r.series["hist_p"], r.series["hist_P"])

    return write_rrd(path, fill, blueprint=blueprint(recording, names))
