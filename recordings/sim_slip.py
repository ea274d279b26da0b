"""Wheel-slip models of the simulator: longitudinal slip and skid-steer (ICR) slip of the wheel spins.

:class:`SlipModel` is an optional extra slip ratio ``s(t)`` on every wheel (constant plus smooth
random); :class:`SkidSlipModel` the ICR kinematics of skid steering plus slip under acceleration (on by
default for the skid-steer robot). :mod:`recordings.simulate` applies both to the wheel spins:
``theta_dot = (1 + s(t) + k_a du/dt) (u - r y_ICR) / radius``. Pure: no I/O, randomness only from the
generator passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SlipModel:
    """Longitudinal wheel slip: spin = (1 + s(t)) x rolling speed / radius.

    ``ratio`` is a constant slip ratio for every wheel; ``noise_std`` adds a smooth, zero-mean random
    slip per wheel (a sum of 6 random sinusoids between ``f_min_hz`` and ``f_max_hz``, seeded).
    """

    ratio: float = 0.0
    noise_std: float = 0.0
    f_min_hz: float = 0.05
    f_max_hz: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.ratio) and -0.5 < self.ratio < 0.5):
            raise ValueError(f"SlipModel.ratio must be in (-0.5, 0.5), got {self.ratio!r}")
        if not (math.isfinite(self.noise_std) and 0.0 <= self.noise_std < 0.2):
            raise ValueError(f"SlipModel.noise_std must be in [0, 0.2), got {self.noise_std!r}")
        if not (0.0 < self.f_min_hz <= self.f_max_hz):
            raise ValueError("SlipModel needs 0 < f_min_hz <= f_max_hz")


@dataclass(frozen=True)
class SkidSlipModel:
    """Skid-steer wheel slip: ICR kinematics of the side spins plus longitudinal slip under acceleration.

    A skid-steer vehicle turns by skidding: each side's tread (here its two wheels) rotates about an
    instantaneous centre of rotation (ICR) that lies outside the wheel line, so the wheels spin as if
    the track were wider (Mandow, Martinez, Morales, Blanco, Garcia-Cerezo, Gonzalez, "Experimental
    kinematics for wheeled skid-steer mobile robots", IROS 2007). For a symmetric vehicle whose origin
    has no lateral velocity (x_ICR = 0, as the simulator's trajectories define it) the spin of a wheel
    at lateral position ``y_w`` is ``(u - r y_ICR) / radius`` with ``y_ICR = icr_expansion * y_w``; the
    wheel centre still moves with the rigid body at ``u - r y_w``, so in a turn the outer wheels spin
    faster and the inner ones slower than they roll. In a turn on the spot the spin is ``icr_expansion``
    times the rolling spin; driving straight it is exact. The mean of a left and a right wheel's spin
    is still the speed of their midpoint (symmetric ICRs): the error sits in the difference.

    Literature values (as recalled from the papers; their tables were not re-checked for this model):
    Mandow et al. identify the wheeled Pioneer 3-AT's side ICRs at about 1.5 times its half track on
    hard ground (expansion factor chi ~ 1.5, |y_ICR| ~ 0.3 m against a ~0.2 m half track) with x_ICR
    within a few cm of zero, and a larger factor for the tracked Auriga-alpha; Wang et al., "Analysis
    and experimental kinematics of a skid-steering wheeled robot based on a laser scanner sensor",
    Sensors 15:9681 (2015), identify the P3-AT's "ICR coefficient" chi and find it depends on the path
    curvature and the speed; Pentzer, Brennan, Reichard, "Model-based prediction of skid-steer robot
    kinematics using online estimation of track instantaneous centers of rotation", J. Field Robotics
    (2014), estimate the ICRs online on a wheeled and a tracked robot. The default
    ``icr_expansion`` = 1.5 is the low end of the 1.5-2 range quoted for small robots; chi is taken
    constant (no curvature or speed dependence).

    ``accel_slip`` [s^2/m]: the longitudinal slip ratio per m/s^2 of the vehicle's forward acceleration
    (spin faster than rolling when speeding up, slower when braking). A wheel needs slip to transmit a
    traction force: ``s = mu / C_x`` with ``mu = a / g`` the traction coefficient and ``C_x`` the
    normalized longitudinal slip stiffness (Pacejka, "Tire and Vehicle Dynamics": ~10-20 for pneumatic
    tyres on hard ground, lower for small solid robot wheels and loose ground). The default 0.01 s^2/m
    is ``C_x`` = 1 / (g 0.01) ~ 10: 1 % slip at 1 m/s^2.

    A load-dependent rolling radius is not modelled: on the robot the load transfer in a 1 m/s^2 turn
    is ~4 % of a wheel's load (centre of mass ~5 cm above the axles, half track 0.135 m), which moves
    the rolling radius by well under 0.1 %.
    """

    icr_expansion: float = 1.5
    accel_slip: float = 0.01

    def __post_init__(self) -> None:
        if not (isinstance(self.icr_expansion, (int, float)) and 1.0 <= self.icr_expansion <= 3.0):
            raise ValueError(f"SkidSlipModel.icr_expansion must be in [1, 3], got {self.icr_expansion!r}")
        if not (isinstance(self.accel_slip, (int, float)) and 0.0 <= self.accel_slip < 0.1):
            raise ValueError(f"SkidSlipModel.accel_slip must be in [0, 0.1) s^2/m, got {self.accel_slip!r}")


def wheel_slip_ratio(model: SlipModel, t_rel: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The longitudinal slip ratio ``s(t)`` of one wheel at times ``t_rel`` [s] since the start.

    The constant ``model.ratio`` plus, with ``model.noise_std`` > 0, the seeded sum of 6 sinusoids
    (rms ``noise_std``) drawn from ``rng`` (one independent stream per wheel, drawn from only then).
    """
    val = np.full_like(t_rel, model.ratio)
    if model.noise_std > 0.0:
        n = 6
        f = rng.uniform(model.f_min_hz, model.f_max_hz, n)
        ph = rng.uniform(0.0, 2.0 * math.pi, n)
        a = rng.standard_normal(n)
        a *= model.noise_std * math.sqrt(2.0) / np.linalg.norm(a)  # rms of the sum = noise_std
        val = val + np.sum(a[:, None] * np.sin(2.0 * math.pi * f[:, None] * t_rel + ph[:, None]), 0)
    return val
