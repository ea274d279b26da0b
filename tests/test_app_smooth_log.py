"""``wekf replay --smooth``: the .rrd read back holds each run's smoothed track, ellipses and error series
with the values of the API (:meth:`filters.tracker.Tracker.smoothed_history`)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_app_fixtures import short_default
from test_app_replay import _columns

from app.cli import main
from app.sources import default_imu, run_specs
from recordings import save

RUNS = ("ekf", "ekf-nhc")


@pytest.fixture(scope="module")
def smoothed_rrd(tmp_path_factory):
    d = tmp_path_factory.mktemp("smooth")
    rec = short_default(30.0)
    rec_path = d / "short.wekf"
    save(rec, rec_path)
    out = d / "s.rrd"
    code = main(["-q", "replay", str(rec_path), "--runs", ",".join(RUNS), "--rrd", str(out),
                 "--heading", "truth", "--smooth"])
    assert code == 0
    return rec, out


def test_smoothed_entities_hold_the_api_values(smoothed_rrd, capsys):
    from filters.tracker import Tracker

    rec, out = smoothed_rrd
    cols = _columns(out)
    imu = default_imu(rec, ("RL", "RR"))
    gt = rec.truth
    for spec in run_specs(list(RUNS), imu, heading="truth"):
        trk = Tracker(rec, dataclasses.replace(spec.config, store_smoother=True)).run()
        h, hs = trk.history, trk.smoothed_history()
        assert np.abs(hs.p_n[:, :2] - h.p_n[:, :2]).max() > 0.01  # smoothing changed the track
        _, strips = cols[f"/world/runs/{spec.name}/smoothed"]
        pieces = [np.asarray(s[0]) for s in strips]
        pts = np.concatenate([pieces[0]] + [p[1:] for p in pieces[1:]])
        np.testing.assert_allclose(pts[:, :2], hs.p_n[:, :2], rtol=1e-6, atol=1e-3)
        e = np.stack([np.interp(hs.t, gt.t, gt.p_n[:, i]) for i in range(2)], -1) - hs.p_n[:, :2]
        t_log, v_log = cols[f"/errors/{spec.name}/smoothed"]
        np.testing.assert_allclose(t_log, hs.t, atol=1e-9)
        np.testing.assert_allclose(np.concatenate(v_log), np.hypot(e[:, 0], e[:, 1]), rtol=1e-5, atol=1e-5)
        # the filtered error series is the plain filter's (recording is transparent)
        ef = np.stack([np.interp(h.t, gt.t, gt.p_n[:, i]) for i in range(2)], -1) - h.p_n[:, :2]
        np.testing.assert_allclose(np.concatenate(cols[f"/errors/{spec.name}"][1]),
                                   np.hypot(ef[:, 0], ef[:, 1]), rtol=1e-5, atol=1e-4)
        t_cov, ell = cols[f"/world/runs/{spec.name}/smoothed/cov"]
        assert 4.0 * 25 < len(t_cov) <= 5.0 * 31  # 5 Hz over the run
        assert f"/map/runs/{spec.name}/smoothed" in cols
    # the 3-sigma ellipse of the last epoch: its extent is 3 sigma of the smoothed covariance
    last = np.asarray(ell[-1][0])[:, :2]
    sig = np.sqrt(np.linalg.eigvalsh(hs.P_pp[-1, :2, :2])).max()
    assert np.isclose(np.linalg.norm(last - hs.p_n[-1, :2], axis=1).max(), 3.0 * sig, rtol=1e-3)
