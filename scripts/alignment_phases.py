"""Where the scored error is lost around the GNSS heading alignment (issue 13): the filtered error of
EKF + NHC + wheel speed on the WID car, split by phase, leave-one-trial-out.

Per trial, filter IMU (RL/RR) and GNSS seed (the noise of ``wekf evaluate``: sigma 1.5 m per horizontal
axis, 5 Hz white, seeds 0..n-1 as its test runs), on the scoring grid of ``wekf evaluate``
(:func:`app.scoring.score_run`: uniform 10 Hz from the first estimate to the end of the truth):

- ``still``: before the car first moves (truth: more than 0.5 m within the next second),
- ``moving``: moving but the heading not yet aligned (``Tracker.t_start``),
- ``post10``: the first 10 s after the alignment,
- ``rest``: the remainder,

each with its RMS horizontal error, duration and its share of the whole run's sum of squared errors
(PRMSE^2 x N), plus the alignment time and the mean horizontal NEES of ``post10``. The Tracker options
are those of the fold (noise fitted on the other three trials, ``app.study.fold_tracker_options``),
cached in ``--cache`` (they depend on the training trials and the code, not on the seed: delete the file
after changing the fit).

Run: ``.venv/bin/python scripts/alignment_phases.py --wid-dir $WEKF_WID_DIR --seeds 3 [--out x.json]``.
"""

from __future__ import annotations

import argparse
import json
import math
import pickle
from pathlib import Path

import numpy as np

from app.evaluate import EvalConfig, regnss
from app.presets import PRESETS
from app.scoring import score_run
from app.study import fold_only, fold_tracker_options, loto_folds
from filters.tracker import Tracker
from recordings.gnss_model import GnssErrorModel
from recordings.io import load

TRIALS = ("02", "04", "06", "08")
SCORED = ("02", "04", "08")
PHASES = ("still", "moving", "post10", "rest")


def phase_split(trk: Tracker, rec) -> dict:
    """The scored error of one run split by phase (see module doc)."""
    tr = rec.truth
    sc = score_run(trk, tr)
    tk = sc.track
    t, e2 = tk.t, np.sum(tk.err_en**2, axis=1)
    ahead = np.stack([np.interp(tr.t + 1.0, tr.t, tr.p_n[:, a]) for a in range(2)], axis=1)
    moving = tr.t[np.linalg.norm(ahead - tr.p_n[:, :2], axis=1) > 0.5]  # > 0.5 m over the next second
    t_move = float(moving[0]) if moving.size else math.inf
    t_al = float(trk.t_start)
    masks = {"still": t < t_move, "moving": (t >= t_move) & (t < t_al),
             "post10": (t >= t_al) & (t < t_al + 10.0), "rest": t >= t_al + 10.0}
    out: dict = {"prmse": sc.prmse, "nees_h": sc.nees_h, "t0": float(t[0]), "t_move": t_move - float(t[0]),
                 "t_aligned": t_al - float(t[0]), "lost": sc.lost}
    total = float(e2.sum())
    for k, m in masks.items():
        out[k] = {"rms": float(np.sqrt(e2[m].mean())) if m.any() else float("nan"),
                  "dur": float(m.sum()) / tk.rate_hz, "share": float(e2[m].sum()) / total}
    h = trk.history
    sel = (h.t >= t_al) & (h.t < t_al + 10.0)
    if sel.any():
        e = np.stack([h.p_n[sel, a] - np.interp(h.t[sel], tr.t, tr.p_n[:, a]) for a in range(2)], axis=1)
        out["post10"]["nees_h"] = float(np.mean([x @ np.linalg.solve(P[:2, :2], x)
                                                 for x, P in zip(e, h.P_pp[sel], strict=True)]))
    return out


def summary_row(n: str, imu: str, rs: list[dict]) -> str:
    """One markdown row: the mean over the seeds ``rs`` (RMS of a phase: root of the mean square)."""

    def m(f) -> float:
        return float(np.nanmean([f(r) for r in rs]))

    cells = [f"{math.sqrt(m(lambda r, k=k: r[k]['rms'] ** 2)):.2f} / {m(lambda r, k=k: r[k]['dur']):.1f} / "
             f"{100 * m(lambda r, k=k: r[k]['share']):.0f} %" for k in PHASES]
    return (f"| {n} | {imu} | {m(lambda r: r['prmse']):.3f} | {m(lambda r: r['t_aligned']):.1f} | "
            f"{m(lambda r: r['t_move']):.1f} | " + " | ".join(cells)
            + f" | {m(lambda r: r['post10'].get('nees_h', float('nan'))):.2f} |")


def fold_options(recs: dict, test: str, imu: str, cfg: EvalConfig, cache: Path) -> dict:
    """The Tracker options of the fold testing ``test`` with filter IMU ``imu`` (cached)."""
    store = pickle.loads(cache.read_bytes()) if cache.exists() else {}
    key = f"{test}-{imu}"
    if key not in store:
        fold = next(f for f in loto_folds(list(recs)) if f.test == test)
        store[key] = fold_tracker_options(fold_only(recs, fold.train, fold), imu, cfg)
        cache.write_bytes(pickle.dumps(store))
    return store[key]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--wid-dir", type=Path, required=True)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--trials", nargs="+", default=list(SCORED))
    ap.add_argument("--imus", nargs="+", default=["RL", "RR"])
    ap.add_argument("--cache", type=Path, default=Path("/tmp/alignment_phases_options.pkl"))
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    gnss = GnssErrorModel(rate_hz=5.0, sigma_h=1.5, sigma_v=3.0, tau_s=0.0)
    cfg = EvalConfig(variants=("ekf", "ekf-nhc"), gnss=gnss, fit_noise=True,
                     tracker_options={"heading": "gnss"})
    recs = {}
    for n in TRIALS:
        r = load(args.wid_dir / f"trial{n}", gnss_model=gnss, seed=0)
        r.name = f"wid-{n}"
        recs[f"wid-{n}"] = r
    rows = []
    for n in args.trials:
        for imu in args.imus:
            opts = fold_options(recs, f"wid-{n}", imu, cfg, args.cache)
            tc = PRESETS["ekf-nhc"].tracker_config(imu, **opts)
            for seed in range(args.seeds):
                rec = regnss(recs[f"wid-{n}"], gnss, seed)
                row = {"trial": n, "imu": imu, "seed": seed, **phase_split(Tracker(rec, tc).run(), rec)}
                rows.append(row)
                ph = "  ".join(f"{k} {row[k]['rms']:.2f} m/{row[k]['dur']:.0f} s "
                               f"({100 * row[k]['share']:.0f} %)" for k in PHASES)
                print(f"{n} {imu} s{seed}: PRMSE {row['prmse']:.3f} aligned {row['t_aligned']:.1f} s "
                      f"(moving {row['t_move']:.1f} s) | {ph} | NEES_h post10 "
                      f"{row['post10'].get('nees_h', float('nan')):.2f}", flush=True)
    print("\nmean over seeds (phase: RMS [m] / duration [s] / share of the run's squared error):")
    print("| trial | IMU | PRMSE | aligned [s] | moves [s] | " + " | ".join(
        k for k in PHASES) + " | NEES_h post10 |")
    print("|---|---|---|---|---|" + "---|" * (len(PHASES) + 1))
    for n in args.trials:
        for imu in args.imus:
            rs = [r for r in rows if r["trial"] == n and r["imu"] == imu]
            print(summary_row(n, imu, rs))
    if args.out:
        args.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
