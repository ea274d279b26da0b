"""Real browser: a click on "smooth so far" in headless Chromium smooths while the replay plays, and the
panel shows the readout (the button's callback itself is tested in test_app_engine_smooth.py)."""

from __future__ import annotations

import os

import pytest
from test_app_browser import CHROMIUM, _wait, browser  # noqa: F401 - the fixture
from test_app_fixtures import short_session

from app.engine_smooth import smoothing_specs
from app.serve import LiveServer, ServeConfig, free_port
from app.sources import Session

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"no headless Chromium at {CHROMIUM}"),
]


def test_clicking_smooth_so_far_shows_the_smoothed_readout(browser):  # noqa: F811
    s = short_session(20.0)
    session = Session(s.recording, smoothing_specs(s.specs), s.displacements, s.layout)
    cfg = ServeConfig(viewer="none", grpc_port=free_port("127.0.0.1", 19986),
                      panel_port=free_port("127.0.0.1", 18290), playing=True, speed=2.0)
    with LiveServer(session, cfg) as srv:
        page = browser.new_page(viewport={"width": 1200, "height": 900})
        page.goto(srv.panel.url)
        button = page.get_by_role("button", name="smooth so far")
        button.wait_for(timeout=60_000)
        assert _wait(lambda: srv.engine.status.t > srv.engine.t_start + 2.0, 30.0)
        button.click()
        assert _wait(lambda: srv.panel.smoother.progress.state == "done", 60.0)
        t_job = srv.panel.smoother.job.t
        assert _wait(lambda: srv.engine.status.t > t_job + 1.0 or srv.engine.status.finished, 30.0)
        page.get_by_text("smoothed up to").wait_for(timeout=20_000)
        assert set(srv.panel.scene._smoothed) == {"ekf", "wekf"}
        assert all(len(h.t) > 5 for h in srv.panel.smoother.job.smoothed.values())
        page.close()
