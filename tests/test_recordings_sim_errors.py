"""Simulator sensor-error processes (recordings.sim_errors): the blocked AR(1) recursion and the
Gauss-Markov bias instability's statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from recordings.sim_errors import ar1, bias_process


@pytest.mark.parametrize("phi", [0.0, 0.5, 0.97, 0.999999])
def test_ar1_blocks_match_the_recursion(phi: float) -> None:
    w = np.random.default_rng(0).standard_normal((3000, 3))
    x0 = np.array([1.0, -2.0, 0.5])
    ref = np.empty_like(w)
    prev = x0
    for k in range(w.shape[0]):
        prev = phi * prev + w[k] if phi > 0 else w[k]
        ref[k] = prev
    np.testing.assert_allclose(ar1(w, phi, x0), ref, rtol=1e-10, atol=1e-10)


def test_bias_instability_statistics() -> None:
    b = bias_process(200_000, 0.01, 0.3, 5.0, 0.0, np.random.default_rng(1))
    assert b.std(axis=0) == pytest.approx([0.3] * 3, rel=0.1)
    e = b[:, 0] - b[:, 0].mean()
    lag = 500  # 5 s = tau
    assert np.dot(e[:-lag], e[lag:]) / np.dot(e, e) == pytest.approx(math.exp(-1.0), abs=0.08)
