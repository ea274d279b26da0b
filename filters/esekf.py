"""The paper's 15-state error-state EKF: nominal state + filterpy ``KalmanFilter`` for the error covariance.

The nominal state (:class:`filters.state.NominalState`) is integrated by the vectorized mechanization;
filterpy 2.0's ``KalmanFilter`` holds the error covariance (plus any cloned states); the covariance predict
(once per block with the composed transition) and the Joseph-form update are filterpy's
``predict(F=Phi, Q=Q)`` and ``update(z, R=, H=)`` computed by the compiled equivalents of
:mod:`filters.covariance_kernels` (same equations, round-off only; filterpy's own calls remain the
reference, :attr:`ESEKF.filterpy_steps`). The error-state mean is zero between updates (closed loop):
after each update the estimated error is injected into the nominal state, reset to zero, and the
attitude-reset Jacobian is applied to P.

filterpy trap guarded in the reference path: with ``H`` passed, ``update`` does not reshape ``z``; a 1-D
``z`` of length m silently turns ``x`` into an (n, m) matrix. Every call goes through :func:`as_column`,
and the shape of ``x`` is checked after each update.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2

from filters.covariance_kernels import (
    closed_loop_update,
    closed_loop_update_rows,
    innovation_covariance,
    predict_augmented,
    predict_block,
)
from filters.kernels import attitude_reset, healthy, increment_block, inject_nominal
from filters.mechanization import (
    BlockResult,
    Discretization,
    MechanizationSettings,
    compose,
    discretize,
    error_dynamics,
    first_order_block,
    mechanize_block,
    noise_covariance_rate,
)
from filters.small import dcm1, inv_small, normalize_quat1, quat_mul1, rotvec_to_quat1
from filters.smoother_store import TransitionLog
from filters.state import BG, BLOCKS, N_ERR, PHI, TILT, ImuNoise, NominalState, V, gyro_scale_step
from filters.state import P as POS

log = logging.getLogger(__name__)


class FilterDivergence(RuntimeError):
    """The error covariance or the nominal state stopped being finite / symmetric positive-definite."""

    def __init__(self, t: float, block: str, problem: str) -> None:
        self.t = t
        self.block = block
        self.problem = problem
        super().__init__(f"filter diverged at t = {t:.3f} s in block {block!r}: {problem}")


@dataclass
class UpdateRecord:
    """One measurement update: what was measured, the innovation and its statistics."""

    t: float
    kind: str
    z: np.ndarray
    innovation: np.ndarray
    S: np.ndarray
    nis: float
    accepted: bool
    dof: int
    gate: float | None
    reason: str = ""  # why it was refused without gating ("non-finite measurement"), else empty


def pack_updates(updates: list[UpdateRecord]) -> dict[str, object]:
    """Update records as a few flat arrays (pickling thousands of small arrays is slow)."""
    m = np.array([u.z.size for u in updates], dtype=np.int64)
    cat = (lambda xs: np.concatenate(xs) if xs else np.zeros(0))  # noqa: E731
    return {
        "t": np.array([u.t for u in updates], dtype=float), "kind": [u.kind for u in updates], "m": m,
        "z": cat([u.z for u in updates]), "innovation": cat([u.innovation.reshape(-1) for u in updates]),
        "S": cat([u.S.reshape(-1) for u in updates]), "nis": np.array([u.nis for u in updates], dtype=float),
        "accepted": np.array([u.accepted for u in updates], dtype=bool),
        "dof": np.array([u.dof for u in updates], dtype=np.int64),
        "gate": [u.gate for u in updates], "reason": [u.reason for u in updates],
    }


def unpack_updates(d: dict[str, object]) -> list[UpdateRecord]:
    """Inverse of :func:`pack_updates`."""
    m = np.asarray(d["m"])
    oz = np.concatenate([[0], np.cumsum(m)])
    oS = np.concatenate([[0], np.cumsum(m * m)])
    z, y, S = d["z"], d["innovation"], d["S"]
    out = []
    for i, (t, kind, nis, acc, dof, gate, reason) in enumerate(zip(
            np.asarray(d["t"]).tolist(), d["kind"], np.asarray(d["nis"]).tolist(),
            np.asarray(d["accepted"]).tolist(), np.asarray(d["dof"]).tolist(), d["gate"], d["reason"],
            strict=True)):
        k = int(m[i])
        out.append(UpdateRecord(t, kind, z[oz[i]:oz[i + 1]].copy(), y[oz[i]:oz[i + 1]].copy(),
                                S[oS[i]:oS[i + 1]].reshape(k, k).copy(), nis, acc, dof, gate, reason))
    return out


def as_column(z: np.ndarray, m: int) -> np.ndarray:
    """``z`` as an (m, 1) float column; refuse anything with a different number of elements."""
    a = np.asarray(z, dtype=float)
    if a.size != m:
        raise ValueError(f"measurement has {a.size} elements, H has {m} rows")
    return a.reshape(m, 1)


def repair_covariance(P: np.ndarray, rel_floor: float = 1e-12) -> tuple[np.ndarray, float, int]:
    """Nearest-by-magnitude symmetric positive-definite version of a finite covariance.

    Symmetrizes, then replaces each eigenvalue ``w`` by ``max(|w|, floor)`` with
    ``floor = rel_floor * max|w|`` (a negative eigenvalue means lost information, so its magnitude is
    kept as uncertainty rather than clipped to ~0, which would make that direction overconfident).
    Returns the repaired matrix, the smallest original eigenvalue and the index of the state that
    dominates its eigenvector (for naming the block).
    """
    S = 0.5 * (P + P.T)
    w, V = np.linalg.eigh(S)
    worst = int(np.argmax(np.abs(V[:, 0])))
    floor = max(rel_floor * float(np.max(np.abs(w))), 1e-300)
    w_fix = np.maximum(np.abs(w), floor)
    R = (V * w_fix) @ V.T
    return 0.5 * (R + R.T), float(w[0]), worst


def coast_covariance(P: np.ndarray, T: float, accel_std: float, att_rate_std: float) -> np.ndarray:
    """Error covariance after ``T`` seconds without IMU samples (a gap), constant-velocity model.

    ``p += v T``; the unknown vehicle acceleration (white, 1-sigma ``accel_std`` [m/s^2]) adds
    ``q T^3/3, q T^2/2, q T`` to the position / velocity blocks, an unknown attitude rate (1-sigma
    ``att_rate_std`` [rad/s], held over the gap) adds ``(att_rate_std T)^2`` to the attitude block.
    ``P`` may include clones (left untouched but transported).
    """
    d = P.shape[0]
    Phi = np.eye(d)
    Phi[POS, V] = T * np.eye(3)
    Q = np.zeros((d, d))
    q = accel_std**2
    Q[POS, POS] = np.eye(3) * q * T**3 / 3.0
    Q[POS, V] = Q[V, POS] = np.eye(3) * q * T**2 / 2.0
    Q[V, V] = np.eye(3) * q * T
    Q[PHI, PHI] = np.eye(3) * (att_rate_std * T) ** 2
    out = Phi @ P @ Phi.T + Q
    return 0.5 * (out + out.T)


def _nis(S: np.ndarray, y: np.ndarray) -> float:
    """``y^T S^-1 y``; closed form for 1- and 2-element innovations (the hot GNSS-2D / WMINet case)."""
    m = y.size
    if m == 1:
        return float(y[0] * y[0] / S[0, 0])
    if m == 2:
        (a, b), (c, d) = S.tolist()
        y0, y1 = y.tolist()
        det = a * d - b * c
        if det != 0.0 and math.isfinite(det):
            return (y0 * (d * y0 - b * y1) + y1 * (a * y1 - c * y0)) / det
    elif m == 3:  # adjugate: y^T adj(S) y / det(S)
        (a, b, c), (d, e, f), (g, h, i) = S.tolist()
        y0, y1, y2 = y.tolist()
        A0, A1, A2 = e * i - f * h, c * h - b * i, b * f - c * e
        B0, B1, B2 = f * g - d * i, a * i - c * g, c * d - a * f
        C0, C1, C2 = d * h - e * g, b * g - a * h, a * e - b * d
        det = a * A0 + b * B0 + c * C0
        if det != 0.0 and math.isfinite(det):
            u0 = A0 * y0 + A1 * y1 + A2 * y2
            u1 = B0 * y0 + B1 * y1 + B2 * y2
            u2 = C0 * y0 + C1 * y1 + C2 * y2
            return (y0 * u0 + y1 * u1 + y2 * u2) / det
    return float(y @ np.linalg.solve(S, y))


def chi2_gate(prob: float, dof: int, _cache: dict[tuple[float, int], float] = {}) -> float:  # noqa: B006
    """The chi-square gate of probability ``prob`` for ``dof`` degrees of freedom (cached)."""
    key = (prob, dof)
    if key not in _cache:
        _cache[key] = float(chi2.ppf(prob, dof))
    return _cache[key]


@dataclass
class Clone:
    """A cloned quantity (stochastic cloning): its nominal value and where it sits in the augmented state."""

    key: str
    value: np.ndarray
    data: dict = field(default_factory=dict)


@dataclass
class EsekfSnapshot:
    """Everything needed to restore an ESEKF exactly."""

    t: float
    x: NominalState
    P: np.ndarray
    f_prev: np.ndarray
    w_prev: np.ndarray
    clones: list[Clone]
    w_lp: np.ndarray


class ESEKF:
    """Error-state EKF of one IMU.

    ``t0``, ``f0``, ``w0``: time and raw measurements of the IMU sample the initial state ``x0`` refers
    to (the mechanization integrates from it). ``noise`` gives Q, ``P0`` the initial covariance.
    """

    filterpy_steps: bool = False
    """True: the covariance predict and update run through filterpy's ``KalmanFilter.predict`` / ``update``
    (the reference); False (default): through their compiled equivalents, :mod:`filters.covariance_kernels`
    (the tests compare the two on whole runs)."""

    def __init__(
        self,
        x0: NominalState,
        P0: np.ndarray,
        t0: float,
        f0: np.ndarray,
        w0: np.ndarray,
        noise: ImuNoise,
        settings: MechanizationSettings,
        discretization: Discretization = "first",
        repair_indefinite: bool = False,
    ) -> None:
        self.x = x0.copy()
        self.repair_indefinite = repair_indefinite  # see check()
        self.t = float(t0)
        self.f_prev = np.asarray(f0, dtype=float).copy()
        self.w_prev = np.asarray(w0, dtype=float).copy()
        self.noise = noise
        self.qc = noise.spectral_density()
        iso = all(np.ptp(self.qc[i : i + 3]) == 0.0 for i in (0, 3))
        self._GQG_const = np.diag(np.concatenate([np.zeros(3), self.qc])) if iso else None
        self._q_diag = np.concatenate([np.zeros(3), self.qc])
        self._gyro_scale_rate = noise.gyro_scale_rate
        self.w_lp = np.asarray(w0, dtype=float).copy()  # low-passed raw rate (gyro-scale term, ImuNoise)
        self.settings = settings
        self.discretization: Discretization = discretization
        # the compiled kernel covers the default configuration (filters.kernels): increment samples,
        # first order, isotropic white noise, no Earth rate / gravity gradient
        self.compiled = (settings.samples == "increment" and discretization == "first" and iso
                         and settings.omega_ie_n is None and not settings.gravity_gradient)
        self.clones: list[Clone] = []
        self.notes: list[tuple[float, str]] = []  # (t, text) of repairs; the owner drains them into its log
        self._kf_cache: dict[int, KalmanFilter] = {}  # see _new_kf
        # the smoother's recording (filters.smoother_store), attached by the owner; None: not recorded
        self.transitions: TransitionLog | None = None
        self.kf = self._new_kf(np.asarray(P0, dtype=float))
        self.check(where="initial covariance")

    # --- covariance container ------------------------------------------------------------------
    def _new_kf(self, P: np.ndarray) -> KalmanFilter:
        """A filterpy container of dimension ``P.shape[0]`` holding a copy of ``P`` and a zero mean.

        One ``KalmanFilter`` per dimension is kept and reused (clones are added and dropped every WMINet
        window; constructing one is not free). Every predict / update passes F, Q, H and R explicitly, so
        a reused container computes the same numbers as a fresh one.
        """
        d = P.shape[0]
        kf = self._kf_cache.get(d)
        if kf is None:
            kf = self._kf_cache[d] = KalmanFilter(dim_x=d, dim_z=1)
            kf.inv = inv_small  # filterpy's documented hook for the inverse of S (1-3 x 3 here)
        kf.x = np.zeros((d, 1))
        kf.P = P.copy()
        return kf

    @property
    def dim(self) -> int:
        return int(self.kf.P.shape[0])

    @property
    def P(self) -> np.ndarray:
        """The 15 x 15 error covariance of the IMU state (clones excluded)."""
        return self.kf.P[:N_ERR, :N_ERR]

    # --- prediction ----------------------------------------------------------------------------
    def _block_matrices(
        self, t: np.ndarray, f_s: np.ndarray, w_s: np.ndarray
    ) -> tuple[BlockResult, np.ndarray, np.ndarray, np.ndarray]:
        res, Phi, Qd, dt = self._block_matrices_imu(t, f_s, w_s)
        if self._gyro_scale_rate > 0.0:  # scale-factor / misalignment: a bias following the slow rate
            q, self.w_lp = gyro_scale_step(self.noise, w_s, dt, self.w_lp)
            # Qd is a fresh array from every discretization path: updated in place
            for k in range(BG.start, BG.stop):
                Qd[:, k, k] += q
        return res, Phi, Qd, dt

    def _block_matrices_imu(
        self, t: np.ndarray, f_s: np.ndarray, w_s: np.ndarray
    ) -> tuple[BlockResult, np.ndarray, np.ndarray, np.ndarray]:
        dt = np.empty(t.size)
        dt[0] = t[0] - self.t
        np.subtract(t[1:], t[:-1], out=dt[1:])
        if dt.min() <= 0.0:
            raise ValueError(f"IMU times must increase past the filter time {self.t:.6f} s")
        res = mechanize_block(self.x, self.f_prev, self.w_prev, f_s, w_s, dt, self.settings)
        plain = self.settings.omega_ie_n is None and not self.settings.gravity_gradient
        if self.discretization == "first" and self._GQG_const is not None and plain:
            # the paper's I + F dt written directly (same numbers as error_dynamics + discretize, fewer ops)
            Phi, Qd = first_order_block(res.C_mid, res.f_n_mid, dt, self._GQG_const)
            return res, Phi, Qd, dt
        F = error_dynamics(res.C_mid, res.f_n_mid, self.settings)
        if self._GQG_const is not None:  # isotropic noise: C q I C^T = q I, no rotation needed
            GQG = np.broadcast_to(self._GQG_const, (t.size, N_ERR, N_ERR))
        else:
            GQG = noise_covariance_rate(res.C_mid, self.qc)
        Phi, Qd = discretize(F, GQG, dt, self.discretization)
        return res, Phi, Qd, dt

    def _augment(self, Phi: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = self.dim
        if d == N_ERR:
            return Phi, Q
        Pa = np.eye(d)
        Pa[:N_ERR, :N_ERR] = Phi
        Qa = np.zeros((d, d))
        Qa[:N_ERR, :N_ERR] = Q
        return Pa, Qa

    def _advance_nominal(self, p_n: np.ndarray, v_n: np.ndarray, q_nb: np.ndarray, t: np.ndarray,
                         f_s: np.ndarray, w_s: np.ndarray) -> None:
        """The nominal state after a block ending at ``t[-1]`` (biases held); its last sample is the
        next block's integration start."""
        self.x = NominalState(p_n, v_n, q_nb, self.x.b_a, self.x.b_g)
        self.t = float(t[-1])
        self.f_prev = f_s[-1].copy()
        self.w_prev = w_s[-1].copy()

    def predict(self, t: np.ndarray, f_s: np.ndarray, w_s: np.ndarray) -> None:
        """Propagate through a block of IMU samples (times ``t`` (n,) after ``self.t``), one P predict.

        The default configuration (see :attr:`compiled`) runs the compiled kernel
        (:func:`filters.kernels.increment_block`); every other one the vectorized numpy path. Both give
        the block's composed ``(Phi, Q)`` to the covariance predict (filterpy's ``predict`` or its
        compiled equivalent, :attr:`filterpy_steps`); the default does all of it in one compiled call
        (:func:`filters.covariance_kernels.predict_block`).
        """
        t = np.asarray(t, dtype=float)
        if t.size == 0:
            return
        # the whole block in one call (recording the smoother's transition needs the block's Phi: split)
        if self.compiled and not self.filterpy_steps and self.transitions is None:
            x = self.x
            try:
                xe, self.kf.P, health = predict_block(
                    self.kf.P, x.p_n, x.v_n, dcm1(x.q_nb), x.b_a, x.b_g, t, self.t, f_s, w_s, self.w_lp,
                    self.settings.gravity, self._q_diag, self._gyro_scale_rate, self.noise.scale_tau_s)
            except ValueError as e:
                raise ValueError(f"{e} {self.t:.6f} s") from None
            self._advance_nominal(xe[0:3], xe[3:6], xe[6:10], t, f_s, w_s)
            if health:
                self.check(where="predict")
            return
        if self.compiled:
            x = self.x
            try:
                p, v, q, Phi_b, Q_b = increment_block(
                    x.p_n, x.v_n, dcm1(x.q_nb), x.b_a, x.b_g, t, self.t, f_s, w_s, self.w_lp,
                    self.settings.gravity, self._q_diag, self._gyro_scale_rate,
                    self.noise.scale_tau_s)
            except ValueError as e:
                raise ValueError(f"{e} {self.t:.6f} s") from None
            self._advance_nominal(p, v, q, t, f_s, w_s)
        else:
            res, Phi, Qd, _ = self._block_matrices(t, f_s, w_s)
            Phi_b, Q_b = compose(Phi, Qd)
            self._advance_nominal(res.p_n[-1].copy(), res.v_n[-1].copy(), res.q_end, t, f_s, w_s)
        if self.transitions is not None:
            self.transitions.compose(Phi_b)
        if self.filterpy_steps:
            Phi_b, Q_b = self._augment(Phi_b, Q_b)
            self.kf.predict(F=Phi_b, Q=Q_b)
        else:
            self.kf.P = predict_augmented(self.kf.P, Phi_b, Q_b)
        self.check(where="predict")

    def predict_per_sample(self, t: np.ndarray, f_s: np.ndarray, w_s: np.ndarray) -> None:
        """The naive reference: mechanize and call filterpy's predict once per sample (slow)."""
        for k in range(len(t)):
            res, Phi, Qd, _ = self._block_matrices(t[k : k + 1], f_s[k : k + 1], w_s[k : k + 1])
            if self.transitions is not None:
                self.transitions.compose(Phi[0])
            Phi_a, Q_a = self._augment(Phi[0], Qd[0])
            self.kf.predict(F=Phi_a, Q=Q_a)
            self._advance_nominal(res.p_n[-1].copy(), res.v_n[-1].copy(), res.q_end, t[k : k + 1],
                                  f_s[k : k + 1], w_s[k : k + 1])
        self.check(where="predict")

    # --- update ----------------------------------------------------------------------------------
    def update(
        self,
        kind: str,
        z: np.ndarray,
        h: np.ndarray,
        H: np.ndarray,
        R: np.ndarray,
        *,
        gate_prob: float | None = None,
        t: float | None = None,
    ) -> UpdateRecord:
        """Joseph-form update with ``z - h`` as the innovation, chi-square gate, closed-loop injection.

        ``H`` has 15 columns (IMU state) or ``self.dim`` (with clones); ``R`` is (m, m).
        """
        z = np.asarray(z, dtype=float).reshape(-1)
        m = z.size
        H = np.asarray(H, dtype=float)
        d = self.kf.P.shape[0]
        if H.ndim != 2 or H.shape[0] != m or H.shape[1] not in (N_ERR, d):
            raise ValueError(f"H has shape {H.shape}, expected ({m}, {d}) or ({m}, {N_ERR})")
        c = H.shape[1]  # an IMU-state H (15 columns) covers the first 15 states: no padding needed
        R = np.asarray(R, dtype=float).reshape(m, m)
        y = z - np.asarray(h, dtype=float).reshape(m)
        gate = chi2_gate(gate_prob, m) if gate_prob is not None else None
        t_rec = self.t if t is None else float(t)
        if self.filterpy_steps:
            finite = math.isfinite(float(y.sum()) + float(H.sum()) + float(R.sum()))
            S = H @ (self.kf.P if c == d else self.kf.P[:c, :c]) @ H.T + R
        else:
            H = np.ascontiguousarray(H)
            S, finite = innovation_covariance(self.kf.P, H, R, y)
        if not finite:
            # refused whatever the gate: a NaN/Inf would poison the state (one sum: vectorized check)
            return UpdateRecord(t_rec, kind, z.copy(), y, np.full((m, m), math.nan), math.nan, False, m, gate,
                                reason="non-finite measurement")
        nis = _nis(S, y)
        accepted = gate is None or nis <= gate
        upd = UpdateRecord(t_rec, kind, z.copy(), y, S, nis, accepted, m, gate)
        if not accepted:
            return upd
        if self.transitions is not None:
            self.transitions.before_injection(self.x, self.kf.P)
        self._correct(y, H, R, kind, t_rec)
        return upd

    def apply_rows(self, y: np.ndarray, H: np.ndarray, R_diag: np.ndarray, keep: np.ndarray, where: str,
                   t: float) -> None:
        """One Joseph-form update with the rows ``keep`` of a stacked measurement with diagonal R
        (innovation ``y`` (m,), ``H`` (m, 15)): the rows the caller's per-row gate passed
        (:func:`filters.wheel_kernels.row_gate`), so one outlier (e.g. a slipping wheel) does not take the
        whole epoch with it. Nothing non-finite may be passed (the caller refuses it first)."""
        if self.transitions is not None and keep.any():
            self.transitions.before_injection(self.x, self.kf.P)
        if self.filterpy_steps:
            n = int(keep.sum())
            if n:
                self._correct(y[keep], H[keep], np.diag(R_diag[keep]), where, t)
        elif keep.any():
            x = self.x
            self._corrected(*closed_loop_update_rows(self.kf.P, H, R_diag, y, keep, x.p_n, x.v_n, x.q_nb,
                                                     x.b_a, x.b_g), where, t)

    def _correct(self, y: np.ndarray, H: np.ndarray, R: np.ndarray, where: str, t: float) -> None:
        """The Joseph-form update with innovation ``y`` (m,) (``H`` (m, c), c <= dim: the first c states),
        then the closed-loop injection and the health check. ``kf.x`` is zero here (reset after every
        injection, and predict maps 0 to 0)."""
        if self.filterpy_steps:
            d = self.dim
            m, c = H.shape
            if c < d:
                Hf = np.zeros((m, d))
                Hf[:, :c] = H
                H = Hf
            self.kf.update(as_column(y, m), R=R, H=H)
            if self.kf.x.shape != (d, 1):
                raise RuntimeError(f"filterpy state became {self.kf.x.shape}: z was not a column")
            dx = self.kf.x[:, 0].copy()
            self.kf.x = np.zeros((d, 1))
            self._inject(dx)
            self.check(where=where, t=t)
            return
        x = self.x
        self._corrected(*closed_loop_update(self.kf.P, np.ascontiguousarray(H, dtype=float), R, y, x.p_n,
                                            x.v_n, x.q_nb, x.b_a, x.b_g), where, t)

    def _corrected(self, xd: np.ndarray, P: np.ndarray, health: int, where: str, t: float) -> None:
        """Take the result of :func:`filters.covariance_kernels.closed_loop_update`: the injected nominal
        state, the clones shifted by their part of ``dx``, the reset covariance; unhealthy (``health``
        not 0): :meth:`check` repairs or diagnoses it."""
        self.x = NominalState(xd[0:3], xd[3:6], xd[6:10], xd[10:13], xd[13:16])
        self.kf.P = P
        if self.clones:
            self._shift_clones(xd[16:])
        if health:
            self.check(where=where, t=t)

    def _inject(self, dx: np.ndarray) -> None:
        """The injection of the reference path (:attr:`filterpy_steps`; the compiled path does the same in
        :func:`filters.covariance_kernels.closed_loop_update`)."""
        x = self.x  # filters.state.inject, compiled
        self.x = NominalState(*inject_nominal(x.p_n, x.v_n, x.q_nb, x.b_a, x.b_g, dx))
        self._shift_clones(dx)
        # G P G^T with G = reset_jacobian(dx[PHI], dim): G is the identity but its 3 x 3 attitude block A,
        # so only the attitude rows and columns change (same numbers as the full product, ~5x fewer flops)
        a0, a1, a2 = (0.5 * dx[PHI]).tolist()
        self.kf.P = attitude_reset(self.kf.P, a0, a1, a2)

    def _shift_clones(self, dx: np.ndarray) -> None:
        i = N_ERR
        for c in self.clones:
            k = c.value.size
            c.value = c.value - dx[i : i + k]
            i += k

    # --- stochastic cloning -------------------------------------------------------------------
    def add_clone(self, key: str, value: np.ndarray, J: np.ndarray, data: dict | None = None) -> None:
        """Append a clone of ``value = g(x)`` whose error is ``J dx`` (J: (k, 15), est - truth convention).

        The augmented covariance is ``T P T^T`` with ``T = [I; J 0]``.
        """
        value = np.asarray(value, dtype=float).reshape(-1)
        k = value.size
        d = self.dim
        T = np.zeros((d + k, d))
        T[:d, :d] = np.eye(d)
        T[d:, :N_ERR] = J
        P = T @ self.kf.P @ T.T
        self.kf = self._new_kf(0.5 * (P + P.T))
        self.clones.append(Clone(key, value.copy(), dict(data or {})))

    def add_parameter(self, key: str, value: float, var: float) -> None:
        """Append a random-constant parameter (a clone not derived from the state: uncorrelated with it,
        variance ``var``), e.g. a measurement's own bias; corrected by updates whose H has its column,
        dropped like a clone. Its random walk, if any, is the owner's (:meth:`inflate`)."""
        d = self.dim
        P = np.zeros((d + 1, d + 1))
        P[:d, :d] = self.kf.P
        P[d, d] = float(var)
        self.kf = self._new_kf(P)
        self.clones.append(Clone(key, np.array([float(value)]), {}))

    def inflate(self, col: int, var: float) -> None:
        """Add ``var`` to the variance of augmented state ``col`` (a parameter's random walk)."""
        self.kf.P[col, col] += float(var)

    def clone_index(self, key: str) -> tuple[int, Clone]:
        i = N_ERR
        for c in self.clones:
            if c.key == key:
                return i, c
            i += c.value.size
        raise KeyError(key)

    def drop_clone(self, key: str) -> None:
        i, c = self.clone_index(key)
        keep = np.r_[0:i, i + c.value.size : self.dim]
        self.kf = self._new_kf(self.kf.P[np.ix_(keep, keep)])
        self.clones.remove(c)

    def drop_all_clones(self) -> None:
        if self.clones:
            self.kf = self._new_kf(self.kf.P[:N_ERR, :N_ERR])
            self.clones = []

    def reset(self, P: np.ndarray, where: str, t: float, x: NominalState | None = None) -> None:
        """Replace the error covariance (N_ERR x N_ERR) and, if given, the nominal state: a re-initialization
        (e.g. a heading re-alignment). Clones are dropped; the result is checked like any other step."""
        P = np.asarray(P, dtype=float)
        if P.shape != (N_ERR, N_ERR):
            raise ValueError(f"ESEKF.reset: P must be {N_ERR} x {N_ERR}, got {P.shape}")
        self.drop_all_clones()
        if self.transitions is not None:
            self.transitions.break_chain()
        if x is not None:
            self.x = x
        self.kf.P = P
        self.check(where, t)

    # --- health ---------------------------------------------------------------------------------
    def check(self, where: str, t: float | None = None) -> None:
        """Raise :class:`FilterDivergence` unless the state is finite and P symmetric positive-definite.

        Fast path: one finiteness test and one Cholesky factorization; the diagnosis (which block) only
        runs when that fails. With ``repair_indefinite`` (the Tracker's setting) a finite P that lost
        positive-definiteness is repaired instead (:func:`repair_covariance`) and a note naming the
        block is appended to :attr:`notes`: then only a non-finite nominal state or P raises.
        """
        P = self.kf.P
        x = self.x
        state = healthy(P, x.p_n, x.v_n, x.q_nb, x.b_a, x.b_g)  # compiled: finiteness + Cholesky
        if state == 0:
            return
        if state == 1:
            try:
                # positive semi-definite is legal right after cloning (a clone duplicates a state):
                # accept it with a relative jitter of 1e-9 on the diagonal
                np.linalg.cholesky(P + np.diag(1e-9 * np.abs(np.diag(P)) + 1e-18))
                return
            except np.linalg.LinAlgError:
                pass
            if self.repair_indefinite and self._repair(where, self.t if t is None else t):
                return
        self._diagnose(where, self.t if t is None else t)

    def _repair(self, where: str, t: float) -> bool:
        """Replace a finite, indefinite P by :func:`repair_covariance`; note it. False if that fails."""
        P_fix, w_min, worst = repair_covariance(self.kf.P)
        try:
            np.linalg.cholesky(P_fix)
        except np.linalg.LinAlgError:
            return False
        block = next((n for n, sl in BLOCKS.items() if sl.start <= worst < sl.stop), "clone")
        text = (f"covariance lost positive-definiteness after {where} (min eigenvalue {w_min:.3g}, "
                f"block {block!r}): repaired (symmetrized, eigenvalues |w| floored)")
        log.warning("t = %.3f s: %s", t, text)
        self.kf.P = P_fix
        self.notes.append((t, text))
        return True

    # --- gaps ------------------------------------------------------------------------------------
    def coast(self, t: float, accel_std: float, att_rate_std: float,
              x_new: NominalState | None = None) -> None:
        """Bridge to time ``t`` without IMU samples (a gap): nominal state ``x_new`` (the caller's
        extrapolation; default: constant velocity, attitude turned at the last bias-corrected body
        rate), covariance by :func:`coast_covariance`. ``f_prev`` / ``w_prev`` are kept (see
        :meth:`resume`)."""
        T = float(t) - self.t
        if T <= 0.0:
            return
        if x_new is None:
            x = self.x
            dq = rotvec_to_quat1((self.w_prev - x.b_g) * T)
            x_new = NominalState(x.p_n + x.v_n * T, x.v_n.copy(), normalize_quat1(quat_mul1(x.q_nb, dq)),
                                 x.b_a, x.b_g)
        self.x = x_new
        if self.transitions is not None:
            Phi = np.eye(N_ERR)
            Phi[POS, V] = T * np.eye(3)  # coast_covariance's transition
            self.transitions.compose(Phi)
        self.kf.P = coast_covariance(self.kf.P, T, accel_std, att_rate_std)
        self.t = float(t)
        self.check(where="IMU gap", t=self.t)

    def resume(self, f_s: np.ndarray, w_s: np.ndarray, tilt_std: float | None = None) -> None:
        """IMU samples resume at ``self.t`` (after :meth:`coast`): the sample ``f_s``, ``w_s`` becomes
        the integration start. With ``tilt_std`` the attitude was re-levelled by the caller: the two
        horizontal attitude errors are reset to that 1-sigma [rad] (their correlations dropped)."""
        self.f_prev = np.asarray(f_s, dtype=float).copy()
        self.w_prev = np.asarray(w_s, dtype=float).copy()
        if tilt_std is not None:
            P = self.kf.P.copy()
            P[TILT, :] = 0.0
            P[:, TILT] = 0.0
            P[TILT, TILT] = np.eye(2) * tilt_std**2
            self.kf.P = P
            if self.transitions is not None:
                self.transitions.zero_rows(TILT)
        self.check(where="IMU gap", t=self.t)

    def _diagnose(self, where: str, t: float) -> None:
        P = self.kf.P
        for name, val in (("p", self.x.p_n), ("v", self.x.v_n), ("phi", self.x.q_nb),
                          ("ba", self.x.b_a), ("bg", self.x.b_g)):
            if not np.all(np.isfinite(val)):
                raise FilterDivergence(t, name, f"non-finite nominal state after {where}")
        d = np.diag(P)
        for name, sl in BLOCKS.items():
            dd = d[sl]
            if not np.all(np.isfinite(dd)) or np.any(dd <= 0.0):
                raise FilterDivergence(t, name, f"covariance diagonal {dd} after {where}")
        if not np.all(np.isfinite(P)):
            raise FilterDivergence(t, "P", f"non-finite covariance after {where}")
        w, V = np.linalg.eigh(0.5 * (P + P.T))
        worst = int(np.argmax(np.abs(V[:, int(np.argmin(w))])))
        block = next((n for n, sl in BLOCKS.items() if sl.start <= worst < sl.stop), "clone")
        raise FilterDivergence(t, block, f"covariance not positive-definite (min eigenvalue {w.min():.3g}) "
                                         f"after {where}")

    # --- snapshot --------------------------------------------------------------------------------
    def snapshot(self) -> EsekfSnapshot:
        return EsekfSnapshot(self.t, self.x.copy(), self.kf.P.copy(), self.f_prev.copy(), self.w_prev.copy(),
                             [Clone(c.key, c.value.copy(), dict(c.data)) for c in self.clones],
                             self.w_lp.copy())

    def restore(self, s: EsekfSnapshot) -> None:
        self.t = s.t
        self.x = s.x.copy()
        self.kf = self._new_kf(s.P)
        self.f_prev = s.f_prev.copy()
        self.w_prev = s.w_prev.copy()
        self.w_lp = s.w_lp.copy()
        self.clones = [Clone(c.key, c.value.copy(), dict(c.data)) for c in s.clones]
