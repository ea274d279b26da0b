"""The covariance of the GNSS heading alignment (:func:`filters.heading.aligned_covariance`).

The aligned state's position, velocity and heading come from a rigid fit over n fixes; their covariance
must be the fit's (not one fix's, with every correlation dropped): against a Monte Carlo of the fit on
a synthetic path, and by the NEES of position + heading at the alignment on the simulated WID car.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from filters.heading import aligned_covariance, rigid_fit_2d
from filters.measurements import point_position, vehicle_dcm
from filters.metrics import mean_chi2_bounds
from filters.small import dcm1
from filters.state import N_ERR, PHI, YAW, V
from filters.state import P as POS
from filters.tracker import Tracker, TrackerConfig
from recordings.conventions import wrap_angle
from recordings.gnss_model import GnssErrorModel
from recordings.platforms import wid_car
from recordings.simulate import SimConfig, simulate
from recordings.trajectories import Segment, TrajectorySpec


def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_aligned_covariance_matches_a_monte_carlo_of_the_fit() -> None:
    """Fixes of sigma 1.5 m along an arc (40 fixes over ~60 m), the current point 8 m past the last fix:
    the sample covariance of (position, velocity, heading) errors over 4000 fits matches the formula
    (standard deviations within 5 %, correlations within 0.05: the sampling error is ~1.1 % and ~0.016),
    and the mean NEES of (position, heading) is 3."""
    rng = np.random.default_rng(7)
    sig, n, delta, T = 1.5, 40, 0.8, np.array([12.0, -40.0, 0.0])
    s = np.linspace(0.0, 60.0, n)
    ang = s / 80.0  # an arc of radius 80 m, dead-reckoned in the filter's (wrong) heading
    Q = np.stack([80.0 * np.sin(ang), 80.0 * (1.0 - np.cos(ang)), np.zeros(n)], axis=1)
    a_c = 68.0 / 80.0
    q_c = np.array([80.0 * math.sin(a_c), 80.0 * (1.0 - math.cos(a_c)), 0.0])
    v_dr = 6.0 * np.array([math.cos(a_c), math.sin(a_c), 0.0])
    R = _rot(delta)
    p_true, v_true = R @ q_c + T, R @ v_dr
    P_prev = np.eye(N_ERR) * 1e-14  # nothing but the fit
    idx = [POS.start, POS.start + 1, V.start, V.start + 1, YAW]
    errs, covs = [], []
    for _ in range(4000):
        fix = Q @ R.T + T + np.column_stack([rng.normal(0.0, sig, (n, 2)), np.zeros(n)])
        fit = rigid_fit_2d(Q, fix, sig)
        assert fit is not None
        R3 = _rot(fit.delta)
        p, v = R3 @ (q_c - fit.q_mean) + fit.p_mean, R3 @ v_dr
        e = np.array([p[0] - p_true[0], p[1] - p_true[1], v[0] - v_true[0], v[1] - v_true[1],
                      wrap_angle(fit.delta - delta)])
        errs.append(e)
        covs.append(aligned_covariance(P_prev, R3, fit, p, v, 9.0)[np.ix_(idx, idx)])
    E, C = np.array(errs), np.mean(covs, axis=0)
    S = np.cov(E.T)
    sd_mc, sd = np.sqrt(np.diag(S)), np.sqrt(np.diag(C))
    assert np.all(np.abs(sd_mc / sd - 1.0) < 0.05), (sd_mc, sd)
    corr_mc, corr = S / np.outer(sd_mc, sd_mc), C / np.outer(sd, sd)
    assert np.max(np.abs(corr_mc - corr)) < 0.05, (corr_mc, corr)
    k = [0, 1, 4]  # position and heading: the velocity is exactly collinear with the heading term
    nees = np.mean([x[k] @ np.linalg.solve(P[np.ix_(k, k)], x[k]) for x, P in zip(E, covs, strict=True)])
    assert abs(nees - 3.0) < 0.15, nees
    # the position at the current point is far better known than one fix (what the alignment used to set)
    assert math.sqrt(np.trace(C[:2, :2]) / 2.0) < 0.5 * sig


def test_the_old_heading_is_conditioned_away_and_the_position_replaced() -> None:
    """A prior whose velocity error is all from the old (arbitrary) heading: after the alignment the
    velocity keeps only the new heading's term; nothing keeps a correlation with the old heading or the
    old position; the rest of P (tilt, biases) is kept, rotated; the height variance is the fix's."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(N_ERR, N_ERR))
    P = A @ A.T * 1e-4 + np.eye(N_ERR) * 1e-6
    v = np.array([4.0, 3.0, 0.0])
    g = np.zeros(N_ERR)
    g[V.start:V.start + 2] = (-v[1], v[0])  # dv = J v psi_z: the velocity turns with the heading
    g[YAW] = 1.0
    for i in (V.start, V.start + 1, YAW):
        P[i, :] = P[:, i] = 0.0
    P += 0.3 * np.outer(g, g)  # old heading sigma 0.55 rad, the horizontal velocity all from it
    Q = np.stack([np.linspace(0.0, 50.0, 30), np.zeros(30), np.zeros(30)], axis=1)
    fit = rigid_fit_2d(Q, Q, 1.5)
    assert fit is not None
    R3 = _rot(0.3)
    out = aligned_covariance(P, R3, fit, np.array([60.0, 0.0, 1.0]), R3 @ v, 4.0)
    Jv = R3[:2, :2] @ np.array([-v[1], v[0]])
    assert np.allclose(out[V.start:V.start + 2, V.start:V.start + 2], np.outer(Jv, Jv) * fit.var_delta)
    assert np.allclose(out[V.start:V.start + 2, YAW], Jv * fit.var_delta)
    assert out[YAW, YAW] == pytest.approx(fit.var_delta)
    assert out[POS.start + 2, POS.start + 2] == 4.0 and np.allclose(out[POS.start + 2, 3:], 0.0)
    lever = 60.0 - fit.p_mean[0]
    assert out[POS.start + 1, POS.start + 1] == pytest.approx(fit.var_mean + lever**2 * fit.var_delta)
    assert np.allclose(out[9:, 9:], P[9:, 9:])  # the biases are untouched
    tilt = slice(PHI.start, PHI.start + 2)
    assert np.allclose(out[tilt, tilt], R3[:2, :2] @ P[tilt, tilt] @ R3[:2, :2].T)  # no heading part here
    with pytest.raises(ValueError, match="scale"):
        aligned_covariance(P, R3, fit, np.zeros(3), v, 4.0, scale=0.5)


SEEDS = range(100)
GNSS = GnssErrorModel(rate_hz=5.0, sigma_h=1.5, sigma_v=3.0)


def _alignment_error(seed: int) -> float:
    """NEES of (east, north, heading) of EKF + NHC + wheel speed (RL) right after its GNSS heading
    alignment on a simulated WID car drive (3 s stop, weave at 5 m/s; the initial heading per seed)."""
    yaw0 = 2.0 * math.pi * ((seed * 0.618034) % 1.0) - math.pi
    weave = Segment("weave", 20.0, speed=5.0, amplitude=1.5, period=8.0)
    traj = TrajectorySpec((Segment("stop", 3.0), weave), yaw0=yaw0)
    rec = simulate(SimConfig(platform=wid_car(), trajectory=traj, duration=23.0, seed=seed,
                             imu_ids=("RL", "RR"), gnss=GNSS, kinematics="ackermann", name=f"align{seed}"))
    cfg = TrackerConfig(imu_id="RL", wheel_speed=True, nhc=True, wminet=False)
    t_al = Tracker(rec, cfg).t_start
    trk = Tracker(rec, cfg)
    trk.advance_to(t_al)
    ekf, tr = trk.ekf, rec.truth
    assert ekf is not None and tr is not None and trk.heading.t_aligned == t_al
    p, _ = point_position(ekf.x, trk.geom, np.zeros(3))
    C = vehicle_dcm(dcm1(ekf.x.q_nb), trk.geom)
    e = np.array([p[0] - np.interp(ekf.t, tr.t, tr.p_n[:, 0]), p[1] - np.interp(ekf.t, tr.t, tr.p_n[:, 1]),
                  wrap_angle(math.atan2(C[1, 0], C[0, 0]) - np.interp(ekf.t, tr.t, np.unwrap(tr.yaw)))])
    k = [POS.start, POS.start + 1, YAW]
    return float(e @ np.linalg.solve(ekf.P[np.ix_(k, k)], e))


@pytest.mark.slow
def test_nees_of_position_and_heading_at_the_alignment_is_inside_its_band() -> None:
    """Mean NEES (3 dof) over 100 seeds inside the 95 % band of a mean of 100 chi-square(3) values; with
    the position variance of one fix and no correlations (before) it was 1.2, below the band."""
    nees = [_alignment_error(s) for s in SEEDS]
    lo, hi = mean_chi2_bounds(3, len(nees))
    assert lo <= float(np.mean(nees)) <= hi, (np.mean(nees), lo, hi)
