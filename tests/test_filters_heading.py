"""GNSS heading alignment that knows when it cannot know (issue 13, "no heading from a parked car").

The reproduction of the issue in simulation: the WID car (Ackermann) stands 60 s with sigma 1.5 m GNSS at
5 Hz before it drives, against the same drive after a 3 s stop ("intact"). The fit must wait for the
drive, its sigma must be honest, the filter must never get lost, the position meanwhile comes from GNSS
alone (recorded and marked), and the accuracy over the drive must not suffer from the long stop.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from filters.heading import HeadingAligner, wheel_geometries
from filters.measurements import ImuGeometry
from filters.tracker import Tracker, TrackerConfig
from recordings.conventions import wrap_angle
from recordings.gnss_model import GnssErrorModel
from recordings.model import Recording
from recordings.platforms import wid_car
from recordings.simulate import SimConfig, simulate
from recordings.trajectories import Segment, TrajectorySpec

LONG_STOP_S = 60.0
SHORT_STOP_S = 3.0
DRIVE_S = 40.0
SEEDS = range(20)
GNSS = GnssErrorModel(rate_hz=5.0, sigma_h=1.5, sigma_v=3.0)


def _drive(stop_s: float, seed: int) -> Recording:
    """Stand ``stop_s``, weave at 5 m/s for DRIVE_S, stand 2 s; the initial heading differs per seed."""
    yaw0 = 2.0 * math.pi * ((seed * 0.618034) % 1.0) - math.pi
    traj = TrajectorySpec((Segment("stop", stop_s), Segment("weave", DRIVE_S, speed=5.0, amplitude=1.5,
                                                           period=8.0), Segment("stop", 2.0)), yaw0=yaw0)
    return simulate(SimConfig(platform=wid_car(), trajectory=traj, duration=stop_s + DRIVE_S + 2.0, seed=seed,
                              imu_ids=("RL", "RR"), gnss=GNSS, kinematics="ackermann",
                              name=f"stop{stop_s:.0f}-seed{seed}"))


def _run(rec: Recording) -> Tracker:
    return Tracker(rec, TrackerConfig(imu_id="RL", wheel_speed=True, nhc=True, wminet=False)).run()


def _drive_rmse(rec: Recording, trk: Tracker, stop_s: float) -> float:
    """Horizontal RMS error on a 10 Hz grid over the drive (from its start, alignment included)."""
    h, tr = trk.history, rec.truth
    assert tr is not None
    t = stop_s + np.arange(0.0, DRIVE_S, 0.1)
    e = [np.interp(t, h.t, h.p_n[:, a]) - np.interp(t, tr.t, tr.p_n[:, a]) for a in range(2)]
    return float(np.sqrt(np.mean(e[0] ** 2 + e[1] ** 2)))


def _alignment_z(rec: Recording, trk: Tracker) -> float:
    """Heading error at the alignment epoch in units of its reported sigma."""
    h, tr = trk.history, rec.truth
    assert tr is not None and trk.heading.t_aligned is not None
    k = int(np.searchsorted(h.t, trk.heading.t_aligned))
    yaw_true = np.interp(h.t[k], tr.t, np.unwrap(tr.yaw))
    return float(wrap_angle(h.yaw[k] - yaw_true)) / math.sqrt(h.P_diag[k, 8])


@pytest.fixture(scope="module")
def runs() -> list[dict]:
    out = []
    for seed in SEEDS:
        row = {}
        for name, stop in (("long", LONG_STOP_S), ("intact", SHORT_STOP_S)):
            rec = _drive(stop, seed)
            trk = _run(rec)
            row[name] = {"rec": rec, "trk": trk, "rmse": _drive_rmse(rec, trk, stop),
                         "z": _alignment_z(rec, trk),
                         "lost": [e.text for e in trk.events if "lost" in e.text],
                         "aligned": [e for e in trk.events if "heading aligned" in e.text]}
        out.append(row)
    return out


@pytest.mark.slow
def test_no_heading_from_a_parked_car(runs: list[dict]) -> None:
    """Every seed: one alignment, after the car has started to drive; never lost; error within 3 sigma."""
    for r in runs:
        for name, stop in (("long", LONG_STOP_S), ("intact", SHORT_STOP_S)):
            d = r[name]
            assert not d["lost"], (name, d["lost"])
            assert len(d["aligned"]) == 1
            assert d["trk"].heading.t_aligned > stop + 1.0  # not while standing
            assert abs(d["z"]) <= 3.0, (name, d["z"], d["aligned"][0].text)


@pytest.mark.slow
def test_long_standstill_costs_no_accuracy_over_the_drive(runs: list[dict]) -> None:
    """PRMSE over the drive within 10 % of the intact drive (mean over the seeds: the two recordings
    have different noise realizations, so single seeds scatter)."""
    long = np.mean([r["long"]["rmse"] for r in runs])
    intact = np.mean([r["intact"]["rmse"] for r in runs])
    assert long <= 1.1 * intact, (long, intact)


@pytest.mark.slow
def test_position_follows_gnss_while_the_heading_is_unknown(runs: list[dict]) -> None:
    """Before the alignment the history holds the GNSS-only position, marked, from the first fix on: the
    standstill mean shrinks with the fixes averaged, and its covariance is honest (NEES ~ 2)."""
    nees, err_still = [], []
    ant = wid_car().gnss_antenna_v
    for r in runs:
        rec, trk = r["long"]["rec"], r["long"]["trk"]
        h, tr = trk.history, rec.truth
        k = int(np.searchsorted(h.t, trk.heading.t_aligned))
        assert h.t[0] < 1.5 and h.aligning[:k].all() and not h.aligning[k:].any()
        assert np.allclose(h.P_diag[:k, 8], math.pi**2 / 3.0)
        e = np.stack([h.p_n[:k, a] - np.interp(h.t[:k], tr.t, tr.p_n[:, a]) for a in range(2)], axis=1)
        nees += [float(x @ np.linalg.solve(P[:2, :2], x)) for x, P in zip(e, h.P_pp[:k], strict=True)]
        # the antenna's horizontal offset (its direction unknown to the filter) taken out with the truth
        still = (h.t[:k] > 30.0) & (h.t[:k] < LONG_STOP_S)
        yaw = np.interp(h.t[:k][still], tr.t, np.unwrap(tr.yaw))
        c, s = np.cos(yaw), np.sin(yaw)
        off = np.stack([c * ant[0] - s * ant[1], s * ant[0] + c * ant[1]], axis=1)
        err_still.append(np.hypot(*(e[still] - off).T).mean())
    assert 1.0 < np.mean(nees) < 4.0
    # >= 145 fixes averaged in the second half of the stop: 1.5 m / sqrt(145) x sqrt(pi / 2) = 0.16 m at
    # most (a single fix: 1.9 m)
    assert np.mean(err_still) < 0.16


def test_motion_needs_every_wheel_rolling_forward() -> None:
    """Standing, reversing and a wheel IMU that disagrees are not 'forward'."""
    plat = wid_car()
    geom = ImuGeometry.from_platform(plat, "RL")
    others = wheel_geometries(plat, "RL")
    assert set(others) == {"FL", "FR", "RR", "FL_radial", "FR_radial", "RL_radial", "RR_radial"}
    al = HeadingAligner(TrackerConfig(), geom, {"RR": others["RR"]})
    t = np.arange(0.0, 1.0, 1 / 120)

    def rec_with(u_rr: float) -> Recording:
        rr = others["RR"]
        w = np.outer(np.full(t.size, u_rr / rr.radius), rr.axle_b / np.dot(rr.axle_b, rr.axle_b))
        return SimpleNamespace(imus={"RR": SimpleNamespace(t=t, w_s=w)})  # type: ignore[return-value]

    def w_rl(u: float) -> np.ndarray:
        return np.outer(np.full(t.size, u / geom.radius), geom.axle_b / np.dot(geom.axle_b, geom.axle_b))

    assert al.motion(t, w_rl(3.0), rec_with(3.1), 0.2, 0.4) == "forward"
    assert al.motion(t, w_rl(0.01), rec_with(-0.02), 0.2, 0.4) == "still"
    assert al.motion(t, w_rl(-2.0), rec_with(-2.0), 0.2, 0.4) == "other"  # reversing
    assert al.motion(t, w_rl(3.0), rec_with(0.0), 0.2, 0.4) == "other"  # the wheels disagree
    assert al.motion(t, w_rl(3.0), rec_with(3.0), 2.0, 3.0) == "other"  # no samples


def test_non_rigid_path_is_refused() -> None:
    """A heading that drifts during the baseline (the dead-reckoned path is bent against the fixes)
    fails the chi-square test of the fit; the same path straight aligns."""
    from filters.esekf import ESEKF
    from filters.mechanization import MechanizationSettings
    from filters.state import ImuNoise, InitialUncertainty, NominalState

    geom = ImuGeometry.from_platform(wid_car(), "RL")
    cfg = TrackerConfig()

    def aligned(bend_rad: float) -> bool:
        x = NominalState(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3))
        ekf = ESEKF(x, InitialUncertainty().P0(), 0.0, np.array([0, 0, 9.8]), np.zeros(3), ImuNoise(),
                    MechanizationSettings(9.8), "first")
        al = HeadingAligner(cfg, geom)
        al.begin(0.0)
        rng = np.random.default_rng(1)
        n = 60
        s = np.linspace(0.0, 60.0, n)  # 60 m driven
        fix = np.stack([s, np.zeros(n), np.zeros(n)], axis=1) + rng.normal(0.0, 0.3, (n, 3))
        ang = bend_rad * s / s[-1]  # the dead-reckoned path turns by bend_rad while the fixes go straight
        dr = np.stack([np.cumsum(np.cos(ang)) * (s[1] - s[0]), np.cumsum(np.sin(ang)) * (s[1] - s[0]),
                       np.zeros(n)], axis=1)
        std = np.array([0.3, 0.3, 0.6])
        for i in range(n):
            al.s.pairs.append((dr[i], fix[i], std))
        return al._try_align(ekf, 10.0) is not None

    assert aligned(0.0)
    assert not aligned(math.radians(20.0))


def test_path_fit_maps_the_dead_reckoned_path_and_its_variance_falls_with_the_fixes() -> None:
    """heading.rigid_fit_2d / PathFit (the reference while aligning): a dead-reckoned path rotated by an
    unknown heading is mapped onto the fixes; the mapped end point's error and claimed sigma shrink with n
    (~2 sigma / sqrt(n)) below a single fix's sigma."""
    from filters.heading import rigid_fit_2d

    rng = np.random.default_rng(0)
    delta, T, sig = 1.1, np.array([30.0, -12.0, 0.0]), 1.5
    c, s = math.cos(delta), math.sin(delta)
    errs, claimed = [], []
    for n in (10, 160):
        err2 = []
        for _ in range(200):
            q = np.column_stack([np.linspace(0.0, 0.4 * n, n), np.zeros(n), np.zeros(n)])  # 2 m/s at 5 Hz
            p = q @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) + T
            fit = rigid_fit_2d(q, p + rng.normal(scale=sig, size=(n, 3)) * [1.0, 1.0, 0.0], sig)
            assert fit is not None
            pm, Pm = fit.map(q[-1])
            err2.append(np.sum((pm[:2] - p[-1, :2]) ** 2))
        errs.append(math.sqrt(np.mean(err2) / 2.0))
        claimed.append(math.sqrt(np.trace(Pm) / 2.0))
    assert errs[0] < sig and errs[1] < 0.3 * errs[0] + 0.05
    for e, cl in zip(errs, claimed, strict=True):
        assert 0.7 < e / cl < 1.3  # honest sigma
    assert rigid_fit_2d(np.zeros((3, 3)), np.ones((3, 3)), sig) is None  # no spread: no rotation


def test_fixes_of_the_rest_window_enter_the_standstill_mean() -> None:
    """The fixes taken while the filter levels itself (the rest window, before it starts) are causal
    information: standing, the first estimate is already the mean of those and the first fix it sees
    (variance sigma^2 / n, n >= 5 at 5 Hz over the 1 s window), not the first fix alone."""
    rec = _drive(SHORT_STOP_S, 0)
    trk = Tracker(rec, TrackerConfig(imu_id="RL", wheel_speed=True, nhc=True, wminet=False))
    g = rec.gnss
    assert g is not None
    trk.advance_to(trk.t_estimates + 0.3)
    h = trk.history
    t_imu0 = float(rec.imus["RL"].t[0])
    n = int(np.sum((g.t > t_imu0) & (g.t <= h.t[0])))
    ant = wid_car().gnss_antenna_v
    assert n >= 5 and h.aligning[0]
    assert h.P_pp[0][0, 0] == pytest.approx(GNSS.sigma_h**2 / n + 0.5 * (ant[0] ** 2 + ant[1] ** 2))


def test_starting_off_a_standstill_keeps_its_mean() -> None:
    """The first fixes after the car starts (before the path fit knows the course) locate it from the
    standstill's mean plus the dead-reckoned offset in an unknown direction, not from the latest fix
    alone (sigma 1.5 m and the antenna's offset: what the reference was before): every aligning epoch
    within 0.7 s of the start claims less than one fix's sigma, and the error there stays below it."""
    errs = []
    for seed in range(5):
        rec = _drive(SHORT_STOP_S, seed)
        trk = Tracker(rec, TrackerConfig(imu_id="RL", wheel_speed=True, nhc=True, wminet=False))
        trk.advance_to(SHORT_STOP_S + 1.0)
        h, tr = trk.history, rec.truth
        assert tr is not None
        m = (h.t >= SHORT_STOP_S - 0.5) & (h.t <= SHORT_STOP_S + 0.7) & h.aligning
        assert m.sum() >= 4
        assert np.all(np.sqrt(h.P_pp[m][:, 0, 0] + h.P_pp[m][:, 1, 1]) < math.sqrt(2.0) * GNSS.sigma_h)
        errs += [np.hypot(h.p_n[k, 0] - np.interp(h.t[k], tr.t, tr.p_n[:, 0]),
                          h.p_n[k, 1] - np.interp(h.t[k], tr.t, tr.p_n[:, 1])) for k in np.flatnonzero(m)]
    assert math.sqrt(np.mean(np.square(errs))) < GNSS.sigma_h
