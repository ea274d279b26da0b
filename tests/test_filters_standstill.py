"""The zero-velocity update (filters.standstill): detected only while every wheel stands, never across a
wheel's gap, and it holds the filter still where the NHC alone lets the velocity wander.

Simulated WID car (Ackermann, four hub IMUs): rest, drive, stop STOP_S, drive; GNSS sigma 1.5 m at 5 Hz. The
NHC's sigma is the size the NEES fit gives on the real car (0.5 m/s: it covers tyre slip and the axle
tilt while driving), which at a standstill is what lets the position wander.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from filters.heading import wheel_geometries
from filters.measurements import ImuGeometry
from filters.standstill import StandstillTest
from filters.tracker import Tracker, TrackerConfig
from recordings.gnss_model import GnssErrorModel
from recordings.platforms import wid_car
from recordings.simulate import SimConfig, simulate
from recordings.trajectories import Segment, TrajectorySpec

REST_S, DRIVE1_S, STOP_S, DRIVE2_S = 3.0, 25.0, 30.0, 10.0
T_STOP = (REST_S + DRIVE1_S + 3.0, REST_S + DRIVE1_S + STOP_S - 3.0)  # inside the stop, clear of the ramps
GNSS = GnssErrorModel(rate_hz=5.0, sigma_h=1.5, sigma_v=3.0)
IMUS = ("RL", "RR", "FL", "FR")


def _recording(seed: int):
    traj = TrajectorySpec((Segment("stop", REST_S),
                           Segment("weave", DRIVE1_S, speed=5.0, amplitude=1.5, period=8.0),
                           Segment("stop", STOP_S), Segment("straight", DRIVE2_S, speed=4.0)), yaw0=0.4)
    duration = REST_S + DRIVE1_S + STOP_S + DRIVE2_S
    return simulate(SimConfig(platform=wid_car(), trajectory=traj, duration=duration, seed=seed,
                              imu_ids=IMUS, gnss=GNSS, kinematics="ackermann", name=f"stop-seed{seed}"))


def _config(zupt: bool | None) -> TrackerConfig:
    return TrackerConfig(imu_id="RL", wheel_speed=True, nhc=True, wminet=False, heading="truth",
                         nhc_std=(0.5, 0.5), zupt=zupt)


@pytest.fixture(scope="module")
def runs() -> list[dict]:
    out = []
    for seed in range(3):
        rec = _recording(seed)
        out.append({"rec": rec, **{name: Tracker(rec, _config(z)).run() for name, z in (("on", None),
                                                                                         ("off", False))}})
    return out


def _stop_track(trk: Tracker) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    h = trk.history
    m = (h.t >= T_STOP[0]) & (h.t <= T_STOP[1])
    return h.t[m], h.p_n[m, :2], h.v_n[m, :2]


def test_detected_only_while_every_wheel_stands():
    rec = _recording(0)
    geom = ImuGeometry.from_platform(rec.platform, "RL")
    test = StandstillTest.build(rec, wheel_geometries(rec.platform, "RL"), 0.02)
    assert len(test.others) == 3
    own = rec.imus["RL"]
    t_own, w_own = np.asarray(own.t), np.asarray(own.w_s)

    def still(t1: float, others=None) -> bool:
        tst = test if others is None else replace(test, others=others)
        k = int(np.searchsorted(t_own, t1))
        return tst.still(geom, w_own[k - 1], t_own, w_own, t1 - 0.1, t1)

    stop = [still(t) for t in np.arange(T_STOP[0], T_STOP[1], 0.5)]
    drive = [still(t) for t in np.arange(REST_S + 2.0, REST_S + DRIVE1_S - 2.0, 0.5)]
    assert all(stop) and not any(drive)
    # one wheel without samples in the interval (a gap): no decision, no standstill
    g, ts, ws = test.others[0]
    keep = ~((ts > T_STOP[0] + 4.0) & (ts <= T_STOP[0] + 6.0))
    gapped = ((g, ts[keep], ws[keep]), *test.others[1:])
    assert not still(T_STOP[0] + 5.0, gapped) and still(T_STOP[0] + 8.0, gapped)
    # one wheel turning slowly (creeping at 5 cm/s) while the others stand
    creep = ((g, ts, ws + 0.05 / g.radius * g.axle_b), *test.others[1:])
    assert not still(T_STOP[0] + 5.0, creep)


def test_updates_fire_in_the_stop_only_and_fit_their_noise(runs):
    for r in runs:
        z = [u for u in r["on"].updates if u.kind == "zupt"]
        t = np.array([u.t for u in z])
        assert t.size >= 0.9 * (REST_S + STOP_S - 4.0) * 10  # every wheel epoch of the stops (10 Hz)
        t0 = REST_S + DRIVE1_S
        assert np.all((t < REST_S + 1.0) | ((t > t0 - 1.0) & (t < t0 + STOP_S + 1.0)))
        assert all(u.accepted for u in z)
        assert not [u for u in r["off"].updates if u.kind == "zupt"]


def test_holds_the_filter_still_where_the_nhc_lets_it_wander(runs):
    spread = {"on": [], "off": []}
    speed = {"on": [], "off": []}
    for r in runs:
        for name in ("on", "off"):
            _, p, v = _stop_track(r[name])
            d = p - p[0]
            spread[name].append(float(np.max(np.linalg.norm(d, axis=1))))
            speed[name].append(float(np.sqrt(np.mean(np.sum(v**2, axis=1)))))
    # on: the position moves only by GNSS updates of a standing car (its sigma falls as 1/sqrt(n))
    assert max(speed["on"]) < 0.01, speed
    assert np.mean(speed["off"]) > 5.0 * np.mean(speed["on"]), speed
    assert np.mean(spread["on"]) < 0.8 * np.mean(spread["off"]), spread


def test_consistent_over_the_stop(runs):
    """Mean horizontal NEES over the stop inside the 95 % band of 3 runs x the stop's 2-dof samples
    (a loose band: consecutive epochs are correlated) and the error not above the run without it."""
    nees, err = {"on": [], "off": []}, {"on": [], "off": []}
    for r in runs:
        tr = r["rec"].truth
        for name in ("on", "off"):
            h = r[name].history
            m = (h.t >= T_STOP[0]) & (h.t <= T_STOP[1])
            e = np.stack([h.p_n[m, a] - np.interp(h.t[m], tr.t, tr.p_n[:, a]) for a in range(2)], axis=1)
            nees[name].append(np.mean([x @ np.linalg.solve(P[:2, :2], x) for x, P in zip(e, h.P_pp[m],
                                                                                       strict=True)]))
            err[name].append(math.sqrt(float(np.mean(np.sum(e**2, axis=1)))))
    assert 0.3 < np.mean(nees["on"]) < 5.0, nees
    assert np.mean(err["on"]) <= np.mean(err["off"]) * 1.05, err


def test_config_refuses_bad_values():
    for kw in ({"zupt": "yes"}, {"zupt_std": 0.0}, {"zupt_speed_mps": -1.0}, {"zupt_std": math.nan}):
        with pytest.raises(ValueError, match="TrackerConfig.zupt"):
            TrackerConfig(**kw)
