"""The compiled read-outs of a wheel IMU's state (filters.output_kernels) agree with the numpy models."""

from __future__ import annotations

import math

import numpy as np

from filters.history import HIST_COLUMNS, HIST_FIELDS, HIST_WIDTH, HistoryBuffer, record_epoch
from filters.measurements import (
    ImuGeometry,
    point_position,
    vehicle_dcm,
    vehicle_yaw_jacobian,
    wheel_centre_xy,
)
from filters.output_kernels import window_mark_wheel
from filters.small import dcm1
from recordings.platforms import wid_car
from tests.filterfactory import rand_state


def _spd(rng: np.random.Generator, d: int) -> np.ndarray:
    A = rng.normal(size=(d, d))
    return A @ A.T + 0.1 * np.eye(d)


def test_history_row_matches_numpy_record(rng) -> None:
    geom = ImuGeometry.from_platform(wid_car(), "RL")
    assert HIST_WIDTH == 46 and list(HIST_COLUMNS) == list(HIST_FIELDS)
    buf = HistoryBuffer(capacity=2)
    for _ in range(5):  # grows past its capacity
        x, P, dt = rand_state(rng), _spd(rng, 15), 0.004
        record_epoch(buf, 3.0, x, P, dt, geom)
        got = buf.slice(buf.n - 1, buf.n)
        p_ref, H = point_position(x, geom, np.zeros(3))
        C_nv = vehicle_dcm(dcm1(x.q_nb), geom)
        want = {"t": 3.0, "p_n": p_ref + x.v_n * dt, "P_pp": H @ P @ H.T, "v_n": x.v_n,
                "yaw": math.atan2(C_nv[1, 0], C_nv[0, 0]), "q_nb": x.q_nb, "b_a": x.b_a, "b_g": x.b_g,
                "P_diag": np.diag(P), "p_imu": x.p_n, "aligning": False}
        for k, v in want.items():
            np.testing.assert_allclose(got[k][0], v, rtol=1e-12, atol=1e-12 * np.abs(v).max(), err_msg=k)
    assert buf.n == 5 and buf.field("aligning", 0, 5).dtype == bool


def test_window_mark_matches_numpy(rng) -> None:
    geom = ImuGeometry.from_platform(wid_car(), "RR")
    for d in (15, 17):
        x, P, dt = rand_state(rng), _spd(rng, d), 0.003
        mk = window_mark_wheel(x.p_n, x.v_n, x.q_nb, P, geom.lever_b, geom.axle_b, dt)
        p_xy, H = wheel_centre_xy(x, geom)
        yaw, J = vehicle_yaw_jacobian(x, geom)
        P15 = P[:15, :15]
        np.testing.assert_allclose(mk[0:2], p_xy + x.v_n[:2] * dt, rtol=1e-12)
        assert abs(mk[2] - yaw) < 1e-12
        np.testing.assert_allclose(mk[3], J @ P15 @ J, rtol=1e-11)
        np.testing.assert_allclose(mk[4:8].reshape(2, 2), H @ P15 @ H.T, rtol=1e-11)
