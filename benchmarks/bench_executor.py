"""Benchmark ``wekf evaluate``'s executors on one simulated suite, in one run: serial vs a process pool of
2 workers vs a local Ray with 1 and 2 workers (wall time, pool / Ray start-up included; each result's
JSON must be byte-identical to the serial one).

Run: ``nice -n 10 .venv/bin/python benchmarks/bench_executor.py [--duration S] [--seeds N]``. Prints the
machine's CPU count and load average before and after (the machine may be shared: a busy machine lowers
every parallel ratio), each executor's wall time and its speed-up over serial, and the CPU seconds it
used with the CPUs it obtained (CPU / wall; the process pool's workers and its fork server included,
Ray's cannot be). ``--spawn`` adds a row for the pool with spawned workers (each imports the task modules
itself) instead of forked from the preloaded fork server, ``--one-worker`` a pool of one worker (its CPU
over serial's is what a worker process costs, with no second worker competing). Ray is skipped when not
installed (``pip install -e '.[ray]'``).
"""

from __future__ import annotations

import argparse
import multiprocessing
import multiprocessing.forkserver
import os
import resource
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import app.executor  # noqa: E402
from app.eval_tables import results_json  # noqa: E402
from app.evaluate import Case, EvalConfig, evaluate, truth_displacements  # noqa: E402
from app.executor import make_executor  # noqa: E402
from recordings.gnss_model import GnssErrorModel  # noqa: E402
from recordings.simulate import SimConfig, simulate  # noqa: E402
from recordings.trajectories import single  # noqa: E402


def suite(duration: float, seeds: int) -> tuple[list[Case], list[Case], EvalConfig]:
    """3 test drives + 1 validation drive (weave, 1.5 m/s), 3 variants, an R sweep of 3 factors, 10 s
    outages at 2 positions: 3 sweep tasks + 3 x seeds x 3 test tasks."""
    traj = single("weave", speed=1.5, amplitude=0.8, period=8.0)
    recs = [simulate(SimConfig(trajectory=traj, duration=duration, seed=s, imu_ids=("RL",),
                               name=f"drive-{s}")) for s in range(4)]
    cases = [Case(r, truth_displacements(r, "RL", 0.2, 0.02, seed=i), "RL") for i, r in enumerate(recs)]
    cfg = EvalConfig(variants=("ekf", "wekf-rel", "ekf-nhc"), seeds=seeds, r_scales=(1.0, 10.0, 100.0),
                     outage_lengths=(10.0,), outage_positions=2,
                     gnss=GnssErrorModel(rate_hz=5.0, sigma_h=2.0, sigma_v=3.0))
    return cases[:3], cases[3:], cfg


def _cpu() -> tuple[float, float]:
    """CPU seconds of this process, and of its reaped children (the process pool's workers and fork
    server; not Ray's)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


def _forkserver_own_cpu() -> float:
    """CPU seconds of the fork server itself (its preload), without its workers; 0 when none runs."""
    pid = multiprocessing.forkserver._forkserver._forkserver_pid
    if pid is None:
        return 0.0
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def timed(kind: str, workers: int | None, test: list[Case], val: list[Case],
          cfg: EvalConfig) -> tuple[float, float, str, str]:
    """(wall s, CPU s, JSON, where the CPU went): pool / Ray start-up and shutdown included; the fork
    server is stopped at the end (the next pool starts it again) so that its CPU and its workers' count."""
    t0, (p0, k0) = time.perf_counter(), _cpu()
    with make_executor(kind, workers) as ex:
        js = results_json(evaluate(test, val, cfg, progress=False, title="bench", executor=ex))
    fs = _forkserver_own_cpu()
    multiprocessing.forkserver._forkserver._stop()  # reaps it (no public API)
    wall, (p1, k1) = time.perf_counter() - t0, _cpu()
    split = f"this process {p1 - p0:.1f}" + (f", fork server {fs:.1f}" if fs else "") + \
        (f", workers {k1 - k0 - fs:.1f}" if k1 > k0 else "")
    return wall, p1 - p0 + k1 - k0, js, split


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="seconds per simulated drive (600)")
    ap.add_argument("--seeds", type=int, default=3, help="GNSS-noise seeds (3)")
    ap.add_argument("--spawn", action="store_true", help="also the pool with spawned workers")
    ap.add_argument("--one-worker", action="store_true",
                    help="also the pool of one worker (its CPU over serial's: the cost of a worker process)")
    ap.add_argument("--no-ray", action="store_true", help="skip the Ray rows")
    a = ap.parse_args()
    test, val, cfg = suite(a.duration, a.seeds)
    n_tasks = len(cfg.r_scales) + len(test) * cfg.seeds * len(cfg.variants)
    load = os.getloadavg()
    print(f"CPUs {os.cpu_count()}, load average {load[0]:.2f} / {load[1]:.2f} (1 / 5 min); suite: "
          f"{len(test)} test + {len(val)} validation drives of {a.duration:g} s, {n_tasks} tasks")
    timed("serial", None, test[:1], val, EvalConfig(variants=("ekf",), seeds=1, outage_lengths=()))  # warm-up
    runs = [("serial", None), ("process", 2)] + [("spawn", 2)] * a.spawn + [("process", 1)] * a.one_worker
    try:
        import ray  # noqa: F401

        runs += [("ray", 1), ("ray", 2)] * (not a.no_ray)
    except ImportError:
        print("ray not installed: the Ray rows are skipped (pip install -e '.[ray]')")
    print("executor  workers    wall   speed-up   CPU s   CPUs obtained (CPU / wall)")
    t_serial, c_serial, ref, _ = timed("serial", None, test, val, cfg)
    print(f"{'serial':>8s}  {1:7d} {t_serial:7.1f} s   1.00x  {c_serial:7.1f}   {c_serial / t_serial:.2f}")
    for kind, workers in runs[1:]:
        if kind == "spawn":  # the pool as before the fork server: every worker imports for itself
            forkserver = app.executor.pool_context
            app.executor.pool_context = lambda: multiprocessing.get_context("spawn")
            try:
                t, c, js, split = timed("process", workers, test, val, cfg)
            finally:
                app.executor.pool_context = forkserver
        else:
            t, c, js, split = timed(kind, workers, test, val, cfg)
        same = "identical JSON" if js == ref else "JSON DIFFERS"
        cpu = (f"{c:7.1f}   {c / t:.2f}   ({split})" if kind != "ray"
               else "    n/a   n/a (Ray's workers: not ours)")
        print(f"{kind:>8s}  {workers:7d} {t:7.1f} s   {t_serial / t:4.2f}x  {cpu}   {same}")
    print("(with the kernel's autogroup scheduling, a busy machine gives this session about the same CPU "
          "share whatever its process count: compare the CPUs obtained; idle, the pool can get 2)")
    load = os.getloadavg()
    print(f"load average after: {load[0]:.2f} / {load[1]:.2f}")


if __name__ == "__main__":
    main()
