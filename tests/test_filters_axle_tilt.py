"""The mechanized wheel IMU's axle tilt in the models that read the vehicle frame from the axle
(``filters.measurements.AxleTilt``): the stacked wheel-epoch rows (own wheel speed, NHC, other wheels) and
the GNSS antenna's lever against finite differences over the filter's own injection (tilt columns
included), also with the mechanized wheel's toe (``filters.wheel_scale``); a tilted hub by hand (with the
true tilt the constraints hold exactly, with the nominal axle the NHC sees the tilt times the speed), and
no change without the tilt states."""

from __future__ import annotations

import numpy as np
import pytest

from filters.esekf import ESEKF
from filters.measurements import AxleTilt, ImuGeometry, OtherWheel, axle_basis, gnss_position, point_position
from filters.mechanization import MechanizationSettings
from filters.odometry import AXLE_KEYS, axle_tilt
from filters.state import N_ERR, ImuNoise, NominalState
from filters.wheel_kernels import wheel_epoch_rows
from filters.wheel_scale import TOE_KEY
from recordings.conventions import dcm_to_quat, rotvec_to_dcm, wheel_dcm, yaw_to_dcm
from recordings.platforms import wid_car
from tests.filterfactory import fd_error_jacobian, rand_state
from tests.test_filters_measurements_wheels import NO_TILT, _random_wheels

STD, BIAS_STD, REL = 0.1, 0.002, 0.005
NHC_VARS = np.array([0.1**2, 0.2**2])


def _filter(x: NominalState, eps: tuple[float, float], rng: np.random.Generator) -> ESEKF:
    """An ESEKF at ``x`` with a parameter before the tilt states (so their columns are not 15, 16)."""
    A = rng.normal(size=(N_ERR, N_ERR))
    ekf = ESEKF(x, A @ A.T * 0.01 + np.eye(N_ERR) * 1e-3, 0.0, np.array([0.0, 0.0, 9.8]), np.zeros(3),
                ImuNoise(), MechanizationSettings(9.8))
    ekf.add_parameter("other", 0.3, 0.01)
    for k, v in zip(AXLE_KEYS, eps, strict=True):
        ekf.add_parameter(k, v, 1e-4)
    return ekf


def _rows(ekf: ESEKF, geom: ImuGeometry, others: list[OtherWheel], w_raw: np.ndarray, z_o: np.ndarray,
          tilt: AxleTilt | None, toe: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The kernel's rows, ``H`` as the filter's (m, dim): the tilt's columns, the toe's (``toe``: the
    parameter ``wheel_toe`` of the filter) after them."""
    x = ekf.x
    basis, eps = (NO_TILT, np.zeros(0)) if tilt is None else (tilt.basis, tilt.eps)
    cols = list(range(N_ERR)) + ([] if tilt is None else list(tilt.cols))
    toe_v = np.zeros(0)
    if toe:
        col, c = ekf.clone_index(TOE_KEY)
        toe_v = c.value
        cols.append(col)
    z, h, H, R = wheel_epoch_rows(x.v_n, x.q_nb, x.b_g, w_raw, geom.lever_b, geom.axle_b, geom.radius,
                                  STD**2, NHC_VARS, np.array([o.d_v for o in others]).reshape(-1, 3),
                                  np.array([o.steered for o in others], dtype=bool), z_o,
                                  np.array([o.radius for o in others]), STD, BIAS_STD, REL, 0.02, basis, eps,
                                  toe_v)
    if len(cols) == N_ERR:
        return z, h, H, R
    Hf = np.zeros((H.shape[0], ekf.dim))
    Hf[:, cols] = H
    return z, h, Hf, R


@pytest.mark.parametrize("case", ["random", "car RL"])
def test_wheel_epoch_rows_with_the_tilt_match_finite_differences(rng, case):
    if case == "random":
        geom, others = _random_wheels(rng)  # a non-steered and a steered other wheel
    else:
        plat = wid_car()
        geom = ImuGeometry.from_platform(plat, "RL")
        others = [OtherWheel.from_platform(plat, "RL", i) for i in ("RR", "FL")]
    z_o = np.array([3.0, -2.0])
    for _ in range(3):
        w_raw = rng.normal(size=3) * 20
        ekf = _filter(rand_state(rng), (0.015, -0.02), rng)
        z, h, H, _ = _rows(ekf, geom, others, w_raw, z_o, axle_tilt(ekf, geom))
        assert H.shape == (5, ekf.dim)
        J = fd_error_jacobian(ekf, lambda e, w=w_raw: _rows(e, geom, others, w, z_o, axle_tilt(e, geom))[1])
        assert np.abs(J - H).max() < 1e-6 * max(1.0, np.abs(H).max())
        cols = axle_tilt(ekf, geom).cols
        assert np.abs(H[:, cols]).max() > 0.05  # the tilt is seen
        assert np.all(H[:, N_ERR] == 0.0)  # the other parameter is not
        # z does not depend on the state: the own wheel's reading stays the nominal axle's
        z0, _, _, _ = _rows(ekf, geom, others, w_raw, z_o, None)
        assert np.array_equal(z, z0)


def test_zero_tilt_states_give_the_nominal_rows(rng):
    geom, others = _random_wheels(rng)
    z_o = np.array([3.0, -2.0])
    w_raw = rng.normal(size=3) * 20
    ekf = _filter(rand_state(rng), (0.0, 0.0), rng)
    z, h, H, R = _rows(ekf, geom, others, w_raw, z_o, axle_tilt(ekf, geom))
    z0, h0, H0, R0 = _rows(ekf, geom, others, w_raw, z_o, None)
    assert np.array_equal(z, z0) and np.allclose(h, h0, rtol=1e-14, atol=1e-14)
    assert np.allclose(H[:, :N_ERR], H0, rtol=1e-14, atol=1e-14) and np.allclose(R, R0, rtol=1e-14)


def test_gnss_lever_with_the_tilt_matches_finite_differences(rng):
    geom = ImuGeometry.from_platform(wid_car(), "RL")
    for _ in range(3):
        ekf = _filter(rand_state(rng), (-0.01, 0.02), rng)

        def h_of(e: ESEKF) -> np.ndarray:
            return gnss_position(e.x, geom, np.zeros(3), np.ones(3), dt=0.004, tilt=axle_tilt(e, geom)).h

        m = gnss_position(ekf.x, geom, np.zeros(3), np.ones(3), dt=0.004, tilt=axle_tilt(ekf, geom))
        J = fd_error_jacobian(ekf, h_of)
        assert m.H.shape == (3, ekf.dim)
        assert np.abs(J - m.H).max() < 1e-6 * max(1.0, np.abs(m.H).max())
        # without the tilt states: the nominal model, its 15 columns
        m0 = gnss_position(ekf.x, geom, np.zeros(3), np.ones(3), dt=0.004)
        assert m0.H.shape == (3, N_ERR)


def _tilted_hub(eps_true: np.ndarray, v: float = 6.0, yaw_rate: float = 0.3):
    """A car on level ground, rear-axle speed ``v``, turning at ``yaw_rate``, whose RL hub IMU spins about
    an axle tilted by ``eps_true`` (along :func:`axle_basis`) from the nominal one the platform declares:
    the geometry, the state, the raw rate and the true vehicle frame."""
    plat = wid_car()
    geom = ImuGeometry.from_platform(plat, "RL")
    a = geom.axle_b
    E = np.array(axle_basis(a))
    a_true = a + eps_true @ E
    a_true /= np.linalg.norm(a_true)
    axis = np.cross(a, a_true)
    R_min = rotvec_to_dcm(axis / np.linalg.norm(axis) * np.arcsin(np.linalg.norm(axis)))  # a -> a_true
    C_ws_true = (R_min @ np.asarray(plat.imu("RL").C_mount).T).T  # its wheel axle e_y is a_true in b
    c_own = plat.wheel("RL").center_v
    v_c_v = np.array([v, 0.0, 0.0]) + np.cross([0.0, 0.0, yaw_rate], c_own)
    C_nv = yaw_to_dcm(0.4)
    C_nb = C_nv @ wheel_dcm(1.3) @ C_ws_true
    spin = v_c_v[0] / geom.radius
    w_b = C_nb.T @ np.array([0.0, 0.0, yaw_rate]) + spin * a_true
    v_imu = C_nv @ v_c_v + np.cross(C_nb @ w_b, C_nb @ geom.lever_b)
    x = NominalState(np.zeros(3), v_imu, dcm_to_quat(C_nb))
    return plat, geom, x, w_b, a_true, C_nv


def test_a_tilted_hub_by_hand(rng):
    """With the tilt states at the true tilt the NHC is exactly zero, the own and the other rear wheel's
    speeds are the rigid car's, and the antenna is where the true vehicle frame puts it; with the nominal
    axle the NHC sees ~ the tilt times the speed."""
    eps_true = np.radians([0.8, -0.6])
    plat, geom, x, w_b, a_true, C_nv = _tilted_hub(eps_true)
    E = np.array(axle_basis(geom.axle_b))
    eps = (E @ a_true) / float(geom.axle_b @ a_true)  # (a + E^T eps) / |.| = a_true
    ekf = _filter(x, tuple(eps), rng)
    ekf.x = x
    others = [OtherWheel.from_platform(plat, "RL", "RR")]
    z_rr = np.array([6.0 + 0.3 * 0.725])
    z, h, _, _ = _rows(ekf, geom, others, w_b, z_rr, axle_tilt(ekf, geom))
    assert h[1] == pytest.approx(0.0, abs=1e-9) and h[2] == pytest.approx(0.0, abs=1e-9)  # lateral, vertical
    assert h[0] == pytest.approx(z[0], abs=1e-9)  # own speed: h = z (no bias)
    assert h[3] == pytest.approx(z_rr[0], abs=1e-9)  # the outer rear wheel
    z0, h0, _, _ = _rows(ekf, geom, others, w_b, z_rr, None)
    tilt = float(np.linalg.norm(eps_true))
    assert abs(h0[1]) + abs(h0[2]) > 0.2 * 6.0 * tilt  # the nominal axle's constraint is violated
    # the antenna through the true vehicle frame
    p_true = point_position(x, geom)[0] + C_nv @ (np.asarray(plat.gnss_antenna_v) - geom.point_v)
    p_tilt = point_position(x, geom, plat.gnss_antenna_v, axle_tilt(ekf, geom))[0]
    p_nom = point_position(x, geom, plat.gnss_antenna_v)[0]
    assert np.allclose(p_tilt, p_true, atol=1e-9)
    assert np.linalg.norm(p_nom - p_true) > 1e-3


def test_toe_rows_match_finite_differences_and_only_move_the_lateral_nhc(rng):
    """``h_lat = u_y - toe u_x`` (the centre moves across the toed wheel's axle at toe x its speed), with
    the tilt as well; the other rows do not see the toe."""
    geom, others = _random_wheels(rng)
    z_o = np.array([3.0, -2.0])
    for _ in range(3):
        w_raw = rng.normal(size=3) * 20
        ekf = _filter(rand_state(rng), (0.01, 0.02), rng)
        ekf.add_parameter(TOE_KEY, 0.004, 1e-5)
        z, h, H, _ = _rows(ekf, geom, others, w_raw, z_o, axle_tilt(ekf, geom), toe=True)
        J = fd_error_jacobian(ekf, lambda e, w=w_raw: _rows(e, geom, others, w, z_o, axle_tilt(e, geom),
                                                            toe=True)[1])
        assert np.abs(J - H).max() < 1e-6 * max(1.0, np.abs(H).max())
        col = ekf.clone_index(TOE_KEY)[0]
        _, h0, _, _ = _rows(ekf, geom, others, w_raw, z_o, axle_tilt(ekf, geom))
        assert h[1] == pytest.approx(h0[1] - 0.004 * H[1, col], rel=1e-12)  # the column: u_x
        assert np.array_equal(np.delete(h, 1), np.delete(h0, 1))
        assert np.count_nonzero(H[:, col]) == 1 and H[1, col] != 0.0


@pytest.mark.slow
def test_simulated_tilted_hub_the_nhc_estimates_the_tilt():
    """A simulated car whose RL hub IMU sits 0.9 deg tilted against the axle the platform declares (its
    samples turned by a rotation the filter does not know): with the tilt in the NHC the tilt states find
    it (0.70 / 0.16 deg for 0.90 / 0.00 in the measured run) and the NHC innovations shrink ~7x; the heading
    increments alone (``axle_tilt_models`` False) find 0.21 deg."""
    from dataclasses import replace

    from filters.tracker import Tracker, TrackerConfig
    from recordings.model import ImuStream
    from recordings.simulate import SimConfig, simulate
    from recordings.trajectories import single

    traj = single("weave", speed=6.0, amplitude=4.0, period=10.0, lead_out_s=5.0)
    rec = simulate(SimConfig(duration=60.0, seed=3, platform=wid_car(), kinematics="ackermann",
                             trajectory=traj, imu_ids=("RL", "RR")))
    C = rotvec_to_dcm(np.radians([0.9, 0.0, -0.5]))  # 0.9 deg across the axle (sensor z), 0.5 about it
    st = rec.imus["RL"]
    rec = replace(rec, imus={**rec.imus, "RL": ImuStream("RL", np.asarray(st.t), np.asarray(st.f_s) @ C,
                                                         np.asarray(st.w_s) @ C)})
    geom = ImuGeometry.from_platform(rec.platform, "RL")
    a_true = C.T @ geom.axle_b
    eps_true = np.array(axle_basis(geom.axle_b)) @ a_true / float(geom.axle_b @ a_true)
    out = {}
    for on in (False, True):
        cfg = TrackerConfig(imu_id="RL", heading="truth", wminet=False, wheel_speed=True, nhc=True,
                            axle_tilt_models=on)
        trk = Tracker(rec, cfg).run()
        eps = np.array([float(trk.ekf.clone_index(k)[1].value[0]) for k in AXLE_KEYS])
        y = [float(np.ravel(u.innovation)[0]) for u in trk.updates if u.kind == "nhc"]
        out[on] = (float(np.degrees(np.linalg.norm(eps - eps_true))), float(np.std(y)))
    assert out[True][0] < 0.3 and out[False][0] > 0.5, out
    assert out[True][1] < 0.3 * out[False][1], out
