"""Shared helpers of the filters tests: standard gravity, a random nominal state (seeded by the caller),
the IMU samples of a spinning sensor and the finite-difference Jacobian of a measurement over the
filter's own error injection."""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import numpy as np

from filters.state import NominalState
from recordings.conventions import quat_normalize, rotvec_to_dcm

G = 9.80665


def rand_state(rng: np.random.Generator) -> NominalState:
    return NominalState(rng.normal(size=3) * 10, rng.normal(size=3) * 3, quat_normalize(rng.normal(size=4)),
                        rng.normal(size=3) * 0.05, rng.normal(size=3) * 0.01)


def spinning_imu_block(n, rate_hz=120.0, spin=70.0, yaw_rate=0.3, g=G):
    """A sensor at a fixed point spinning about its y axis (axle kept horizontal, yawing slowly)."""
    t = np.arange(1, n + 1) / rate_hz
    t_all = np.concatenate([[0.0], t])
    # C_nb(t) = Rz(yaw_rate t) Ry(spin t): body rate = spin e_y + yaw_rate Ry(-spin t) e_z
    c, s = np.cos(spin * t_all), np.sin(spin * t_all)
    w = np.stack([-yaw_rate * s, np.full_like(t_all, spin), yaw_rate * c], axis=-1)
    C = rotvec_to_dcm(np.stack([np.zeros_like(t_all), np.zeros_like(t_all), yaw_rate * t_all], -1)) @ \
        rotvec_to_dcm(np.stack([np.zeros_like(t_all), spin * t_all, np.zeros_like(t_all)], -1))
    f = np.einsum("kji,j->ki", C, np.array([0.0, 0.0, g]))
    return t, f, w, C


def fd_error_jacobian(ekf: Any, h_of: Callable[[Any], np.ndarray], eps: float = 1e-6) -> np.ndarray:
    """Central differences (m, dim) of ``h_of(filter)`` over every error-state column, each perturbation
    applied by the filter's own injection (``ESEKF._inject``: the IMU state by +dx, clones by -dx) on a
    deep copy, so a measurement's ``H`` is checked in the filter's sign convention, clones included."""
    cols = []
    for k in range(ekf.dim):
        hs = []
        for s in (eps, -eps):
            e = copy.deepcopy(ekf)
            dx = np.zeros(e.dim)
            dx[k] = s
            e._inject(dx)
            hs.append(np.atleast_1d(np.asarray(h_of(e), dtype=float)))
        cols.append((hs[0] - hs[1]) / (2 * eps))
    return np.column_stack(cols)


def checked_increment(trk: Any, src: Any, clone_key: str, bias_key: str) -> tuple[Any, Any, np.ndarray]:
    """For a heading-increment source of a Tracker advanced into an open interval (both the clone and the
    bias state present): close it on a copy of the filter and check its ``H`` (one row) against
    :func:`fd_error_jacobian`. Returns the filter, the measurement and ``H``'s row."""
    ekf = trk.ekf
    keys = [c.key for c in ekf.clones]
    assert clone_key in keys and bias_key in keys
    m = src.close(copy.deepcopy(ekf))
    assert m is not None and m.H.shape == (1, ekf.dim)
    J = fd_error_jacobian(ekf, lambda e: src.close(e).h)[0]
    np.testing.assert_allclose(m.H[0], J, atol=1e-6 * max(1.0, float(np.abs(J).max())))
    return ekf, m, m.H[0]
