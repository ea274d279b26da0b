"""The Rerun layout's pure geometry helpers: ellipses, track pieces, decimation, chi-square bounds."""

from __future__ import annotations

import numpy as np

from app import rerun_paths as paths


def test_ellipse_points_rotated_covariance():
    ang = np.deg2rad(30.0)
    R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    P = R @ np.diag([4.0, 0.25]) @ R.T  # sigma 2 m along 30 deg, 0.5 m across
    pts = paths.ellipse_points(np.array([[10.0, -5.0]]), P[None], k_sigma=3.0, n=360)[0]
    assert np.allclose(pts[0], pts[-1])
    d = pts - [10.0, -5.0]
    # every point satisfies d^T P^-1 d = k^2
    m = np.einsum("ni,ij,nj->n", d, np.linalg.inv(P), d)
    assert np.allclose(m, 9.0, atol=1e-9)
    far = d[np.argmax(np.hypot(d[:, 0], d[:, 1]))]
    assert np.isclose(np.hypot(*far), 6.0, atol=1e-3)
    assert np.isclose(abs(np.cos(np.arctan2(far[1], far[0]) - ang)), 1.0, atol=1e-4)


def test_segment_bounds_and_decimation():
    t = np.arange(0.0, 3.0, 0.25)
    ends = paths.segment_bounds(t, 1.0)
    assert ends.tolist() == [4, 8, 12]
    assert paths.segment_bounds(np.zeros(0), 1.0).size == 0
    idx = paths.decimate_times(np.arange(0.0, 1.0, 0.01), 5.0, -np.inf)
    assert idx.tolist() == [0, 20, 40, 60, 80]
    # continuing after t=0.5 does not repeat the 0.4 bucket
    assert paths.decimate_times(np.array([0.55, 0.61, 0.79, 0.81]), 5.0, 0.5).tolist() == [1, 3]


def test_chi2_bound_known_values():
    assert np.isclose(paths.chi2_bound(2), 5.991, atol=1e-3)
    assert np.isclose(paths.chi2_bound(3), 7.815, atol=1e-3)


def test_piece_indices_share_joints():
    ends = np.array([3, 5, 9])
    idx, off = paths.piece_indices(ends, has_prev=False)
    pieces = [idx[off[j]:off[j + 1]].tolist() for j in range(3)]
    assert pieces == [[0, 1, 2], [2, 3, 4], [4, 5, 6, 7, 8]]
    # with the previous slice's last point prepended (index 0), sample i is at index i + 1
    idx, off = paths.piece_indices(ends, has_prev=True)
    pieces = [idx[off[j]:off[j + 1]].tolist() for j in range(3)]
    assert pieces == [[0, 1, 2, 3], [3, 4, 5], [5, 6, 7, 8, 9]]
