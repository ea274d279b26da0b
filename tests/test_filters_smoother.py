"""The RTS smoother: filterpy's smoother on a linear-Gaussian model, the error-state pass on simulated
drives (NEES inside the Monte Carlo band, smoothed error <= filtered), the recording being opt-in and
transparent, snapshots, clones."""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from filters.consistency import horizontal_nees
from filters.metrics import interp_positions, mean_chi2_bounds, prmse
from filters.smoother import rts_linear
from filters.smoother_store import SmootherStore, pack_sym, unpack_sym
from filters.tracker import Tracker
from recordings.simulate import SimConfig, simulate_with_truth

_SPEC = importlib.util.spec_from_file_location(
    "filter_consistency", Path(__file__).resolve().parents[1] / "scripts" / "filter_consistency.py")
mc = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(mc)  # type: ignore[union-attr]


def _linear_run(seed: int, n: int = 200):
    """A 2D constant-velocity filterpy KalmanFilter over noisy positions, a time-varying F (dt jitter)."""
    rng = np.random.default_rng(seed)
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x = np.zeros((4, 1))
    kf.P = np.diag([10.0, 10.0, 1.0, 1.0])
    kf.H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    kf.R = np.eye(2) * 0.5
    xs, Ps, xp, Pp, Fs, Qs = [], [], [], [], [], []
    truth = np.zeros(4)
    for k in range(n):
        dt = 0.1 + 0.05 * rng.random()
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        q = 0.2
        Q = np.kron(np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]), np.eye(2)) * q  # [x, y, vx, vy]
        if k:
            truth = F @ truth + rng.multivariate_normal(np.zeros(4), Q)
            kf.predict(F=F, Q=Q)
        xp.append(kf.x[:, 0].copy())
        Pp.append(kf.P.copy())
        z = truth[:2] + rng.normal(0, np.sqrt(0.5), 2)
        if k % 7 != 3:  # some epochs without a measurement
            kf.update(z.reshape(2, 1))
        xs.append(kf.x[:, 0].copy())
        Ps.append(kf.P.copy())
        Fs.append(F)
        Qs.append(Q)
    return kf, *(np.array(a) for a in (xs, Ps, xp, Pp, Fs, Qs))


@pytest.mark.parametrize("seed", [0, 1])
def test_linear_smoother_equals_filterpy_rts(seed):
    kf, xs, Ps, xp, Pp, Fs, Qs = _linear_run(seed)
    x_ref, P_ref, _, _ = kf.rts_smoother(xs.copy(), Ps.copy(), Fs=Fs, Qs=Qs)
    x_s, P_s = rts_linear(xs, Ps, xp, Pp, Fs)
    np.testing.assert_allclose(x_s, x_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(P_s, P_ref, rtol=0, atol=1e-9)
    assert np.abs(x_s - xs).max() > 0.05  # the smoother moved the estimates
    tr_s, tr_f = np.trace(P_s, axis1=1, axis2=2), np.trace(Ps, axis1=1, axis2=2)
    assert np.all(tr_s <= tr_f + 1e-12) and np.all(tr_s[:-10] < tr_f[:-10])


def test_packed_symmetric_round_trip():
    A = np.random.default_rng(3).normal(size=(15, 15))
    S = A @ A.T
    np.testing.assert_array_equal(unpack_sym(pack_sym(S)), S)


def _sim(seed: int, duration: float = 40.0, imu_ids: tuple[str, ...] = ("RL",), **cfg_kw):
    model = mc.matched_imu_model()
    rec, _ = simulate_with_truth(SimConfig(duration=duration, seed=seed, imu_ids=imu_ids, imu_errors=model))
    cfg = dataclasses.replace(mc.matched_config(model, tuple(rec.gnss.std_n[0])), **cfg_kw)
    return rec, cfg


def _scores(rec, h, t_min: float):
    k = h.t >= t_min
    pt = interp_positions(rec.truth.t, rec.truth.p_n, h.t[k])
    nees = horizontal_nees(h.t[k], h.p_n[k], h.P_pp[k], rec.truth.t, rec.truth.p_n)
    return prmse(pt, h.p_n[k]), nees


def test_recording_is_opt_in_and_does_not_change_the_filter():
    rec, cfg = _sim(0, 20.0)
    plain = Tracker(rec, cfg).run()
    rec_on = Tracker(rec, dataclasses.replace(cfg, store_smoother=True)).run()
    assert plain.smoother_store is None
    with pytest.raises(ValueError, match="store_smoother"):
        plain.smoothed_history()
    for f in ("t", "p_n", "P_pp", "q_nb", "P_diag"):
        np.testing.assert_array_equal(getattr(plain.history, f), getattr(rec_on.history, f))
    assert len(rec_on.smoother_store) == len(rec_on.history.t)


def test_smoothing_after_restore_equals_a_straight_run():
    rec, cfg = _sim(1, 20.0, store_smoother=True)
    straight = Tracker(rec, cfg).run().smoothed_history()
    trk = Tracker(rec, cfg)
    trk.advance_to(rec.t_start + 8.0)
    snap = trk.snapshot()
    trk.advance_to(rec.t_start + 15.0)
    trk.restore(snap)
    trk.run()
    again = trk.smoothed_history()
    np.testing.assert_allclose(again.p_n, straight.p_n, atol=1e-9)
    np.testing.assert_allclose(again.P_pp, straight.P_pp, atol=1e-12)


def test_a_frozen_store_is_untouched_by_later_epochs(monkeypatch):
    """SmootherStore.frozen (wekf serve's "smooth so far" snapshot), across chunk boundaries (small
    chunks): smoothing the frozen view after the run went on equals a run stopped at the freeze."""
    from filters import smoother_store
    from filters.smoother import smooth_history

    monkeypatch.setattr(smoother_store, "CHUNK", 16)
    rec, cfg = _sim(2, 20.0, store_smoother=True)
    trk = Tracker(rec, cfg)
    trk.advance_to(rec.t_start + 9.0)
    frozen, hist = trk.smoother_store.frozen(), trk.history
    assert len(frozen) == len(hist.t) > 2 * 16 and len(frozen._nom) > 2
    stopped = trk.smoothed_history()
    trk.advance_to(rec.t_start + 16.0)
    assert len(trk.smoother_store) > len(frozen)
    again = smooth_history(frozen, hist, trk.geom)
    np.testing.assert_array_equal(again.p_n, stopped.p_n)
    np.testing.assert_array_equal(again.P_pp, stopped.P_pp)
    assert np.abs(trk.smoothed_history().p_n[:len(hist.t)] - stopped.p_n).max() > 1e-6  # it did move on


@pytest.mark.slow
def test_smoothed_nees_in_band_and_error_below_filtered_over_20_seeds():
    """20 seeds x 40 s, GNSS-only, filter matched to the simulator: the Monte Carlo mean of the smoothed
    horizontal NEES (time-averaged over epochs after 5 s) inside the 95 % interval of a mean of 20
    2-dof chi-square values; the smoothed PRMSE below the filtered one on every seed."""
    n, t_min = 20, 5.0
    nees_s, worse = [], []
    for seed in range(n):
        rec, cfg = _sim(seed, store_smoother=True)
        trk = Tracker(rec, cfg).run()
        e_f, _ = _scores(rec, trk.history, t_min)
        e_s, ns = _scores(rec, trk.smoothed_history(), t_min)
        nees_s.append(ns)
        if not e_s <= e_f:
            worse.append((seed, e_f, e_s))
    k = min(len(x) for x in nees_s)
    mean = float(np.nanmean(np.mean([x[:k] for x in nees_s], axis=0)))
    lo, hi = mean_chi2_bounds(2, n)
    assert lo < mean < hi, (lo, mean, hi)
    assert not worse, worse


def test_wheel_aided_run_with_odometry_clone_smooths():
    """Wheel speed + NHC + the odometry heading clone and its bias parameter (state dim > 15 between
    epochs): the core is smoothed (clones marginalized), finite, and no worse than the filter."""
    rec, cfg = _sim(2, 30.0, ("RL", "RR"), wheel_speed=True, nhc=True, odometry_yaw=True,
                    odometry_yaw_imus=("RL", "RR"), store_smoother=True)
    trk = Tracker(rec, cfg).run()
    assert trk.ekf is not None and trk.ekf.dim > 15  # the clone / parameter are in the filter
    hs = trk.smoothed_history()
    assert np.all(np.isfinite(hs.p_n)) and np.all(np.isfinite(hs.P_pp))
    e_f, _ = _scores(rec, trk.history, 5.0)
    e_s, _ = _scores(rec, hs, 5.0)
    assert e_s <= e_f


def test_store_memory_per_epoch():
    st = SmootherStore()
    assert st.nbytes == 0
    rec, cfg = _sim(0, 10.0, store_smoother=True)
    trk = Tracker(rec, cfg).run()
    st = trk.smoother_store
    # one chunk allocated: 2 x 17 float64 + 2 x 120 float32 + 225 float32 per epoch, and the parameters'
    # mean and variance (2 keys x 2 float64), the epoch time
    assert st.nbytes == 4096 * (2 * 17 * 8 + 2 * 120 * 4 + 225 * 4 + 2 * 2 * 8 + 8)


def test_compiled_error_and_injection_match_the_state_conventions():
    """The compiled row maps of the backward pass are filters.state's error_state / inject."""
    from filterfactory import rand_state

    from filters.small import quat_to_rotvec1
    from filters.smoother import _error_row, _inject_row
    from filters.smoother_store import nominal_row, row_nominal
    from filters.state import error_state, inject
    from recordings.conventions import quat_to_rotvec

    rng = np.random.default_rng(5)
    for _ in range(20):
        a, b = rand_state(rng), rand_state(rng)
        q = rng.normal(size=4)
        np.testing.assert_allclose(quat_to_rotvec1(q), quat_to_rotvec(q), atol=1e-12)
        np.testing.assert_allclose(_error_row(nominal_row(a), nominal_row(b)), error_state(a, b), atol=1e-12)
        dx = rng.normal(scale=0.1, size=15)
        got = row_nominal(_inject_row(nominal_row(a, 0.5), dx))
        ref = inject(a, dx)
        for f in ("p_n", "v_n", "q_nb", "b_a", "b_g"):
            np.testing.assert_allclose(getattr(got, f), getattr(ref, f), atol=1e-12)


def test_float32_storage_matches_float64(monkeypatch):
    """The float32 store (packed covariances, gains computed in float64 before rounding) smooths to
    within a micrometre and 1e-4 relative covariance of a float64 store."""
    import filters.smoother_store as ss

    rec, cfg = _sim(3, 30.0, ("RL", "RR"), wheel_speed=True, nhc=True, store_smoother=True)
    a = Tracker(rec, cfg).run().smoothed_history()
    monkeypatch.setattr(ss, "STORE_DTYPE", np.float64)
    b = Tracker(rec, cfg).run().smoothed_history()
    assert np.abs(a.p_n - b.p_n).max() < 1e-6
    assert np.abs(a.P_pp - b.P_pp).max() < 1e-4 * np.abs(b.P_pp).max()


def _span_rms(rec, h, a: float, b: float) -> float:
    k = (h.t >= a) & (h.t < b)
    return prmse(interp_positions(rec.truth.t, rec.truth.p_n, h.t[k]), h.p_n[k])


def test_first_pass_alone_keeps_the_aligning_rows():
    """heading='gnss', the first pass alone (``through_alignment=False``): while aligning the history
    skips the wheel epochs and the alignment re-initializes the filter; the aligning rows are the
    filtered ones, the rest is smoothed, everything finite."""
    rec, cfg = _sim(4, 60.0, ("RL", "RR"), heading="gnss", wheel_speed=True, nhc=True, store_smoother=True)
    trk = Tracker(rec, cfg).run()
    h, hs = trk.history, trk.smoothed_history(through_alignment=False)
    al = h.aligning
    assert al.any() and (~al).sum() > 50
    assert np.all(np.isfinite(hs.P_pp)) and np.all(np.isfinite(hs.p_n))
    np.testing.assert_array_equal(hs.p_n[al], h.p_n[al])
    e_f, _ = _scores(rec, h, 0.0)
    e_s, _ = _scores(rec, hs, 0.0)
    assert e_s < e_f


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_smoothing_through_the_alignment_beats_the_filter_on_the_aligning_span(seed):
    """heading='gnss' (wheel speed + NHC, two wheel IMUs, 60 s): the hindsight second pass
    (filters.smoother_align) smooths the aligning span too. Its smoothed RMS there is below the
    filtered one (GNSS-only / rigid-fit positions) by more than a third, and the whole run's below both
    the filtered one and the first pass's own smoother; the causal history is untouched; the smoothed
    NEES stays finite and sane (< 5: an overconfident double count of the fit would push it up)."""
    rec, cfg = _sim(seed, 60.0, ("RL", "RR"), heading="gnss", wheel_speed=True, nhc=True, store_smoother=True)
    trk = Tracker(rec, cfg).run()
    plain = Tracker(rec, dataclasses.replace(cfg, store_smoother=False)).run()
    h = trk.history
    np.testing.assert_array_equal(h.p_n, plain.history.p_n)
    fit = trk.heading.s.first
    assert fit is not None and trk.heading.t_aligned == fit.t
    hs, old = trk.smoothed_history(), trk.smoothed_history(through_alignment=False)
    np.testing.assert_array_equal(trk.history.p_n, plain.history.p_n)  # smoothing left the filter alone
    assert not hs.aligning.any() and hs.t[0] <= h.t[0]
    span_f, span_s = _span_rms(rec, h, h.t[0], fit.t), _span_rms(rec, hs, h.t[0], fit.t)
    assert span_s < 0.67 * span_f, (span_f, span_s)
    all_f, all_old, all_s = (_span_rms(rec, x, h.t[0], np.inf) for x in (h, old, hs))
    assert all_s < all_old < all_f, (all_f, all_old, all_s)
    _, nees = _scores(rec, hs, 5.0)
    assert 0.3 < float(np.nanmean(nees)) < 5.0


def test_hindsight_config_and_switch_replay():
    """The second pass's configuration (heading given from the fit, a wide prior), and a switch change
    of the first pass is replayed at its time: the second pass sees the same outage."""
    from filters.smoother_align import hindsight_inputs, second_pass

    rec, cfg = _sim(5, 50.0, ("RL", "RR"), heading="gnss", wheel_speed=True, nhc=True, store_smoother=True)
    trk = Tracker(rec, cfg)
    trk.advance_to(rec.t_start + 42.0)
    trk.set_switch("gnss", False)
    trk.advance_to(rec.t_start + 46.0)
    trk.set_switch("gnss", True)
    trk.advance_to(rec.t_start + 48.0)
    assert [c[1:] for c in trk.switch_changes] == [("gnss", False), ("gnss", True)]
    inp = hindsight_inputs(trk)
    assert inp is not None and inp.t_end == pytest.approx(rec.t_start + 48.0)
    c2 = inp.config
    assert c2.heading == "given" and c2.store_smoother and c2.initial_yaw == pytest.approx(
        float(np.arctan2(np.sin(inp.alignment.delta), np.cos(inp.alignment.delta))))
    sig = inp.alignment.sigma
    assert c2.init.yaw_std == max(cfg.align_timeout_max_sigma_rad, sig) > 5 * sig
    two = second_pass(inp, Tracker)
    assert two.t == trk.t and two.switch_changes == trk.switch_changes
    t_gnss = [u.t for u in two.updates if u.kind == "gnss"]
    gap = [t for t in t_gnss if rec.t_start + 42.0 < t < rec.t_start + 46.0]
    assert not gap and len(t_gnss) > 150
    assert hindsight_inputs(Tracker(rec, dataclasses.replace(cfg, heading="truth")).run()) is None


def test_windowed_backward_pass_equals_one_window():
    """smooth_store walks a long run a window at a time; windows of 37 epochs give the one-window result
    (up to the float32 rounding of the carried covariance)."""
    from filters.smoother import smooth_store

    rec, cfg = _sim(5, 30.0, ("RL", "RR"), wheel_speed=True, nhc=True, store_smoother=True)
    st = Tracker(rec, cfg).run().smoother_store
    x1, P1 = smooth_store(st, window=len(st))
    x2, P2 = smooth_store(st, window=37)
    assert len(st) > 5 * 37
    np.testing.assert_allclose(x2, x1, atol=1e-6)
    np.testing.assert_allclose(P2, P1, atol=1e-6 * np.abs(P1).max())
