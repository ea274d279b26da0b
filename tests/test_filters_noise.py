"""Noise from the sensors and from training data: the DOT-class profile, the scale-factor process noise,
standstill noise identification, NIS / windowed NIS / horizontal NEES and the R fit (filters.tuning)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from filters.config import TrackerConfig
from filters.consistency import horizontal_nees, nis_per_kind, windowed_nis
from filters.esekf import UpdateRecord
from filters.noise_id import allan_deviation, standstill_mask, standstill_noise
from filters.state import ImuNoise, gyro_scale_step
from filters.tuning import fit_measurement_noise
from recordings.simulate import SimConfig, simulate

DEG = math.pi / 180.0


def test_dot_profile_is_the_datasheet_and_the_default() -> None:
    n = ImuNoise.dot_class()
    assert n == ImuNoise()
    assert n.gyro_arw == pytest.approx(0.007 * DEG)
    assert n.accel_vrw == pytest.approx(120e-6 * 9.80665)
    assert n.gyro_bias_rw == pytest.approx(10 * DEG / 3600 * math.sqrt(0.02))
    # the accelerometer scale term: 2 tau (s g)^2 on top of the white noise
    assert n.accel_density() ** 2 == pytest.approx(n.accel_vrw**2 + 2 * 1.0 * (2e-3 * 9.80665) ** 2)
    assert ImuNoise(accel_scale_sigma=0.0).accel_density() == pytest.approx(n.accel_vrw)
    with pytest.raises(ValueError, match="accel_scale_sigma"):
        ImuNoise(accel_scale_sigma=-1.0)
    with pytest.raises(ValueError, match="scale_tau_s"):
        ImuNoise(scale_tau_s=0.0)


def test_gyro_scale_term_adds_s2_dw2_for_a_rate_step_and_nothing_for_a_steady_spin() -> None:
    noise = ImuNoise(gyro_scale_sigma=2e-3, scale_tau_s=0.5)
    dt = np.full(2400, 1 / 120)
    w = np.zeros((2400, 3))
    w[:, 1] = 40.0  # a 40 rad/s step of the spin at t = 0, then steady
    q, lp = gyro_scale_step(noise, w, dt, np.zeros(3))
    assert q.sum() == pytest.approx((2e-3 * 40.0) ** 2, rel=0.03)  # (T - I) dw: s^2 dw^2 (+ O(dt / tau))
    assert q[-120:].sum() < 1e-6 * q.sum()  # steady: no growth
    np.testing.assert_allclose(lp, [0.0, 40.0, 0.0], atol=1e-6)
    # the same total whatever tau
    q2, _ = gyro_scale_step(ImuNoise(gyro_scale_sigma=2e-3, scale_tau_s=2.0), w, dt, np.zeros(3))
    assert q2.sum() == pytest.approx(q.sum(), rel=0.03)


def test_allan_deviation_and_standstill_noise_recover_a_known_sensor() -> None:
    rng = np.random.default_rng(11)
    dt, n = 1 / 120, 120 * 60
    arw, vrw = 2e-4, 2e-3
    bias = np.array([0.01, -0.02, 0.005])
    w = bias + rng.standard_normal((n, 3)) * arw / math.sqrt(dt)
    f = np.array([0.0, 0.0, 9.81 + 0.03]) + rng.standard_normal((n, 3)) * vrw / math.sqrt(dt)
    ad = allan_deviation(w[:, 0], dt, np.array([120]))
    assert ad[0] == pytest.approx(arw, rel=0.1)  # white noise: sigma(1 s) = N
    r = standstill_noise(f, w, dt, gravity=9.81)
    assert r.seconds == pytest.approx(60.0, abs=1.0)
    assert r.gyro_arw == pytest.approx(arw, rel=0.1)
    assert r.accel_vrw == pytest.approx(vrw, rel=0.1)
    np.testing.assert_allclose(r.gyro_bias, bias, atol=3e-4)
    assert r.accel_bias_g == pytest.approx(0.03, abs=2e-3)
    assert math.isfinite(r.gyro_bias_instability)
    # a spinning half is not standstill
    w2 = w.copy()
    w2[n // 2:, 1] += 5.0 * np.sin(np.arange(n - n // 2) * dt)
    assert standstill_mask(w2, dt)[: n // 2 - 120].all() and not standstill_mask(w2, dt)[n // 2 + 120:].any()
    with pytest.raises(ValueError, match="no standstill"):
        standstill_noise(f[:240], w[:240], dt, 9.81)


def _upd(t: float, y: np.ndarray, S: np.ndarray, kind: str = "gnss", accepted: bool = True) -> UpdateRecord:
    return UpdateRecord(t, kind, y.copy(), y, S, float(y @ np.linalg.solve(S, y)), accepted, y.size, None)


def test_nis_per_kind_and_windowed_nis_tell_white_from_persistent_errors() -> None:
    rng = np.random.default_rng(2)
    S = np.diag([2.25, 2.25, 9.0])
    L = np.linalg.cholesky(S)
    white = [_upd(0.2 * i, L @ rng.standard_normal(3), S) for i in range(3000)]
    white.append(_upd(600.0, np.array([50.0, 0.0, 0.0]), S, accepted=False))
    st = nis_per_kind(white)["gnss"]
    assert st.per_dof == pytest.approx(1.0, abs=0.05) and st.n == 3000 and st.rejected == 1
    assert windowed_nis(white, window_s=10.0) == pytest.approx(1.0, abs=0.3)
    # the same innovations plus a slow 0.5 m error: NIS/dof hardly moves, the windowed NIS does
    biased = [_upd(u.t, u.innovation + 0.5 * np.array([math.sin(u.t / 30), math.cos(u.t / 30), 0.0]), S)
              for u in white[:-1]]
    assert nis_per_kind(biased)["gnss"].per_dof < 1.15
    assert windowed_nis(biased, window_s=10.0) > 3.0


def test_horizontal_nees_is_two_for_consistent_errors() -> None:
    rng = np.random.default_rng(4)
    n = 5000
    t = np.arange(n) * 0.1
    P = np.tile(np.diag([0.5, 2.0, 1.0]), (n, 1, 1))
    p_truth = np.column_stack([t, 2 * t, np.zeros(n)])
    p_est = p_truth + rng.standard_normal((n, 3)) * np.sqrt([0.5, 2.0, 1.0])
    ne = horizontal_nees(t, p_est, P, t, p_truth, mask=t > 1.0)
    assert np.isnan(ne[t <= 1.0]).all()
    assert np.nanmean(ne) == pytest.approx(2.0, abs=0.1)


@pytest.mark.slow
def test_fit_measurement_noise_moves_nis_per_dof_towards_one_on_training_runs() -> None:
    """Simulated robot, R of wheel speed and NHC 10x too large: the fit shrinks both and NIS/dof climbs
    from ~0.01-0.05 towards 1 round by round (the simulated wheel speed is nearly exact, so S is soon
    dominated by H P H^T: the fit stops when R has no leverage left)."""
    recs = [simulate(SimConfig(duration=60.0, seed=s, imu_ids=("RL",))) for s in (0, 1)]
    base = TrackerConfig(heading="truth", wminet=False, wheel_speed=True, nhc=True, wheel_speed_std=1.0,
                         nhc_std=(0.2, 0.2))
    fit = fit_measurement_noise(recs, base, whiteness_window_s=None, iterations=6)
    assert set(fit.fitted) == {"wheel_speed", "nhc"}  # the fixes report their std: GNSS is not fitted
    assert fit.config.wheel_speed_std < 0.1 and fit.config.nhc_std[0] < 0.05
    for kind in ("wheel_speed", "nhc"):
        tr = fit.nis_per_dof[kind]
        assert tr[0] < 0.1 and tr[-1] > 5 * tr[0], (kind, tr)
    assert fit.nis_per_dof["nhc"][-1] > 0.6
    with pytest.raises(ValueError, match="at least one"):
        fit_measurement_noise([], base)


@pytest.mark.slow
def test_fit_process_noise_grows_the_scale_noise_when_the_sensor_is_worse_than_declared() -> None:
    """Simulated IMUs with 15x the declared scale-factor / misalignment errors: the GNSS innovations of
    the declared profile are not white over 10 s; the fit scales the scale-factor variance up until
    they are (or closest), and never for a sensor as good as declared."""
    from dataclasses import replace as dc_replace

    from filters.tuning import fit_process_noise
    from recordings.sim_errors import dot_class

    worse = dc_replace(dot_class(), gyro_scale_sigma=0.03, accel_scale_sigma=0.03,
                       axis_misalignment_sigma=0.03)
    base = TrackerConfig(heading="truth", wminet=False)
    recs = [simulate(SimConfig(duration=60.0, seed=s, imu_ids=("RL",), imu_errors=worse)) for s in (0, 1)]
    cfg, factor, seen = fit_process_noise(recs, base, max_doublings=5)
    assert seen[0] > 1.5 and factor >= 4.0, (factor, seen)
    assert min(seen) < 0.6 * seen[0]
    assert cfg.noise.gyro_scale_sigma == pytest.approx(base.noise.gyro_scale_sigma * math.sqrt(factor))
    good = [simulate(SimConfig(duration=60.0, seed=s, imu_ids=("RL",))) for s in (0, 1)]
    _, factor_good, seen_good = fit_process_noise(good, base, max_doublings=5)
    assert factor_good <= 2.0, (factor_good, seen_good)
