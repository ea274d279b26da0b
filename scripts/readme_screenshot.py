"""Retake the README's screenshot: ``wekf serve`` on the bundled default recording in headless Chromium.

    nice -n 10 .venv/bin/python scripts/readme_screenshot.py [--out docs/screenshot.png] [--outage 60:80]

Serves the default recording (120 s, runs ``ekf`` and ``wekf``) exactly as ``wekf serve`` does
(:class:`app.serve.LiveServer`, the live blueprint, IMU plots at ~20 Hz, shedding on), opens the Rerun
web viewer in Debian's headless Chromium (1280x720, software WebGL), plays x1 once the viewer reports
the recording, switches a GNSS outage on and off (``--outage``, as the panel's outage button does), and
once the replay ends and the viewer holds everything, saves the page. The time panel is collapsed (no
latency readout). Prints the viewer's load time and how long it took to catch up after the end.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "benchmarks"))

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "screenshot.png")
    ap.add_argument("--outage", default="60:80", help="GNSS outage A:B [s of recording] ('' for none)")
    ap.add_argument("--runs", default=None, help="runs to replay (wekf serve's default)")
    ap.add_argument("--no-shed", action="store_true", help="ServeConfig(shed=False): every display-rate row")
    ap.add_argument("--load-timeout", type=float, default=240.0)
    args = ap.parse_args()
    from bench_rerun_live import viewer_holds, wait_caught_up
    from playwright.sync_api import sync_playwright

    from app.engine import EngineConfig
    from app.rerun_log import LayoutConfig, live_imu_decimation
    from app.serve import LiveServer, ServeConfig, free_port
    from app.sources import build_session, load_recording

    rec = load_recording(None, None)
    layout = LayoutConfig(imu_decimation=live_imu_decimation(rec))
    ns = argparse.Namespace(recording=None, runs=args.runs, imu=None, checkpoint=None, gnss_r_scale=1.0,
                            wminet_r_scale=1.0)
    session = build_session(ns, layout=layout, recording=rec)
    cfg = ServeConfig(grpc_port=free_port("127.0.0.1", 29876), web_port=free_port("127.0.0.1", 29090),
                      panel_port=free_port("127.0.0.1", 28080), playing=False, shed=not args.no_shed)
    outage = tuple(float(v) for v in args.outage.split(":")) if args.outage else None
    with LiveServer(session, cfg, engine_config=EngineConfig(layout=layout)) as srv, sync_playwright() as pw:
        engine = srv.engine
        assert engine is not None
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 720})
        t_open = time.time()
        page.goto(srv.web_url)
        while viewer_holds(page, engine.rr_stream.get_recording_id()) is None:
            if time.time() > t_open + args.load_timeout:
                print("the viewer did not report the recording in time")
                return 2
            page.wait_for_timeout(500)
        print(f"viewer loaded {time.time() - t_open:.1f} s after opening; playing {rec.name} x1")
        engine.play()
        state = "before"
        while not engine.status.finished:
            t = engine.status.t
            if outage is not None and state == "before" and t >= outage[0]:
                engine.set_outage(True)
                state = "in"
            elif outage is not None and state == "in" and t >= outage[1]:
                engine.set_outage(False)
                state = "after"
            page.wait_for_timeout(250)
        engine.barrier()
        waited = wait_caught_up(page, engine, 120.0)
        page.wait_for_timeout(4000)
        page.screenshot(path=str(args.out))
        print(f"{args.out}: t={engine.status.t:.1f} s, viewer caught up {waited:.1f} s after the end")
        browser.close()
        hist = list(engine.shedder.history) if engine.shedder is not None else []
        levels = [h[2] for h in hist]
        print(f"engine sends: {len(hist)}; shedding level 0/1/2/3: "
              + "/".join(str(levels.count(k)) for k in range(4)) + "; the last 20: "
              + "".join(str(v) for v in levels[-20:]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
