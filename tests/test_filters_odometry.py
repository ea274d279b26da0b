"""filters.odometry: the odometry heading increment (integrated left/right wheel speeds against a cloned
heading): its increment against the simulator's truth, its Jacobian against finite differences, a
turning car whose heading it keeps, no update across a gap, snapshot / restore with an open interval."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from filterfactory import checked_increment

from filters.odometry import BIAS_KEY, CLONE_KEY, OdometryYaw, default_pair
from filters.state import ImuNoise
from filters.tracker import Tracker, TrackerConfig
from recordings.model import ImuStream
from recordings.platforms import rosbot_xl, wid_car
from recordings.simulate import SimConfig, simulate
from recordings.trajectories import single

T_GNSS = 50.0  # GNSS stops this long after the start (the per-metre bias is calibrated by then)


def _car(ideal: bool, seed: int = 4, duration: float = 70.0):
    """A car weaving at 6 m/s, then standing 20 s (as on WID trial08)."""
    traj = single("weave", speed=6.0, amplitude=4.0, period=10.0, lead_out_s=20.0)
    return simulate(SimConfig(duration=duration, seed=seed, platform=wid_car(), kinematics="ackermann",
                              trajectory=traj, ideal=ideal, imu_ids=("RL", "RR")))


def _figure8(ideal: bool, seed: int = 4):
    """A car driving figure 8s at 6 m/s (20 s each), whose RL gyro reads its wheel-plane axes 3 % high (scale
    error: the spin about the axle, hence the speed, is unchanged; the yaw rate the filter sees is 3 %
    high, so its heading increments are 3 % of the turn off)."""
    rec = simulate(SimConfig(duration=100.0, seed=seed, platform=wid_car(), kinematics="ackermann",
                             trajectory=single("figure8", speed=6.0, period=20.0), ideal=ideal,
                             imu_ids=("RL", "RR")))
    rl = rec.imus["RL"]
    w = np.asarray(rl.w_s, dtype=float)
    a = np.asarray(wid_car().imu("RL").C_mount, dtype=float).T @ np.array([0.0, 1.0, 0.0])
    w = w + 0.03 * (w - np.outer(w @ a, a))
    imus = dict(rec.imus)
    imus["RL"] = ImuStream("RL", np.asarray(rl.t), np.asarray(rl.f_s), w)
    return replace(rec, imus=imus)


@pytest.fixture(scope="module")
def car_ideal():
    return _car(True)


@pytest.fixture(scope="module")
def car_noisy():
    return _car(False)


def _cfg(on: bool, **kw) -> TrackerConfig:
    return TrackerConfig(imu_id="RL", heading="truth", wminet=False, wheel_speed=True, nhc=True,
                         odometry_yaw=on, **kw)


def _odo(trk: Tracker) -> OdometryYaw:
    c = trk.cfg
    return OdometryYaw(trk.recording, trk.geom, ("RL", "RR"), t_rest=float(trk.imu.t[0]), align_s=c.align_s,
                       from_rest=True, gap_factor=c.imu_gap_factor, gyro_arw=c.noise.gyro_arw,
                       rest_bias_std=c.rest_gyro_bias_std, radius_rel_std=c.wheel_radius_rel_std,
                       white_rel_std=c.odometry_yaw_white_rel_std, bias_time_s=c.odometry_yaw_bias_time_s)


def test_default_pair_is_a_cars_rear_hubs_and_none_for_a_skid_steer_robot():
    car = wid_car()
    assert default_pair(car, {"RL", "RR", "FL"}) == ("RL", "RR")
    assert default_pair(car, {"RL", "FL"}) is None
    assert default_pair(rosbot_xl(), {"FL", "FR", "RL", "RR"}) is None
    with pytest.raises(ValueError, match="whole number"):
        TrackerConfig(odometry_yaw_interval_s=0.25)
    with pytest.raises(ValueError, match="distinct"):
        TrackerConfig(odometry_yaw_imus=("RL", "RL"))


def test_increment_is_the_true_heading_change_on_an_ideal_car(car_ideal):
    trk = Tracker(car_ideal, _cfg(True))
    odo = _odo(trk)
    tr = car_ideal.truth
    t_tr, yaw = np.asarray(tr.t), np.unwrap(np.asarray(tr.yaw))
    errs, turns = [], []
    for a in np.arange(5.0, 60.0, 1.0):
        inc = odo.increment(a, a + 1.0)
        assert inc is not None
        true = float(np.interp(a + 1.0, t_tr, yaw) - np.interp(a, t_tr, yaw))
        errs.append(inc[0] - true)
        turns.append(abs(true))
    assert max(turns) > math.radians(10)  # the car turns
    assert np.max(np.abs(errs)) < 0.02 * max(turns) + 1e-4
    with pytest.raises(ValueError, match="left wheel"):
        OdometryYaw(car_ideal, trk.geom, ("RR", "RL"), t_rest=0.0, align_s=1.0, from_rest=True,
                    gap_factor=2.5, gyro_arw=1e-3, rest_bias_std=1e-3, radius_rel_std=5e-3,
                    white_rel_std=2e-3, bias_time_s=600.0)


def test_measurement_jacobian_matches_finite_differences(car_noisy):
    trk = Tracker(car_noisy, _cfg(True))
    trk.advance_to(20.55)  # an interval opened at 20.0 is in flight
    ekf, _, H = checked_increment(trk, trk._odo[0][0], CLONE_KEY, BIAS_KEY)
    assert H[ekf.clone_index(CLONE_KEY)[0]] == 1.0  # the clone
    assert H[ekf.clone_index(BIAS_KEY)[0]] < -1.0  # minus the distance (6 m/s) on the bias


def _yaw_rms(trk: Tracker, t0: float) -> float:
    h, tr = trk.history, trk.recording.truth
    m = h.t > t0
    true = np.interp(h.t[m], np.asarray(tr.t), np.unwrap(np.asarray(tr.yaw)))
    d = np.remainder(h.yaw[m] - true + math.pi, 2 * math.pi) - math.pi
    return float(np.sqrt(np.mean(d * d)))


@pytest.mark.slow
@pytest.mark.parametrize("ideal", [True, False], ids=["noiseless", "noisy"])
def test_the_heading_of_a_turning_car_without_gnss_tracks_with_it(ideal):
    """GNSS stops 50 s after the start of a figure-8 car whose filter gyro over-reads the yaw rate by 3 %:
    without the update the heading drifts with 3 % of the turns; with it the wheels' integrated speed
    difference holds the heading increments. The filter is told its gyro's heading increments are poor
    (1 deg per rt s): with the default 0.07 deg per rt s it trusts them about 50x more (in variance) than
    a 1 s odometry increment at 6 m/s (0.47 deg, the 0.2 % white radius term) and the update barely
    moves it. The per-metre bias needs the GNSS phase: with its prior alone it takes up the gyro's error
    (see docs/filter.md)."""
    rec = _figure8(ideal)
    t0, t1 = float(rec.imus["RL"].t[0]), float(rec.imus["RL"].t[-1])
    out = ((t0 + T_GNSS, math.inf),)
    noise = ImuNoise(gyro_arw=0.02)  # the filter knows its gyro is the weaker heading source (1 deg/rt s)
    off = Tracker(rec, _cfg(False, gnss_outages=out, noise=noise)).run()
    on = Tracker(rec, _cfg(True, gnss_outages=out, noise=noise)).run()
    n = on.counts()["accepted"].get("odometry_yaw", 0)
    assert n > 0.8 * (t1 - t0 - 2.0)  # one per second
    assert "odometry_yaw" not in off.counts()["accepted"]
    e_off, e_on = _yaw_rms(off, t0 + T_GNSS), _yaw_rms(on, t0 + T_GNSS)
    assert e_off > math.radians(3.0)
    # measured (noiseless): 2.7 vs 3.3 deg; 2.4 with the axle tilt in the increments only
    # (axle_tilt_models False): the tilt states, observed by the NHC, take up part of the 3 % error
    assert e_on < 0.85 * e_off, (e_on, e_off)


@pytest.mark.slow
def test_no_update_across_a_gap(car_noisy):
    rr = car_noisy.imus["RR"]
    t = np.asarray(rr.t)
    keep = ~((t > 30.2) & (t < 32.0))
    imus = dict(car_noisy.imus)
    imus["RR"] = ImuStream("RR", t[keep], np.asarray(rr.f_s)[keep], np.asarray(rr.w_s)[keep])
    rec = replace(car_noisy, imus=imus)
    trk = Tracker(rec, _cfg(True))
    trk.run()
    ts = np.array([u.t for u in trk.updates if u.kind == "odometry_yaw"])
    assert not np.any((ts > 30.2 - 0.02) & (ts - 1.0 < 32.0))  # no interval [t - 1, t] overlaps the gap
    assert np.any((ts > 33.5) & (ts < 35.0)) and np.any((ts > 28.0) & (ts < 30.2))
    assert np.all(np.diff(ts) > 0.99)


def _state(trk: Tracker) -> tuple:
    x = trk.ekf.x
    return (trk.t, x.p_n.tobytes(), x.q_nb.tobytes(), trk.ekf.kf.P.tobytes(),
            tuple((c.key, c.value.tobytes()) for c in trk.ekf.clones))


def test_snapshot_restore_with_an_open_interval(car_noisy):
    ref = Tracker(car_noisy, _cfg(True))
    ref.advance_to(15.4)
    assert any(c.key == CLONE_KEY for c in ref.ekf.clones)
    snap = ref.snapshot()
    ref.advance_to(19.0)
    a = _state(ref)
    n_upd = len(ref.updates)
    ref.restore(snap)
    assert any(c.key == CLONE_KEY for c in ref.ekf.clones)
    ref.advance_to(19.0)
    assert _state(ref) == a and len(ref.updates) == n_upd
    assert [u.kind for u in ref.updates].count("odometry_yaw") >= 3
