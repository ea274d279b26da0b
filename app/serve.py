"""Live serving: the replay engine streams to a Rerun gRPC proxy + web viewer, steered by the viser panel.

Two ways to host the Rerun side (both offline: the web viewer ships inside rerun-sdk):

- ``viewer="child"`` (default): the ``rerun`` binary runs as a child process in its own process group,
  ``rerun --serve-web --bind HOST``: gRPC proxy *and* web viewer bound to ``HOST`` (127.0.0.1 by
  default). Shut down by signalling the whole process group; on Linux the child also gets SIGTERM from
  the kernel if this process dies without shutting down (SIGKILL, OOM killer: :func:`die_with_parent`).
- ``viewer="inprocess"``: a :class:`rerun.GrpcServerSink` bound to ``HOST`` plus
  :func:`rerun.serve_web_viewer`. Caveat: rerun-sdk 0.41's ``serve_web_viewer`` binds 0.0.0.0 (all
  interfaces) and cannot be told otherwise.

Every engine generation (start, restart, backward seek) is a fresh :class:`rerun.RecordingStream` with
its own recording id that connects to the proxy as a client and sends the default blueprint; the viewer
lists it as a new recording. Ctrl-C (or :meth:`LiveServer.close`) stops the panel, the engine, the
streams and the viewer children.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib.util
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from .engine import EngineConfig, ReplayEngine
from .live_backlog import BacklogMeter, Shedder
from .rerun_blueprint import blueprint
from .viewer_probe import ViewerProbe

log = logging.getLogger(__name__)


def free_port(host: str, preferred: int) -> int:
    """``preferred`` if it can be bound on ``host``, else a free port chosen by the OS; ``OSError``
    naming ``--host`` when nothing can be bound there (not an address of this machine)."""
    error: OSError | None = None
    for port in (preferred, 0):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((host, port))
            except OSError as exc:
                error = exc
                continue
            return int(s.getsockname()[1])
    raise OSError(f"--host {host}: cannot listen there ({getattr(error, 'strerror', None) or error})")


def wait_for_port(host: str, port: int, timeout: float, proc: subprocess.Popen[Any] | None = None) -> bool:
    """Poll until something listens on ``host:port`` (``False`` at the timeout, or at once when the
    process ``proc`` that should listen there has exited)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            return False
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.2)
            if s.connect_ex((host, port)) == 0:
                return True
        time.sleep(0.1)
    return False


def rerun_binary() -> str:
    """The Rerun viewer binary of this environment's rerun-sdk.

    The ``rerun`` command is a Python wrapper that starts the real binary (``rerun_cli/rerun``, or
    ``RERUN_CLI_PATH`` as the wrapper honours it) as its own child; the binary is started directly when
    it can be found, so that :func:`die_with_parent` applies to the process that holds the ports.
    Otherwise the ``rerun`` entry point next to the Python executable, else on PATH.
    """
    env = os.environ.get("RERUN_CLI_PATH")
    if env and Path(env).is_file():
        return env
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        real = Path(spec.origin).with_name("rerun")
        if real.is_file() and os.access(real, os.X_OK):
            return str(real)
    cand = Path(sys.executable).with_name("rerun")
    if cand.is_file():
        return str(cand)
    found = shutil.which("rerun")
    if found is None:
        raise FileNotFoundError("the 'rerun' command of rerun-sdk was not found")
    return found


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent() -> Callable[[], None] | None:
    """Linux: a ``preexec_fn`` that makes the child receive SIGTERM when this process dies.

    Covers what ``atexit`` and signal handlers cannot: SIGKILL, the OOM killer, a crash of the
    interpreter. Without it the viewer child (its own session, so a terminal's Ctrl-C does not reach
    it) would outlive ``wekf serve`` and keep the ports. The kernel sends the signal when the *thread*
    that started the child ends, so start children from a thread that outlives them (the main thread).
    ``None`` where ``prctl`` is not available.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()
    sig = int(signal.SIGTERM)

    def preexec() -> None:  # runs in the child between fork and exec: no imports, no locks
        prctl(_PR_SET_PDEATHSIG, sig, 0, 0, 0)
        if os.getppid() != parent:  # the parent died before prctl took effect
            os._exit(1)

    return preexec


def stop_process_group(proc: subprocess.Popen[Any], timeout: float = 5.0) -> None:
    """SIGTERM (then SIGKILL) the whole process group of ``proc``, which must lead its own session."""
    if proc.poll() is not None:
        return
    try:
        pgid = os.getpgid(proc.pid)
    except ProcessLookupError:
        return
    for sig in (signal.SIGTERM, signal.SIGKILL):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(pgid, sig)
        try:
            proc.wait(timeout=timeout)
            return
        except subprocess.TimeoutExpired:
            continue


@dataclass(frozen=True)
class ServeConfig:
    """Where and how to serve."""

    host: str = "127.0.0.1"
    grpc_port: int = 9876
    web_port: int = 9090
    panel_port: int = 8080
    viewer: Literal["child", "inprocess", "none"] = "child"
    native: bool = False  # also start the native viewer (needs a display)
    playing: bool = True
    # with playing: hold the replay paused until the first browser opens the control panel (the web
    # viewer takes tens of seconds to load on a slow machine; the start would be missed)
    wait_for_client: bool = False
    speed: float = 1.0
    # the gRPC proxy's buffer for viewers that connect late (the oldest messages are dropped beyond it;
    # the blueprint never, static rows only once the blueprint alone fills it): bounded, so a late viewer
    # ingests the recent window, not the whole session, before the live stream. Bytes here are messages
    # (~1.7 KiB each, chunk overhead): the blueprint and the static rows take ~200 kB, the rest holds ~50
    # data messages, the last few seconds unshed or ~20 s shed: what a software-rendered viewer, which
    # ingests a few messages per frame, takes in a few frames (512 KiB held ~200 and cost a late viewer
    # tens of seconds before its first live message; docs/rerun-layout.md "Live stream"). A file sink is
    # not bound.
    memory_limit: str = "256KiB"
    newest_first: bool = True  # a viewer that connects late gets the newest messages first
    shed: bool = True  # shed what the web viewer cannot keep up with (its backlog is measured either way)
    # seconds of history the live top-down view, map, error and NIS plots show (None: all; see
    # app.rerun_blueprint.blueprint: a software-rendered viewer slows down as drawn history accumulates)
    history_s: float | None = 60.0

    def __post_init__(self) -> None:
        if self.viewer not in ("child", "inprocess", "none"):
            raise ValueError(f"ServeConfig.viewer must be child, inprocess or none, got {self.viewer!r}")
        if not self.speed > 0:
            raise ValueError("ServeConfig.speed must be positive")
        if self.history_s is not None and not self.history_s > 0:
            raise ValueError(f"ServeConfig.history_s must be positive or None, got {self.history_s!r}")


class LiveServer:
    """Rerun proxy + web viewer + engine thread + viser panel, started together and closed together."""

    def __init__(self, session: Any, config: ServeConfig | None = None,
                 engine_config: EngineConfig | None = None) -> None:
        self.session = session
        self.config = config or ServeConfig()
        self.engine_config = engine_config
        self._children: list[subprocess.Popen[Any]] = []
        self._server_stream: Any = None
        self._streams: list[Any] = []
        self.engine: ReplayEngine | None = None
        self.panel: Any = None
        self.grpc_url = ""
        self.web_url = ""
        self.meter = BacklogMeter()
        self.probe: ViewerProbe | None = None
        self._first_lock = threading.Lock()
        self._waiting_for_client = True

    # -- rerun side
    def _start_rerun(self) -> None:
        import rerun as rr

        cfg = self.config
        host = cfg.host
        if cfg.viewer == "child":
            gport = free_port(host, cfg.grpc_port)
            wport = free_port(host, cfg.web_port)
            inner = free_port(host, 0)  # the child's own web server; the page is served by the probe
            cmd = [rerun_binary(), "--serve-web", "--bind", host, "--port", str(gport),
                   "--web-viewer-port", str(inner), "--server-memory-limit", cfg.memory_limit,
                   *(["--newest-first"] if cfg.newest_first else [])]
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL, start_new_session=True,
                                    preexec_fn=die_with_parent())
            self._children.append(proc)
            if not (wait_for_port(host, gport, 30.0, proc) and wait_for_port(host, inner, 30.0, proc)):
                why = "timed out" if proc.poll() is None else f"exited with code {proc.returncode}"
                raise OSError(f"the rerun viewer child ({why}) is not listening on {host}:{gport}/{inner}")
            self.grpc_url = f"rerun+http://{_shown(host)}:{gport}/proxy"
            self.probe = ViewerProbe(host, wport, f"http://{_shown(host)}:{inner}", self.meter)
            self.web_port = self.probe.port
        elif cfg.viewer == "inprocess":
            gport = free_port(host, cfg.grpc_port)
            wport = free_port("0.0.0.0", cfg.web_port)
            self._server_stream = rr.RecordingStream("wekf", recording_id="wekf-server")
            sink = rr.GrpcServerSink(bind_ip=host, port=gport, server_memory_limit=cfg.memory_limit,
                                     newest_first=cfg.newest_first)
            self._server_stream.set_sinks(sink)
            self.grpc_url = sink.uri
            rr.serve_web_viewer(web_port=wport, open_browser=False, connect_to=self.grpc_url)
            log.warning("the in-process Rerun web viewer listens on 0.0.0.0:%d (all interfaces)", wport)
            self.web_port = wport
        else:
            gport = free_port(host, cfg.grpc_port)
            self._server_stream = rr.RecordingStream("wekf", recording_id="wekf-server")
            sink = rr.GrpcServerSink(bind_ip=host, port=gport, server_memory_limit=cfg.memory_limit,
                                     newest_first=cfg.newest_first)
            self._server_stream.set_sinks(sink)
            self.grpc_url = sink.uri
            self.web_port = 0
        if self.web_port:
            self.web_url = (f"http://{_shown(host)}:{self.web_port}/?url="
                            f"{urllib.parse.quote(self.grpc_url, safe='')}")
        if cfg.native:
            if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
                log.warning("no display: not starting the native viewer (connect one with: rerun %s)",
                            self.grpc_url)
            else:
                self._children.append(subprocess.Popen([rerun_binary(), "--connect", self.grpc_url],
                                                       stdin=subprocess.DEVNULL, start_new_session=True,
                                                       preexec_fn=die_with_parent()))

    def _stream_for(self, generation: int) -> Any:
        """A fresh recording for each engine generation, connected to the proxy."""
        import rerun as rr

        recording = self.session.recording
        runs = tuple(s.name for s in self.session.specs)
        rr_stream = rr.RecordingStream("wekf",
                                       recording_id=f"wekf-{recording.name}-{os.getpid()}-{generation}")
        rr_stream.connect_grpc(self.grpc_url)
        if not self._streams:
            # once, as the active and the default blueprint: it is ~90 messages (~150 kB) that the proxy
            # keeps for late viewers whatever its memory limit, and it serves every later generation
            # (a blueprint belongs to the application id, not to one recording)
            extra: tuple[tuple[str, ...], tuple[str, ...]] = ((), ())
            if all(getattr(s.config, "store_smoother", False) for s in self.session.specs):
                from .smooth_log import smoothed_blueprint_paths  # the panel's "smooth so far" tracks

                extra = smoothed_blueprint_paths(runs)
            bp = blueprint(recording, runs, live=True, live_history_s=self.config.history_s,
                           extra_paths=extra)
            rr_stream.send_blueprint(bp, make_active=True, make_default=True)
        if self._streams:  # an older generation: flush and close it
            old = self._streams[-1]
            with contextlib.suppress(Exception):
                old.flush(timeout_sec=2.0)
                old.disconnect()
        self._streams.append(rr_stream)
        return rr_stream

    # -- lifecycle
    def start(self) -> LiveServer:
        import atexit

        from .panel import ControlPanel

        atexit.register(self.close)  # never orphan the viewer children, even on a crash
        free_port(self.config.host, self.config.panel_port)  # fails now if --host cannot be bound
        self._start_rerun()
        self.engine = self.session.engine(rerun_factory=self._stream_for, config=self.engine_config)
        if self.probe is not None:
            self.engine.shedder = Shedder(self.meter, self.engine.config.live_log_s, enabled=self.config.shed)
        self.engine.set_speed(self.config.speed)
        self.panel = ControlPanel(self.engine, host=self.config.host, port=self.config.panel_port,
                                  k_sigma=self.session.layout.k_sigma)
        waiting = self.config.playing and self.config.wait_for_client
        if waiting:
            self.panel.server.on_client_connect(self._first_client)
        self.engine.start(playing=self.config.playing and not waiting)
        return self

    def _first_client(self, _client: Any) -> None:
        """Play when the first panel client connects (``ServeConfig.wait_for_client``), once."""
        with self._first_lock:
            if self._waiting_for_client and self.engine is not None:
                self._waiting_for_client = False
                self.engine.play()
                log.info("control panel opened: playing")

    def close(self) -> None:
        """Stop everything (idempotent): panel, engine thread, streams, viewer children."""
        if self.panel is not None:
            with contextlib.suppress(Exception):
                self.panel.close()
            self.panel = None
        if self.engine is not None:
            self.engine.stop()
            self.engine = None
        for rr_stream in self._streams:
            with contextlib.suppress(Exception):
                rr_stream.flush(timeout_sec=2.0)
                rr_stream.disconnect()
        self._streams = []
        if self._server_stream is not None:
            with contextlib.suppress(Exception):
                self._server_stream.disconnect()
            self._server_stream = None
        if self.probe is not None:
            with contextlib.suppress(Exception):
                self.probe.close()
            self.probe = None
        for proc in self._children:
            stop_process_group(proc)
        self._children = []
        import atexit

        atexit.unregister(self.close)

    def __enter__(self) -> LiveServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def _shown(host: str) -> str:
    return "127.0.0.1" if host in ("0.0.0.0", "", "localhost") else host


def snapshot_proxy(grpc_url: str, out: Path, wait_s: float = 5.0, host: str = "127.0.0.1") -> Path:
    """Save what a viewer connecting to ``grpc_url`` now receives to the ``.rrd`` file ``out``.

    A ``rerun`` child connects as a late client (``--save``: no viewer, no display) for ``wait_s``
    seconds, then is stopped with SIGINT, which lets it finish the file. For tests and benchmarks: it
    shows how much of the session the proxy's memory limit keeps for a late viewer
    (``ServeConfig.memory_limit``)."""
    out = Path(out)
    out.unlink(missing_ok=True)
    cmd = [rerun_binary(), grpc_url, "--save", str(out), "--bind", host, "--port", str(free_port(host, 0))]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True, preexec_fn=die_with_parent())
    try:
        time.sleep(wait_s)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(os.getpgid(proc.pid), signal.SIGINT)
        try:
            proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            pass
    finally:
        stop_process_group(proc)
    return out
