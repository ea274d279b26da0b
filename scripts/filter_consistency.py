"""Monte Carlo consistency and accuracy of the GNSS-only filter on simulated robot recordings.

For each seed: simulate the robot (rear-left hub IMU, paper-like 5 Hz GNSS) with an IMU error model the
filter can represent (white noise + constant turn-on biases: no scale factors or misalignments), run the
GNSS-only Tracker with matching noise settings, and evaluate every second after ``--t-min`` the NEES
per error-state block against the simulator's sensor truth, plus the horizontal PRMSE of the reference
point against truth and of the raw GNSS fixes. ``--dot`` uses the simulator's full DOT-class error
model (scale factors, misalignments, Gauss-Markov bias, quantization) with the filter's own declared
DOT-class profile (:meth:`filters.state.ImuNoise.dot_class`, default settings); the filter reads nothing
of the simulator's model. Two things follow from the protocol, not from the simulator: the heading is
the true one (yaw sigma 0.1 deg), and the rest gyro bias is a 1 s mean of the profile's white noise.
The truth of the gyro-bias block is then what the 15 states can represent: the turn-on bias plus the
scale / misalignment error of the slowly varying rate, ``b_0 + (T - I) w`` with ``w`` the true rate
averaged over 1 s (the spin; the fast part is noise to the filter).

Prints the Monte Carlo mean NEES per block, time-averaged, with the 95 % chi-square interval of a mean
over the number of runs, and the fraction of epochs whose MC-mean NEES lies inside it.

Run: ``.venv/bin/python scripts/filter_consistency.py [--seeds 20] [--duration 90] [--dot]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np

from filters.consistency import ImuTruth, run_nees
from filters.metrics import interp_positions, mean_chi2_bounds, prmse
from filters.state import BLOCKS, ImuNoise, InitialUncertainty
from filters.tracker import Tracker, TrackerConfig
from recordings.conventions import dcm_to_quat, quat_to_rotvec
from recordings.sim_errors import ImuErrorModel, dot_class
from recordings.simulate import SimConfig, simulate_with_truth

DEG = math.pi / 180.0


def matched_imu_model() -> ImuErrorModel:
    """DOT-class white noise and turn-on biases only (what the 15-state model represents exactly)."""
    return dataclasses.replace(
        dot_class(), gyro_scale_sigma=0.0, accel_scale_sigma=0.0, axis_misalignment_sigma=0.0,
        mount_misalignment_sigma=0.0, gyro_bias_instability=0.0, accel_bias_instability=0.0,
        gyro_lsb=0.0, accel_lsb=0.0,
    )


def matched_config(model: ImuErrorModel, gnss_sigma: tuple[float, float, float]) -> TrackerConfig:
    noise = ImuNoise(accel_vrw=model.accel_noise_density, gyro_arw=model.gyro_noise_density,
                     accel_bias_rw=1e-6, gyro_bias_rw=1e-7, gyro_scale_sigma=0.0, accel_scale_sigma=0.0)
    # P0 as the alignment actually leaves it: levelling turns the accelerometer bias into tilt
    # (b_a / g), the heading is the true one, the rest gyro bias is a 1 s mean of white noise
    init = InitialUncertainty(pos_std=gnss_sigma[2], vel_std=0.02, tilt_std=model.accel_bias_sigma / 9.8,
                              yaw_std=0.1 * DEG, accel_bias_std=model.accel_bias_sigma,
                              gyro_bias_std=model.gyro_bias_sigma)
    return TrackerConfig(heading="truth", wminet=False, noise=noise, init=init,
                         rest_gyro_bias_std=model.gyro_noise_density / math.sqrt(1.0), gate_prob=None)


def dot_config() -> TrackerConfig:
    """Default filter (DOT-class profile) with what the protocol fixes: true heading, rest gyro bias."""
    noise = ImuNoise.dot_class()
    align_s = TrackerConfig().align_s
    return TrackerConfig(heading="truth", wminet=False, noise=noise,
                         init=dataclasses.replace(InitialUncertainty(), yaw_std=0.1 * DEG),
                         rest_gyro_bias_std=noise.gyro_arw / math.sqrt(align_s))


def true_rates(C_ns: np.ndarray, dt: float) -> np.ndarray:
    """True body rates (N-1, 3) of increment samples between attitudes C_ns (N, 3, 3)."""
    C_rel = np.einsum("nji,njk->nik", C_ns[:-1], C_ns[1:])
    return quat_to_rotvec(dcm_to_quat(C_rel)) / dt


def moving_mean(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving mean over ``n`` samples along axis 0 (N, 3)."""
    k = np.ones(n) / n
    return np.stack([np.convolve(x[:, i], k, mode="same") for i in range(x.shape[1])], axis=-1)


def one_run(seed: int, duration: float, t_min: float, dot: bool) -> dict:
    model = dot_class() if dot else matched_imu_model()
    cfg_sim = SimConfig(duration=duration, seed=seed, imu_ids=("RL",), imu_errors=model)
    rec, st = simulate_with_truth(cfg_sim)
    gs = rec.gnss.std_n[0] if rec.gnss.std_n is not None else np.array([2.5, 2.5, 4.0])
    cfg = dot_config() if dot else matched_config(model, tuple(gs))
    info = rec.provenance.estimates["sim_truth"]["imus"]["RL"]
    s = st.sensors["RL"]
    b_g = np.asarray(info["gyro"]["bias_turn_on"])
    if dot:
        dt = float(np.median(np.diff(s.t)))
        w_slow = moving_mean(true_rates(s.C_ns, dt), max(1, int(round(1.0 / dt))))
        b_g = b_g + w_slow @ (np.asarray(info["gyro"]["T"]) - np.eye(3)).T
    truth = ImuTruth(t=s.t[1:], p_n=s.p_n[1:], v_n=s.v_n[1:], C_nb=s.C_ns[1:],
                     b_a=np.asarray(info["accel"]["bias_turn_on"]), b_g=b_g)
    trk = Tracker(rec, cfg)
    nees = run_nees(trk, truth, every_s=1.0, t_min=t_min)
    trk.advance_to(rec.t_end)
    h = trk.history
    keep = h.t >= t_min
    e_f = prmse(interp_positions(rec.truth.t, rec.truth.p_n, h.t[keep]), h.p_n[keep])
    gk = rec.gnss.t >= t_min
    e_g = prmse(interp_positions(rec.truth.t, rec.truth.p_n, rec.gnss.t[gk]), rec.gnss.p_n[gk])
    return {"nees": nees, "prmse": e_f, "gnss": e_g, "rejected": trk.counts()["rejected"]}


def summarize(runs: list[dict], prob: float = 0.95) -> dict:
    n = len(runs)
    k = min(len(r["nees"].t) for r in runs)
    out = {}
    for name, sl in list(BLOCKS.items()) + [("all", slice(0, 15))]:
        dof = sl.stop - sl.start
        vals = np.array([(r["nees"].blocks[name] if name != "all" else r["nees"].full)[:k] for r in runs])
        mc_mean = vals.mean(axis=0)  # (k,) mean over runs at each epoch
        lo, hi = mean_chi2_bounds(dof, n, prob)
        out[name] = {"dof": dof, "mean": float(mc_mean.mean()), "lo": lo, "hi": hi,
                     "inside": float(np.mean((mc_mean >= lo) & (mc_mean <= hi)))}
    out["prmse"] = float(np.mean([r["prmse"] for r in runs]))
    out["gnss"] = float(np.mean([r["gnss"] for r in runs]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--duration", type=float, default=90.0)
    ap.add_argument("--t-min", type=float, default=20.0, help="evaluate from this time on [s]")
    ap.add_argument("--dot", action="store_true", help="full DOT-class IMU errors, default filter settings")
    args = ap.parse_args()
    t0 = time.perf_counter()
    runs = [one_run(s, args.duration, args.t_min, args.dot) for s in range(args.seeds)]
    res = summarize(runs)
    model = ("simulator's DOT-class model, filter's DOT-class profile" if args.dot
             else "white noise + turn-on biases, filter matched")
    print(f"{args.seeds} seeds x {args.duration:.0f} s, IMU errors: {model}; NEES every 1 s from "
          f"{args.t_min} s ({time.perf_counter() - t0:.0f} s)")
    print(f"{'block':6s} {'dof':>3s} {'mean NEES':>10s} {'95% interval':>16s} {'epochs inside':>14s}")
    for name in list(BLOCKS) + ["all"]:
        r = res[name]
        print(f"{name:6s} {r['dof']:3d} {r['mean']:10.2f}   [{r['lo']:5.2f}, {r['hi']:5.2f}] "
              f"{r['inside']:13.0%}")
    print(f"horizontal PRMSE: filter {res['prmse']:.3f} m, raw GNSS {res['gnss']:.3f} m (mean over seeds)")


if __name__ == "__main__":
    main()
