"""recordings.wid_geometry.spin_plane_offset: a wheel IMU's in-plane place relative to its axle from its
own accelerometer, recovered from a synthetic spinning, accelerating wheel with gravity and noise."""

from __future__ import annotations

import numpy as np
import pytest

from recordings.wid_geometry import spin_plane_offset


def _wheel(l_xy: tuple[float, float], seed: int = 0) -> tuple[np.ndarray, np.ndarray, float]:
    """120 Hz samples of a wheel (z = axle) speeding up and slowing down between 0 and 25 rad/s, its IMU at
    ``l_xy``: centripetal + tangential acceleration, gravity and a forward acceleration turning with the
    wheel angle, white noise 0.5 m/s^2."""
    dt = 1.0 / 120.0
    t = np.arange(0.0, 60.0, dt)
    w = 12.5 * (1.0 - np.cos(2.0 * np.pi * t / 20.0))
    alpha = np.gradient(w, dt)
    theta = np.cumsum(w) * dt
    lx, ly = l_xy
    g_n = np.column_stack([alpha * 0.29, np.full_like(t, 9.81)])  # forward acceleration, up (wheel plane)
    c, s = np.cos(theta), np.sin(theta)
    fx = c * g_n[:, 0] + s * g_n[:, 1] - w**2 * lx - alpha * ly
    fy = -s * g_n[:, 0] + c * g_n[:, 1] - w**2 * ly + alpha * lx
    rng = np.random.default_rng(seed)
    f = np.column_stack([fx, fy, np.zeros_like(t)]) + rng.normal(scale=0.5, size=(t.size, 3))
    ws = np.column_stack([np.zeros_like(t), np.zeros_like(t), w])
    return ws, f, dt


@pytest.mark.parametrize("l_xy", [(0.007, -0.011), (0.15, -0.002), (-0.01, 0.0)])
def test_spin_plane_offset_recovers_the_place_to_a_millimetre(l_xy):
    ws, f, dt = _wheel(l_xy)
    so = spin_plane_offset(ws, f, dt)
    assert so.x == pytest.approx(l_xy[0], abs=1e-3)
    assert so.y == pytest.approx(l_xy[1], abs=1e-3)
    assert so.n > 1000


def test_spin_plane_offset_needs_spinning_samples():
    ws, f, dt = _wheel((0.01, 0.0))
    so = spin_plane_offset(ws[:10] * 0.0, f[:10], dt)
    assert np.isnan(so.x) and so.n == 0
