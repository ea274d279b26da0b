"""Zero-velocity update: a car whose wheels do not turn stands still.

A car moves only by turning its wheels (no sliding sideways on a road), so while every wheel IMU of the
platform turns slower than ``zupt_speed_mps`` over a wheel interval the vehicle stands, and the
mechanized IMU's velocity is zero in every direction, not only along the wheel (the wheel speed's row)
and across it to the NHC's tolerance. The NHC's R is sized for driving (tyre slip, toe and the axle tilt
the filter does not model: tens of cm/s after the NEES fit), which at a standstill lets the lateral and
vertical velocity wander at a few cm/s and the position drift tens of centimetres while the covariance
says it stands (measured on WID trial 08: docs/filter.md, "Zero-velocity update"). The update
``v_n = 0`` with ``zupt_std`` per axis holds it.

The test needs every wheel: the mechanized one from the filter's own samples and each other wheel IMU
from its stream; a wheel without samples in the interval (a gap) gives no decision and no update, so a
standstill is never assumed where a wheel is not seen.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from filters.heading import mean_wheel_speed
from filters.measurements import ImuGeometry, Measurement
from filters.state import N_ERR, NominalState, V
from recordings.model import Recording

_QUICK = 3.0  # the own wheel's instantaneous speed above this x the threshold: driving, nothing to test


@dataclass(frozen=True)
class StandstillTest:
    """The wheel streams the standstill test reads besides the mechanized IMU's own samples."""

    others: tuple[tuple[ImuGeometry, np.ndarray, np.ndarray], ...]  # (geometry, t, w_s) per other wheel
    speed_mps: float

    @classmethod
    def build(cls, recording: Recording, others: dict[str, ImuGeometry], speed_mps: float) -> StandstillTest:
        """Every other wheel IMU of the platform that has a stream in ``recording``."""
        streams = tuple((g, np.asarray(recording.imus[i].t, dtype=float), np.asarray(recording.imus[i].w_s))
                        for i, g in sorted(others.items()) if i in recording.imus)
        return cls(streams, float(speed_mps))

    def still(self, geom: ImuGeometry, w_now: np.ndarray, t: np.ndarray, w: np.ndarray, t0: float,
              t1: float) -> bool:
        """Whether every wheel turned slower than the threshold on average over ``(t0, t1]``: the
        mechanized one (``geom``, its samples ``t`` / ``w``, its latest rate ``w_now``) and the others."""
        v_max = self.speed_mps
        if abs(float(np.asarray(w_now) @ geom.axle_b)) * geom.radius > _QUICK * v_max:
            return False
        for g, ts, ws in ((geom, t, w), *self.others):
            v = mean_wheel_speed(g, ts, ws, t0, t1)
            if v is None or abs(v) >= v_max:
                return False
        return True


def zero_velocity(x: NominalState, std: float) -> Measurement:
    """``v_n = 0`` (3 rows) with ``std`` [m/s] per axis: the IMU's velocity while the vehicle stands."""
    H = np.zeros((3, N_ERR))
    H[:, V] = -np.eye(3)  # dv = estimate - truth (filters.state)
    return Measurement("zupt", np.zeros(3), np.asarray(x.v_n, dtype=float).copy(), H, np.eye(3) * std * std)
