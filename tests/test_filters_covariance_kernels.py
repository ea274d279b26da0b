"""The compiled covariance steps (filters.covariance_kernels) agree with filterpy's KalmanFilter, per call and
over whole Tracker runs (``ESEKF.filterpy_steps``: filterpy's predict / update, the reference)."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from filters.covariance_kernels import (
    closed_loop_update,
    closed_loop_update_rows,
    innovation_covariance,
    joseph_update,
    predict_augmented,
)
from filters.esekf import ESEKF
from filters.tracker import Tracker, TrackerConfig
from recordings.simulate import SimConfig, simulate


def _spd(rng: np.random.Generator, d: int) -> np.ndarray:
    A = rng.normal(size=(d, d))
    return A @ A.T + 0.1 * np.eye(d)


@pytest.mark.parametrize(("d", "m", "c"), [(15, 1, 15), (15, 5, 15), (17, 2, 15), (17, 3, 17), (21, 6, 21)])
def test_joseph_update_matches_filterpy(d: int, m: int, c: int) -> None:
    rng = np.random.default_rng(d * 10 + m)
    for _ in range(20):
        P = _spd(rng, d)
        H = rng.normal(size=(m, c))
        R = _spd(rng, m)
        y = rng.normal(size=m)
        kf = KalmanFilter(dim_x=d, dim_z=m)
        kf.P = P.copy()
        H_full = np.zeros((m, d))
        H_full[:, :c] = H
        kf.update(y.reshape(m, 1), R=R, H=H_full)
        dx, P_new = joseph_update(P, H, R, y)
        np.testing.assert_allclose(dx, kf.x[:, 0], rtol=0, atol=1e-12 * np.abs(kf.x).max())
        np.testing.assert_allclose(P_new, kf.P, rtol=0, atol=1e-12 * np.abs(kf.P).max())
        S, finite = innovation_covariance(P, H, R, y)
        assert finite
        np.testing.assert_allclose(S, H_full @ P @ H_full.T + R, rtol=1e-12)


def test_innovation_covariance_flags_non_finite() -> None:
    P, H, R, y = np.eye(15), np.ones((2, 15)), np.eye(2), np.array([1.0, np.nan])
    S, finite = innovation_covariance(P, H, R, y)
    assert not finite and np.all(np.isnan(S))
    assert not innovation_covariance(P, H, np.full((2, 2), np.inf), np.ones(2))[1]


@pytest.mark.parametrize("d", [15, 16, 20])
def test_predict_augmented_matches_filterpy(d: int) -> None:
    rng = np.random.default_rng(d)
    P = _spd(rng, d)
    Phi = np.eye(15) + 0.1 * rng.normal(size=(15, 15))
    Q = np.diag(rng.uniform(0.0, 1.0, 15))
    Phi_a, Q_a = np.eye(d), np.zeros((d, d))
    Phi_a[:15, :15], Q_a[:15, :15] = Phi, Q
    kf = KalmanFilter(dim_x=d, dim_z=1)
    kf.P = P.copy()
    kf.predict(F=Phi_a, Q=Q_a)
    np.testing.assert_allclose(predict_augmented(P, Phi, Q), kf.P, rtol=0, atol=1e-13 * np.abs(kf.P).max())


def test_update_rows_is_the_update_of_the_kept_rows() -> None:
    rng = np.random.default_rng(3)
    P = _spd(rng, 17)
    H, R_diag, y = rng.normal(size=(5, 15)), rng.uniform(0.5, 2.0, 5), 0.01 * rng.normal(size=5)
    keep = np.array([True, False, True, True, False])
    x = (rng.normal(size=3), rng.normal(size=3), np.array([0.6, 0.0, 0.8, 0.0]), rng.normal(size=3),
         rng.normal(size=3))
    a = closed_loop_update_rows(P, H, R_diag, y, keep, *x)
    b = closed_loop_update(P, H[keep], np.diag(R_diag[keep]), y[keep], *x)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[2] == b[2] == 0


def _runs(rec, cfg, fixes):
    """The same Tracker run through the compiled kernels and through filterpy (the reference)."""
    out = []
    for ref in (False, True):
        ESEKF.filterpy_steps = ref
        try:
            out.append(Tracker(rec, cfg, fixes).run())
        finally:
            ESEKF.filterpy_steps = False
    return out


def _assert_same_run(a: Tracker, b: Tracker, rel: float = 1e-9) -> None:
    """States and covariances equal to ``rel`` (relative to each quantity's largest magnitude), same
    decisions (counts, events)."""
    assert a.counts() == b.counts()
    assert [e.text for e in a.events] == [e.text for e in b.events]
    assert a.ekf is not None and b.ekf is not None
    for name in ("p_n", "v_n", "q_nb", "b_a", "b_g"):
        u, v = getattr(a.ekf.x, name), getattr(b.ekf.x, name)
        assert np.abs(u - v).max() <= rel * max(np.abs(v).max(), 1e-300), name
    assert np.abs(a.ekf.kf.P - b.ekf.kf.P).max() <= rel * np.abs(b.ekf.kf.P).max()
    ha, hb = a.history, b.history
    for name in ("p_n", "P_pp", "v_n", "q_nb", "b_a", "b_g", "P_diag", "p_imu"):
        u, v = getattr(ha, name), getattr(hb, name)
        assert u.shape == v.shape
        scale = np.maximum(np.abs(v).max(axis=0), 1e-300)  # per component over the run
        assert (np.abs(u - v) / scale).max() <= rel, name
    nis_a = np.array([u.nis for u in a.updates])
    nis_b = np.array([u.nis for u in b.updates])
    # NIS ~ 1 is compared against gates of a few units: relative to 1 (a near-zero innovation z - h carries
    # the states' round-off relative to z, not to itself)
    np.testing.assert_allclose(nis_a, nis_b, rtol=rel, atol=rel)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["absolute", "relative"])
def test_compiled_run_matches_filterpy_run_simulated(mode: str) -> None:
    """Every update on (GNSS, WMINet, the wheel epoch with all wheels, NHC) on a simulated recording; the
    relative mode adds and drops a clone every window (state dimension 15 <-> 17)."""
    from app.evaluate import truth_displacements

    rec = simulate(SimConfig(duration=90.0, seed=11, imu_ids=("FL", "FR", "RL", "RR")))
    fixes = truth_displacements(rec, "RL", dt=0.2, sigma=0.05)
    cfg = TrackerConfig(heading="truth", wminet=True, wminet_mode=mode, wheel_speed=True, nhc=True)
    a, b = _runs(rec, cfg, fixes)
    assert sum(a.counts()["accepted"].values()) > 3000
    _assert_same_run(a, b)


@pytest.mark.slow
@pytest.mark.wid
def test_compiled_run_matches_filterpy_run_wid_trial08(wid_root) -> None:
    """WID trial08 with degraded GNSS, heading from the GNSS alignment, wheel speed of every wheel + NHC
    (the golden test's WID case)."""
    from recordings.gnss_model import GNSS_DEGRADED_WID
    from recordings.wid import degrade_gnss, load_wid_trial

    rec = degrade_gnss(load_wid_trial(wid_root / "trial08", include_radial=False), GNSS_DEGRADED_WID, seed=0)
    cfg = TrackerConfig(imu_id="RL", heading="gnss", wminet=False, gravity=9.7955, wheel_speed=True, nhc=True)
    a, b = _runs(rec, cfg, None)
    _assert_same_run(a, b)
