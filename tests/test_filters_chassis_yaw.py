"""filters.odometry.ChassisYaw: the chassis gyro's heading increment against a cloned vehicle yaw. Its
increment against the simulator's truth (also with a mounting tilt the platform does not know), its
Jacobian against finite differences, the heading of a GNSS outage, no update across a gap in the
chassis stream, config validation, and its NIS/dof on a WID trial."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from filterfactory import checked_increment

from filters.consistency import nis_per_kind
from filters.odometry import CHASSIS_BIAS_KEY, CHASSIS_CLONE_KEY, ChassisYaw
from filters.state import YAW, ImuNoise
from filters.tracker import Tracker, TrackerConfig
from recordings.conventions import rotvec_to_dcm
from recordings.model import ImuStream
from recordings.platforms import rosbot_xl
from recordings.simulate import SimConfig, simulate
from recordings.trajectories import single

T_GNSS = 40.0  # GNSS stops this long after the start


def _robot(ideal: bool, seed: int = 0, duration: float = 60.0, trajectory=None):
    traj = trajectory or single("figure8", speed=0.8, period=20.0)
    return simulate(SimConfig(duration=duration, seed=seed, ideal=ideal, trajectory=traj))


@pytest.fixture(scope="module")
def robot_noisy():
    return _robot(False)


def _cfg(on: bool | None, **kw) -> TrackerConfig:
    return TrackerConfig(imu_id="RL", heading="truth", wminet=False, wheel_speed=True, nhc=True,
                         chassis_yaw=on, **kw)


def _with_imu(rec, imu_id: str, t, f_s, w_s):
    imus = dict(rec.imus)
    imus[imu_id] = ImuStream(imu_id, np.asarray(t), np.asarray(f_s), np.asarray(w_s))
    return replace(rec, imus=imus)


def _errors(src: ChassisYaw, rec) -> np.ndarray:
    t_tr, yaw = np.asarray(rec.truth.t), np.unwrap(np.asarray(rec.truth.yaw))
    out = []
    for a in np.arange(3.0, 55.0, 1.0):
        got = src.measure(a, a + 1.0)
        assert got is not None
        true = float(np.interp(a + 1.0, t_tr, yaw) - np.interp(a, t_tr, yaw))
        out.append((got[0] - true, true, got[1], got[2]))
    return np.array(out)


@pytest.mark.parametrize("tilt_deg", [0.0, 6.0])
def test_increment_is_the_true_heading_change_of_an_ideal_robot_whatever_the_mount_tilt(tilt_deg):
    """Noiseless: the integrated rate about the rest-window vertical is the truth's heading change, also
    when the sensor sits tilted by 6 deg (as the WID body DOT) and the platform's C_mount does not say so."""
    rec = _robot(True)
    ch = rec.imus["chassis"]
    C = rotvec_to_dcm(np.radians([tilt_deg, -0.5 * tilt_deg, 0.0]))  # sensor axes turned against nominal
    rec = _with_imu(rec, "chassis", ch.t, np.asarray(ch.f_s) @ C, np.asarray(ch.w_s) @ C)
    trk = Tracker(rec, _cfg(True))
    src = ChassisYaw.from_config(rec, trk.cfg, trk.geom, "chassis", float(trk.imu.t[0]))
    e = _errors(src, rec)
    assert np.max(np.abs(e[:, 1])) > math.radians(10)  # it turns
    assert np.max(np.abs(e[:, 0])) < 1e-9
    assert np.all(e[:, 2] == 1.0)  # the bias lever: the interval's length
    tilt = math.degrees(math.acos(float(src.up_s @ (C.T @ np.array([0.0, 0.0, 1.0])))))
    assert tilt < 1e-6  # the up vector found in the sensor frame is the tilted vertical


def test_increment_errors_are_covered_by_r_and_the_bias_state(robot_noisy):
    """DOT-class errors: after the bias (the state's job) the increments' scatter is inside R."""
    trk = Tracker(robot_noisy, _cfg(True))
    src = ChassisYaw.from_config(robot_noisy, trk.cfg, trk.geom, "chassis", float(trk.imu.t[0]))
    e = _errors(src, robot_noisy)
    b = float(np.mean(e[:, 0]))  # the residual rest bias over 1 s intervals [rad/s]
    assert abs(b) < 3.0 * math.sqrt(src.bias_var0)
    nis = (e[:, 0] - b) ** 2 / e[:, 3]
    assert 0.1 < float(np.mean(nis)) < 3.0, float(np.mean(nis))


def test_measurement_jacobian_matches_finite_differences(robot_noisy):
    trk = Tracker(robot_noisy, _cfg(True))
    trk.advance_to(20.55)  # an interval opened at 20.0 is in flight
    src = next(s for s, _ in trk._odo if isinstance(s, ChassisYaw))
    ekf, m, H = checked_increment(trk, src, CHASSIS_CLONE_KEY, CHASSIS_BIAS_KEY)
    assert m.kind == "chassis_yaw"
    assert H[ekf.clone_index(CHASSIS_CLONE_KEY)[0]] == 1.0
    assert H[ekf.clone_index(CHASSIS_BIAS_KEY)[0]] == pytest.approx(-0.55, abs=1e-6)  # minus T


def _figure8_poor_gyro(seed: int):
    """A figure-8 robot whose mechanized RL gyro reads its wheel-plane axes 3 % high: the yaw rate the
    filter integrates is 3 % high, so its heading drifts with 3 % of every turn."""
    rec = _robot(False, seed, duration=100.0)
    rl = rec.imus["RL"]
    w = np.asarray(rl.w_s, dtype=float)
    a = np.asarray(rosbot_xl().imu("RL").C_mount, dtype=float).T @ np.array([0.0, 1.0, 0.0])
    return _with_imu(rec, "RL", rl.t, rl.f_s, w + 0.03 * (w - np.outer(w @ a, a)))


def _outage_yaw(trk: Tracker, t0: float) -> tuple[float, float]:
    """RMS of the heading error's change since ``t0`` [rad] and the mean heading NEES (1 dof) after it."""
    h, tr = trk.history, trk.recording.truth
    m = h.t > t0
    true = np.interp(h.t[m], np.asarray(tr.t), np.unwrap(np.asarray(tr.yaw)))
    d = np.remainder(h.yaw[m] - true + math.pi, 2 * math.pi) - math.pi
    return float(np.sqrt(np.mean((d - d[0]) ** 2))), float(np.mean(d * d / h.P_diag[m, YAW]))


@pytest.mark.slow
def test_the_heading_drift_of_a_gnss_outage_shrinks_and_nees_stays_in_band():
    """GNSS stops 40 s after the start. The filter is told its (wheel) gyro is the weaker heading source
    (gyro_arw 0.02 rad/s/rt Hz: 1.1 deg per rt s, the order of a spinning hub IMU's real yaw-rate error),
    the chassis gyro keeps its DOT profile: the heading's drift over the outage shrinks, and the heading
    NEES stays below its 1-dof expectation's 3x (measured 0.04-0.32: pessimistic, not overconfident)."""
    drift, nees = {False: [], True: []}, []
    for seed in range(3):
        rec = _figure8_poor_gyro(seed)
        t0 = float(rec.imus["RL"].t[0])
        out = ((t0 + T_GNSS, math.inf),)
        for on in (False, True):
            trk = Tracker(rec, _cfg(on, gnss_outages=out, noise=ImuNoise(gyro_arw=0.02))).run()
            d, n = _outage_yaw(trk, t0 + T_GNSS)
            drift[on].append(d)
            if on:
                nees.append(n)
                c = trk.counts()
                assert c["accepted"].get("chassis_yaw", 0) > 0.9 * (100.0 - 2.0)  # one per second
                assert c["rejected"].get("chassis_yaw", 0) == 0
    off, on = np.mean(drift[False]), np.mean(drift[True])
    assert off > math.radians(2.0)
    assert on < 0.6 * off, (np.degrees(drift[True]), np.degrees(drift[False]))  # measured 1.1 vs 2.5 deg
    assert max(nees) < 3.0, nees


def test_no_update_across_a_gap_in_the_chassis_stream(robot_noisy):
    ch = robot_noisy.imus["chassis"]
    t = np.asarray(ch.t)
    keep = ~((t > 30.2) & (t < 32.0))
    rec = _with_imu(robot_noisy, "chassis", t[keep], np.asarray(ch.f_s)[keep], np.asarray(ch.w_s)[keep])
    trk = Tracker(rec, _cfg(True)).run()
    ts = np.array([u.t for u in trk.updates if u.kind == "chassis_yaw"])
    assert not np.any((ts > 30.2 - 0.02) & (ts - 1.0 < 32.0))  # no interval [t - 1, t] overlaps the gap
    assert np.any((ts > 33.5) & (ts < 35.0)) and np.any((ts > 28.0) & (ts < 30.2))
    assert np.all(np.diff(ts) > 0.99)


def test_config_validation_and_defaults(robot_noisy):
    with pytest.raises(ValueError, match="chassis_yaw_interval_s must be a whole number"):
        TrackerConfig(chassis_yaw_interval_s=0.25)
    with pytest.raises(ValueError, match="chassis_tilt_rad"):
        TrackerConfig(chassis_tilt_rad=1.0)
    with pytest.raises(ValueError, match="chassis_yaw must be None, True or False"):
        TrackerConfig(chassis_yaw="yes")  # type: ignore[arg-type]
    TrackerConfig(chassis_yaw_interval_s=0.5)  # 5 wheel epochs at 10 Hz
    assert Tracker(robot_noisy, _cfg(None))._chassis == "chassis"  # default: on where there is one
    assert Tracker(robot_noisy, _cfg(False))._chassis is None
    no_chassis = replace(robot_noisy, imus={k: v for k, v in robot_noisy.imus.items() if k != "chassis"})
    assert Tracker(no_chassis, _cfg(None))._chassis is None
    with pytest.raises(ValueError, match="chassis_yaw needs"):
        Tracker(no_chassis, _cfg(True))
    ch = robot_noisy.imus["chassis"]
    t = np.asarray(ch.t)
    late = t > 5.0  # no samples in the rest window: no up vector
    rec = _with_imu(robot_noisy, "chassis", t[late], np.asarray(ch.f_s)[late], np.asarray(ch.w_s)[late])
    trk = Tracker(rec, _cfg(None))
    trk.advance_to(8.0)
    assert "chassis_yaw" not in trk.counts()["accepted"]
    assert any("chassis_yaw off" in e.text for e in trk.events)
    with pytest.raises(ValueError, match="rest window"):
        Tracker(rec, _cfg(True)).advance_to(8.0)


@pytest.mark.slow
@pytest.mark.wid
def test_wid_trial08_chassis_nis_per_dof_is_sane(wid_root):
    from recordings.gnss_model import GNSS_DEGRADED_WID
    from recordings.wid import degrade_gnss, load_wid_trial

    """Declared noise, GNSS heading alignment: ~103 intervals after the alignment; measured NIS/dof 0.15
    (RL, none rejected) with the axle tilt in the NHC as well (``axle_tilt_models``; 0.70 / 0.67 RL / RR
    with the increments alone): the NHC pins the tilt (1.07 deg RL), the wobble it puts in the
    heading is modelled, and what is left is below R, whose fixed-up-vector term (``chassis_tilt_rad``,
    a bound) dominates. Without the axle-tilt states half were rejected: the yaw derived from the spinning
    IMU's nominal axle wobbles by its ~1 deg tilt (docs/filter.md)."""
    rec = degrade_gnss(load_wid_trial(wid_root / "trial08", include_radial=False), GNSS_DEGRADED_WID, seed=1)
    for imu in ("RL", "RR"):
        trk = Tracker(rec, TrackerConfig(imu_id=imu, heading="gnss", wminet=False, gravity=9.7955,
                                         wheel_speed=True, nhc=True))
        assert trk._chassis == "chassis"
        trk.run()
        st = nis_per_kind(trk.updates)["chassis_yaw"]
        assert st.n > 80
        assert 0.1 < st.per_dof < 2.0, (imu, st)
        assert st.rejected < 0.1 * st.n, (imu, st)
