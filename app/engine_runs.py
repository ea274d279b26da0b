"""What the replay engine keeps per run, how it reads what a Tracker produced, and its filter workers.

:class:`RunState` is one run's bookkeeping (Tracker, switches, what has been collected so far),
:class:`Snapshot` the state of every run at one time (for seeking back). :func:`update_row` and
:func:`event_row` turn a Tracker's update and event records (objects, dicts or tuples) into the app's
rows. :func:`filter_in_workers` filters several runs side by side in forked processes for the headless
:meth:`app.engine.ReplayEngine.run_to_end`.
"""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.connection as mp_connection
import pickle
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .results import RunResult, UpdateRow

if TYPE_CHECKING:
    from .engine import RunSpec

# --- reading what a Tracker produced ---------------------------------------------------------------


def field_of(obj: Any, name: str, default: Any = None) -> Any:
    if isinstance(obj, dict):
        return obj.get(name, default)
    return getattr(obj, name, default)


def hist_slice(trk: Any, a: int, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Epochs ``a:b`` of a Tracker's history: t (N,), p_n (N, 3), P_pp (N, 3, 3) (only that slice is
    converted: a live engine polls every tick)."""
    h = trk.history_slice(a, b, ("t", "p_n", "P_pp"))
    return h["t"], h["p_n"], h["P_pp"]


def update_row(u: Any) -> UpdateRow:
    dof = field_of(u, "dof")
    if dof is None:
        innov = field_of(u, "innovation")
        dof = int(np.size(innov)) if innov is not None else 0
    nis = field_of(u, "nis")
    z = field_of(u, "z")
    return UpdateRow(t=float(field_of(u, "t")), kind=str(field_of(u, "kind")),
                     nis=float("nan") if nis is None else float(nis), dof=int(dof),
                     accepted=bool(field_of(u, "accepted", True)),
                     z=None if z is None else np.asarray(z, dtype=float).ravel())


def event_row(e: Any) -> tuple[float, str, str]:
    if isinstance(e, tuple | list):
        t, text = e[0], e[1]
        level = e[2] if len(e) > 2 else "INFO"
    else:
        t, text = field_of(e, "t"), field_of(e, "text", None) or field_of(e, "message", str(e))
        level = field_of(e, "level", "INFO") or "INFO"
    return float(t), str(text), str(level).upper()


def filter_worker(conn: Any, tracker: Any, steps: list[float]) -> None:
    """Body of a forked filter worker (see :func:`filter_in_workers`): advance, send back."""
    try:
        for t in steps:
            tracker.advance_to(t)
        conn.send_bytes(pickle.dumps(("ok", tracker), protocol=pickle.HIGHEST_PROTOCOL))
    except BaseException:  # noqa: BLE001 - reported to the parent, which raises
        conn.send_bytes(pickle.dumps(("error", traceback.format_exc())))
    finally:
        conn.close()


# --- per-run bookkeeping ---------------------------------------------------------------------------


@dataclass
class RunState:
    spec: RunSpec
    tracker: Any
    switches: dict[str, Any]
    result: RunResult = field(default_factory=RunResult)
    n_hist: int = 0
    n_upd: int = 0
    n_evt: int = 0
    score: tuple[tuple[Any, ...], float, Any] | None = None  # (key, wall time, RunScore) of the last status


@dataclass
class Snapshot:
    t: float
    states: dict[str, Any]
    cursors: dict[str, tuple[int, int, int]]


def filter_in_workers(trackers: dict[str, Any], steps: list[float], n_par: int,
                      meanwhile: Callable[[], None] | None = None) -> dict[str, Any]:
    """Advance every Tracker through ``steps`` in forked worker processes, at most ``n_par`` at a time
    (the next run starts as soon as one finishes); returns the finished Trackers by run name, still
    without their recording (the caller reattaches it).

    ``meanwhile`` runs once in the parent after the first workers started (the engine logs the
    recording's own streams there). A worker that fails raises here with its traceback; one that dies
    (killed) raises :class:`RuntimeError` naming the run; after an error the other workers are killed.
    """
    ctx = mp.get_context("fork")
    pending = list(trackers)
    active: dict[Any, tuple[str, Any]] = {}  # receiving pipe end -> (run, process)
    done: dict[str, Any] = {}
    try:
        while pending or active:
            while pending and len(active) < n_par:
                name = pending.pop(0)
                recv, send = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=filter_worker, args=(send, trackers[name], steps),
                                   name=f"wekf-filter-{name}", daemon=True)
                proc.start()
                send.close()
                active[recv] = (name, proc)
            if meanwhile is not None:
                meanwhile()
                meanwhile = None
            for recv in mp_connection.wait(list(active)):
                name, proc = active.pop(recv)
                try:
                    payload = recv.recv_bytes()
                except EOFError:
                    proc.join()
                    raise RuntimeError(f"filter worker for run {name!r} died (exit code "
                                       f"{proc.exitcode})") from None
                finally:
                    recv.close()
                proc.join(timeout=5.0)
                status, body = pickle.loads(payload)
                if status != "ok":
                    raise RuntimeError(f"filter worker for run {name!r} failed:\n{body}")
                done[name] = body
    finally:
        for recv, (_, proc) in active.items():  # after an error: stop the others
            recv.close()
            if proc.is_alive():
                proc.kill()
            proc.join()
    return done
