"""``wekf export SOURCE --format tum --out DIR``: trajectory files of a recording's runs, for evo & co.

From a recording (``.wekf``, WID trial directory, or a bag / CSV folder with ``--map``) the runs are
filtered headless exactly as ``wekf replay`` does (same presets, same options) and written as
``DIR/gt.<ext>`` (ground truth) and ``DIR/<run>.<ext>`` per run: TUM (``timestamp x y z qx qy qz qw``),
KITTI (3x4 poses, no time) or CSV (with velocity and position covariance), in the recording's ENU
frame. By default (``--at epochs``) the runs are written at their filter epochs and the truth at its
own stamps plus every run epoch (interpolated linearly, as the PRMSE interpolates it), so ``evo_ape
tum DIR/gt.tum DIR/ekf.tum`` pairs every epoch exactly and evaluates what the PRMSE does; ``--at
truth`` (the default for KITTI, whose files pair by line) interpolates the runs to the truth stamps.

From an ``.rrd`` written by ``wekf replay`` (TUM / KITTI only): the runs' position markers (20 Hz)
and the truth track's piece ends (1 Hz), horizontal only (z = 0) with identity attitude, as the
.rrd stores them (docs/rerun-layout.md). Every file is written atomically.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

import numpy as np

from app.commands.replay import add_common_arguments
from app.trajectory_export import FORMATS, Trajectory, at_times, level_attitude, write_trajectories

log = logging.getLogger("wekf.export")


def add_parser(sub: Any, name: str, help: str) -> argparse.ArgumentParser:
    p = sub.add_parser(
        name, help=help, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_common_arguments(p)
    p.add_argument("--format", choices=FORMATS, default="tum", help="tum (default), kitti or csv")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--at",
        choices=("epochs", "truth"),
        default=None,
        help="epochs (default; kitti: truth): runs at their filter epochs, gt at its stamps and "
        "(interpolated) at every run epoch; truth: runs interpolated to the truth stamps",
    )
    return p


def truth_trajectory(recording: Any) -> Trajectory:
    """The recording's truth as a trajectory (attitude: ``q_nv``, else level at the truth yaw)."""
    tr = recording.truth
    q = tr.q_nv if tr.q_nv is not None else level_attitude(tr.yaw, len(tr))
    return Trajectory(
        "gt",
        np.asarray(tr.t, float),
        np.asarray(tr.p_n, float),
        np.asarray(q, float),
        None if tr.v_n is None else np.asarray(tr.v_n, float),
    )


def run_trajectories(session: Any) -> list[Trajectory]:
    """Filter every run of ``session`` to the end (headless, no Rerun) and return its trajectory."""
    eng = session.engine()
    eng.run_to_end()
    out = []
    for name, trk in eng.trackers().items():
        h = trk.history
        if h.t.size == 0:
            log.warning("run %s produced no epochs (the filter never initialized): no file for it", name)
            continue
        keep = np.r_[np.diff(h.t) > 0, True]  # one row per stamp (the last one, after any update)
        out.append(
            Trajectory(
                name,
                h.t[keep],
                h.p_n[keep],
                level_attitude(h.yaw[keep], int(keep.sum())),
                h.v_n[keep],
                h.P_pp[keep],
            )
        )
    for r in eng.status.runs.values():
        print(f"  {r.name:>8}: PRMSE {r.prmse:.3f} m (horizontal, uniform truth grid as replay / evaluate)")
    return out


def rrd_trajectories(path: Path) -> list[Trajectory]:
    """Runs and truth read back from an .rrd of ``wekf replay`` (horizontal, identity attitude)."""
    from rerun.chunk import RrdReader

    from app.rerun_paths import GT_TRACK

    prefix, suffix = "/world/runs/", "/position"
    rows: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for ch in RrdReader(path).stream():
        ent = ch.entity_path
        if ch.is_static or not (ent == "/" + GT_TRACK or (ent.startswith(prefix) and ent.endswith(suffix))):
            continue
        b = ch.to_record_batch()
        t = b.column("time").cast("int64").to_numpy() * 1e-9
        if ent == "/" + GT_TRACK:
            strips = b.column("LineStrips3D:strips").to_pylist()
            p = np.array([s[0][-1] for s in strips], dtype=float)
            rows.setdefault("gt", []).append((t, p))
        else:
            pts = b.column("Points3D:positions").to_pylist()
            rows.setdefault(ent[len(prefix) : -len(suffix)], []).append(
                (t, np.array([x[0] for x in pts], float))
            )
    out = []
    for name, parts in rows.items():
        t = np.concatenate([a for a, _ in parts])
        p = np.concatenate([b for _, b in parts]).reshape(-1, 3)
        order = np.argsort(t, kind="stable")
        t, p = t[order], p[order]
        keep = np.r_[True, np.diff(t) > 0]
        out.append(Trajectory(name, t[keep], p[keep], level_attitude(None, int(keep.sum()))))
    if not out:
        raise SystemExit(f"{path}: no truth or run positions in this .rrd (not written by wekf replay?)")
    return sorted(out, key=lambda tr: (tr.name != "gt", tr.name))


def run(args: argparse.Namespace) -> int:
    src = args.recording
    if src is None:
        log.info("no SOURCE: exporting the bundled default recording")
    if src is not None and str(src).endswith(".rrd"):
        if args.format == "csv":
            raise SystemExit("--format csv needs a recording (velocity and covariance are not in the .rrd)")
        trajs = rrd_trajectories(Path(src))
    else:
        from app.sources import build_session

        session = build_session(args, background=False)
        trajs = run_trajectories(session)
        at = args.at or ("truth" if args.format == "kitti" else "epochs")
        if session.recording.truth is not None and trajs:
            gt = truth_trajectory(session.recording)
            if at == "truth":  # the truth stamps every run covers: all files have the same epochs
                t0, t1 = max(tr.t[0] for tr in trajs), min(tr.t[-1] for tr in trajs)
                gt = at_times(gt, gt.t[(gt.t >= t0) & (gt.t <= t1)])
                trajs = [at_times(tr, gt.t) for tr in trajs]
            else:  # truth also at every run epoch, interpolated as the PRMSE does: evo pairs them exactly
                gt = at_times(gt, np.union1d(gt.t, np.concatenate([tr.t for tr in trajs])))
            trajs = [gt, *trajs]
        elif at == "truth":
            log.warning("the recording has no truth: runs written at their filter epochs")
    for path, tr in zip(write_trajectories(args.out, trajs, args.format), trajs, strict=True):
        print(f"wrote {path} ({tr.t.shape[0]} poses)")
    return 0
