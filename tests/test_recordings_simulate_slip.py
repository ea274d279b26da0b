"""Skid-steer slip of the simulator (recordings.sim_slip.SkidSlipModel): ICR spin kinematics, slip under
acceleration, which configurations use it, and that noiseless IMU data still integrate to the truth."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from test_recordings_simulate import DT, reference_strapdown

from recordings.platforms import rosbot_xl, wid_car
from recordings.sim_errors import ideal_imu
from recordings.sim_slip import SkidSlipModel
from recordings.simulate import SimConfig, simulate_with_truth
from recordings.trajectories import Segment, TrajectorySpec, periodic_mix, smoothstep


@dataclass(frozen=True)
class SpinOnTheSpot:
    """Turn on the spot: u = 0, yaw rate ramps (quintic) to ``rate`` over 1 s and holds."""

    rate: float = 1.5
    yaw0: float = 0.0

    def durations(self, total_s: float) -> list[float]:
        return [total_s]

    def evaluate(self, t: np.ndarray, total_s: float) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        return np.zeros_like(t), self.rate * smoothstep(t)


def _sim(**kw):
    base = {"duration": 6.0, "seed": 4, "gnss": None, "imu_errors": ideal_imu()}
    return simulate_with_truth(SimConfig(**(base | kw)))


def test_turn_on_the_spot_spins_by_the_expansion_factor() -> None:
    chi = 1.7
    rec, truth = _sim(trajectory=SpinOnTheSpot(), skid_slip=SkidSlipModel(icr_expansion=chi, accel_slip=0.0))
    _, exact = _sim(trajectory=SpinOnTheSpot(), skid_slip=None)
    late = truth.wheels["RL"].t > 2.0
    for pos in ("FL", "FR", "RL", "RR"):
        w = rec.platform.wheel(pos)
        spin = truth.wheels[pos].theta_dot[late]
        rolling = -1.5 * w.center_v[1] / w.radius  # rad/s: the rolling spin of a wheel at y_w
        np.testing.assert_allclose(exact.wheels[pos].theta_dot[late], rolling, rtol=1e-9)
        np.testing.assert_allclose(spin / rolling, chi, rtol=1e-9)
        # The wheel centre moves with the rigid body either way (only the spin differs).
        np.testing.assert_allclose(truth.wheels[pos].p_n, exact.wheels[pos].p_n, atol=1e-12)
    # The hub gyros see it: the left-right spin difference times the radius is chi x track x yaw rate.
    r_w = rec.platform.wheel("RL").radius
    sel = rec.imus["RL"].t > 2.0
    diff = (-rec.imus["RR"].w_s[sel, 2] - rec.imus["RL"].w_s[sel, 2]) * r_w
    # (up to the interval-mean / coning term of an increment sample, ~1e-5 m/s here)
    np.testing.assert_allclose(diff, chi * rec.platform.track_width * 1.5, atol=5e-5)


def test_straight_constant_speed_rolls_exactly() -> None:
    traj = TrajectorySpec((Segment("straight", None, speed=1.0),))
    rec, truth = _sim(trajectory=traj, duration=8.0)
    assert rec.provenance.config["skid_slip"] == {"icr_expansion": 1.5, "accel_slip": 0.01}
    late = truth.wheels["RL"].t > 3.0  # after the 1.5 s speed ramp
    for pos in ("FL", "RR"):
        w = rec.platform.wheel(pos)
        np.testing.assert_allclose(truth.wheels[pos].theta_dot[late], 1.0 / w.radius, rtol=1e-9)


def test_acceleration_slip_sign_and_size() -> None:
    k = 0.02
    traj = TrajectorySpec((Segment("straight", 4.0, speed=1.0), Segment("stop")), ramp_s=1.5)
    rec, truth = _sim(trajectory=traj, duration=8.0, skid_slip=SkidSlipModel(accel_slip=k))
    exact, ex_truth = _sim(trajectory=traj, duration=8.0, skid_slip=None)
    t = truth.wheels["RL"].t
    u = ex_truth.wheels["RL"].theta_dot * rec.platform.wheel("RL").radius  # exact rolling speed
    du = np.gradient(u, t)
    moving = u > 0.05
    s = np.zeros_like(u)
    s[moving] = truth.wheels["RL"].theta_dot[moving] / ex_truth.wheels["RL"].theta_dot[moving] - 1.0
    speeding_up, braking = moving & (du > 0.3), moving & (du < -0.3)
    assert speeding_up.sum() > 30 and braking.sum() > 30
    assert np.all(s[speeding_up] > 0.0) and np.all(s[braking] < 0.0)
    np.testing.assert_allclose(s[moving], k * du[moving], atol=2e-4)  # slip ratio = k a
    assert 0.015 < s[moving].max() < 0.03  # quintic ramp to 1 m/s in 1.5 s: peak 1.25 m/s^2 -> 2.5 %
    np.testing.assert_array_equal(rec.truth.p_n, exact.truth.p_n)  # the vehicle moves the same


def test_on_for_the_skid_robot_off_for_the_car_and_ideal() -> None:
    robot = SimConfig(duration=10.0, gnss=None)
    assert robot.active_skid_slip() == SkidSlipModel()
    assert SimConfig(duration=10.0, gnss=None, ideal=True).active_skid_slip() is None
    assert SimConfig(duration=10.0, gnss=None, skid_slip=None).active_skid_slip() is None
    car = SimConfig(platform=wid_car(), kinematics="ackermann", duration=10.0, gnss=None)
    assert car.active_skid_slip() is None
    with pytest.raises(ValueError, match="icr_expansion"):
        SkidSlipModel(icr_expansion=0.9)
    with pytest.raises(ValueError, match="icr_expansion"):
        SkidSlipModel(icr_expansion=math.nan)
    with pytest.raises(ValueError, match="accel_slip"):
        SkidSlipModel(accel_slip=-0.01)
    with pytest.raises(ValueError, match="skid_slip"):
        SimConfig(duration=10.0, skid_slip=1.5)  # type: ignore[arg-type]


@pytest.mark.parametrize("imu_id", ["RL", "FR_radial"])
def test_noiseless_wheel_imu_integrates_to_truth_with_slip(imu_id: str) -> None:
    """Attitude follows the slipping spin angle, position the rigid-body wheel centre."""
    traj = periodic_mix(duration_s=40.0, speed=1.2, amplitude=0.3, period=4.0, radius=0.8)
    rec, truth = _sim(platform=rosbot_xl(radial=True), trajectory=traj, duration=40.0)
    exact, ex_truth = _sim(platform=rosbot_xl(radial=True), trajectory=traj, duration=40.0, skid_slip=None)
    st, s = truth.sensors[imu_id], rec.imus[imu_id]
    P, _, Cs = reference_strapdown(st.C_ns[0], st.v_n[0], st.p_n[0], s.w_s, s.f_s, DT)
    assert np.max(np.abs(P - st.p_n)) < 1e-3
    assert np.max(np.abs(Cs - st.C_ns)) < 1e-9
    spec = rec.platform.imu(imu_id)
    centre = P - np.einsum("nij,j->ni", Cs @ st.C_mount_true.T, spec.lever_arm)
    wt = truth.wheels[str(spec.wheel)]
    k = np.searchsorted(st.t, wt.t)
    assert np.max(np.abs(centre[k] - wt.p_n)) < 1e-3
    np.testing.assert_allclose(wt.p_n, ex_truth.wheels[str(spec.wheel)].p_n, atol=1e-12)
    # ... while the wheel angle drifts away from rolling (~6 rad of slip over this drive).
    d_theta = wt.theta - ex_truth.wheels[str(spec.wheel)].theta
    assert np.max(np.abs(d_theta)) > 3.0
