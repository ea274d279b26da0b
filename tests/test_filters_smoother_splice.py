"""The splice of the hindsight second pass onto the first pass's smoother (filters.smoother_splice): exact
on a linear-Gaussian model (a first pass re-initialized mid-run, a second pass that was not), and
within a small fraction of sigma of the full second pass on simulated drives and WID trial 08."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from filters.smoother import rts_gain, rts_linear
from filters.smoother_splice import splice
from filters.smoother_store import SmootherEpochs


class _Rows:
    """Linear-Gaussian filter rows behind a SmootherStore's ``len`` / ``epochs(a, b)``."""

    def __init__(self, x_post, P_post, x_prior, P_prior, Phi, broken=()):
        self.x_post, self.P_post, self.x_prior, self.P_prior = x_post, P_post, x_prior, P_prior
        n = len(x_post)
        self.C = np.zeros_like(P_post)
        for k in range(n - 1):
            if k + 1 not in broken:
                self.C[k] = rts_gain(P_post[k], Phi[k + 1], P_prior[k + 1])

    def __len__(self):
        return len(self.x_post)

    def epochs(self, a=0, b=None):
        b = len(self) if b is None else b
        C = self.C[a:b].copy()
        C[-1] = 0.0
        return SmootherEpochs(self.x_post[a:b].copy(), self.x_prior[a:b].copy(), self.P_post[a:b].copy(),
                              self.P_prior[a:b].copy(), C)


def _kf(zs, Fs, Qs, H, R, x0, P0, reset_at=None, reset=None):
    """A Kalman filter over ``zs`` (None: no measurement); at ``reset_at`` the state is replaced by
    ``reset`` = (x, P) before the update (a re-initialization: no Kalman step)."""
    x, P = x0.copy(), P0.copy()
    out = [[], [], [], []]
    for k, z in enumerate(zs):
        if k:
            x, P = Fs[k] @ x, Fs[k] @ P @ Fs[k].T + Qs[k]
        if k == reset_at:
            x, P = reset[0].copy(), reset[1].copy()
        out[2].append(x.copy())
        out[3].append(P.copy())
        if z is not None:
            S = H @ P @ H.T + R
            K = np.linalg.solve(S, H @ P).T
            x = x + K @ (z - H @ x)
            P = (np.eye(len(x)) - K @ H) @ P @ (np.eye(len(x)) - K @ H).T + K @ R @ K.T
        out[0].append(x.copy())
        out[1].append(P.copy())
    return [np.array(a) for a in out]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_splice_is_exact_on_a_linear_gaussian_model(seed):
    """First pass A re-initialized at epoch 60 (mean and covariance replaced: the chain broken), second
    pass B a plain filter from a different prior: B's epochs to 60 spliced onto A's smoother equal B's
    full RTS smoother to 1e-9, although A and B differ at the junction by many sigma."""
    rng = np.random.default_rng(seed)
    n, j0 = 240, 60
    Fs, Qs, zs = [], [], []
    truth = np.zeros(4)
    H, R = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]]), np.eye(2) * 0.5
    for k in range(n):
        dt = 0.1 + 0.05 * rng.random()
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        Q = np.kron(np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]), np.eye(2)) * 0.2
        if k:
            truth = F @ truth + rng.multivariate_normal(np.zeros(4), Q)
        Fs.append(F)
        Qs.append(Q)
        zs.append(None if k % 7 == 3 else truth[:2] + rng.normal(0, np.sqrt(0.5), 2))
    Fs, Qs = np.array(Fs), np.array(Qs)
    x0, P0 = np.zeros(4), np.diag([10.0, 10.0, 1.0, 1.0])
    B = _kf(zs, Fs, Qs, H, R, x0, P0)
    reset = (np.array([3.0, 3.0, -1.0, 2.0]), np.diag([4.0, 4.0, 9.0, 9.0]))
    A = _kf(zs, Fs, Qs, H, R, x0, P0, reset_at=j0, reset=reset)
    xf_B, Pf_B = B[0], B[1]
    d = xf_B[j0] - A[0][j0]
    assert np.abs(d).max() > 1.0  # apart at the junction, in mean and covariance
    assert np.trace(A[1][j0]) > 2.0 * np.trace(Pf_B[j0])
    ref_x, ref_P = rts_linear(B[0], B[1], B[2], B[3], Fs)
    got_x, got_P = splice(_Rows(*A, Fs, broken={j0}), j0, _Rows(*B, Fs), j0, window=37, manifold=False,
                          P_dtype=np.float64)
    np.testing.assert_allclose(got_x, ref_x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got_P, ref_P, rtol=0, atol=1e-9)
    assert np.abs(got_x - xf_B).max() > 0.05  # and it is a smoother (moved the estimates)


def _spliced_and_full(rec, cfg, tol=None):
    from filters.smoother_align import SPLICE_TOL, FirstPass, hindsight_inputs, smooth_hindsight
    from filters.tracker import Tracker

    A = Tracker(rec, cfg).run()
    inp = hindsight_inputs(A)
    res = smooth_hindsight(inp, Tracker, FirstPass(A.smoother_store, A.history),
                           tol=SPLICE_TOL if tol is None else tol)
    return A, inp, res, smooth_hindsight(inp, Tracker)


def _deviation_in_sigma(h, ref):
    """Per epoch, the horizontal position difference over the full pass's smallest horizontal sigma."""
    np.testing.assert_array_equal(h.t, ref.t)
    dp = np.linalg.norm(h.p_n[:, :2] - ref.p_n[:, :2], axis=1)
    return dp / np.sqrt(np.linalg.eigvalsh(ref.P_pp[:, :2, :2])[:, 0])


#: What the tests allow between the spliced and the full second pass [smoothed sigmas]: the splice runs
#: only when its predicted error (filters.smoother_align.splice_error, dtheta * d) is <= SPLICE_TOL =
#: 0.1; the constant in front of that first-order estimate is O(1) (measured 0.5-3 on simulated drives
#: and WID trials without parameters), so three times the tolerance.
DEVIATION_SIGMA = 0.3


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_splice_matches_the_full_second_pass_on_simulated_drives(seed):
    """Wheel speed + NHC, two wheel IMUs, heading from GNSS, no augmented parameter: the second pass runs
    to just past the alignment, and the spliced track is within DEVIATION_SIGMA of the full second
    pass's at every epoch (same epochs), its covariance within a few per cent."""
    from test_filters_smoother import _sim

    rec, cfg = _sim(seed, 90.0, ("RL", "RR"), heading="gnss", wheel_speed=True, nhc=True, store_smoother=True,
                    wheel_scale_std=0.0, odometry_yaw=False)
    A, inp, res, full = _spliced_and_full(rec, cfg)
    assert res.spliced_at is not None and res.event is None
    assert res.t_second < res.spliced_at + 1.5 < inp.t_end - 30.0  # the second pass stopped early
    r = _deviation_in_sigma(res.history, full.history)
    assert r.max() < DEVIATION_SIGMA, r.max()
    rel = np.abs(res.history.P_pp - full.history.P_pp).max() / np.abs(full.history.P_pp).max()
    assert rel < 0.05, rel
    assert not res.history.aligning.any()


def test_passes_too_far_apart_get_the_full_second_pass():
    """A splice tolerance of 0: the full second pass (the same track as without the first pass), and the
    first pass's Tracker says so in its events."""
    from test_filters_smoother import _sim

    from filters.tracker import Tracker

    rec, cfg = _sim(1, 45.0, ("RL", "RR"), heading="gnss", wheel_speed=True, nhc=True, store_smoother=True,
                    odometry_yaw=False)
    _, _, res, full = _spliced_and_full(rec, cfg, tol=0.0)
    assert res.spliced_at is None and "agree within 0 sigma" in res.event.text and res.event.level == "WARN"
    np.testing.assert_array_equal(res.history.p_n, full.history.p_n)
    trk = Tracker(rec, cfg).run()
    n = len(trk.events)
    import filters.smoother_align as sa

    old, sa.SPLICE_TOL = sa.SPLICE_TOL, 0.0
    try:
        trk.smoothed_history()
    finally:
        sa.SPLICE_TOL = old
    assert len(trk.events) == n + 1 and trk.events[-1].text.startswith("smoother: full second pass")


@pytest.mark.slow
@pytest.mark.wid
@pytest.mark.parametrize("parameters", [False, True])
def test_splice_matches_the_full_second_pass_on_wid_trial08(wid_root, parameters):
    """WID trial 08, EKF + NHC + wheel speed (degraded GNSS, seed 0), without and with the augmented
    parameters (wheel scale, odometry yaw bias; the default): spliced within DEVIATION_SIGMA of the full
    second pass at every epoch. With the parameters the junction comes later: the alignment reset drops
    them in the first pass, and the two passes' estimates of them agree only tens of seconds later."""
    from filters.tracker import TrackerConfig
    from recordings.gnss_model import GNSS_DEGRADED_WID
    from recordings.wid import degrade_gnss, load_wid_trial

    rec = degrade_gnss(load_wid_trial(wid_root / "trial08", include_radial=False), GNSS_DEGRADED_WID, seed=0)
    cfg = TrackerConfig(imu_id="RL", heading="gnss", wminet=False, gravity=9.7955, wheel_speed=True, nhc=True,
                        store_smoother=True)
    if not parameters:
        cfg = dataclasses.replace(cfg, wheel_scale_std=0.0, odometry_yaw=False)
    A, inp, res, full = _spliced_and_full(rec, cfg)
    t_al = A.heading.t_aligned
    assert res.spliced_at is not None and res.t_second < inp.t_end - 10.0
    assert (res.spliced_at > t_al + 20.0) if parameters else (res.spliced_at < t_al + 2.0)
    r = _deviation_in_sigma(res.history, full.history)
    assert r.max() < DEVIATION_SIGMA, r.max()


def test_the_store_records_the_parameter_marginals():
    """SmootherStore.mark with the filter: the PARAMETER_KEYS marginals and the epoch time per epoch (NaN
    when absent), the keys those of the modules that add them, and a restore forgets the rows after the
    snapshot."""
    from types import SimpleNamespace

    from filters.odometry import BIAS_KEY
    from filters.smoother_store import PARAMETER_KEYS, SmootherStore
    from filters.state import NominalState
    from filters.wheel_scale import SCALE_KEY

    assert PARAMETER_KEYS == (SCALE_KEY, BIAS_KEY)
    x = NominalState(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3))
    P = np.eye(16) * 0.5
    P[15, 15] = 4e-4

    def ekf(held):
        clones = [SimpleNamespace(key=SCALE_KEY, value=np.array([0.01]))] if held else []

        def clone_index(key):
            for c in clones:
                if c.key == key:
                    return 15, c
            raise KeyError(key)

        return SimpleNamespace(clones=clones, clone_index=clone_index, kf=SimpleNamespace(P=P), t=2.0)

    st = SmootherStore()
    st.mark(x, P, 0.0, ekf(False))
    snap = st.snapshot()
    st.mark(x, P, 0.0, ekf(True))
    par = st.parameters()
    assert np.isnan(par[0]).all() and par[1, 0].tolist() == [0.01, 4e-4] and np.isnan(par[1, 1]).all()
    assert st.times().tolist() == [2.0, 2.0]
    st.restore(snap)
    st.mark(x, P, 0.0, None)
    assert np.isnan(st.parameters()[1]).all() and np.isnan(st.times()[1])
