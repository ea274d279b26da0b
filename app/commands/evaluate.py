"""``wekf evaluate``: the paper's Tables I and II by one command, with the variant studies.

Suites (any combination; each writes ``<out>/<suite>.md|.json|.csv``, a Fig.-5-style PNG of the first
test recording into ``--figures`` and the same series as an ``.rrd``):

- ``--sim-test``: the 2 held-out simulated periodic trajectories (``periodic_dataset("test")``) with
  5 Hz white GNSS of ``--sim-sigma`` m per horizontal axis; WMINet = ``--checkpoint`` or the shipped one;
  R inflation chosen on training trajectories the checkpoint held out for validation (its metadata).
- ``--wid-dir DIR``: WID car trials. Two seeded short trainings (never saved): a validation network on
  the ``--train`` trials minus ``--wid-val`` (the R factor is chosen on ``--wid-val`` with it), and the
  final network on all ``--train`` trials, tested on ``--test``. GNSS = RTK truth degraded to
  ``--wid-sigma`` m at 5 Hz, white, seeded. Every variant runs with each filter IMU of ``--imus``
  (default both rear hubs, RL,RR); the tables report each and the RL/RR spread.
- ``--wid-dir DIR --loto``: leave-one-trial-out over the ``--train`` + ``--test`` trials: each is tested
  with the networks and every tuning fitted on the others only (validation network on two, R chosen on
  the third); one table per trial and a summary (``--wid-apart`` trials, default 06 whose RTK truth is
  poor, reported beside the mean). Writes ``wid-loto.*``.

The initial heading is ``--heading gnss`` by default (what a user gets: the course from GNSS once the
vehicle drives); ``--heading truth`` is the oracle (the truth yaw at the start), for experiments only.
- ``RECORDINGS...``: any native ``.wekf`` files or WID trial directories (the user's own), with
  ``--val REC...`` for the R choice (or ``--r-scale K`` to fix it), WMINet from ``--checkpoint``.

Every run (variant x recording x seed x K) and every network training is an independent task, run by
``--executor``: ``process`` (default, a local pool over ``--workers`` processes), ``serial`` or ``ray``
(``--ray-address`` joins a cluster; otherwise a local Ray). The results are identical whichever runs them.

Example (the committed results)::

    nice -n 10 wekf evaluate --wid-dir PATH/TO/wid-car --loto --seeds 10 \\
        --out docs/results --figures docs/figures
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
import time
from dataclasses import asdict
from functools import partial
from pathlib import Path
from typing import Any

from app.executor import EXECUTORS
from app.presets import PRESETS

log = logging.getLogger("wekf.evaluate")
SUITES = ("sim", "wid", "wid-loto", "recordings")  # result file stems, in the order of the index


def fit_noise_on(args: argparse.Namespace) -> bool:
    """``--fit-noise`` as given, else on exactly for ``--loto`` (fitting on the training folds is that
    protocol's point; the declared profile is its comparison, ``--no-fit-noise``)."""
    v = getattr(args, "fit_noise", None)
    return bool(getattr(args, "loto", False)) if v is None else bool(v)


def _floats(s: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in s.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {s!r}") from None


def _names(s: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in s.split(",") if x.strip())


def add_parser(sub: Any, name: str, help: str) -> argparse.ArgumentParser:
    p = sub.add_parser(
        name, help=help, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("recordings", nargs="*", metavar="RECORDING", help=".wekf files or WID trial directories")
    p.add_argument(
        "--val",
        nargs="+",
        default=None,
        metavar="REC",
        help="validation recordings for the R-inflation choice of RECORDINGS (never the test ones)",
    )
    p.add_argument(
        "--r-scale",
        type=float,
        default=None,
        help="fix the WMINet R-inflation factor for RECORDINGS instead of choosing it on --val",
    )
    p.add_argument(
        "--checkpoint", type=Path, default=None, help="WMINet checkpoint (default: the shipped one)"
    )
    p.add_argument("--sim-test", action="store_true", help="the 2 held-out simulated periodic trajectories")
    p.add_argument(
        "--sim-sigma",
        type=float,
        default=3.5,
        help="simulated GNSS 1-sigma per horizontal axis [m], white, 5 Hz (default 3.5: the GNSS-only EKF "
        "then averages ~2 m PRMSE on the two test trajectories, the paper's baseline level)",
    )
    p.add_argument("--sim-val-count", type=int, default=2, help="validation trajectories for the sim R sweep")
    p.add_argument("--wid-dir", type=Path, default=None, help="folder holding the WID trialNN/ directories")
    p.add_argument("--train", type=_names, default=("02", "04", "06"), help="WID training trials (02,04,06)")
    p.add_argument("--test", type=_names, default=("08",), help="WID test trials (08)")
    p.add_argument(
        "--wid-val",
        type=_names,
        default=("04",),
        help="WID training trial(s) held out from the validation network, for the R choice (04)",
    )
    p.add_argument(
        "--wid-sigma", type=float, default=1.5, help="degraded WID GNSS 1-sigma per axis [m] (1.5)"
    )
    p.add_argument("--wid-frame", choices=("n", "v"), default="v", help="WID WMINet output frame (v)")
    p.add_argument("--wid-epochs", type=int, default=30, help="WID training epochs per network (30)")
    p.add_argument("--loto", action="store_true",
                   help="with --wid-dir: leave-one-trial-out over the --train and --test trials (each tested "
                        "with networks and tuning fitted on the others only)")
    p.add_argument("--fit-noise", action=argparse.BooleanOptionalAction, default=None,
                   help="with --loto (the default there; --no-fit-noise: the declared noise profile): fit "
                        "the noise (filters.tuning.fit_noise) per fold on its training trials only. "
                        "Leave-one-trial-out is the protocol of tuning on the training trials; the declared "
                        "profile is a datasheet guess for the wheel and NHC sigmas, so it is the "
                        "comparison, not the default")
    p.add_argument("--wid-apart", type=_names, default=("06",),
                   help="WID trials reported beside the mean, not in it (06: poor RTK truth)")
    p.add_argument("--imus", type=_names, default=None,
                   help="with --wid-dir: filter IMUs to mechanize, each in turn (default RL,RR)")
    p.add_argument(
        "--heading",
        choices=("gnss", "truth"),
        default="gnss",
        help="initial heading of every filter: gnss (default, what a user gets: the course from GNSS "
        "once the vehicle drives) or truth (oracle: the truth yaw at the filter start, for experiments)",
    )
    for name, what in (("odometry-yaw", "the rear wheel pair's odometry heading increment"),
                       ("chassis-yaw", "the chassis gyro's heading increment"),
                       ("zupt", "the zero-velocity update while every wheel stands")):
        p.add_argument(f"--{name}", action=argparse.BooleanOptionalAction, default=None,
                       help=f"force {what} on / off in every filter (default: the TrackerConfig default, on "
                            f"with wheel speed where the recording has the sensors; filters.odometry, "
                            f"filters.standstill)")
    p.add_argument("--seeds", type=int, default=5, help="Monte Carlo GNSS-noise seeds (5)")
    p.add_argument("--val-seeds", type=int, default=1, help="GNSS-noise seeds per validation recording (1)")
    p.add_argument(
        "--r-scales",
        type=_floats,
        default=(0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0),
        help="R-inflation factors of the sweep (0.01,0.03,...,1000,3000: half decades)",
    )
    p.add_argument(
        "--outages", type=_floats, default=(10.0, 30.0, 60.0), help="outage lengths [s] (10,30,60)"
    )
    p.add_argument("--outage-positions", type=int, default=3, help="outage positions per length (3)")
    p.add_argument(
        "--variants", type=_names, default=None, help=f"subset of {','.join(PRESETS)}"
    )
    p.add_argument("--out", type=Path, default=Path("evaluation"), help="results folder (md, json, csv, rrd)")
    p.add_argument("--figures", type=Path, default=None, help="figure folder (default: <out>)")
    p.add_argument("--no-rrd", action="store_true", help="do not write the .rrd of the error series")
    p.add_argument("--executor", choices=EXECUTORS, default="process",
                   help="how the tasks (each variant x recording x seed x K, each network training) run: "
                        "serial (this process), process (default: a local process pool) or ray (Ray tasks; "
                        "pip install -e '.[ray]'); the results are identical")
    p.add_argument("--workers", type=int, default=None,
                   help="processes (process) or local Ray CPUs (ray, no --ray-address); default: all cores")
    p.add_argument("--ray-address", default=None,
                   help="with --executor ray: join this Ray cluster (e.g. auto, or ray://head:10001) instead "
                        "of starting a local Ray")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads of this process (1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def _eval_config(args: argparse.Namespace, gnss: Any, **over: Any) -> Any:
    from app.evaluate import VARIANT_ORDER, EvalConfig

    kw = dict(
        variants=tuple(args.variants or VARIANT_ORDER),
        seeds=args.seeds,
        val_seeds=args.val_seeds,
        gnss=gnss,
        r_scales=args.r_scales,
        outage_lengths=args.outages,
        outage_positions=args.outage_positions,
        tracker_options={"heading": args.heading, **{k: v for k in ("odometry_yaw", "chassis_yaw", "zupt")
                                                     if (v := getattr(args, k, None)) is not None}},
        fit_noise=fit_noise_on(args),
    )
    kw.update(over)
    try:
        return EvalConfig(**kw)
    except ValueError as exc:
        raise SystemExit(f"wekf evaluate: {exc}") from None


def _case(recording: Any, model: Any | None, imu: str | None = None) -> Any:
    """A Case of ``recording`` mechanizing ``imu`` (default: :func:`app.sources.default_imu`), with
    ``model``'s WMINet fixes for that IMU's wheel (None without a model)."""
    from app.evaluate import Case
    from app.sources import default_imu, wminet_displacements

    if imu is None:
        imu = default_imu(recording, tuple(model.config.imu_ids) if model is not None else None)
    elif imu not in recording.imus:
        raise SystemExit(f"recording {recording.name!r} has no IMU {imu!r} (has {', '.join(recording.imus)})")
    displacements = wminet_displacements(recording, model, imu) if model is not None else None
    return Case(recording, displacements, imu)


def _load_model(path: Path | None, recording: Any | None = None) -> tuple[Any | None, dict[str, Any]]:
    """The WMINet to evaluate: ``path``, or the shipped checkpoint for ``recording``'s platform."""
    from app.sources import default_checkpoint
    from wminet.checkpoint import load_checkpoint

    ck = path or default_checkpoint(recording)
    if ck is None:
        log.warning("no WMINet checkpoint: the WEKF variants are skipped")
        return None, {}
    model, meta = load_checkpoint(ck)
    log.info(
        "WMINet %s (frame %s, trained on %d recordings)",
        ck,
        model.config.frame,
        len(meta.get("trained_on", [])),
    )
    return model, {**meta, "path": str(ck)}


def _git_state() -> str:
    """``<commit>[+dirty]`` of the working tree the numbers came from (or ``unknown``)."""
    import subprocess

    repo = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=repo, capture_output=True, text=True, timeout=10
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=repo,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (head or "unknown") + ("+dirty" if dirty else "")


def _outputs(
    result: Any, cases: list[Any], stem: str, args: argparse.Namespace, extra: dict[str, Any],
    study: Any | None = None,
) -> list[Path]:
    """The suite's files: tables of ``result`` (or of ``study``, whose first part is ``result``), the
    error figure and .rrd of ``cases[0]``."""
    from app.eval_tables import plot_error_figure, write_error_rrd, write_results
    from app.study import write_study

    minutes = (time.monotonic() - getattr(args, "_t_suite", time.monotonic())) / 60.0
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    cmd = extra.get("command", "wekf evaluate")
    extra = {**extra, "git": _git_state()}
    pre = f"Generated by `{cmd}` ({when}, {minutes:.1f} min for this suite, code {extra['git']}).\n\n"
    if study is not None:
        paths = list(write_study(study, args.out, stem, extra=extra, preamble=pre).values())
    else:
        paths = list(write_results(result, args.out, stem, extra=extra, preamble=pre).values())
    first = cases[0]
    fig_dir = args.figures or args.out
    paths.append(plot_error_figure(result, first.name, Path(fig_dir) / f"{stem}_errors.png"))
    if not args.no_rrd:
        paths.append(Path(write_error_rrd(result, first, Path(args.out) / f"{stem}_errors.rrd").path))
    return paths


def run_sim(args: argparse.Namespace, command: str) -> Any:
    from app.eval_tables import markdown_tables
    from app.evaluate import evaluate
    from recordings.gnss_model import GNSS_PAPER_LIKE, GnssErrorModel
    from recordings.simulate import periodic_dataset, simulate

    gnss = GnssErrorModel(rate_hz=5.0, sigma_h=args.sim_sigma, sigma_v=GNSS_PAPER_LIKE.sigma_v)
    model, meta = _load_model(args.checkpoint)
    test = [_case(simulate(c), model) for c in periodic_dataset("test")]
    held_out = set(meta.get("validated_on", []))
    trained = set(meta.get("trained_on", []))
    val_cfgs = [c for c in periodic_dataset("train") if c.name in held_out and c.name not in trained]
    val_cfgs = val_cfgs[: max(0, args.sim_val_count)]
    if model is not None and not val_cfgs:
        raise SystemExit(
            "the checkpoint names no held-out training trajectory (meta 'validated_on'): "
            "cannot choose the R factor honestly"
        )
    val = [_case(simulate(c), model) for c in val_cfgs]
    cfg = _eval_config(args, gnss)
    title = (
        f"Simulated periodic test trajectories (GNSS 5 Hz white, sigma_h {gnss.sigma_h:g} m; "
        f"WMINet frame {model.config.frame if model else '-'})"
    )
    res = evaluate(test, val, cfg, progress=not args.no_progress, title=title, executor=args._executor)
    extra = {
        "command": command,
        "checkpoint": meta.get("path"),
        "wminet_trained_on": sorted(trained),
        "validation_held_out_from_training": [c.name for c in val_cfgs],
    }
    return markdown_tables(res), _outputs(res, test, "sim", args, extra)


def _wid_train(recs: list[Any], frame: str, epochs: int, seed: int, progress: bool) -> Any:
    from wminet.config import WMINetConfig
    from wminet.train import TrainConfig, train
    from wminet.windows import make_windows

    cfg = WMINetConfig(frame=frame)  # type: ignore[arg-type]
    sets = [make_windows(r, cfg) for r in recs]
    t0 = time.monotonic()
    res = train(sets, [], cfg, TrainConfig(epochs=epochs, patience=epochs, seed=seed), progress=progress)
    log.info(
        "WID WMINet on %s: %d epochs in %.0f s, final train rmse %.3f m per sub-interval",
        [r.name for r in recs],
        len(res.history),
        time.monotonic() - t0,
        res.history[-1].get("train_rmse_m", float("nan")),
    )
    return res.model


def run_wid(args: argparse.Namespace, command: str) -> Any:
    from app.evaluate import Case
    from app.study import Study, evaluate_imus, run_loto, study_markdown, train_networks
    from recordings.gnss_model import GnssErrorModel
    from recordings.io import load

    root: Path = args.wid_dir
    gnss = GnssErrorModel(rate_hz=5.0, sigma_h=args.wid_sigma, sigma_v=3.0, tau_s=0.0)
    clash = sorted(set(args.test) & (set(args.train) | set(args.wid_val)))
    if clash:
        raise SystemExit(f"WID trials {clash} are both test and training/validation trials")
    val_ids = [v for v in args.wid_val if v in args.train]
    if not val_ids and not args.loto:
        raise SystemExit("--wid-val must name one of the --train trials")
    imus = tuple(args.imus or ("RL", "RR"))

    def trial(n: str) -> Any:
        p = root / f"trial{n}"
        if not p.is_dir():
            raise SystemExit(f"WID trial directory {p} not found")
        recording = load(p, gnss_model=gnss, seed=0)
        recording.name = f"wid-{n}"
        return recording

    recs = {n: trial(n) for n in dict.fromkeys([*args.train, *args.test])}
    progress = not args.no_progress
    cfg = _eval_config(args, gnss)
    wminet = any(PRESETS[v].wminet for v in cfg.variants)

    # one training = one task; picklable (a process / Ray runs it), its bar only in this process
    train_net = partial(_wid_train, frame=args.wid_frame, epochs=args.wid_epochs, seed=0,
                        progress=progress and args._executor.kind == "serial")

    what = (f"GNSS = RTK degraded to sigma_h {args.wid_sigma:g} m, 5 Hz white; heading {args.heading}; "
            f"filter IMUs {'/'.join(imus)}")
    nets = (f"networks: {args.wid_epochs} epochs, seed 0, frame {args.wid_frame}, never saved" if wminet
            else "no WMINet variant: no network trained")
    apart = tuple(f"wid-{n}" for n in args.wid_apart if n in recs)
    if args.loto:
        parts = run_loto(recs, cfg, imus=imus, train_network=train_net, make_case=_case, progress=progress,
                         title="WID leave-one-trial-out", executor=args._executor)
        study = Study(f"WID car, leave-one-trial-out over {'/'.join(recs)} ({what})", parts, apart,
                      [f"Per fold: the R factor is chosen on the validation trial with a network trained on "
                       f"the other two training trials, the tested network is trained on all three; {nets}. "
                       + ("Noise fitted per fold on its training trials (filters.tuning.fit_noise)."
                          if fit_noise_on(args) else "Declared noise profile (--no-fit-noise).")])
        stem = "wid-loto"
        extra = {"command": command, "folds": [asdict(p.fold) for p in parts[:: len(imus)] if p.fold]}
    else:
        fit_ids = [n for n in args.train if n not in val_ids]
        log.info("WID: validation network on %s (R chosen on %s), final network on %s, test %s",
                 fit_ids, val_ids, list(args.train), list(args.test))
        m_val, m_fin = (train_networks(args._executor, [("validation network", [recs[n] for n in fit_ids]),
                                                        ("tested", [recs[n] for n in args.train])],
                                       train_net, progress) if wminet else (None, None))
        parts = evaluate_imus(
            lambda imu: ([_case(recs[n], m_fin, imu) for n in args.test],
                         [_case(recs[n], m_val, imu) for n in val_ids]),
            imus, cfg, progress=progress, executor=args._executor,
            title=f"WID car: WMINet trained on {'/'.join(args.train)}, test {'/'.join(args.test)}")
        study = Study(f"WID car: trained on {'/'.join(args.train)}, test {'/'.join(args.test)} ({what})",
                      parts, apart, [f"R factor chosen on {val_ids} with a network trained on {fit_ids} "
                                     f"only; the tested network was trained on {list(args.train)}; {nets}."])
        stem = "wid"
        extra = {"command": command, "wid_train": list(args.train), "wid_test": list(args.test),
                 "wid_val": val_ids, "wid_val_network_trained_on": fit_ids}
    first = parts[0]
    case0 = Case(recs[first.fold.test] if first.fold else recs[args.test[0]], None, first.imu)
    return study_markdown(study), _outputs(first.result, [case0], stem, args, extra, study=study)


def run_recordings(args: argparse.Namespace, command: str) -> Any:
    from app.eval_tables import markdown_tables
    from app.evaluate import evaluate
    from app.sources import TRAIN_HINT
    from recordings.gnss_model import GnssErrorModel
    from recordings.io import load
    from wminet.platform import meta_platform, platform_mismatch

    recs = [load(p) for p in args.recordings]
    model, meta = _load_model(args.checkpoint, recs[0])
    for r, p in zip(recs, args.recordings, strict=True):
        if r.truth is None:
            raise SystemExit(f"{p}: no ground truth, cannot be scored")
        why = model is not None and platform_mismatch(tuple(model.config.imu_ids), meta_platform(meta), r)
        if why:
            raise SystemExit(f"{p}: WMINet checkpoint {meta['path']} does not fit: {why}; {TRAIN_HINT}")
    test = [_case(r, model) for r in recs]
    val = [_case(load(p), model) for p in (args.val or [])]
    gnss = GnssErrorModel(rate_hz=5.0, sigma_h=args.wid_sigma, sigma_v=3.0)
    cfg = _eval_config(args, gnss)

    chosen = None
    if args.r_scale is not None:
        chosen = {v: args.r_scale for v in cfg.variants if PRESETS[v].wminet}
    elif model is not None and not val and any(PRESETS[v].wminet for v in cfg.variants):
        raise SystemExit("WEKF variants need --val REC (held out from training) or --r-scale K")
    title = (
        f"Recordings {', '.join(r.name for r in recs)} (GNSS regenerated: sigma_h {gnss.sigma_h:g} m, 5 Hz)"
    )
    res = evaluate(test, val, cfg, progress=not args.no_progress, chosen_r=chosen, title=title,
                   executor=args._executor)
    paths = _outputs(res, test, "recordings", args, {"command": command, "checkpoint": meta.get("path")})
    return markdown_tables(res), paths


def run(args: argparse.Namespace) -> int:
    import torch

    from app.executor import make_executor
    from app.export import atomic_write_text

    torch.set_num_threads(max(1, args.threads))
    if not (args.sim_test or args.wid_dir or args.recordings):
        raise SystemExit("wekf evaluate: give RECORDINGS, --sim-test and/or --wid-dir DIR")
    if (args.loto or args.imus) and not args.wid_dir:
        raise SystemExit("wekf evaluate: --loto and --imus need --wid-dir DIR")
    command = "wekf " + shlex.join(sys.argv[1:])
    if args.ray_address and args.executor != "ray":
        raise SystemExit("wekf evaluate: --ray-address needs --executor ray")
    if args.workers is not None and args.workers < 1:
        raise SystemExit("wekf evaluate: --workers must be >= 1")
    args.out.mkdir(parents=True, exist_ok=True)
    sections, written = [], []
    try:
        args._executor = make_executor(args.executor, args.workers, args.ray_address)
    except RuntimeError as exc:
        raise SystemExit(f"wekf evaluate: {exc}") from None
    log.info("executor %s (%d workers)", args._executor.kind, args._executor.workers)
    with args._executor:
        for flag, fn in (
            (args.sim_test, run_sim),
            (args.wid_dir is not None, run_wid),
            (bool(args.recordings), run_recordings),
        ):
            if not flag:
                continue
            args._t_suite = time.monotonic()
            md, paths = fn(args, command)
            sections.append(md)
            written += paths
    # the index: every suite's tables present in --out (suites may come from separate runs)
    parts = [(args.out / f"{stem}.md").read_text() for stem in SUITES if (args.out / f"{stem}.md").is_file()]
    doc = ["# wekf evaluation results", "", "Each section names the command that generated it.", "", *parts]
    written.append(atomic_write_text(args.out / "evaluation.md", "\n".join(doc)))
    for p in written:
        log.info("wrote %s", p)
    print("\n".join(sections))
    return 0
