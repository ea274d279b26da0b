"""Simulator physics and behaviour: strapdown consistency, rolling, turning, gravity, errors, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from recordings.conventions import G0, gravity_n, rotvec_to_dcm, wrap_angle
from recordings.gnss_model import GnssErrorModel
from recordings.platforms import platform_by_name, rosbot_xl, wid_car
from recordings.sim_errors import ImuErrorModel, ideal_imu
from recordings.sim_slip import SlipModel
from recordings.simulate import SimConfig, fine_rate, periodic_dataset, simulate, simulate_with_truth
from recordings.trajectories import Segment, TrajectorySpec, heading_amplitude, periodic_mix, single

DT = 1.0 / 120.0


def reference_strapdown(
    C0: np.ndarray, v0: np.ndarray, p0: np.ndarray, w_s: np.ndarray, f_s: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimal ENU strapdown integrator (the simulator's sample definition, see recordings.simulate).

    C_k = C_{k-1} Exp(w dt); v_k = v_{k-1} + C_{k-1} Exp(w dt / 2) f dt + g dt; p by the trapezoid rule.
    Returns positions and velocities at t0 and every sample, and the attitudes.
    """
    n = w_s.shape[0]
    E, H = rotvec_to_dcm(w_s * dt), rotvec_to_dcm(0.5 * w_s * dt)
    g_n = gravity_n(G0)
    C, v, p = C0.copy(), v0.copy(), p0.copy()
    P, V, Cs = np.empty((n + 1, 3)), np.empty((n + 1, 3)), np.empty((n + 1, 3, 3))
    P[0], V[0], Cs[0] = p, v, C
    for k in range(n):
        v_new = v + (C @ H[k]) @ f_s[k] * dt + g_n * dt
        p = p + 0.5 * (v + v_new) * dt
        v = v_new
        C = C @ E[k]
        P[k + 1], V[k + 1], Cs[k + 1] = p, v, C
    return P, V, Cs


@pytest.fixture(scope="module")
def robot_ideal():
    """60 s of brisk periodic driving (up to ~1.5 m/s, tight figure-eight), noiseless, radial IMUs too."""
    traj = periodic_mix(duration_s=60.0, speed=1.4, amplitude=0.3, period=4.0, radius=0.8)
    cfg = SimConfig(platform=rosbot_xl(radial=True), trajectory=traj, duration=60.0, seed=3, ideal=True)
    return simulate_with_truth(cfg)


@pytest.mark.parametrize("imu_id", ["RL", "FR", "FL_radial", "chassis"])
def test_strapdown_reproduces_truth_to_millimetres(robot_ideal, imu_id: str) -> None:
    rec, truth = robot_ideal
    st, s = truth.sensors[imu_id], rec.imus[imu_id]
    assert rec.duration == pytest.approx(60.0)
    P, V, Cs = reference_strapdown(st.C_ns[0], st.v_n[0], st.p_n[0], s.w_s, s.f_s, DT)
    # The drive is real: tens of metres, fast spin.
    assert np.ptp(st.p_n[:, 0]) + np.ptp(st.p_n[:, 1]) > 20.0
    assert np.max(np.abs(P - st.p_n)) < 1e-3  # millimetres over 60 s (measured ~1e-4 m)
    assert np.max(np.abs(V - st.v_n)) < 1e-8
    assert np.max(np.abs(Cs - st.C_ns)) < 1e-10
    spec = rec.platform.imu(imu_id)
    if spec.role == "wheel":
        assert np.max(np.abs(s.w_s[:, 2])) > 20.0  # spinning wheel (rad/s)
        # Wheel centre from the integrated sensor pose: p_c = p_s - C_nw lever, C_nw = C_ns C_ws^T.
        lever_n = np.einsum("nij,j->ni", Cs @ st.C_mount_true.T, spec.lever_arm)
        centre = P - lever_n
        wt = truth.wheels[str(spec.wheel)]
        k = np.searchsorted(st.t, wt.t)  # truth grid == IMU grid (both 120 Hz)
        np.testing.assert_allclose(st.t[k], wt.t, atol=1e-12)
        assert np.max(np.abs(centre[k] - wt.p_n)) < 1e-3


def _yaw_rate(rec) -> np.ndarray:
    yaw = np.unwrap(rec.truth.yaw)
    return np.gradient(yaw, rec.truth.t)


def _interval_means(rec) -> tuple[np.ndarray, np.ndarray]:
    """Mean forward speed (trapezoid) and exact mean yaw rate over each 1/120 s truth interval."""
    yaw = np.unwrap(rec.truth.yaw)
    u = rec.truth.v_n[:, 0] * np.cos(yaw) + rec.truth.v_n[:, 1] * np.sin(yaw)
    return 0.5 * (u[1:] + u[:-1]), np.diff(yaw) / DT


def test_spin_rate_times_radius_is_wheel_speed(robot_ideal) -> None:
    rec, truth = robot_ideal
    plat = rec.platform
    u_mean, r_mean = _interval_means(rec)
    for pos in ("FL", "FR", "RL", "RR"):
        w = plat.wheel(pos)
        s = rec.imus[pos]
        np.testing.assert_allclose(rec.truth.t[1:], s.t, atol=1e-12)  # sample k covers truth k-1..k
        sign = 1.0 if pos[1] == "L" else -1.0
        v_fwd = u_mean - r_mean * w.center_v[1]
        spin_speed = sign * s.w_s[:, 2] * w.radius
        # Up to the third-order coning term of a rotation-vector increment (spin x yaw^2 / 12 per
        # sample, ~1e-4 m/s here) the spin rate is exactly the mean rolling speed / radius.
        assert np.max(np.abs(spin_speed - v_fwd)) < 5e-4  # m/s, at speeds up to ~2 m/s
        assert np.max(v_fwd) > 1.3
        # The simulator's own wheel truth (instantaneous) agrees too.
        wt = truth.wheels[pos]
        yaw = np.unwrap(rec.truth.yaw)
        u = rec.truth.v_n[:, 0] * np.cos(yaw) + rec.truth.v_n[:, 1] * np.sin(yaw)
        r_inst = np.gradient(yaw, rec.truth.t)
        np.testing.assert_allclose(wt.theta_dot * w.radius, u - r_inst * w.center_v[1], atol=5e-3)


def test_left_right_spin_difference_is_track_times_yaw_rate(robot_ideal) -> None:
    rec, _ = robot_ideal
    plat = rec.platform
    r = plat.wheel("RL").radius
    _, r_mean = _interval_means(rec)
    assert np.max(np.abs(r_mean)) > 2.0
    for front_back in ("F", "R"):
        wl = rec.imus[front_back + "L"].w_s[:, 2]
        wr = -rec.imus[front_back + "R"].w_s[:, 2]
        diff = (wr - wl) * r
        assert np.max(np.abs(diff - plat.track_width * r_mean)) < 5e-4  # m/s (coning term, see above)
    # The chassis gyro z (axes along the vehicle) is the mean yaw rate over each sample interval.
    ch = rec.imus["chassis"]
    np.testing.assert_allclose(ch.w_s[:, 2], r_mean, atol=1e-9)
    np.testing.assert_allclose(ch.w_s[:, :2], 0.0, atol=1e-12)


def test_specific_force_is_gravity_at_rest() -> None:
    traj = TrajectorySpec((Segment("stop", 5.0), Segment("straight", None, speed=1.0)))
    rec = simulate(SimConfig(trajectory=traj, duration=10.0, seed=1, ideal=True, gnss=None))
    for imu_id, s in rec.imus.items():
        rest = s.t < 4.9
        np.testing.assert_allclose(np.linalg.norm(s.f_s[rest], axis=1), G0, atol=1e-9, err_msg=imu_id)
        np.testing.assert_allclose(s.w_s[rest], 0.0, atol=1e-12)
        moving = s.t > 8.0
        if imu_id != "chassis":
            # Spinning at 1 m / 0.05 m = 20 rad/s; gravity rotates in the sensor x-y plane.
            np.testing.assert_allclose(np.abs(s.w_s[moving, 2]), 20.0, rtol=1e-9)
            fxy = s.f_s[moving, :2]
            # Sample = mean over 1/120 s of a vector rotating 1/6 rad: |mean| = g sinc(theta/2) up to
            # rotation-compensation terms; the centripetal 4 mm x 400 = 1.6 m/s^2 adds in.
            assert 7.5 < np.max(np.linalg.norm(fxy, axis=1)) < 11.5
            assert np.min(fxy[:, 0]) < -7.0 and np.max(fxy[:, 0]) > 7.0
    # Chassis IMU (FLU axes) reads +g on z at rest.
    ch = rec.imus["chassis"]
    np.testing.assert_allclose(ch.f_s[ch.t < 4.9] - [0.0, 0.0, G0], 0.0, atol=1e-9)


def test_noisy_rest_statistics_match_error_model() -> None:
    em = ImuErrorModel(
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
    )
    traj = TrajectorySpec((Segment("stop"),))
    rec = simulate(SimConfig(trajectory=traj, duration=60.0, seed=2, imu_errors=em, gnss=None))
    s = rec.imus["chassis"]
    std_w = s.w_s.std(axis=0)
    std_f = s.f_s.std(axis=0)
    # 7200 samples: the std estimate scatters by 1/sqrt(2N) = 0.8 %.
    np.testing.assert_allclose(std_w, em.gyro_noise_density * math.sqrt(120.0), rtol=0.04)
    np.testing.assert_allclose(std_f, em.accel_noise_density * math.sqrt(120.0), rtol=0.04)
    np.testing.assert_allclose(s.f_s.mean(axis=0), [0.0, 0.0, G0], atol=5e-4)


def test_turn_on_bias_scale_quantization_saturation() -> None:
    em = ImuErrorModel(
        gyro_noise_density=0.0,
        accel_noise_density=0.0,
        gyro_bias_instability=0.0,
        accel_bias_instability=0.0,
        gyro_bias_sigma=0.01,
        mount_misalignment_sigma=0.0,
    )
    traj = TrajectorySpec((Segment("stop", 4.0), Segment("straight", None, speed=1.9)))
    rec = simulate(SimConfig(trajectory=traj, duration=12.0, seed=5, imu_errors=em, gnss=None))
    info = rec.provenance.estimates["sim_truth"]["imus"]
    for imu_id, s in rec.imus.items():
        rest = s.t < 3.5
        b_true = np.array(info[imu_id]["gyro"]["bias_turn_on"])
        assert np.linalg.norm(b_true) > 1e-3
        np.testing.assert_allclose(s.w_s[rest].mean(axis=0), b_true, atol=em.gyro_lsb)
        # Quantized to the LSB.
        q = s.w_s / em.gyro_lsb
        np.testing.assert_allclose(q, np.round(q), atol=1e-6)
        if imu_id != "chassis":
            # 1.9 m/s / 0.05 m = 38 rad/s > 2000 deg/s = 34.9 rad/s: the spin axis saturates.
            fast = s.t > 10.0
            np.testing.assert_allclose(np.abs(s.w_s[fast, 2]), em.gyro_range, atol=em.gyro_lsb)
            assert info[imu_id]["gyro"]["saturated_values"] > 0
            # Scale-factor and axis-misalignment truth are reported.
            T = np.array(info[imu_id]["gyro"]["T"])
            assert T.shape == (3, 3) and 0 < np.max(np.abs(T - np.eye(3))) < 0.02


def test_mount_misalignment_tilts_gravity() -> None:
    em = ideal_imu()
    em = ImuErrorModel(**{**em.__dict__, "mount_misalignment_sigma": math.radians(2.0)})
    traj = TrajectorySpec((Segment("stop"),))
    rec = simulate(SimConfig(trajectory=traj, duration=3.0, seed=11, imu_errors=em, gnss=None))
    ch = rec.imus["chassis"].f_s
    tilt = math.acos(ch[0, 2] / np.linalg.norm(ch[0]))
    rv = np.array(rec.provenance.estimates["sim_truth"]["imus"]["chassis"]["mount_misalignment_rotvec"])
    assert tilt == pytest.approx(math.acos(rotvec_to_dcm(rv)[2, 2]), abs=1e-9)
    assert tilt > math.radians(0.3)
    # ideal=True overrides any error model.
    rec2 = simulate(SimConfig(trajectory=traj, duration=3.0, seed=11, imu_errors=em, ideal=True, gnss=None))
    np.testing.assert_allclose(rec2.imus["chassis"].f_s - [0.0, 0.0, G0], 0.0, atol=1e-9)


def test_deterministic_per_seed() -> None:
    cfg = SimConfig(duration=20.0, seed=42)
    a, b = simulate(cfg), simulate(SimConfig(duration=20.0, seed=42))
    c = simulate(SimConfig(duration=20.0, seed=43))
    for k in a.imus:
        np.testing.assert_array_equal(a.imus[k].w_s, b.imus[k].w_s)
        np.testing.assert_array_equal(a.imus[k].f_s, b.imus[k].f_s)
        assert not np.array_equal(a.imus[k].w_s, c.imus[k].w_s)
    np.testing.assert_array_equal(a.gnss.p_n, b.gnss.p_n)
    np.testing.assert_array_equal(a.truth.p_n, c.truth.p_n)  # same trajectory, different noise
    # Simulating a subset of IMUs leaves the others' noise unchanged.
    d = simulate(SimConfig(duration=20.0, seed=42, imu_ids=("RL",)))
    assert list(d.imus) == ["RL"]
    np.testing.assert_array_equal(d.imus["RL"].w_s, a.imus["RL"].w_s)


def test_gnss_in_simulation_describes_the_antenna() -> None:
    exact = GnssErrorModel(sigma_h=0.0, sigma_v=0.0, rate_hz=5.0, outages=((10.0, 20.0),))
    rec = simulate(SimConfig(duration=40.0, seed=4, gnss=exact))
    g, tr = rec.gnss, rec.truth
    yaw = np.interp(g.t, tr.t, np.unwrap(tr.yaw))
    ant = rec.platform.gnss_antenna_v
    p_ant = np.stack([np.interp(g.t, tr.t, tr.p_n[:, i]) for i in range(3)], -1)
    p_ant[:, 0] += np.cos(yaw) * ant[0] - np.sin(yaw) * ant[1]
    p_ant[:, 1] += np.sin(yaw) * ant[0] + np.cos(yaw) * ant[1]
    p_ant[:, 2] += ant[2]
    np.testing.assert_allclose(g.p_n, p_ant, atol=1e-3)
    gaps = np.diff(g.t)
    np.testing.assert_allclose(np.median(gaps), 0.2)
    assert gaps.max() == pytest.approx(10.2)
    noisy = simulate(SimConfig(duration=200.0, seed=4, gnss=GnssErrorModel(sigma_h=2.0, sigma_v=3.0)))
    err = noisy.gnss.p_n - np.stack(
        [np.interp(noisy.gnss.t, noisy.truth.t, noisy.truth.p_n[:, i]) for i in range(3)], -1
    )
    err[:, 2] -= ant[2]
    np.testing.assert_allclose(err.std(axis=0), [2.0, 2.0, 3.0], rtol=0.1)


def test_weave_amplitude_and_circle_radius() -> None:
    A, T, V = 0.6, 6.0, 0.8
    traj = TrajectorySpec((Segment("weave", None, speed=V, amplitude=A, period=T),), yaw0=0.0)
    rec = simulate(SimConfig(trajectory=traj, duration=60.0, seed=0, ideal=True, gnss=None))
    p = rec.truth.p_n
    mid = (rec.truth.t > 10.0) & (rec.truth.t < 50.0)
    y = p[mid, 1]
    assert (y.max() - y.min()) / 2.0 == pytest.approx(A, rel=0.02)
    assert np.max(np.hypot(rec.truth.v_n[:, 0], rec.truth.v_n[:, 1])) == pytest.approx(V, rel=1e-6)
    # The heading amplitude is consistent with the small-angle formula for small amplitudes.
    assert heading_amplitude(0.05, V, T, "weave") == pytest.approx(2 * math.pi * 0.05 / (V * T), rel=0.01)
    R = 1.5
    circ = TrajectorySpec((Segment("circles", None, speed=1.0, amplitude=R),))
    rc = simulate(SimConfig(trajectory=circ, duration=40.0, seed=0, ideal=True, gnss=None))
    q = rc.truth.p_n[(rc.truth.t > 5.0) & (rc.truth.t < 38.0), :2]
    # Algebraic circle fit: x^2 + y^2 = 2 a x + 2 b y + c.
    sol = np.linalg.lstsq(np.c_[2 * q, np.ones(len(q))], (q**2).sum(axis=1), rcond=None)[0]
    centre = sol[:2]
    np.testing.assert_allclose(np.linalg.norm(q - centre, axis=1), R, rtol=1e-3)
    with pytest.raises(ValueError, match="infeasible"):
        Segment("weave", 10.0, speed=0.3, amplitude=2.0, period=3.0)


def test_figure8_closes_and_turns_both_ways() -> None:
    from recordings.trajectories import figure8_period

    traj = single("figure8", speed=0.8, amplitude=0.8, lead_in_s=2.0, lead_out_s=2.0)
    rec = simulate(SimConfig(trajectory=traj, duration=60.0, seed=0, ideal=True, gnss=None))
    r = _yaw_rate(rec)
    assert r.max() > 0.8 and r.min() < -0.8
    tr = rec.truth
    period = figure8_period(0.8, 0.8)
    assert 10.0 < period < 15.0
    # After the fade-in, every full eight returns to the same place (to mm) although it drives ~10 m.
    i0 = np.searchsorted(tr.t, 6.0)
    for k in (1, 2, 3):
        i = np.searchsorted(tr.t, 6.0 + k * period)
        assert np.linalg.norm(tr.p_n[i, :2] - tr.p_n[i0, :2]) < 0.02
    # Lobes are 2 x amplitude long: the extent across the eight is ~4 x amplitude.
    p = tr.p_n[(tr.t > 6.0) & (tr.t < 6.0 + period), :2]
    extent = np.max(np.linalg.norm(p[:, None, :] - p[None, ::10, :], axis=-1))
    assert extent == pytest.approx(4 * 0.8, rel=0.05)


def test_car_ackermann_steers_front_wheels_and_stays_exact() -> None:
    traj = single("weave", speed=8.0, amplitude=2.0, period=8.0, lead_in_s=2.0, lead_out_s=2.0)
    cfg = SimConfig(
        platform=wid_car(),
        trajectory=traj,
        duration=40.0,
        seed=1,
        ideal=True,
        kinematics="ackermann",
        gnss=None,
    )
    rec, truth = simulate_with_truth(cfg)
    assert set(rec.imus) == {
        "FL",
        "FR",
        "RL",
        "RR",
        "FL_radial",
        "FR_radial",
        "RL_radial",
        "RR_radial",
        "chassis",
    }
    assert np.max(np.abs(truth.wheels["FL"].steer)) > math.radians(3.0)
    np.testing.assert_allclose(truth.wheels["RL"].steer, 0.0)
    # Rear wheel: spin x radius = forward speed - yaw rate x lateral offset (origin on the rear axle).
    r_dot = _yaw_rate(rec)
    s = rec.imus["RR"]
    w = rec.platform.wheel("RR")
    yaw = np.unwrap(rec.truth.yaw)
    u = rec.truth.v_n[:, 0] * np.cos(yaw) + rec.truth.v_n[:, 1] * np.sin(yaw)
    v_fwd = np.interp(s.t - 0.5 * DT, rec.truth.t, u - r_dot * w.center_v[1])
    assert np.max(np.abs(-s.w_s[:, 2] * w.radius - v_fwd)) < 5e-3
    # A steered front wheel's radial IMU still integrates exactly (steering rate included).
    st, s = truth.sensors["FL_radial"], rec.imus["FL_radial"]
    P, V, _ = reference_strapdown(st.C_ns[0], st.v_n[0], st.p_n[0], s.w_s, s.f_s, DT)
    assert np.max(np.abs(P - st.p_n)) < 5e-3
    assert np.ptp(st.p_n[:, 0]) > 200.0


def test_slip_spins_wheels_faster() -> None:
    traj = TrajectorySpec((Segment("straight", None, speed=1.0),))
    base = simulate(SimConfig(trajectory=traj, duration=10.0, seed=0, ideal=True, gnss=None))
    slip = simulate(
        SimConfig(trajectory=traj, duration=10.0, seed=0, ideal=True, gnss=None, slip=SlipModel(ratio=0.05))
    )
    late = base.imus["RL"].t > 5.0
    np.testing.assert_allclose(slip.imus["RL"].w_s[late, 2], 1.05 * base.imus["RL"].w_s[late, 2], rtol=1e-6)
    np.testing.assert_array_equal(slip.truth.p_n, base.truth.p_n)  # the vehicle moves the same
    noisy = simulate(
        SimConfig(
            trajectory=traj, duration=10.0, seed=0, ideal=True, gnss=None, slip=SlipModel(noise_std=0.03)
        )
    )
    rel = noisy.imus["RL"].w_s[late, 2] / base.imus["RL"].w_s[late, 2] - 1.0
    assert 0.005 < rel.std() < 0.1


def test_timestamp_jitter_keeps_time_increasing() -> None:
    em = ImuErrorModel(timestamp_jitter_s=1e-3)
    rec = simulate(SimConfig(duration=10.0, seed=8, imu_errors={"RL": em}, gnss=None))
    t = rec.imus["RL"].t
    assert np.all(np.diff(t) > 0)
    nominal = np.arange(1, t.size + 1) / 120.0
    assert 5e-4 < np.std(t - nominal) < 1.5e-3
    np.testing.assert_allclose(rec.imus["RR"].t, nominal, atol=1e-12)


def test_periodic_dataset_is_deterministic_and_varied() -> None:
    train, test = periodic_dataset("train"), periodic_dataset("test")
    assert len(train) == 24 and len(test) == 2
    again = periodic_dataset("train")
    assert [c.trajectory for c in train] == [c.trajectory for c in again]
    assert len({c.name for c in train + test}) == 26
    assert len({c.seed for c in train + test}) == 26
    assert all(90.0 <= c.duration <= 120.0 for c in train + test)
    total_min = sum(c.duration for c in train + test) / 60.0
    assert 38.0 <= total_min <= 52.0  # the paper: 26 trajectories, 38 min
    kinds = {s.kind for c in train for s in c.trajectory.segments}
    assert {"weave", "zigzag", "figure8", "circles", "stop"} <= kinds
    speeds = [s.speed for c in train for s in c.trajectory.segments if s.kind != "stop"]
    assert 0.3 <= min(speeds) and max(speeds) <= 1.2 and np.ptp(speeds) > 0.5
    with pytest.raises(ValueError, match="split"):
        periodic_dataset("val")


def test_default_recording() -> None:
    from recordings.default import default_recording

    a, b = default_recording(), default_recording()
    assert a.duration == pytest.approx(120.0)
    assert set(a.imus) == {"FL", "FR", "RL", "RR", "chassis"}
    assert len(a.gnss) == pytest.approx(601, abs=1)
    np.testing.assert_array_equal(a.imus["RL"].w_s, b.imus["RL"].w_s)
    a.imus["RL"].w_s[:] = 0.0  # fresh copies: modifying one does not touch the next
    assert np.any(default_recording().imus["RL"].w_s != 0.0)


def test_truth_stream_consistency() -> None:
    rec = simulate(SimConfig(duration=30.0, seed=1, truth_rate_hz=200.0))
    tr = rec.truth
    assert np.allclose(np.diff(tr.t), 1 / 200.0)
    np.testing.assert_allclose(np.linalg.norm(tr.q_nv, axis=1), 1.0)
    np.testing.assert_allclose(
        wrap_angle(2 * np.arctan2(tr.q_nv[:, 3], tr.q_nv[:, 0]) - tr.yaw), 0.0, atol=1e-12
    )
    # v_n is the derivative of p_n.
    v_fd = np.gradient(tr.p_n, tr.t, axis=0)
    np.testing.assert_allclose(v_fd[1:-1], tr.v_n[1:-1], atol=2e-4)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="duration"):
        SimConfig(duration=-1.0)
    with pytest.raises(ValueError, match="truth_rate_hz"):
        SimConfig(truth_rate_hz=50.0)
    with pytest.raises(ValueError, match="imu_ids"):
        SimConfig(imu_ids=("XX",))
    with pytest.raises(ValueError, match="unknown IMUs"):
        SimConfig(imu_errors={"XX": ImuErrorModel()})
    with pytest.raises(ValueError, match="segments need"):
        SimConfig(duration=3.0, trajectory=single("weave"))
    with pytest.raises(ValueError, match="ImuErrorModel"):
        ImuErrorModel(gyro_noise_density=-1.0)
    with pytest.raises(ValueError, match="kinematics"):
        SimConfig(kinematics="tank")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="whole numbers"):
        fine_rate([120.5])
    with pytest.raises(ValueError, match="unknown platform"):
        platform_by_name("boat")
    assert fine_rate([120.0, 100.0]) == 1200 and fine_rate([120.0]) == 1080


def test_platform_profiles() -> None:
    rb, car = rosbot_xl(), wid_car()
    assert [s.id for s in rb.imus] == ["FL", "FR", "RL", "RR", "chassis"]
    assert rb.wheel("FL").radius == 0.05 and rb.track_width == pytest.approx(0.27)
    assert car.wheel("RL").radius == pytest.approx(0.2926) and car.wheelbase == pytest.approx(2.5)
    for p in (rb, car):
        for s in p.imus:
            np.testing.assert_allclose(s.C_mount @ s.C_mount.T, np.eye(3), atol=1e-12)
            assert np.linalg.det(s.C_mount) == pytest.approx(1.0)
            if s.role == "wheel":
                z_w = s.C_mount[:, 2]  # sensor z in the wheel frame: outboard
                side = 1.0 if s.wheel[1] == "L" else -1.0
                np.testing.assert_allclose(z_w, [0.0, side, 0.0])
                assert s.rate_hz == 120.0


def test_cli_simulate_writes_a_loadable_recording(tmp_path) -> None:
    from app.cli import main
    from recordings.io import load

    out = tmp_path / "sim.wekf"
    rc = main(
        [
            "-q",
            "simulate",
            str(out),
            "--trajectory",
            "zigzag",
            "--duration",
            "20",
            "--seed",
            "3",
            "--gnss-sigma",
            "1.0",
            "--gnss-outage",
            "5:10",
            "--imus",
            "RL,RR",
        ]
    )
    assert rc == 0
    rec = load(out)
    assert set(rec.imus) == {"RL", "RR"} and rec.duration == pytest.approx(20.0)
    assert not np.any((rec.gnss.t >= 5.0) & (rec.gnss.t < 10.0))
    np.testing.assert_allclose(rec.gnss.std_n[0], [1.0, 1.0, 4.0])
    assert rec.provenance.config["seed"] == 3
    assert (
        main(["-q", "simulate", str(tmp_path / "bad.wekf"), "--amplitude", "9", "--trajectory", "weave"]) == 2
    )
    assert not (tmp_path / "bad.wekf").exists()
    assert main(["-q", "simulate", str(tmp_path / "ds.wekf"), "--dataset", "test:2"]) == 0
    assert load(tmp_path / "ds.wekf").name == "sim-test-02-weave_stops"


def test_random_segment_sequences_simulate_validly() -> None:
    """Random (feasible) segment sequences, platforms and kinematics: finite, valid, exact at rest."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    from recordings.validate import validate

    kinds = st.sampled_from(["stop", "straight", "weave", "zigzag", "figure8", "circles"])

    @settings(
        max_examples=10,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(
        st.lists(
            st.tuples(kinds, st.floats(3.0, 8.0), st.floats(0.2, 1.5), st.sampled_from([1, -1])),
            min_size=1,
            max_size=4,
        ),
        st.booleans(),
        st.integers(0, 2**31 - 1),
    )
    def check(parts, car, seed):
        segs = [Segment("stop", 1.0)]
        for kind, dur, speed, direction in parts:
            if car:  # car scale: 1-7.5 m/s, gentle weaves, 10 m loops
                amp = {"weave": 0.5, "zigzag": 0.5, "figure8": 10.0, "circles": 10.0}.get(kind)
                speed, per = 5.0 * speed, 8.0
            else:
                # (circles of 2 m: recordings.validate's 2 s-smoothed reference speed under-reads
                # tighter fast circles and then rejects the recording; see the report of issue 2)
                amp = {"weave": 0.2, "zigzag": 0.2, "figure8": 1.0, "circles": 2.0}.get(kind)
                per = 6.0
            per = per if kind in ("weave", "zigzag") else None
            segs.append(Segment(kind, dur, speed=speed, amplitude=amp, period=per, direction=direction))
        traj = TrajectorySpec(tuple(segs), yaw0=0.3)
        duration = traj.fixed_duration + 1.0
        cfg = SimConfig(
            platform=wid_car() if car else rosbot_xl(),
            trajectory=traj,
            duration=duration,
            seed=seed,
            kinematics="ackermann" if car else "skid",
        )
        rec = simulate(cfg)
        validate(rec)
        for s in rec.imus.values():
            assert np.all(np.isfinite(s.f_s)) and np.all(np.isfinite(s.w_s))
        # The vehicle ends at rest (trailing stop); speed never exceeds the largest commanded one.
        v = np.hypot(rec.truth.v_n[:, 0], rec.truth.v_n[:, 1])
        assert v[-1] < 1e-9
        assert v.max() <= max((s.speed for s in segs if s.kind != "stop"), default=0.0) + 1e-9

    check()


def test_instantaneous_samples_match_closed_form_rolling() -> None:
    """imu_samples='instantaneous': rate and specific force at t_k, checked in closed form."""
    from recordings.conventions import wheel_dcm

    V = 1.2
    traj = TrajectorySpec((Segment("stop", 3.0), Segment("straight", None, speed=V)))
    cfg = SimConfig(
        trajectory=traj, duration=10.0, seed=2, ideal=True, gnss=None, imu_samples="instantaneous"
    )
    rec, truth = simulate_with_truth(cfg)
    plat = rec.platform
    for pos in ("FL", "RR"):
        s, spec, w = rec.imus[pos], plat.imu(pos), plat.wheel(pos)
        wt = truth.wheels[pos]
        np.testing.assert_allclose(wt.t[1:], s.t, atol=1e-12)
        cruise = s.t > 6.0
        omega = V / w.radius
        sign = 1.0 if pos[1] == "L" else -1.0
        np.testing.assert_allclose(
            s.w_s[cruise], np.broadcast_to([0.0, 0.0, sign * omega], (cruise.sum(), 3)), atol=1e-9
        )
        # f_w = C_aw(theta)^T [0, 0, g] - omega^2 (radial lever), then into the sensor frame.
        theta = wt.theta[1:][cruise]
        g_w = np.einsum("nji,j->ni", wheel_dcm(theta), [0.0, 0.0, G0])
        lever = spec.lever_arm
        f_w = g_w - omega**2 * np.array([lever[0], 0.0, lever[2]])
        f_s = f_w @ spec.C_mount  # C_sw = C_ws^T: row-vector form
        np.testing.assert_allclose(s.f_s[cruise], f_s, atol=1e-6)
        rest = s.t < 2.5
        np.testing.assert_allclose(np.linalg.norm(s.f_s[rest], axis=1), G0, atol=1e-9)
    # Increments and instantaneous values agree to O(w dt) while turning (different definitions).
    inc = simulate(replace_config(cfg, imu_samples="increment"))
    d = np.abs(inc.imus["chassis"].f_s - rec.imus["chassis"].f_s).max()
    assert d < 0.05


def replace_config(cfg: SimConfig, **kw) -> SimConfig:
    from dataclasses import replace

    return replace(cfg, **kw)
