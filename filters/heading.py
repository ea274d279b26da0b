"""Attitude initialization and the GNSS heading: levelling at rest, the GNSS heading fit, "lost" detection
and re-alignment.

- :func:`triad`: C_nb from a specific force (default: at rest, up) and the axle direction at a given yaw.
- :func:`rest_alignment`: level, gyro bias and the initial covariance from the rest window at the start;
  :func:`initial_state`: the first filter state (with position from GNSS and the configured heading).
- :class:`HeadingAligner` (``heading="gnss"``): while the heading is unknown, each GNSS fix taken while
  every wheel IMU rolls forward (:meth:`HeadingAligner.motion`) is paired with the filter's antenna
  estimate; once a 2D rigid fit of that path to the fixes determines the heading offset (sigma, baseline
  and residual tests: :meth:`HeadingAligner._try_align`), the state and covariance are rotated about the
  vertical and normal GNSS updates begin. Until then the position comes from GNSS alone
  (:meth:`HeadingAligner.gnss_reference`, recorded in the history as ``aligning`` epochs). It also keeps
  the consecutive rejected fixes, decides from them whether the filter (not GNSS) is lost, and then
  restarts the alignment. Its state is one :class:`HeadingSnapshot`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.stats import chi2

from filters.config import TrackerConfig
from filters.esekf import ESEKF
from filters.history import TAG_ALIGNED, TAG_LOST, Event
from filters.measurements import ImuGeometry, point_position, vehicle_dcm
from filters.small import dcm1
from filters.state import BG, PHI, YAW, NominalState, V
from filters.state import P as POS
from recordings.conventions import dcm_to_quat, quat_to_dcm, rotvec_to_quat, wrap_angle
from recordings.model import Platform, Recording


def triad(f_b: np.ndarray, axle_b: np.ndarray, yaw: float, f_n: np.ndarray | None = None) -> np.ndarray:
    """C_nb from the specific force ``f_b`` matched exactly to ``f_n`` (default: up, at rest) and the
    axle matched as well as it can be to the horizontal direction left of ``yaw``."""
    u_b = f_b / np.linalg.norm(f_b)
    t2b = np.cross(u_b, axle_b)
    t2b /= np.linalg.norm(t2b)
    Mb = np.column_stack([u_b, t2b, np.cross(u_b, t2b)])
    u_n = np.array([0.0, 0.0, 1.0]) if f_n is None else f_n / np.linalg.norm(f_n)
    a_n = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    t2n = np.cross(u_n, a_n)
    t2n /= np.linalg.norm(t2n)
    Mn = np.column_stack([u_n, t2n, np.cross(u_n, t2n)])
    return Mn @ Mb.T


@dataclass
class RestAlignment:
    """The levelled attitude at the end of the rest window (sample index ``k0``) and the first P."""

    k0: int
    C_nb: np.ndarray
    b_g: np.ndarray
    P0: np.ndarray
    at_rest: bool


def rest_alignment(cfg: TrackerConfig, geom: ImuGeometry, t: np.ndarray, f: np.ndarray, w: np.ndarray,
                   yaw0: float) -> RestAlignment:
    """Level and wheel angle from the mean specific force over the first ``align_s`` (TRIAD with the
    axle direction, at heading ``yaw0``), gyro bias from the mean rate; P0 from ``cfg.init``."""
    k_al = max(int(np.searchsorted(t, t[0] + cfg.align_s, side="right")), 1)
    f_mean = f[:k_al].mean(axis=0)
    w_mean = w[:k_al].mean(axis=0)
    at_rest = bool(np.linalg.norm(w[:k_al] - w_mean, axis=1).max() <= cfg.rest_max_rate_dev_rps)
    b_g = w_mean.copy() if cfg.gyro_bias_from_rest else np.zeros(3)
    C_nb = triad(f_mean, geom.axle_b if geom.role == "wheel" else geom.C_bv[:, 1], yaw0)
    P0 = replace(cfg.init, yaw_std=max(cfg.init.yaw_std, 1e-6)).P0()
    if cfg.gyro_bias_from_rest:
        P0[BG, BG] = np.eye(3) * cfg.rest_gyro_bias_std**2
    return RestAlignment(k_al - 1, C_nb, b_g, P0, at_rest)


@dataclass
class InitialState:
    """The first filter state: at IMU sample ``k0`` (the end of the rest window), with its events."""

    k0: int
    x: NominalState
    P0: np.ndarray
    events: list[Event]


def truth_yaw_track(recording: Recording) -> tuple[np.ndarray, np.ndarray]:
    """Truth times and unwrapped ENU vehicle yaw [rad] (for interpolation), from truth yaw or q_nv."""
    tr = recording.truth
    if tr is None:
        raise ValueError("heading='truth' needs ground truth in the recording")
    if tr.yaw is not None:
        yaw = np.unwrap(np.asarray(tr.yaw, float))
    elif tr.q_nv is not None:
        C = quat_to_dcm(np.asarray(tr.q_nv, float))
        yaw = np.unwrap(np.arctan2(C[:, 1, 0], C[:, 0, 0]))
    else:
        raise ValueError("heading='truth' needs truth yaw or q_nv")
    return np.asarray(tr.t, float), yaw


def _truth_yaw(recording: Recording, t: float) -> float:
    t_tr, yaw = truth_yaw_track(recording)
    return float(wrap_angle(np.interp(t, t_tr, yaw)))


def initial_state(cfg: TrackerConfig, geom: ImuGeometry, recording: Recording, t: np.ndarray,
                  f: np.ndarray, w: np.ndarray) -> InitialState:
    """Attitude and gyro bias from the rest window (:func:`rest_alignment`), heading from
    ``cfg.heading`` (``"gnss"``: 0, arbitrary until :class:`HeadingAligner` finds it), position from the
    latest GNSS fix at the end of the window (antenna lever arm removed), else from truth."""
    k0 = max(int(np.searchsorted(t, t[0] + cfg.align_s, side="right")), 1) - 1
    t0 = float(t[k0])
    if cfg.heading == "gnss":
        yaw0 = 0.0
    elif cfg.heading == "truth":
        yaw0 = _truth_yaw(recording, t0)
    else:
        yaw0 = float(cfg.initial_yaw)  # type: ignore[arg-type]
    ra = rest_alignment(cfg, geom, t, f, w, yaw0)
    events = [] if ra.at_rest else [Event(t0, "alignment window is not at rest", "WARN")]
    x = NominalState(np.zeros(3), np.zeros(3), dcm_to_quat(ra.C_nb), np.zeros(3), ra.b_g)
    g = recording.gnss
    if g is not None and len(g):
        k = max(int(np.searchsorted(np.asarray(g.t, float), t0, side="right")) - 1, 0)
        p_ant, _ = point_position(x, geom, geom.antenna_v)
        x.p_n = np.asarray(g.p_n[k], dtype=float) - p_ant
    elif recording.truth is not None:
        tr = recording.truth
        p_ref = np.array([np.interp(t0, tr.t, tr.p_n[:, a]) for a in range(3)])
        x.p_n = p_ref - point_position(x, geom, np.zeros(3))[0]
        events.append(Event(t0, "no GNSS fix: position from truth", "WARN"))
    if cfg.heading == "gnss":
        events.append(Event(t0, "filter initialized, heading unknown: aligning with GNSS "
                                "(wheel speed + NHC aiding until aligned)"))
    else:
        msg = f"{math.degrees(yaw0):.1f} deg, sigma {math.degrees(cfg.init.yaw_std):.1f} deg"
        events.append(Event(t0, f"filter initialized ({cfg.heading} heading {msg})"))
    return InitialState(ra.k0, x, ra.P0, events)


def wheel_geometries(platform: Platform, imu_id: str) -> dict[str, ImuGeometry]:
    """The geometry of every wheel IMU of the platform other than ``imu_id`` (their spin is a speed)."""
    out = {}
    for spec in platform.imus:
        if spec.id != imu_id and spec.role == "wheel":
            out[spec.id] = ImuGeometry.from_platform(platform, spec.id)
    return out


def mean_wheel_speed(geom: ImuGeometry, t: np.ndarray, w: np.ndarray, t0: float, t1: float) -> float | None:
    """Mean forward speed [m/s] of a wheel over ``(t0, t1]`` from its IMU's spin (raw rate about the axle
    x rolling radius); None without finite samples there."""
    a, b = int(np.searchsorted(t, t0, side="right")), int(np.searchsorted(t, t1, side="right"))
    if b <= a:
        return None
    spin = np.asarray(w[a:b], dtype=float) @ geom.axle_b
    spin = spin[np.isfinite(spin)]
    return None if spin.size == 0 else geom.radius * float(spin.mean())


@dataclass(frozen=True)
class PathFit:
    """The 2D rigid fit (Kabsch) of the dead-reckoned antenna path ``q_i`` to the fixes ``p_i`` while the
    heading is unknown: ``p = R(delta) (q - q_mean) + p_mean``. ``var_mean``: variance per horizontal axis
    of the fitted ``p_mean`` (``sigma^2 / n``); ``var_delta``: of ``delta`` (``sigma^2 / sum |q_i -
    q_mean|^2``), white fix errors of ``sigma`` per axis assumed (:func:`rigid_fit_2d`)."""

    delta: float
    q_mean: np.ndarray
    p_mean: np.ndarray
    var_mean: float
    var_delta: float

    def map(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A dead-reckoned point ``q`` (3,) mapped into n (horizontal part; z passes through) and its
        horizontal covariance (2, 2): the mean's plus the heading's, across ``q - q_mean``."""
        c, s = math.cos(self.delta), math.sin(self.delta)
        d = np.asarray(q, dtype=float)[:2] - self.q_mean[:2]
        r = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])
        # the exact moments of R(e) r for a Gaussian heading error e of variance v (not the linearization,
        # which fails while the course is barely known): mean exp(-v/2) r; across r |r|^2 (1 - exp(-2v))
        # / 2 (-> v |r|^2 for small v), along r |r|^2 ((1 + exp(-2v)) / 2 - exp(-v)) (-> v^2 |r|^2 / 2);
        # for v -> inf the ring of an unknown heading, |r|^2 / 2 each way
        v = self.var_delta
        k1, k2 = math.exp(-0.5 * v), math.exp(-2.0 * v)
        rr = float(r @ r)
        u = r / math.sqrt(rr) if rr > 0.0 else np.array([1.0, 0.0])
        perp = np.array([-u[1], u[0]])
        cov = (np.eye(2) * self.var_mean + rr * 0.5 * (1.0 - k2) * np.outer(perp, perp)
               + rr * (0.5 * (1.0 + k2) - k1 * k1) * np.outer(u, u))
        p = np.array([self.p_mean[0] + k1 * r[0], self.p_mean[1] + k1 * r[1], float(q[2])])
        return p, cov


def rigid_fit_2d(Q: np.ndarray, Pf: np.ndarray, sigma: float) -> PathFit | None:
    """The 2D rigid fit of points ``Q`` (n, 3) to ``Pf`` (n, 3) (rotation about the vertical and
    translation, least squares); None when ``Q`` has no horizontal spread."""
    qm, pm = Q.mean(axis=0), Pf.mean(axis=0)
    qc = Q[:, :2] - qm[:2]
    pc = Pf[:, :2] - pm[:2]
    spread2 = float(np.sum(qc * qc))
    if spread2 <= 0.0:
        return None
    H = qc.T @ pc
    delta = math.atan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1])
    return PathFit(delta, qm, pm, sigma**2 / len(Q), sigma**2 / spread2)


def aligned_covariance(P_prev: np.ndarray, R3: np.ndarray, fit: PathFit, p_n: np.ndarray, v_n: np.ndarray,
                       var_z: float, scale: float = 1.0) -> np.ndarray:
    """The error covariance (15, 15) of the state aligned by ``fit`` (``p_n``, ``v_n``: the aligned
    position and velocity; ``R3``: the rotation by the fit's ``delta`` about the vertical; ``P_prev``:
    the covariance before; ``var_z``: the height's variance, from the latest fix).

    The alignment maps the state by ``p = R(delta) (p_dr - q_mean) + p_mean``, ``v = R(delta) v_dr``,
    ``C_nb = R(delta) C_nb_dr``, and the fit's errors ``e = (d p_mean, d delta)`` (estimate minus truth)
    are white with ``diag(var_mean, var_mean, var_delta)`` (:func:`rigid_fit_2d`; ``p_mean`` and
    ``delta`` are uncorrelated because the centred lever arms sum to zero), independent of the filter's
    errors before (those came from wheel speed + NHC, not GNSS). To first order, with ``J = [[0, -1], [1,
    0]]`` (``d R(delta) r / d delta = J R(delta) r``) and the errors of ``filters.state``:

    - ``dp_h = d p_mean + J (p_h - p_mean) d delta`` (the lever from the fit's centroid to the current
      point: :meth:`PathFit.map`), ``dp_z`` from the fix (``var_z``, uncorrelated);
    - ``dv_h = R dv_dr,h + J v_h d delta``: the velocity turns with the heading;
    - ``psi_z = d delta``; the tilt and the biases keep their errors (tilt rotated by ``R``).

    The heading before was arbitrary: the parts of the other errors that were linear in the old heading
    error (e.g. the cross-track velocity) are exactly what the rotation removes, so the other states keep
    their covariance *given* the old heading (the Schur complement of its variance) rotated by ``R``;
    the old position is replaced. Then ``P = Rb P_cond Rb^T + G S G^T`` with ``G`` the columns above.
    ``scale`` (>= 1) multiplies ``S``: a fit whose residual chi-square per degree of freedom exceeds 1
    (fix errors wider or more correlated than their sigma, a path not quite rigid) is that much less
    certain (the Birge ratio); below 1 the fixes' own sigma stands (a small chi-square is chance).
    """
    if not scale >= 1.0:
        raise ValueError(f"aligned_covariance: scale must be >= 1, got {scale!r}")
    P = np.array(P_prev, dtype=float)
    n = P.shape[0]
    py = P[:, YAW].copy()
    if P[YAW, YAW] > 0.0:
        P -= np.outer(py, py) / P[YAW, YAW]  # given the old heading (its own row and column become 0)
    P[POS, :] = 0.0
    P[:, POS] = 0.0
    Rb = np.eye(n)
    for sl in (POS, V, PHI):
        Rb[sl, sl] = R3
    P = Rb @ P @ Rb.T
    d = np.asarray(p_n, dtype=float)[:2] - fit.p_mean[:2]
    v = np.asarray(v_n, dtype=float)[:2]
    G = np.zeros((n, 3))
    G[POS.start:POS.start + 2, 0:2] = np.eye(2)
    G[POS.start:POS.start + 2, 2] = (-d[1], d[0])
    G[V.start:V.start + 2, 2] = (-v[1], v[0])
    G[YAW, 2] = 1.0
    S = scale * np.diag([fit.var_mean, fit.var_mean, fit.var_delta])
    P += G @ S @ G.T
    P[POS.start + 2, POS.start + 2] = var_z
    return 0.5 * (P + P.T)


@dataclass(frozen=True)
class AlignmentFit:
    """What a GNSS heading alignment computed (exposed for offline use; the filter does not read it):
    the rotation ``delta`` about the vertical (``R3``) and translation ``T`` that map the dead-reckoned
    path onto the fixes (``p = R3 q + T``), the fit's 1-sigma of ``delta``, when it was accepted and
    how many fixes it kept."""

    t: float
    delta: float
    sigma: float
    T: np.ndarray
    n_fixes: int


@dataclass
class HeadingSnapshot:
    """Everything :class:`HeadingAligner` changes as the filter runs."""

    aligning: bool = False
    t_align_begin: float = 0.0
    t_aligned: float | None = None
    # (antenna estimate, fix, fix sigma E/N/U) of fixes taken while driving forward, while aligning
    pairs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)
    # consecutive rejected GNSS fixes: t, fix, innovation (horizontal), sigma
    rejected: list[tuple[float, np.ndarray, np.ndarray, float]] = field(default_factory=list)
    t_last_fix: float | None = None  # the previous fix while aligning (the motion is judged in between)
    # the antenna position while aligning, from GNSS alone: mean of the fixes of a standstill, else the
    # latest fix; its variance per axis; the standstill's fix count, sum of fixes and of their variances
    p_gnss: np.ndarray | None = None
    var_gnss: np.ndarray | None = None
    n_still: int = 0
    # the last standstill: mean of its fixes, their variance per axis, the dead-reckoned antenna point then
    still: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    sum_still: np.ndarray | None = None
    varsum_still: np.ndarray | None = None
    # (antenna estimate, fix, sigma) of the fixes taken while driving forward or standing since the last
    # break of the dead-reckoned path (an IMU gap), and their rigid fit, for gnss_reference (None: too few)
    ref_pairs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)
    ref_moving: int = 0  # how many of them were taken while driving
    fit: PathFit | None = None
    # what the first GNSS heading alignment computed (kept for offline smoothing, filters.smoother_align)
    first: AlignmentFit | None = None

    def copy(self) -> HeadingSnapshot:
        return replace(self, pairs=list(self.pairs), rejected=list(self.rejected),
                       ref_pairs=list(self.ref_pairs))


class HeadingAligner:
    """GNSS heading alignment, lost detection and re-alignment (see module doc); state in :attr:`s`.

    ``others``: the other wheel IMUs' geometries (:func:`wheel_geometries`); their spin, as the
    mechanized wheel's, says whether the vehicle drives forward."""

    def __init__(self, cfg: TrackerConfig, geom: ImuGeometry,
                 others: dict[str, ImuGeometry] | None = None) -> None:
        self.cfg = cfg
        self.geom = geom
        self.others = dict(others or {})
        self.s = HeadingSnapshot()

    @property
    def aligning(self) -> bool:
        return self.s.aligning

    @property
    def t_aligned(self) -> float | None:
        """When the heading became known (None while aligning for the first time)."""
        return self.s.t_aligned

    def snapshot(self) -> HeadingSnapshot:
        return self.s.copy()

    def restore(self, s: HeadingSnapshot) -> None:
        self.s = s.copy()

    def begin(self, t: float) -> None:
        """The heading is unknown from ``t`` on: collect fixes for the fit."""
        self.s = replace(HeadingSnapshot(), aligning=True, t_align_begin=t, t_aligned=self.s.t_aligned,
                         rejected=self.s.rejected, first=self.s.first)

    def known(self, t: float) -> None:
        """The heading is known at the start (given or from truth)."""
        self.s.t_aligned = t

    # --- motion and the GNSS-only position while aligning -----------------------------------------
    def motion(self, imu_t: np.ndarray, imu_w: np.ndarray, recording: Recording, t0: float,
               t1: float) -> str:
        """``"forward"`` when every wheel IMU (the mechanized one: samples ``imu_t`` / ``imu_w``; the
        recording's other wheel IMUs) turned forward at >= ``align_min_speed_mps`` on average over
        ``(t0, t1]``, ``"still"`` when every one turned slower than that either way, else ``"other"``
        (reversing, starting, or no samples)."""
        v_min = self.cfg.align_min_speed_mps
        speeds = [mean_wheel_speed(self.geom, imu_t, imu_w, t0, t1)]
        for imu_id, g in self.others.items():
            st = recording.imus.get(imu_id)
            if st is not None:
                speeds.append(mean_wheel_speed(g, np.asarray(st.t), np.asarray(st.w_s), t0, t1))
        u = np.array([v for v in speeds if v is not None])
        if u.size == 0 or speeds[0] is None:
            return "other"
        if np.all(u >= v_min):
            return "forward"
        return "still" if np.all(np.abs(u) < v_min) else "other"

    def _follow_gnss(self, p_fix: np.ndarray, std: np.ndarray, still: bool, q: np.ndarray) -> None:
        s = self.s
        var = np.asarray(std, dtype=float) ** 2
        if still:
            if s.n_still == 0:
                s.sum_still, s.varsum_still = np.zeros(3), np.zeros(3)
            assert s.sum_still is not None and s.varsum_still is not None
            s.n_still += 1
            s.sum_still = s.sum_still + p_fix
            s.varsum_still = s.varsum_still + var
            s.p_gnss, s.var_gnss = s.sum_still / s.n_still, s.varsum_still / s.n_still**2
            s.still = (s.p_gnss, s.var_gnss, np.array(q, dtype=float))
        else:
            s.n_still = 0
            s.p_gnss, s.var_gnss = np.array(p_fix, dtype=float), var

    def gnss_reference(self, x: NominalState | None = None, dt: float = 0.0
                       ) -> tuple[np.ndarray, np.ndarray, bool] | None:
        """While aligning: the reference point (vehicle origin) and its covariance (3, 3), and whether it
        moves with the state (True) or is held from the last fix (False). None before the first fix.

        From GNSS alone: the antenna estimate (:meth:`_follow_gnss`: the latest fix, or the mean of a
        standstill's fixes) minus the antenna's height; its horizontal offset, in an unknown direction,
        adds |offset|^2 / 2 per horizontal axis. With the state ``x`` (``dt`` = time - state time), once
        the vehicle has left a standstill: the standstill's mean, where the vehicle origin now is the
        dead-reckoned offset from the antenna then, ``d``, turned by the unknown heading (variance
        ``|d|^2 / 2`` per axis added), when that is the smaller variance (the first metres of a start,
        before the fit below knows the course: the latest fix alone would throw the standstill away).
        With a path fit (:class:`PathFit` of every fix so far taken while driving forward or standing, kept by
        :meth:`collect`): the dead-reckoned reference point mapped by the fit, when that is the smaller
        horizontal variance. The
        dead-reckoned path is right up to a rotation about the vertical and a translation (wheel speed +
        NHC), so every fix so far locates the current point, not only the newest: the fit's variance
        falls as ~``4 sigma^2 / n`` over ``n`` fixes, where the newest fix alone has ``sigma^2``."""
        s = self.s
        if s.p_gnss is None or s.var_gnss is None:
            return None
        ant = self.geom.antenna_v
        p = s.p_gnss - np.array([0.0, 0.0, ant[2]])
        P = np.diag(s.var_gnss)
        P[:2, :2] += np.eye(2) * 0.5 * float(ant[0] ** 2 + ant[1] ** 2)
        if x is None:
            return p, P, False
        q, _ = point_position(x, self.geom, np.zeros(3))
        q = q + x.v_n * dt
        if s.n_still == 0 and s.still is not None:  # moved off a standstill: from there, direction unknown
            m, var, q_ant = s.still
            d = q[:2] - q_ant[:2]
            var_h = var[:2] + 0.5 * float(d @ d)
            if var_h.sum() < np.trace(P[:2, :2]):
                P = P.copy()
                P[:2, :2] = np.diag(var_h)
                p = np.array([m[0], m[1], p[2]])
        if s.fit is None:
            return p, P, False
        pf, Pf = s.fit.map(q)
        if np.trace(Pf) >= np.trace(P[:2, :2]):
            return p, P, False
        P_fit = P.copy()
        P_fit[:2, :2] = Pf
        P_fit[:2, 2] = P_fit[2, :2] = 0.0
        return np.array([pf[0], pf[1], p[2]]), P_fit, True

    # --- alignment --------------------------------------------------------------------------------
    def collect(self, ekf: ESEKF, t: float, p_fix: np.ndarray, std: np.ndarray, imu_t: np.ndarray,
                imu_w: np.ndarray, recording: Recording) -> Event | None:
        """While aligning: follow the fix (:meth:`gnss_reference`); if the vehicle drove forward since the
        previous fix (:meth:`motion`), pair the fix with the filter's (yaw-unknown) antenna estimate and
        try to align."""
        s = self.s
        p_fix = np.asarray(p_fix, dtype=float)
        x = ekf.x
        q, _ = point_position(x, self.geom, self.geom.antenna_v)
        q = q + x.v_n * (t - ekf.t)
        t_prev = s.t_last_fix
        if t_prev is None and s.t_aligned is None:
            t_prev = self._rest_fixes(q, t, std, imu_t, imu_w, recording)
        s.t_last_fix = t
        mv = "other" if t_prev is None else self.motion(imu_t, imu_w, recording, t_prev, t)
        self._follow_gnss(p_fix, std, mv == "still", q)
        if mv == "other":
            return None
        ref = s.ref_pairs
        ref.append((q, p_fix, std))
        s.ref_moving += mv == "forward"
        if len(ref) > self.cfg.align_max_fixes:
            del ref[0]
        s.fit = rigid_fit_2d(np.array([a for a, _, _ in ref]), np.array([b for _, b, _ in ref]),
                             float(np.mean([c[0] for _, _, c in ref]))) if s.ref_moving >= 2 else None
        if mv != "forward":
            return None
        pairs = s.pairs
        pairs.append((q, p_fix, std))
        if len(pairs) > self.cfg.align_max_fixes:
            del pairs[0]
        return self._try_align(ekf, t)

    def _rest_fixes(self, q: np.ndarray, t: float, std: np.ndarray, imu_t: np.ndarray, imu_w: np.ndarray,
                    recording: Recording) -> float | None:
        """At the first fix of the first alignment: the fixes taken before it since the first IMU sample
        (the rest window, before the filter started), when every wheel stood still over that whole span,
        enter the standstill mean and the reference's path fit (paired with the antenna estimate ``q``:
        standing, the dead-reckoned point does not move). Fixes are causal information the filter had
        not used; without them the standstill mean starts from one fix at the filter start. They are
        taken with the first fix's sigma ``std`` (the per-fix choice is the Tracker's), fixes inside a
        configured GNSS outage are left out. Returns the last such fix's time (None: none, or not still)."""
        g = recording.gnss
        if g is None or len(g) == 0 or imu_t.size == 0:
            return None
        tg = np.asarray(g.t, dtype=float)
        t_imu0 = float(imu_t[0])
        idx = [i for i in np.flatnonzero((tg > t_imu0) & (tg < t))
               if not any(a <= tg[i] < b for a, b in self.cfg.gnss_outages)]
        if not idx or self.motion(imu_t, imu_w, recording, t_imu0, t) != "still":
            return None
        for i in idx:
            p = np.asarray(g.p_n[i], dtype=float)
            self._follow_gnss(p, std, True, q)
            self.s.ref_pairs.append((q, p, std))
        del self.s.ref_pairs[:-self.cfg.align_max_fixes]
        return float(tg[idx[-1]])

    def path_break(self, alignment: bool = True) -> None:
        """The dead-reckoned path is no longer rigid with the part before: the reference's path fit (and,
        with ``alignment``, the heading fit: after an IMU gap was bridged) starts again from the next fix."""
        if alignment:
            self.s.pairs = []
        self.s.ref_pairs = []
        self.s.ref_moving = 0
        self.s.fit = None
        self.s.still = None

    def _try_align(self, ekf: ESEKF, t: float) -> Event | None:
        """2D rigid fit (Kabsch) of the dead-reckoned antenna path to the fixes; align when it is
        determined.

        Wheel speed + NHC keep the filter's velocity right in the vehicle frame during alignment, so its
        path is the true path rotated by the unknown heading offset. The fit over the pairs (all taken
        while driving forward) gives the rotation ``delta`` and its 1-sigma ``sigma_h / sqrt(sum |q_i -
        q_mean|^2)``. It is accepted when that is below ``align_sigma`` (after ``align_timeout_s``: below
        ``align_timeout_max_sigma_rad``), the driven path is at least ``align_min_baseline_sigmas`` x
        ``sigma_h`` long (the sigma above assumes white fix errors; a short creep with many fixes would
        rest on that alone, while over 10 sigma an error of one sigma shared by all fixes, which averaging
        does not reduce, turns the course by at most 0.1 rad), and the residuals pass a chi-square
        test at ``align_fit_prob`` with 2n - 3 degrees of freedom (a path that is not rigid, e.g. the
        heading drifted during the baseline, is refused and its older half dropped).
        """
        cfg = self.cfg
        pairs = self.s.pairs
        if len(pairs) < cfg.align_min_fixes:
            return None
        Q = np.array([a for a, _, _ in pairs])
        Pf = np.array([b for _, b, _ in pairs])
        sig_h = float(np.mean([s[0] for _, _, s in pairs]))
        keep = np.ones(len(Q), dtype=bool)
        for _ in range(2):  # fit, drop fixes far off the fitted path, refit
            fit = rigid_fit_2d(Q[keep], Pf[keep], sig_h)
            if fit is None:
                return None
            used = keep  # the fixes of this fit
            qm, pm, delta = fit.q_mean, fit.p_mean, fit.delta
            spread2 = sig_h**2 / fit.var_delta
            R3 = quat_to_dcm(rotvec_to_quat(np.array([0.0, 0.0, delta])))
            T = pm - R3 @ qm
            res = np.linalg.norm((Q @ R3.T + T - Pf)[:, :2], axis=1)
            new_keep = res < cfg.align_outlier_sigmas * math.sqrt(2.0) * sig_h
            if new_keep.sum() < cfg.align_min_fixes or np.array_equal(new_keep, keep):
                break
            keep = new_keep
        n_keep = int(used.sum())
        dof = 2 * n_keep - 3
        fit_chi2 = float(np.sum(res[used] ** 2)) / sig_h**2
        scale = max(1.0, fit_chi2 / dof)  # residuals wider than the fixes' sigma: the fit is less certain
        sigma = math.sqrt(scale) * sig_h / math.sqrt(spread2)
        timeout = t - self.s.t_align_begin > cfg.align_timeout_s
        limit = cfg.align_timeout_max_sigma_rad if timeout else cfg.align_sigma
        baseline = float(np.sum(np.linalg.norm(np.diff(Q[used, :2], axis=0), axis=1)))
        if sigma > limit or baseline < cfg.align_min_baseline_sigmas * sig_h:
            return None
        if fit_chi2 > chi2.ppf(cfg.align_fit_prob, dof):
            del pairs[: len(pairs) // 2]
            self.path_break(alignment=False)  # not a rigid path: the reference's fit starts again too
            return None
        x = ekf.x
        # the fit gives the horizontal translation; the height from the latest fix (the dead-reckoned
        # height drifts freely while aligning, so the mean over the fit would be off by that drift)
        T[2] = Pf[-1, 2] - (R3 @ Q[-1])[2]
        x_new = NominalState(R3 @ x.p_n + T, R3 @ x.v_n, dcm_to_quat(R3 @ dcm1(x.q_nb)), x.b_a, x.b_g)
        P = aligned_covariance(ekf.P, R3, fit, x_new.p_n, x_new.v_n, float(pairs[-1][2][2]) ** 2, scale)
        ekf.reset(P, "GNSS heading alignment", t, x=x_new)
        t_aligned = self.s.t_aligned
        first = self.s.first or AlignmentFit(t, delta, sigma, T.copy(), n_keep)
        self.s = replace(HeadingSnapshot(), t_aligned=t if t_aligned is None else t_aligned,
                         rejected=self.s.rejected, first=first)
        used_txt = f"{n_keep} of {len(Q)} fixes, {baseline:.0f} m driven, chi2/dof {fit_chi2 / dof:.2f}"
        return Event(t, f"heading aligned from GNSS: rotated {math.degrees(delta):.1f} deg, "
                        f"sigma {math.degrees(sigma):.1f} deg ({used_txt})", tag=TAG_ALIGNED)

    # --- lost detection and re-alignment ------------------------------------------------------------
    def note_rejected(self, t: float, z: np.ndarray, innovation: np.ndarray, sigma: float) -> None:
        """A GNSS fix was rejected by the gate: keep it (the newest ``align_max_fixes``)."""
        rej = self.s.rejected
        rej.append((t, z[:2].copy(), innovation[:2].copy(), sigma))
        del rej[:-self.cfg.align_max_fixes]

    def clear_rejected(self) -> None:
        self.s.rejected = []

    def lost(self, t: float) -> bool:
        """Evidence that the filter (not GNSS) is wrong, from the consecutive rejected fixes.

        There must be ``lost_min_rejects`` of them and they must be consistent with each other: every
        step between consecutive ones is drivable (at most ``gnss_max_speed_mps`` plus
        ``lost_step_sigmas`` sigma of the two fixes), so they describe one path rather than scattered
        outliers. Then the filter is lost when its innovations drift (mean of the last three vs the first
        three differ by > ``lost_drift_sigmas`` sigma of a fix: the filter runs away from that path), or
        when the rejections have lasted ``realign_min_s`` (a constant offset: a GNSS jump shorter than
        that is bridged by dead reckoning, a longer one is taken as the filter's error)."""
        cfg = self.cfg
        rej = self.s.rejected
        if len(rej) < cfg.lost_min_rejects:
            return False
        tt = np.array([r[0] for r in rej])
        Z = np.array([r[1] for r in rej])
        Y = np.array([r[2] for r in rej])
        sig = np.array([r[3] for r in rej])
        step = np.linalg.norm(np.diff(Z, axis=0), axis=1)
        allowed = (cfg.gnss_max_speed_mps * np.diff(tt)
                   + cfg.lost_step_sigmas * np.sqrt(2.0) * np.hypot(sig[1:], sig[:-1]))
        if not np.all(step <= allowed):
            return False
        drift = float(np.linalg.norm(Y[-3:].mean(axis=0) - Y[:3].mean(axis=0)))
        return drift > cfg.lost_drift_sigmas * float(sig.mean()) or t - tt[0] >= cfg.realign_min_s

    def start_realign(self, ekf: ESEKF, t: float, n_rej: int) -> Event:
        """The filter lost GNSS (fixes rejected ``n_rej`` times in a row, e.g. after a long outage of a
        GNSS-only configuration): reset velocity to the wheel speed along the current axle heading,
        inflate P and redo the GNSS heading alignment (wheel speed + NHC aided; no history meanwhile)."""
        cfg, geom = self.cfg, self.geom
        x = ekf.x
        C_nv = vehicle_dcm(dcm1(x.q_nb), geom)
        u = geom.radius * float(geom.axle_b @ (ekf.w_prev - x.b_g))
        x.v_n = C_nv @ np.array([u, 0.0, 0.0])
        P = ekf.P.copy()
        P[POS.start:V.stop, :] = 0.0
        P[:, POS.start:V.stop] = 0.0
        P[POS, POS] = np.eye(3) * cfg.realign_pos_std_m**2
        P[V, V] = np.eye(3) * cfg.realign_vel_std_mps**2
        P[YAW, :] = 0.0
        P[:, YAW] = 0.0
        P[YAW, YAW] = cfg.realign_yaw_std_rad**2
        ekf.reset(P, "re-alignment", t)
        self.clear_rejected()
        self.begin(t)
        return Event(t, f"GNSS rejected {n_rej} times in a row: filter lost, re-aligning the "
                        "heading with GNSS (wheel speed + NHC aiding)", "WARN", TAG_LOST)
