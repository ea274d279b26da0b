"""filters.gap_bridge: an IMU gap of the mechanized wheel bridged with the other IMUs that keep reporting.

A simulated car (DOT-class errors) weaves at 6 m/s with hub IMUs on both rear wheels and a body IMU; 1.6 s
of the mechanized wheel's (RL) samples are cut in a turn, GNSS is out around the gap, so what the filter
knows right after it comes from the gap's handling alone. Over seeds: the bridged heading and position
errors lie within 3 sigma of their covariance and are smaller than plain coasting's; the odometry path
and its covariance against the simulator's truth; without a reporting source the gap is coasted as before.
"""

from __future__ import annotations

import copy
import math
import pickle
from dataclasses import replace

import numpy as np
import pytest
from filterfactory import fd_error_jacobian

from filters import gap_bridge
from filters.gap_bridge import CLONE_KEY, GapBridge, is_open, odometry_covariance, odometry_path
from filters.tracker import Tracker, TrackerConfig
from recordings.conventions import wrap_angle
from recordings.model import ImuStream, Recording
from recordings.platforms import wid_car
from recordings.simulate import SimConfig, simulate
from recordings.trajectories import single

GAP = (24.3, 25.9)  # [s] cut from RL: in a turn of the weave (its yaw rate changes during the gap)
SEEDS = range(8)


def _car(seed: int, imu_ids: tuple[str, ...] = ("RL", "RR", "chassis")) -> Recording:
    traj = single("weave", speed=6.0, amplitude=4.0, period=8.0)
    return simulate(SimConfig(duration=32.0, seed=seed, platform=wid_car(), kinematics="ackermann",
                              trajectory=traj, imu_ids=imu_ids))


def _cut(rec: Recording, imu_id: str = "RL") -> Recording:
    """The recording without the mechanized IMU's samples in GAP (nothing put in their place)."""
    s = rec.imus[imu_id]
    t = np.asarray(s.t)
    keep = (t < GAP[0]) | (t >= GAP[1])
    imus = dict(rec.imus)
    imus[imu_id] = ImuStream(imu_id, t[keep], np.asarray(s.f_s)[keep], np.asarray(s.w_s)[keep])
    return replace(rec, imus=imus)


def _cfg(bridge: bool) -> TrackerConfig:
    """The bridge against plain coasting; the chassis heading increment off in both (it would carry the
    coasted heading across the gap: the bridge ends its interval, coasting does not)."""
    return TrackerConfig(imu_id="RL", heading="truth", wminet=False, wheel_speed=True, nhc=True,
                         gap_bridge=bridge, gnss_outages=((GAP[0] - 2.0, GAP[1] + 2.0),), chassis_yaw=False)


def _after_gap(rec: Recording, bridge: bool) -> dict:
    """Heading error [rad] and its sigma, horizontal position error and its Mahalanobis distance^2, at the
    first history epoch after the gap; the tracker."""
    trk = Tracker(rec, _cfg(bridge)).run()
    h, tr = trk.history, rec.truth
    k = int(np.searchsorted(h.t, GAP[1] + 0.05))
    yaw_err = float(wrap_angle(h.yaw[k] - np.interp(h.t[k], tr.t, np.unwrap(tr.yaw))))
    e = np.array([h.p_n[k, a] - np.interp(h.t[k], tr.t, tr.p_n[:, a]) for a in range(2)])
    return {"yaw": yaw_err, "yaw_sig": math.sqrt(h.P_diag[k, 8]), "pos": float(np.linalg.norm(e)),
            "d2": float(e @ np.linalg.solve(h.P_pp[k, :2, :2], e)), "trk": trk}


@pytest.fixture(scope="module")
def runs() -> list[dict]:
    out = []
    for seed in SEEDS:
        rec = _cut(_car(seed))
        out.append({"bridge": _after_gap(rec, True), "coast": _after_gap(rec, False)})
    return out


@pytest.mark.slow
def test_bridged_gap_is_within_its_covariance_and_beats_coasting(runs: list[dict]) -> None:
    for r in runs:
        b = r["bridge"]
        assert abs(b["yaw"]) <= 3.0 * b["yaw_sig"], b
        assert b["d2"] <= 11.83, b  # chi-square(2) at the 3-sigma probability (0.9973)
        ups = [u for u in b["trk"].updates if u.kind == "gap_bridge"]
        assert len(ups) == 1 and ups[0].accepted and ups[0].dof == 3
        assert not is_open(b["trk"].ekf)  # the clone is gone after the gap
        assert not [u for u in r["coast"]["trk"].updates if u.kind == "gap_bridge"]
    yb = np.array([abs(r["bridge"]["yaw"]) for r in runs])
    yc = np.array([abs(r["coast"]["yaw"]) for r in runs])
    pb = np.array([r["bridge"]["pos"] for r in runs])
    pc = np.array([r["coast"]["pos"] for r in runs])
    assert np.sqrt(np.mean(yb**2)) < 0.5 * np.sqrt(np.mean(yc**2)), (yb, yc)
    assert np.sqrt(np.mean(pb**2)) < 0.5 * np.sqrt(np.mean(pc**2)), (pb, pc)
    # and it knows it: its heading sigma after the gap is far below the coast's
    assert max(r["bridge"]["yaw_sig"] for r in runs) < 0.5 * min(r["coast"]["yaw_sig"] for r in runs)


def test_odometry_path_and_covariance_against_the_simulator() -> None:
    """The dead reckoning of the other rear wheel + body gyro over the gap against the truth, within 3 sigma
    of its covariance (per seed, every component)."""
    cfg = _cfg(True)
    for seed in range(4):
        rec = _cut(_car(seed))
        br = GapBridge(rec, cfg, Tracker(rec, cfg).geom, float(rec.imus["RL"].t[0]))
        assert [s.imu_id for s, _ in br.wheels] == ["RR"] and [g.imu_id for g in br.gyros] == ["chassis"]
        wheels, gyro, turn, _ = br.sources(*GAP)
        assert wheels and gyro is not None and turn
        t = np.linspace(GAP[0], GAP[1], 193)
        v, w, y_ref = br.rates(t, wheels, gyro)
        path = odometry_path(t, v, w)
        P = odometry_covariance(t, v, path, y_ref, br.gyro_noise)
        tr = rec.truth
        yaw = np.interp(GAP, tr.t, np.unwrap(tr.yaw))
        p = np.array([[np.interp(g, tr.t, tr.p_n[:, a]) for a in range(2)] for g in GAP])
        c, s = math.cos(yaw[0]), math.sin(yaw[0])
        d = np.array([[c, s], [-s, c]]) @ (p[1] - p[0])
        err = path[-1] - np.array([d[0], d[1], yaw[1] - yaw[0]])
        assert np.all(np.abs(err) <= 3.0 * np.sqrt(np.diag(P))), (seed, err, np.sqrt(np.diag(P)))
        assert float(np.linalg.norm(d)) > 9.0  # it did drive


def test_without_a_reporting_source_the_gap_is_coasted_as_before() -> None:
    """Only the mechanized IMU (no other stream): no bridge, the same numbers as with the bridge off; a
    source that stops during the gap gives no bridge either (its clone dropped), and neither does a gap
    in which every stream is silent."""
    rec = _cut(_car(1, ("RL",)))
    a, b = Tracker(rec, _cfg(True)).run(), Tracker(rec, _cfg(False)).run()
    np.testing.assert_array_equal(a.history.p_n, b.history.p_n)
    assert not [u for u in a.updates if u.kind == "gap_bridge"]
    rec2 = _car(1)
    imus = dict(_cut(rec2).imus)
    for k in ("RR", "chassis"):  # both stop 0.5 s into the gap
        g = rec2.imus[k]
        t = np.asarray(g.t)
        keep = (t < GAP[0] + 0.5) | (t >= GAP[1])
        imus[k] = ImuStream(k, t[keep], np.asarray(g.f_s)[keep], np.asarray(g.w_s)[keep])
    trk = Tracker(replace(rec2, imus=imus), _cfg(True))
    trk.advance_to(GAP[0] + 0.2)
    assert is_open(trk.ekf)  # the bridge opened: its sources reported when the gap began
    trk.run()
    assert not [u for u in trk.updates if u.kind == "gap_bridge"]
    assert all(c.key != CLONE_KEY for c in trk.ekf.clones)
    imus = {k: _cut(rec2, k).imus[k] for k in rec2.imus}  # every stream silent over the gap
    trk = Tracker(replace(rec2, imus=imus), _cfg(True)).run()
    assert not [u for u in trk.updates if u.kind == "gap_bridge"]


@pytest.mark.slow
def test_one_other_wheel_gives_the_turn_with_its_own_gyro() -> None:
    """RR alone (no body IMU, no second wheel): its gyro, the spin removed and its up direction fitted from
    its accelerometer, gives the yaw rate; within 3 sigma and far better than coasting."""
    yb, yc = [], []
    for seed in range(4):
        rec = _cut(_car(seed, ("RL", "RR")))
        b, c = _after_gap(rec, True), _after_gap(rec, False)
        assert abs(b["yaw"]) <= 3.0 * b["yaw_sig"] and b["d2"] <= 11.83, b
        ups = [u for u in b["trk"].updates if u.kind == "gap_bridge"]
        assert len(ups) == 1 and ups[0].accepted and ups[0].dof == 3
        yb.append(b["yaw"])
        yc.append(c["yaw"])
    assert np.sqrt(np.mean(np.square(yb))) < 0.1 * np.sqrt(np.mean(np.square(yc))), (yb, yc)


def test_wheel_gyro_yaw_rate_against_the_simulator() -> None:
    """RR's yaw increment over the gap (and 1 s before it) against the truth, within 3 sigma of its white
    noise, rest bias and leak terms; refused when the wheel turns too little."""
    cfg = _cfg(True)
    for seed in range(4):
        rec = _car(seed, ("RL", "RR"))
        br = GapBridge(rec, cfg, Tracker(rec, cfg).geom, float(rec.imus["RL"].t[0]))
        t, f_s, w_s, axle = br.raw["RR"]
        m = (t >= GAP[0] - 1.0) & (t <= GAP[1])
        omega, var_leak = gap_bridge.wheel_yaw_rate(t[m], f_s[m], w_s[m], axle)
        tm = t[m]
        d = float(np.sum(0.5 * (omega[1:] + omega[:-1]) * np.diff(tm)))
        tr = rec.truth
        true = float(np.diff(np.interp([tm[0], tm[-1]], tr.t, np.unwrap(tr.yaw)))[0])
        T = float(tm[-1] - tm[0])
        n = cfg.noise.gyro_arw**2 * T + (cfg.rest_gyro_bias_std * T) ** 2 + var_leak
        assert abs(d - true) <= 3.0 * math.sqrt(n), (seed, d, true, math.sqrt(n))
        k = m & (t <= GAP[0] - 0.9)  # 0.1 s: a third of a revolution at 6 m/s
        assert gap_bridge.wheel_yaw_rate(t[k], f_s[k], w_s[k], axle) is None


@pytest.mark.slow
def test_one_other_wheel_alone_gives_the_distance(monkeypatch: pytest.MonkeyPatch) -> None:
    """RR alone and its gyro refused (as at a crawl): a 1-dof distance update; the position after the gap
    within its covariance and better than coasting (the heading is the coast's)."""
    monkeypatch.setattr(gap_bridge, "WHEEL_GYRO_MIN_TURNS", 1e9)
    pb, pc = [], []
    for seed in range(4):
        rec = _cut(_car(seed, ("RL", "RR")))
        b, c = _after_gap(rec, True), _after_gap(rec, False)
        ups = [u for u in b["trk"].updates if u.kind == "gap_bridge"]
        assert len(ups) == 1 and ups[0].accepted and ups[0].dof == 1
        assert b["d2"] <= 11.83, b
        pb.append(b["pos"])
        pc.append(c["pos"])
    assert np.sqrt(np.mean(np.square(pb))) < 0.8 * np.sqrt(np.mean(np.square(pc))), (pb, pc)


@pytest.mark.parametrize(("imu_ids", "distance_only"),
                         [(("RL", "RR", "chassis"), False), (("RL", "RR"), False), (("RL", "RR"), True)])
def test_measurement_jacobian_matches_finite_differences(imu_ids: tuple[str, ...], distance_only: bool,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """The relative pose (body gyro; RR's own gyro) and the distance alone against finite differences of
    the filter's own injection."""
    if distance_only:
        monkeypatch.setattr(gap_bridge, "WHEEL_GYRO_MIN_TURNS", 1e9)  # RR's gyro refused: no yaw rate
    rec = _cut(_car(2, imu_ids))
    trk = Tracker(rec, _cfg(True))
    trk.advance_to(GAP[0] + 1.0)  # inside the gap: the bridge is open
    ekf = trk.ekf
    assert is_open(ekf)
    br = trk._bridge
    m = br.close(copy.deepcopy(ekf))
    n = 1 if distance_only else 3
    assert m is not None and m.H.shape == (n, ekf.dim)
    J = fd_error_jacobian(ekf, lambda e: br.close(e).h)
    np.testing.assert_allclose(m.H, J, atol=1e-6 * max(1.0, float(np.abs(J).max())))


@pytest.mark.slow
def test_without_a_gyro_the_wheel_pair_gives_the_turn(monkeypatch: pytest.MonkeyPatch) -> None:
    """No body IMU and the wheel gyros refused: the yaw rate from RR and RL's off-axis DOT (a left/right
    pair), within 3 sigma and far better than coasting."""
    monkeypatch.setattr(gap_bridge, "WHEEL_GYRO_MIN_TURNS", 1e9)
    yb, yc = [], []
    for seed in range(4):
        rec = _cut(_car(seed, ("RL", "RR", "RL_radial")))
        b, c = _after_gap(rec, True), _after_gap(rec, False)
        assert abs(b["yaw"]) <= 3.0 * b["yaw_sig"] and b["d2"] <= 11.83, b
        assert [u.accepted for u in b["trk"].updates if u.kind == "gap_bridge"] == [True]
        yb.append(b["yaw"])
        yc.append(c["yaw"])
    assert np.sqrt(np.mean(np.square(yb))) < 0.2 * np.sqrt(np.mean(np.square(yc))), (yb, yc)


def test_snapshot_restore_and_pickle_inside_an_open_bridge() -> None:
    """The open bridge lives in the filter's clones: a snapshot or a pickled tracker taken inside the gap
    gives the same run; the RTS smoother runs over it."""
    rec = _cut(_car(0))
    a = Tracker(rec, _cfg(True))
    a.advance_to(GAP[0] + 0.8)
    assert is_open(a.ekf)
    snap = a.snapshot()
    b = pickle.loads(pickle.dumps(a))
    b.reattach(rec)
    p = a.run().history.p_n.copy()
    a.restore(snap)
    np.testing.assert_array_equal(a.run().history.p_n, p)
    np.testing.assert_array_equal(b.run().history.p_n, p)
    s = Tracker(rec, replace(_cfg(True), store_smoother=True)).run()
    assert np.isfinite(s.smoothed_history().p_n).all()
