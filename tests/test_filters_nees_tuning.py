"""Stage 3 of the noise fit (filters.nees_tuning): the NHC's R inflated on training recordings with truth
until their horizontal NEES is consistent, and never for a filter that already is."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.evaluate import regnss
from app.presets import PRESETS
from filters.config import TrackerConfig
from filters.metrics import interp_positions
from filters.nees_tuning import choose_step, fit_nees_inflation, mean_nees_h
from filters.tracker import Tracker
from recordings.gnss_model import GNSS_DEGRADED_WID
from recordings.simulate import SimConfig, simulate
from recordings.wid import load_wid_trial


@pytest.fixture(scope="module")
def recs() -> list:
    """Three 60 s simulated robot drives: skid-steer slip gives the wheel centres lateral velocities in
    the turns, a persistent error the NHC's white R does not represent."""
    return [simulate(SimConfig(duration=60.0, seed=s, imu_ids=("RL",))) for s in (0, 1, 2)]


def _cfg(nhc_std: float) -> TrackerConfig:
    # without the zero-velocity update: at the drives' standstills it holds the filter, which makes the
    # 1x run less overconfident (median NEES_h 2.34) and these tests are about the NHC's R while driving
    return TrackerConfig(
        heading="truth", wminet=False, wheel_speed=True, nhc=True, nhc_std=(nhc_std, nhc_std), zupt=False
    )


@pytest.mark.slow
def test_an_overconfident_nhc_is_inflated_until_the_training_nees_is_consistent(recs: list) -> None:
    base = _cfg(0.002)
    fit = fit_nees_inflation(recs, base)
    assert fit.trace[0] > 2.5  # overconfident: the median of the runs' mean NEES_h (2 expected)
    assert fit.trace[-1] <= 2.2  # stopped at the first consistent factor
    assert all(x > 2.2 for x in fit.trace[:-1])  # every smaller factor was still overconfident
    assert fit.factor == 2.0 ** (len(fit.trace) - 1) and fit.factor >= 8.0
    assert fit.config.nhc_std[0] == pytest.approx(0.002 * math.sqrt(fit.factor))
    assert fit.config.nhc_std[1] == pytest.approx(0.002 * math.sqrt(fit.factor))
    assert fit.config.wheel_speed_std == base.wheel_speed_std  # only the kinds asked for
    assert mean_nees_h(recs[0], fit.config) < mean_nees_h(recs[0], base)


@pytest.mark.slow
def test_a_consistent_filter_keeps_its_r_and_bad_settings_are_refused(recs: list) -> None:
    base = _cfg(0.1)
    fit = fit_nees_inflation(recs, base)
    assert fit.factor == 1.0 and len(fit.trace) == 1 and fit.trace[0] <= 2.2
    assert fit.config == base
    both = fit_nees_inflation(recs[1:2], _cfg(0.002), kinds=("wheel_speed", "nhc"), max_steps=1)
    assert both.config.wheel_speed_std == pytest.approx(base.wheel_speed_std * math.sqrt(both.factor))
    with pytest.raises(ValueError, match="kinds"):
        fit_nees_inflation(recs, base, kinds=("gnss",))
    with pytest.raises(ValueError, match="max_steps"):
        fit_nees_inflation(recs, base, step=1.0)
    with pytest.raises(ValueError, match="truth"):
        fit_nees_inflation([], base)


@pytest.mark.slow
@pytest.mark.wid
def test_wid_nhc_fitted_on_other_trials_makes_trial02_rr_consistent(wid_root) -> None:
    """Leave-one-out in small: the NHC inflation fitted on trials 04 and 08 (their truth, degraded GNSS)
    carries over to trial 02 with filter IMU RR, the worst case of the declared noise (NEES_h 5.2 with the
    axle tilt in the NHC and the toe state, ~10 before)."""

    def rec(name: str, seed: int):
        return regnss(load_wid_trial(wid_root / name, gnss_model=None), GNSS_DEGRADED_WID, seed)

    base = PRESETS["ekf-nhc"].tracker_config("RR")
    fit = fit_nees_inflation([rec("trial04", 1), rec("trial08", 1)], base)
    # the target (2.2) reached, or the floor of the statistic (the method's fallback: since the heading
    # alignment's covariance is the fit's, session 7, the floor on 04/08 RR is ~2.4 at 16-64x)
    i = round(math.log2(fit.factor))
    assert fit.factor >= 4.0 and (fit.trace[-1] <= 2.2 or fit.trace[i] <= min(fit.trace) + 0.22), (
        fit.factor, fit.trace)
    test = rec("trial02", 0)
    before, after = mean_nees_h(test, base), mean_nees_h(test, fit.config)
    assert before > 4.0 and 1.0 <= after <= 4.0, (before, after)
    tr = test.truth
    assert tr is not None

    def late_rms(cfg: TrackerConfig) -> float:
        h = Tracker(test, cfg).run().history
        m = h.t > h.t[0] + 45.0
        e = h.p_n[m, :2] - interp_positions(tr.t, tr.p_n, h.t[m])[:, :2]
        return float(np.sqrt(np.nanmean(np.sum(e**2, axis=1))))

    assert late_rms(fit.config) < 0.85 * late_rms(base)


# the statistic per doubling of the NHC's R variance on the WID fold testing 08 (training 02 / 04 / 06,
# filter IMU RL), with and without the zero-velocity update (2026-12-17): nearly the same curve
WID_FOLD08_ZUPT = [8.622, 8.247, 7.679, 6.858, 5.849, 4.732, 3.811, 3.192, 2.803, 2.605, 2.532, 2.520, 2.505,
                   2.484, 2.446, 2.409, 2.383]
WID_FOLD08_NO_ZUPT = [8.609, 8.219, 7.630, 6.794, 5.769, 4.665, 3.796, 3.175, 2.786, 2.589, 2.519, 2.514,
                      2.521, 2.516, 2.507, 2.588, 3.269]


def test_the_choice_reads_the_floor_not_the_tail() -> None:
    """Two nearly equal curves give factors within 2x (the earlier "within 5 % of the lowest seen" rule
    gave 8192x and 512x); a curve whose first doublings buy little is not stopped early (a "knee" rule,
    tried in between, stopped fold 04's scan at 1x: 6.76 -> 6.66)."""
    assert choose_step(WID_FOLD08_ZUPT, 2.2, 0.1) == 10 and choose_step(WID_FOLD08_NO_ZUPT, 2.2, 0.1) == 9
    assert choose_step([6.76, 6.66, 6.4, 5.0, 3.0, 2.6, 2.55, 2.5], 2.2, 0.1) == 5
    assert choose_step([5.0, 3.0, 2.1], 2.2, 0.1) == 2  # the first consistent factor
    # fold 08 RR with the axle-tilt states: the target reached only by creeping in the tail (16384x)
    rr = [10.775, 10.201, 9.246, 7.869, 6.229, 4.667, 3.477, 2.738, 2.374, 2.276, 2.235, 2.220, 2.212, 2.204,
          2.196]
    assert choose_step(rr, 2.2, 0.1) == 8
    assert choose_step([3.0], 2.2, 0.1) == 0
