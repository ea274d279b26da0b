"""IMU sensor-error models of the simulator, and how they corrupt the ideal samples.

Sensor errors (per IMU, :class:`ImuErrorModel`, applied to the ideal samples by :func:`apply_imu_errors`)
--------------------------------------------------------------------------------------------------------
``y = sat(quant((I + S + M) x + b_0 + b_gm(t) + b_rw(t) + n))`` with scale factors ``S`` (diagonal),
axis non-orthogonality ``M`` (off-diagonal), turn-on bias ``b_0``, bias instability ``b_gm``
(first-order Gauss-Markov), random walk ``b_rw``, white noise ``n`` (density * sqrt(rate)),
quantization to the LSB and saturation at the range. Time stamps get optional white jitter (the
physics stays on the nominal grid; :mod:`recordings.simulate` applies it). Truth values of the drawn
errors go into ``provenance.estimates["sim_truth"]``. Pure: randomness only from the generator passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from recordings.conventions import G0

DEG = math.pi / 180.0


@dataclass(frozen=True)
class ImuErrorModel:
    """Sensor errors of one IMU. Defaults: Movella-DOT class (see :func:`dot_class`)."""

    gyro_noise_density: float = 0.007 * DEG  # ARW [rad/s/sqrt(Hz)]  (DOT: 0.007 deg/s/sqrt(Hz))
    accel_noise_density: float = 120e-6 * G0  # VRW [m/s^2/sqrt(Hz)] (DOT: 120 ug/sqrt(Hz))
    gyro_bias_sigma: float = 0.5 * DEG  # turn-on bias 1-sigma [rad/s] (WID wheel DOTs: 0.3-1.2 deg/s)
    accel_bias_sigma: float = 0.03  # turn-on bias 1-sigma [m/s^2] (~3 mg)
    gyro_bias_instability: float = 10.0 * DEG / 3600.0  # GM 1-sigma [rad/s] (DOT: 10 deg/h)
    accel_bias_instability: float = 30e-6 * G0  # GM 1-sigma [m/s^2] (DOT: ~30 ug)
    bias_tau_s: float = 300.0  # GM correlation time [s]
    gyro_rate_random_walk: float = 0.0  # [rad/s/sqrt(s)]
    accel_bias_random_walk: float = 0.0  # [m/s^2/sqrt(s)]
    gyro_scale_sigma: float = 0.002  # scale-factor error 1-sigma (0.2 %)
    accel_scale_sigma: float = 0.002
    axis_misalignment_sigma: float = 0.1 * DEG  # sensor axis non-orthogonality 1-sigma [rad]
    mount_misalignment_sigma: float = 0.5 * DEG  # mounting rotation error 1-sigma per axis [rad]
    gyro_lsb: float = 4000.0 / 65536.0 * DEG  # quantization step [rad/s] (16 bit over +-2000 deg/s)
    accel_lsb: float = 32.0 * G0 / 65536.0  # [m/s^2] (16 bit over +-16 g)
    gyro_range: float = 2000.0 * DEG  # saturation [rad/s]
    accel_range: float = 16.0 * G0  # saturation [m/s^2]
    timestamp_jitter_s: float = 0.0  # white time-stamp jitter 1-sigma [s] (DOT clock: exact 8333 us)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and not math.isnan(v) and v >= 0.0):
                raise ValueError(f"ImuErrorModel.{f.name} must be a number >= 0, got {v!r}")
            if f.name not in ("gyro_range", "accel_range") and math.isinf(v):
                raise ValueError(f"ImuErrorModel.{f.name} must be finite, got {v!r}")
        if self.bias_tau_s <= 0.0:
            raise ValueError("ImuErrorModel.bias_tau_s must be > 0")
        if self.gyro_range <= 0.0 or self.accel_range <= 0.0:
            raise ValueError("ImuErrorModel ranges must be > 0 (use inf for no saturation)")


def dot_class() -> ImuErrorModel:
    """Movella-DOT-class errors (datasheet figures as recalled, plus WID-observed turn-on biases):
    gyro 0.007 deg/s/sqrt(Hz), 10 deg/h bias instability, +-2000 deg/s; accel 120 ug/sqrt(Hz), ~30 ug,
    +-16 g; 16-bit quantization; turn-on gyro bias 0.5 deg/s (WID standstill: 0.3-1.2 deg/s); 0.2 %
    scale factor; 0.1 deg axis and 0.5 deg mounting misalignment (WID hub tilt 0.3-1.5 deg)."""
    return ImuErrorModel()


def ideal_imu() -> ImuErrorModel:
    """No sensor errors at all (also no mounting misalignment, quantization or saturation)."""
    return ImuErrorModel(
        gyro_noise_density=0.0,
        accel_noise_density=0.0,
        gyro_bias_sigma=0.0,
        accel_bias_sigma=0.0,
        gyro_bias_instability=0.0,
        accel_bias_instability=0.0,
        gyro_scale_sigma=0.0,
        accel_scale_sigma=0.0,
        axis_misalignment_sigma=0.0,
        mount_misalignment_sigma=0.0,
        gyro_lsb=0.0,
        accel_lsb=0.0,
        gyro_range=math.inf,
        accel_range=math.inf,
    )


def ar1(w: np.ndarray, phi: float, x_prev: np.ndarray) -> np.ndarray:
    """``x_k = phi x_{k-1} + w_k`` along axis 0, vectorized in blocks (no Python loop per sample).

    Inside a block ``x_{s+i} = phi^i (phi x_{s-1} + sum_{j<=i} phi^-j w_{s+j})``; blocks are short enough
    that ``phi^-j <= e^2``, which keeps the cumulative sum well conditioned.
    """
    n = w.shape[0]
    out = np.empty_like(w)
    if phi <= 0.0:
        return w.copy()
    block = max(1, min(n, int(2.0 / max(-math.log(phi), 1e-300))))
    k = np.arange(block, dtype=float)
    pw = phi**k
    ipw = phi ** (-k)
    prev = np.asarray(x_prev, dtype=float)
    for s in range(0, n, block):
        m = min(block, n - s)
        acc = np.cumsum(w[s : s + m] * ipw[:m, None], axis=0)
        out[s : s + m] = pw[:m, None] * (phi * prev + acc)
        prev = out[s + m - 1]
    return out


def bias_process(
    n: int, dt: float, sigma: float, tau: float, rw: float, rng: np.random.Generator
) -> np.ndarray:
    """Stationary Gauss-Markov (sigma, tau) plus random walk (rw per sqrt(s)), (n, 3)."""
    out = np.zeros((n, 3))
    if sigma > 0.0:
        phi = math.exp(-dt / tau)
        w = rng.standard_normal((n, 3)) * (sigma * math.sqrt(1.0 - phi * phi))
        x0 = rng.standard_normal(3) * sigma
        out += ar1(w, phi, x0)
    if rw > 0.0:
        out += np.cumsum(rng.standard_normal((n, 3)) * (rw * math.sqrt(dt)), axis=0)
    return out


def apply_imu_errors(
    x: np.ndarray, dt: float, kind: str, m: ImuErrorModel, rng: np.random.Generator
) -> tuple[np.ndarray, dict[str, Any]]:
    """Corrupt ideal samples x (N, 3) of one sensor triad (kind 'gyro' or 'accel')."""
    g = kind == "gyro"
    sf = rng.standard_normal(3) * (m.gyro_scale_sigma if g else m.accel_scale_sigma)
    mis = rng.standard_normal((3, 3)) * m.axis_misalignment_sigma
    np.fill_diagonal(mis, 0.0)
    T = np.eye(3) + np.diag(sf) + mis
    b0 = rng.standard_normal(3) * (m.gyro_bias_sigma if g else m.accel_bias_sigma)
    n = x.shape[0]
    bias = b0 + bias_process(
        n,
        dt,
        m.gyro_bias_instability if g else m.accel_bias_instability,
        m.bias_tau_s,
        m.gyro_rate_random_walk if g else m.accel_bias_random_walk,
        rng,
    )
    density = m.gyro_noise_density if g else m.accel_noise_density
    noise = rng.standard_normal((n, 3)) * (density / math.sqrt(dt))
    y = x @ T.T + bias + noise
    lsb = m.gyro_lsb if g else m.accel_lsb
    rng_lim = m.gyro_range if g else m.accel_range
    n_sat = int(np.count_nonzero(np.abs(y) > rng_lim))
    y = np.clip(y, -rng_lim, rng_lim)
    if lsb > 0.0:
        y = np.round(y / lsb) * lsb
    info = {"scale": sf.tolist(), "T": T.tolist(), "bias_turn_on": b0.tolist(), "saturated_values": n_sat}
    return y, info
