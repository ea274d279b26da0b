"""The evaluation's tables and files: the summary per variant and recording, the paper's Tables I / II
(markdown), the JSON and CSV of every run and outage, the error figure (Fig. 5) and its ``.rrd``.

Pure formatting of an :class:`app.evaluate.EvalResult` except the writers (:func:`write_results`,
:func:`plot_error_figure`, :func:`write_error_rrd`), the only side effects.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from recordings.model import to_jsonable

from .evaluate import BASELINE, VARIANT_ORDER, Case, EvalResult, ScoredRun, improvement_pct, regnss
from .presets import PRESETS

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
