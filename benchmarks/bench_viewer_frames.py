"""Benchmark: what one frame of the Rerun web viewer costs with a given live blueprint (issue 17).

    nice -n 10 .venv/bin/python benchmarks/bench_viewer_frames.py [--variants live,live,...]
        [--measure 60] [--warmup 15] [--viewport 1280x720] [--capture PATH] [--duration 240]

Under software WebGL (headless Chromium, SwiftShader, no GPU) the wasm viewer spends seconds of main
thread per frame, and it ingests only ~10 ms per frame: its frame cost sets how much of the live
stream it takes in. This benchmark holds *what is drawn* fixed and varies only the blueprint:

1. Capture (once, or ``--capture`` an existing file): the messages ``wekf serve`` streams at shedding
   level 0 (``bench_replay``'s simulated recording, two wheel IMUs, runs ``ekf`` + ``wekf``, the live
   logger's decimation and 1 s sends), written by the live engine itself to an ``.rrd`` (no blueprint).
   The replay runs at x2 with sends every 0.5 s of wall time, i.e. one send per second of recording as
   at x1.
2. The capture is compacted (``rerun rrd optimize``), as the viewer's own store compacts what it
   ingests: ~50 messages instead of ~4,000, which the viewer would take minutes to ingest at ~10 ms
   per frame.
3. Per variant: a ``rerun --serve-web`` child serves the capture plus the variant's blueprint (an
   ``.rbl``: the live blueprint of :func:`app.rerun_blueprint.blueprint`, changed as the variant says;
   it follows the newest data, as ``wekf serve``'s does). One headless Chromium page (a persistent
   profile shared by all variants: the wasm compiles once) opens the viewer; once it holds the
   capture, a tiny scalar on an entity no view shows is logged into the recording every 0.2 s (each a
   microsecond later: the cursor stays at the capture's end, every trailing window full), so the viewer
   draws a frame per message as it does for a live stream. After ``--warmup`` seconds its main-thread
   tasks > 50 ms are recorded for ``--measure`` seconds (the instrument of ``bench_rerun_live.py``:
   one such task per frame), and the CPU time of Chromium's GPU process (SwiftShader) over the same
   window.

Prints one row per variant: long tasks' median / p95 duration, frames per 10 s, main-thread busy share,
GPU-process CPU seconds per frame, and the 1-minute load average before and after. Variants run in the
order given: repeat one (``live,no-grid,live``) to see the noise.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_rerun_live import CHROMIUM, CHROMIUM_ARGS, TASKS_JS, TASKS_READ_JS, pct  # noqa: E402


def capture(out: Path, duration: float) -> tuple[Any, tuple[str, ...]]:
    """Write what ``wekf serve`` streams at level 0 for ``duration`` s of recording to ``out``; the
    recording and the run names."""
    import argparse as ap

    import rerun as rr
    import torch

    torch.set_num_threads(1)
    from bench_replay import checkpoint, make_recording

    from app import serve
    from app.engine import EngineConfig
    from app.rerun_log import LayoutConfig, live_imu_decimation
    from app.serve import LiveServer, ServeConfig, free_port, rerun_binary
    from app.sources import build_session

    rec = make_recording(duration + 60.0)
    with tempfile.TemporaryDirectory() as d:
        ck, _ = checkpoint(Path(d))
        ns = ap.Namespace(recording=None, runs="ekf,wekf", imu=None, checkpoint=str(ck), gnss_r_scale=1.0,
                          wminet_r_scale=1.0, heading="truth")
        layout = LayoutConfig(imu_decimation=live_imu_decimation(rec))
        session = build_session(ns, layout=layout, recording=rec)
    runs = tuple(s.name for s in session.specs)
    if out.exists():
        return rec, runs
    raw = out.with_suffix(".raw.rrd")
    orig = serve.LiveServer._stream_for

    def to_file(self: Any, generation: int) -> Any:
        stream = orig(self, generation)
        stream.set_sinks(rr.FileSink(str(raw)))
        return stream

    speed = 2.0
    cfg = ServeConfig(grpc_port=free_port("127.0.0.1", 0), panel_port=free_port("127.0.0.1", 0),
                      viewer="none", playing=True, speed=speed, shed=False)
    with contextlib.ExitStack() as stack:
        stack.enter_context(_patched(serve.LiveServer, "_stream_for", to_file))
        stack.enter_context(_patched(rr.RecordingStream, "send_blueprint", lambda *a, **k: None))
        srv = stack.enter_context(LiveServer(session, cfg, engine_config=EngineConfig(
            layout=layout, live_log_s=1.0 / speed)))
        assert srv.engine is not None
        while srv.engine.status.t < duration:
            time.sleep(0.5)
        srv.engine.pause()
        srv.engine.barrier()
    # compacted as the viewer's own store compacts what it ingests (one message per entity and send
    # otherwise: ~4,000 messages, which the viewer would take minutes to ingest at ~10 ms per frame)
    subprocess.run([rerun_binary(), "rrd", "optimize", str(raw), "-o", str(out)], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    raw.unlink()
    print(f"capture {out}: {duration:.0f} s of recording, {out.stat().st_size / 1e6:.1f} MB")
    return rec, runs


@contextlib.contextmanager
def _patched(owner: Any, name: str, value: Any) -> Any:
    old = getattr(owner, name)
    setattr(owner, name, value)
    try:
        yield
    finally:
        setattr(owner, name, old)


def variants(rec: Any, runs: tuple[str, ...]) -> dict[str, Callable[[], Any]]:
    """Blueprint variants by name: the live blueprint of ``wekf serve`` (``live``) and changes of it. A
    view left out is replaced by an empty text view, so the others keep their size."""
    import rerun.blueprint as rrb

    from app.rerun_blueprint import blueprint
    from app.rerun_paths import TIMELINE

    def base(history: float = 60.0, imu_behind: bool = False) -> Any:
        """The live blueprint (``imu_behind``: as ``wekf serve`` sends it; else with the IMU plots on
        screen, the layout the edits below start from)."""
        return blueprint(rec, runs, live=True, live_history_s=history, live_imu_behind_events=imu_behind)

    def blank() -> Any:
        return rrb.TextDocumentView(origin="/nothing", name="(left out)")

    def parts(bp: Any) -> tuple[Any, list[Any]]:
        """The root's left view (top-down, or the world/map tabs) and the right column's views (lists,
        to edit in place)."""
        root = bp.root_container
        root.contents = list(root.contents)
        root.contents[1].contents = list(root.contents[1].contents)
        return root.contents[0], root.contents[1].contents

    def world_of(left: Any) -> Any:
        return left.contents[0] if isinstance(left, rrb.Tabs) else left

    def trailing(seconds: float) -> Any:
        return rrb.VisibleTimeRanges(timeline=TIMELINE,
                                     start=rrb.TimeRangeBoundary.cursor_relative(seconds=-seconds),
                                     end=rrb.TimeRangeBoundary.cursor_relative())

    def edit(fn: Callable[[Any], None], history: float = 60.0) -> Callable[[], Any]:
        def make() -> Any:
            bp = base(history, imu_behind=False)
            fn(bp)
            return bp
        return make

    def drop_left(bp: Any) -> None:
        parts(bp)
        bp.root_container.contents[0] = blank()

    def drop_plots(bp: Any) -> None:
        parts(bp)[1][0:2] = [blank(), blank()]

    def drop_imu(bp: Any) -> None:
        parts(bp)[1][2] = blank()

    def only_events(bp: Any) -> None:
        drop_left(bp)
        drop_plots(bp)
        drop_imu(bp)

    def prop(key: str, value: Any) -> Callable[[Any], None]:
        return lambda bp: world_of(parts(bp)[0]).properties.__setitem__(key, value)

    def world_window(seconds: float) -> Callable[[Any], None]:
        return prop("VisibleTimeRanges", trailing(seconds))

    def plain_3d(bp: Any) -> None:
        w = world_of(parts(bp)[0])
        w.properties["LineGrid3D"] = rrb.LineGrid3D(visible=False)
        w.properties["Background"] = rrb.Background(kind="SolidColor", color=[255, 255, 255])

    def imu_tab_behind(bp: Any) -> None:
        right = parts(bp)[1]
        imu = right[2]
        right[2:4] = [rrb.Tabs(rrb.TextLogView(origin="events", name="events"), *imu.contents,
                               name="events / IMUs")]

    return {
        "live": lambda: base(imu_behind=True),  # as wekf serve sends it
        "imu-on-screen": edit(lambda bp: None),  # before: the IMU plots a row of their own
        "no-world": edit(drop_left),
        "no-plots": edit(drop_plots),
        "no-imu": edit(drop_imu),
        "events-only": edit(only_events),
        "world-10s": edit(world_window(10.0)),
        "world-latest": edit(world_window(0.0)),
        "history-20s": edit(lambda bp: None, history=20.0),
        "no-grid": edit(prop("LineGrid3D", rrb.LineGrid3D(visible=False))),
        "solid-bg": edit(prop("Background", rrb.Background(kind="SolidColor", color=[255, 255, 255]))),
        "plain-3d": edit(plain_3d),
        "imu-behind-events": edit(imu_tab_behind),
    }


class Ticker:
    """Keeps a viewer in "follow" mode redrawing: a tiny scalar on an entity no view shows (``/tick``),
    logged into the captured recording every ``period_s``, each a microsecond later than the one
    before, so the time cursor (following the newest data) stays where the capture ends and every
    view's trailing window stays full, while each new message makes the viewer draw a frame, as a live
    stream does."""

    def __init__(self, grpc_url: str, rrd: Path, t0: float, period_s: float = 0.2) -> None:
        import threading

        import rerun as rr
        from rerun.chunk import RrdReader

        rid = next(iter(RrdReader(rrd).recordings())).recording_id
        self.stream = rr.RecordingStream("wekf", recording_id=rid)
        self.stream.connect_grpc(grpc_url)
        self.t0, self.period_s = t0, period_s
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self) -> None:
        import rerun as rr

        from app.rerun_paths import TIMELINE

        k = 0
        while not self.stop.wait(self.period_s):
            k += 1
            self.stream.set_time(TIMELINE, duration=self.t0 + 1e-6 * k)
            self.stream.log("tick", rr.Scalars(float(k)))

    def close(self) -> None:
        self.stop.set()
        self.thread.join()
        with contextlib.suppress(Exception):
            self.stream.flush(timeout_sec=2.0)
            self.stream.disconnect()


def holds_until(page: Any, t: float, timeout_s: float) -> bool:
    """Wait (at most ``timeout_s``) until the viewer in ``page`` holds a recording up to ``t`` s."""
    from bench_rerun_live import STATE_JS

    from app.live_backlog import decode_viewer_state

    t_end = time.time() + timeout_s
    while time.time() < t_end:
        with contextlib.suppress(Exception):
            raw = page.evaluate(STATE_JS)
            if raw and any(r.t_last is not None and r.t_last >= t for r in decode_viewer_state(bytes(raw))):
                return True
        page.wait_for_timeout(1000)
    return False


def chromium_cpu_s(profile: Path) -> tuple[float, float]:
    """CPU seconds (user + system) used so far by the renderer processes (the pages: the wasm viewer's
    main thread) and by the GPU process (SwiftShader) of the Chromium whose profile is ``profile``
    (other jobs on the machine may run their own Chromium). CPU time, unlike a frame's wall time, does
    not grow when other jobs take the cores."""
    tick = os.sysconf("SC_CLK_TCK")
    procs: dict[int, tuple[int, bytes, list[str]]] = {}
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            with contextlib.suppress(OSError):
                f = (p / "stat").read_text().rsplit(")", 1)[1].split()
                procs[int(p.name)] = (int(f[1]), (p / "cmdline").read_bytes(), f)
    browsers = {pid for pid, (_, cmd, _) in procs.items() if str(profile).encode() in cmd}

    def cpu(kind: bytes) -> float:
        return sum((int(f[11]) + int(f[12])) / tick for ppid, cmd, f in procs.values()
                   if ppid in browsers and b"--type=" + kind in cmd)

    return cpu(b"renderer"), cpu(b"gpu-process")


def measure(page: Any, seconds: float, profile: Path) -> dict[str, float]:
    t0, (r0, g0), l0 = time.time(), chromium_cpu_s(profile), os.getloadavg()[0]
    page.wait_for_timeout(1000 * seconds)
    t1, (r1, g1), l1 = time.time(), chromium_cpu_s(profile), os.getloadavg()[0]
    origin, tasks = page.evaluate(TASKS_READ_JS)
    sel = [(origin / 1e3 + a / 1e3, d / 1e3) for a, d in tasks if t0 <= origin / 1e3 + a / 1e3 <= t1]
    dur = [d for _, d in sel]
    n = max(1, len(sel))
    return {"n": len(sel), "median": statistics.median(dur) if dur else float("nan"),
            "p95": pct(dur, 0.95), "per10": 10 * len(sel) / (t1 - t0), "busy": sum(dur) / (t1 - t0),
            "renderer_per_frame": (r1 - r0) / n, "gpu_per_frame": (g1 - g0) / n,
            "gpu_share": (g1 - g0) / (t1 - t0), "load0": l0, "load1": l1}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", default="live,live",
                    help="comma-separated variant names, run in order; NAME@WxH: at that page size")
    ap.add_argument("--measure", type=float, default=60.0, help="seconds measured per variant (60)")
    ap.add_argument("--warmup", type=float, default=15.0, help="seconds after loading, not measured (15)")
    ap.add_argument("--viewport", default="1280x720", help="viewer page WxH in CSS px (1280x720)")
    ap.add_argument("--capture", type=Path, default=Path(tempfile.gettempdir()) / "wekf-frames-capture.rrd",
                    help="the capture .rrd (made if missing)")
    ap.add_argument("--duration", type=float, default=240.0, help="seconds of recording captured (240)")
    ap.add_argument("--screenshots", type=Path, default=None, help="save each variant's page here (dir)")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    from app.serve import free_port, rerun_binary, stop_process_group, wait_for_port

    try:
        width, height = (int(v) for v in args.viewport.lower().split("x"))
    except ValueError:
        print("--viewport must be WxH (pixels), e.g. 1280x720", file=sys.stderr)
        return 2
    rec, runs = capture(args.capture, args.duration)
    t_hi = args.duration - 1.0  # the viewer holds the capture (nearly) to its end
    table = variants(rec, runs)
    names = [v for v in args.variants.split(",") if v]
    unknown = [v for v in names if v.split("@", 1)[0] not in table
               or ("@" in v and not re.fullmatch(r"\d+x\d+", v.split("@", 1)[1].lower()))]
    if unknown:
        print(f"--variants: unknown {unknown}; known: {', '.join(table)} (NAME@WxH for a page size)",
              file=sys.stderr)
        return 2
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="wekf-frames-"))
    profile = tmp / "profile"
    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(str(profile), executable_path=CHROMIUM,
                                                        args=CHROMIUM_ARGS,
                                                        viewport={"width": width, "height": height})
        context.add_init_script(TASKS_JS)
        for name in names:
            rbl = tmp / f"{name.replace('@', '-')}.rbl"
            base, _, size = name.partition("@")
            table[base]().save("wekf", str(rbl))
            gport, wport = free_port("127.0.0.1", 0), free_port("127.0.0.1", 0)
            proc = subprocess.Popen([rerun_binary(), "--serve-web", "--bind", "127.0.0.1",
                                     "--port", str(gport), "--web-viewer-port", str(wport),
                                     "--server-memory-limit", "2GiB", str(args.capture), str(rbl)],
                                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL, start_new_session=True)
            try:
                if not (wait_for_port("127.0.0.1", gport, 30.0, proc)
                        and wait_for_port("127.0.0.1", wport, 30.0, proc)):
                    print(f"{name}: the rerun child did not start")
                    continue
                page = context.new_page()
                if size:
                    w, h = (int(v) for v in size.lower().split("x"))
                    page.set_viewport_size({"width": w, "height": h})
                url = f"http://127.0.0.1:{wport}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{gport}%2Fproxy"
                t_open = time.time()
                page.goto(url)
                if not holds_until(page, t_hi, 300.0):
                    print(f"{name}: the viewer did not hold t={t_hi:g} s within 300 s")
                    page.close()
                    continue
                loaded = time.time() - t_open
                ticker = Ticker(f"rerun+http://127.0.0.1:{gport}/proxy", args.capture, args.duration + 0.5)
                try:
                    page.wait_for_timeout(1000 * args.warmup)
                    row = measure(page, args.measure, profile)
                finally:
                    ticker.close()
                if args.screenshots is not None:
                    args.screenshots.mkdir(parents=True, exist_ok=True)
                    page.screenshot(path=str(args.screenshots / f"{len(rows):02d}-{name}.png"))
                page.close()
                rows.append((name, loaded, row))
                print(f"{name:<18} frames {row['n']:3d}: median {row['median']:.2f} s p95 "
                      f"{row['p95']:.2f} s, {row['per10']:.1f} per 10 s, main thread busy "
                      f"{100 * row['busy']:.0f} %; CPU per frame: pages {row['renderer_per_frame']:.2f} s, "
                      f"GPU process {row['gpu_per_frame']:.2f} s ({100 * row['gpu_share']:.0f} % of a "
                      f"core); "
                      f"load {row['load0']:.1f} -> {row['load1']:.1f}", flush=True)
            finally:
                stop_process_group(proc)
        context.close()
    shutil.rmtree(tmp, ignore_errors=True)
    return 0 if rows else 2


if __name__ == "__main__":
    raise SystemExit(main())
