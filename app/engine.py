"""The replay engine: several named filter configurations stepped side by side over one recording.

Each run is a :class:`filters.tracker.Tracker` (the filter engineer's code; the engine never touches
filter math). The Tracker merges the recording's streams into one time-ordered event sequence
(IMU predictions, 5 Hz GNSS, WMINet fixes between GNSS fixes); the engine advances every run to the
same replay time, collects what each produced (per-epoch history, updates with NIS, events) and logs
it to Rerun through :class:`app.rerun_log.RerunLogger`.

Threading: :meth:`ReplayEngine.start` runs a single engine thread. It is the only thread that
touches filter state or logs to Rerun. Other threads (the viser panel, tests) call :meth:`submit`
(or the convenience wrappers), which put :class:`Command` objects on a :class:`queue.Queue`; the
engine thread drains it between steps, so a toggle takes effect at the current replay time.
:attr:`ReplayEngine.status` is an immutable snapshot, replaced atomically after every step.

Seek: the engine keeps a snapshot of every run every ``snapshot_every_s`` seconds of recording time.
Seeking backwards restores the newest snapshot at or before the target, drops later ones, re-applies
the current control settings and re-filters to the target as fast as possible. Seeking forward just
filters ahead. A backward seek or a restart starts a new Rerun recording ("generation") through the
``rerun_factory``, logged in bulk up to the new time, so the viewer never mixes two timelines.
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import os
import queue
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from recordings.model import Recording

from .engine_runs import RunState, Snapshot, event_row, field_of, filter_in_workers, hist_slice, update_row
from .engine_switches import OUTAGE_SWITCH, R_SCALE_SUFFIX, choice_switches, live_switches, switch_names
from .live_backlog import Shedder
from .rerun_log import LayoutConfig, RerunLogger
from .results import RunResult, UpdateRow

log = logging.getLogger(__name__)

@dataclass(frozen=True)
class RunSpec:
    """A named filter configuration (``config`` is a :class:`filters.tracker.TrackerConfig`)."""

    name: str
    config: Any

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name or " " in self.name:
            raise ValueError(f"run name {self.name!r} must be non-empty without '/' or spaces")


@dataclass(frozen=True)
class EngineConfig:
    """Engine timing: snapshot spacing, live tick, and how much recording time one step may cover."""

    snapshot_every_s: float = 5.0  # recording seconds between filter snapshots (seek cost bound)
    tick_s: float = 0.04  # live mode: wall-clock seconds between steps
    max_step_wall_s: float = 0.08  # live mode: aim to keep one step's compute under this
    # live mode: wall-clock seconds between sends of the new results to the viewer (the events of a
    # command are sent at once, ahead of the held data). Every send is one message per entity and the
    # viewer ingests only a few milliseconds of messages per frame it draws (see RerunLogger's hold), so
    # sending more often makes a slow viewer fall behind (docs/results/design-timings.md)
    live_log_s: float = 1.0
    bulk_step_s: float = 30.0  # headless: recording seconds per advance/log slice
    # headless run_to_end: processes filtering the runs in parallel (0: one per CPU core, at most one per
    # run; 1: every run in the engine thread). See ReplayEngine.run_to_end.
    workers: int = 0
    layout: LayoutConfig = field(default_factory=LayoutConfig)

    def __post_init__(self) -> None:
        for name in ("snapshot_every_s", "tick_s", "max_step_wall_s", "bulk_step_s", "live_log_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"EngineConfig.{name} must be positive")
        if not (isinstance(self.workers, int) and self.workers >= 0):
            raise ValueError(f"EngineConfig.workers must be an integer >= 0, got {self.workers!r}")


@dataclass
class Command:
    """One control request. ``kind``: play, pause, speed, restart, seek, switch, outage, barrier, stop;
    call (``value(engine)`` runs in the engine thread: app.engine_smooth captures and logs there)."""

    kind: str
    value: Any = None
    run: str | None = None  # for "switch": the run; None: every run
    name: str | None = None  # for "switch": the switch name
    done: threading.Event = field(default_factory=threading.Event)
    t_submit: float = field(default_factory=time.perf_counter)


@dataclass(frozen=True)
class RunStatus:
    """Live readouts of one run."""

    name: str
    epochs: int
    prmse: float  # horizontal PRMSE so far against ground truth [m] (nan without truth): app.scoring
    updates: dict[str, int]  # accepted updates by kind
    gated: dict[str, int]  # rejected (gated) updates by kind
    switches: dict[str, Any]
    no_estimate_s: float = float("nan")  # seconds so far without an estimate (held, counted in prmse)
    lost: int = 0  # "filter lost" events so far
    aligned: int = 0  # GNSS heading alignments so far


@dataclass(frozen=True)
class EngineStatus:
    """Immutable snapshot of the engine, replaced after every step."""

    t: float
    t_start: float
    t_end: float
    playing: bool
    speed: float  # math.inf: as fast as possible
    generation: int
    runs: dict[str, RunStatus]
    finished: bool


class ReplayEngine:
    """Steps named Trackers over one recording side by side and logs them to Rerun.

    ``make_tracker(spec) -> Tracker`` builds a fresh tracker for a run (the engine calls it at start
    and on restart). ``rerun_factory(generation) -> RecordingStream | None`` returns the stream to log
    into (``None``: no logging). Use :meth:`run_to_end` headless, or :meth:`start` for live control.
    """

    def __init__(
        self,
        recording: Recording,
        runs: Iterable[RunSpec],
        make_tracker: Callable[[RunSpec], Any],
        *,
        rerun_factory: Callable[[int], Any] | None = None,
        config: EngineConfig | None = None,
    ) -> None:
        self.recording = recording
        self.specs = tuple(runs)
        names = [s.name for s in self.specs]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"run names must be unique and non-empty, got {names}")
        self.config = config or EngineConfig()
        self._make_tracker = make_tracker
        self._rerun_factory = rerun_factory
        self._queue: queue.Queue[Command] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._playing = False
        self._speed = 1.0
        self._generation = -1
        self._outage = False
        self._desired: dict[str, dict[str, Any]] = {n: {} for n in names}  # panel settings per run
        self._engine_events: list[tuple[float, str, str]] = []
        self.step_log: list[tuple[float, float]] = []  # (wall time, replay time) after live steps
        # (kind, switch name, seconds from submit to applied + logged + flushed), live mode
        self.command_latency: list[tuple[str, str | None, float]] = []
        self.t_start = recording.t_start
        self.t_end = recording.t_end
        self._live = False  # set by start(): loggers hold data rows between the live sends
        # live: sheds what the viewer cannot keep up with (set before start(); app.live_backlog)
        self.shedder: Shedder | None = None
        self._reset()
        self._status = self._make_status()

    # -- construction / reset
    def _reset(self) -> None:
        self._runs: dict[str, RunState] = {}
        for spec in self.specs:
            trk = self._make_tracker(spec)
            run = RunState(spec=spec, tracker=trk, switches=self._initial_switches(spec))
            self._runs[spec.name] = run
            for name, value in self._desired[spec.name].items():
                self._apply_switch(run, name, value)
            if self._outage:
                self._apply_switch(run, OUTAGE_SWITCH, True)
        self.t = self.t_start
        self._prefiltered = False  # trackers already at the end (parallel run_to_end): no snapshots
        self._snapshots: list[Snapshot] = []
        self._new_generation()
        self._take_snapshot()

    def _initial_switches(self, spec: RunSpec) -> dict[str, Any]:
        c = spec.config
        updates, scales = live_switches()
        # a config without a field: GNSS updates on, the others off, no R scaling
        out: dict[str, Any] = {n: bool(field_of(c, n, n == "gnss")) for n in updates}
        out.update({n: float(field_of(c, n, 1.0)) for n in scales})
        out.update({n: str(field_of(c, n, choices[0])) for n, choices in choice_switches().items()})
        out[OUTAGE_SWITCH] = False
        return out

    def _new_generation(self) -> None:
        self._generation += 1
        self.rr_stream = self._rerun_factory(self._generation) if self._rerun_factory else None
        self.logger = (RerunLogger(self.rr_stream, self.recording, tuple(self._runs), self.config.layout,
                                   hold=self._live)
                       if self.rr_stream is not None else None)
        if self.logger is not None:
            self.logger.log_static()
            self._apply_plan()

    # -- stepping (engine thread only)
    def _steps(self, t_from: float, t_target: float) -> list[tuple[float, bool]]:
        """The times one advance from ``t_from`` to ``t_target`` stops at, and whether each is a
        snapshot time (every ``snapshot_every_s`` of recording time)."""
        out = []
        t = t_from
        while t < t_target:
            next_snap = (math.floor((t - self.t_start) / self.config.snapshot_every_s) + 1) \
                * self.config.snapshot_every_s + self.t_start
            t = min(t_target, next_snap)
            out.append((t, t >= next_snap - 1e-12))
        return out

    def _advance(self, t_target: float, log: bool = True) -> None:
        """Advance every run to ``t_target`` (clamped to the recording), taking snapshots on the way
        (not for runs that a parallel :meth:`run_to_end` has already filtered to the end). ``log``:
        collect and log after every stop (snapshots need the logging cursors up to date)."""
        t_target = min(t_target, self.t_end)
        for t1, snap in self._steps(self.t, t_target):
            for run in self._runs.values():
                run.tracker.advance_to(t1)
            self.t = t1
            if log or snap:
                self._collect_and_log()
            if snap and not self._prefiltered:
                self._take_snapshot()

    def _collect_and_log(self) -> None:
        lg = self.logger
        if lg is not None:
            lg.log_recording(self.t)
        ev_t: list[float] = []
        ev_text: list[str] = []
        ev_lv: list[str] = []
        for name, run in self._runs.items():
            trk = run.tracker
            n = trk.n_epochs
            t, p, P = hist_slice(trk, run.n_hist, n)
            run.n_hist = n
            ups = trk.updates
            new_u = [update_row(u) for u in ups[run.n_upd:]]
            run.n_upd = len(ups)
            evs = trk.events
            new_e = [event_row(e) for e in evs[run.n_evt:]]
            run.n_evt = len(evs)
            r = run.result
            if t.size:
                r.t.append(t)
                r.p_n.append(p)
                r.P_pp.append(P)
            r.updates.extend(new_u)
            r.events.extend(new_e)
            if lg is not None:
                err = lg.log_run(name, t, p, P) if t.size else None
                if new_u:
                    self._log_updates(name, new_u)
            else:
                err = self._error(t, p)
            if err is not None and err.size:
                inside = self._truth_mask(t)
                r.err_t.append(t[inside])
                r.err.append(err)
            for et, text, lv in new_e:
                ev_t.append(et)
                ev_text.append(f"[{name}] {text}")
                ev_lv.append(lv)
        for et, text, lv in self._engine_events:
            ev_t.append(et)
            ev_text.append(text)
            ev_lv.append(lv)
        self._engine_events = []
        if lg is not None and ev_t:
            order = np.argsort(ev_t, kind="stable")
            lg.log_events(np.asarray(ev_t)[order], [ev_text[i] for i in order], [ev_lv[i] for i in order])

    def _log_updates(self, name: str, rows: list[UpdateRow]) -> None:
        assert self.logger is not None
        z = None
        mode = field_of(self._runs[name].tracker, "switches", {}).get("wminet_mode", "absolute")
        # absolute WMINet updates measure a position (draw it); relative ones a displacement (do not)
        if mode == "absolute" and any(u.kind == "wminet" and u.z is not None and u.z.size in (2, 3)
                                      for u in rows):
            # absolute WMINet fixes are positions: draw them (at the filter's height)
            z = np.full((len(rows), 3), np.nan)
            for i, u in enumerate(rows):
                if u.kind == "wminet" and u.z is not None and u.z.size in (2, 3):
                    z[i, : u.z.size] = u.z
                    if u.z.size == 2:
                        z[i, 2] = 0.0
        self.logger.log_updates(name, np.array([u.t for u in rows]), np.array([u.kind for u in rows]),
                                np.array([u.nis for u in rows]), np.array([u.dof for u in rows]), z_n=z)

    def _truth_mask(self, t: np.ndarray) -> np.ndarray:
        gt = self.recording.truth
        if gt is None or len(gt) < 2:
            return np.zeros(t.shape, dtype=bool)
        return (t >= gt.t[0]) & (t <= gt.t[-1])

    def _error(self, t: np.ndarray, p: np.ndarray) -> np.ndarray | None:
        gt = self.recording.truth
        if gt is None or len(gt) < 2 or t.size == 0:
            return None
        m = self._truth_mask(t)
        e = np.stack([np.interp(t[m], gt.t, gt.p_n[:, i]) for i in range(2)], axis=-1) - p[m, :2]
        return np.hypot(e[:, 0], e[:, 1])

    def _take_snapshot(self) -> None:
        self._snapshots.append(Snapshot(
            t=self.t,
            states={n: r.tracker.snapshot() for n, r in self._runs.items()},
            cursors={n: (r.n_hist, r.n_upd, r.n_evt) for n, r in self._runs.items()},
        ))

    def _restore(self, t_target: float) -> None:
        """Restore the newest snapshot at or before ``t_target`` and drop later ones."""
        snaps = [s for s in self._snapshots if s.t <= t_target + 1e-12] or self._snapshots[:1]
        snap = snaps[-1]
        self._snapshots = snaps
        self._prefiltered = False
        for n, run in self._runs.items():
            run.tracker.restore(snap.states[n])
            run.n_hist = min(run.tracker.n_epochs, snap.cursors[n][0])
            run.n_upd = min(len(run.tracker.updates), snap.cursors[n][1])
            run.n_evt = min(len(run.tracker.events), snap.cursors[n][2])
            run.result.truncate(snap.t)
            # the current control settings apply from the snapshot time on
            for name, value in self._desired[n].items():
                self._apply_switch(run, name, value)
            self._apply_switch(run, OUTAGE_SWITCH, self._outage)
        self.t = snap.t

    def _relog_all(self) -> None:
        """Log everything produced so far into the current (fresh) Rerun generation, in bulk."""
        lg = self.logger
        if lg is None:
            return
        lg.log_recording(self.t)
        evs: list[tuple[float, str, str]] = []
        for name, run in self._runs.items():
            a = run.result.arrays()
            if a["t"].size:
                lg.log_run(name, a["t"], a["p_n"], a["P_pp"])
            if run.result.updates:
                self._log_updates(name, run.result.updates)
            evs += [(t, f"[{name}] {text}", lv) for t, text, lv in run.result.events]
        if evs:
            evs.sort(key=lambda e: e[0])
            lg.log_events(np.array([e[0] for e in evs]), [e[1] for e in evs], [e[2] for e in evs])

    # -- controls (engine thread only)
    def _apply_switch(self, run: RunState, name: str, value: Any) -> None:
        """Set a switch on one run's Tracker (it records the change as an event at its current time)."""
        if name not in switch_names():
            raise ValueError(f"unknown switch {name!r}; known: {', '.join(switch_names())}")
        choices = choice_switches().get(name)
        if choices is not None:
            if value not in choices:
                raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
        else:
            value = float(value) if name.endswith(R_SCALE_SUFFIX) else bool(value)
            if name.endswith(R_SCALE_SUFFIX) and not value > 0:
                raise ValueError(f"{name} must be positive, got {value}")
        run.tracker.set_switch(name, value)
        run.switches[name] = value

    def _handle(self, cmd: Command) -> bool:
        """Apply one command; returns False on stop."""
        k = cmd.kind
        if k == "play":
            self._playing = True
            if self.t >= self.t_end:
                self._do_restart()
        elif k == "pause":
            self._playing = False
        elif k == "speed":
            v = float(cmd.value)
            if not v > 0:
                raise ValueError(f"speed must be positive, got {v}")
            self._speed = v
            self._engine_events.append((self.t, f"speed x{v:g}" if math.isfinite(v) else "speed max", "INFO"))
        elif k == "restart":
            self._do_restart()
        elif k == "seek":
            self.seek_now(float(cmd.value))
        elif k == "switch":
            targets = [self._runs[cmd.run]] if cmd.run is not None else list(self._runs.values())
            for run in targets:
                self._desired[run.spec.name][str(cmd.name)] = cmd.value
                self._apply_switch(run, str(cmd.name), cmd.value)
        elif k == "outage":
            self._outage = bool(cmd.value)
            for run in self._runs.values():
                self._apply_switch(run, OUTAGE_SWITCH, self._outage)
        elif k == "barrier":
            pass
        elif k == "call":
            cmd.value(self)
        elif k == "stop":
            return False
        else:
            raise ValueError(f"unknown command {k!r}")
        return True

    def _do_restart(self) -> None:
        self._engine_events = []
        self._reset()
        self._engine_events.append((self.t, "restart", "INFO"))

    def seek_now(self, t_target: float) -> None:
        """Seek (engine thread or headless use): restore + re-filter, or filter ahead."""
        t_target = float(np.clip(t_target, self.t_start, self.t_end))
        if t_target >= self.t:
            self._advance(t_target)
            self._publish()
            return
        self._restore(t_target)
        self._new_generation()
        self._relog_all()
        self._engine_events.append((self.t, f"seek to t={t_target:.2f} s", "INFO"))
        self._advance(t_target)
        self._collect_and_log()  # the seek event, even when there was nothing to re-filter
        self._publish()

    # -- headless
    def run_to_end(self) -> None:
        """Filter the whole recording as fast as possible, logging in bulk slices.

        With several runs and more than one worker (:attr:`EngineConfig.workers`), the runs are first
        filtered to the end side by side in forked worker processes (:meth:`_prefilter`), stopping at the
        same times as the serial loop, so the results are identical; then everything is logged here in
        bulk slices. Snapshots for seeking are then not taken on the way: a later backward seek restores
        the start and re-filters.
        """
        if self.t < self.t_end and self._n_workers() > 1:
            self._prefilter()
        while self.t < self.t_end:
            self._advance(min(self.t + self.config.bulk_step_s, self.t_end))
        self._collect_and_log()
        self._publish()

    def _n_workers(self) -> int:
        w = self.config.workers or (os.cpu_count() or 1)
        can_fork = "fork" in mp.get_all_start_methods()
        return min(w, len(self._runs)) if can_fork and self._thread is None else 1

    def _prefilter(self) -> None:
        """Filter every run to the end of the recording in forked worker processes (at most
        :meth:`_n_workers` at a time; the next run starts as soon as one finishes), then adopt the
        finished Trackers.

        A worker inherits the engine by ``fork`` (nothing is pickled on the way in), advances its
        Tracker through the same stop times as :meth:`_advance` and sends it back pickled, without the
        recording. A worker that fails raises here with its traceback; one that dies (killed) raises
        :class:`RuntimeError` naming the run. Workers never log: the parent owns every sink, and logs the
        recording's own streams while they run.
        """
        steps = [t for t, _ in self._steps(self.t, self.t_end)]
        # the first stop here, in the parent (same stop, same results): on a fresh machine this compiles
        # the filter's kernels once, before the fork, instead of once per worker
        for run in self._runs.values():
            run.tracker.advance_to(steps[0])
        steps = steps[1:]
        logger = self.logger
        done = filter_in_workers({n: r.tracker for n, r in self._runs.items()}, steps, self._n_workers(),
                                 meanwhile=(lambda: logger.log_recording(self.t_end)) if logger else None)
        for name, trk in done.items():
            trk.reattach(self.recording)  # pickled without it (Tracker.__getstate__)
            self._runs[name].tracker = trk
        self._prefiltered = True

    # -- live
    def start(self, *, playing: bool = True) -> None:
        """Start the engine thread (live mode)."""
        if self._thread is not None:
            raise RuntimeError("engine already started")
        self._playing = playing
        self._live = True
        if self.logger is not None:
            self.logger.hold = True
            self._apply_plan()
        self._thread = threading.Thread(target=self._loop, name="wekf-engine", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        rate = 50.0  # recording seconds per wall second the filter manages (adapted)
        last = last_log = time.perf_counter()
        running = True
        while running:
            try:
                cmd = self._queue.get(timeout=self.config.tick_s if self._playing else 0.1)
                cmds = [cmd]
                while True:
                    try:
                        cmds.append(self._queue.get_nowait())
                    except queue.Empty:
                        break
            except queue.Empty:
                cmds = []
            changed = False
            gen = self._generation
            for i, cmd in enumerate(cmds):
                if cmd.kind == "seek" and i + 1 < len(cmds) and cmds[i + 1].kind == "seek":
                    continue  # a dragged time slider: only the newest of consecutive seeks matters
                try:
                    running = self._handle(cmd) and running
                except Exception:
                    log.exception("command %s failed", cmd.kind)
                changed = True
            if changed:
                self._collect_and_log()  # the commands' events go out at once, the data rows are held
                sent = self._generation != gen or any(c.kind == "seek" for c in cmds) or not self._playing
                if sent:
                    self._send_held(True)  # a new generation, a jump or a pause: show all its data now, too
                self._flush()
                self._publish()
                now = time.perf_counter()
                if sent:
                    last_log = now
                for cmd in cmds:
                    self.command_latency.append((cmd.kind, cmd.name, now - cmd.t_submit))
            now = time.perf_counter()
            dt_wall, last = now - last, now
            if running and self._playing and self.t < self.t_end:
                budget = rate * self.config.max_step_wall_s
                want = budget if math.isinf(self._speed) else min(self._speed * dt_wall, budget)
                t0, w0 = self.t, time.perf_counter()
                try:
                    self._advance(self.t + max(want, 1e-3), log=False)  # logged below, in batches
                except Exception:
                    log.exception("engine step failed; pausing")
                    self._playing = False
                w = time.perf_counter() - w0
                if w > 1e-4 and self.t > t0:
                    rate = 0.7 * rate + 0.3 * (self.t - t0) / w
                every = self.shedder.plan.send_every_s if self.shedder else self.config.live_log_s
                if time.perf_counter() - last_log >= every or self.t >= self.t_end:
                    self._collect_and_log()
                    self._send_held()
                    last_log = time.perf_counter()
                self._flush()
                self.step_log.append((time.perf_counter(), self.t))
                if self.t >= self.t_end:
                    self._playing = False
                    self._engine_events.append((self.t, "end of recording", "INFO"))
                    self._collect_and_log()
            self._publish()
            for cmd in cmds:
                cmd.done.set()
        self._send_held()
        self._flush()

    def _send_held(self, everything: bool = False) -> None:
        """Live mode: send the data rows the logger holds (``everything``: also those a shed level holds
        for longer, :attr:`RerunLogger.updates_every_s`; one message per entity), then let the
        shedder re-plan what the next sends carry from the viewer's measured backlog."""
        lg = self.logger
        if lg is None:
            return
        lg.flush(everything)
        if self.shedder is not None and self.rr_stream is not None:
            self.shedder.after_send(self.rr_stream.get_recording_id(), self.t)
            self._apply_plan()

    def _apply_plan(self) -> None:
        """Set the shedder's current plan on the live logger (what the next sends carry)."""
        lg, sh = self.logger, self.shedder
        if lg is not None and sh is not None and self._live:
            p = sh.plan
            lg.imu_stride, lg.imu_plots, lg.ellipses, lg.error_rate_hz, lg.updates_every_s = \
                p.imu_stride, p.imu_plots, p.ellipses, p.error_rate_hz, p.updates_every_s

    def _flush(self) -> None:
        if self.rr_stream is not None:
            self.rr_stream.flush(timeout_sec=0.0)

    def submit(self, cmd: Command) -> Command:
        """Queue a command for the engine thread (any thread); ``cmd.done`` is set once it is applied."""
        self._queue.put(cmd)
        if self._thread is None:  # not started: apply synchronously (headless / tests)
            self._handle(self._queue.get_nowait())
            self._collect_and_log()
            self._publish()
            cmd.done.set()
        return cmd

    def play(self) -> Command:
        return self.submit(Command("play"))

    def pause(self) -> Command:
        return self.submit(Command("pause"))

    def set_speed(self, speed: float) -> Command:
        return self.submit(Command("speed", value=speed))

    def restart(self) -> Command:
        return self.submit(Command("restart"))

    def seek(self, t: float) -> Command:
        return self.submit(Command("seek", value=t))

    def set_switch(self, run: str | None, name: str, value: Any) -> Command:
        if run is not None and run not in self._desired:
            raise KeyError(f"no run {run!r}; runs: {', '.join(self._desired)}")
        if name not in switch_names():
            raise ValueError(f"unknown switch {name!r}; known: {', '.join(switch_names())}")
        return self.submit(Command("switch", value=value, run=run, name=name))

    def set_outage(self, on: bool) -> Command:
        return self.submit(Command("outage", value=bool(on)))

    def barrier(self, timeout: float = 10.0) -> bool:
        """Wait until every command submitted before this call has been applied."""
        return self.submit(Command("barrier")).done.wait(timeout)

    def stop(self, timeout: float = 10.0) -> None:
        """Stop the engine thread (idempotent)."""
        if self._thread is None:
            return
        self._queue.put(Command("stop"))
        self._thread.join(timeout)
        self._thread = None

    # -- readouts
    def score(self, run: str) -> Any:
        """The :class:`app.scoring.RunScore` of ``run`` so far (None without ground truth): the one
        scoring function ``wekf evaluate`` uses, up to the engine's current time. Cached until the run
        moves on; while playing live, refreshed at most every ``live_log_s`` (it rescans the history)."""
        gt = self.recording.truth
        if gt is None or len(gt) < 2:
            return None
        r = self._runs[run]
        trk = r.tracker
        key = (id(trk), trk.n_epochs, len(trk.events), len(trk.updates), self.t)
        now = time.perf_counter()
        if r.score is not None and r.score[0] != key and self._thread is not None and self._playing \
                and self.t < self.t_end and now - r.score[1] < self.config.live_log_s:
            return r.score[2]
        if r.score is None or r.score[0] != key:
            from app.scoring import score_run

            r.score = (key, now, score_run(trk, gt, t_until=self.t))
        return r.score[2]

    def _make_status(self) -> EngineStatus:
        from filters.history import count_tags

        runs = {}
        for name, run in self._runs.items():
            sc = self.score(name)
            tags = count_tags(run.tracker.events)
            upd: dict[str, int] = {}
            gated: dict[str, int] = {}
            for u in run.result.updates:
                d = upd if u.accepted else gated
                d[u.kind] = d.get(u.kind, 0) + 1
            nan = float("nan")
            runs[name] = RunStatus(name=name, epochs=sum(x.size for x in run.result.t),
                                   prmse=sc.prmse if sc else nan, updates=upd, gated=gated,
                                   switches=dict(run.switches), no_estimate_s=sc.no_estimate_s if sc else nan,
                                   lost=tags["lost"], aligned=tags["aligned"])
        return EngineStatus(t=self.t, t_start=self.t_start, t_end=self.t_end, playing=self._playing,
                            speed=self._speed, generation=self._generation, runs=runs,
                            finished=self.t >= self.t_end)

    def _publish(self) -> None:
        self._status = self._make_status()

    @property
    def status(self) -> EngineStatus:
        return self._status

    def trackers(self) -> dict[str, Any]:
        """Every run's Tracker, for its full per-epoch history (attitude, velocity); read after
        :meth:`run_to_end` or :meth:`stop` (``wekf export``)."""
        return {n: r.tracker for n, r in self._runs.items()}

    def results(self) -> dict[str, RunResult]:
        """What every run has produced and logged (read after :meth:`run_to_end` or :meth:`stop`)."""
        return {n: r.result for n, r in self._runs.items()}
