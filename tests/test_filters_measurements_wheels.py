"""Every wheel of the platform: other wheels' speeds through the rigid-vehicle geometry (Jacobians against
finite differences, a turning car by hand), the compiled stacked wheel epoch against the numpy models,
reading other streams at the state's time, per-row gating, and the Tracker with a slipping wheel."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from filters.esekf import chi2_gate
from filters.measurements import (
    ImuGeometry,
    OtherWheel,
    nhc,
    other_wheel_speed,
    vehicle_rate,
    wheel_centre_velocity_vehicle,
    wheel_speed,
)
from filters.state import NominalState
from filters.tracker import Tracker, TrackerConfig
from filters.wheel_kernels import read_rates, row_gate, wheel_epoch_rows, wheel_speed_variance
from recordings.conventions import dcm_to_quat, quat_normalize, quat_to_dcm, wheel_dcm, yaw_to_dcm
from recordings.model import ImuStream
from recordings.platforms import rosbot_xl, wid_car
from recordings.simulate import SimConfig, simulate
from tests.test_filters_measurements import fd_jacobian, rand_state

NO_TILT = np.zeros((0, 3))  # the tilt basis of a wheel epoch without the axle-tilt states


def _random_wheels(rng: np.random.Generator) -> tuple[ImuGeometry, list[OtherWheel]]:
    C_ws = quat_to_dcm(quat_normalize(rng.normal(size=4)))
    geom = ImuGeometry("wheel", C_ws.T @ np.array([0.01, 0.02, 0.005]), C_ws.T @ np.array([0, 1.0, 0]),
                       C_ws.T, np.array([-0.2, 0.7, 0.3]), np.array([1.0, 0.0, 1.4]), 0.3)
    others = [OtherWheel("B", np.array([0.1, -1.4, 0.05]), np.array([0.0, 0.0, 1.0]), 0.31, False),
              OtherWheel("C", np.array([2.5, -0.02, 0.0]), np.array([0.0, 1.0, 0.0]), 0.29, True)]
    return geom, others


@pytest.mark.parametrize("case", ["random", "car RL", "robot RR"])
def test_other_wheel_jacobians_match_finite_differences(rng, case):
    if case == "random":
        geom, others = _random_wheels(rng)
    else:
        plat, own = (wid_car(), "RL") if case == "car RL" else (rosbot_xl(), "RR")
        geom = ImuGeometry.from_platform(plat, own)
        others = [OtherWheel.from_platform(plat, own, i) for i in ("FL", "FR", "RL", "RR") if i != own]
    w_raw = rng.normal(size=3) * 20
    for _ in range(3):
        x = rand_state(rng)
        fns = {"rate": lambda s: vehicle_rate(s, geom, w_raw),
               "u": lambda s: wheel_centre_velocity_vehicle(s, geom, w_raw, others[0].d_v)}
        for o in others:
            fns[o.imu_id] = (lambda s, o=o: (other_wheel_speed(s, geom, w_raw, o, 1.0, 0.01).h,
                                             other_wheel_speed(s, geom, w_raw, o, 1.0, 0.01).H))
        for name, f in fns.items():
            H = f(x)[1]
            J = fd_jacobian(lambda s, f=f: f(s)[0], x)
            assert np.abs(J - H).max() < 1e-6 * max(1.0, np.abs(H).max()), name


def _turning_car(yaw_rate: float, v: float, own: str = "RL"):
    """A car on level ground driving at ``v`` (rear-axle centre) while turning at ``yaw_rate``: the
    mechanized IMU's state and raw rate, exact."""
    plat = wid_car()
    geom = ImuGeometry.from_platform(plat, own)
    spec = plat.imu(own)
    yaw, theta = 0.4, 1.3
    c_own = plat.wheel(own).center_v
    v_c_v = np.array([v, 0.0, 0.0]) + np.cross([0.0, 0.0, yaw_rate], c_own)  # own wheel centre, in v
    C_nv = yaw_to_dcm(yaw)
    C_nb = C_nv @ wheel_dcm(theta) @ spec.C_mount
    om_n = np.array([0.0, 0.0, yaw_rate])
    spin = v_c_v[0] / geom.radius
    w_b = C_nb.T @ om_n + spec.C_mount.T @ np.array([0.0, spin, 0.0])
    v_imu = C_nv @ v_c_v + np.cross(C_nb @ w_b, C_nb @ geom.lever_b)
    return plat, geom, NominalState(np.zeros(3), v_imu, dcm_to_quat(C_nb)), w_b


def test_other_wheels_of_a_turning_car_by_hand():
    v, r = 6.0, 0.3  # rear-axle speed [m/s], yaw rate [rad/s] (turning left)
    plat, geom, x, w_b = _turning_car(r, v)
    assert wheel_speed(x, geom, w_b, 0.1).h[0] == pytest.approx(v - r * 0.725, abs=1e-9)
    om, _ = vehicle_rate(x, geom, w_b)
    assert np.allclose(om, [0.0, 0.0, r], atol=1e-12)
    rr = other_wheel_speed(x, geom, w_b, OtherWheel.from_platform(plat, "RL", "RR"), 0.0, 1.0)
    assert rr.h[0] == pytest.approx(v + r * 0.725, abs=1e-9)  # the outer rear wheel is faster
    fl = other_wheel_speed(x, geom, w_b, OtherWheel.from_platform(plat, "RL", "FL"), 0.0, 1.0)
    assert fl.h[0] == pytest.approx(math.hypot(v - r * 0.705, r * 2.5), abs=1e-9)  # steered: |v_h|
    assert OtherWheel.from_platform(plat, "RL", "FL").steered
    assert not OtherWheel.from_platform(plat, "RL", "RR").steered


@pytest.mark.parametrize("vertical", [False, True])
def test_compiled_wheel_epoch_equals_the_numpy_models(rng, vertical):
    geom, others = _random_wheels(rng)
    w_raw = rng.normal(size=3) * 20
    x = rand_state(rng)
    z_o = np.array([3.0, -2.0])
    std, bias_std, rel = 0.1, 0.002, 0.005
    nhc_vars = np.array([0.1**2, 0.2**2])[: 2 if vertical else 1]
    z, h, H, R = wheel_epoch_rows(x.v_n, x.q_nb, x.b_g, w_raw, geom.lever_b, geom.axle_b, geom.radius,
                                  std**2, nhc_vars, np.array([o.d_v for o in others]),
                                  np.array([o.steered for o in others]), z_o,
                                  np.array([o.radius for o in others]), std, bias_std, rel, 0.02, NO_TILT,
                                  np.zeros(0), np.zeros(0))
    ref = [wheel_speed(x, geom, w_raw, std), nhc(x, geom, w_raw, 0.1, 0.2 if vertical else None)]
    ref += [other_wheel_speed(x, geom, w_raw, o, zz,
                              wheel_speed_variance(abs(zz), std, bias_std, o.radius, rel), 0.02)
            for o, zz in zip(others, z_o, strict=True)]
    for name, a, b in (("z", z, np.concatenate([m.z for m in ref])),
                       ("h", h, np.concatenate([m.h for m in ref])),
                       ("H", H, np.vstack([m.H for m in ref])),
                       ("R", R, np.concatenate([np.diag(m.R) for m in ref]))):
        assert a.shape == b.shape and np.allclose(a, b, rtol=1e-12, atol=1e-12), name
    # no own wheel speed, no NHC: only the other wheels' rows
    z2, h2, H2, _ = wheel_epoch_rows(x.v_n, x.q_nb, x.b_g, w_raw, geom.lever_b, geom.axle_b, geom.radius,
                                     0.0, np.zeros(0), np.array([o.d_v for o in others]),
                                     np.array([o.steered for o in others]), z_o,
                                     np.array([o.radius for o in others]), std, bias_std, rel, 0.02,
                                     NO_TILT, np.zeros(0), np.zeros(0))
    assert np.allclose(H2, H[-2:]) and np.allclose(h2, h[-2:]) and np.array_equal(z2, z_o)


def test_wheel_speed_variance_terms():
    assert wheel_speed_variance(0.0, 0.1, 0.0, 0.3, 0.01) == pytest.approx(0.01)
    assert wheel_speed_variance(10.0, 0.0, 0.0, 0.3, 0.01) == pytest.approx(0.01)  # (1 % of 10 m/s)^2
    assert wheel_speed_variance(0.0, 0.0, 0.1, 0.3, 0.0) == pytest.approx(0.03**2)


def test_read_rates_interpolates_and_never_reads_across_a_gap():
    t = np.array([0.0, 0.01, 0.02, 0.5, 0.51, 0.0, 1.0])  # stream 0 has a gap 0.02 -> 0.5; stream 1 coarse
    z = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 7.0, 9.0])
    starts = np.array([0, 5, 7])
    max_dt = np.array([0.025, 2.0])
    zz, ok = read_rates(0.015, t, z, starts, max_dt)
    assert ok.all() and zz[0] == pytest.approx(2.5) and zz[1] == pytest.approx(7.03)
    zz, ok = read_rates(0.01, t, z, starts, max_dt)
    assert ok[0] and zz[0] == 2.0  # on a sample: that sample
    zz, ok = read_rates(0.3, t, z, starts, max_dt)
    assert not ok[0] and ok[1]  # inside the gap: no value
    zz, ok = read_rates(0.6, t, z, starts, max_dt)
    assert not ok[0]  # after the stream's end
    zz, ok = read_rates(-0.1, t, z, starts, max_dt)
    assert not ok.any()  # before both


def test_row_gate_drops_only_the_outlier_row(rng):
    A = rng.normal(size=(17, 17))
    P = A @ A.T * 0.01  # 17 states: two clone columns beyond the 15
    H = rng.normal(size=(4, 15))
    R = np.array([0.1, 0.2, 0.3, 0.4])
    S_ref = H @ P[:15, :15] @ H.T + np.diag(R)
    y = np.sqrt(np.diag(S_ref)) * np.array([0.5, -1.0, 20.0, 2.0])
    S, keep = row_gate(P, H, R, y, np.array([9.0, 9.0, 9.0, math.inf]), np.arange(15))
    assert np.allclose(S, S_ref, rtol=1e-12)
    assert keep.tolist() == [True, True, False, True]


@pytest.fixture(scope="module")
def robot_rec():
    return simulate(SimConfig(duration=60.0, seed=5, imu_ids=("FL", "FR", "RL", "RR")))


@pytest.mark.slow
def test_tracker_uses_every_hub_wheel_by_default(robot_rec):
    base = TrackerConfig(heading="truth", wminet=False, wheel_speed=True, nhc=True)
    trk = Tracker(robot_rec, base)
    assert [o.imu_id for o in trk.others] == ["FL", "FR", "RR"]
    assert Tracker(robot_rec, replace(base, wheel_speed_imus=())).others == ()
    with pytest.raises(ValueError, match="no IMU stream"):
        Tracker(robot_rec, replace(base, wheel_speed_imus=("XX",)))
    with pytest.raises(ValueError, match="mechanized wheel"):
        Tracker(robot_rec, replace(base, wheel_speed_imus=("RL",)))
    c = trk.run().counts()
    n = c["accepted"]["wheel_speed"]
    assert n > 500 and all(c["accepted"][f"wheel_speed:{i}"] >= n - 2 for i in ("FL", "FR", "RR"))


@pytest.mark.slow
def test_a_car_uses_its_other_rear_wheel_by_default_and_steered_wheels_when_listed():
    rec = simulate(SimConfig(duration=20.0, seed=2, platform=wid_car(), kinematics="ackermann",
                             imu_ids=("FL", "FR", "RL", "RR")))
    cfg = TrackerConfig(heading="truth", wminet=False, wheel_speed=True, nhc=True)
    assert [o.imu_id for o in Tracker(rec, cfg).others] == ["RR"]
    trk = Tracker(rec, replace(cfg, wheel_speed_imus=("FL", "RR"))).run()
    assert [(o.imu_id, o.steered) for o in trk.others] == [("FL", True), ("RR", False)]
    c = trk.counts()["accepted"]
    assert c["wheel_speed:FL"] >= c["wheel_speed"] - 2 and c["wheel_speed:RR"] >= c["wheel_speed"] - 2


@pytest.mark.slow
def test_a_slipping_wheel_loses_its_rows_not_the_epoch(robot_rec):
    """RR spins 3x too fast for 10 s (slip on ice): its rows are rejected (but for the gate re-opening
    after ``gate_max_rejects``), the own wheel speed and NHC in the
    same stacked epochs are still applied; a gap in RR's stream gives no RR measurement there."""
    rr = robot_rec.imus["RR"]
    t = np.asarray(rr.t)
    w = np.asarray(rr.w_s).copy()
    slip = (t > 30.0) & (t < 40.0)
    w[slip] *= 3.0
    keep = ~((t > 45.0) & (t < 50.0))  # a 5 s gap in RR
    imus = dict(robot_rec.imus)
    imus["RR"] = ImuStream("RR", t[keep], np.asarray(rr.f_s)[keep], w[keep])
    rec = replace(robot_rec, imus=imus)
    trk = Tracker(rec, TrackerConfig(heading="truth", wminet=False, wheel_speed=True, nhc=True)).run()
    rows = [u for u in trk.updates if u.kind == "wheel_speed:RR"]
    in_slip = [u for u in rows if 31.0 < u.t < 39.0]
    assert in_slip and sum(not u.accepted for u in in_slip) >= 0.85 * len(in_slip)
    own = [u for u in trk.updates if u.kind == "wheel_speed" and 31.0 < u.t < 39.0]
    assert own and all(u.accepted for u in own)
    assert not [u for u in rows if 45.05 < u.t < 49.95]  # nothing read across the gap
    assert [u for u in rows if 50.5 < u.t]  # and RR is back after it
    g1 = chi2_gate(0.9999, 1)
    assert all(u.gate == pytest.approx(g1) for u in in_slip if u.gate is not None)


def test_compiled_injection_is_bit_identical_to_the_reference(rng):
    from filters.kernels import inject_nominal
    from filters.state import inject

    for _ in range(20):
        x = rand_state(rng)
        dx = rng.normal(size=15) * 0.1
        ref = inject(x, dx)
        out = inject_nominal(x.p_n, x.v_n, x.q_nb, x.b_a, x.b_g, dx)
        for a, b in zip(out, (ref.p_n, ref.v_n, ref.q_nb, ref.b_a, ref.b_g), strict=True):
            assert np.array_equal(a, b)


@pytest.mark.slow
def test_a_pickled_tracker_rebuilds_the_other_wheels_and_continues_identically(robot_rec):
    import pickle

    cfg = TrackerConfig(heading="truth", wminet=False, wheel_speed=True, nhc=True)
    a = Tracker(robot_rec, cfg)
    a.advance_to(float(robot_rec.imus["RL"].t[0]) + 30.0)
    blob = pickle.dumps(a)
    assert len(blob) < 2_000_000  # the other streams are not in it
    b = pickle.loads(blob)
    b.reattach(robot_rec)
    a.run()
    b.run()
    assert np.array_equal(a.history.p_n, b.history.p_n)
    assert b.counts() == a.counts()
