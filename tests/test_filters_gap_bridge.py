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
from dataclasses import replace

import numpy as np
import pytest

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
    return TrackerConfig(imu_id="RL", heading="truth", wminet=False, wheel_speed=True, nhc=True,
                         gap_bridge=bridge, gnss_outages=((GAP[0] - 2.0, GAP[1] + 2.0),))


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
        wheels, gyro = br.sources(*GAP)
        assert wheels and gyro is not None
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
    source that stops during the gap gives no bridge either (its clone dropped)."""
    rec = _cut(_car(1, ("RL",)))
    a, b = Tracker(rec, _cfg(True)).run(), Tracker(rec, _cfg(False)).run()
    np.testing.assert_array_equal(a.history.p_n, b.history.p_n)
    assert not [u for u in a.updates if u.kind == "gap_bridge"]
    rec2 = _car(1)
    g = rec2.imus["chassis"]  # the body gyro stops 0.5 s into the gap; one rear wheel alone has no yaw rate
    t = np.asarray(g.t)
    keep = (t < GAP[0] + 0.5) | (t >= GAP[1])
    imus = dict(_cut(rec2).imus)
    imus["chassis"] = ImuStream("chassis", t[keep], np.asarray(g.f_s)[keep], np.asarray(g.w_s)[keep])
    trk = Tracker(replace(rec2, imus=imus), _cfg(True)).run()
    assert not [u for u in trk.updates if u.kind == "gap_bridge"]
    assert all(c.key != CLONE_KEY for c in trk.ekf.clones)


def test_measurement_jacobian_matches_finite_differences() -> None:
    rec = _cut(_car(2))
    trk = Tracker(rec, _cfg(True))
    trk.advance_to(GAP[0] + 1.0)  # inside the gap: the bridge is open
    ekf = trk.ekf
    assert is_open(ekf)
    br = trk._bridge
    m = br.close(copy.deepcopy(ekf))
    assert m is not None and m.H.shape == (3, ekf.dim)
    eps = 1e-6
    J = np.zeros((3, ekf.dim))
    for k in range(ekf.dim):
        hs = []
        for s in (eps, -eps):
            e = copy.deepcopy(ekf)
            dx = np.zeros(e.dim)
            dx[k] = s
            e._inject(dx)  # the filter's own injection (clones shifted by it too)
            hs.append(br.close(e).h)
        J[:, k] = (hs[0] - hs[1]) / (2 * eps)
    np.testing.assert_allclose(m.H, J, atol=1e-6 * max(1.0, float(np.abs(J).max())))


@pytest.mark.slow
def test_without_a_gyro_the_wheel_pair_gives_the_turn() -> None:
    """No body IMU: the yaw rate from RR and RL's off-axis DOT (a left/right pair), within 3 sigma and far
    better than coasting."""
    yb, yc = [], []
    for seed in range(4):
        rec = _cut(_car(seed, ("RL", "RR", "RL_radial")))
        b, c = _after_gap(rec, True), _after_gap(rec, False)
        assert abs(b["yaw"]) <= 3.0 * b["yaw_sig"] and b["d2"] <= 11.83, b
        assert [u.accepted for u in b["trk"].updates if u.kind == "gap_bridge"] == [True]
        yb.append(b["yaw"])
        yc.append(c["yaw"])
    assert np.sqrt(np.mean(np.square(yb))) < 0.2 * np.sqrt(np.mean(np.square(yc))), (yb, yc)
