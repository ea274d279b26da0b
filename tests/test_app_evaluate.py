"""Evaluation: hand-made metric cases, the R-choice protocol, and the pipeline on a tiny simulated case."""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest

from app.eval_tables import markdown_tables, write_results
from app.evaluate import (
    Case,
    EvalConfig,
    ScoredRun,
    choose_r_scale,
    evaluate,
    improvement_pct,
    outage_drift,
    outage_windows,
    regnss,
    select_r_scales,
    truth_displacements,
)
from app.presets import PRESETS
from filters.metrics import ScoredTrack
from recordings.gnss_model import GnssErrorModel

# --- hand-made metric cases -------------------------------------------------------------------------


def _straight(n: int = 101, speed: float = 1.0, dt: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) * dt
    return t, np.stack([speed * t, np.zeros(n)], axis=1)


def test_outage_drift_linear_growth_is_percent_of_distance() -> None:
    t, p = _straight()  # 10 m in 10 s
    err = np.stack([np.zeros_like(t), 0.05 * t], axis=1)  # grows to 0.5 m at t = 10
    drift, end, dist, pct = outage_drift(t, err, p, 0.0, 10.0)
    assert dist == pytest.approx(10.0)
    assert drift == pytest.approx(0.5)
    assert end == pytest.approx(0.5)
    assert pct == pytest.approx(5.0)
    # only the window counts: the second half travels 5 m, the largest error there is still 0.5 m
    drift, end, dist, pct = outage_drift(t, err, p, 5.0, 10.0)
    assert dist == pytest.approx(5.0) and pct == pytest.approx(10.0)


def test_outage_drift_takes_the_largest_error_not_the_last() -> None:
    t, p = _straight()
    err = np.zeros((len(t), 2))
    err[50, 0] = 0.8  # a spike mid-outage, back to zero at the end
    drift, end, _, pct = outage_drift(t, err, p, 0.0, 10.0)
    assert drift == pytest.approx(0.8) and end == pytest.approx(0.0) and pct == pytest.approx(8.0)


def test_outage_drift_parked_vehicle_has_no_percentage() -> None:
    t = np.arange(11) * 1.0
    p = np.zeros((11, 2))
    drift, _, dist, pct = outage_drift(t, np.full((11, 2), 0.3), p, 0.0, 10.0, min_distance=1.0)
    assert dist == 0.0 and drift == pytest.approx(math.hypot(0.3, 0.3)) and math.isnan(pct)
    with pytest.raises(ValueError):
        outage_drift(t, np.zeros((11, 2)), p, 20.0, 30.0)


def test_outage_windows_spread_and_fit() -> None:
    assert outage_windows(0.0, 120.0, 10.0, 3, settle_s=20.0) == pytest.approx([20.0, 65.0, 110.0])
    assert outage_windows(0.0, 120.0, 60.0, 3, settle_s=20.0) == pytest.approx([20.0, 40.0, 60.0])
    assert outage_windows(0.0, 50.0, 60.0, 3) == []
    assert outage_windows(0.0, 80.0, 60.0, 1, settle_s=20.0) == pytest.approx([20.0])


def test_prmse_tde_and_improvement() -> None:
    t, p = _straight()  # D = 10 m
    err = np.tile([3.0, 4.0], (len(t), 1))  # constant 5 m error
    s = ScoredTrack(t, err, p[:, :2], np.zeros(len(t), bool), 10.0)
    assert s.prmse == pytest.approx(5.0) and s.distance_m == pytest.approx(10.0)
    assert s.tde == pytest.approx(50.0)
    assert improvement_pct(2.0, 1.0) == pytest.approx(50.0)
    assert improvement_pct(2.0, 3.0) == pytest.approx(-50.0)
    assert math.isnan(improvement_pct(0.0, 1.0))


# --- the R choice never looks at the test set --------------------------------------------------------


def test_choose_r_scale_argmin_ties_and_nan() -> None:
    assert choose_r_scale({1.0: 2.0, 10.0: 1.5, 100.0: 1.7}) == 10.0
    assert choose_r_scale({30.0: 1.0, 3.0: 1.0}) == 3.0
    assert choose_r_scale({1.0: float("nan"), 10.0: 4.0}) == 10.0
    with pytest.raises(ValueError):
        choose_r_scale({1.0: float("nan")})


class _Rec:
    """Just enough of a Recording for the sweep bookkeeping (the runner is a spy)."""

    def __init__(self, name: str) -> None:
        self.name = name


def test_select_r_scales_only_runs_validation_cases(monkeypatch: pytest.MonkeyPatch) -> None:
    import app.evaluate as ev

    monkeypatch.setattr(ev, "regnss", lambda rec, model, seed: rec)
    seen: list[str] = []

    def spy(case: Case, variant: str, cfg: EvalConfig, *, seed: int, r_scale: float) -> ScoredRun:
        seen.append(case.name)
        prmse = (math.log10(r_scale) - 1.0) ** 2 + 1.0  # minimum at K = 10
        return ScoredRun(variant, case.name, seed, r_scale, prmse, 1.0, 1.0, 1)

    cfg = EvalConfig(variants=("ekf", "wekf", "wekf-rel"), r_scales=(1.0, 10.0, 100.0), val_seeds=2)
    val = [Case(_Rec("val-a"), object(), "RL"), Case(_Rec("val-b"), object(), "RL")]  # type: ignore[arg-type]
    chosen, rows = select_r_scales(val, cfg, test_names=("test-1", "test-2"), runner=spy)
    assert chosen == {"wekf": 10.0, "wekf-rel": 10.0}
    assert set(seen) == {"val-a", "val-b"} and len(seen) == 2 * 3 * 2 * 2
    assert len(rows) == 6
    with pytest.raises(ValueError, match="test recordings"):
        select_r_scales(val, cfg, test_names=("val-b",), runner=spy)
    with pytest.raises(ValueError):
        select_r_scales([], cfg, runner=spy)


# --- GNSS regeneration ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_recs() -> tuple:
    from recordings.simulate import SimConfig, simulate
    from recordings.trajectories import single

    traj = single("weave", speed=1.0, amplitude=0.6, period=6.0)
    test = simulate(SimConfig(trajectory=traj, duration=45.0, seed=3, imu_ids=("RL", "RR"), name="tiny-test"))
    val = simulate(SimConfig(trajectory=traj, duration=45.0, seed=4, imu_ids=("RL", "RR"), name="tiny-val"))
    return test, val


def test_regnss_statistics_and_determinism(tiny_recs: tuple) -> None:
    rec = tiny_recs[0]
    model = GnssErrorModel(rate_hz=5.0, sigma_h=2.0, sigma_v=3.0)
    a, b, c = regnss(rec, model, 0), regnss(rec, model, 0), regnss(rec, model, 1)
    assert np.array_equal(a.gnss.p_n, b.gnss.p_n) and not np.allclose(a.gnss.p_n, c.gnss.p_n)
    assert np.median(np.diff(a.gnss.t)) == pytest.approx(0.2)
    from app.evaluate import antenna_track

    truth_ant = antenna_track(rec.truth, rec.platform.gnss_antenna_v)
    ref = np.stack([np.interp(a.gnss.t, rec.truth.t, truth_ant[:, i]) for i in range(3)], axis=1)
    err = a.gnss.p_n - ref
    assert np.std(err[:, :2]) == pytest.approx(2.0, rel=0.12)
    assert abs(np.mean(err[:, :2])) < 0.3
    assert rec.gnss is not a.gnss  # the input recording is untouched


# --- the pipeline on a tiny simulated case ---------------------------------------------------------------


def test_pipeline_tiny_sim_tables_with_numbers(tiny_recs: tuple, tmp_path) -> None:
    test, val = tiny_recs
    cases = [Case(test, truth_displacements(test, "RL", 0.2, 0.01, seed=1), "RL")]
    vcases = [Case(val, truth_displacements(val, "RL", 0.2, 0.01, seed=2), "RL")]
    cfg = EvalConfig(
        variants=("ekf", "wekf-rel"),
        seeds=2,
        r_scales=(1.0, 100.0),
        outage_lengths=(5.0,),
        outage_positions=2,
        outage_settle_s=10.0,
        gnss=GnssErrorModel(rate_hz=5.0, sigma_h=2.0, sigma_v=3.0),
    )
    res = evaluate(cases, vcases, cfg, progress=False, title="tiny")
    assert {r.variant for r in res.runs} == {"ekf", "wekf-rel"} and len(res.runs) == 4
    assert set(res.chosen_r) == {"wekf-rel"} and res.val_names == ("tiny-val",)
    ekf = np.mean([r.prmse for r in res.runs if r.variant == "ekf"])
    wekf = np.mean([r.prmse for r in res.runs if r.variant == "wekf-rel"])
    # raw GNSS is 2.8 m horizontal RMS; a GNSS-only filter must do better, near-perfect odometry far better
    assert 0.1 < ekf < 2.8
    assert wekf < ekf
    # relative (cloned) displacement updates from near-perfect odometry, once the heading is aligned
    # (before that, ~20 s of this 1 m/s drive with 2 m GNSS, every variant is the same GNSS-only position)
    from filters.tracker import Tracker

    t_al = Tracker(regnss(test, cfg.gnss, 0), PRESETS["ekf"].tracker_config("RL")).t_start
    aligned = {}
    for r in res.runs:
        if r.seed == 0:
            assert r.series is not None
            sel = r.series["t"] >= t_al + 1.0
            aligned[r.variant] = float(np.sqrt(np.mean(np.sum(r.series["err_en"][sel] ** 2, axis=1))))
    assert aligned["wekf-rel"] < 0.8 * aligned["ekf"], aligned
    outs = [o for r in res.runs for o in r.outages]
    assert len(outs) == 2 * 2 * 2 and all(o.distance_m > 3.0 for o in outs)
    md = markdown_tables(res)
    assert "Table I" in md and "Table II" in md and "R-inflation sweep" in md
    avg_row = next(line for line in md.splitlines() if line.startswith("| Average |"))
    assert f"{ekf:.2f}" in avg_row and f"{wekf:.2f}" in avg_row
    paths = write_results(res, tmp_path, "tiny")
    doc = json.loads(paths["json"].read_text())
    assert doc["summary"]["prmse"]["ekf"]["Average"] == pytest.approx(ekf)
    rows = list(csv.DictReader(io.StringIO(paths["csv"].read_text())))
    assert sum(r["kind"] == "run" for r in rows) == 4 and sum(r["kind"] == "outage" for r in rows) == 8


def test_diverged_runs_are_counted_not_averaged() -> None:
    from app.eval_tables import summary
    from app.evaluate import EvalResult, OutageResult

    cfg = EvalConfig(variants=("ekf", "wekf"), seeds=2, outage_lengths=(10.0,))
    inf = float("inf")
    runs = [
        ScoredRun("ekf", "a", 0, 1.0, 2.0, 10.0, 20.0, 9),
        ScoredRun(
            "ekf",
            "a",
            1,
            1.0,
            4.0,
            20.0,
            20.0,
            9,
            outages=[OutageResult("ekf", "a", 1, 5.0, 10.0, 10.0, 0.5, 0.4, 5.0)],
        ),
        ScoredRun(
            "wekf",
            "a",
            0,
            10.0,
            1.0,
            5.0,
            20.0,
            9,
            outages=[OutageResult("wekf", "a", 0, 5.0, 10.0, 10.0, inf, inf, inf)],
        ),
        ScoredRun("wekf", "a", 1, 10.0, inf, inf, float("nan"), 3, diverged="boom"),
    ]
    res = EvalResult(cfg, runs, [], {"wekf": 10.0}, ("a",), ("v",))
    s = summary(res)
    assert s["prmse"]["ekf"]["a"] == pytest.approx(3.0) and s["prmse_std"]["ekf"]["a"] == pytest.approx(
        math.sqrt(2)
    )
    assert s["prmse"]["wekf"]["a"] == pytest.approx(1.0) and s["diverged"]["wekf"]["a"] == 1
    assert s["outage"]["ekf"]["10"]["mean_pct"] == pytest.approx(5.0)
    assert s["outage"]["wekf"]["10"]["n"] == 0 and s["outage"]["wekf"]["10"]["diverged"] == 1
    md = markdown_tables(res)
    assert "1.00 (1 diverged)" in md and "+66.7%" in md


def test_cli_evaluate_on_native_files(tiny_recs: tuple, tmp_path) -> None:
    from app.cli import main
    from app.export import verify_rrd
    from recordings import save

    test, val = tiny_recs
    save(test, tmp_path / "t.wekf")
    save(val, tmp_path / "v.wekf")
    out = tmp_path / "out"
    rc = main(
        [
            "-q",
            "evaluate",
            str(tmp_path / "t.wekf"),
            "--val",
            str(tmp_path / "v.wekf"),
            "--variants",
            "ekf",
            "--seeds",
            "1",
            "--outages",
            "5",
            "--outage-positions",
            "1",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert rc == 0
    doc = json.loads((out / "recordings.json").read_text())
    assert doc["test"] == ["tiny-test"] and 0.1 < doc["summary"]["prmse"]["ekf"]["Average"] < 3.0
    assert (out / "recordings_errors.png").stat().st_size > 10_000
    assert "Table I" in (out / "evaluation.md").read_text()
    assert "errors/ekf" in " ".join(verify_rrd(out / "recordings_errors.rrd").entities)
