"""Splicing two forward passes into one smoother: the hindsight second pass needs to run only to the
first pass's alignment (pure, no I/O; used by :mod:`filters.smoother_align`).

Two passes A (the causal one: re-initialized at the GNSS heading alignment) and B (the hindsight one:
heading given from the start) process the same measurements after the junction epoch j (A's first epoch
after its alignment); they differ only in what they know at j. For a linear-Gaussian model the full
smoother of B is then obtained from A's smoother and B's forward pass up to j, exactly, however far
apart the two filters are at j (they do not converge onto each other within a drive: a heading or
bias known better from the aligning span stays known better; measured in docs/filter.md):

1. Junction (two-filter form). A's smoothed density at j is A's forward density times the likelihood
   of the measurements after j, which A and B share. In the error coordinates ``e = x_fA [-] z`` about
   A's filtered state (``[-]``: :func:`filters.state.error_state`)::

       Y = P_sA^-1 - P_fA^-1,   y = P_sA^-1 e_sA                 (the future's information)
       P_sB = (P_fB^-1 + Y)^-1,  e_sB = P_sB (P_fB^-1 e_fB + y),  x_sB = inject(x_fA, e_sB)

2. Before j: the RTS recursion over B's own epochs from ``(x_sB, P_sB)`` at j (what
   :func:`filters.smoother.rts_backward` does with B's epochs, the last posterior replaced).
3. After j: given x_j, the states after j and the shared measurements do not depend on the prior at j,
   so the smoothed means move by the regression on x_j: with ``D_j = x_sA_j [-] x_sB_j`` and A's RTS
   gains ``C``, the smoothed cross-covariance is ``Cov(x_j, x_k) = C_j ... C_k-1 P_sA_k`` and::

       D_k = P_sA_k w_k,               w_j = P_sA_j^-1 D_j,      w_k+1 = C_k^T w_k
       P_sB_k = P_sA_k + P_sA_k S_k P_sA_k,   S_j = P_sA_j^-1 (P_sB_j - P_sA_j) P_sA_j^-1,
                                              S_k+1 = C_k^T S_k C_k

   (``x_sB_k = inject(x_sA_k, D_k)``): two 15 x 15 products per epoch, no second forward pass.

On the error-state filter this is exact up to linearization: after j A and B linearize the transitions
and measurements at states that differ by their filtered difference (an attitude difference ``dtheta``
changes the Jacobians by a relative ``O(dtheta)``), the junction moves B's covariance into A's error
coordinates to first order, and a measurement one pass gates and the other accepts is not shared. The
mean correction is then wrong by ``O(dtheta)`` of the difference it applies, and RTS propagation does
not amplify it in smoothed-sigma units (``C P_s_k+1 C^T <= P_s_k``); the tests hold the spliced track
to the full second pass's within a stated fraction of its sigma.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from filters.small import NUMBA_OPTIONS
from filters.smoother import _error_row, _inject_row, rts_backward
from filters.smoother_store import CHUNK, NOM


def _diff(x: np.ndarray, y: np.ndarray, manifold: bool) -> np.ndarray:
    """The coordinate of ``y`` about ``x``: the error of ``x`` relative to ``y`` on nominal rows (the
    smoother's convention), ``y - x`` on plain vectors; :func:`_move` is its inverse."""
    return _error_row(x, y) if manifold else np.asarray(y, dtype=float) - x


def _move(x: np.ndarray, d: np.ndarray, manifold: bool) -> np.ndarray:
    return _inject_row(np.asarray(x, dtype=float), d) if manifold else x + d


def junction(x_fA: np.ndarray, P_fA: np.ndarray, x_sA: np.ndarray, P_sA: np.ndarray, x_fB: np.ndarray,
             P_fB: np.ndarray, manifold: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """B's smoothed row and covariance at the junction from A's filtered / smoothed ones and B's filtered
    one (step 1 of the module doc; ``manifold``: nominal rows (:func:`filters.smoother_store.nominal_row`),
    else plain vectors, as :func:`filters.smoother.rts_backward`)."""
    inv_fA, inv_sA, inv_fB = (np.linalg.inv(np.asarray(P, dtype=float)) for P in (P_fA, P_sA, P_fB))
    e_sA, e_fB = _diff(x_fA, x_sA, manifold), _diff(x_fA, x_fB, manifold)
    info = inv_fB + inv_sA - inv_fA
    P_sB = np.linalg.inv(0.5 * (info + info.T))
    P_sB = 0.5 * (P_sB + P_sB.T)
    e_sB = P_sB @ (inv_fB @ e_fB + inv_sA @ e_sA)
    return _move(np.asarray(x_fA, dtype=float), e_sB, manifold), P_sB


@numba.njit(**NUMBA_OPTIONS)
def _forward_correction(x_sA: np.ndarray, P_sA: np.ndarray, C: np.ndarray, w: np.ndarray, S: np.ndarray,
                        manifold: bool, x_out: np.ndarray, P_out: np.ndarray) -> None:
    """Step 3 of the module doc over rows 0..M-1 (row 0 the window's first epoch); ``w``, ``S`` hold the
    recursion's state at row 0 on entry and at row M (after ``C[M-1]``) on return (compiled)."""
    M = x_sA.shape[0]
    for k in range(M):
        Pk = P_sA[k].astype(np.float64)
        if manifold:
            x_out[k] = _inject_row(x_sA[k], Pk @ w)
        else:
            x_out[k] = x_sA[k] + Pk @ w
        Pb = Pk + Pk @ S @ Pk
        P_out[k] = 0.5 * (Pb + Pb.T)
        Ck = C[k]
        w[:] = Ck.T @ w
        S[:, :] = Ck.T @ S @ Ck


def splice(store_A: Any, j_A: int, store_B: Any, j_B: int, window: int = CHUNK,
           manifold: bool = True, P_dtype: type = np.float32) -> tuple[np.ndarray, np.ndarray]:
    """The smoothed rows of B's full smoother: B's epochs ``0 .. j_B - 1``, then A's ``j_A ..`` (B's row
    ``j_B`` and A's row ``j_A`` are the same epoch, the junction). ``store_A`` / ``store_B``: a
    :class:`~filters.smoother_store.SmootherStore` (or anything with its ``len`` and ``epochs(a, b)``;
    ``manifold=False``: plain vectors, the linear reference). Returns rows (N, m) and covariances
    (N, n, n) (``P_dtype``), ``N = j_B + len(store_A) - j_A``; A's store is read a window at a time (bounded
    memory, as :func:`filters.smoother.smooth_store`)."""
    n_A = len(store_A)
    if not (0 <= j_A < n_A and 0 <= j_B < len(store_B)):
        raise ValueError(f"junction rows out of range: j_A {j_A} of {n_A}, j_B {j_B} of {len(store_B)}")
    m = n_A - j_A
    first = store_A.epochs(j_A, j_A + 1)
    n_x, n_e = first.x_post.shape[1], first.P_post.shape[1]
    xa, Pa = np.empty((m, n_x)), np.empty((m, n_e, n_e), P_dtype)
    b, P_j = n_A, np.zeros((n_e, n_e))
    while b > j_A:  # A's backward pass down to j_A, the smoothed covariance at j_A kept in float64
        a = max(j_A, b - window)
        ep = store_A.epochs(a, b + 1 if b < n_A else b)
        if b < n_A:
            ep.x_post[-1], ep.P_post[-1] = xa[b - j_A], Pa[b - j_A]
        xs, Ps = rts_backward(ep.x_post, ep.x_prior, ep.P_post, ep.P_prior, ep.C, manifold=manifold,
                              P_dtype=np.float64 if a == j_A else P_dtype)
        k = b - a
        xa[a - j_A:b - j_A], Pa[a - j_A:b - j_A] = xs[:k], Ps[:k]
        if a == j_A:
            P_j = Ps[0]
        b = a
    fB = store_B.epochs(j_B, j_B + 1)
    x_sB, P_sB = junction(first.x_post[0], first.P_post[0], xa[0], P_j, fB.x_post[0], fB.P_post[0], manifold)
    if manifold:
        x_sB[NOM - 1] = xa[0, NOM - 1]  # the epoch's dt (A's and B's are the same epoch)
    # before the junction: B's own epochs, the junction's posterior replaced by its smoothed value
    ep = store_B.epochs(0, j_B + 1)
    ep.x_post[-1], ep.P_post[-1] = x_sB, P_sB
    xb, Pb = rts_backward(ep.x_post, ep.x_prior, ep.P_post, ep.P_prior, ep.C, manifold=manifold,
                          P_dtype=P_dtype)
    # after it: A's smoothed rows moved by the regression on the junction
    inv_j = np.linalg.inv(P_j)
    w = inv_j @ _diff(xa[0], x_sB, manifold)
    S = inv_j @ (P_sB - P_j) @ inv_j
    S = 0.5 * (S + S.T)
    x_out, P_out = np.empty_like(xa), np.empty_like(Pa)
    for a in range(j_A, n_A, window):
        b = min(n_A, a + window)
        C = store_A.epochs(a, b + 1 if b < n_A else b).C[:b - a]
        _forward_correction(xa[a - j_A:b - j_A], Pa[a - j_A:b - j_A], np.ascontiguousarray(C), w, S,
                            manifold, x_out[a - j_A:b - j_A], P_out[a - j_A:b - j_A])
    return np.concatenate([xb[:j_B], x_out]), np.concatenate([Pb[:j_B], P_out])
