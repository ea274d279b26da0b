"""Measurement models: every H against central finite differences through ``inject``; the vehicle frame
from the axle; and hand-made metric cases (PRMSE, TDE, NEES, chi-square bounds)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from filters.measurements import (
    ImuGeometry,
    gnss_position,
    nhc,
    point_position,
    point_velocity,
    relative_displacement,
    vehicle_dcm,
    vehicle_yaw,
    vehicle_yaw_jacobian,
    wheel_centre_xy,
    wheel_speed,
    wminet_position,
    wminet_position_vehicle,
)
from filters.metrics import mean_chi2_bounds, nees, nis_fraction_inside, prmse, tde, trajectory_length
from filters.standstill import zero_velocity
from filters.state import NominalState, inject
from recordings.conventions import dcm_to_quat, quat_normalize, quat_to_dcm, wheel_dcm, yaw_to_dcm
from recordings.platforms import rosbot_xl, wid_car


def rand_state(rng: np.random.Generator) -> NominalState:
    return NominalState(rng.normal(size=3) * 10, rng.normal(size=3) * 3, quat_normalize(rng.normal(size=4)),
                        rng.normal(size=3) * 0.05, rng.normal(size=3) * 0.01)


def fd_jacobian(fun, x: NominalState, eps: float = 1e-6) -> np.ndarray:
    cols = []
    for e in np.eye(15):
        hp = np.atleast_1d(fun(inject(x, eps * e)))
        hm = np.atleast_1d(fun(inject(x, -eps * e)))
        cols.append((hp - hm) / (2 * eps))
    return np.column_stack(cols)


def geometries(rng: np.random.Generator) -> list[ImuGeometry]:
    C_ws = quat_to_dcm(quat_normalize(rng.normal(size=4)))
    random_wheel = ImuGeometry("wheel", C_ws.T @ np.array([0.01, 0.02, 0.005]),
                               C_ws.T @ np.array([0, 1.0, 0]), C_ws.T, np.array([-0.2, 0.7, 0.3]),
                               np.array([1.0, 0.0, 1.4]), 0.3)
    car = wid_car()
    return [random_wheel, ImuGeometry.from_platform(car, "RL"), ImuGeometry.from_platform(car, "FR"),
            ImuGeometry.from_platform(rosbot_xl(), "chassis")]


@pytest.mark.parametrize("gi", range(4))
def test_measurement_jacobians_match_finite_differences(rng, gi):
    geom = geometries(rng)[gi]
    w_raw = rng.normal(size=3) * 20
    models = {
        "gnss": lambda s: gnss_position(s, geom, np.zeros(3), np.ones(3), dt=0.004),
        "wminet": lambda s: wminet_position(s, geom, np.zeros(2), np.eye(2)),
        "wminet_v": lambda s: wminet_position_vehicle(s, geom, np.zeros(2), np.array([0.7, -0.3]), 0.4,
                                                      np.eye(2)),
        "yaw": lambda s: vehicle_yaw_jacobian(s, geom),
        "point_ref": lambda s: point_position(s, geom, np.zeros(3)),
        "velocity": lambda s: point_velocity(s, geom, w_raw),
        "centre_xy": lambda s: wheel_centre_xy(s, geom),
        "nhc": lambda s: nhc(s, geom, w_raw, 0.1, 0.1),
        "nhc_lateral": lambda s: nhc(s, geom, w_raw, 0.1),
        "zupt": lambda s: zero_velocity(s, 0.02),
    }
    if geom.role == "wheel":
        models["wheel_speed"] = lambda s: wheel_speed(s, geom, w_raw, 0.1)
    for _ in range(3):
        x = rand_state(rng)
        for name, f in models.items():
            out = f(x)
            h = (lambda s, f=f: f(s).h) if hasattr(out, "h") else (lambda s, f=f: f(s)[0])
            H = out.H if hasattr(out, "H") else out[1]
            J = fd_jacobian(h, x)
            assert np.abs(J - H).max() < 1e-6 * max(1.0, np.abs(H).max()), name


def test_vehicle_frame_wminet_update_depends_on_heading(rng):
    """The v-frame absolute update: h matches p_c - rot2(yaw - dyaw) d_v, and its heading column is the
    lateral lever of d_v (a pure yaw error of e moves h by -e * rot90(d_n))."""
    geom = ImuGeometry.from_platform(wid_car(), "RL")
    C_nv = yaw_to_dcm(0.3)
    C_nb = C_nv @ wheel_dcm(1.1) @ np.asarray(wid_car().imu("RL").C_mount, dtype=float)
    x = NominalState(np.array([5.0, -2.0, 0.3]), np.zeros(3), dcm_to_quat(C_nb), np.zeros(3), np.zeros(3))
    d_v = np.array([2.0, 0.0])
    m = wminet_position_vehicle(x, geom, np.zeros(2), d_v, 0.1, np.eye(2))
    p_c = wheel_centre_xy(x, geom)[0]
    assert vehicle_yaw(x.q_nb, geom) == pytest.approx(0.3, abs=1e-9)
    assert np.allclose(m.h, p_c - 2.0 * np.array([math.cos(0.2), math.sin(0.2)]), atol=1e-9)
    e = np.zeros(15)
    e[8] = 1e-3  # yaw error about n-frame up (estimate - truth)
    dh = m.H @ e - wminet_position(x, geom, np.zeros(2), np.eye(2)).H @ e  # minus the lever-arm part
    # a heading error rotates the predicted displacement: |dh| = |d| * 1e-3, perpendicular to it
    assert np.linalg.norm(dh) == pytest.approx(2.0e-3, rel=1e-3)
    assert abs(dh @ np.array([math.cos(0.2), math.sin(0.2)])) < 1e-9
    # the plain position model has no heading term here beyond the small lever arm
    assert np.linalg.norm(wminet_position(x, geom, np.zeros(2), np.eye(2)).H @ e) < 1e-4


def test_relative_displacement_jacobian_includes_the_clone(rng):
    geom = geometries(rng)[0]
    x = rand_state(rng)
    clone = np.array([1.0, 2.0])
    m = relative_displacement(x, geom, clone, 15, 17, np.zeros(2), np.eye(2))
    # clone error is estimate - truth: c_true = c_hat - dc
    eps = 1e-6
    for j in range(2):
        dc = np.zeros(2)
        dc[j] = eps
        hp = wheel_centre_xy(x, geom)[0] - (clone - dc)
        hm = wheel_centre_xy(x, geom)[0] - (clone + dc)
        assert np.allclose((hp - hm) / (2 * eps), m.H[:, 15 + j], atol=1e-8)
    J = fd_jacobian(lambda s: wheel_centre_xy(s, geom)[0], x)
    assert np.allclose(J, m.H[:, :15], atol=1e-6)


def test_vehicle_frame_from_the_axle_recovers_yaw_and_is_blind_to_wheel_angle():
    plat = wid_car()
    for pos in ("RL", "FR"):
        geom = ImuGeometry.from_platform(plat, pos)
        C_ws = plat.imu(pos).C_mount
        for yaw in (-2.5, 0.3, 1.9):
            for theta in (0.0, 1.0, 4.0):
                C_nb = yaw_to_dcm(yaw) @ wheel_dcm(theta) @ C_ws
                assert vehicle_yaw(dcm_to_quat(C_nb), geom) == pytest.approx(yaw, abs=1e-12)
                assert np.allclose(vehicle_dcm(C_nb, geom), yaw_to_dcm(yaw), atol=1e-12)
    # the reference point of a level, still car is where truth says
    geom = ImuGeometry.from_platform(plat, "RL")
    C_nb = yaw_to_dcm(0.7) @ wheel_dcm(2.0) @ plat.imu("RL").C_mount
    p_centre = np.array([5.0, -3.0, 0.3])
    spec = plat.imu("RL")
    p_imu = p_centre + C_nb @ spec.C_mount.T @ spec.lever_arm
    x = NominalState(p_imu, np.zeros(3), dcm_to_quat(C_nb))
    p_ref, _ = point_position(x, geom, np.zeros(3))
    assert np.allclose(p_ref, p_centre - yaw_to_dcm(0.7) @ plat.wheel("RL").center_v, atol=1e-12)


def test_wheel_speed_of_a_rolling_wheel():
    plat = wid_car()
    geom = ImuGeometry.from_platform(plat, "RL")
    spec = plat.imu("RL")
    yaw, theta, v = 0.4, 1.3, 7.0
    C_nb = yaw_to_dcm(yaw) @ wheel_dcm(theta) @ spec.C_mount
    omega_w = np.array([0.0, v / geom.radius, 0.0])  # rolling about +y of the wheel frame
    w_b = spec.C_mount.T @ omega_w
    lever_n = C_nb @ geom.lever_b
    v_imu = yaw_to_dcm(yaw) @ np.array([v, 0.0, 0.0]) + np.cross(C_nb @ w_b, lever_n)
    x = NominalState(np.zeros(3), v_imu, dcm_to_quat(C_nb))
    m = wheel_speed(x, geom, w_b, 0.1)
    assert m.z[0] == pytest.approx(v) and m.h[0] == pytest.approx(v, abs=1e-9)
    m2 = nhc(x, geom, w_b, 0.1, 0.1)
    assert np.allclose(m2.h, 0.0, atol=1e-9)


# --- metrics ------------------------------------------------------------------------------------------
def test_prmse_and_tde_hand_made():
    truth = np.array([[0.0, 0, 0], [3, 0, 0], [3, 4, 0], [3, 4, 12]])
    est = truth + np.array([[1.0, 0, 5], [0, -1, 5], [1, 0, 5], [0, 1, 5]])
    assert prmse(truth, est) == pytest.approx(1.0)
    assert prmse(truth, est, horizontal=False) == pytest.approx(math.sqrt(26.0))
    assert trajectory_length(truth) == pytest.approx(7.0)
    assert trajectory_length(truth, horizontal=False) == pytest.approx(19.0)
    assert tde(truth, est) == pytest.approx(100.0 / 7.0)
    assert tde(truth, est, length=50.0) == pytest.approx(2.0)
    with pytest.raises(ValueError):
        tde(truth[:1], est[:1])


def test_nees_and_chi2_bounds(rng):
    P = np.array([[[4.0, 0], [0, 1.0]]])
    assert nees(np.array([[2.0, 1.0]]), P)[0] == pytest.approx(2.0)
    lo, hi = mean_chi2_bounds(15, 20)
    assert lo < 15 < hi and hi - lo < 6
    L = np.linalg.cholesky(np.diag([1.0, 2.0, 3.0]))
    e = (L @ rng.standard_normal((3, 4000))).T
    m = nees(e, np.tile(np.diag([1.0, 2.0, 3.0]), (4000, 1, 1))).mean()
    lo, hi = mean_chi2_bounds(3, 4000)
    assert lo < m < hi
    assert nis_fraction_inside(nees(e, np.tile(np.diag([1.0, 2.0, 3.0]), (4000, 1, 1))), 3) == pytest.approx(
        0.95, abs=0.02)
    assert not lo < nees(2 * e, np.tile(np.diag([1.0, 2.0, 3.0]), (4000, 1, 1))).mean() < hi
