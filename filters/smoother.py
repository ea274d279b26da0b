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

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from filters.history import History, HistoryBuffer, record_epoch
from filters.measurements import ImuGeometry
from filters.smoother_store import SmootherEpochs, row_nominal
from filters.state import NominalState, error_state, inject


def rts_gain(P_post: np.ndarray, Phi: np.ndarray, P_prior_next: np.ndarray) -> np.ndarray:
    """``C = P_post Phi^T P_prior_next^-1`` (solved, not inverted; ``P_prior_next`` symmetric)."""
    return np.linalg.solve(P_prior_next, Phi @ P_post).T


def rts_backward(P_post: np.ndarray, P_prior: np.ndarray, C: np.ndarray, s_last: Any,
                 correct: Callable[[int, Any], Any]) -> Iterator[tuple[int, Any, np.ndarray]]:
    """The backward recursion (module doc) as a generator of ``(k, s_k, P_s_k)``, k = N-1 down to 0.

    ``P_post`` / ``P_prior`` (N, n, n): epoch k after / before its updates; ``C`` (N, n, n): ``C[k]``
    links k to k+1; ``s_last``: the smoothed (= filtered) mean of the last epoch; ``correct(k, s_next)``
    gives ``s_k``. Yields one epoch at a time so a caller keeps only what it needs of ``P_s``.
    """
    N = P_post.shape[0]
    if N == 0:
        return
    s, Ps = s_last, np.array(P_post[-1], dtype=float)
    yield N - 1, s, Ps
    for k in range(N - 2, -1, -1):
        Ck = C[k]
        s = correct(k, s)
        Ps = P_post[k] + Ck @ (Ps - P_prior[k + 1]) @ Ck.T
        Ps = 0.5 * (Ps + Ps.T)
        yield k, s, Ps


def rts_linear(x_post: np.ndarray, P_post: np.ndarray, x_prior: np.ndarray, P_prior: np.ndarray,
               Phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RTS smoother of a linear-Gaussian filter: means ``x_post`` / ``x_prior`` (N, n) and covariances
    (N, n, n) after / before each epoch's update, ``Phi[k]`` (N, n, n) the transition from k-1 into k
    (``Phi[0]`` unused, filterpy's ``Fs`` convention). Returns the smoothed means and covariances."""
    x_post = np.asarray(x_post, dtype=float)
    N = x_post.shape[0]
    C = np.zeros_like(np.asarray(P_post, dtype=float))
    for k in range(N - 1):
        C[k] = rts_gain(P_post[k], Phi[k + 1], P_prior[k + 1])
    xs, Ps = np.empty_like(x_post), np.empty_like(C)

    def correct(k: int, s_next: np.ndarray) -> np.ndarray:
        return x_post[k] + C[k] @ (s_next - x_prior[k + 1])

    for k, s, P in rts_backward(np.asarray(P_post, float), np.asarray(P_prior, float), C, x_post[-1],
                                correct):
        xs[k], Ps[k] = s, P
    return xs, Ps


def smooth_epochs(ep: SmootherEpochs) -> Iterator[tuple[int, NominalState, np.ndarray]]:
    """The error-state backward pass over recorded epochs (module doc): ``(k, x_s_k, P_s_k)`` from the
    last epoch down to the first."""
    if len(ep) == 0:
        return iter(())

    def correct(k: int, s_next: NominalState) -> NominalState:
        Ck = ep.C[k]
        x_post = row_nominal(ep.x_post[k])
        if not Ck.any():  # chain broken (or nothing after): the filtered state
            return x_post
        dx = Ck @ error_state(row_nominal(ep.x_prior[k + 1]), s_next)
        return inject(x_post, dx)

    return rts_backward(ep.P_post, ep.P_prior, ep.C, row_nominal(ep.x_post[-1]), correct)


def smooth_history(ep: SmootherEpochs, filtered: History, geom: ImuGeometry) -> History:
    """The smoothed :class:`~filters.history.History` (the filtered one's epochs and fields, from the
    smoothed states and covariances through :func:`filters.history.record_epoch`). Epochs marked
    ``aligning`` (heading unknown: positions from GNSS alone) are the filtered ones."""
    n = len(ep)
    if n != len(filtered.t):
        raise ValueError(f"the smoother recorded {n} epochs, the history has {len(filtered.t)}")
    buf = HistoryBuffer(max(n, 1))
    for k, x, P in smooth_epochs(ep):  # reverse order: flipped below
        record_epoch(buf, float(filtered.t[k]), x, P, float(ep.x_post[k, 16]), geom)
    rows = {f: v[::-1].copy() for f, v in buf.slice(0, n).items()}
    al = np.asarray(filtered.aligning, dtype=bool)
    if al.any():
        for f in rows:
            rows[f][al] = getattr(filtered, f)[al]
    return History(**rows)
