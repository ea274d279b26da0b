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
