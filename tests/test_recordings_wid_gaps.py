"""IMU gaps stay gaps: the WID loader fills only short runs of missing samples, never a packet gap.

Synthetic streams check the cleaning rules and the gap-aware low-pass of the clock estimation; a copy of
a shared trial with 1.6 s of rows cut from the filter IMU's CSV while the car drives checks the whole
path: the gap is in the stream and in provenance, ``wekf info`` shows it, the clocks are unchanged and
the Tracker bridges it without getting lost.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from recordings.wid_align import gaussian_lowpass, lowpass_at
from recordings.wid_csv import DOT_STEP_US, MAX_FILL_SAMPLES, clean_dot_samples

GAP_S = 1.6
"""Length of the stretch cut from the filter IMU's CSV (the 1.58 s packet gap of issue 13)."""


def _stream(n: int, stf0: int = 1_000_000) -> tuple[np.ndarray, ...]:
    k = np.arange(n)
    stf = stf0 + DOT_STEP_US * k
    acc = np.stack([1.0 + 0.01 * k, np.full(n, -2.0), 9.0 + 0.001 * k], axis=-1)
    gyr = np.stack([np.full(n, 0.5), 0.25 * k, -100.0 + 0.5 * k], axis=-1)
    return k, stf, acc, gyr


@pytest.mark.parametrize("run", [1, MAX_FILL_SAMPLES, MAX_FILL_SAMPLES + 1, 190])
def test_only_short_runs_are_filled(run: int) -> None:
    n = 400
    k, stf, acc, gyr = _stream(n)
    drop = np.zeros(n, bool)
    drop[100:100 + run] = True
    c = clean_dot_samples(k[~drop], stf[~drop], acc[~drop], gyr[~drop])
    assert c.repairs["packets_missing"] == run
    if run <= MAX_FILL_SAMPLES:
        assert c.stf_us.shape[0] == n and c.gaps_us == []
        assert c.repairs["interpolated_samples"] == run and c.repairs["gap_samples"] == 0
        assert c.filled_us == [(int(stf[100]), int(stf[100 + run - 1]), run)]
        np.testing.assert_allclose(c.gyr_dps, gyr, atol=1e-9)  # linear signal: the fill is exact
    else:
        # no sample is invented: the stream is the kept rows, bit for bit, and its time stamps jump
        assert c.stf_us.shape[0] == n - run
        np.testing.assert_array_equal(c.stf_us, stf[~drop])
        np.testing.assert_array_equal(c.gyr_dps, gyr[~drop])
        np.testing.assert_array_equal(c.acc, acc[~drop])
        assert int(np.diff(c.stf_us).max()) == (run + 1) * DOT_STEP_US
        assert c.repairs["interpolated_samples"] == 0
        assert c.repairs["gaps"] == 1 and c.repairs["gap_samples"] == run
        assert c.gaps_us == [(int(stf[100]), int(stf[100 + run - 1]), run)]


def test_no_value_mixes_samples_across_a_gap() -> None:
    """An off-grid sample next to a gap is re-timed from its own side only."""
    n = 300
    k, stf, acc, gyr = _stream(n)
    stf = stf.copy()
    stf[150] += 600  # first sample after the gap arrives 0.6 ms late (off grid)
    gyr = gyr.copy()
    gyr[150:] += 1000.0  # a step across the gap: mixing would show as a value between the levels
    keep = np.ones(n, bool)
    keep[100:150] = False
    c = clean_dot_samples(k[keep], stf[keep], acc[keep], gyr[keep])
    i = int(np.searchsorted(c.stf_us, 1_000_000 + 150 * DOT_STEP_US))
    assert c.stf_us[i] == 1_000_000 + 150 * DOT_STEP_US
    assert c.gyr_dps[i, 2] > 900.0  # from samples 150, 151 only
    assert c.repairs["off_grid_rows"] == 1 and c.repairs["gap_samples"] == 50


def test_lowpass_at_bridges_gaps_for_estimation_only() -> None:
    fs = 120.0
    t = np.arange(6000) / fs
    x = np.sin(2 * np.pi * 0.3 * t) + 0.2 * np.random.default_rng(3).normal(size=t.size)
    ref = gaussian_lowpass(x, fs, 2.0)
    np.testing.assert_array_equal(lowpass_at(t, x, fs, 2.0), ref)  # uniform: the plain filter
    keep = np.ones(t.size, bool)
    keep[3000:3192] = False  # 1.6 s missing
    y = lowpass_at(t[keep], x[keep], fs, 2.0)
    assert y.shape == (int(keep.sum()),)
    far = np.abs(t[keep] - 25.8) > 1.5  # > 0.7 s from either gap edge: the kernel does not reach the gap
    np.testing.assert_allclose(y[far], ref[keep][far], atol=1e-9)
    # the plain filter over the gapped samples treats them as contiguous: wrong far from the edges too
    assert np.abs(gaussian_lowpass(x[keep], fs, 2.0) - ref[keep]).max() > 0.05


# ----------------------------------------------------------------------------- a real trial with a gap
def _drive_start(rec: object) -> float:
    """First truth time after which the car drives faster than 4 m/s for 5 s."""
    tr = rec.truth  # type: ignore[attr-defined]
    v = np.linalg.norm(tr.v_n[:, :2], axis=1)
    for t in tr.t:
        m = (tr.t >= t) & (tr.t < t + 5.0)
        if t > tr.t[0] + 10.0 and v[m].min() > 4.0:
            return float(t)
    raise AssertionError("no 5 s stretch above 4 m/s")


def _cut_rows(src: Path, dst: Path, t0_us: int, t1_us: int) -> int:
    """Copy a DOT csv without the rows whose SampleTimeFine lies in [t0_us, t1_us); returns rows cut."""
    lines = src.read_text().splitlines(keepends=True)
    out, cut = lines[:2], 0
    for line in lines[2:]:
        stf = int(line.split(",")[1])
        if t0_us <= stf < t1_us:
            cut += 1
            continue
        out.append(line)
    dst.write_text("".join(out))
    return cut


@pytest.fixture(scope="module")
def gap_trial(wid_root: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """trial08 intact and with GAP_S of IMU4.csv (RL, the filter IMU) cut while driving."""
    from recordings.wid import load_wid_trial

    src = wid_root / "trial08"
    intact = load_wid_trial(src)
    t_cut = _drive_start(intact) + 1.0  # RL is a group-B DOT: recording time = its SampleTimeFine
    dst = tmp_path_factory.mktemp("trial08_gap") / "trial08"
    dst.mkdir()
    for f in src.glob("*.csv"):
        if f.name != "IMU4.csv":
            shutil.copyfile(f, dst / f.name)
    cut = _cut_rows(src / "IMU4.csv", dst / "IMU4.csv", round(t_cut * 1e6), round((t_cut + GAP_S) * 1e6))
    return {"intact": intact, "gap": load_wid_trial(dst), "t_cut": t_cut, "cut": cut, "dir": dst}


@pytest.mark.wid
def test_cut_stretch_stays_a_gap_in_stream_and_provenance(gap_trial: dict) -> None:
    intact, rec, cut = gap_trial["intact"], gap_trial["gap"], gap_trial["cut"]
    assert cut == pytest.approx(GAP_S * 120, abs=1)
    s, s0 = rec.imus["RL"], intact.imus["RL"]
    assert len(s) == len(s0) - cut
    dt = np.diff(s.t)
    assert dt.max() == pytest.approx(GAP_S + 1 / 120, abs=0.01)
    gaps = rec.provenance.estimates["imu_gaps"]
    assert [g["stream"] for g in gaps] == ["RL"]
    assert gaps[0]["missing_samples"] == cut
    assert gaps[0]["t_start"] == pytest.approx(gap_trial["t_cut"], abs=0.01)
    assert gaps[0]["duration_s"] == pytest.approx(dt.max(), abs=1e-6)
    assert rec.provenance.repairs["IMU4.gap_samples"] == cut
    # every recorded sample is the intact one (no resampling around the gap)
    j = np.searchsorted(s0.t, s.t)
    np.testing.assert_allclose(s0.t[j], s.t, atol=1e-9)
    np.testing.assert_array_equal(s0.w_s[j], s.w_s)
    # the clock estimates do not notice the gap
    c0, c = intact.provenance.estimates["clock"], rec.provenance.estimates["clock"]
    assert c["group_offset_s"] == pytest.approx(c0["group_offset_s"], abs=1e-3)
    assert c["gnss_t0_s"] == pytest.approx(c0["gnss_t0_s"], abs=1e-3)


@pytest.mark.wid
def test_info_shows_the_gap(gap_trial: dict) -> None:
    from app.commands.info import format_text, summarize

    summ = summarize(gap_trial["gap"])
    rl = next(st for st in summ["streams"] if st["name"] == "imu/RL")
    assert rl["max_gap_s"] == pytest.approx(GAP_S + 1 / 120, abs=0.01)
    assert [g["stream"] for g in summ["imu_gaps"]] == ["RL"]
    text = format_text(summ)
    assert "imu gaps   1 " in text
    line = next(x for x in text.splitlines() if x.strip().startswith("imu/RL") and "missing" in x)
    assert f"for {rl['max_gap_s']:.3f} s ({gap_trial['cut']} samples missing)" in line
    assert "imu gaps   0 " in format_text(summarize(gap_trial["intact"]))


def _run(rec: object) -> tuple[float, list[str], object]:
    from app.evaluate import Case, EvalConfig, run_variant
    from filters.tracker import Tracker, TrackerConfig
    from recordings.gnss_model import GNSS_DEGRADED_WID
    from recordings.wid import degrade_gnss

    deg = degrade_gnss(rec, GNSS_DEGRADED_WID, 0)  # type: ignore[arg-type]
    trk = Tracker(deg, TrackerConfig(imu_id="RL", wheel_speed=True, nhc=True)).run()
    warn = [e.text for e in trk.events if e.level == "WARN"]
    res = run_variant(Case(deg, None, "RL"), "ekf-nhc", EvalConfig(variants=("ekf", "ekf-nhc"), seeds=1))
    return res.prmse, warn, trk


@pytest.fixture(scope="module")
def runs(gap_trial: dict) -> dict:
    """EKF + NHC + wheel speed (RL), GNSS degraded to 1.5 m seed 0: intact and gapped trial."""
    return {"intact": _run(gap_trial["intact"]), "gap": _run(gap_trial["gap"])}


def _lost(warn: list[str]) -> list[str]:
    return [w for w in warn if "lost" in w or "re-align" in w]


@pytest.mark.wid
@pytest.mark.slow
def test_tracker_bridges_the_gap_once(runs: dict) -> None:
    """The filter sees the gap (its own gap handling engages: one bridge of the recorded length)."""
    _, warn0, trk0 = runs["intact"]
    _, _, trk = runs["gap"]
    gap_events = [e.text for e in trk.events if e.text.startswith("IMU RL gap of")]
    assert len(gap_events) == 1 and f"gap of {GAP_S + 1 / 120:.2f} s" in gap_events[0], gap_events
    assert not [e for e in trk0.events if e.text.startswith("IMU RL gap of")]
    assert not _lost(warn0)


@pytest.mark.wid
@pytest.mark.slow
def test_tracker_is_not_lost_after_the_gap(runs: dict) -> None:
    prmse0, _, _ = runs["intact"]
    prmse, warn, _ = runs["gap"]
    assert not _lost(warn), _lost(warn)
    assert prmse <= 1.1 * prmse0, (prmse, prmse0)


@pytest.fixture(scope="module")
def seed_runs(gap_trial: dict) -> list[dict]:
    """Issue 13's reproduction over 20 GNSS seeds (sigma 1.5 m), on the trial cut to 60 s after the gap:
    per seed and recording (intact / gap) whether the run got lost, its heading alignment error over its
    sigma, and its PRMSE."""
    from app.evaluate import regnss
    from app.presets import PRESETS
    from filters.tracker import Tracker
    from recordings.conventions import wrap_angle
    from recordings.gnss_model import GNSS_DEGRADED_WID
    from recordings.ops import slice_time

    t1 = gap_trial["t_cut"] + GAP_S + 60.0
    recs = {k: slice_time(gap_trial[k], float(gap_trial[k].imus["RL"].t[0]), t1) for k in ("intact", "gap")}
    out = []
    for seed in range(20):
        row: dict = {"seed": seed}
        for name, rec0 in recs.items():
            rec = regnss(rec0, GNSS_DEGRADED_WID, seed)
            trk = Tracker(rec, PRESETS["ekf-nhc"].tracker_config("RL")).run()
            h, tr = trk.history, rec.truth
            k = int(np.searchsorted(h.t, trk.t_start))
            yaw_err = float(wrap_angle(h.yaw[k] - np.interp(h.t[k], tr.t, np.unwrap(tr.yaw))))
            t = np.arange(trk.t_estimates, float(tr.t[-1]), 0.1)
            e = [np.interp(t, h.t, h.p_n[:, a]) - np.interp(t, tr.t, tr.p_n[:, a]) for a in range(2)]
            row[name] = {"lost": _lost([e_.text for e_ in trk.events]),
                         "yaw_sigmas": abs(yaw_err) / float(np.sqrt(h.P_diag[k, 8])),
                         "prmse": float(np.sqrt(np.mean(e[0] ** 2 + e[1] ** 2)))}
        out.append(row)
    return out


@pytest.mark.wid
@pytest.mark.slow
def test_gap_while_driving_over_20_seeds(seed_runs: list[dict]) -> None:
    """Never lost and the heading alignment error within 3 sigma in 20 of 20 seeds, intact and gapped;
    the gap costs at most 10 % PRMSE on average over the seeds and at most 25 % on any seed."""
    for row in seed_runs:
        for name in ("intact", "gap"):
            assert not row[name]["lost"], (row["seed"], name)
            assert row[name]["yaw_sigmas"] <= 3.0, (row["seed"], name, row[name])
    ratios = np.array([r["gap"]["prmse"] / r["intact"]["prmse"] for r in seed_runs])
    assert ratios.max() <= 1.25, ratios
    assert ratios.mean() <= 1.10, ratios


@pytest.mark.wid
@pytest.mark.slow
def test_gap_costs_under_10_percent_on_every_seed(seed_runs: list[dict]) -> None:
    """The issue's own criterion: PRMSE within 10 % of the intact recording in 20 of 20 seeds. The gap is
    bridged with the other IMUs that keep reporting (filters.gap_bridge: RR and RL's off-axis DOT for the
    distance, the body DOT's gyro for the heading change); plain coasting cost up to 17 % (seed 9: 0.552 m
    vs 0.473 m intact, the heading after the gap off by up to 10 deg)."""
    for row in seed_runs:
        assert row["gap"]["prmse"] <= 1.1 * row["intact"]["prmse"], row
