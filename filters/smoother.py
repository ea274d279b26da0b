"""Rauch-Tung-Striebel backward pass: the smoothed states of a forward run (pure, no I/O).

The recursion (one loop, :func:`rts_backward`), for epochs k = N-2 .. 0, with the gain
``C_k = P_post_k Phi_k+1^T P_prior_k+1^-1``::

    s_k   = correct(k, s_k+1)                       # the smoothed mean (how depends on the state space)
    P_s_k = P_post_k + C_k (P_s_k+1 - P_prior_k+1) C_k^T

- Linear-Gaussian (:func:`rts_linear`): ``s_k = x_post_k + C_k (s_k+1 - x_prior_k+1)``; the reference
  that the tests hold against filterpy's ``KalmanFilter.rts_smoother``.
- The Tracker's error-state filter (:func:`smooth_epochs`, :func:`smooth_history`): the error state is
  zero after every closed-loop injection, so the smoothed error of epoch k about its posterior nominal is
  ``dx_k = C_k (x_prior_k+1 [-] s_k+1)`` with ``[-]`` the filter's own error map
  (:func:`filters.state.error_state`: attitude as ``Log(q_prior * conj(q_s))``), and the smoothed
  state ``s_k = inject(x_post_k, dx_k)`` (:func:`filters.state.inject`, the attitude correction
  composed with the nominal quaternion). The smoothed covariance is kept in the posterior's error
  coordinates (the attitude-reset Jacobian of ``dx_k``, second order, is not applied).

What is smoothed: the 15 core error states. Stochastic clones (relative WMINet windows, the odometry
heading interval) and parameters (the odometry rate bias) are marginalized out: the recorded P and
``Phi`` are their core blocks, which is exact at every epoch (clones do not enter the core's
propagation), but the backward pass then assumes that, given epoch k+1's state, epoch k is independent
of the measurements after k; a relative measurement that references a clone taken at or before k
breaks that within its window (the smoothed states inside a clone window are an approximation, whose
size the simulated NEES tests bound). A re-initialization (GNSS heading alignment, re-alignment) gives a
zero gain: the epochs before it are smoothed among themselves.
"""

from __future__ import annotations

import numba
import numpy as np

from filters.history import History, HistoryBuffer, record_epoch
from filters.measurements import ImuGeometry
from filters.small import NUMBA_OPTIONS, normalize_quat1, quat_mul1, quat_to_rotvec1, rotvec_to_quat1
from filters.smoother_store import CHUNK, NOM, SmootherEpochs, SmootherStore, row_nominal
from filters.state import N_ERR


def rts_gain(P_post: np.ndarray, Phi: np.ndarray, P_prior_next: np.ndarray) -> np.ndarray:
    """``C = P_post Phi^T P_prior_next^-1`` (solved, not inverted; ``P_prior_next`` symmetric)."""
    return np.linalg.solve(P_prior_next, Phi @ P_post).T


@numba.njit(**NUMBA_OPTIONS)
def _error_row(xh: np.ndarray, x: np.ndarray) -> np.ndarray:
    """:func:`filters.state.error_state` on nominal rows (p, v, q, b_a, b_g): the error of ``xh``
    relative to ``x`` (p, v estimate minus truth; psi = Log(q_hat conj(q)); biases truth minus estimate)."""
    d = np.empty(15)
    for i in range(6):
        d[i] = xh[i] - x[i]
    qc = np.empty(4)
    qc[0], qc[1], qc[2], qc[3] = x[6], -x[7], -x[8], -x[9]
    d[6:9] = quat_to_rotvec1(quat_mul1(xh[6:10], qc))
    for i in range(6):
        d[9 + i] = x[10 + i] - xh[10 + i]
    return d


@numba.njit(**NUMBA_OPTIONS)
def _inject_row(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """:func:`filters.state.inject` on a nominal row (further columns copied): p -= dp, v -= dv,
    q = Exp(-psi) q, b += db."""
    out = x.copy()
    for i in range(6):
        out[i] = x[i] - dx[i]
    out[6:10] = normalize_quat1(quat_mul1(rotvec_to_quat1(-dx[6:9]), x[6:10]))
    for i in range(6):
        out[10 + i] = x[10 + i] + dx[9 + i]
    return out


@numba.njit(**NUMBA_OPTIONS)
def _backward(x_post: np.ndarray, x_prior: np.ndarray, P_post: np.ndarray, P_prior: np.ndarray,
              C: np.ndarray, manifold: bool, x_s: np.ndarray, P_s: np.ndarray) -> None:
    """The recursion of the module doc into ``x_s`` / ``P_s`` (N, ...) (compiled; see rts_backward)."""
    N = x_post.shape[0]
    x_s[N - 1] = x_post[N - 1]
    Ps = P_post[N - 1].copy()
    P_s[N - 1] = Ps
    for k in range(N - 2, -1, -1):
        Ck = C[k]
        if manifold:
            x_s[k] = _inject_row(x_post[k], Ck @ _error_row(x_prior[k + 1], x_s[k + 1]))
        else:
            x_s[k] = x_post[k] + Ck @ (x_s[k + 1] - x_prior[k + 1])
        Ps = P_post[k] + Ck @ (Ps - P_prior[k + 1]) @ Ck.T
        Ps = 0.5 * (Ps + Ps.T)
        P_s[k] = Ps


def rts_backward(x_post: np.ndarray, x_prior: np.ndarray, P_post: np.ndarray, P_prior: np.ndarray,
                 C: np.ndarray, manifold: bool, P_dtype: type = np.float64) -> tuple[np.ndarray, np.ndarray]:
    """The backward recursion (module doc): smoothed means (N, m) and covariances (N, n, n).

    Row k of ``x_post`` / ``P_post``: epoch k after its updates, of ``x_prior`` / ``P_prior``: before
    them; ``C[k]`` links k to k+1. ``manifold``: the rows are nominal states (:func:`_error_row`,
    :func:`_inject_row`, extra columns carried), else plain vectors. ``P_dtype``: the smoothed covariances'
    storage (float32 bounds an hour-long run's memory; the recursion itself runs in float64).
    """
    x_post = np.ascontiguousarray(x_post, dtype=float)
    N = x_post.shape[0]
    x_s = np.empty_like(x_post)
    P_s = np.empty((N,) + tuple(np.shape(P_post)[1:]), dtype=P_dtype)
    if N:
        _backward(x_post, np.ascontiguousarray(x_prior, dtype=float),
                  np.ascontiguousarray(P_post, dtype=float), np.ascontiguousarray(P_prior, dtype=float),
                  np.ascontiguousarray(C, dtype=float), manifold, x_s, P_s)
    return x_s, P_s


def rts_linear(x_post: np.ndarray, P_post: np.ndarray, x_prior: np.ndarray, P_prior: np.ndarray,
               Phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RTS smoother of a linear-Gaussian filter: means ``x_post`` / ``x_prior`` (N, n) and covariances
    (N, n, n) after / before each epoch's update, ``Phi[k]`` (N, n, n) the transition from k-1 into k
    (``Phi[0]`` unused, filterpy's ``Fs`` convention). Returns the smoothed means and covariances."""
    P_post = np.asarray(P_post, dtype=float)
    C = np.zeros_like(P_post)
    for k in range(P_post.shape[0] - 1):
        C[k] = rts_gain(P_post[k], Phi[k + 1], P_prior[k + 1])
    return rts_backward(x_post, x_prior, P_post, P_prior, C, manifold=False)


def smooth_epochs(ep: SmootherEpochs) -> tuple[np.ndarray, np.ndarray]:
    """The error-state backward pass over recorded epochs (module doc): smoothed nominal rows (N, 17)
    (:func:`filters.smoother_store.row_nominal` reads one) and covariances (N, 15, 15) float32."""
    return rts_backward(ep.x_post, ep.x_prior, ep.P_post, ep.P_prior, ep.C, manifold=True,
                        P_dtype=np.float32)


def smooth_store(store: SmootherStore, window: int = CHUNK) -> tuple[np.ndarray, np.ndarray]:
    """:func:`smooth_epochs` over a whole store, ``window`` epochs at a time from the end (bounded
    memory: only a window is unpacked to float64). Each window carries one row more, its successor,
    whose posterior is replaced by the smoothed one already known: the recursion continues exactly
    (up to the float32 rounding of that one covariance)."""
    n = len(store)
    x_s, P_s = np.empty((n, NOM)), np.empty((n, N_ERR, N_ERR), np.float32)
    b = n
    while b > 0:
        a = max(0, b - window)
        if b == n:
            xs, Ps = smooth_epochs(store.epochs(a, b))
        else:
            ep = store.epochs(a, b + 1)
            ep.x_post[-1], ep.P_post[-1] = x_s[b], P_s[b]
            xs, Ps = smooth_epochs(ep)
            xs, Ps = xs[:-1], Ps[:-1]
        x_s[a:b], P_s[a:b] = xs, Ps
        b = a
    return x_s, P_s


def smooth_history(store: SmootherStore, filtered: History, geom: ImuGeometry) -> History:
    """The smoothed :class:`~filters.history.History` of a store (:func:`smooth_store`, then
    :func:`history_rows`)."""
    n = len(store)
    if n != len(filtered.t):
        raise ValueError(f"the smoother recorded {n} epochs, the history has {len(filtered.t)}")
    return history_rows(*smooth_store(store), filtered, geom)


def history_rows(x_s: np.ndarray, P_s: np.ndarray, filtered: History, geom: ImuGeometry) -> History:
    """The smoothed :class:`~filters.history.History` from smoothed rows ``x_s`` (N, 17) and covariances
    ``P_s`` (N, 15, 15) (the filtered one's epochs and fields, through
    :func:`filters.history.record_epoch`). Epochs marked ``aligning`` (heading unknown: positions from
    GNSS alone) are the filtered ones."""
    n = len(filtered.t)
    if len(x_s) != n:
        raise ValueError(f"{len(x_s)} smoothed rows for a history of {n} epochs")
    buf = HistoryBuffer(max(n, 1))
    for k in range(n):
        record_epoch(buf, float(filtered.t[k]), row_nominal(x_s[k]), P_s[k].astype(float),
                     float(x_s[k, 16]), geom)
    rows = buf.slice(0, n)
    al = np.asarray(filtered.aligning, dtype=bool)
    if al.any():
        for f in rows:
            rows[f][al] = getattr(filtered, f)[al]
    return History(**rows)
