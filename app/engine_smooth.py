"""``wekf serve``'s "smooth so far": the RTS-smoothed track of what each run has replayed, in the background.

A :class:`LiveSmoother` job has three steps, two of them in the engine thread (the only thread that
touches filter state or logs to Rerun, :mod:`app.engine`), reached through an engine ``call`` command:

1. capture (engine thread, between steps): per run a frozen view of the Tracker's smoother store
   (:meth:`filters.smoother_store.SmootherStore.frozen`: the storage chunks shared, no copy, while the
   replay keeps marking epochs after them), its filtered history and IMU geometry, and the engine's
   generation and time; for a run whose heading was aligned from GNSS, what the hindsight second
   pass needs (:func:`filters.smoother_align.hindsight_inputs`: the recording, the configuration with
   the heading given, the switch changes, the time; no filter state);
2. smoothing (a background thread): run by run, the second pass from the start to the alignment
   spliced onto the frozen store (:func:`filters.smoother_align.smooth_hindsight`), else
   :func:`filters.smoother.smooth_history` over the frozen store; the progress published after each
   run (the backward pass is compiled ``nogil``; the second pass and the history rows are Python and
   share the interpreter with the engine thread, which keeps stepping, more slowly meanwhile);
3. publish (engine thread): if the engine's generation is still the job's, the smoothed tracks are
   logged through :func:`app.smooth_log.log_smoothed` (the entities of ``wekf replay --smooth``, with
   the press's number: a later press replaces the tracks of an earlier one) and
   handed to ``on_result`` (the panel draws them); a backward seek or a restart since the capture
   started a new generation whose filter states differ: the job is dropped (its snapshot may even share
   storage chunks that the restored store has since rewritten) and says so.

One job at a time; a press while one runs is refused (the panel says so). Smoothing needs every run
recorded with ``TrackerConfig.store_smoother`` (:func:`smoothing_specs`; why ``serve`` turns it on
by default: docs/filter.md, the store's cost).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from filters.smoother import smooth_history
from filters.smoother_align import FirstPass, hindsight_inputs, smooth_hindsight
from filters.tracker import Tracker

log = logging.getLogger(__name__)


def smoothing_specs(specs: tuple[Any, ...]) -> tuple[Any, ...]:
    """The run specs with ``store_smoother`` on (what the backward pass needs is recorded)."""
    return tuple(replace(s, config=replace(s.config, store_smoother=True)) for s in specs)


def can_smooth(engine: Any) -> bool:
    """Whether every run of ``engine`` records the smoother store."""
    return all(bool(getattr(s.config, "store_smoother", False)) for s in engine.specs)


@dataclass(frozen=True)
class SmoothProgress:
    """What the panel shows. ``state``: idle, capturing, smoothing, done, dropped, failed."""

    state: str = "idle"
    generation: int = -1
    t: float = float("nan")  # the replay time smoothed up to [s, recording time]
    runs_done: int = 0
    runs_total: int = 0
    epochs: int = 0  # epochs smoothed so far (all runs)
    seconds: float = 0.0  # wall time from the press
    message: str = ""

    @property
    def fraction(self) -> float:
        if self.state == "done":
            return 1.0
        return self.runs_done / self.runs_total if self.runs_total else 0.0

    @property
    def busy(self) -> bool:
        return self.state in ("capturing", "smoothing")


@dataclass
class SmoothJob:
    """One press: what was captured, what came out (``smoothed`` by run), and when it ended (``done``)."""

    generation: int
    t: float
    # run -> (frozen store, filtered History, ImuGeometry, the hindsight second pass's inputs or None)
    inputs: dict[str, tuple[Any, Any, Any, Any]]
    smoothed: dict[str, Any] = field(default_factory=dict)
    done: threading.Event = field(default_factory=threading.Event)
    t_wall: float = field(default_factory=time.perf_counter)


def progress_text(p: SmoothProgress, t_start: float) -> str:
    """One line of markdown for the panel (pure)."""
    if p.state == "idle":
        return "<small>smoother: not run yet</small>"
    at = f"t = {p.t - t_start:.1f} s" if p.t == p.t else ""
    if p.state == "capturing":
        return "<small>smoother: capturing the runs…</small>"
    if p.state == "smoothing":
        return f"<small>smoothing up to {at}: run {p.runs_done + 1} of {p.runs_total}…</small>"
    if p.state == "done":
        return (f"<small>smoothed up to {at}: {p.runs_total} runs, {p.epochs} epochs in "
                f"{p.seconds:.2f} s</small>")
    return f"<small>smoother {p.state}: {p.message}</small>"


class LiveSmoother:
    """Runs "smooth so far" jobs for one live :class:`app.engine.ReplayEngine` (see the module doc).

    ``on_progress(SmoothProgress)`` is called from the worker and engine threads whenever the progress
    changes; ``on_result(generation, {run: History})`` from the engine thread once a job's tracks are
    logged (the panel draws them). Both must be quick and thread-safe.
    """

    def __init__(self, engine: Any, on_progress: Callable[[SmoothProgress], None] | None = None,
                 on_result: Callable[[int, dict[str, Any]], None] | None = None) -> None:
        if not can_smooth(engine):
            raise ValueError("smoothing needs every run recorded with TrackerConfig(store_smoother=True)")
        self.engine = engine
        self.on_progress = on_progress
        self.on_result = on_result
        self._lock = threading.Lock()
        self.progress = SmoothProgress()
        self.job: SmoothJob | None = None
        self._finished = threading.Event()  # set when the newest job ended (done, dropped or failed)
        self._presses: dict[int, int] = {}  # generation -> jobs logged into its recording (app.smooth_log)
        self._finished.set()

    def _set(self, **kw: Any) -> None:
        with self._lock:
            self.progress = replace(self.progress, **kw)
            p = self.progress
        if self.on_progress is not None:
            try:
                self.on_progress(p)
            except Exception:  # a closing panel must not kill the job
                log.debug("smoother progress callback failed", exc_info=True)

    def start(self) -> bool:
        """Smooth what every run has replayed so far (any thread; returns at once). False when a job is
        already running (nothing started)."""
        from .engine import Command

        with self._lock:
            if self.progress.busy:
                return False
            self.progress = SmoothProgress(state="capturing", runs_total=len(self.engine.specs))
            self._finished.clear()
        self._set()
        self.engine.submit(Command("call", value=self._capture))
        return True

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the current job's end (done, dropped or failed); False on timeout."""
        return self._finished.wait(timeout)

    # -- engine thread
    def _capture(self, eng: Any) -> None:
        inputs = {}
        for name, trk in eng.trackers().items():
            inputs[name] = (trk.smoother_store.frozen(), trk.history, trk.geom, hindsight_inputs(trk))
        job = SmoothJob(generation=eng.status.generation, t=eng.t, inputs=inputs)
        self.job = job
        self._set(state="smoothing", generation=job.generation, t=job.t, runs_done=0, epochs=0)
        threading.Thread(target=self._smooth, args=(job,), name="wekf-smoother", daemon=True).start()

    def _publish(self, job: SmoothJob, eng: Any) -> None:
        try:
            if eng.status.generation != job.generation:
                self._set(state="dropped", message="the replay was seeked back or restarted meanwhile")
                return
            if eng.rr_stream is not None:
                from .smooth_log import log_smoothed

                press = self._presses.get(job.generation, 0)
                for i, (name, h) in enumerate(job.smoothed.items()):
                    log_smoothed(eng.rr_stream, eng.recording, name, i, h.t, h.p_n, h.P_pp, eng.config.layout,
                                 press=press)
                self._presses[job.generation] = press + 1
            if self.on_result is not None:
                self.on_result(job.generation, job.smoothed)
            self._set(state="done", seconds=time.perf_counter() - job.t_wall)
        except Exception as e:
            log.exception("publishing the smoothed tracks failed")
            self._set(state="failed", message=str(e))
        finally:
            self._end(job)

    def _end(self, job: SmoothJob) -> None:
        job.done.set()
        self._finished.set()

    # -- worker thread
    def _smooth(self, job: SmoothJob) -> None:
        from .engine import Command

        try:
            epochs = 0
            for i, (name, (store, hist, geom, hind)) in enumerate(job.inputs.items()):
                if self.engine.status.generation != job.generation:
                    break  # dropped at publish: no point smoothing the rest
                res = None if hind is None else smooth_hindsight(hind, Tracker, FirstPass(store, hist))
                if res is not None and res.event is not None:
                    log.info("%s: %s", name, res.event.text)
                # None: no alignment to smooth through, or the second pass diverged
                job.smoothed[name] = smooth_history(store, hist, geom) if res is None else res.history
                epochs += len(job.smoothed[name].t)
                self._set(runs_done=i + 1, epochs=epochs)
        except Exception as e:
            log.exception("smoothing failed")
            self._set(state="failed", message=str(e))
            self._end(job)
            return
        self.engine.submit(Command("call", value=lambda eng: self._publish(job, eng)))
