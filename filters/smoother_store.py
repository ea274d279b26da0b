"""What the RTS backward pass (:mod:`filters.smoother`) needs from a forward run, recorded per epoch.

Two parts:

- :class:`TransitionLog`, held by the :class:`~filters.esekf.ESEKF` while recording: composes the core
  (15 x 15) transition ``Phi`` of every covariance-growing step since the last epoch (IMU blocks, gap
  coasts, the tilt reset after a gap; a re-initialization (:meth:`~filters.esekf.ESEKF.reset`) breaks
  the chain, and so does propagation after an update within one interval) and captures the prior
  (the nominal state and P just before the first injection since the last epoch).
- :class:`SmootherStore`, held by the :class:`~filters.tracker.Tracker`: one row per history epoch
  (:meth:`mark`, called right after the history row is written, so row k is history epoch k). It keeps
  the posterior / prior nominal states (float64: ENU positions need it) and, in float32 and as packed
  upper triangles, the posterior covariance, the prior covariance and the RTS gain
  ``C_k = P_post_k Phi_k+1^T P_prior_k+1^-1`` (computed here in float64 from the float64 posterior of
  the epoch before, so the float32 storage never has to be inverted). Rows live in chunks of
  :data:`CHUNK` epochs: ~1.9 kB per epoch, no re-allocation copies as the run grows.

Only the 15 core error states are recorded: stochastic clones and parameters
(:meth:`~filters.esekf.ESEKF.add_clone`, :meth:`~filters.esekf.ESEKF.add_parameter`) are marginalized
out (see :mod:`filters.smoother` for what that approximates).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from filters.small import NUMBA_OPTIONS
from filters.state import N_ERR, NominalState

CHUNK = 4096  # epochs per storage chunk
STORE_DTYPE = np.float32  # covariances and gains (the nominal states are float64)
_IU = np.triu_indices(N_ERR)
_EYE = np.eye(N_ERR)
N_TRI = _IU[0].size  # 120 entries of a packed symmetric 15 x 15 matrix
NOM = 17  # a nominal state as one row: p_n, v_n, q_nb, b_a, b_g; then the epoch's dt (see mark)
#: Augmented parameters (random constants, :meth:`~filters.esekf.ESEKF.add_parameter`) whose marginal
#: (mean, variance) is recorded per epoch: the keys of :mod:`filters.wheel_scale` and
#: :mod:`filters.odometry` (the splice of :mod:`filters.smoother_align` compares two passes by them).
PARAMETER_KEYS = ("wheel_scale", "odo_beta")


def _rows(chunks: list[np.ndarray], a: int, b: int) -> np.ndarray:
    """Rows ``a:b`` (0 <= a < b <= rows stored) of a chunked array: a view when they lie in one chunk."""
    k0, k1 = a // CHUNK, (b - 1) // CHUNK
    if k0 == k1:
        return chunks[k0][a - k0 * CHUNK:b - k0 * CHUNK]
    return np.concatenate(chunks[k0:k1 + 1])[a - k0 * CHUNK:b - k0 * CHUNK]


def pack_sym(P: np.ndarray) -> np.ndarray:
    """The upper triangle of a symmetric (15, 15) matrix, row-major (120,)."""
    return P[_IU]


def unpack_sym(a: np.ndarray) -> np.ndarray:
    """(..., 120) packed upper triangles -> (..., 15, 15) symmetric float64 matrices."""
    a = np.asarray(a, dtype=float)
    out = np.zeros(a.shape[:-1] + (N_ERR, N_ERR))
    out[..., _IU[0], _IU[1]] = a
    out[..., _IU[1], _IU[0]] = a
    return out


@numba.njit(**NUMBA_OPTIONS)
def _mark_rows(P_post: np.ndarray, P_prior: np.ndarray, Phi: np.ndarray, P_last: np.ndarray, link: bool,
               cov_out: np.ndarray, gain_out: np.ndarray) -> None:
    """(compiled) ``cov_out`` (2, 120) <- packed ``P_post``, ``P_prior``; with ``link`` ``gain_out``
    <- ``C = P_last Phi^T P_prior^-1`` (solved: ``P_prior C^T = Phi P_last``)."""
    m = 0
    for i in range(N_ERR):
        for j in range(i, N_ERR):
            cov_out[0, m] = P_post[i, j]
            cov_out[1, m] = P_prior[i, j]
            m += 1
    if link:
        Ct = np.linalg.solve(P_prior, Phi @ P_last)
        for i in range(N_ERR):
            for j in range(N_ERR):
                gain_out[i, j] = Ct[j, i]


def _put_nominal(row: np.ndarray, x: NominalState, dt: float) -> None:
    row[0:3] = x.p_n
    row[3:6] = x.v_n
    row[6:10] = x.q_nb
    row[10:13] = x.b_a
    row[13:16] = x.b_g
    row[16] = dt


def nominal_row(x: NominalState, dt: float = 0.0) -> np.ndarray:
    return np.concatenate([x.p_n, x.v_n, x.q_nb, x.b_a, x.b_g, [dt]])


def row_nominal(r: np.ndarray) -> NominalState:
    r = np.asarray(r, dtype=float)
    return NominalState(r[0:3].copy(), r[3:6].copy(), r[6:10].copy(), r[10:13].copy(), r[13:16].copy())


class TransitionLog:
    """The transition since the last epoch (see the module doc); driven by the ESEKF."""

    def __init__(self) -> None:
        self.Phi = np.eye(N_ERR)
        self.broken = False  # a re-initialization since the last epoch: the epochs are not linked
        self.x_prior: NominalState | None = None
        self.P_prior: np.ndarray | None = None

    def compose(self, Phi: np.ndarray) -> None:
        """A covariance-growing step ``P <- Phi P Phi^T + Q`` (core block of ``Phi``)."""
        self._after_update()
        self.Phi = Phi[:N_ERR, :N_ERR] @ self.Phi

    def zero_rows(self, sl: slice) -> None:
        """States re-initialized independently of the past (``Phi`` rows zero, their Q their new P)."""
        self._after_update()
        self.Phi[sl, :] = 0.0

    def _after_update(self) -> None:
        """Propagation after an update within one interval (updates at epochs the history skips: while
        the heading is being aligned) is no single predict-then-update link: the link is dropped."""
        if self.x_prior is not None:
            self.broken = True

    def break_chain(self) -> None:
        self.broken = True

    def before_injection(self, x: NominalState, P: np.ndarray) -> None:
        """Called before every injection: the first one since the last epoch captures the prior."""
        if self.x_prior is None:
            self.x_prior = x
            self.P_prior = P[:N_ERR, :N_ERR].copy()

    def reset(self) -> None:
        self.Phi = _EYE.copy()
        self.broken = False
        self.x_prior = None
        self.P_prior = None


@dataclass
class StoreSnapshot:
    n: int
    log: TransitionLog
    P_last: np.ndarray | None


@dataclass
class SmootherEpochs:
    """The recorded epochs as float64 arrays (what :func:`filters.smoother.smooth_epochs` takes).

    Row k: ``x_post`` / ``P_post`` after epoch k's updates, ``x_prior`` / ``P_prior`` before them, and
    ``C[k]`` the gain linking epoch k to k + 1 (``C[-1]`` is zero; zero also across a broken chain).
    """

    x_post: np.ndarray  # (N, 17): nominal_row (the last column: the epoch's dt)
    x_prior: np.ndarray  # (N, 17)
    P_post: np.ndarray  # (N, 15, 15)
    P_prior: np.ndarray  # (N, 15, 15)
    C: np.ndarray  # (N, 15, 15)

    def __len__(self) -> int:
        return int(self.x_post.shape[0])


class SmootherStore:
    """Per-epoch rows for the backward pass, in chunks (see the module doc)."""

    def __init__(self) -> None:
        self.n = 0
        self.log = TransitionLog()
        self._P_last: np.ndarray | None = None  # float64 posterior of the newest epoch (for its gain)
        self._nom: list[np.ndarray] = []  # chunks (CHUNK, 2, 16) float64: posterior, prior
        self._cov: list[np.ndarray] = []  # chunks (CHUNK, 2, 120) float32: posterior, prior
        self._gain: list[np.ndarray] = []  # chunks (CHUNK, 15, 15) float32: C of the epoch before
        self._par: list[np.ndarray] = []  # chunks (CHUNK, len(PARAMETER_KEYS), 2): mean, var (NaN: absent)
        self._t: list[np.ndarray] = []  # chunks (CHUNK,): the epoch's time (NaN: marked without the filter)

    def __len__(self) -> int:
        return self.n

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in self._nom + self._cov + self._gain + self._par + self._t)

    def mark(self, x: NominalState, P: np.ndarray, dt: float, ekf: Any = None) -> None:
        """Close an epoch: posterior ``x``, ``P`` (the state just recorded in the history) and ``dt``,
        the epoch time minus the state's (:func:`filters.history.record_epoch`'s); ``ekf`` (the
        :class:`~filters.esekf.ESEKF`): its :data:`PARAMETER_KEYS` marginals and the epoch's time are
        recorded too."""
        log = self.log
        P_post = np.array(P[:N_ERR, :N_ERR], dtype=float)
        x_prior = x if log.x_prior is None else log.x_prior
        P_prior = P_post if log.P_prior is None else log.P_prior
        k, j = divmod(self.n, CHUNK)
        if j == 0:
            self._nom.append(np.empty((CHUNK, 2, NOM)))
            self._cov.append(np.empty((CHUNK, 2, N_TRI), STORE_DTYPE))
            self._gain.append(np.zeros((CHUNK, N_ERR, N_ERR), STORE_DTYPE))
            self._par.append(np.full((CHUNK, len(PARAMETER_KEYS), 2), np.nan))
            self._t.append(np.full(CHUNK, np.nan))
        self._t[k][j] = np.nan if ekf is None else ekf.t + dt
        if ekf is not None and ekf.clones:
            for i, key in enumerate(PARAMETER_KEYS):
                try:
                    col, c = ekf.clone_index(key)
                except KeyError:
                    continue
                self._par[k][j, i] = c.value[0], ekf.kf.P[col, col]
        _put_nominal(self._nom[k][j, 0], x, dt)
        _put_nominal(self._nom[k][j, 1], x_prior, 0.0)
        link = self.n > 0 and not log.broken and self._P_last is not None
        kp, jp = divmod(max(self.n - 1, 0), CHUNK)
        try:  # packs both covariances; the gain of the epoch before (see the module doc)
            _mark_rows(P_post, P_prior, log.Phi, P_post if self._P_last is None else self._P_last, link,
                       self._cov[k][j], self._gain[kp][jp])
        except np.linalg.LinAlgError:  # a singular prior: the pseudo-inverse
            self._gain[kp][jp] = (np.linalg.pinv(P_prior) @ (log.Phi @ self._P_last)).T
        self._P_last = P_post
        self.n += 1
        log.reset()

    def epochs(self, a: int = 0, b: int | None = None) -> SmootherEpochs:
        """Rows ``a:b`` as float64 arrays (the gain of row b - 1 is zeroed: nothing after it). Only the
        chunks holding those rows are read (the backward pass walks a long run a window at a time)."""
        b = self.n if b is None else min(b, self.n)
        a = min(max(0, a), b)
        if b == a:
            z = np.zeros((0, N_ERR, N_ERR))
            return SmootherEpochs(np.zeros((0, NOM)), np.zeros((0, NOM)), z, z.copy(), z.copy())

        nom, cov = _rows(self._nom, a, b), _rows(self._cov, a, b)
        C = np.array(_rows(self._gain, a, b), dtype=float)
        C[-1] = 0.0
        return SmootherEpochs(nom[:, 0].copy(), nom[:, 1].copy(), unpack_sym(cov[:, 0]),
                              unpack_sym(cov[:, 1]), C)

    def times(self, a: int = 0, b: int | None = None) -> np.ndarray:
        """Rows ``a:b`` of the recorded epoch times (NaN where marked without the filter)."""
        b = self.n if b is None else min(b, self.n)
        a = min(max(0, a), b)
        if b == a:
            return np.zeros(0)
        return _rows(self._t, a, b).copy()

    def parameters(self, a: int = 0, b: int | None = None) -> np.ndarray:
        """Rows ``a:b`` of the recorded parameter marginals, (N, len(PARAMETER_KEYS), 2): mean and
        variance per key, NaN where the filter did not hold it."""
        b = self.n if b is None else min(b, self.n)
        a = min(max(0, a), b)
        if b == a:
            return np.zeros((0, len(PARAMETER_KEYS), 2))
        return _rows(self._par, a, b).copy()

    def frozen(self) -> SmootherStore:
        """The rows so far as a store that later :meth:`mark` calls on this one do not change (to smooth
        in another thread while this store grows). No copy: the chunks are shared, since marking only
        writes rows at or after ``n`` and the gain of row ``n - 1``, which :meth:`epochs` zeroes for the
        frozen view (its last row) anyway. A :meth:`restore` to fewer rows rewrites shared chunks: a
        frozen view taken before it is stale (the engine drops such a job: app.engine_smooth)."""
        out = SmootherStore()
        out.n = self.n
        out._P_last = None if self._P_last is None else self._P_last.copy()
        out._nom, out._cov, out._gain = list(self._nom), list(self._cov), list(self._gain)
        out._par, out._t = list(self._par), list(self._t)
        return out

    def snapshot(self) -> StoreSnapshot:
        return StoreSnapshot(self.n, copy.deepcopy(self.log),
                             None if self._P_last is None else self._P_last.copy())

    def restore(self, s: StoreSnapshot) -> None:
        """Back to the snapshot's epochs (the rows after it are dropped, its transition log restored).
        The gain of the snapshot's last row is recomputed when the next epoch is marked."""
        self.n = min(self.n, s.n)
        self._nom, self._cov, self._gain, self._par, self._t = (lst[: -(-self.n // CHUNK)] for lst in (
            self._nom, self._cov, self._gain, self._par, self._t))
        k, j = divmod(self.n, CHUNK)
        if j:  # rows past n of the kept chunk: absent until marked again
            self._par[k][j:] = np.nan
        self.log = copy.deepcopy(s.log)
        self._P_last = None if s.P_last is None else s.P_last.copy()
