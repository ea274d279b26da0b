"""wekf replay: filter a recording with several named runs, headless, and write an .rrd file.

With no recording it replays the bundled default (recordings.default.default_recording()).
The .rrd is written atomically (temp file + verify + rename): an interrupted replay never leaves
a truncated file behind.
"""

from __future__ import annotations

import argparse
import logging
import shlex
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from app.presets import PRESETS, REPLAY_DEFAULT

from .arguments import (
    existing_file,
    nonnegative_float,
    positive_float,
    positive_int,
    run_names,
    time_window,
    writable_file,
)

log = logging.getLogger("wekf.replay")


def add_common_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments shared by ``replay`` and ``serve``."""
    p.add_argument("recording", nargs="?", default=None,
                   help="a .wekf file or a WID trial directory (default: the bundled default recording); "
                        "with --map a ROS 1 / ROS 2 bag or a CSV folder, imported on the fly")
    p.add_argument("--map", default=None, metavar="ROBOT.toml",
                   help="robot map for a bag or CSV folder (see wekf import --print-map; docs/maps/)")
    p.add_argument("--runs", type=run_names, default=None, metavar="RUN,RUN",
                   help="comma-separated run presets to replay side by side: "
                        + "; ".join(f"{p.name}: {p.label}" for p in PRESETS.values())
                        + f". Default {','.join(REPLAY_DEFAULT)}, or the runs without WMINet alone (with a "
                        "warning) without a WMINet checkpoint that fits the recording's platform")
    p.add_argument("--imu", default=None,
                   help="wheel IMU the filter mechanizes (default: the first wheel IMU WMINet predicts)")
    p.add_argument("--wminet-r-scale", type=positive_float, default=1.0, metavar="K",
                   help="inflate the WMINet measurement covariance by K > 0 (default 1)")
    p.add_argument("--wminet-anchor", choices=("dr", "filter"), default=None,
                   help="what WMINet's absolute updates add a displacement to: 'dr' WMINet's own "
                        "dead-reckoning chain (the paper's eq. 2dpos21), 'filter' the filter's window-start "
                        "estimate (default: each run preset's; live-switchable in the panel)")
    p.add_argument("--wminet-reanchor-s", type=nonnegative_float, default=None, metavar="S",
                   help="'dr': restart the chain at the filter every S seconds (default 0: never, the paper)")
    p.add_argument("--gnss-r-scale", type=positive_float, default=1.0, metavar="K",
                   help="inflate the GNSS measurement covariance by K > 0 (default 1)")
    p.add_argument("--checkpoint", type=existing_file, default=None,
                   help="WMINet checkpoint (default: the shipped one in wminet/checkpoints/ whose "
                        "platform fits the recording)")
    p.add_argument("--heading", choices=("gnss", "truth"), default=None,
                   help="filter heading initialization (default: the Tracker's, GNSS course); "
                        "'truth' uses ground truth, for experiments")
    p.add_argument("--cov-k", type=positive_float, default=3.0, metavar="K",
                   help="covariance ellipse size in sigmas, > 0 (default 3)")
    p.add_argument("--imu-decimation", type=positive_int, default=None, metavar="N",
                   help="log every N-th IMU sample to Rerun, N >= 1 (default: replay 1, every sample; "
                        "serve: the IMU plots at about 30 Hz)")


def add_parser(subparsers: Any, name: str, help: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, help=help, description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_arguments(p)
    p.add_argument("--rrd", type=writable_file(".rrd"), default=None, metavar="OUT.rrd",
                   help="output file (default: out/wekf-<recording name>.rrd)")
    p.add_argument("--smooth", action="store_true",
                   help="also log each run's RTS-smoothed track (world/runs/<run>/smoothed, its ellipses, "
                        "map and errors/<run>/smoothed; filters.smoother) and print its PRMSE")
    p.add_argument("--outage", type=time_window, action="append", default=[], metavar="START:END",
                   help="GNSS outage for every run from START to END seconds after the recording start "
                        "(repeatable)")
    return p


def merge_outages(windows: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Outage windows (parsed by :func:`~app.commands.arguments.time_window`) sorted, and overlapping or
    touching ones merged (they are applied by seeking forward; an overlap would otherwise seek backwards
    and log the overlap twice into the one .rrd)."""
    merged: list[tuple[float, float]] = []
    for a, b in sorted(windows):
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    return merged


def check_outages(windows: list[tuple[float, float]], duration: float) -> None:
    """``ValueError`` naming ``--outage`` if a window starts at or after the recording's end."""
    for a, b in windows:
        if a >= duration:
            raise ValueError(f"--outage {a:g}:{b:g}: starts after the recording ends ({duration:.1f} s); "
                             f"need START < {duration:.1f}")


def run(args: argparse.Namespace) -> int:
    from app.export import write_rrd
    from app.kernel_cache import announce_compile
    from app.rerun_blueprint import blueprint
    from app.rerun_log import LayoutConfig
    from app.sources import build_session, load_recording

    t0 = time.perf_counter()
    layout = LayoutConfig(k_sigma=args.cov_k, imu_decimation=args.imu_decimation or 1)
    recording = load_recording(args.recording, args.map)
    outages = merge_outages(args.outage)
    check_outages(outages, recording.duration)
    session = build_session(args, layout=layout, recording=recording)
    smooth = bool(getattr(args, "smooth", False))
    if smooth:  # record what the backward pass needs (opt-in: the default replay is unchanged)
        from app.engine_smooth import smoothing_specs

        session.specs = smoothing_specs(session.specs)
    announce_compile()
    out = Path(args.rrd) if args.rrd else Path("out") / f"wekf-{_safe(recording.name)}.rrd"
    runs = tuple(s.name for s in session.specs)
    log.info("replaying %s (%.1f s, runs %s) -> %s", recording.name, recording.duration, ", ".join(runs), out)
    holder: dict[str, Any] = {}

    def fill(rr_stream: Any) -> None:
        eng = session.engine(rerun_factory=lambda _g: rr_stream)
        for a, b in outages:
            eng.seek_now(recording.t_start + a)
            eng.set_outage(True)
            eng.seek_now(recording.t_start + b)
            eng.set_outage(False)
        eng.run_to_end()
        holder["engine"] = eng
        if smooth:
            from app.smooth_log import log_smoothed_runs

            t_s = time.perf_counter()
            holder["smoothed"] = log_smoothed_runs(rr_stream, recording, eng.trackers(), layout)
            holder["smooth_s"] = time.perf_counter() - t_s

    extra = ((), ())
    if smooth:
        from app.smooth_log import smoothed_blueprint_paths

        extra = smoothed_blueprint_paths(runs)
    summary = write_rrd(out, fill, recording_id=f"wekf-{_safe(recording.name)}",
                        blueprint=blueprint(recording, runs, extra_paths=extra))
    wall = time.perf_counter() - t0
    st = holder["engine"].status
    for r in st.runs.values():
        print(f"  {r.name:>8}: {summary_line(r, recording.truth is not None)}")
    if smooth:
        print(smoothed_lines(holder["engine"].trackers(), holder["smoothed"], recording, holder["smooth_s"]))
    print(f"wrote {summary.path} ({summary.size_bytes / 1e6:.1f} MB, {len(summary.rows)} entities) in "
          f"{wall:.1f} s ({recording.duration / wall:.0f}x real time)")
    print(f"open it with:  {rerun_command()} {shlex.quote(str(summary.path))}")
    return 0


def smoothed_lines(trackers: dict[str, Any], smoothed: dict[str, Any], recording: Any, seconds: float) -> str:
    """One line per run: the smoothed track's PRMSE / TDE (app.scoring.score_run), and the time taken."""
    from app.scoring import score_run

    lines = []
    for name, h in smoothed.items():
        if recording.truth is None:
            lines.append(f"  {name:>8}: smoothed ({len(h.t)} epochs)")
            continue
        sc = score_run(trackers[name], recording.truth, history=h)
        lines.append(f"  {name:>8}: smoothed PRMSE {sc.prmse:.3f} m, TDE {sc.tde:.2f} %")
    lines.append(f"  smoothing and its logging took {seconds:.1f} s")
    return "\n".join(lines)


def rerun_command() -> str:
    """How to start this environment's Rerun viewer from a shell: ``rerun`` when that is the one on
    PATH, else the full path of the entry point next to this Python (an unactivated venv)."""
    cand = Path(sys.executable).with_name("rerun")
    if not cand.is_file():
        return "rerun"
    on_path = shutil.which("rerun")
    if on_path is not None and Path(on_path).resolve() == cand.resolve():
        return "rerun"
    return shlex.quote(str(cand))


def summary_line(r: Any, scored: bool = True) -> str:
    """One run's summary (an :class:`app.engine.RunStatus`): the scored PRMSE (:mod:`app.scoring`, the
    number ``wekf evaluate`` prints; ``scored`` False: no truth), time without an estimate, lost /
    alignment events, update counts."""
    score = (f"PRMSE {r.prmse:.3f} m (uniform truth grid, {r.no_estimate_s:.1f} s without estimate)"
             if scored else "no truth: not scored")
    return f"{score}, lost {r.lost}, aligned {r.aligned}, updates {r.updates}, gated {r.gated}"


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name) or "recording"
