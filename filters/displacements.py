"""Displacement measurements (WMINet's output as plain arrays) and their window bookkeeping.

:class:`DisplacementFixes` is the source (filters never imports wminet); :class:`DisplacementWindows`
turns each window into a filter update, in one of three readings:

- absolute, anchor ``"dr"`` (the paper's text, eq. 2dpos21): WMINet's own dead-reckoning branch
  :class:`DrChain`, ``x_i = x_{i-1} + dx_i``, started at the filter's wheel-centre estimate at the first
  window and never reset by the filter (optionally re-started there every ``reanchor_s`` seconds, and
  after a break in the tiling of the windows); vehicle-frame displacements are rotated into ENU with the
  filter's heading at each window's frame time (or, for an upper bound only, the true heading). The
  measurement is the chain's position ``z = [x_k, y_k]``, an independent sensor, with the covariance
  :meth:`DrChain.covariance` (grows with the chain) times the inflation K;
- absolute, anchor ``"filter"``: the filter's own window-start estimate plus the displacement (the
  displacement is then effectively a relative measurement whose start is treated as exact);
- relative: a stochastic clone of the window start in the filter state.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np

from filters.esekf import ESEKF
from filters.kernels import point_position_wheel
from filters.measurements import (
    ImuGeometry,
    Measurement,
    relative_displacement,
    rot2,
    vehicle_dcm,
    vehicle_yaw,
    vehicle_yaw_jacobian,
    wheel_centre_xy,
    wminet_position,
    wminet_position_vehicle,
)
from filters.output_kernels import window_mark_wheel
from filters.small import dcm1
from filters.state import N_ERR, V

_ZERO3 = np.zeros(3)  # the tracked point itself (no vehicle-frame offset); never written


@dataclass(frozen=True)
class DisplacementFixes:
    """Plain-array displacement measurements of the filter IMU's wheel centre (e.g. from WMINet).

    t_start, t_end (N,): window start / end [s]; d (N, 2): displacement over the window [m], in ``frame``
    ``"n"`` (east, north) or ``"v"`` (forward, left in the level vehicle frame at ``t_frame``, default
    ``t_start``); cov (N, 2, 2) optional 1-sigma^2 in the same frame [m^2].
    """

    t_start: np.ndarray
    t_end: np.ndarray
    d: np.ndarray
    frame: Literal["n", "v"] = "n"
    cov: np.ndarray | None = None
    t_frame: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.t_start)
        if self.frame not in ("n", "v"):
            raise ValueError(f"DisplacementFixes.frame must be 'n' or 'v', got {self.frame!r}")
        if np.shape(self.t_end) != (n,) or np.shape(self.d) != (n, 2):
            raise ValueError("DisplacementFixes: t_start (N,), t_end (N,), d (N, 2) required")
        if n and np.any(np.asarray(self.t_end) <= np.asarray(self.t_start)):
            raise ValueError("DisplacementFixes: every window needs t_end > t_start")
        if self.cov is not None and np.shape(self.cov) != (n, 2, 2):
            raise ValueError("DisplacementFixes.cov must be (N, 2, 2)")
        if self.t_frame is not None and np.shape(self.t_frame) != (n,):
            raise ValueError("DisplacementFixes.t_frame must be (N,)")

    def __len__(self) -> int:
        return len(self.t_start)


class Mark(NamedTuple):
    """The filter at a window start (or frame time): wheel centre (2,) [m], vehicle yaw [rad], its
    1-sigma [rad] and the wheel centre's horizontal covariance (2, 2) [m^2]."""

    p_xy: np.ndarray
    yaw: float
    yaw_std: float
    P_xy: np.ndarray


@dataclass
class DrChain:
    """WMINet's dead-reckoning branch (anchor ``"dr"``): the wheel centre ``p`` at time ``t`` and the
    terms of its covariance since the anchor time ``t_anchor``.

    Error model (:meth:`covariance`), every term an independent error of the chain:

    ``R_k = P_anchor + sum_i C_i R_i C_i^T + (sum_i sigma_yaw,i |d_i|)^2 I``

    - ``P_anchor``: the filter's wheel-centre covariance at the anchor (the chain starts on an estimate);
    - ``R_i``: window i's displacement covariance (the network's, else ``wminet_std^2 I``), rotated into
      ENU with the chain heading ``C_i`` (random per window: the variances add);
    - the heading term: window i's displacement is rotated with a heading of 1-sigma ``sigma_yaw,i``
      (the filter's, at the frame time), a transverse error ``sigma_yaw,i |d_i|``. Heading errors are
      slow (a filter heading bias holds for minutes), so they are taken as fully correlated: the
      sigmas add linearly, i.e. ``sigma_yaw x distance since the anchor`` for a constant sigma. Along a
      curved path the direction of the summed transverse error is not known: it is put on both axes.
    """

    p: np.ndarray
    t: float
    t_anchor: float
    P_anchor: np.ndarray
    R_sum: np.ndarray
    yaw_len: float  # sum of sigma_yaw,i |d_i| since the anchor [m]

    @classmethod
    def anchored(cls, mark: Mark, t: float) -> DrChain:
        """A chain started at the filter's estimate ``mark`` at time ``t``."""
        return cls(mark.p_xy.copy(), t, t, mark.P_xy.copy(), np.zeros((2, 2)), 0.0)

    def step(self, d_n: np.ndarray, R_n: np.ndarray, yaw_std: float, t_end: float) -> None:
        """Add one window: displacement ``d_n`` (ENU) with covariance ``R_n``, rotated with a heading of
        1-sigma ``yaw_std``, ending at ``t_end`` (eq. 2dpos21: x_i = x_{i-1} + dx_i)."""
        self.p = self.p + d_n
        self.R_sum = self.R_sum + R_n
        self.yaw_len += yaw_std * float(np.hypot(d_n[0], d_n[1]))
        self.t = t_end

    def covariance(self) -> np.ndarray:
        """The chain position's covariance (2, 2) [m^2] (class docstring)."""
        return self.P_anchor + self.R_sum + self.yaw_len**2 * np.eye(2)

    def copy(self) -> DrChain:
        return DrChain(self.p.copy(), self.t, self.t_anchor, self.P_anchor.copy(), self.R_sum.copy(),
                       self.yaw_len)


@dataclass
class WindowsSnapshot:
    """A restorable copy of :class:`DisplacementWindows`: its marks and its chain."""

    marks: dict[int, Mark]
    chain: DrChain | None


#: Consecutive windows closer than this tile the time axis (the chain continues across them) [s].
_TILE_TOL_S = 1e-6


class DisplacementWindows:
    """Bookkeeping of the displacement windows: the filter at each window start (a :class:`Mark`; in
    relative mode also a clone of its wheel centre in the filter), the dead-reckoning chain (anchor
    ``"dr"``), and at the window end the measurement of the current reading. Its state is
    :attr:`marks` and :attr:`chain`.

    ``reanchor_s`` (> 0): the chain restarts at the filter's estimate at the first window starting this
    long after its anchor. ``truth_yaw`` ``(t, unwrapped yaw)``: rotate the chain's vehicle-frame
    displacements with the true heading instead of the filter's (an upper bound for evaluations only).
    """

    def __init__(self, fixes: DisplacementFixes, geom: ImuGeometry, wminet_std: float,
                 reanchor_s: float = 0.0, truth_yaw: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.fixes = fixes
        self.geom = geom
        self.wminet_std = wminet_std
        self.reanchor_s = float(reanchor_s)
        self.truth_yaw = truth_yaw
        self.marks: dict[int, Mark] = {}
        self.chain: DrChain | None = None

    def snapshot(self) -> WindowsSnapshot:
        return WindowsSnapshot({k: _copy_mark(v) for k, v in self.marks.items()},
                               None if self.chain is None else self.chain.copy())

    def restore(self, snap: WindowsSnapshot) -> None:
        self.marks = {k: _copy_mark(v) for k, v in snap.marks.items()}
        self.chain = None if snap.chain is None else snap.chain.copy()

    def _R(self, i: int, yaw: float | None, r_scale: float) -> np.ndarray:
        fx = self.fixes
        R = np.asarray(fx.cov[i], dtype=float) if fx.cov is not None else np.eye(2) * self.wminet_std**2
        if yaw is not None:
            C = rot2(yaw)
            R = C @ R @ C.T
        return R * r_scale

    def start(self, ekf: ESEKF, t: float, i: int, clone: bool) -> None:
        """Remember the filter at a window start (or frame time, ``i >= len``); with ``clone`` (relative
        mode, WMINet on) also clone the wheel centre into the filter state."""
        x, geom = ekf.x, self.geom
        dt = t - ekf.t
        if geom.role == "wheel":  # the whole mark in one compiled call (the same quantities as below)
            mk = window_mark_wheel(x.p_n, x.v_n, x.q_nb, ekf.kf.P, geom.lever_b, geom.axle_b, dt)
            self.marks[i] = Mark(mk[0:2], float(mk[2]), math.sqrt(max(float(mk[3]), 0.0)),
                                 mk[4:8].reshape(2, 2))
            if i < len(self.fixes) and clone:
                H_c = point_position_wheel(x.p_n, x.q_nb, geom.lever_b, geom.axle_b, _ZERO3)[1]
                ekf.add_clone(f"wm{i}", mk[0:2], -H_c[:2], {"t": t})
            return
        p_xy, H = wheel_centre_xy(x, geom)
        C_nv = vehicle_dcm(dcm1(x.q_nb), geom)
        p_xy = p_xy + x.v_n[:2] * dt
        yaw = math.atan2(C_nv[1, 0], C_nv[0, 0])
        P = ekf.P[:N_ERR, :N_ERR]
        J_yaw = vehicle_yaw_jacobian(x, geom)[1]
        yaw_std = math.sqrt(max(float(J_yaw @ P @ J_yaw), 0.0))
        self.marks[i] = Mark(p_xy, yaw, yaw_std, H @ P @ H.T)
        if i < len(self.fixes) and clone:
            ekf.add_clone(f"wm{i}", p_xy, -H, {"t": t})

    def _frame_mark(self, i: int, start_mark: Mark) -> Mark | None:
        """The filter at the frame time of window i (its start unless ``t_frame`` is given)."""
        fx = self.fixes
        return start_mark if fx.t_frame is None else self.marks.get(i + len(fx))

    def _chain_step(self, i: int, mark: Mark, frame: Mark | None) -> DrChain | None:
        """Advance the chain by window i (restarting it at ``mark`` first when it is new, broken or due
        for re-anchoring); None when a vehicle-frame window has no frame-time heading."""
        fx = self.fixes
        t0, t1 = float(fx.t_start[i]), float(fx.t_end[i])
        c = self.chain
        if (c is None or abs(t0 - c.t) > _TILE_TOL_S
                or (self.reanchor_s > 0 and t0 - c.t_anchor >= self.reanchor_s - _TILE_TOL_S)):
            c = self.chain = DrChain.anchored(mark, t0)
        d = np.asarray(fx.d[i], dtype=float)
        if fx.frame == "n":
            c.step(d, self._R(i, None, 1.0), 0.0, t1)
            return c
        if frame is None:
            self.chain = None
            return None
        if self.truth_yaw is None:
            yaw, yaw_std = frame.yaw, frame.yaw_std
        else:
            t_f = t0 if fx.t_frame is None else float(fx.t_frame[i])
            yaw, yaw_std = float(np.interp(t_f, *self.truth_yaw)), 0.0
        c.step(rot2(yaw) @ d, self._R(i, yaw, 1.0), yaw_std, t1)
        return c

    def end(self, ekf: ESEKF, t: float, i: int, enabled: bool, relative: bool, anchor: str, r_scale: float,
            update: Callable[[Measurement], object]) -> None:
        """Window i ends at ``t``: advance the chain (absolute mode, anchor ``"dr"``, also while the
        updates are off), pass the window's measurement to ``update`` (when ``enabled`` and its start was
        seen), then forget the window's mark and clone."""
        fx = self.fixes
        key = f"wm{i}"
        has_clone = any(c.key == key for c in ekf.clones)
        mark = self.marks.pop(i, None)
        try:
            chain = None
            if relative or anchor != "dr":
                self.chain = None
            elif mark is not None:
                chain = self._chain_step(i, mark, self._frame_mark(i, mark))
            if not enabled or mark is None:
                return
            frame = self._frame_mark(i, mark)
            yaw = None if fx.frame == "n" or frame is None else frame.yaw
            if fx.frame == "v" and yaw is None:
                return
            d = np.asarray(fx.d[i], dtype=float)
            x = ekf.x
            dt = t - ekf.t
            if relative:
                if not has_clone:
                    return
                col, c = ekf.clone_index(key)
                d_n = d if yaw is None else rot2(yaw) @ d
                m = relative_displacement(x, self.geom, c.value, col, ekf.dim, d_n, self._R(i, yaw, r_scale))
            elif chain is not None:  # the paper's position update with the dead-reckoning branch's position
                m = wminet_position(x, self.geom, chain.p, chain.covariance() * r_scale)
            elif yaw is None:  # anchor "filter", frame "n": the plain position update
                m = wminet_position(x, self.geom, mark.p_xy + d, self._R(i, None, r_scale))
            else:  # anchor "filter", frame "v": the fix depends on the heading (H has the attitude term)
                dyaw = vehicle_yaw(x.q_nb, self.geom) - yaw
                m = wminet_position_vehicle(x, self.geom, mark.p_xy, d, dyaw, self._R(i, yaw, r_scale))
            m.h = m.h + x.v_n[:2] * dt  # the state is at ekf.t, the window ends at t
            if not relative:
                m.H[0, V.start] -= dt
                m.H[1, V.start + 1] -= dt
            update(m)
        finally:
            if has_clone:
                ekf.drop_clone(key)
            if fx.t_frame is not None:
                self.marks.pop(i + len(fx), None)


def _copy_mark(m: Mark) -> Mark:
    return Mark(m.p_xy.copy(), m.yaw, m.yaw_std, m.P_xy.copy())
