"""Benchmark: does the Rerun web viewer keep up with ``wekf serve`` at x1 (issue 17)?

    nice -n 10 .venv/bin/python benchmarks/bench_rerun_live.py [--duration 600] [--late 60]
        [--toggle-every 30] [--no-load] [--no-shed] [--memory-limit 16MiB] [--late-context shared|new]
        [--screenshot PATH]

What it does:

1. A load generator (a Python busy loop, its own process, killed at the end) keeps one of the two cores
   busy, as in the issue.
2. A simulated recording (``bench_replay``'s: two wheel IMUs at 120 Hz, 5 Hz GNSS) is served by
   :class:`app.serve.LiveServer` as ``wekf serve`` does (``rerun`` child on 127.0.0.1 with the
   default server memory limit and ``--newest-first``, the viewer page through
   :mod:`app.viewer_probe`, IMU plots decimated to ~20 Hz, runs ``ekf`` and ``wekf``), paused.
3. One headless Debian Chromium (a persistent profile, as a user's browser) opens the viewer page; once
   the wasm viewer reports the recording
   (it takes tens of seconds to load here) the replay plays at x1 for ``--duration`` seconds.
4. Latency, from the viewer's own state (what ``app.viewer_probe`` reads, here read by the benchmark
   itself every 0.5 s through ``page.evaluate``: ``window._handle.viewer_state()``): the newest time the
   viewer holds on the ``time`` timeline; its latency is how long ago the engine sent the first data the
   viewer lacks (:meth:`app.live_backlog.BacklogMeter.latency_s`; 0 when it has everything sent). This is
   what the viewer has *ingested*, not what it has drawn: one frame later at most (the frame interval is
   ~1 s under software WebGL; ``bench_toggle_visible.py`` measures pixels).
5. Every ``--toggle-every`` seconds WMINet of ``wekf`` is switched (engine API, as the panel does); the
   toggle is "visible" once the viewer holds the toggle's event time (messages are ingested in order,
   so it then has the event row).
6. ``--late`` seconds into the replay a second page opens the viewer (a second tab of the same profile,
   sharing its HTTP cache and compiled wasm; ``--late-context new``: a fresh profile): when its wasm was
   fetched, when the viewer started (``window._handle``), when it first holds the recording ("loaded"),
   and when it is current (latency <= 5 s, and <= 2 s), each from opening and from loading; its latency
   every few seconds after loading; how much history it got;
   at the same moment a gRPC client (``app.serve.snapshot_proxy``) saves what a viewer connecting then
   receives from the proxy (bytes, messages, the oldest time).

Every page records its main-thread tasks longer than 50 ms (``PerformanceObserver``): under software
WebGL one per frame the viewer draws, so their duration and spacing are its frame cost and interval,
printed per phase (playing, while the late viewer loads, while it catches up, once it is current).

Prints the latency distribution (p50 / p95 / max), censored samples (no report of the current recording),
the toggles' visibility, the late viewer's numbers, the live sends (messages/s and arrow payload per
entity, counted at ``RerunLogger._send``) and the engine's shedding levels. Exit 0 when p95 <= 5 s,
every toggle visible within 15 s and the late viewer current within 10 s of its load (the line
"late viewer current (<= 5 s) within 10 s" also says whether within 10 s of opening); 1 otherwise; 2
when nothing could be measured.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
HANDLE_JS = "() => !!(window._handle && typeof window._handle.viewer_state === 'function')"
STATE_JS = """() => { const h = window._handle;
  if (!h || typeof h.viewer_state !== "function") return null;
  try { return Array.from(h.viewer_state()); } catch (e) { return null; } }"""
# every main-thread task longer than 50 ms of the page (the wasm viewer's frames under software WebGL),
# recorded from the page's start: their durations are the viewer's frame cost, their spacing its frame
# interval (a viewer that paints continuously runs one such task per frame)
TASKS_JS = """(() => { window.__wekfTasks = [];
  try { new PerformanceObserver(l => { for (const e of l.getEntries()) {
      if (window.__wekfTasks.length < 200000) window.__wekfTasks.push([e.startTime, e.duration]); } })
    .observe({type: "longtask", buffered: true}); } catch (e) {} })();"""
TASKS_READ_JS = "() => [performance.timeOrigin, window.__wekfTasks || []]"
TARGET_P95_S = 5.0
TOGGLE_VISIBLE_S = 15.0
LATE_CURRENT_S = 10.0


def viewer_holds(page: Any, recording_id: str) -> tuple[float | None, float | None, float | None] | None:
    """``(t_first, t_last, t_cursor)`` the viewer in ``page`` holds of ``recording_id`` (``None``: the
    viewer is not running yet or does not hold it)."""
    from app.live_backlog import decode_viewer_state

    try:
        raw = page.evaluate(STATE_JS)
    except Exception:  # noqa: BLE001 - a page that is still loading
        return None
    if not raw:
        return None
    for r in decode_viewer_state(bytes(raw)):
        if r.store_id.endswith(":" + recording_id):
            return r.t_first, r.t_last, r.t_cursor
    return None


def wait_caught_up(page: Any, engine: Any, timeout_s: float) -> float:
    """Wait (at most ``timeout_s``) until the viewer in ``page`` holds the engine's data up to its current
    time; the seconds waited."""
    t0 = time.time()
    while time.time() < t0 + timeout_s:
        held = viewer_holds(page, engine.rr_stream.get_recording_id())
        if held is not None and held[1] is not None and held[1] >= engine.status.t - 1e-6:
            break
        page.wait_for_timeout(1000)
    return time.time() - t0


def count_sends() -> dict[str, tuple[int, int]]:
    """Count the live logger's messages and arrow payload bytes per entity (wraps ``RerunLogger._send``)."""
    from app.rerun_log import RerunLogger

    counts: dict[str, tuple[int, int]] = {}
    orig = RerunLogger._send

    def send(self: Any, path: str, t: Any, columns: Any) -> None:
        n = 0
        for c in columns:
            with contextlib.suppress(Exception):
                n += c.as_arrow_array().nbytes
        m, b = counts.get(path, (0, 0))
        counts[path] = (m + 1, b + n)
        orig(self, path, t, columns)

    RerunLogger._send = send  # type: ignore[method-assign]
    return counts


def snapshot(grpc_url: str, out: Path, into: dict[str, Any]) -> None:
    """What a viewer connecting now receives (``app.serve.snapshot_proxy``), summarised into ``into``."""
    from rerun.chunk import RrdReader

    from app.serve import snapshot_proxy

    t0 = time.time()
    path = snapshot_proxy(grpc_url, out, wait_s=4.0)
    reader = RrdReader(path)
    data = static = 0
    lo = float("inf")
    for st in reader.recordings():
        for ch in reader.stream(store=st):
            if ch.is_static:
                static += 1
                continue
            data += 1
            with contextlib.suppress(Exception):
                lo = min(lo, min(c.total_seconds() for c in ch.to_record_batch().column("time").to_pylist()
                                 if c is not None))
    bp = sum(1 for b in reader.blueprints() for _ in reader.stream(store=b))
    into.update({"bytes": path.stat().st_size, "data messages": data, "static": static, "blueprint": bp,
                 "from t": round(lo, 1), "read in s": round(time.time() - t0, 1)})


def pct(v: list[float], q: float) -> float:
    s = sorted(v)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))] if s else float("nan")


def frame_stats(page: Any, t_from: float, t_to: float) -> str:
    """The page's long tasks (> 50 ms, :data:`TASKS_JS`) between wall times ``t_from`` and ``t_to``:
    count, median / p95 duration, median spacing, main-thread busy share."""
    try:
        origin, tasks = page.evaluate(TASKS_READ_JS)
    except Exception:  # noqa: BLE001 - page gone
        return "no task record"
    sel = [(origin / 1e3 + a / 1e3, d / 1e3) for a, d in tasks if t_from <= origin / 1e3 + a / 1e3 <= t_to]
    if len(sel) < 2:
        return f"{len(sel)} long tasks"
    dur = [d for _, d in sel]
    gaps = [b[0] - a[0] for a, b in zip(sel, sel[1:], strict=False)]
    busy = sum(dur) / max(1e-9, t_to - t_from)
    return (f"{len(sel)} long tasks ({len(sel) / (t_to - t_from):.2f}/s), duration median "
            f"{statistics.median(dur):.2f} s p95 {pct(dur, 0.95):.2f} s, spacing median "
            f"{statistics.median(gaps):.2f} s p95 {pct(gaps, 0.95):.2f} s, main thread busy "
            f"{100 * busy:.0f} %")


def main() -> int:  # noqa: C901 - one measurement script, top to bottom
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=600.0, help="seconds of x1 replay measured (600)")
    ap.add_argument("--late", type=float, default=60.0, help="open a second viewer this late [s] (60; 0: no)")
    ap.add_argument("--toggle-every", type=float, default=30.0, help="seconds between WMINet toggles (30)")
    ap.add_argument("--no-load", action="store_true", help="no load generator")
    ap.add_argument("--no-shed", action="store_true", help="diagnostic: ServeConfig(shed=False)")
    ap.add_argument("--memory-limit", default=None, help="the gRPC proxy's buffer (ServeConfig default)")
    ap.add_argument("--viewport", default="1280x720", help="viewer page WxH in CSS px (1280x720)")
    ap.add_argument("--load-timeout", type=float, default=240.0, help="wait for the viewer to load [s]")
    ap.add_argument("--late-context", choices=("shared", "new"), default="shared",
                    help="the late viewer: a second tab of the first one's browser profile (shared, a "
                         "persistent profile: HTTP cache and compiled wasm shared with the first tab) or a "
                         "fresh off-the-record profile in a second browser (new)")
    ap.add_argument("--screenshot", type=Path, default=None, help="save the viewer page (PNG) at the end")
    ap.add_argument("--settle", type=float, default=0.0,
                    help="diagnostic: seconds to wait, paused, after the viewer loaded, before playing")
    ap.add_argument("--dump", type=Path, default=None,
                    help="write the samples (latency, late viewer, engine sends) to this JSON file")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if not Path(CHROMIUM).exists():
        print(f"no headless Chromium at {CHROMIUM} (apt-get install chromium): nothing measured")
        return 2
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        print("playwright is not installed: nothing measured")
        return 2
    import dataclasses

    import torch

    torch.set_num_threads(1)
    from bench_replay import checkpoint, make_recording

    from app.engine import EngineConfig
    from app.rerun_log import LayoutConfig, live_imu_decimation
    from app.serve import LiveServer, ServeConfig, free_port
    from app.sources import build_session

    sent = count_sends()
    load = None if args.no_load else subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        with tempfile.TemporaryDirectory() as d:
            rec = make_recording(args.duration + 180.0)
            ck, ck_note = checkpoint(Path(d))
            ns = argparse.Namespace(recording=None, runs="ekf,wekf", imu=None, checkpoint=str(ck),
                                    gnss_r_scale=1.0, wminet_r_scale=1.0, heading="truth")
            layout = LayoutConfig(imu_decimation=live_imu_decimation(rec))
            session = build_session(ns, layout=layout, recording=rec)
        cfg = ServeConfig(grpc_port=free_port("127.0.0.1", 29876), web_port=free_port("127.0.0.1", 29090),
                          panel_port=free_port("127.0.0.1", 28080), playing=False, speed=1.0,
                          shed=not args.no_shed)
        if args.memory_limit:
            cfg = dataclasses.replace(cfg, memory_limit=args.memory_limit)
        print(f"recording {rec.name}: {rec.duration:.0f} s, IMUs {list(rec.imus)} (plots every "
              f"{layout.imu_decimation}th sample); WMINet: {ck_note}; load generator: "
              f"{'none' if load is None else 'one busy core'}; shedding {'off' if args.no_shed else 'on'}; "
              f"server memory limit {cfg.memory_limit}, newest first {cfg.newest_first}")
        width, height = (int(v) for v in args.viewport.lower().split("x"))
        with LiveServer(session, cfg, engine_config=EngineConfig(layout=layout)) as srv, \
                sync_playwright() as pw:
            engine = srv.engine
            assert engine is not None
            # a persistent profile, as a user's browser has (an off-the-record one keeps no compiled code)
            profile = tempfile.mkdtemp(prefix="wekf-chromium-")
            context = pw.chromium.launch_persistent_context(
                profile, executable_path=CHROMIUM, args=CHROMIUM_ARGS,
                viewport={"width": width, "height": height})
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS) \
                if args.late_context == "new" else None
            context.add_init_script(TASKS_JS)
            viewer = context.new_page()
            t_open = time.time()
            viewer.goto(srv.web_url)
            rid = engine.rr_stream.get_recording_id()
            while viewer_holds(viewer, rid) is None:
                if time.time() > t_open + args.load_timeout:
                    print(f"the viewer did not report the recording within {args.load_timeout:.0f} s")
                    context.close()
                    return 2
                viewer.wait_for_timeout(500)
            print(f"viewer loaded {time.time() - t_open:.1f} s after opening it; playing x1 for "
                  f"{args.duration:.0f} s")
            if args.settle > 0:
                viewer.wait_for_timeout(1000 * args.settle)
            engine.play()
            t_play = time.time()
            lat: list[float] = []  # main viewer's latency samples [s]
            lat_t: list[float] = []  # ... taken this long after play [s]
            censored = 0
            eval_s: list[float] = []  # how long one state read waited for the page's main thread [s]
            cursor_lag: list[float] = []  # newest time held minus the viewer's cursor [s of recording]
            toggles: list[tuple[float, float, float | None]] = []  # (wall, event t, visible after s)
            late_page = None
            late: dict[str, float] = {}
            # (s after the load, latency, t_first, t_last held)
            late_lat: list[tuple[float, float | None, Any, Any]] = []
            late_got: dict[str, Any] = {}  # what a gRPC client connecting with the late viewer receives
            d_snap = tempfile.mkdtemp(prefix="wekf-late-")
            t_sent0, n_sent0 = time.time(), dict(sent)
            next_toggle = t_play + args.toggle_every
            value = engine.status.runs["wekf"].switches["wminet"]
            while time.time() < t_play + args.duration:
                now = time.time()
                rid = engine.rr_stream.get_recording_id()
                w0 = time.perf_counter()
                held = viewer_holds(viewer, rid)
                eval_s.append(time.perf_counter() - w0)
                if held is None or held[1] is None:
                    censored += 1
                else:
                    v = srv.meter.latency_s(rid, held[1])
                    if v is None:
                        censored += 1
                    else:
                        lat.append(v)
                        lat_t.append(now - t_play)
                    if held[2] is not None:
                        cursor_lag.append(held[1] - held[2])
                    for i, (tw, te, vis) in enumerate(toggles):
                        if vis is None and held[1] >= te - 1e-6:
                            toggles[i] = (tw, te, now - tw)
                if now >= next_toggle:
                    value = not value
                    cmd = engine.set_switch("wekf", "wminet", value)
                    cmd.done.wait(5.0)
                    toggles.append((cmd.t_submit - time.perf_counter() + time.time(), engine.status.t, None))
                    next_toggle += args.toggle_every
                if args.late > 0 and late_page is None and now >= t_play + args.late:
                    if args.late_context == "shared":
                        late_page = context.new_page()
                    else:
                        assert browser is not None
                        late_ctx = browser.new_context(viewport={"width": width, "height": height})
                        late_ctx.add_init_script(TASKS_JS)
                        late_page = late_ctx.new_page()
                    late["open"] = time.time()

                    def finished(req: Any) -> None:
                        if req.url.split("?", 1)[0].endswith(".wasm"):
                            late.setdefault("wasm fetched", time.time())

                    late_page.on("requestfinished", finished)
                    late_page.goto(srv.web_url)
                    snap = threading.Thread(target=snapshot, args=(srv.grpc_url, Path(d_snap) / "late.rrd",
                                                                   late_got), daemon=True)
                    snap.start()
                if late_page is not None and "handle" not in late:
                    with contextlib.suppress(Exception):
                        if late_page.evaluate(HANDLE_JS):
                            late["handle"] = time.time()
                if late_page is not None and "current2" not in late:
                    lh = viewer_holds(late_page, rid)
                    if lh is not None and lh[1] is not None:
                        late.setdefault("loaded", time.time())
                        late.setdefault("t_first", lh[0] if lh[0] is not None else float("nan"))
                        late.setdefault("t_engine_at_load", engine.status.t)
                        lv = srv.meter.latency_s(rid, lh[1])
                        late_lat.append((time.time() - late["loaded"], lv, lh[0], lh[1]))
                        if lv is not None and lv <= TARGET_P95_S:
                            late.setdefault("current5", time.time())
                        if lv is not None and lv <= 2.0:
                            late["current2"] = time.time()
                viewer.wait_for_timeout(500)
            if args.screenshot is not None:  # paused, once the viewer holds everything (at most 90 s)
                engine.pause()
                engine.barrier()
                waited = wait_caught_up(viewer, engine, 90.0)
                viewer.wait_for_timeout(3000)
                viewer.screenshot(path=str(args.screenshot))
                print(f"screenshot {args.screenshot}: paused at t={engine.status.t:.1f} s, viewer caught up "
                      f"{waited:.1f} s after the pause")
            n_sent = {k: (m - n_sent0.get(k, (0, 0))[0], b - n_sent0.get(k, (0, 0))[1])
                      for k, (m, b) in sent.items()}
            wall_sent = time.time() - t_sent0
            t_end = time.time()
            print("viewer 1, frames while playing: " + frame_stats(viewer, t_play, t_end))
            if late_page is not None:
                t_l = late.get("loaded", t_end)
                t_c = late.get("current5", t_end)
                print("viewer 1, frames while viewer 2 loads: " + frame_stats(viewer, late["open"], t_l))
                print("viewer 2, frames while loading: " + frame_stats(late_page, late["open"], t_l))
                if t_c > t_l:
                    print("viewer 1, frames while viewer 2 catches up: " + frame_stats(viewer, t_l, t_c))
                    print("viewer 2, frames while catching up: " + frame_stats(late_page, t_l, t_c))
                print("viewer 2, frames once current: " + frame_stats(late_page, t_c, t_end))
            context.close()
            if browser is not None:
                browser.close()
            shutil.rmtree(profile, ignore_errors=True)
            shed_hist = list(engine.shedder.history) if engine.shedder is not None else []
    finally:
        if load is not None:
            load.kill()
            load.wait()
    if args.dump is not None:
        import json

        t0 = shed_hist[0][0] - 1e-9 if shed_hist else 0.0
        args.dump.write_text(json.dumps({
            "latency": list(zip(lat_t, lat, strict=True)), "late": late_lat,
            "late_steps": {k: v - late["open"] for k, v in late.items() if k != "open" and "open" in late
                           and isinstance(v, float) and v > 1e9},
            "sends": [(h[0] - t0, h[1], h[2], h[3] if len(h) > 3 else None) for h in shed_hist]}))
    if not lat:
        print("no latency sample: nothing measured")
        return 2
    print(f"latency (viewer's newest data vs the engine's sends), n={len(lat)} samples at 0.5 s: "
          f"median {statistics.median(lat):.2f} s, p95 {pct(lat, 0.95):.2f} s, max {max(lat):.2f} s; "
          f"censored (no report of the current recording) {censored}")
    q = max(1, len(lat) // 5)
    print("  per fifth of the run, p95: " + ", ".join(f"{pct(lat[i:i + q], 0.95):.2f}"
                                                     for i in range(0, len(lat), q)))
    print(f"one state read of the viewer page (waits for its main thread, i.e. the wasm frame in progress): "
          f"median {statistics.median(eval_s):.2f} s, p95 {pct(eval_s, 0.95):.2f} s, max {max(eval_s):.2f} s")
    if cursor_lag:
        print(f"viewer cursor behind its newest data: median {statistics.median(cursor_lag):.2f} s, "
              f"p95 {pct(cursor_lag, 0.95):.2f} s of recording time")
    vis = [v for _, _, v in toggles if v is not None]
    n_ok = sum(v <= TOGGLE_VISIBLE_S for v in vis)
    print(f"toggles: {len(toggles)}, held by the viewer: {len(vis)}, within {TOGGLE_VISIBLE_S:.0f} s: {n_ok}"
          + (f"; after median {statistics.median(vis):.2f} s, max {max(vis):.2f} s" if vis else ""))
    late_ok = True
    if args.late > 0:
        if "loaded" in late:
            load_s = late["loaded"] - late["open"]
            c5 = late.get("current5")
            c2 = late.get("current2")
            loaded = late["loaded"]

            def after(c: float | None) -> str:
                return ("never" if c is None else
                        f"{c - late['open']:.1f} s after opening = {c - loaded:.1f} s after loading")

            steps = ", ".join(f"{k} {late[k] - late['open']:.1f} s" for k in ("wasm fetched", "handle")
                              if k in late)
            print(f"late viewer (opened {args.late:.0f} s in, {args.late_context} browser profile): {steps}, "
                  f"loaded (holds the recording) {load_s:.1f} s after opening; current "
                  f"(<= 5 s) {after(c5)}; (<= 2 s) {after(c2)}; history it got: from "
                  f"t={late['t_first']:.1f} s (engine at t={late['t_engine_at_load']:.1f} s)")
            print("  late viewer after loading (s after load: latency s, held t_first..t_last): " + "; ".join(
                f"{a:.0f}: {'-' if v is None else f'{v:.1f}'} ({lo if lo is None else round(lo, 1)}.."
                f"{hi if hi is None else round(hi, 1)})" for a, v, lo, hi in late_lat[::4]))
            late_ok = c5 is not None and c5 - late["loaded"] <= LATE_CURRENT_S
            late_open_ok = c5 is not None and c5 - late["open"] <= LATE_CURRENT_S
            print(f"  late viewer current (<= 5 s) within {LATE_CURRENT_S:.0f} s: of loading "
                  f"{'yes' if late_ok else 'NO'}, of opening {'yes' if late_open_ok else 'NO'}")
        else:
            print("late viewer: never reported the recording")
            late_ok = False
    msgs = sum(m for m, _ in n_sent.values())
    print(f"live sends over the replay: {msgs / wall_sent:.1f} messages/s, "
          f"{sum(b for _, b in n_sent.values()) / wall_sent / 1024:.1f} KiB/s of arrow payload, "
          f"{len(n_sent)} entities; per entity (messages/s, B/s of arrow payload):")
    for k, (m, b) in sorted(n_sent.items(), key=lambda kv: (-kv[1][0], -kv[1][1])):
        print(f"    {k:<34} {m / wall_sent:6.2f} msg/s {b / wall_sent:9.0f} B/s")
    if late_got:
        print("a gRPC client connecting with the late viewer received: " + ", ".join(
            f"{k} {v}" for k, v in late_got.items()))
    if shed_hist:
        levels = [h[2] for h in shed_hist]
        measured = sum(h[1] is not None for h in shed_hist)
        frames = [h[3] for h in shed_hist if len(h) > 3 and h[3] > 0]
        backlogs = [h[1] for h in shed_hist if h[1] is not None]
        print(f"engine sends: {len(shed_hist)} ({measured} with a viewer report); shedding level 0/1/2/3: "
              + "/".join(str(levels.count(k)) for k in range(4))
              + (f"; ingest backlog at the sends median {statistics.median(backlogs):.1f} s, p95 "
                 f"{pct(backlogs, 0.95):.1f} s" if backlogs else "")
              + (f"; frame interval from the viewers' report spacing median {statistics.median(frames):.1f} s"
                 if frames else ""))
    ok = pct(lat, 0.95) <= TARGET_P95_S and n_ok == len(toggles) and late_ok
    print("targets (p95 <= 5 s, every toggle visible within 15 s, late viewer current within 10 s): "
          + ("met" if ok else "NOT met"))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
