"""Leave-one-trial-out folds never fit on their test trial; every filter-IMU choice is reported."""

from __future__ import annotations

import json
from dataclasses import replace
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

import app.evaluate as ev
import app.study as st
from app.evaluate import Case, EvalConfig, OutageResult, ScoredRun
from app.study import Fold, Study, fold_only, loto_folds, run_loto, study_json, study_markdown, study_summary

TRIALS = ("02", "04", "06", "08")
PRMSE = {("wid-02", "RL"): 1.0, ("wid-02", "RR"): 0.6, ("wid-04", "RL"): 0.8, ("wid-04", "RR"): 0.7,
         ("wid-06", "RL"): 3.0, ("wid-06", "RR"): 2.0, ("wid-08", "RL"): 0.5, ("wid-08", "RR"): 0.45}


def test_loto_folds_test_each_trial_once_and_never_fit_on_it() -> None:
    folds = loto_folds(TRIALS)
    assert [f.test for f in folds] == list(TRIALS)
    for f in folds:
        assert f.test not in (*f.train, *f.fit, *f.val)
        assert sorted(f.train) == sorted(set(TRIALS) - {f.test})
        assert len(f.val) == 1 and len(f.fit) == 2
    assert sorted(f.val[0] for f in folds) == sorted(TRIALS)  # each trial validates once
    with pytest.raises(ValueError, match="also a training"):
        Fold("02", ("02", "04"), ("04",), ("02",))
    with pytest.raises(ValueError, match=">= 3 distinct"):
        loto_folds(["02", "04"])
    with pytest.raises(ValueError, match="cannot be fitted on"):
        fold_only({n: object() for n in TRIALS}, ("04", "08"), folds[-1])  # type: ignore[arg-type]


def _fake_run(case: Case, variant: str, cfg: EvalConfig, *, seed: int = 0, r_scale: float = 1.0,
              outages: Any = (), keep_series: bool = False) -> ScoredRun:
    p = PRMSE[(case.name, case.imu_id)] * (0.5 if variant == "wekf" else 1.0) + 0.01 * seed
    if seed >= 1000:  # an R-sweep run (validation seeds): best at K = 10
        p += (np.log10(r_scale) - 1.0) ** 2
    outs = [OutageResult(variant, case.name, seed, t0, L, 100.0, 3.0, 2.0, 3.0) for t0, L in outages]
    return ScoredRun(variant, case.name, seed, r_scale, p, p, 100.0, 10, outages=outs, imu=case.imu_id,
                     no_estimate_s=0.5, nees_h=2.5, nis_dof={"gnss": 1.1}, lost=1, aligned=2)


@pytest.fixture
def loto(monkeypatch: pytest.MonkeyPatch) -> tuple[Study, dict[str, list]]:
    seen: dict[str, list] = {"train": [], "tune": []}
    trials = {n: SimpleNamespace(name=f"wid-{n}", truth=SimpleNamespace(t=np.array([0.0, 200.0])))
              for n in TRIALS}

    def tune(train: Any, imu: str, cfg: EvalConfig) -> dict:
        seen["tune"].append({r.name for r in train})
        return dict(cfg.tracker_options)

    monkeypatch.setattr(ev, "run_variant", _fake_run)
    monkeypatch.setattr(st, "fold_tracker_options", tune)
    monkeypatch.setattr(ev, "_filter_start", lambda case, cfg: 0.0)
    monkeypatch.setattr(ev, "regnss", lambda rec, model, seed: rec)

    def train_network(recs: list) -> str:
        seen["train"].append({r.name for r in recs})
        return "net"

    def make_case(rec: Any, model: Any, imu: str) -> Case:
        assert model == "net"
        return Case(rec, object(), imu)

    cfg = EvalConfig(variants=("ekf", "wekf"), seeds=2, outage_lengths=(30.0,), outage_positions=2,
                     r_scales=(1.0, 10.0, 100.0))
    parts = run_loto(trials, cfg, imus=("RL", "RR"), train_network=train_network,  # type: ignore[arg-type]
                     make_case=make_case, progress=False, title="t")
    return Study("LOTO", parts, apart=("wid-06",)), seen


def test_run_loto_fits_nothing_on_the_test_trial(loto: tuple[Study, dict[str, list]]) -> None:
    study, seen = loto
    got = [(p.fold.test, p.imu) for p in study.parts if p.fold]
    assert got == [(n, i) for n in TRIALS for i in ("RL", "RR")]
    assert len(seen["train"]) == 2 * len(TRIALS)  # validation + final network per fold, reused for both IMUs
    for k, part in enumerate(study.parts[::2]):
        test = f"wid-{part.fold.test}"  # type: ignore[union-attr]
        assert part.result.test_names == (test,)
        assert all(test not in names for names in seen["train"][2 * k: 2 * k + 2])
        assert seen["train"][2 * k + 1] == {f"wid-{n}" for n in part.fold.train}  # type: ignore[union-attr]
        assert test not in seen["tune"][2 * k] and len(seen["tune"][2 * k]) == 3
        val = set(part.result.val_names)  # R chosen on the fold's validation trial, never its test trial
        assert val == {f"wid-{n}" for n in part.fold.val} and test not in val  # type: ignore[union-attr]
        assert part.result.sweep and all(set(r.recordings) == val for r in part.result.sweep)


def test_study_tables_report_every_imu_and_the_spread(loto: tuple[Study, dict[str, list]]) -> None:
    study, _ = loto
    s = study_summary(study)
    assert s["imus"] == ["RL", "RR"] and s["main_trials"] == ["wid-02", "wid-04", "wid-08"]
    d = s["trials"]["wid-02"]["RR"]["ekf"]
    assert d["prmse"] == pytest.approx(0.605)  # mean over seeds 0, 1
    assert d["drift30_pct"] == pytest.approx(3.0) and d["lost"] == 1 and d["nees_h"] == 2.5
    assert d["nis_dof"] == {"gnss": pytest.approx(1.1)}
    assert s["trials"]["wid-02"]["RR"]["wekf"]["r_scale"] == 10.0
    assert s["trials"]["wid-02"]["RR"]["ekf"]["r_scale"] is None
    # mean over 02/04/08 only (06 apart): RL (1.0 + 0.8 + 0.5) / 3 + 0.005
    assert s["mean"]["RL"]["ekf"]["prmse"] == pytest.approx(2.3 / 3 + 0.005)
    assert s["mean"]["RL"]["ekf"]["prmse_max"] == pytest.approx(1.005)
    assert s["spread"]["ekf"]["wid-02"] == pytest.approx(0.4)
    assert s["spread"]["ekf"]["wid-06"] == pytest.approx(1.0)
    assert s["spread"]["ekf"]["mean"] == pytest.approx((0.4 + 0.1 + 0.05) / 3)
    md = study_markdown(study)
    assert "**Trial wid-06 (reported apart: not in the mean)**" in md
    assert "**Filter-IMU spread**" in md and "| EKF (GNSS only) | 0.40 | 0.10 | 1.00 | 0.05 | 0.18 |" in md
    assert "| EKF (GNSS only) | RR | 0.60 | 0.60 | 3.0 | 2.50 | gnss 1.10 | 1.0 | 2.0 | 0.5 | n/a |" in md
    doc = json.loads(study_json(study))
    assert doc["parts"][0]["fold"]["test"] == "02" and doc["parts"][0]["imu"] == "RL"
    assert doc["study"]["mean"]["RR"]["wekf"]["n_trials"] == 3


def test_fold_noise_fit_sees_the_training_recordings_only(monkeypatch: pytest.MonkeyPatch) -> None:
    import filters.tuning
    from filters.config import TrackerConfig

    seen: list[list[str]] = []

    def fake_fit(recs: list, base: TrackerConfig) -> Any:
        seen.append([r.name for r in recs])
        assert base.wheel_speed and base.nhc and base.imu_id == "RR"
        cfg = replace(base, wheel_speed_std=0.25, nhc_std=(0.3, 0.4))
        return SimpleNamespace(config=cfg, nees_inflation=4.0, nis_per_dof={"nees_h": [3.0, 2.0]})

    monkeypatch.setattr(filters.tuning, "fit_noise", fake_fit)
    train = [SimpleNamespace(name="wid-04"), SimpleNamespace(name="wid-06")]
    off = EvalConfig(tracker_options={"heading": "gnss"})
    assert st.fold_tracker_options(train, "RR", off) == {"heading": "gnss"} and not seen  # type: ignore[arg-type]
    opts = st.fold_tracker_options(train, "RR", replace(off, fit_noise=True))  # type: ignore[arg-type]
    assert seen == [["wid-04", "wid-06"]]
    assert opts["heading"] == "gnss" and opts["wheel_speed_std"] == 0.25 and opts["nhc_std"] == (0.3, 0.4)
