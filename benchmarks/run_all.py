"""Every performance figure of wekf in one run, each against a naive baseline measured in the same run.

Usage: ``nice -n 10 .venv/bin/python benchmarks/run_all.py [--quick] [--skip-scripts] [--json OUT]``

Two parts:

1. The per-area scripts in ``benchmarks/`` (``bench_filter.py``, ``bench_replay.py``, ``bench_wminet.py``,
   ``bench_simulate.py``, ``bench_wid_load.py``, ``bench_toggle_visible.py``, ``bench_executor.py``), run
   as child processes where they exist; their output is printed as is, with each child's wall time and
   peak RSS. They own their areas' figures (``bench_toggle_visible.py`` needs headless Chromium and exits 2
   without it).
2. Figures no per-area script reports (or whose script is missing), measured here, each with its naive
   baseline in the same process:

   - filter IMU steps/s: the Tracker's block predict vs ``ESEKF.predict_per_sample`` (per-sample filterpy),
   - replay as a multiple of real time: Tracker + bulk ``send_columns`` logging into an ``.rrd`` vs the
     per-sample filter loop + one ``rr.log`` per epoch and IMU sample (on a shorter slice, per second),
   - WMINet inference per window: one batched ``predict`` vs a per-window forward loop,
   - WMINet training epoch time: batch 64 vs batch 1 (per window),
   - ``.rrd`` MB per minute of recording: bulk logging (every IMU, GNSS, truth, track, covariance, error)
     vs per-sample ``rr.log`` of a subset (every IMU sample + the filter position), so the ratio is
     conservative,
   - peak memory: peak RSS (VmHWM) of a child that loads a 10-minute recording and runs the EKF over it,
     minus a child that only loads it; the increment is compared with the raw size of the IMU arrays (the
     naive floor: a copy of the data).

Ratios are "speed-up" (naive time / ours) or "size ratio" (ours / naive): > 1 speed-up is good, < 1 size
ratio is good. Every number is measured on this machine in this run; nothing is typed in.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

AREA_SCRIPTS = (
    "bench_filter.py",
    "bench_replay.py",
    "bench_wminet.py",
    "bench_simulate.py",
    "bench_wid_load.py",
    "bench_toggle_visible.py",
    "bench_executor.py",
)
ROWS: list[dict[str, Any]] = []


def row(area: str, figure: str, ours: float, naive: float, unit: str, kind: str = "speed-up") -> None:
    """Record and print one figure with its baseline and the ratio."""
    ratio = naive / ours if kind == "speed-up" else ours / naive
    ROWS.append(
        {
            "area": area,
            "figure": figure,
            "ours": ours,
            "naive": naive,
            "unit": unit,
            "ratio": ratio,
            "ratio_kind": kind,
        }
    )
    print(
        f"  {area:<8} {figure:<44} ours {ours:>12.4g} {unit:<10} naive {naive:>12.4g} {unit:<10} "
        f"{kind} {ratio:>8.2f}x",
        flush=True,
    )


_WRAP = """
import atexit, runpy, sys
def _peak():
    with open("/proc/self/status") as f:
        kb = next(int(line.split()[1]) for line in f if line.startswith("VmHWM"))
    print(f"__PEAK_RSS_KB__ {kb}", flush=True)
atexit.register(_peak)
sys.argv = sys.argv[1:]
if sys.argv[0] == "--code":
    sys.argv = sys.argv[1:]
    exec(compile(sys.argv[0], "<child>", "exec"), {"__name__": "__main__"})
else:
    runpy.run_path(sys.argv[0], run_name="__main__")
"""


def run_child(argv: list[str], timeout: float) -> tuple[int, str, float, float]:
    """Run a Python child (``[script, args...]`` or ``["--code", code]``): (rc, output, wall s, peak RSS MB).

    The peak is the child's own ``VmHWM`` (``ru_maxrss`` would carry this parent's size over the exec).
    """
    t0 = time.perf_counter()
    try:
        cp = subprocess.run(
            [sys.executable, "-c", _WRAP, *argv],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=REPO,
            timeout=timeout,
        )
        out, rc = cp.stdout, cp.returncode
    except subprocess.TimeoutExpired as exc:
        out, rc = (exc.stdout or b"").decode() if isinstance(exc.stdout, bytes) else (exc.stdout or ""), -9
    peak = float("nan")
    lines = []
    for line in out.splitlines():
        if line.startswith("__PEAK_RSS_KB__"):
            peak = int(line.split()[1]) / 1024.0
        else:
            lines.append(line)
    return rc, "\n".join(lines), time.perf_counter() - t0, peak


def area_scripts(timeout: float) -> None:
    print("== per-area benchmark scripts ==", flush=True)
    for name in AREA_SCRIPTS:
        path = REPO / "benchmarks" / name
        if not path.is_file():
            print(f"-- {name}: not present (figures measured below where this script would own them)")
            continue
        print(f"-- {name}", flush=True)
        rc, out, wall, rss = run_child([str(path)], timeout)
        for line in out.rstrip().splitlines():
            print(f"   | {line}")
        print(f"   exit {rc}, {wall:.1f} s wall, peak RSS {rss:.0f} MB", flush=True)
        ROWS.append({"area": "script", "figure": name, "exit": rc, "wall_s": wall, "peak_rss_mb": rss})


# --- figures measured here ---------------------------------------------------------------------------


def _recording(duration: float) -> Any:
    from recordings.simulate import SimConfig, periodic_dataset, simulate

    base = periodic_dataset("test")[0]
    if duration <= base.duration:
        return simulate(base)
    from recordings.trajectories import periodic_mix

    return simulate(
        SimConfig(
            trajectory=periodic_mix(speed=0.8, amplitude=0.5, period=6.0, duration_s=duration),
            duration=duration,
            seed=7,
            imu_ids=("RL", "RR"),
            name="bench",
        )
    )


def bench_filter(rec: Any, naive_s: float) -> None:
    from filters.esekf import ESEKF
    from filters.tracker import Tracker, TrackerConfig

    cfg = TrackerConfig(imu_id="RL", wminet=False, heading="truth")
    n = len(rec.imus["RL"])
    t0 = time.perf_counter()
    Tracker(rec, cfg).run()
    ours = n / (time.perf_counter() - t0)
    trk = Tracker(rec, cfg)
    trk.advance_to(trk.t_start + 0.01)
    ekf: ESEKF = trk.ekf  # type: ignore[assignment]
    imu = rec.imus["RL"]
    i0 = int((imu.t <= ekf.t).sum())
    k = i0 + int(naive_s * rec.platform.imu("RL").rate_hz)
    t0 = time.perf_counter()
    ekf.predict_per_sample(imu.t[i0:k], imu.f_s[i0:k], imu.w_s[i0:k])
    naive = (k - i0) / (time.perf_counter() - t0)
    # rates: report as time per step so that "speed-up" = naive time / ours
    row("filter", "IMU step (GNSS-only EKF, whole run incl. updates)", 1e6 / ours, 1e6 / naive, "us/step")
    print(f"           = {ours:,.0f} IMU steps/s (block) vs {naive:,.0f} steps/s (per-sample filterpy)")


def bench_replay(rec: Any, naive_s: float, report_time: bool = True) -> tuple[float, float]:
    """Replay to .rrd (Tracker + RerunLogger bulk) vs per-sample filter + per-row rr.log; returns MB/min."""
    import rerun as rr

    from app.export import write_rrd
    from app.rerun_log import RerunLogger
    from filters.tracker import Tracker, TrackerConfig
    from recordings.ops import slice_time

    cfg = TrackerConfig(imu_id="RL", wminet=False, heading="truth")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        trk = Tracker(rec, cfg).run()
        h = trk.history

        def fill(stream: Any) -> None:
            lg = RerunLogger(stream, rec, ("ekf",))
            lg.log_static()
            lg.log_recording(rec.t_end)
            lg.log_run("ekf", h.t, h.p_n, h.P_pp)

        summ = write_rrd(Path(tmp) / "bulk.rrd", fill)
        wall = time.perf_counter() - t0
        ours_mb_min = summ.size_bytes / 1e6 / (rec.duration / 60.0)
        # naive: per-sample filter loop + one rr.log per IMU sample and per epoch, on a slice
        sl = slice_time(rec, rec.t_start, rec.t_start + naive_s)
        t0 = time.perf_counter()
        trk2 = Tracker(sl, cfg)
        trk2.advance_to(trk2.t_start)
        ekf = trk2.ekf
        assert ekf is not None
        stream = rr.RecordingStream("wekf-naive")
        path = Path(tmp) / "naive.rrd"
        stream.save(path)
        imu = sl.imus["RL"]
        i0 = int((imu.t <= ekf.t).sum())
        for k in range(i0, len(imu)):
            ekf.predict_per_sample(imu.t[k : k + 1], imu.f_s[k : k + 1], imu.w_s[k : k + 1])
            stream.set_time("time", duration=float(imu.t[k]))
            stream.log("filter/p", rr.Points3D(ekf.x.p_n[None, :]))
        for imu_id, s in sl.imus.items():
            for k in range(len(s)):
                stream.set_time("time", duration=float(s.t[k]))
                stream.log(f"imu/{imu_id}/acc", rr.Scalars(s.f_s[k]))
                stream.log(f"imu/{imu_id}/gyro", rr.Scalars(s.w_s[k]))
        stream.flush()
        stream.disconnect()
        naive_wall = time.perf_counter() - t0
        naive_mb_min = path.stat().st_size / 1e6 / (sl.duration / 60.0)
    if report_time:  # else bench_replay.py owns this figure
        row(
            "replay",
            f"wall time per recording second ({rec.duration:.0f} s rec.)",
            wall / rec.duration,
            naive_wall / sl.duration,
            "s/s",
        )
        print(
            f"           = {rec.duration / wall:,.0f}x real time (bulk) vs "
            f"{sl.duration / naive_wall:,.1f}x (naive)"
        )
    row("rrd", ".rrd size per minute of recording", ours_mb_min, naive_mb_min, "MB/min", kind="size ratio")
    return ours_mb_min, naive_mb_min


def bench_wminet(quick: bool) -> None:
    import numpy as np
    import torch

    from app.sources import default_checkpoint
    from recordings.simulate import periodic_dataset, simulate
    from wminet.checkpoint import load_checkpoint
    from wminet.config import WMINetConfig
    from wminet.inference import predict, predict_windows
    from wminet.model import WMINet
    from wminet.train import TrainConfig, train
    from wminet.windows import make_windows

    ck = default_checkpoint()
    model = load_checkpoint(ck)[0] if ck else WMINet(WMINetConfig())
    rec = simulate(periodic_dataset("test")[0])
    t0 = time.perf_counter()
    pr = predict(model, rec)
    ours = (time.perf_counter() - t0) / len(pr)
    ws = make_windows(rec, model.config, targets=False)
    n = min(len(ws), 60 if quick else 200)
    model.eval()
    t0 = time.perf_counter()
    with torch.inference_mode():
        for i in range(n):
            model(torch.from_numpy(np.ascontiguousarray(ws.x[i : i + 1], dtype=np.float32)))
    naive = (time.perf_counter() - t0) / n
    row("wminet", f"inference per window ({len(pr)} windows, batched)", 1e3 * ours, 1e3 * naive, "ms/window")
    _ = predict_windows  # the batched path is what predict() uses
    # training: one epoch, batch 64 vs batch 1, on a few windows of the training set
    cfg = model.config
    tr = [make_windows(simulate(c), cfg) for c in periodic_dataset("train")[:1]]
    m = len(tr[0])
    t0 = time.perf_counter()
    train(tr, [], cfg, TrainConfig(epochs=1, batch_size=64, patience=1, seed=0), progress=False)
    ours_t = (time.perf_counter() - t0) / m
    import dataclasses

    k = min(m, 100 if quick else 300)
    ws0 = tr[0]
    cut = {f.name: getattr(ws0, f.name) for f in dataclasses.fields(ws0)}
    for name in ("x", "t_start", "t_end", "b0", "target", "yaw0", "p0"):
        if cut[name] is not None:
            cut[name] = cut[name][:k]
    sub = [type(ws0)(**cut)]
    k = len(sub[0])
    t0 = time.perf_counter()
    train(sub, [], cfg, TrainConfig(epochs=1, batch_size=1, patience=1, seed=0), progress=False)
    naive_t = (time.perf_counter() - t0) / k
    row(
        "wminet", f"training time per window (epoch of {m} windows)", 1e3 * ours_t, 1e3 * naive_t, "ms/window"
    )
    print(f"           = {ours_t * m:.1f} s per epoch of {m} windows at batch 64 (one 90-120 s trajectory)")


_MEM_CHILD = """
import sys
sys.path.insert(0, {repo!r})
from filters.tracker import Tracker, TrackerConfig
from recordings import load
rec = load({path!r})
raw = sum(s.t.nbytes + s.f_s.nbytes + s.w_s.nbytes for s in rec.imus.values())
if {run}:
    Tracker(rec, TrackerConfig(imu_id="RL", wminet=False, heading="truth")).run()
print("RAW", raw / 1e6)
"""


def bench_memory() -> None:
    """Peak RSS of the EKF over a 10-minute recording: the increment over loading it, vs its raw size."""
    from recordings import save
    from recordings.simulate import SimConfig, simulate
    from recordings.trajectories import periodic_mix

    rec = simulate(
        SimConfig(
            trajectory=periodic_mix(speed=0.8, amplitude=0.5, period=6.0, duration_s=600.0),
            duration=600.0,
            seed=7,
            imu_ids=("RL", "RR"),
            name="bench",
        )
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / "bench.wekf")
        save(rec, path)
        rc1, out1, _, base = run_child(
            ["--code", _MEM_CHILD.format(repo=str(REPO), path=path, run=False)], 300
        )
        rc2, out2, wall, peak = run_child(
            ["--code", _MEM_CHILD.format(repo=str(REPO), path=path, run=True)], 900
        )
    if rc1 or rc2:
        print(f"  memory child failed: {out1[-300:]} {out2[-300:]}")
        return
    raw = float(next(line.split()[1] for line in out2.splitlines() if line.startswith("RAW")))
    row(
        "memory", "filter RSS increment vs the IMU arrays it reads", peak - base, raw, "MB", kind="size ratio"
    )
    print(
        f"           = peak RSS {peak:.0f} MB running the EKF over a 10-min 2-IMU recording, {base:.0f} MB "
        f"after loading it (imports included); child wall {wall:.0f} s"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="shorter naive baselines")
    ap.add_argument("--skip-scripts", action="store_true", help="do not run the per-area scripts")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    ap.add_argument("--timeout", type=float, default=900.0, help="per-script timeout [s]")
    a = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    t_all = time.perf_counter()
    if not a.skip_scripts:
        area_scripts(a.timeout)
    print("== figures measured here (each with its naive baseline, same run) ==", flush=True)
    rec = _recording(120.0)
    have = {n for n in AREA_SCRIPTS if (REPO / "benchmarks" / n).is_file()}
    if "bench_filter.py" not in have or a.skip_scripts:
        bench_filter(rec, 2.0 if a.quick else 5.0)
    bench_replay(rec, 3.0 if a.quick else 8.0, report_time="bench_replay.py" not in have or a.skip_scripts)
    bench_wminet(a.quick)
    bench_memory()
    print(f"== done in {time.perf_counter() - t_all:.0f} s ==")
    if a.json:
        a.json.write_text(json.dumps(ROWS, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
