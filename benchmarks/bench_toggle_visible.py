"""Benchmark: toggle-to-visible latency in serve mode (a click in the viser panel -> the Rerun web viewer).

    nice -n 5 .venv/bin/python benchmarks/bench_toggle_visible.py [--toggles 15] [--duration 400]
        [--viewport 1024x640] [--window 15] [--imu-decimation 1] [--tick-s 0.04] [--no-follow] [--figures]

What it does, as a user would:

1. A simulated recording (the ``bench_replay`` one: two wheel IMUs RL/RR at 120 Hz, 5 Hz GNSS) is served
   live by :class:`app.serve.LiveServer` (``rerun`` child process: gRPC proxy + offline web viewer on
   127.0.0.1, viser panel on 127.0.0.1), runs ``ekf`` and ``wekf``, playing at x1.
2. One headless Debian Chromium (never Playwright's own download) opens both pages: the Rerun web viewer
   at ``LiveServer.web_url`` and the viser panel. The benchmark waits until the wasm viewer has drawn
   the layout (and exits 2 if it never does). Unless ``--no-follow``, it then presses the viewer's
   "follow" button (time panel, second icon from the left): the default blueprint leaves the viewer
   *playing* at x1 from the start of the recording, so without it a new event would only appear once the
   viewer's own cursor gets there.
3. Frames of the viewer come from a CDP screencast (``Page.startScreencast``, lossless PNG): Chromium
   sends a frame whenever its compositor produced one, stamped with the frame's swap time
   (``metadata.timestamp``, seconds since the epoch). Each trial clicks the "WMINet updates (wekf)"
   checkbox in the panel; the engine appends ``[wekf] switch wminet: ...`` to the ``events`` text log,
   which the default blueprint shows bottom right. Only that view's table region is compared, against
   the last frame before the click; "visible" = swap time of the first later frame whose region differs
   (>= ``MIN_CHANGED_PX`` pixels by more than ``PIXEL_TOL`` in a channel, over >= ``MIN_CHANGED_ROWS``
   pixel rows) minus the wall time just before
   ``click()`` was called. The resolution is the viewer's own frame interval (reported; nothing is
   subtracted). A trial with no change within ``--window`` seconds counts as "not visible".
4. Null control: before every click the same region is watched for ``--window`` seconds without a click;
   a null window with a change counts as a false change (an ordinary redraw of the region, another
   event, or an earlier toggle arriving late in a lagging viewer), and the watch is repeated: a click is
   made only after a whole quiet window (at most ``QUIET_TRIES`` tries, else the toggle is skipped and
   counted). The rate says how often something else would be mistaken for the toggle. When the viewer
   lags by more than the window, a change seen after a click can be an *earlier* click's row arriving
   late: pixels cannot tell which; the script then prints a caveat (look at the row's time stamp in
   the figures).
5. Click -> applied: a thread polls the engine's published status every ~1 ms.

Prints median / p95 / max / n of click -> applied and click -> visible, the frame interval, the null
false-change rate and how many trials were visible at all. Exit 0 only when every trial's toggle became
visible; 1 if some did not or were skipped (censored trials are reported as such, not as numbers); 2 if
the viewer never rendered or no toggle became visible at all. ``--figures`` writes the frames just
before and after one toggle (region outlined) to ``docs/figures/toggle_visible_{before,after}.png`` if
each is < 300 kB.
"""

from __future__ import annotations

import argparse
import base64
import dataclasses
import io
import logging
import os
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                 "--disable-background-networking"]
CHECKBOX = "WMINet updates (wekf)"
PIXEL_TOL = 40  # a channel must move by more than this to count (PNG frames: identical content is identical)
QUIET_TRIES = 2  # null windows tried before a click (each with a change counts as a false change)
MIN_CHANGED_PX = 20  # a new text row changes hundreds of pixels; a few could be a cursor blink
MIN_CHANGED_ROWS = 4  # ... over ~10 pixel rows; the table's 1-px bottom rule comes and goes on its own
FIGURE_MAX_BYTES = 300_000


@dataclass
class Frame:
    """One screencast frame: compositor swap time, arrival time (both epoch s) and the watched region."""

    t_swap: float
    t_recv: float
    region: np.ndarray
    full: bytes | None = None  # the PNG, kept only for the figures


@dataclass
class Screencast:
    """Collects the viewer's frames via the DevTools protocol (frames arrive while Playwright is pumped).

    Frames are numbered from 0 for the whole run; only the newest ``KEEP`` are held (``frame(i)`` of an
    older one raises), and only the newest ``KEEP_PNG`` keep their PNG (for the figures).
    """

    cdp: Any
    clip: tuple[int, int, int, int]  # x0, y0, x1, y1 in CSS pixels (= device pixels, scale 1)
    keep_png: bool = False
    swaps: list[float] = field(default_factory=list)  # swap time of every frame, for the frame interval
    lags: list[float] = field(default_factory=list)  # arrival here minus swap time, every frame
    _frames: list[Frame] = field(default_factory=list)
    _base: int = 0

    KEEP = 600
    KEEP_PNG = 120

    def start(self) -> None:
        self.cdp.on("Page.screencastFrame", self._on_frame)
        self.cdp.send("Page.startScreencast", {"format": "png", "everyNthFrame": 1})

    def stop(self) -> None:
        self.cdp.send("Page.stopScreencast")

    @property
    def count(self) -> int:
        return self._base + len(self._frames)

    def frame(self, i: int) -> Frame:
        return self._frames[i - self._base]

    def last(self) -> Frame | None:
        return self._frames[-1] if self._frames else None

    def _on_frame(self, ev: dict[str, Any]) -> None:
        from PIL import Image

        t_recv = time.time()
        self.cdp.send("Page.screencastFrameAck", {"sessionId": ev["sessionId"]})
        png = base64.b64decode(ev["data"])
        img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
        x0, y0, x1, y1 = self.clip
        t_swap = float(ev["metadata"].get("timestamp", t_recv))
        self.swaps.append(t_swap)
        self.lags.append(t_recv - t_swap)
        self._frames.append(Frame(t_swap, t_recv, img[y0:y1, x0:x1].copy(), png if self.keep_png else None))
        if len(self._frames) > self.KEEP_PNG:
            self._frames[-self.KEEP_PNG - 1].full = None
        if len(self._frames) > self.KEEP:
            drop = len(self._frames) - self.KEEP
            del self._frames[:drop]
            self._base += drop


def changed(a: np.ndarray, b: np.ndarray) -> int:
    """Pixels that differ by more than PIXEL_TOL in some channel, 0 unless they span MIN_CHANGED_ROWS rows.

    Text (a new or shifted row of the table) changes many pixels over many pixel rows; a thin rule or a
    scroll indicator redrawn on its own changes one or two rows, which must not count as the toggle.
    """
    if a.shape != b.shape:
        return a.shape[0] * a.shape[1]
    m = np.abs(a.astype(np.int16) - b.astype(np.int16)).max(axis=-1) > PIXEL_TOL
    return int(m.sum()) if int(m.any(axis=1).sum()) >= MIN_CHANGED_ROWS else 0


def events_clip(width: int, height: int) -> tuple[int, int, int, int]:
    """The table body of the ``events`` view in the default blueprint (bottom of the right column).

    Layout of ``app.rerun_blueprint.blueprint`` with the blueprint/selection/time panels collapsed: a
    ~36 px top bar and a ~28 px time bar; the right column (2/5 of the width) holds four views of equal
    height, the events view last; its title bar and the table's header take ~40 px.
    """
    body = height - 64
    x0, x1 = int(0.6 * width) + 8, width - 8
    y0 = int(36 + 0.75 * body + 40)
    y1 = height - 32
    return x0, y0, x1, y1


def pump(page: Any, until: float, step_ms: int = 5) -> None:
    """Let Playwright dispatch events (screencast frames) until the wall time ``until`` (epoch s)."""
    while time.time() < until:
        page.wait_for_timeout(step_ms)


def first_change_after(sc: Screencast, t0: float, ref: Frame, deadline: float, page: Any) -> Frame | None:
    """The first frame swapped after ``t0`` whose region differs from ``ref``, waiting up to ``deadline``."""
    seen = max(sc.count - 5, 0)
    while True:
        for i in range(seen, sc.count):
            f = sc.frame(i)
            if f.t_swap > t0 and changed(f.region, ref.region) >= MIN_CHANGED_PX:
                return f
        seen = sc.count
        if time.time() >= deadline:
            return None
        page.wait_for_timeout(5)


def last_frame_before(sc: Screencast, t: float) -> Frame | None:
    for i in range(sc.count - 1, sc._base - 1, -1):
        if sc.frame(i).t_swap <= t:
            return sc.frame(i)
    return None


def stats_ms(v: list[float]) -> str:
    if not v:
        return "n=0"
    ms = sorted(x * 1e3 for x in v)
    p95 = ms[int(round(0.95 * (len(ms) - 1)))]
    return f"median {statistics.median(ms):.0f} ms, p95 {p95:.0f} ms, max {ms[-1]:.0f} ms (n={len(ms)})"


def save_figures(before: bytes, after: bytes, clip: tuple[int, int, int, int]) -> list[str]:
    """Both frames with the compared region outlined, as PNGs in docs/figures (only if each is small)."""
    from PIL import Image, ImageDraw

    out_dir = REPO / "docs" / "figures"
    notes = []
    for name, png in (("before", before), ("after", after)):
        img = Image.open(io.BytesIO(png)).convert("RGB")
        ImageDraw.Draw(img).rectangle(clip, outline=(220, 0, 220), width=2)
        buf = io.BytesIO()
        img.save(buf, format="PNG", optimize=True)
        path = out_dir / f"toggle_visible_{name}.png"
        if buf.tell() < FIGURE_MAX_BYTES:
            path.write_bytes(buf.getvalue())
            notes.append(f"{path.relative_to(REPO)} ({buf.tell() / 1e3:.0f} kB)")
        else:
            notes.append(f"{path.name} NOT written: {buf.tell() / 1e3:.0f} kB >= "
                         f"{FIGURE_MAX_BYTES / 1e3:.0f} kB")
    return notes


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--toggles", type=int, default=15, help="measured clicks, after one warm-up click (15)")
    ap.add_argument("--duration", type=float, default=900.0, help="recording length [s] (900; must outlast "
                    "the run at x1)")
    ap.add_argument("--viewport", default="1024x640", help="viewer page size WxH in CSS px (1024x640)")
    ap.add_argument("--window", type=float, default=15.0, help="null window and click timeout [s] (15)")
    ap.add_argument("--render-timeout", type=float, default=240.0, help="wait for the viewer to draw [s]")
    ap.add_argument("--no-follow", action="store_true", help="leave the viewer's time panel as the "
                    "blueprint starts it (playing from the start, not following the live data)")
    ap.add_argument("--imu-decimation", type=int, default=1, help="as `wekf serve --imu-decimation`: log "
                    "every k-th IMU sample (1: all, the default)")
    ap.add_argument("--tick-s", type=float, default=None, help="diagnostic, not a `wekf serve` option: the "
                    "engine's live tick (EngineConfig.tick_s, default 0.04 s); a longer tick sends fewer, "
                    "larger chunks to the viewer (commands are still applied at once)")
    ap.add_argument("--live-log-s", type=float, default=None, help="as `wekf serve --live-log-s`: seconds "
                    "between the engine's batched sends to the viewer (default: EngineConfig's)")
    ap.add_argument("--paused", action="store_true", help="diagnostic: pause the replay once the viewer has "
                    "drawn (and give it 20 s to catch up), so it receives nothing but the toggles' events "
                    "(measured: the idle web viewer did not redraw for them within 15 s, 0 of 5)")
    ap.add_argument("--figures", action="store_true", help="write docs/figures/toggle_visible_*.png")
    ap.add_argument("--last-frame", type=Path, default=None, help="save the viewer's last frame (PNG) here")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if not os.path.exists(CHROMIUM):
        print(f"no headless Chromium at {CHROMIUM} (apt-get install chromium): nothing measured")
        return 2
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        print("playwright is not installed: nothing measured")
        return 2
    import torch

    torch.set_num_threads(1)
    from bench_replay import checkpoint, make_recording

    from app.engine import EngineConfig
    from app.rerun_log import LayoutConfig
    from app.serve import LiveServer, ServeConfig, free_port
    from app.sources import build_session

    width, height = (int(v) for v in args.viewport.lower().split("x"))
    clip = events_clip(width, height)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        rec = make_recording(args.duration)
        ck, ck_note = checkpoint(Path(d))
        ns = argparse.Namespace(recording=None, runs="ekf,wekf", imu=None, checkpoint=str(ck),
                                gnss_r_scale=1.0, wminet_r_scale=1.0, heading="truth")
        session = build_session(ns, layout=LayoutConfig(imu_decimation=args.imu_decimation), recording=rec)
    print(f"recording {rec.name}: {rec.duration:.0f} s, IMUs {list(rec.imus)}; WMINet: {ck_note}; "
          f"setup {time.perf_counter() - t0:.1f} s")
    cfg = ServeConfig(grpc_port=free_port("127.0.0.1", 19876), web_port=free_port("127.0.0.1", 19090),
                      panel_port=free_port("127.0.0.1", 18080), playing=True, speed=1.0)
    applied: list[tuple[float, bool]] = []  # (epoch s, new value) whenever the engine's switch flips
    stop = threading.Event()

    ecfg = EngineConfig()
    if args.tick_s is not None:
        ecfg = dataclasses.replace(ecfg, tick_s=args.tick_s)
    if args.live_log_s is not None:
        ecfg = dataclasses.replace(ecfg, live_log_s=args.live_log_s)
    with LiveServer(session, cfg, engine_config=ecfg) as srv, sync_playwright() as pw:
        engine = srv.engine
        assert engine is not None

        def watch() -> None:
            last = engine.status.runs["wekf"].switches["wminet"]
            while not stop.is_set():
                v = engine.status.runs["wekf"].switches["wminet"]
                if v != last:
                    applied.append((time.time(), v))
                    last = v
                time.sleep(0.001)

        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        viewer = browser.new_page(viewport={"width": width, "height": height})
        t_open = time.time()
        viewer.goto(srv.web_url)
        sc = Screencast(viewer.context.new_cdp_session(viewer), clip, keep_png=args.figures)
        sc.start()
        # rendered = the layout is drawn (many colours) and the events table holds text
        rendered = False
        while time.time() < t_open + args.render_timeout:
            pump(viewer, time.time() + 0.5)
            last = sc.last()
            if last is not None and last.region.std() > 5.0:
                rendered = True
                break
        if not rendered:
            print(f"the Rerun web viewer drew nothing in its events view within {args.render_timeout:.0f} s "
                  f"({sc.count} frames): nothing measured")
            browser.close()
            return 2
        print(f"viewer drawn {time.time() - t_open:.1f} s after opening it "
              f"(engine at t={engine.status.t:.1f} s)")
        if args.paused:
            engine.pause()
            pump(viewer, time.time() + 20.0)
        if not args.no_follow:
            viewer.mouse.click(53, height - 15)  # time panel: "follow" (the second icon)
        panel = browser.new_page(viewport={"width": 900, "height": 900})
        panel.goto(srv.panel.url)
        box = panel.get_by_label(CHECKBOX)
        box.wait_for(timeout=60_000)
        pump(viewer, time.time() + 3.0)
        thread = threading.Thread(target=watch, name="bench-watch", daemon=True)
        thread.start()

        n_frames0 = len(sc.swaps)
        to_applied: list[float] = []
        to_visible: list[float] = []
        not_visible = 0
        null_windows = null_changes = skipped = 0
        pair: tuple[bytes, bytes] | None = None  # the PNGs of the first visible toggle
        for i in range(args.toggles + 1):
            # null control: watch the region without a click; click only after a whole quiet window (a
            # change in the window is counted, then the watch repeats, at most QUIET_TRIES times)
            quiet = False
            for _ in range(QUIET_TRIES):
                ref = last_frame_before(sc, time.time())
                while ref is None:
                    pump(viewer, time.time() + 0.5)
                    ref = last_frame_before(sc, time.time())
                t_ref = time.time()
                hit = first_change_after(sc, t_ref, ref, t_ref + args.window, viewer)
                if i:
                    null_windows += 1
                    null_changes += hit is not None
                if hit is None:
                    quiet = True
                    break
                pump(viewer, time.time() + 1.0)
            if not quiet:
                skipped += i > 0
                print(f"  toggle {i}: skipped, the events region changed in {QUIET_TRIES} windows of "
                      f"{args.window:.0f} s without a click", flush=True)
                continue
            # the click
            pump(viewer, time.time() + 0.2)
            n_applied = len(applied)
            t_click = time.time()
            ref = last_frame_before(sc, t_click)
            box.click()
            assert ref is not None
            vis = first_change_after(sc, t_click, ref, t_click + args.window, viewer)
            deadline = time.time() + 5.0
            while len(applied) <= n_applied and time.time() < deadline:
                time.sleep(0.001)
            if not i:  # the first click on a fresh page warms it up
                pump(viewer, time.time() + 1.0)
                continue
            if len(applied) > n_applied:
                to_applied.append(applied[n_applied][0] - t_click)
            if vis is None:
                not_visible += 1
                print(f"  toggle {i}: not visible within {args.window:.0f} s "
                      f"(engine t={engine.status.t:.1f} s)", flush=True)
            else:
                to_visible.append(vis.t_swap - t_click)
                print(f"  toggle {i}: applied {1e3 * to_applied[-1]:.0f} ms, visible "
                      f"{1e3 * (vis.t_swap - t_click):.0f} ms after the click "
                      f"({changed(vis.region, ref.region)} px changed; engine t={engine.status.t:.1f} s)",
                      flush=True)
                if pair is None and ref.full is not None and vis.full is not None:
                    pair = (ref.full, vis.full)
            pump(viewer, time.time() + 1.0)  # let the change settle before the next null window
        stop.set()
        thread.join()
        swaps = np.asarray(sc.swaps[n_frames0:])
        dts = np.diff(swaps)
        lag = sc.lags[n_frames0:]
        sc.stop()
        if args.last_frame is not None:
            pump(viewer, time.time() + 0.5)
            shot = viewer.context.new_cdp_session(viewer).send("Page.captureScreenshot", {"format": "png"})
            args.last_frame.write_bytes(base64.b64decode(shot["data"]))
        browser.close()

    print(f"\nviewer {width}x{height}, follow={'no' if args.no_follow else 'yes'}, IMU decimation "
          f"{args.imu_decimation}, {'paused, ' if args.paused else ''}engine tick {ecfg.tick_s:g} s, "
          f"live batches {ecfg.live_log_s:g} s, load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    if len(dts):
        print(f"viewer frame interval (= poll period of the screencast): median "
              f"{1e3 * np.median(dts):.0f} ms, p95 {1e3 * np.percentile(dts, 95):.0f} ms "
              f"({len(lag)} frames); frame swap -> received here: median {1e3 * np.median(lag):.0f} ms "
              "(not part of the latency)")
        # does the viewer get slower as the session goes on? median frame interval per 2 minutes
        minute = (swaps[1:] - swaps[0]) // 120.0
        bins = [f"{2 * int(m)}-{2 * int(m) + 2} min {1e3 * np.median(dts[minute == m]):.0f} ms"
                for m in np.unique(minute) if np.sum(minute == m) >= 5]
        print("  by session time: " + ", ".join(bins))
    print(f"click -> engine applied: {stats_ms(to_applied)}")
    print(f"click -> visible in the web viewer: {stats_ms(to_visible)}; not visible within "
          f"{args.window:.0f} s: {not_visible} of {args.toggles}")
    print(f"null control: {null_changes} of {null_windows} windows of {args.window:.0f} s without a click "
          f"had a change in the events region (an ordinary redraw, or an earlier toggle arriving late); "
          f"toggles skipped for want of a quiet window: {skipped}")
    if to_visible and not_visible:
        print("CAVEAT: some clicks were not visible within the window, so the viewer lags: a change seen "
              "after a click may be an earlier click's row arriving late (pixels cannot tell which); the "
              "'visible' figures above are then not a latency of that click (see the figures / events rows)")
    elif to_visible and null_changes:
        print("CAVEAT: some windows without a click had a change too (rate above): a change seen after a "
              "click is the click's row only that often less (see the figures / events rows)")
    if args.figures and pair is not None:
        for note in save_figures(pair[0], pair[1], clip):
            print(f"figure: {note}")
    if not to_visible:
        return 2
    return 0 if not_visible == 0 and skipped == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
