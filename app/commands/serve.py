"""wekf serve: replay live to the Rerun web viewer, steered from a viser control panel.

Starts a Rerun gRPC proxy and the bundled (offline) web viewer, the replay engine, and the viser panel,
then prints both URLs. By default everything binds to 127.0.0.1 (--host to change). Ctrl-C shuts all
of it down, including the viewer child processes.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from typing import Any

from app.commands.arguments import nonnegative_float, port, positive_float, speed
from app.commands.replay import add_common_arguments
from app.engine import EngineConfig
from app.serve import ServeConfig

log = logging.getLogger("wekf.serve")


def add_parser(subparsers: Any, name: str, help: str) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, help=help, description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common_arguments(p)
    p.add_argument("--host", default="127.0.0.1", help="bind address of the viewer and panel (127.0.0.1)")
    p.add_argument("--panel-port", type=port, default=8080, help="viser panel port (8080; moves if busy)")
    p.add_argument("--grpc-port", type=port, default=9876, help="Rerun gRPC proxy port (9876; moves if busy)")
    p.add_argument("--web-port", type=port, default=9090, help="Rerun web viewer port (9090; moves if busy)")
    p.add_argument("--viewer", choices=("child", "inprocess", "none"), default="child",
                   help="child: the rerun binary serves gRPC + web viewer on --host (default); inprocess: "
                        "SDK gRPC sink + serve_web_viewer (that one binds 0.0.0.0); none: gRPC only")
    p.add_argument("--native", action="store_true", help="also open the native viewer (needs a display)")
    p.add_argument("--speed", type=speed, default=1.0,
                   help="initial replay speed factor > 0, or 'max' (default 1)")
    start = p.add_mutually_exclusive_group()
    start.add_argument("--paused", action="store_true", help="start paused (press Play in the panel)")
    start.add_argument("--play-now", action="store_true",
                       help="play at once (default: wait paused until the control panel is opened, so a "
                            "slow-loading viewer does not miss the start)")
    p.add_argument("--history-s", type=nonnegative_float, default=ServeConfig.history_s, metavar="S",
                   help="seconds of history the top-down view, map, error and NIS plots show live "
                        "(default %(default)g; 0: everything since the start, which slows a software-"
                        "rendered viewer as the session goes on; the .rrd of wekf replay has it all)")
    p.add_argument("--live-log-s", type=positive_float, default=EngineConfig.live_log_s, metavar="S",
                   help="seconds between sends of new results to the viewer (default %(default)g; toggles "
                        "and other events go out at once). Lower is smoother with a fast (GPU) viewer; "
                        "raise it if the viewer's latency readout keeps growing (software rendering)")
    p.add_argument("--no-smooth", action="store_true",
                   help="do not record the RTS smoother's per-epoch store (no \"smooth so far\" button in "
                        "the panel; saves ~2 kB per epoch and run, and ~30 %% of the filter's CPU)")
    return p


def run(args: argparse.Namespace) -> int:
    from app.kernel_cache import announce_compile
    from app.rerun_log import LayoutConfig, live_imu_decimation
    from app.serve import LiveServer, free_port
    from app.sources import build_session, load_recording

    free_port(args.host, args.panel_port)  # an address that cannot be bound fails before any work

    announce_compile()
    recording = load_recording(args.recording, args.map)
    decimation = args.imu_decimation or live_imu_decimation(recording)
    session = build_session(args, layout=LayoutConfig(k_sigma=args.cov_k, imu_decimation=decimation),
                            recording=recording)
    if not args.no_smooth:  # the panel's "smooth so far" needs the store (its cost: docs/filter.md)
        from app.engine_smooth import smoothing_specs

        session.specs = smoothing_specs(session.specs)
    cfg = ServeConfig(host=args.host, grpc_port=args.grpc_port, web_port=args.web_port,
                      panel_port=args.panel_port, viewer=args.viewer, native=args.native,
                      playing=not args.paused, wait_for_client=not args.play_now, speed=args.speed,
                      history_s=None if args.history_s == 0 else args.history_s)
    stop = threading.Event()
    started = threading.Event()
    server = LiveServer(session, cfg, engine_config=EngineConfig(layout=session.layout,
                                                                 live_log_s=args.live_log_s))

    def on_signal(*_: object) -> None:
        stop.set()
        if not started.is_set():  # still starting (waiting for a port): abandon the start at once
            raise KeyboardInterrupt

    # SIGTERM (kill, a service manager) and SIGHUP (the terminal closed) shut down as Ctrl-C does
    prev = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        server.start()
        started.set()
        print(f"replaying {session.recording.name} ({session.recording.duration:.0f} s), runs "
              f"{', '.join(s.name for s in session.specs)}")
        if server.web_url:
            print(f"  Rerun web viewer: {server.web_url}")
            if cfg.viewer == "inprocess":
                print("    (note: the in-process web viewer listens on all interfaces, 0.0.0.0)")
        print(f"  Rerun gRPC:       {server.grpc_url}   (native viewer: rerun --connect {server.grpc_url})")
        print(f"  control panel:    {server.panel.url}")
        if args.paused:
            print("paused: press Play in the control panel")
        elif args.play_now:
            print("PLAYING NOW (--play-now): a viewer opened later misses the start")
        else:
            print("paused until the control panel is opened in a browser, then playing (--play-now: at once)")
        print("Ctrl-C to stop.", flush=True)
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        print("shutting down ...", flush=True)
        server.close()
        for sig, handler in prev.items():
            signal.signal(sig, handler)
    return 0
