"""Measurement models of the filter: ``h(x)``, ``H`` and ``R`` for every update kind.

All Jacobians follow :mod:`filters.state`: ``H = d h(inject(x_hat, dx)) / d dx`` at ``dx = 0`` so that
``z - h(x_hat) ~ H dx + noise``. Each model is pure (numpy in, numpy out) and has a finite-difference
test.

Geometry of a wheel IMU: the IMU (body frame b = sensor frame s) spins with its wheel. Its mounting
``C_ws`` and lever arm ``l_w`` (IMU origin relative to the wheel centre, in w) are fixed, so the wheel
centre is ``p_c = p - C_nb l_b`` with ``l_b = C_ws^T l_w``. The vehicle frame is not rigidly attached to
the spinning sensor, but its heading follows from the axle: the axle (wheel-frame y, left) is
``a_b = C_ws^T e_y`` in the sensor frame, ``a_n = C_nb a_b``, and the vehicle axes are taken as
``y_v = a_n``, ``x_v = a_n x e_z / |a_n x e_z|`` (forward), ``z_v = x_v x y_v``. (Pitch about the axle is
indistinguishable from wheel rotation and is taken as zero.) A point fixed on the vehicle at ``x_v``
(e.g. the GNSS antenna) is ``p_c + C_nv (x_v - c_v)`` with ``c_v`` the wheel centre in v.

Other wheels (:class:`OtherWheel`): the vehicle is rigid, so the centre of wheel j moves at
``v_j = v_c + omega_n x C_nv d_v`` with ``d_v = c_j - c_self`` (wheel centres in v) and ``omega_n`` the
vehicle's angular rate: the mechanized IMU's corrected rate without its component about the own axle,
``omega_n = C_nb (I - a_b a_b^T)(w_raw - b_g)``. Removing the whole axle component also removes the
vehicle's pitch rate (about the same axis), which moves ``v_j`` only vertically for a wheel at the same
height: the forward and lateral components used below are exact. Resolved in v this is
``u_j = C_nv^T v_c + omega_v x d_v`` (``omega_v = C_nv^T omega_n``). A non-steered wheel rolls along
``x_v``: its spin times radius is ``u_j[0]``; a steered wheel rolls along its own (unknown) heading: its
spin times radius is the horizontal speed ``sign(u_j[0]) |u_j[0:2]|``.

The hub sensor's true spin axis is off ``a_b`` by its axle tilt (0.3-1.5 deg on the WID car's DOTs): with
the filter's tilt states (:class:`AxleTilt`) the vehicle frame is built from the tilted axle instead (GNSS
lever here; the wheel epoch's rows in :mod:`filters.wheel_kernels`).

For a chassis IMU the same formulas hold with ``C_nv = C_nb C_vs^T`` and the tracked point being the
vehicle origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np

from filters.kernels import (
    d_vehicle_times_wheel,
    d_vehicle_transpose_times_wheel,
    point_position_wheel,
    point_position_wheel_tilted,
    vehicle_dcm_wheel,
)
from filters.small import cross1, dcm1, skew1
from filters.state import BG, N_ERR, PHI, NominalState, P, V
from recordings.model import GnssStream, Platform

E_Z = np.array([0.0, 0.0, 1.0])
_SKEW_EZ = skew1(E_Z)
_I3 = np.eye(3)
_H_POINT = np.zeros((3, N_ERR))
_H_POINT[:, P] = -_I3


@dataclass(frozen=True)
class ImuGeometry:
    """Where the mechanized IMU sits relative to the vehicle.

    role: "wheel" or "chassis"; lever_b: IMU origin relative to the tracked point (wheel centre or
    vehicle origin) in the body frame [m]; axle_b: the axle direction in the body frame (wheel role);
    C_bv: vehicle -> body rotation (chassis role); point_v: the tracked point in the vehicle frame;
    antenna_v: GNSS antenna in the vehicle frame; radius: wheel rolling radius [m] (0 for chassis).
    """

    role: Literal["wheel", "chassis"]
    lever_b: np.ndarray
    axle_b: np.ndarray
    C_bv: np.ndarray
    point_v: np.ndarray
    antenna_v: np.ndarray
    radius: float

    @cached_property
    def tilt_basis(self) -> np.ndarray:
        """(2, 3) :func:`axle_basis` of ``axle_b``, computed once (the wheel epoch and every GNSS fix read
        it; ~0.1 ms a call)."""
        return np.array(axle_basis(self.axle_b))

    @classmethod
    def from_platform(cls, platform: Platform, imu_id: str) -> ImuGeometry:
        spec = platform.imu(imu_id)
        C_mount = np.asarray(spec.C_mount, dtype=float)
        lever_b = C_mount.T @ np.asarray(spec.lever_arm, dtype=float)
        antenna_v = np.asarray(platform.gnss_antenna_v, dtype=float)
        if spec.role == "wheel":
            if spec.wheel is None:
                raise ValueError(f"wheel IMU {imu_id!r} names no wheel")
            wheel = platform.wheel(spec.wheel)
            return cls("wheel", lever_b, C_mount.T @ np.array([0.0, 1.0, 0.0]), C_mount.T,
                       np.asarray(wheel.center_v, dtype=float), antenna_v, float(wheel.radius))
        # chassis: C_mount = C_vs, lever arm = sensor origin in v relative to the vehicle origin.
        return cls("chassis", lever_b, C_mount.T @ np.array([0.0, 1.0, 0.0]), C_mount.T,
                   np.zeros(3), antenna_v, 0.0)


@dataclass(frozen=True)
class OtherWheel:
    """A wheel IMU other than the mechanized one, as seen from the mechanized wheel.

    imu_id: its stream; d_v: its wheel centre minus the mechanized wheel's centre, vehicle frame [m];
    axle_s: its axle in its own sensor frame (``C_ws^T e_y``); radius [m]; steered: see the module doc.
    """

    imu_id: str
    d_v: np.ndarray
    axle_s: np.ndarray
    radius: float
    steered: bool

    @classmethod
    def from_platform(cls, platform: Platform, own_imu: str, imu_id: str) -> OtherWheel:
        own, spec = platform.imu(own_imu), platform.imu(imu_id)
        if own.wheel is None or spec.wheel is None:
            raise ValueError(f"other-wheel speed needs wheel IMUs, got {own_imu!r} and {imu_id!r}")
        if spec.wheel == own.wheel:
            raise ValueError(f"IMU {imu_id!r} is on the mechanized wheel {own.wheel!r}")
        w, w0 = platform.wheel(spec.wheel), platform.wheel(own.wheel)
        d_v = np.asarray(w.center_v, dtype=float) - np.asarray(w0.center_v, dtype=float)
        axle_s = np.asarray(spec.C_mount, dtype=float).T @ np.array([0.0, 1.0, 0.0])
        return cls(imu_id, d_v, axle_s, float(w.radius), bool(w.steered))


def axle_basis(axle_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors across the nominal axle ``axle_b`` (body frame): the axes of the axle tilt."""
    a = axle_b / np.linalg.norm(axle_b)
    ref = np.eye(3)[int(np.argmin(np.abs(a)))]
    e1 = np.cross(a, ref)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)


@dataclass(frozen=True)
class AxleTilt:
    """The mechanized wheel IMU's axle tilt as the filter holds it (the augmented states ``axle_tilt_1/2``
    of :mod:`filters.odometry`): the hub sensor's true spin axis is ``a_t = (a_b + E^T eps) / |.|`` with
    ``E`` (2, 3) the rows of :func:`axle_basis` and ``eps`` (2,) [rad], at columns ``cols`` (2,) of the
    filter's error state of dimension ``dim`` (error estimate - truth, as every augmented parameter).

    Every measurement that reads the vehicle frame from the axle (the NHC, the wheel speeds, a
    vehicle-fixed point such as the GNSS antenna) then uses ``a_t`` and carries the tilt's columns.
    """

    basis: np.ndarray
    eps: np.ndarray
    cols: np.ndarray
    dim: int

    def full_width(self, H: np.ndarray) -> np.ndarray:
        """``H`` (m, 15 + 2) of a model with the tilt as the filter's (m, dim)."""
        Hf = np.zeros((H.shape[0], self.dim))
        Hf[:, :N_ERR] = H[:, :N_ERR]
        Hf[:, self.cols] = H[:, N_ERR:]
        return Hf


@dataclass
class Measurement:
    """One linearized measurement: ``z``, predicted ``h``, Jacobian ``H`` (m, 15 or more), noise ``R``."""

    kind: str
    z: np.ndarray
    h: np.ndarray
    H: np.ndarray
    R: np.ndarray


# --- vehicle frame from the axle -------------------------------------------------------------------
def vehicle_dcm(C_nb: np.ndarray, geom: ImuGeometry) -> np.ndarray:
    """``C_nv`` (3, 3) implied by the IMU attitude (see the module docstring)."""
    if geom.role == "chassis":
        return C_nb @ geom.C_bv
    return vehicle_dcm_wheel(C_nb, geom.axle_b)


def _axle_derivs(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """x(a), z(a) of the vehicle frame and their derivatives d x / d a, d z / d a, as matrices.

    The readable reference of the compiled entry-wise form (``filters.kernels._axle_frame_derivs``) that
    the Jacobians use; the tests compare the two."""
    ax, ay, _ = a.tolist()
    nu = math.hypot(ay, ax)
    x = np.array([ay / nu, -ax / nu, 0.0])
    dx = (_I3 - np.outer(x, x)) @ (_SKEW_EZ * (-1.0 / nu))
    z = cross1(x, a)
    dz = -skew1(a) @ dx + skew1(x)
    return x, z, dx, dz


def d_vehicle_times(C_nb: np.ndarray, geom: ImuGeometry, L_v: np.ndarray) -> np.ndarray:
    """Jacobian (3, 3) of ``C_nv L_v`` with respect to the attitude error psi."""
    if geom.role == "chassis":
        return skew1(C_nb @ geom.C_bv @ L_v)
    return d_vehicle_times_wheel(C_nb, geom.axle_b, np.asarray(L_v, dtype=float))


def d_vehicle_transpose_times(C_nb: np.ndarray, geom: ImuGeometry, w_n: np.ndarray) -> np.ndarray:
    """Jacobian (3, 3) of ``C_nv^T w_n`` (w_n held fixed) with respect to psi."""
    if geom.role == "chassis":
        return -(C_nb @ geom.C_bv).T @ skew1(w_n)
    return d_vehicle_transpose_times_wheel(C_nb, geom.axle_b, np.asarray(w_n, dtype=float))


def vehicle_yaw(q_nb: np.ndarray, geom: ImuGeometry) -> float:
    """ENU yaw of the vehicle x axis implied by the IMU attitude [rad]."""
    C = vehicle_dcm(dcm1(q_nb), geom)
    return float(np.arctan2(C[1, 0], C[0, 0]))


# --- points -----------------------------------------------------------------------------------------
def point_position(
    x: NominalState, geom: ImuGeometry, x_v: np.ndarray | None = None, tilt: AxleTilt | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) of a vehicle-fixed point and its Jacobian (3, 15).

    ``x_v`` None: the tracked point itself (wheel centre / vehicle origin); otherwise the point at
    ``x_v`` in the vehicle frame (e.g. the reference point ``0`` or the antenna). ``tilt`` (wheel IMU):
    the vehicle frame from the tilted axle, the Jacobian (3, ``tilt.dim``) with the tilt's columns.
    """
    if geom.role == "wheel":  # compiled (filters.kernels), the same formulas as below
        L = np.zeros(3) if x_v is None else np.asarray(x_v, dtype=float) - geom.point_v
        if tilt is not None:
            p, H = point_position_wheel_tilted(x.p_n, x.q_nb, geom.lever_b, geom.axle_b, tilt.basis, tilt.eps,
                                               L)
            return p, tilt.full_width(H)
        return point_position_wheel(x.p_n, x.q_nb, geom.lever_b, geom.axle_b, L)[:2]
    C_nb = dcm1(x.q_nb)
    w = C_nb @ geom.lever_b
    p = x.p_n - w
    H = _H_POINT.copy()  # -I in the position columns
    w0, w1, w2 = w.tolist()
    H[:, PHI] = ((0.0, w2, -w1), (-w2, 0.0, w0), (w1, -w0, 0.0))  # -[w x]
    if x_v is not None:
        L = np.asarray(x_v, dtype=float) - geom.point_v
        if L.any():
            p = p + vehicle_dcm(C_nb, geom) @ L
            H[:, PHI] += d_vehicle_times(C_nb, geom, L)
    return p, H


def point_velocity(x: NominalState, geom: ImuGeometry, w_raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Velocity (3,) in n of the tracked point (wheel centre) and its Jacobian (3, 15).

    ``v_c = v - C_nb (w_b x l_b)`` with ``w_b = w_raw - b_g`` the corrected rate at the current sample.
    """
    C_nb = dcm1(x.q_nb)
    w_b = np.asarray(w_raw, dtype=float) - x.b_g
    s = C_nb @ cross1(w_b, geom.lever_b)
    v = x.v_n - s
    H = np.zeros((3, N_ERR))
    H[:, V] = -_I3
    H[:, PHI] = -skew1(s)
    H[:, BG] = -C_nb @ skew1(geom.lever_b)
    return v, H


def gnss_std_table(gnss: GnssStream, std: tuple[float, float, float] | None,
                   default_std: tuple[float, float, float]) -> np.ndarray:
    """(n, 3) 1-sigma E, N, U of every fix [m]: ``std`` (a configured override) for all, else the fix's
    own ``std_n`` where it is finite and > 0, else ``default_std``."""
    n = len(gnss)
    if std is not None:
        return np.broadcast_to(np.asarray(std, dtype=float), (n, 3)).copy()
    tab = np.broadcast_to(np.asarray(default_std, dtype=float), (n, 3)).copy()
    if gnss.std_n is not None:
        own = np.asarray(gnss.std_n, dtype=float)
        ok = np.all(np.isfinite(own) & (own > 0), axis=1)
        tab[ok] = own[ok]
    return tab


# --- measurement models -------------------------------------------------------------------------------
def gnss_position(
    x: NominalState, geom: ImuGeometry, p_fix_n: np.ndarray, std_n: np.ndarray, *, dt: float = 0.0,
    tilt: AxleTilt | None = None,
) -> Measurement:
    """3D GNSS antenna position. ``dt`` = fix time - state time (<= one IMU interval): the prediction is
    extrapolated with the IMU velocity. ``std_n`` (3,) 1-sigma E, N, U [m]. ``tilt``: the antenna's lever
    through the tilted axle (:func:`point_position`)."""
    p, H = point_position(x, geom, geom.antenna_v, tilt)
    if dt != 0.0:
        p = p + x.v_n * dt
        H[:, V] += -dt * _I3
    R = np.diag(np.asarray(std_n, dtype=float) ** 2)
    return Measurement("gnss", np.asarray(p_fix_n, dtype=float), p, H, R)


def wminet_position(x: NominalState, geom: ImuGeometry, z_xy: np.ndarray, R: np.ndarray) -> Measurement:
    """The paper's WMINet position update: z = [x, y] of the wheel centre (``x_{i-1} + dx_i``)."""
    p, H = point_position(x, geom)
    return Measurement("wminet", np.asarray(z_xy, dtype=float), p[:2], H[:2], np.asarray(R, dtype=float))


def vehicle_yaw_jacobian(x: NominalState, geom: ImuGeometry) -> tuple[float, np.ndarray]:
    """ENU yaw of the vehicle x axis [rad] and its Jacobian (15,) with respect to the error state."""
    C_nb = dcm1(x.q_nb)
    x_v = vehicle_dcm(C_nb, geom)[:, 0]
    dx_v = d_vehicle_times(C_nb, geom, np.array([1.0, 0.0, 0.0]))
    r2 = x_v[0] ** 2 + x_v[1] ** 2
    J = np.zeros(N_ERR)
    J[PHI] = (x_v[0] * dx_v[1] - x_v[1] * dx_v[0]) / r2
    return float(math.atan2(x_v[1], x_v[0])), J


def wminet_position_vehicle(
    x: NominalState, geom: ImuGeometry, p_start_xy: np.ndarray, d_v: np.ndarray, dyaw: float,
    R: np.ndarray,
) -> Measurement:
    """The paper's absolute WMINet update for a displacement given in the vehicle frame.

    ``d_v`` (2,) forward/left in the level vehicle frame at the window start; ``p_start_xy`` the filter's
    wheel-centre estimate there, kept as a fixed number (the paper's approximation: its correlation with
    the current state is neglected and covered by R inflation). The displacement is rotated into ENU with
    the *current* heading minus ``dyaw`` (the filter's own heading change since the frame time, also a
    fixed number), so the measurement depends on the heading and its Jacobian carries that term:

    ``z = p_start_xy``, ``h(x) = p_c(x)[:2] - rot2(yaw(x) - dyaw) d_v``.

    At the linearization point ``h`` equals ``p_c - rot2(yaw_frame) d_v``: the same innovation as the plain
    position update, but a lateral misfit can now be explained by a heading error, which a frozen
    rotation cannot do (it drags the position along a wrong heading with high confidence).
    """
    p, Hp = point_position(x, geom)
    yaw, Jy = vehicle_yaw_jacobian(x, geom)
    psi = yaw - float(dyaw)
    c, s = math.cos(psi), math.sin(psi)
    d = np.asarray(d_v, dtype=float)
    d_n = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])
    dd_n = np.array([-s * d[0] - c * d[1], c * d[0] - s * d[1]])  # d(rot2(psi) d) / d psi
    H = Hp[:2] - np.outer(dd_n, Jy)
    return Measurement("wminet", np.asarray(p_start_xy, dtype=float), p[:2] - d_n, H,
                       np.asarray(R, dtype=float))


def wheel_centre_xy(x: NominalState, geom: ImuGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal wheel-centre position (2,) and its Jacobian (2, 15): what relative updates clone."""
    p, H = point_position(x, geom)
    return p[:2], H[:2]


def relative_displacement(
    x: NominalState, geom: ImuGeometry, clone_xy: np.ndarray, clone_col: int, dim: int,
    d_xy: np.ndarray, R: np.ndarray,
) -> Measurement:
    """Displacement of the wheel centre since a cloned epoch: ``z = p_c(t1) - p_c(t0)`` (2,).

    ``clone_xy``: the clone's nominal value, at columns ``clone_col:clone_col + 2`` of a ``dim``-state.
    The clone's error (estimate - truth) enters with ``+I``: ``z - h = H_c dx + dc``.
    """
    p, Hc = wheel_centre_xy(x, geom)
    H = np.zeros((2, dim))
    H[:, :N_ERR] = Hc
    H[:, clone_col : clone_col + 2] = np.eye(2)
    z = np.asarray(d_xy, dtype=float)
    return Measurement("wminet_rel", z, p - clone_xy, H, np.asarray(R, dtype=float))


def wheel_speed(x: NominalState, geom: ImuGeometry, w_raw: np.ndarray, std: float) -> Measurement:
    """Forward speed of the wheel centre from the wheel gyro spin rate times radius (Wheel-INS).

    ``z = r a_b . w_raw`` (raw gyro); ``h = x_v . v_c + r a_b . b_g`` (the bias the raw rate carries).
    """
    if geom.role != "wheel":
        raise ValueError("wheel speed needs a wheel-mounted IMU")
    C_nb = dcm1(x.q_nb)
    v_c, Hv = point_velocity(x, geom, w_raw)
    C_nv = vehicle_dcm(C_nb, geom)
    z = geom.radius * float(geom.axle_b @ w_raw)
    h = float(C_nv[:, 0] @ v_c) + geom.radius * float(geom.axle_b @ x.b_g)
    H = (C_nv.T @ Hv)[0:1].copy()
    H[0, PHI] += d_vehicle_transpose_times(C_nb, geom, v_c)[0]
    H[0, BG] += geom.radius * geom.axle_b
    return Measurement("wheel_speed", np.array([z]), np.array([h]), H, np.array([[std**2]]))


def nhc(
    x: NominalState, geom: ImuGeometry, w_raw: np.ndarray, std_lateral: float,
    std_vertical: float | None = None,
) -> Measurement:
    """Non-holonomic constraint: zero lateral (and optionally vertical) wheel-centre velocity, vehicle frame.

    The lateral direction is the axle itself, so that constraint is exact on slopes too. The vertical one
    uses the axle-derived vehicle frame, whose x axis is horizontal (pitch is not observable from the
    axle): on a road with slope s it wrongly asks for ``v sin(s) = 0``, so it is off unless asked for.
    """
    C_nb = dcm1(x.q_nb)
    v_c, Hv = point_velocity(x, geom, w_raw)
    C_nv = vehicle_dcm(C_nb, geom)
    h = C_nv.T @ v_c
    H = C_nv.T @ Hv
    H[:, PHI] += d_vehicle_transpose_times(C_nb, geom, v_c)
    if std_vertical is None:
        return Measurement("nhc", np.zeros(1), h[1:2], H[1:2], np.array([[std_lateral**2]]))
    R = np.diag([std_lateral**2, std_vertical**2])
    return Measurement("nhc", np.zeros(2), h[1:3], H[1:3], R)


def vehicle_rate(x: NominalState, geom: ImuGeometry, w_raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The vehicle's angular rate in n (3,) and its Jacobian (3, 15): the corrected rate of the wheel IMU
    without its component about the axle, ``C_nb (I - a a^T)(w_raw - b_g)`` (see the module doc)."""
    C_nb = dcm1(x.q_nb)
    a = geom.axle_b
    Pa = _I3 - np.outer(a, a)
    om = C_nb @ (Pa @ (np.asarray(w_raw, dtype=float) - x.b_g))
    J = np.zeros((3, N_ERR))
    J[:, PHI] = skew1(om)
    J[:, BG] = -C_nb @ Pa
    return om, J


def wheel_centre_velocity_vehicle(
    x: NominalState, geom: ImuGeometry, w_raw: np.ndarray, d_v: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Velocity (3,) in v of the vehicle point ``d_v`` from the mechanized wheel's centre and its
    Jacobian (3, 15): ``u = C_nv^T v_c + omega_v x d_v`` (rigid vehicle, see the module doc)."""
    if geom.role != "wheel":
        raise ValueError("other-wheel speed needs a wheel-mounted IMU")
    C_nb = dcm1(x.q_nb)
    C_nv = vehicle_dcm(C_nb, geom)
    v_c, Hv = point_velocity(x, geom, w_raw)
    J = C_nv.T @ Hv
    J[:, PHI] += d_vehicle_transpose_times(C_nb, geom, v_c)
    om, Jo = vehicle_rate(x, geom, w_raw)
    om_v = C_nv.T @ om
    Jo_v = C_nv.T @ Jo
    Jo_v[:, PHI] += d_vehicle_transpose_times(C_nb, geom, om)
    d = np.asarray(d_v, dtype=float)
    return C_nv.T @ v_c + cross1(om_v, d), J - skew1(d) @ Jo_v


def other_wheel_speed(x: NominalState, geom: ImuGeometry, w_raw: np.ndarray, wheel: OtherWheel,
                      z: float, var: float, axle_misalignment: float = 0.0) -> Measurement:
    """Speed of another wheel's centre from its spin: ``z = r_j a_j . (w_j - b_j)`` (its rest bias
    removed), ``h = u_j[0]`` (non-steered) or ``sign(u_j[0]) |u_j[0:2]|`` (steered), see the module doc.
    ``w_raw`` is the mechanized IMU's raw rate at the state's time.

    Variance: ``var`` (the other wheel's own, :func:`filters.wheel_kernels.wheel_speed_variance`) plus the
    error of the vehicle rate read from the spinning IMU: its axle is known to ``axle_misalignment`` [rad], so
    its spin ``a_b . (w_raw - b_g)`` leaks into the wheel-plane axes (x_v, z_v) by that fraction (an error
    that turns with the wheel, zero-mean over a revolution), seen through ``g = dh / d omega_v``:
    ``(axle_misalignment spin)^2 (g_x^2 + g_z^2)``."""
    u, J = wheel_centre_velocity_vehicle(x, geom, w_raw, wheel.d_v)
    d = wheel.d_v
    g = np.array([0.0, d[2], -d[1]])  # d(u_x) / d omega_v = d x e_x
    if wheel.steered:
        n = math.hypot(u[0], u[1])
        s = 1.0 if u[0] >= 0.0 else -1.0
        h = s * n
        f = s / max(n, 1e-9)
        H = f * (u[0] * J[0:1] + u[1] * J[1:2])
        g = f * (u[0] * g + u[1] * np.array([-d[2], 0.0, d[0]]))  # + d(u_y) / d omega_v = d x e_y
    else:
        h = float(u[0])
        H = J[0:1].copy()
    spin = float(geom.axle_b @ (np.asarray(w_raw, dtype=float) - x.b_g))
    var_rate = (axle_misalignment * spin) ** 2 * (g[0] ** 2 + g[2] ** 2)
    return Measurement(f"wheel_speed:{wheel.imu_id}", np.array([float(z)]), np.array([h]), H,
                       np.array([[float(var) + var_rate]]))


def rot2(yaw: float) -> np.ndarray:
    """2D rotation by an ENU yaw angle (vehicle x/y -> east/north)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])
