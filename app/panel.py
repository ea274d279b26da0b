"""The viser control panel: a live top-down view beside the controls, readouts on top.

Layout: viser's 3D scene is the top-down view (:mod:`app.panel_scene`: truth, every run's track,
GNSS and WMINet fixes, covariance ellipses, drawn live); the fixed column beside it starts with the
readouts (time, PRMSE, update and gated counts, always in sight), then transport, GNSS outage, and
per run the switches that run has (no WMINet controls for a GNSS-only run) with R multiples, and (when
the runs record the smoother store) "smooth so far" with its progress (:mod:`app.engine_smooth`).

The panel never touches filter state: every control turns into a :class:`app.engine.Command` on the
engine's queue (viser runs browser callbacks on a pool of threads, concurrently). A small refresh
thread copies the engine's immutable :class:`~app.engine.EngineStatus` into the readouts and the time
slider. Binds to 127.0.0.1 unless told otherwise; viser silently moves to the next port when the
requested one is busy, so the real port is read back with ``server.get_port()``.
"""

from __future__ import annotations

import logging
import math
import threading
from typing import Any

from .engine import EngineStatus, ReplayEngine
from .engine_switches import choice_switches, live_switches

log = logging.getLogger(__name__)

SPEEDS: dict[str, float] = {"x0.5": 0.5, "x1": 1.0, "x2": 2.0, "x5": 5.0, "x10": 10.0, "x50": 50.0,
                            "as fast as possible": math.inf}
#: How the panel names a measurement kind (an update switch of :func:`app.engine_switches.live_switches`).
KIND_LABELS: dict[str, str] = {"gnss": "GNSS", "wminet": "WMINet"}
PANEL_WIDTH_PX = 420
"""Width of the control column docked at the right of the top-down view."""
#: The R inflation multiples a run's measurement covariance can be scaled by (a dropdown shows them).
R_MULTIPLES: tuple[float, ...] = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)


def multiple_label(k: float) -> str:
    return f"{k:g}x"


def run_measurements(config: Any) -> tuple[str, ...]:
    """The live-switchable measurement kinds a run's TrackerConfig uses (``gnss``, ``wminet``)."""
    return tuple(k for k in live_switches()[0] if bool(getattr(config, k, False)))
#: How the panel names a choice switch (:func:`app.engine_switches.choice_switches`).
CHOICE_LABELS: dict[str, str] = {"wminet_mode": "WMINet update", "wminet_anchor": "WMINet anchor"}


def speed_label(speed: float) -> str:
    for k, v in SPEEDS.items():
        if v == speed:
            return k
    return f"x{speed:g}"


def label(run: str, what: str) -> str:
    """Control labels are unique across runs (browser tests click them by label)."""
    return f"{what} ({run})"


def legend(runs: tuple[str, ...]) -> str:
    """Markdown naming the colours of the top-down view (:mod:`app.rerun_paths`'s palette)."""
    from .rerun_paths import run_color

    names = {(30, 30, 30): "black", (230, 120, 20): "orange", (30, 110, 230): "blue", (200, 30, 40): "red",
             (120, 80, 200): "purple", (20, 160, 160): "teal"}
    tracks = ", ".join(f"{r} {names.get(run_color(i), 'coloured')}" for i, r in enumerate(runs))
    return f"<small>view: truth black, GNSS fixes green, WMINet fixes magenta; tracks: {tracks}</small>"


def switched_on(switches: dict[str, Any], uses: tuple[str, ...] | None = None) -> str:
    """The measurement kinds a run takes right now (``GNSS+WMINet``; ``outage`` while GNSS is out),
    of those it ``uses`` (default: every live switch)."""
    kinds = [KIND_LABELS.get(k, k) for k in live_switches()[0]
             if switches.get(k) and (uses is None or k in uses)]
    if switches.get("gnss_outage"):
        kinds = [k for k in kinds if k != "GNSS"] + ["outage"]
    return "+".join(kinds) or "none"


def format_readout(status: EngineStatus, uses: dict[str, tuple[str, ...]] | None = None) -> str:
    """Markdown of the live readouts (pure: used by the panel and its tests); ``uses``: the measurement
    kinds of each run (:func:`run_measurements`)."""
    lines = [f"**t = {status.t - status.t_start:.1f} s** of {status.t_end - status.t_start:.1f} s · "
             f"{'playing' if status.playing else 'paused'} · {speed_label(status.speed)}", ""]
    lines.append("| run | PRMSE [m] | GNSS upd | WMINet upd | gated | on |")
    lines.append("|---|---|---|---|---|---|")
    for r in status.runs.values():
        gated = sum(r.gated.values())
        prmse = "–" if math.isnan(r.prmse) else f"{r.prmse:.2f}"
        wm = sum(v for k, v in r.updates.items() if k.startswith("wminet"))
        lines.append(f"| {r.name} | {prmse} | {r.updates.get('gnss', 0)} | {wm} | {gated} | "
                     f"{switched_on(r.switches, (uses or {}).get(r.name))} |")
    return "\n".join(lines)


class ControlPanel:
    """A viser server with the controls of one :class:`ReplayEngine`."""

    def __init__(self, engine: ReplayEngine, *, host: str = "127.0.0.1", port: int = 8080,
                 refresh_s: float = 0.25, k_sigma: float = 3.0) -> None:
        import viser

        from .panel_scene import LiveScene

        self.engine = engine
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.handles: dict[str, Any] = {}
        self._programmatic = threading.local()
        self._stop = threading.Event()
        self._refresh_lock = threading.Lock()
        self.server.gui.configure_theme(show_logo=False, show_share_button=False)
        main = self.server.gui.main_panel  # docked beside the top-down view, wide enough for the table
        main.dock_right()
        main.set_width(PANEL_WIDTH_PX)
        self.scene = LiveScene(self.server, engine, k_sigma)
        self.smoother: Any = None  # app.engine_smooth.LiveSmoother, when the runs can be smoothed
        self._build()
        self._refresh_s = refresh_s
        self._thread = threading.Thread(target=self._refresh_loop, name="wekf-panel", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        host = self.server.get_host()
        shown = "127.0.0.1" if host in ("0.0.0.0", "localhost") else host
        return f"http://{shown}:{self.port}"

    # -- layout
    def _build(self) -> None:
        gui = self.server.gui
        eng = self.engine
        st = eng.status
        self.uses = {s.name: run_measurements(s.config) for s in eng.specs}
        gui.add_markdown(f"### wekf · {eng.recording.name}")
        self.handles["readout"] = gui.add_markdown(format_readout(st, self.uses))
        gui.add_markdown(legend(tuple(s.name for s in eng.specs)))
        with gui.add_folder("Transport"):
            play = gui.add_button("Play / pause")
            play.on_click(lambda _e: self._shown(eng.pause() if eng.status.playing else eng.play()))
            restart = gui.add_button("Restart")
            restart.on_click(lambda _e: eng.restart())
            speed = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value=speed_label(st.speed)
                                     if speed_label(st.speed) in SPEEDS else "x1")
            speed.on_update(lambda _e: self._shown(eng.set_speed(SPEEDS[speed.value])))
            tslider = gui.add_slider("Time [s]", min=0.0, max=round(st.t_end - st.t_start, 1), step=0.1,
                                     initial_value=0.0)
            tslider.on_update(self._on_seek)
            outage = gui.add_checkbox("GNSS outage (all runs)", initial_value=False)
            outage.on_update(lambda _e: self._shown(eng.set_outage(outage.value)))
            self.handles.update({"play": play, "restart": restart, "speed": speed, "time": tslider,
                                 "outage": outage})
        self._add_smoother()
        for name, rs in st.runs.items():
            with gui.add_folder(f"Run {name}"):
                self._add_run_controls(name, rs.switches, self.uses.get(name, ()))

    def _add_smoother(self) -> None:
        """The "smooth so far" button, its progress bar and readout (only when the runs record the store)."""
        from .engine_smooth import LiveSmoother, SmoothProgress, can_smooth, progress_text

        if not can_smooth(self.engine):
            return
        gui = self.server.gui
        t0 = self.engine.status.t_start
        with gui.add_folder("Smoother"):
            button = gui.add_button("smooth so far")
            bar = gui.add_progress_bar(0.0, animated=False)
            text = gui.add_markdown(progress_text(SmoothProgress(), t0))
        self.handles.update({"smooth": button, "smooth_progress": bar, "smooth_text": text})

        def on_progress(p: Any) -> None:
            bar.value = 100.0 * p.fraction
            bar.animated = p.busy
            text.content = progress_text(p, t0)

        self.smoother = LiveSmoother(self.engine, on_progress=on_progress, on_result=self._draw_smoothed)
        button.on_click(self._on_smooth)

    def _on_smooth(self, _event: Any) -> None:
        """The button: start a job (returns at once; a press while one runs is refused and says so)."""
        from .engine_smooth import progress_text

        if not self.smoother.start():
            t0 = self.engine.status.t_start
            self.handles["smooth_text"].content = progress_text(self.smoother.progress, t0).replace(
                "</small>", " (already running)</small>")

    def _draw_smoothed(self, generation: int, smoothed: dict[str, Any]) -> None:
        with self._refresh_lock:
            for run, h in smoothed.items():
                self.scene.draw_smoothed(generation, run, h.p_n)

    def _add_run_controls(self, run: str, sw: dict[str, Any], kinds: tuple[str, ...]) -> None:
        """The switch and the R multiple of every measurement kind in ``kinds`` (what the run uses)."""
        gui = self.server.gui
        eng = self.engine
        updates, scales = live_switches()
        for key, scale in zip(updates, scales, strict=True):
            if key not in kinds:
                continue
            cb = gui.add_checkbox(label(run, f"{KIND_LABELS.get(key, key)} updates"),
                                  initial_value=bool(sw.get(key, False)))
            cb.on_update(lambda _e, key=key, cb=cb: self._shown(eng.set_switch(run, key, bool(cb.value))))
            self.handles[f"{run}.{key}"] = cb
            k0 = float(sw.get(scale, 1.0))  # the run's own multiple is offered too (--gnss-r-scale 4)
            options = tuple(multiple_label(m) for m in sorted({*R_MULTIPLES, k0}))
            dd = gui.add_dropdown(label(run, f"{KIND_LABELS.get(key, key)} R multiple"), options,
                                  initial_value=multiple_label(k0))
            dd.on_update(lambda _e, scale=scale, dd=dd: self._shown(eng.set_switch(run, scale,
                                                                                   float(dd.value[:-1]))))
            self.handles[f"{run}.{scale}"] = dd

        if "wminet" in kinds:  # the WMINet reading: update mode and anchor (dr chain / filter estimate)
            for key, choices in choice_switches().items():
                dd = gui.add_dropdown(label(run, CHOICE_LABELS.get(key, key)), choices,
                                      initial_value=str(sw.get(key, choices[0])))
                dd.on_update(lambda _e, key=key, dd=dd: self._shown(eng.set_switch(run, key, str(dd.value))))
                self.handles[f"{run}.{key}"] = dd

    def _shown(self, cmd: Any) -> None:
        """Show a control's effect in the readouts as soon as the engine applied it, without waiting
        for the next refresh (runs on viser's callback thread; the engine applies commands between
        steps, within a tick)."""
        if cmd.done.wait(timeout=1.0):
            self.handles["readout"].content = format_readout(self.engine.status, self.uses)
            self.server.flush()  # out now, not at the end of viser's batching window

    def _on_seek(self, _event: Any) -> None:
        if getattr(self._programmatic, "active", False):
            return  # the refresh thread moving the slider along with the replay
        self.engine.seek(self.engine.status.t_start + float(self.handles["time"].value))

    # -- readouts
    def refresh(self) -> None:
        """Copy the engine status into the readouts and the time slider (any thread)."""
        with self._refresh_lock:
            self._refresh()

    def _refresh(self) -> None:
        st = self.engine.status
        self.scene.refresh()
        self.handles["readout"].content = format_readout(st, self.uses)
        ts = self.handles["time"]
        v = round(st.t - st.t_start, 1)
        if abs(float(ts.value) - v) >= 0.1:
            self._programmatic.active = True
            try:
                ts.value = min(max(v, ts.min), ts.max)
            finally:
                self._programmatic.active = False

    def _refresh_loop(self) -> None:
        while not self._stop.wait(self._refresh_s):
            try:
                self.refresh()
            except Exception:  # a closing server must not kill the process
                log.debug("panel refresh failed", exc_info=True)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.server.stop()
