"""Real browser tests: headless Debian Chromium (never Playwright's own download) drives the panel and
renders the Rerun web viewer."""

from __future__ import annotations

import io
import os
import time

import numpy as np
import pytest
from test_app_fixtures import short_session

from app.rerun_paths import RUN_PALETTE
from app.serve import LiveServer, ServeConfig, free_port

CHROMIUM = "/usr/bin/chromium"

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"headless Chromium not found at {CHROMIUM} "
                       "(apt-get install chromium; .ci/run does it)"),
]


@pytest.fixture(scope="module")
def browser():
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"])
        yield b
        b.close()


def _wait(cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_clicking_the_wminet_checkbox_switches_the_engine(browser):
    session = short_session(20.0)
    cfg = ServeConfig(viewer="none", grpc_port=free_port("127.0.0.1", 19976),
                      panel_port=free_port("127.0.0.1", 18280), playing=True, speed=2.0)
    with LiveServer(session, cfg) as srv:
        page = browser.new_page(viewport={"width": 1200, "height": 900})
        page.goto(srv.panel.url)
        box = page.get_by_label("WMINet updates (wekf)")
        box.wait_for(timeout=60_000)
        assert box.is_checked()
        box.click()
        assert _wait(lambda: srv.engine.status.runs["wekf"].switches["wminet"] is False, 20.0)
        t_off = srv.engine.status.t
        assert not box.is_checked()
        # the engine keeps playing: the wekf run's following updates are GNSS only
        assert _wait(lambda: srv.engine.status.t > t_off + 2.0, 30.0)
        srv.engine.pause()
        srv.engine.barrier()
        res = srv.engine.results()["wekf"]
        assert {u.kind for u in res.updates if u.t > t_off + 1e-9} == {"gnss"}
        assert any("switch wminet: True -> False" in text for _, text, _ in res.events)
        page.close()


def test_rerun_web_viewer_shows_the_replay(browser, tmp_path):
    from PIL import Image

    session = short_session(20.0)
    cfg = ServeConfig(viewer="child", grpc_port=free_port("127.0.0.1", 19986),
                      web_port=free_port("127.0.0.1", 19190), panel_port=free_port("127.0.0.1", 18290),
                      playing=True, speed=float("inf"))
    with LiveServer(session, cfg) as srv:
        assert _wait(lambda: srv.engine.status.finished, 60.0)
        page = browser.new_page(viewport={"width": 1000, "height": 640})
        page.goto(srv.web_url)
        page.wait_for_timeout(10_000)  # the 43 MB wasm viewer compiles under software rendering
        png = page.screenshot(timeout=240_000)
        (tmp_path / "viewer.png").write_bytes(png)
        page.close()
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    # not blank: many distinct colours, and the runs' own plot colours are drawn somewhere
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 200
    for color in RUN_PALETTE[:2]:
        near = np.abs(img - np.array(color)).max(axis=-1) <= 40
        assert near.sum() > 50, f"no pixels of run colour {color}"
