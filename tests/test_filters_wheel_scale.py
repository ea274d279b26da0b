"""filters.wheel_scale: the wheels' common rolling-radius scale, estimated. A simulated car whose radii
the filter believes 2 % too large: the state finds the scale and the track stays as good as with the right
radii, where without the state it drifts along track; the extended rows against finite differences."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from filters.tracker import Tracker, TrackerConfig
from filters.wheel_scale import SCALE_KEY
from recordings.platforms import wid_car
from recordings.simulate import SimConfig, simulate
from recordings.trajectories import single

SCALE = 1.02  # the radii the filter is given, over the true ones


@pytest.fixture(scope="module")
def car():
    traj = single("weave", speed=6.0, amplitude=4.0, period=10.0, lead_out_s=5.0)
    return simulate(SimConfig(duration=60.0, seed=3, platform=wid_car(), kinematics="ackermann",
                              trajectory=traj, imu_ids=("RL", "RR")))


def _wrong_radii(rec):
    p = rec.platform
    wheels = tuple(replace(w, radius=w.radius * SCALE) for w in p.wheels)
    return replace(rec, platform=replace(p, wheels=wheels))


def _run(rec, **kw):
    cfg = TrackerConfig(imu_id="RL", heading="truth", wminet=False, wheel_speed=True, nhc=True, **kw)
    trk = Tracker(rec, cfg).run()
    h, tr = trk.history, rec.truth
    e = np.column_stack([np.interp(h.t, tr.t, tr.p_n[:, a]) - h.p_n[:, a] for a in range(2)])
    return trk, float(np.sqrt(np.mean(np.sum(e[h.t > h.t[0] + 20.0] ** 2, axis=1))))


@pytest.mark.slow
def test_scale_state_finds_a_two_percent_radius_error(car) -> None:
    wrong = _wrong_radii(car)
    trk, err = _run(wrong)
    eps = float(trk.ekf.clones[[c.key for c in trk.ekf.clones].index(SCALE_KEY)].value[0])
    assert eps == pytest.approx(1.0 / SCALE - 1.0, abs=0.003)  # true speed = (1 + eps) measured
    col, _ = trk.ekf.clone_index(SCALE_KEY)
    assert np.sqrt(trk.ekf.kf.P[col, col]) < 0.005  # GNSS made it observable
    _, err_right = _run(car)
    _, err_off = _run(wrong, wheel_scale_std=0.0)
    assert err < 1.3 * err_right
    assert err_off > 1.3 * err


def test_extended_rows_match_finite_differences() -> None:
    """``h' = h - eps z``: the innovation moves by ``z d_eps`` and the column is ``+z`` (est - truth)."""
    from filters.esekf import ESEKF
    from filters.mechanization import MechanizationSettings
    from filters.state import N_ERR, ImuNoise, NominalState
    from filters.wheel_scale import ensure_scale, extend_rows

    x = NominalState(np.zeros(3), np.array([5.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3),
                     np.zeros(3))
    ekf = ESEKF(x, np.eye(N_ERR) * 0.01, 0.0, np.array([0.0, 0.0, 9.8]), np.zeros(3), ImuNoise(),
                MechanizationSettings(9.8))
    col = ensure_scale(ekf, 0.01, 600.0, 0.1)
    ekf.clones[-1].value[0] = 0.004
    rng = np.random.default_rng(1)
    z, y, H = rng.normal(size=3) + 5.0, rng.normal(size=3) * 0.1, rng.normal(size=(3, N_ERR))
    R = np.full(3, 0.01)
    S = H @ ekf.kf.P[:N_ERR, :N_ERR] @ H.T + np.diag(R)
    rows = np.array([True, False, True])
    y2, Hf, S2, keep = extend_rows(ekf, col, rows, z, y, H, R, S, np.full(3, np.inf))
    assert np.allclose(y2 - y, 0.004 * z * rows)
    assert np.allclose(Hf[:, col], z * rows) and np.allclose(Hf[:, :N_ERR], H)
    assert np.allclose(S2, Hf @ ekf.kf.P @ Hf.T + np.diag(R))
    assert keep.all()


def test_scale_state_only_on_rolling_platforms() -> None:
    """A skid-steer robot (no steered wheel, two fixed axles) gets no scale state: its turn slip is not a
    rolling radius; the car (steered fronts) and a one-axle differential drive keep it."""
    from filters.tracker import Tracker, TrackerConfig
    from filters.wheel_scale import skid_steers
    from recordings.platforms import rosbot_xl

    robot, car = rosbot_xl(), wid_car()
    assert skid_steers(robot) and not skid_steers(car)
    rear_only = replace(robot, wheels=tuple(w for w in robot.wheels if w.position in ("RL", "RR")))
    assert not skid_steers(rear_only)
    rec = simulate(SimConfig(duration=20.0, seed=1, imu_ids=("RL",)))
    assert skid_steers(rec.platform)
    assert Tracker(rec, TrackerConfig(imu_id="RL", wheel_scale_std=0.01)).cfg.wheel_scale_std == 0.0
