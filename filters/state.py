"""The filter's state definition: error-state indices, nominal state, noise settings, P0.

This module is the one readable place (KF-GINS style) for the layout of the 15-state error vector

    dx = [dp_n (0:3), dv_n (3:6), psi_n (6:9), db_a (9:12), db_g (12:15)]

and for the error conventions every other module relies on.

Error conventions (Groves, "Principles of GNSS, inertial and multisensor integrated navigation", 2nd ed.,
ch. 14; these reproduce the paper's F and G block signs exactly, with ``+R_b^n`` in the bias columns):

- position and velocity errors are *estimate minus truth*: ``dp = p_hat - p``, ``dv = v_hat - v``;
- the attitude error ``psi`` is a small rotation vector in the navigation frame with
  ``C_nb_hat = Exp(psi) C_nb``, i.e. ``C_nb_hat ~ (I + [psi x]) C_nb``: psi is the rotation that takes
  the true attitude to the estimated one, resolved in ``n``;
- the bias errors are *residual biases*, truth minus estimate: ``db_a = b_a - b_a_hat``,
  ``db_g = b_g - b_g_hat`` (what is still left in the corrected IMU output; the paper calls them
  "bias residual errors").

Closed-loop injection of an estimated error (``inject``) therefore reads
``p -= dp; v -= dv; C_nb = Exp(-psi) C_nb; b_a += db_a; b_g += db_g``, and a measurement
``z = h(x) + noise`` linearizes as ``z - h(x_hat) = H dx`` with ``H = d h(inject(x_hat, dx)) / d dx``.
After an injection the attitude error is redefined about the corrected attitude; to first order the new
error is ``psi' = psi - psi_hat - 0.5 psi_hat x psi``, whose Jacobian ``I - 0.5 [psi_hat x]``
(:func:`reset_jacobian`) is applied to P.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from filters.small import normalize_quat1, quat_mul1, rotvec_to_quat1
from recordings.conventions import quat_conj, quat_mul, quat_to_rotvec

P = slice(0, 3)
"""Position error dp_n [m] (estimate - truth), ENU."""
V = slice(3, 6)
"""Velocity error dv_n [m/s] (estimate - truth), ENU."""
PHI = slice(6, 9)
"""Attitude error psi_n [rad]: C_nb_hat = Exp(psi) C_nb."""
BA = slice(9, 12)
"""Accelerometer residual bias db_a [m/s^2] (truth - estimate), sensor frame."""
BG = slice(12, 15)
"""Gyro residual bias db_g [rad/s] (truth - estimate), sensor frame."""
N_ERR = 15
"""Dimension of the error state."""
TILT = slice(PHI.start, PHI.start + 2)
"""The horizontal (east, north) attitude errors: tilt and, for a wheel IMU, the wheel angle."""
YAW = PHI.start + 2
"""Index of the vertical attitude error (the heading)."""

BLOCKS: dict[str, slice] = {"p": P, "v": V, "phi": PHI, "ba": BA, "bg": BG}
"""Named error-state blocks, used in reports (per-block NEES, divergence messages)."""


@dataclass
class NominalState:
    """Nominal (whole) state of the mechanized IMU.

    p_n:  (3,) position of the IMU in ENU [m]
    v_n:  (3,) velocity of the IMU in ENU [m/s]
    q_nb: (4,) attitude, Hamilton scalar-first quaternion body (= sensor) -> n
    b_a:  (3,) accelerometer bias estimate [m/s^2] (measured = true + b_a + noise)
    b_g:  (3,) gyro bias estimate [rad/s] (measured = true + b_g + noise)
    """

    p_n: np.ndarray
    v_n: np.ndarray
    q_nb: np.ndarray
    b_a: np.ndarray = field(default_factory=lambda: np.zeros(3))
    b_g: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def copy(self) -> NominalState:
        return NominalState(self.p_n.copy(), self.v_n.copy(), self.q_nb.copy(), self.b_a.copy(),
                            self.b_g.copy())


def inject(x: NominalState, dx: np.ndarray) -> NominalState:
    """Correct the nominal state with an estimated error ``dx`` (15,): the closed-loop feedback.

    With the conventions of this module the result is the filter's best estimate of the truth; used with
    a small trial ``dx`` it is also the map "true state for error dx" of the Jacobian tests.
    """
    dx = np.asarray(dx, dtype=float).reshape(N_ERR)
    q = normalize_quat1(quat_mul1(rotvec_to_quat1(-dx[PHI]), x.q_nb))
    return NominalState(x.p_n - dx[P], x.v_n - dx[V], q, x.b_a + dx[BA], x.b_g + dx[BG])


def reset_jacobian(psi_hat: np.ndarray, dim: int = N_ERR) -> np.ndarray:
    """Jacobian of the error redefinition after injecting ``psi_hat``: identity but the attitude block.

    ``psi' = Log(Exp(-psi_hat) Exp(psi)) ~ psi - psi_hat - 0.5 psi_hat x psi`` so
    ``d psi' / d psi = I - 0.5 [psi_hat x]``. ``dim`` > 15 pads with identity (cloned states).
    """
    G = np.eye(dim)
    a = np.asarray(psi_hat, dtype=float)
    G[6, 7] += 0.5 * a[2]
    G[6, 8] -= 0.5 * a[1]
    G[7, 6] -= 0.5 * a[2]
    G[7, 8] += 0.5 * a[0]
    G[8, 6] += 0.5 * a[1]
    G[8, 7] -= 0.5 * a[0]
    return G


def _check_positive(owner: str, **values: float) -> None:
    for name, value in values.items():
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{owner}.{name} must be finite and > 0, got {value!r}")


DEG = math.pi / 180.0
G_STD = 9.80665
"""Standard gravity [m/s^2]: datasheets give accelerometer figures in g."""


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time noise densities of one IMU (isotropic per sensor), SI units.

    accel_vrw:  accelerometer white noise (velocity random walk) [m/s^2/sqrt(Hz)]
    gyro_arw:   gyro white noise (angle random walk) [rad/s/sqrt(Hz)]
    accel_bias_rw: accelerometer bias random walk [m/s^2/sqrt(s)] (bias instability as a random walk)
    gyro_bias_rw:  gyro bias random walk [rad/s/sqrt(s)]

    gyro_scale_sigma, scale_tau_s: the gyro's scale-factor and axis-misalignment errors (1-sigma of
        the entries of ``T - I`` in ``w_meas = T w + b``, the larger of the two) and the averaging time
        that separates the slow part of the rate from the fast part. They are not states (the paper's 15
        states are kept), yet on a wheel they dominate: 0.2 % of a 20-70 rad/s spin is 0.04-0.14 rad/s,
        ten times a DOT's turn-on bias. Their output error ``(T - I) w`` is a bias that follows the
        slowly varying rate ``w_lp`` (the spin; the yaw rate seen through the spin rotates at the spin
        frequency and averages out). A change ``dw`` of that rate changes this bias by ``(T - I) dw``,
        of variance ``s^2 |dw|^2`` per axis. The gyro-bias variance therefore grows at the rate
        ``2 s^2 |w - w_lp|^2 / tau`` with ``w_lp`` the first-order low pass (time constant ``tau``) of
        the raw rate: a rate step ``dw`` adds ``s^2 |dw|^2`` (to O(dt / tau); spread over ~``tau``), whatever
        ``tau``; a steady spin adds nothing (:func:`gyro_scale_step`). ``gyro_scale_sigma = 0`` disables
        it.
    accel_scale_sigma: the same for the accelerometer (entries of ``T_a - I``). On a wheel gravity turns
        through the sensor frame at the spin rate, so ``(T_a - I) f`` is an error of ``~s_a g`` per axis
        that no sensor-frame bias represents (it turns with the wheel in the sensor frame while its
        rotation average stays put in ``n``). It is added to the accelerometer white noise as the
        density whose velocity variance over ``2 tau`` equals that of a constant ``s_a g`` error:
        ``q_a^2 = accel_vrw^2 + 2 tau (s_a g)^2`` (:meth:`accel_density`).

    The biases are random walks (the paper's F has zero bias blocks, driven by white noise in G).
    The defaults are :meth:`dot_class` (the one declaration of the DOT-class profile).
    """

    accel_vrw: float = 120e-6 * G_STD
    gyro_arw: float = 0.007 * DEG
    accel_bias_rw: float = 30e-6 * G_STD * math.sqrt(2.0 / 100.0)
    gyro_bias_rw: float = 10.0 * DEG / 3600.0 * math.sqrt(2.0 / 100.0)
    gyro_scale_sigma: float = 2e-3
    scale_tau_s: float = 1.0
    accel_scale_sigma: float = 2e-3

    def __post_init__(self) -> None:
        _check_positive(
            "ImuNoise", accel_vrw=self.accel_vrw, gyro_arw=self.gyro_arw,
            accel_bias_rw=self.accel_bias_rw, gyro_bias_rw=self.gyro_bias_rw,
            scale_tau_s=self.scale_tau_s,
        )
        for name in ("gyro_scale_sigma", "accel_scale_sigma"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"ImuNoise.{name} must be finite and >= 0, got {v!r}")

    @classmethod
    def dot_class(cls) -> ImuNoise:
        """The noise profile of a Movella (Xsens) DOT-class MEMS IMU: the class defaults.

        Datasheet figures (Xsens DOT user manual XD0502P, sensor specifications; the same MEMS figures
        as the Xsens MTi-1 table in Trans. Aerospace Research 2023, doi 10.2478/tar-2023-0022): gyro
        noise density 0.007 deg/s/sqrt(Hz), in-run bias instability 10 deg/h; accelerometer noise
        density 120 ug/sqrt(Hz), bias instability 0.03 mg. The white noise is used as it is; each bias
        instability ``B`` becomes a random walk ``B sqrt(2 / tau_b)`` (the density of a Gauss-Markov
        process of sigma ``B``) with ``tau_b = 100 s`` (the datasheet gives no correlation time). Scale
        factor and axis misalignment are not in the datasheet: 0.2 % for both sensors (typical of a
        factory-calibrated MEMS unit) with ``tau = 1 s``, above a slowly rolling wheel's spin period.
        The standstill statistics of the WID wheel DOTs (:func:`filters.noise_id.standstill_noise`,
        ``scripts/imu_noise_id.py``): gyro white noise 1-2x the datasheet; accelerometer 2-14x (engine
        idling: vibration, which is real specific force the mechanization integrates, not sensor noise).
        The simulator declares its own truth model (:func:`recordings.sim_errors.dot_class`); the two
        agree where the datasheet speaks.
        """
        return cls()

    def scaled(self, factor: float) -> ImuNoise:
        """All densities times ``factor`` (tuning)."""
        _check_positive("ImuNoise.scaled", factor=factor)
        return replace(
            self, accel_vrw=self.accel_vrw * factor, gyro_arw=self.gyro_arw * factor,
            accel_bias_rw=self.accel_bias_rw * factor, gyro_bias_rw=self.gyro_bias_rw * factor,
        )

    @property
    def gyro_scale_rate(self) -> float:
        """``2 s^2 / tau`` [1/s]: the gyro-bias variance rate per unit ``|w - w_lp|^2``."""
        return 2.0 * self.gyro_scale_sigma**2 / self.scale_tau_s

    def accel_density(self) -> float:
        """Accelerometer white-noise density the filter uses [m/s^2/sqrt(Hz)]: VRW and the scale term."""
        return math.sqrt(self.accel_vrw**2 + 2.0 * self.scale_tau_s * (self.accel_scale_sigma * G_STD) ** 2)

    def spectral_density(self) -> np.ndarray:
        """Diagonal of the white-noise spectral density Qc of w = [w_a, w_g, w_ba, w_bg] (12,)."""
        return np.repeat(
            np.array([self.accel_density(), self.gyro_arw, self.accel_bias_rw, self.gyro_bias_rw]) ** 2, 3
        )


def gyro_scale_step(noise: ImuNoise, w_s: np.ndarray, dt: np.ndarray, w_lp: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample gyro-bias variance of the scale-factor term, and the low pass after the samples.

    ``w_s`` (n, 3) raw rates, ``dt`` (n,) their intervals, ``w_lp`` (3,) the low-passed rate before them.
    Returns ``q`` (n,) with ``q_k = 2 s^2 / tau |w_k - w_lp,k-1|^2 dt_k`` (added to each gyro-bias
    diagonal) and the new ``w_lp``; ``w_lp,k = w_lp,k-1 + dt_k / (tau + dt_k) (w_k - w_lp,k-1)``
    (backward Euler, stable at any dt). The compiled kernel (:func:`filters.kernels.increment_block`)
    does the same per sample.
    """
    q = np.empty(len(dt))
    lp = np.asarray(w_lp, dtype=float).copy()
    rate, tau = noise.gyro_scale_rate, noise.scale_tau_s
    for k in range(len(dt)):
        d = w_s[k] - lp
        q[k] = rate * float(d @ d) * dt[k]
        lp += dt[k] / (tau + dt[k]) * d
    return q, lp


@dataclass(frozen=True)
class InitialUncertainty:
    """1-sigma initial errors that make P0 (diagonal).

    pos_std [m], vel_std [m/s], tilt_std (roll/pitch about horizontal axes) [rad], yaw_std [rad],
    accel_bias_std [m/s^2], gyro_bias_std [rad/s]. Defaults: position from a 1.5 m GNSS fix, at rest,
    heading known to ~3 deg; accelerometer turn-on bias 0.05 m/s^2 (5 mg: the RMS of ``|mean f| - g``
    over the WID wheel DOTs' standstill segments, ``scripts/imu_noise_id.py``; the datasheet gives
    none), tilt from accelerometer levelling, whose error is that bias over g; gyro turn-on bias 1 deg/s
    (replaced by the rest-window estimate when the Tracker levels at rest).
    """

    pos_std: float = 2.0
    vel_std: float = 0.1
    tilt_std: float = 0.05 / G_STD
    yaw_std: float = math.radians(3.0)
    accel_bias_std: float = 0.05
    gyro_bias_std: float = math.radians(1.0)

    def __post_init__(self) -> None:
        _check_positive(
            "InitialUncertainty", pos_std=self.pos_std, vel_std=self.vel_std, tilt_std=self.tilt_std,
            yaw_std=self.yaw_std, accel_bias_std=self.accel_bias_std, gyro_bias_std=self.gyro_bias_std,
        )

    def P0(self) -> np.ndarray:
        """Diagonal initial error covariance (15, 15); psi is in n, so tilt is x/y and yaw is z."""
        d = np.concatenate([
            np.full(3, self.pos_std), np.full(3, self.vel_std),
            [self.tilt_std, self.tilt_std, self.yaw_std],
            np.full(3, self.accel_bias_std), np.full(3, self.gyro_bias_std),
        ])
        return np.diag(d**2)


def error_state(x_hat: NominalState, x_true: NominalState) -> np.ndarray:
    """The error dx (15,) of ``x_hat`` relative to ``x_true``: the exact inverse of :func:`inject`.

    ``inject(x_hat, error_state(x_hat, x_true)) == x_true``; psi = Log(q_hat * conj(q_true)).
    """
    dx = np.empty(N_ERR)
    dx[P] = x_hat.p_n - x_true.p_n
    dx[V] = x_hat.v_n - x_true.v_n
    dx[PHI] = quat_to_rotvec(quat_mul(x_hat.q_nb, quat_conj(x_true.q_nb)))
    dx[BA] = x_true.b_a - x_hat.b_a
    dx[BG] = x_true.b_g - x_hat.b_g
    return dx
