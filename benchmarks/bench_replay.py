"""Benchmark of the replay app: `wekf replay` speed vs a naive per-sample loop, and toggle latency.

    .venv/bin/python benchmarks/bench_replay.py [--duration 600] [--naive-seconds 60] [--browser]

1. A simulated 10-minute recording with two wheel IMUs (RL, RR at 120 Hz, 5 Hz GNSS) is written to a
   .wekf file, then ``wekf replay FILE --runs ekf,wekf`` runs in a fresh process exactly as a user runs
   it (load, WMINet inference, both filters, Rerun logging, atomic .rrd), and once more on a 10 s slice
   of the same recording: its fixed cost (imports, kernel cache, blueprint), which bounds the ratio.
   Reported as a multiple of real time, with an in-process breakdown (WMINet, filters without
   logging, logging).
2. The naive implementation, in the same run: the same two Trackers stepped one IMU sample at a time
   (``advance_to`` per sample) with one ``rr.log`` per IMU sample and per filter epoch. It is run over
   the first ``--naive-seconds`` of the recording and compared with the engine over the same slice.
3. Toggle latency in serve mode: a live server (rerun child viewer + engine at x1 + panel); the WMINet
   switch of the ``wekf`` run is flipped through the panel handle, and the time from the handle change to
   "applied, event logged and flushed to the gRPC proxy" is recorded by the engine. ``--browser`` also
   measures a real click in headless Chromium until the engine has applied it.

WMINet: the shipped checkpoint (wminet/checkpoints/) if present, else an untrained network of the
default configuration (speed is the same; accuracy numbers are then meaningless and not reported).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHORT_S = 10.0  # length of the recording that measures the fixed cost of `wekf replay` [s]
sys.path.insert(0, str(REPO))


def make_recording(duration: float):
    from recordings.simulate import periodic_dataset, simulate

    cfg = dataclasses.replace(periodic_dataset("test")[0], duration=duration, imu_ids=("RL", "RR"),
                              name=f"bench-{duration:g}s")
    return simulate(cfg)


def checkpoint(tmp: Path) -> tuple[Path, str]:
    from app.sources import default_checkpoint

    ck = default_checkpoint()
    if ck is not None:
        return ck, f"shipped checkpoint {ck.name}"
    import torch

    from wminet.checkpoint import save_checkpoint
    from wminet.config import WMINetConfig
    from wminet.model import WMINet

    torch.manual_seed(0)
    return save_checkpoint(WMINet(WMINetConfig()), tmp / "untrained.pt"), "UNTRAINED network (no shipped one)"


def _timed_process(argv: list[str]) -> tuple[float, float]:
    """Run ``argv`` as a fresh process: (wall, CPU) seconds, CPU including its worker processes
    (RUSAGE_CHILDREN counts every waited-for descendant)."""
    import resource
    import subprocess

    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, cwd=REPO, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def bench_cli(rec_path: Path, short_path: Path, ck: Path, out: Path, heading: str) -> dict[str, float]:
    """``wekf replay`` end to end in a fresh process, and its fixed cost in another one.

    Fixed cost: the same command on a short recording (``short_path``, a few seconds of the same kind):
    interpreter, imports (filterpy pulls in ``scipy.stats``; rerun-sdk; numba), the compiled kernels
    loaded from their cache, the viewer blueprint, an almost empty ``.rrd``. It does not grow with the
    recording's length; ``duration / fixed`` is the ceiling of the end-to-end ratio at zero cost per
    recorded second.
    """
    def argv(rec: Path, rrd: Path) -> list[str]:
        return [sys.executable, "-m", "app.cli", "-q", "replay", str(rec), "--runs", "ekf,wekf",
                "--checkpoint", str(ck), "--rrd", str(rrd), "--heading", heading]

    _timed_process(argv(rec_path, out))  # warm-up: OS file cache, numba kernel cache
    wall, cpu = _timed_process(argv(rec_path, out))
    assert out.is_file()
    short_out = out.with_name("short.rrd")
    _timed_process(argv(short_path, short_out))
    s_wall, s_cpu = _timed_process(argv(short_path, short_out))
    return {"wall": wall, "cpu": cpu, "fixed_wall": s_wall, "fixed_cpu": s_cpu}


def _cpu() -> float:
    """CPU seconds of this process plus its waited-for workers (the parallel engine forks some)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def bench_breakdown(rec, ck: Path, heading: str, t_end: float | None = None) -> dict[str, float]:
    """Engine timings: WMINet, filters alone (serial and parallel, no logging), filters + logging."""
    import argparse as ap

    from app.engine import EngineConfig
    from app.export import write_rrd
    from app.rerun_blueprint import blueprint
    from app.sources import build_session

    args = ap.Namespace(recording=None, runs="ekf,wekf", imu=None, checkpoint=str(ck), gnss_r_scale=1.0,
                        wminet_r_scale=1.0, heading=heading)
    t0 = time.perf_counter()
    session = build_session(args, recording=rec)
    session.displacements  # noqa: B018 - waits for the background WMINet inference
    t_wm = time.perf_counter() - t0
    out: dict[str, float] = {"wminet_s": t_wm}

    def run(e) -> None:
        if t_end is None:
            e.run_to_end()
        else:
            e.seek_now(t_end)

    for tag, workers in (("serial", 1), ("parallel", 0)):
        eng = session.engine(config=EngineConfig(layout=session.layout, workers=workers))
        t0, c0 = time.perf_counter(), _cpu()
        run(eng)
        out[f"filters_{tag}_s"], out[f"filters_{tag}_cpu_s"] = time.perf_counter() - t0, _cpu() - c0

    with tempfile.TemporaryDirectory() as d:
        t0, c0 = time.perf_counter(), _cpu()
        write_rrd(Path(d) / "b.rrd", lambda r: run(session.engine(rerun_factory=lambda _g: r)),
                  blueprint=blueprint(rec, ("ekf", "wekf")))
        out["filters_and_logging_s"], out["filters_and_logging_cpu_s"] = time.perf_counter() - t0, _cpu() - c0
    st = eng.status
    out.update(prmse_ekf=st.runs["ekf"].prmse, prmse_wekf=st.runs["wekf"].prmse)
    return out


def bench_naive(rec, ck: Path, heading: str, seconds: float) -> tuple[float, float]:
    """Per-sample filter loop + per-sample rr.log over the first ``seconds``: (wall, CPU) seconds."""
    import argparse as ap

    import rerun as rr

    from app.sources import build_session

    args = ap.Namespace(recording=None, runs="ekf,wekf", imu=None, checkpoint=str(ck), gnss_r_scale=1.0,
                        wminet_r_scale=1.0, heading=heading)
    session = build_session(args, recording=rec)  # WMINet once, as in the engine (not timed)
    trackers = {s.name: session.make_tracker(s) for s in session.specs}
    gt = rec.truth
    t_stop = rec.t_start + seconds
    with tempfile.TemporaryDirectory() as d:
        stream = rr.RecordingStream("wekf-naive")
        stream.save(Path(d) / "naive.rrd")
        t0, c0 = time.perf_counter(), time.process_time()
        imu0 = next(iter(rec.imus.values()))
        n_seen = dict.fromkeys(trackers, 0)
        for k in range(int(np.searchsorted(imu0.t, t_stop, side="right"))):
            tk = float(imu0.t[k])
            stream.set_time("time", duration=tk)
            for imu_id, s in rec.imus.items():
                stream.log(f"imu/{imu_id}/acc", rr.Scalars(s.f_s[k]))
                stream.log(f"imu/{imu_id}/gyro", rr.Scalars(s.w_s[k]))
            for name, trk in trackers.items():
                trk.advance_to(tk)
                n_now = trk.n_epochs
                for j in range(n_seen[name], n_now):
                    h = trk.history_slice(j, j + 1, ("t", "p_n"))
                    tj, p = float(h["t"][0]), h["p_n"][0]
                    stream.set_time("time", duration=tj)
                    stream.log(f"world/runs/{name}/position", rr.Points3D([p]))
                    e = np.hypot(*(np.array([np.interp(tj, gt.t, gt.p_n[:, i]) for i in range(2)]) - p[:2]))
                    stream.log(f"errors/{name}", rr.Scalars(float(e)))
                n_seen[name] = n_now
        stream.flush()
        stream.disconnect()
        return time.perf_counter() - t0, time.process_time() - c0


def bench_latency(rec, ck: Path, heading: str, n: int, browser: bool) -> dict[str, list[float]]:
    import argparse as ap

    from app.serve import LiveServer, ServeConfig, free_port
    from app.sources import build_session

    args = ap.Namespace(recording=None, runs="ekf,wekf", imu=None, checkpoint=str(ck), gnss_r_scale=1.0,
                        wminet_r_scale=1.0, heading=heading)
    session = build_session(args, recording=rec)
    cfg = ServeConfig(grpc_port=free_port("127.0.0.1", 19876), web_port=free_port("127.0.0.1", 19090),
                      panel_port=free_port("127.0.0.1", 18080), playing=True, speed=1.0)
    out: dict[str, list[float]] = {"handle_to_logged_s": [], "click_to_applied_s": []}
    with LiveServer(session, cfg) as srv:
        time.sleep(2.0)
        h = srv.panel.handles["wekf.wminet"]
        for _ in range(n):
            # a viser callback thread, as a browser click would use
            th = threading.Thread(target=lambda: setattr(h, "value", not h.value))
            th.start()
            th.join()
            time.sleep(0.3)
        srv.engine.barrier()
        out["handle_to_logged_s"] = [lat for kind, name, lat in srv.engine.command_latency
                                     if kind == "switch" and name == "wminet"]
        if browser:
            from playwright.sync_api import sync_playwright

            with sync_playwright() as p:
                b = p.chromium.launch(executable_path="/usr/bin/chromium",
                                      args=["--no-sandbox", "--disable-gpu"])
                page = b.new_page()
                page.goto(srv.panel.url)
                box = page.get_by_label("WMINet updates (wekf)")
                box.wait_for(timeout=60_000)
                for i in range(n + 1):
                    want = not srv.engine.status.runs["wekf"].switches["wminet"]
                    t0 = time.perf_counter()
                    box.click()
                    while srv.engine.status.runs["wekf"].switches["wminet"] != want:
                        time.sleep(0.001)
                    if i:  # the first click warms the page up
                        out["click_to_applied_s"].append(time.perf_counter() - t0)
                    time.sleep(0.3)
                b.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=600.0, help="recording length [s] (600)")
    ap.add_argument("--naive-seconds", type=float, default=60.0, help="slice for the naive loop [s] (60)")
    ap.add_argument("--toggles", type=int, default=20, help="latency samples (20)")
    ap.add_argument("--browser", action="store_true", help="also time real clicks in headless Chromium")
    ap.add_argument("--heading", default="truth", choices=("truth", "gnss"),
                    help="filter heading initialization (truth: the filter starts at once)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    from recordings import save

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        t0 = time.perf_counter()
        rec = make_recording(args.duration)
        print(f"recording: {rec.name}, {rec.duration:.0f} s, IMUs {list(rec.imus)}, "
              f"{len(rec.gnss)} GNSS fixes (simulated in {time.perf_counter() - t0:.1f} s)")
        rec_path = tmp / "bench.wekf"
        save(rec, rec_path)
        from recordings.ops import slice_time

        short = slice_time(rec, rec.t_start, rec.t_start + SHORT_S)
        short_path = tmp / "short.wekf"
        save(short, short_path)
        ck, ck_note = checkpoint(tmp)
        print(f"WMINet: {ck_note}")
        c = bench_cli(rec_path, short_path, ck, tmp / "out.rrd", args.heading)
        size = (tmp / "out.rrd").stat().st_size / 1e6
        wall, cpu = c["wall"], c["cpu"]
        print("\n(wall = elapsed time on a shared machine; CPU = CPU time of the process and its workers)")
        print(f"`wekf replay` in a fresh process (both runs, .rrd {size:.1f} MB): wall {wall:.2f} s = "
              f"{rec.duration / wall:.0f}x real time; CPU {cpu:.2f} s = {rec.duration / cpu:.0f}x")
        sw, sc = c["fixed_wall"], c["fixed_cpu"]
        print(f"  fixed cost (the same command on a {SHORT_S:g} s recording: imports, kernel cache, "
              "blueprint): "
              f"wall {sw:.2f} s, CPU {sc:.2f} s = a ceiling of {rec.duration / sw:.0f}x real time end to end "
              f"for {rec.duration:.0f} s at zero cost per second")
        print(f"  after it: wall {wall - sw:.2f} s = {rec.duration / (wall - sw):.0f}x real time, "
              f"CPU {cpu - sc:.2f} s = {rec.duration / (cpu - sc):.0f}x")
        b = bench_breakdown(rec, ck, args.heading)
        fl, flc = b["filters_and_logging_s"], b["filters_and_logging_cpu_s"]
        fs, fsc = b["filters_serial_s"], b["filters_serial_cpu_s"]
        fp, fpc = b["filters_parallel_s"], b["filters_parallel_cpu_s"]
        print(f"  breakdown (in this process): WMINet + setup {b['wminet_s']:.2f} s wall;")
        print(f"    both filters, serial:   wall {fs:.2f} s, CPU {fsc:.2f} s "
              f"({rec.duration / fs:.0f}x real time)")
        print(f"    both filters, parallel: wall {fp:.2f} s, CPU {fpc:.2f} s ({rec.duration / fp:.0f}x); "
              f"speed-up {fs / fp:.2f}x wall")
        print(f"    parallel filters + Rerun logging to .rrd: wall {fl:.2f} s, CPU {flc:.2f} s "
              f"(logging ~{flc - fpc:.2f} s CPU)")
        ns = args.naive_seconds
        naive, naive_cpu = bench_naive(rec, ck, args.heading, ns)
        eng = bench_breakdown(rec, ck, args.heading, t_end=rec.t_start + ns)
        ew, ec = eng["filters_and_logging_s"], eng["filters_and_logging_cpu_s"]  # parallel engine
        print(f"\nfirst {ns:g} s, both runs, filters + logging:")
        print(f"  naive per-sample loop + per-sample rr.log: wall {naive:.2f} s, CPU {naive_cpu:.2f} s "
              f"= {ns / naive_cpu:.1f}x real time (CPU)")
        print(f"  engine (blocks + send_columns):            wall {ew:.2f} s, CPU {ec:.2f} s "
              f"= {ns / ec:.1f}x real time (CPU); speed-up {naive_cpu / ec:.1f}x (CPU), "
              f"{naive / ew:.1f}x (wall)")
        lat = bench_latency(rec, ck, args.heading, args.toggles, args.browser)
        for k, v in lat.items():
            if v:
                v_ms = sorted(x * 1e3 for x in v)
                p95 = v_ms[int(0.95 * (len(v_ms) - 1))]
                print(f"\ntoggle latency {k}: median {statistics.median(v_ms):.1f} ms, "
                      f"p95 {p95:.1f} ms, max {v_ms[-1]:.1f} ms (n={len(v_ms)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
