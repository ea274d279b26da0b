"""Benchmark of the RTS smoother: its added wall time as a ratio of a replay's, and its memory.

    .venv/bin/python benchmarks/bench_smoother.py [--duration 600] [--hour-s 3600] [--runs ekf,ekf-nhc]

1. A simulated recording (two wheel IMUs at 120 Hz, 5 Hz GNSS; ``--duration`` s) is written to a .wekf
   file and replayed in fresh processes exactly as a user runs it: ``wekf replay FILE --runs RUNS`` and
   the same with ``--smooth`` (per-epoch recording in the filters, the backward pass, logging the
   smoothed entities). Reported: both wall times and the ratio (target: + <= 30 %), plus, in
   process, the filters' own time with and without ``store_smoother`` and the backward pass.
2. Memory for an hour-long run (``--hour-s``): simulated and saved once; in two child processes,
   load it and run the ``ekf-nhc`` Tracker to the end, one with ``store_smoother`` (then smoothing),
   one without; each reports its RSS after the filter and its peak (reset after loading) above the
   RSS of the loaded recording, the store's own bytes and bytes per epoch.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def make_recording(duration: float):
    from recordings.simulate import periodic_dataset, simulate

    cfg = dataclasses.replace(periodic_dataset("test")[0], duration=duration, imu_ids=("RL", "RR"),
                              name=f"bench-{duration:g}s")
    return simulate(cfg)


def timed_replay(path: Path, runs: str, smooth: bool, out: Path) -> tuple[float, float]:
    """Wall time and CPU time (user + system of the process and its filter workers) of one replay."""
    import resource

    cmd = [sys.executable, "-m", "app.cli", "-q", "replay", str(path), "--runs", runs, "--rrd", str(out)]
    if smooth:
        cmd.append("--smooth")
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=REPO, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def in_process(rec, runs: str, repeats: int = 3) -> dict[str, float]:
    """CPU time of the filters alone (no logging) with and without the store, and of the backward pass,
    summed over runs (each the best of ``repeats``, alternating: process time, not wall time, on a
    shared machine)."""
    from app.sources import default_imu, run_specs
    from filters.tracker import Tracker

    imu = default_imu(rec, ("RL", "RR"))
    out = {"filter_s": 0.0, "filter_store_s": 0.0, "smooth_s": 0.0, "epochs": 0}
    for spec in run_specs(runs.split(","), imu):
        best = {"filter_s": [], "filter_store_s": [], "smooth_s": []}
        for _ in range(repeats):
            t0 = time.process_time()
            Tracker(rec, spec.config).run()
            best["filter_s"].append(time.process_time() - t0)
            t0 = time.process_time()
            trk = Tracker(rec, dataclasses.replace(spec.config, store_smoother=True)).run()
            best["filter_store_s"].append(time.process_time() - t0)
            t0 = time.process_time()
            trk.smoothed_history()
            best["smooth_s"].append(time.process_time() - t0)
        for k, v in best.items():
            out[k] += min(v)
        out["epochs"] += trk.n_epochs
    return out


def _vm(field: str) -> float:
    """A /proc/self/status figure in MB (VmRSS: now, VmHWM: the peak since the last reset)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


def memory_child(path: str, store: bool) -> None:
    """(child) Load the recording, run ekf-nhc to the end (and smooth, with the store); print a JSON
    line. The peak is reset after loading (``/proc/self/clear_refs``): it is the filter's and smoother's."""
    import gc

    from app.sources import default_imu, run_specs
    from filters.tracker import Tracker
    from recordings.io import load

    rec = load(path)
    gc.collect()
    rss_rec = _vm("VmRSS")
    Path("/proc/self/clear_refs").write_text("5")  # reset the peak (VmHWM) to the current RSS
    spec = run_specs(["ekf-nhc"], default_imu(rec, ("RL", "RR")))[0]
    t0 = time.process_time()
    trk = Tracker(rec, dataclasses.replace(spec.config, store_smoother=store)).run()
    t_f = time.process_time() - t0
    rss_f = _vm("VmRSS")
    t0 = time.process_time()
    if store:
        trk.smoothed_history()
    t_s = time.process_time() - t0
    st = trk.smoother_store
    print(json.dumps({"rss_after_sim_mb": rss_rec, "rss_after_filter_mb": rss_f, "rss_peak_mb": _vm("VmHWM"),
                      "epochs": trk.n_epochs, "store_mb": 0 if st is None else st.nbytes / 1e6,
                      "filter_s": t_f, "smooth_s": t_s}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--hour-s", type=float, default=3600.0)
    ap.add_argument("--runs", default="ekf,ekf-nhc")
    ap.add_argument("--memory-only", action="store_true", help="only part 2 (the hour-long run's memory)")
    ap.add_argument("--memory-child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--store", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.memory_child is not None:
        memory_child(args.memory_child, args.store)
        return
    if not args.memory_only:
        replay_ratio(args)
    memory(args)


def replay_ratio(args: argparse.Namespace) -> None:
    from recordings import save

    rec = make_recording(args.duration)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.wekf"
        save(rec, path)
        timed_replay(path, args.runs, True, Path(d) / "warm.rrd")  # kernel cache, file cache
        # alternating, best of 3 each (a shared machine's load moves single timings by tens of %)
        tp, ts = [], []
        for _ in range(3):
            tp.append(timed_replay(path, args.runs, False, Path(d) / "a.rrd"))
            ts.append(timed_replay(path, args.runs, True, Path(d) / "b.rrd"))
    (pw, pc), (sw, sc) = (min(x[0] for x in tp), min(x[1] for x in tp)), (min(x[0] for x in ts),
                                                                          min(x[1] for x in ts))
    print(f"1. replay of {args.duration:.0f} s, runs {args.runs} (best of 3): wall {pw:.1f} s, with --smooth "
          f"{sw:.1f} s (+{100 * (sw / pw - 1):.0f} %, target <= +30 %); CPU {pc:.1f} s, with --smooth "
          f"{sc:.1f} s (+{100 * (sc / pc - 1):.0f} %)")
    ip = in_process(rec, args.runs)
    f_s, fs_s, sm_s, n = ip["filter_s"], ip["filter_store_s"], ip["smooth_s"], max(ip["epochs"], 1)
    print(f"   in process, CPU, summed over runs ({n} epochs): filters {f_s:.2f} s, "
          f"with the store {fs_s:.2f} s (+{100 * (fs_s / f_s - 1):.0f} %), backward pass {sm_s:.2f} s "
          f"({1e6 * sm_s / n:.0f} us/epoch)")


def memory(args: argparse.Namespace) -> None:
    from recordings import save

    res = {}
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "hour.wekf"
        save(make_recording(args.hour_s), path)
        for store in (False, True):
            cmd = [sys.executable, str(Path(__file__)), "--memory-child", str(path)] + (
                ["--store"] if store else [])
            line = subprocess.run(cmd, check=True, cwd=REPO, capture_output=True, text=True).stdout.strip()
            res[store] = json.loads(line.splitlines()[-1])
    a, b = res[False], res[True]
    base_a, base_b = a["rss_after_sim_mb"], b["rss_after_sim_mb"]
    fa, fb = a["rss_after_filter_mb"] - base_a, b["rss_after_filter_mb"] - base_b
    pa, pb = a["rss_peak_mb"] - base_a, b["rss_peak_mb"] - base_b
    print(f"2. {args.hour_s:.0f} s recording, ekf-nhc ({b['epochs']} epochs), RSS above the loaded "
          f"recording ({base_a:.0f} MB): after the filter +{fa:.0f} MB without the store, +{fb:.0f} MB with "
          f"it; peak with smoothing +{pb:.0f} MB (without: +{pa:.0f} MB); store {b['store_mb']:.0f} MB "
          f"({1e6 * b['store_mb'] / b['epochs']:.0f} B/epoch); CPU: filter {a['filter_s']:.1f} s / "
          f"{b['filter_s']:.1f} s, smoothing {b['smooth_s']:.1f} s")


if __name__ == "__main__":
    main()
