"""Filter speed: IMU steps per second of mechanization + covariance predict, block vs naive, and full runs.

Measured in one run on a simulated 10-minute, 120 Hz recording of the robot's rear-left wheel IMU:

1. block: ``ESEKF.predict`` over blocks of 24 samples (the IMU samples between two 5 Hz GNSS epochs)
   and of 120 samples (1 Hz epochs, e.g. during an outage): vectorized mechanization + composed Phi/Q +
   one filterpy predict per block;
2. naive: the per-sample reference, ``ESEKF.predict_per_sample`` (mechanize one sample, filterpy
   predict once per sample), on the first 6000 samples;
3. full runs of :class:`filters.tracker.Tracker` (GNSS only; GNSS + wheel speed + NHC at 10 Hz) over the
   whole recording, including updates, history and events;
4. every update on (GNSS, WMINet displacements every 0.2 s from truth, wheel speed of every hub wheel,
   NHC) on a recording with all four hub IMUs, next to the sequential path (the same measurements, one
   gated update per measurement with the numpy models of :mod:`filters.measurements`: what the
   wheel epoch did before it became one compiled call and one update) and to the reference covariance
   steps (``ESEKF.filterpy_steps``: filterpy's own ``predict`` / ``update`` instead of their compiled
   equivalents, :mod:`filters.covariance_kernels`) in the same run; the best of ``--repeats`` CPU times
   of each, alternated.

Run: ``.venv/bin/python benchmarks/bench_filter.py [--duration 600] [--block 24]``. CPU time
(``process_time``) is reported next to wall time: the machine is shared.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from app.evaluate import truth_displacements
from filters.esekf import ESEKF
from filters.measurements import nhc, other_wheel_speed, wheel_speed
from filters.mechanization import MechanizationSettings
from filters.state import ImuNoise, InitialUncertainty, NominalState
from filters.tracker import Tracker, TrackerConfig
from filters.wheel_epoch import other_streams
from filters.wheel_kernels import wheel_speed_variance
from recordings.conventions import G0
from recordings.simulate import SimConfig, simulate


def _ekf(imu_t0: float, f0: np.ndarray, w0: np.ndarray, axle: np.ndarray) -> ESEKF:
    x0 = NominalState(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
    return ESEKF(x0, InitialUncertainty().P0(), imu_t0, f0, w0, ImuNoise(),
                 MechanizationSettings(G0, spin_axis_b=axle))


def _timed(fn) -> tuple[float, float]:
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


class SequentialWheelTracker(Tracker):
    """The reference for the compiled wheel epoch: one gated filterpy update per measurement (own wheel
    speed, NHC, each other wheel) with the numpy models, the other wheels read with ``np.interp``."""

    def _wheel_epoch(self, t: float, speed: bool, constrain: bool) -> None:
        ekf, cfg = self.ekf, self.cfg
        assert ekf is not None
        if speed:
            self._update(t, wheel_speed(ekf.x, self.geom, ekf.w_prev, cfg.wheel_speed_std))
        if constrain:
            self._update(t, nhc(ekf.x, self.geom, ekf.w_prev, cfg.nhc_std[0]))
        if not speed:
            return
        if self._oth is None:
            self._oth = other_streams(self.recording, cfg, self.others, float(self.imu.t[0]),
                                      self._nhc_vars.size)
        o = self._oth
        for j, w in enumerate(self.others):
            a, b = o.starts[j], o.starts[j + 1]
            z = float(np.interp(ekf.t, o.t[a:b], o.z[a:b]))
            var = wheel_speed_variance(abs(z), cfg.wheel_speed_std, cfg.rest_gyro_bias_std, w.radius,
                                       cfg.wheel_radius_rel_std)
            m = other_wheel_speed(ekf.x, self.geom, ekf.w_prev, w, z, var, cfg.axle_misalignment_rad)
            self._update(t, m)


def _filterpy_steps_run(rec: object, cfg: TrackerConfig, fixes: object) -> Tracker:
    """A Tracker run with filterpy's own predict / update (the reference of the compiled steps)."""
    ESEKF.filterpy_steps = True
    try:
        return Tracker(rec, cfg, fixes).run()  # type: ignore[arg-type]
    finally:
        ESEKF.filterpy_steps = False


def _best_cpu(runs: dict[str, object], repeats: int) -> dict[str, tuple[float, object]]:
    """Best CPU time of each ``name -> make_and_run()`` over ``repeats`` alternated rounds."""
    best: dict[str, tuple[float, object]] = {}
    for _ in range(repeats):
        for name, fn in runs.items():
            c0 = time.process_time()
            out = fn()  # type: ignore[operator]
            c = time.process_time() - c0
            if name not in best or c < best[name][0]:
                best[name] = (c, out)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="simulated recording length [s]")
    ap.add_argument("--block", type=int, default=24, help="samples per predict block")
    ap.add_argument("--naive", type=int, default=6000, help="samples for the naive loop")
    ap.add_argument("--repeats", type=int, default=3, help="rounds of the every-update comparison")
    args = ap.parse_args()

    rec = simulate(SimConfig(duration=args.duration, seed=11, imu_ids=("RL",)))
    imu = rec.imus["RL"]
    t, f, w = imu.t, imu.f_s, imu.w_s
    n = len(t)
    axle = rec.platform.imu("RL").C_mount.T @ np.array([0.0, 1.0, 0.0])
    print(f"recording: {args.duration:.0f} s, {n} IMU samples at {1 / np.median(np.diff(t)):.0f} Hz")

    for b in (args.block, 5 * args.block):
        ekf = _ekf(t[0], f[0], w[0], axle)

        def block_run(ekf: ESEKF = ekf, b: int = b) -> None:
            for i in range(1, n, b):
                ekf.predict(t[i : i + b], f[i : i + b], w[i : i + b])

        wall, cpu = _timed(block_run)
        print(f"block predict ({b:3d} samples/block): {(n - 1) / wall:10.0f} steps/s wall, "
              f"{(n - 1) / cpu:10.0f} steps/s CPU")

    m = min(args.naive, n - 1)
    ekf2 = _ekf(t[0], f[0], w[0], axle)
    wall, cpu = _timed(lambda: ekf2.predict_per_sample(t[1 : m + 1], f[1 : m + 1], w[1 : m + 1]))
    naive_cpu = m / cpu
    print(f"naive per-sample filterpy loop:    {m / wall:10.0f} steps/s wall, {naive_cpu:10.0f} steps/s CPU")

    ekf3 = _ekf(t[0], f[0], w[0], axle)
    ekf4 = _ekf(t[0], f[0], w[0], axle)
    ekf3.predict(t[1 : m + 1], f[1 : m + 1], w[1 : m + 1])
    ekf4.predict_per_sample(t[1 : m + 1], f[1 : m + 1], w[1 : m + 1])
    rel = np.abs(ekf3.P - ekf4.P).max() / np.abs(ekf4.P).max()
    print(f"one {m}-sample block vs naive loop: max |dP| / max |P| = {rel:.2e}")

    for name, cfg in (("GNSS only", TrackerConfig(heading="truth", wminet=False)),
                      ("GNSS + wheel speed + NHC", TrackerConfig(heading="truth", wminet=False,
                                                                 wheel_speed=True, nhc=True))):
        trk = Tracker(rec, cfg)
        wall, cpu = _timed(trk.run)
        c = trk.counts()["accepted"]
        print(f"full Tracker run, {name}: {wall:6.2f} s wall ({cpu:6.2f} s CPU) for {args.duration:.0f} s "
              f"of data = {n / wall:8.0f} IMU steps/s wall ({n / cpu:8.0f} CPU), updates {c}")

    rec4 = simulate(SimConfig(duration=args.duration, seed=11, imu_ids=("FL", "FR", "RL", "RR")))
    fixes = truth_displacements(rec4, "RL", dt=0.2, sigma=0.05)
    n4 = len(rec4.imus["RL"].t)
    every = TrackerConfig(heading="truth", wminet=True, wheel_speed=True, nhc=True)
    for cls in (Tracker, SequentialWheelTracker):  # compile and warm up
        cls(rec4, every, fixes).advance_to(float(rec4.imus["RL"].t[0]) + 20.0)
    best = _best_cpu({"compiled": lambda: Tracker(rec4, every, fixes).run(),
                      "sequential": lambda: SequentialWheelTracker(rec4, every, fixes).run(),
                      "filterpy steps": lambda: _filterpy_steps_run(rec4, every, fixes)}, args.repeats)
    for name, (cpu, trk) in best.items():
        c = trk.counts()["accepted"]  # type: ignore[attr-defined]
        what = "wheel epoch" if name != "filterpy steps" else "predict / update"
        print(f"every update ({name} {what}): {n4 / cpu:8.0f} IMU steps/s CPU (best of {args.repeats}), "
              f"updates {sum(c.values())} in {len(c)} kinds")
    ratio = best["sequential"][0] / best["compiled"][0]
    print(f"every update: compiled / sequential wheel epoch = {ratio:.2f}x, "
          f"compiled / filterpy steps = {best['filterpy steps'][0] / best['compiled'][0]:.2f}x, "
          f"/ naive per-sample loop = {n4 / best['compiled'][0] / naive_cpu:.1f}x")


if __name__ == "__main__":
    main()
