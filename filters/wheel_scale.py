"""The wheels' common rolling-radius scale and the mechanized wheel's toe as augmented states of the wheel
epoch.

Why: a wheel's speed is its spin times an effective rolling radius that is known only to a fraction of a
per cent (tyre pressure, load, wear, temperature; the WID car's radii are fitted per trial to 0.2-0.5 %).
That error is a *constant* speed scale, the same sign on every epoch: as white noise in R it is averaged
away (the filter then trusts the distance it integrates to millimetres and drifts along track by the
scale times the distance), and an R large enough to cover it switches the wheel speed off. So the common
part is estimated, as the odometry filter does: a random constant ``eps`` (prior sigma
``wheel_scale_std``, a slow random walk that reaches that sigma again in ``wheel_scale_time_s``) with

``true speed = (1 + eps) * measured speed``  for the mechanized wheel and every other wheel.

Every speed row ``z ~ u(x) + noise`` of a wheel epoch becomes ``z (1 + eps) ~ u(x)``, i.e. ``h' = h - eps
z`` and, in the filter's error convention (estimate - truth, as every augmented parameter), the column
``+z``. GNSS makes ``eps`` observable as soon as the vehicle has driven a few tens of metres. The wheels'
radius errors relative to each other stay in R (``wheel_radius_rel_std``) and in the odometry heading
increment's own bias state (:mod:`filters.odometry`).

The rows come from the compiled wheel epoch (:func:`filters.wheel_kernels.wheel_epoch`), which knows nothing
of ``eps``: :func:`extend_rows` adds the term, the column and the change of ``S`` (and re-gates the rows)
afterwards, O(m) per row.

**Toe** (key ``wheel_toe``, rad): a wheel whose plane is turned by ``toe`` against the direction its
centre moves rolls with its centre moving across its own axle at ``toe`` times its forward speed. The NHC
reads the lateral direction from the mechanized wheel's own axle, so without the state it declares zero a
lateral velocity that is a constant fraction of the speed, and the filter's velocity turns by ``toe``
against the track: a cross-track drift of ``toe`` x distance that GNSS pulls back with a lag (the
lateral error of docs/filter.md "Stage 3"). What makes it: the static toe of the car's rear axle
(alignment specifications put a rear wheel's toe-in at 0-0.25 deg, with tolerances of about 0.1-0.2
deg) and the slip angle of the lateral force a sloped road (crown, ~2 %) asks of the tyres (~0.02 g at a
lateral-force coefficient of ~0.15 per degree of slip: ~0.1 deg). Prior sigma ``wheel_toe_std`` 0.3 deg
covers both; the random walk regains it in ``wheel_toe_time_s`` (600 s: the road's slope changes with
the road). A turn's slip angle (lateral acceleration over the tyres' cornering stiffness) changes with
every turn and is not part of it. Only the lateral NHC row carries the toe (the compiled rows,
:func:`filters.wheel_kernels.wheel_epoch_rows`): its effect on the own wheel's forward speed is second
order (``toe^2 / 2``), on the lever of the other wheels and the antenna ``toe`` x metres (mm).
Off (``wheel_toe_std`` 0) for a skid-steer platform, as the scale.
"""

from __future__ import annotations

import numpy as np

from filters.esekf import ESEKF
from filters.state import N_ERR
from recordings.model import Platform

SCALE_KEY = "wheel_scale"  # the augmented parameter eps (dimensionless)
TOE_KEY = "wheel_toe"  # the mechanized wheel's toe [rad]


def skid_steers(platform: Platform) -> bool:
    """Whether ``platform`` turns by skidding: no steered wheel and wheels on two or more axles (a
    skid-steer robot). Its wheels slip sideways and along track in every turn (the ICR of each side lies
    outside the wheels), so spin x radius is not a rolling speed there; a common constant scale would
    absorb the turn slip and be confidently wrong on the straights, so the scale state is for rolling
    platforms only (a car, a differential drive)."""
    if any(w.steered for w in platform.wheels):
        return False
    axles = {round(float(w.center_v[0]), 2) for w in platform.wheels}
    return len(axles) >= 2


def ensure_scale(ekf: ESEKF, std: float, time_s: float, dt: float, key: str = SCALE_KEY) -> int:
    """The column of ``eps`` (or of the parameter ``key``, e.g. :data:`TOE_KEY`) in the filter state,
    added with its prior sigma ``std`` when missing (e.g. after a reset, which drops every augmented
    state), its random walk over ``dt`` added (the prior variance again in ``time_s``)."""
    try:
        col, _ = ekf.clone_index(key)
    except KeyError:
        ekf.add_parameter(key, 0.0, std * std)
        col, _ = ekf.clone_index(key)
        return col
    ekf.inflate(col, std * std * dt / time_s)
    return col


def extend_rows(ekf: ESEKF, col: int, speed_rows: np.ndarray, z: np.ndarray, y: np.ndarray, H: np.ndarray,
                R: np.ndarray, S: np.ndarray, gate: np.ndarray, cols: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The rows of a wheel epoch with the scale ``eps`` (column ``col``): ``speed_rows`` (m,) bool marks
    the speed rows (not the NHC ones); ``H``'s columns are the states ``cols`` (None: the first 15).
    Returns the innovation, the full-width ``H`` (m, dim), ``S`` and the per-row gate result
    (``y_i^2 <= gate_i S_ii``) of the extended model. ``R`` is unchanged."""
    P = ekf.kf.P
    eps = float(ekf.clones[[c.key for c in ekf.clones].index(SCALE_KEY)].value[0])
    m, d = H.shape[0], ekf.dim
    g = np.where(speed_rows, z, 0.0)  # the column of eps
    y2 = y + eps * g
    Hf = np.zeros((m, d))
    if cols is None:
        Hf[:, :N_ERR] = H
        c = H @ P[:N_ERR, col]  # H P_x,eps
    else:
        Hf[:, cols] = H
        c = H @ P[cols, col]
    Hf[:, col] = g
    S2 = S + np.outer(g, c) + np.outer(c, g) + P[col, col] * np.outer(g, g)
    keep = y2 * y2 <= gate * np.diag(S2)
    return y2, Hf, S2, keep
