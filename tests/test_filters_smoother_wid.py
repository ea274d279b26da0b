"""The smoother through the heading alignment on a real WID car trial (needs the WID data: wid_root)."""

from __future__ import annotations

import numpy as np
import pytest

from filters.metrics import score_track
from filters.tracker import Tracker, TrackerConfig
from recordings.gnss_model import GNSS_DEGRADED_WID
from recordings.wid import degrade_gnss, load_wid_trial


@pytest.mark.slow
@pytest.mark.wid
def test_wid_smoothed_ekf_nhc_beats_filtered_over_the_whole_run(wid_root):
    """EKF + NHC + wheel speed, heading from GNSS, trial08 with degraded GNSS (seed 0): the smoothed
    PRMSE over the whole run, the aligning span included, is below the filtered one, and so is the
    smoothed RMS over the aligning span itself."""
    rec = degrade_gnss(load_wid_trial(wid_root / "trial08", include_radial=False), GNSS_DEGRADED_WID, seed=0)
    cfg = TrackerConfig(imu_id="RL", heading="gnss", wminet=False, gravity=9.7955, wheel_speed=True, nhc=True,
                        store_smoother=True)
    trk = Tracker(rec, cfg).run()
    h, hs = trk.history, trk.smoothed_history()
    tr = rec.truth
    f = score_track(h.t, h.p_n, tr.t, tr.p_n, trk.t_estimates)
    s = score_track(hs.t, hs.p_n, tr.t, tr.p_n, trk.t_estimates)
    t_al = trk.heading.t_aligned
    assert t_al is not None and t_al - trk.t_estimates > 5.0  # there is an aligning span
    span_f = score_track(h.t, h.p_n, tr.t, tr.p_n, trk.t_estimates, t_end=t_al)
    span_s = score_track(hs.t, hs.p_n, tr.t, tr.p_n, trk.t_estimates, t_end=t_al)
    assert np.isfinite(s.prmse) and s.prmse < f.prmse, (f.prmse, s.prmse)
    assert span_s.prmse < f.prmse and span_s.prmse < 0.8 * span_f.prmse, (span_f.prmse, span_s.prmse)
