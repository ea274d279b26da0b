"""Diagnose the wheel-speed measurement model on WID car trials against the RTK truth.

For every wheel hub IMU of a trial: the speed the filter reads from its spin (``r a . (w - b_rest)``,
``r`` the platform's radius) against the truth forward speed of that wheel's centre (vehicle-origin
velocity from the RTK fixes, resolved along the truth heading, plus ``omega x c_j`` for the wheel centre
``c_j``): scale error, time lag, residual size and correlation time; and the hub IMU's in-plane offset
from the wheel axis (:func:`recordings.wid_geometry.spin_plane_offset`) beside the lever arm the
platform gives the filter. Prints one table per trial (numbers for docs/filter.md).

Usage: ``python scripts/wheel_speed_diagnosis.py [/work/shared/data/wid-car] [--trials 02 04 08]``.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from filters.odometry import rest_spin_speed
from recordings.io import load
from recordings.wid_geometry import kernel_smooth, spin_plane_offset


def corr_time(x: np.ndarray, dt: float) -> float:
    """Lag [s] at which the autocorrelation of ``x`` first drops below 1/e."""
    x = x - x.mean()
    n = x.size
    f = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[:n]
    ac = ac / ac[0]
    below = np.nonzero(ac < np.exp(-1.0))[0]
    return float(below[0] * dt) if below.size else float("nan")


def analyse(trial_dir: str) -> None:
    rec = load(trial_dir)
    tr = rec.truth
    assert tr is not None and tr.v_n is not None and tr.yaw is not None
    plat = rec.platform
    t_tr = np.asarray(tr.t, float)
    yaw = np.unwrap(np.asarray(tr.yaw, float))
    dt_grid = 0.02
    tg = np.arange(t_tr[0] + 1.0, t_tr[-1] - 1.0, dt_grid)
    v_n = np.column_stack([np.interp(tg, t_tr, tr.v_n[:, k]) for k in range(3)])
    psi = np.interp(tg, t_tr, yaw)
    x_v = np.column_stack([np.cos(psi), np.sin(psi)])
    v_fwd = np.sum(v_n[:, :2] * x_v, axis=1)
    v_lat = np.sum(v_n[:, :2] * np.column_stack([-np.sin(psi), np.cos(psi)]), axis=1)
    yaw_rate = np.gradient(kernel_smooth(tg, psi, 0.2), tg)
    print(f"\n## {rec.name}: {tg.size} epochs at {dt_grid:g} s; truth = RTK fixes (5 Hz, kernel 0.2 s)")
    print("| wheel | r [m] | scale-1 [%] | lag [ms] | offset [m/s] | resid rms [m/s] | resid corr. time [s] "
          "| resid vs yaw_rate [m/s per rad/s] | hub offset x, y [cm] (fit rms) | lever_b used [cm] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    t0 = float(rec.imus["RL"].t[0])
    for w in plat.wheels:
        if w.position not in rec.imus:
            continue
        spec = plat.imu(w.position)
        st = rec.imus[w.position]
        t = np.asarray(st.t, float)
        axle_s = np.asarray(spec.C_mount, float).T @ np.array([0.0, 1.0, 0.0])
        z = rest_spin_speed(t, st.w_s, axle_s, float(w.radius), t0, 1.0, True)
        dts = float(np.median(np.diff(t)))
        zs = kernel_smooth(t, z, 0.2)  # the truth's own smoothing
        c = np.asarray(w.center_v, float)
        u = v_fwd - yaw_rate * c[1]  # omega x c, its forward part (z-rate only)
        if w.steered:
            uy = v_lat + yaw_rate * c[0]
            u = np.sign(u) * np.hypot(u, uy)
        moving = np.abs(u) > 1.0
        best = None
        for lag in np.arange(-0.2, 0.2001, 0.005):
            zz = np.interp(tg - lag, t, zs)  # z(t - lag): lag > 0 = the wheel speed lags the truth
            A = np.column_stack([u[moving], np.ones(int(moving.sum()))])
            coef, *_ = np.linalg.lstsq(A, zz[moving], rcond=None)
            res = zz[moving] - A @ coef
            rms = float(np.sqrt(np.mean(res**2)))
            if best is None or rms < best[0]:
                best = (rms, lag, coef, res)
        rms, lag, coef, res = best
        k = np.polyfit(yaw_rate[moving], res, 1)[0]
        so = spin_plane_offset(np.asarray(st.w_s, float), np.asarray(st.f_s, float), dts)
        lever_b = np.asarray(spec.C_mount, float).T @ np.asarray(spec.lever_arm, float)
        print(f"| {w.position} | {w.radius:.4f} | {100 * (coef[0] - 1):+.2f} | {1e3 * lag:+.0f} "
              f"| {coef[1]:+.3f} | {rms:.3f} | {corr_time(res, dt_grid):.1f} | {k:+.3f} "
              f"| {100 * so.x:+.2f}, {100 * so.y:+.2f} ({so.rms:.2f}) "
              f"| {np.round(100 * lever_b, 1).tolist()} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("wid_dir", nargs="?", default=os.environ.get("WEKF_WID_DIR", "/work/shared/data/wid-car"))
    ap.add_argument("--trials", nargs="+", default=["02", "04", "08"])
    a = ap.parse_args()
    for tname in a.trials:
        analyse(os.path.join(a.wid_dir, f"trial{tname}"))


if __name__ == "__main__":
    main()
