"""Executors: run independent tasks serially, on a local process pool, or on Ray, behind one interface.

The evaluation (:mod:`app.evaluate`, :mod:`app.study`) is a set of *plans* (:data:`Plan`): generators
that yield steps of :class:`Task` s, each a pure function of picklable inputs, or :class:`Parallel`
sub-plans. :func:`run_plans` runs them as a dependency graph: a step's tasks become ready when the plan
reaches it, however far the others are, ready tasks start by :attr:`Task.priority` (critical path, then
longest first) and every step gets its results back **in task order**, so whatever the engine and the
completion order, the merged result is the serial one. :meth:`Executor.map` is a one-step plan.

- ``serial``: in this process, one after another (what tests monkeypatch; no pickling).
- ``process``: a local pool, started with the executor, of processes forked from a fork server that
  preloaded the task modules (:mod:`app.pool_worker`; never ``fork`` of the parent, which may hold torch's
  and numba's threads; ``spawn`` where there is no fork server). A worker uses one torch / OpenMP thread.
- ``ray``: Ray tasks (``pip install -e '.[ray]'``): a local Ray with ``workers`` CPUs, or the cluster at
  ``address``.

Big inputs (recordings, WMINet fixes) go through :meth:`Executor.share` once: Ray puts them into its
object store (``ray.put``; a task gets the object, shared per node), the process pool writes them once to
a spill file that each worker loads once and keeps (a per-worker cache), the serial executor passes them
through. A task names them in :attr:`Task.shared`.

A task that raises is retried once, then :class:`TaskFailed` names it with its inputs (the remaining tasks
are cancelled: nothing is dropped silently). Ctrl-C cancels the remaining tasks (process pool:
``shutdown(cancel_futures=True)``; Ray: ``ray.cancel``). A progress bar counts finished tasks.
"""

from __future__ import annotations

import heapq
import logging
import os
import pickle
import shutil
import tempfile
import traceback
import weakref
from collections.abc import Callable, Generator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

EXECUTORS = ("serial", "process", "ray")
RAY_HINT = "the ray executor needs Ray: pip install -e '.[ray]'"


@dataclass(frozen=True)
class Task:
    """One independent unit of work: ``fn(*shared objects, **kwargs)``. ``fn`` is a module-level function
    (picklable); ``shared`` holds handles from :meth:`Executor.share`; ``name`` says what it is."""

    name: str
    fn: Callable[..., Any]
    shared: tuple[Any, ...] = ()
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    #: Which ready task starts first (larger first; ties: the order they became ready). A plan sets it to
    #: the estimated work on the longest chain through the task: its own cost plus that of the tasks
    #: waiting for its result (critical path first, then longest first: LPT), so the workers stay busy
    #: to the end. It never changes a result.
    priority: float = 0.0

    def describe(self) -> str:
        """The name and the inputs (shared objects by their name), for error messages."""
        args = ", ".join(f"{k}={_short(v)}" for k, v in self.kwargs.items())
        shared = ", ".join(_short(getattr(s, "label", s)) for s in self.shared)
        return f"{self.name!r} ({getattr(self.fn, '__qualname__', self.fn)}; shared: {shared or '-'}; {args})"


def _short(v: Any, n: int = 160) -> str:
    s = repr(v)
    return s if len(s) <= n else s[: n - 3] + "..."


class TaskFailed(RuntimeError):
    """A task raised twice (the first attempt was retried)."""

    def __init__(self, task: Task, cause: BaseException) -> None:
        self.task = task
        tb = "".join(traceback.format_exception(cause)).rstrip()
        super().__init__(f"task {task.describe()} failed twice; last error:\n{tb}")


def run_task(task: Task, *shared: Any) -> Any:
    """Call ``task`` with its resolved shared objects (``shared``) or, when not given, its handles resolved
    here (process pool: the worker's cache)."""
    objs = shared if shared else tuple(_resolve(h) for h in task.shared)
    return task.fn(*objs, **task.kwargs)


# --- the interface ----------------------------------------------------------------------------------


def progress_bar(total: int, enabled: bool, desc: str, unit: str = "task") -> Any:
    from tqdm import tqdm

    return tqdm(total=total, disable=not enabled, desc=desc, unit=unit, dynamic_ncols=True)


class Executor:
    """Runs :class:`Task` s; subclasses provide the engine (``_put``, ``_submit``, ``_wait``, ``_result``,
    ``_cancel``). Use as a context manager (or call :meth:`close`)."""

    kind = "abstract"

    def __init__(self, workers: int) -> None:
        self.workers = max(1, int(workers))
        self._shared: dict[int, tuple[Any, Any]] = {}  # id(obj) -> (obj, handle); obj kept alive

    def share(self, obj: Any, label: str = "") -> Any:
        """A handle of ``obj`` for :attr:`Task.shared`; the same object is shipped once."""
        hit = self._shared.get(id(obj))
        if hit is None:
            hit = (obj, self._put(obj, label or getattr(obj, "name", "") or type(obj).__name__))
            self._shared[id(obj)] = hit
        return hit[1]

    def map(self, tasks: Sequence[Task], *, desc: str = "tasks", progress: bool = False) -> list[Any]:
        """Every task's result, in task order. A failing task is retried once, then :class:`TaskFailed`."""
        return run_plans(self, [one_step(desc, list(tasks))], progress)[0]

    def close(self) -> None:
        self._shared.clear()

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    #: Tasks handed to the engine beyond one per worker (hides the round trip between a task's end and the
    #: next submission); the rest wait in the scheduler, where a task that becomes ready later can still
    #: go first.
    prefetch = 0

    # engine hooks
    def _put(self, obj: Any, label: str) -> Any:
        raise NotImplementedError

    def _submit(self, task: Task) -> Any:
        raise NotImplementedError

    def _wait(self, pending: list[Any]) -> list[Any]:
        raise NotImplementedError

    def _result(self, fut: Any) -> Any:
        raise NotImplementedError

    def _cancel(self, pending: list[Any], interrupted: bool) -> None:
        raise NotImplementedError


# --- serial -----------------------------------------------------------------------------------------


class _Lazy:
    """A serial "future": the task, run when :meth:`SerialExecutor._wait` reaches it."""

    def __init__(self, task: Task) -> None:
        self.task = task
        self.value: Any = None
        self.error: BaseException | None = None


class SerialExecutor(Executor):
    """In this process, in task order (a task runs when the loop reaches it)."""

    kind = "serial"

    def __init__(self) -> None:
        super().__init__(1)

    def _put(self, obj: Any, label: str) -> Any:
        return _Local(obj, label)

    def _submit(self, task: Task) -> Any:
        return _Lazy(task)  # run in _wait, one at a time, so the bar and Ctrl-C act per task

    def _wait(self, pending: list[Any]) -> list[Any]:
        fut = pending[0]
        try:
            fut.value = run_task(fut.task)
        except Exception as exc:
            fut.error = exc
        return [fut]

    def _result(self, fut: Any) -> Any:
        if fut.error is not None:
            raise fut.error
        return fut.value

    def _cancel(self, pending: list[Any], interrupted: bool) -> None:
        pass


@dataclass(frozen=True)
class _Local:
    obj: Any
    label: str


@dataclass(frozen=True)
class _Spilled:
    """A shared object pickled once to ``path``; a worker loads it once and keeps it (``_CACHE``)."""

    path: str
    label: str


_CACHE: dict[str, Any] = {}  # per worker process: spill path -> object


def _resolve(handle: Any) -> Any:
    if isinstance(handle, _Local):
        return handle.obj
    if isinstance(handle, _Spilled):
        obj = _CACHE.get(handle.path)
        if obj is None:
            with open(handle.path, "rb") as f:
                obj = _CACHE[handle.path] = pickle.load(f)
        return obj
    raise TypeError(f"not a shared-object handle: {handle!r}")


# --- local process pool -----------------------------------------------------------------------------


def _one_thread() -> None:
    """A worker's set-up: one thread for torch / OpenMP / BLAS / numba (the pool provides the
    parallelism) and the task modules (:mod:`app.pool_worker`; already there when forked)."""
    from .pool_worker import one_thread

    one_thread()


def pool_context() -> Any:
    """The process pool's start method: ``forkserver`` preloading :mod:`app.pool_worker` (and the main
    module, as ``spawn`` would import it in every worker) where POSIX has it, else ``spawn``; never
    ``fork`` of the parent, which may hold torch's and numba's threads."""
    import multiprocessing as mp

    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["__main__", "app.pool_worker"])  # once per process: before it starts
    return ctx


class ProcessExecutor(Executor):
    """A pool of ``workers`` local processes, started at construction (they load the task modules while
    the caller prepares its work) and kept for every :meth:`map`."""

    kind = "process"
    prefetch = 1

    def __init__(self, workers: int | None = None) -> None:
        super().__init__(workers or os.cpu_count() or 1)
        self._dir = Path(tempfile.mkdtemp(prefix="wekf-shared-"))
        self._pool: Any = None
        self._cleanup = weakref.finalize(self, shutil.rmtree, self._dir, ignore_errors=True)  # also at exit
        self._ensure_pool()

    def _ensure_pool(self) -> Any:
        from concurrent.futures import ProcessPoolExecutor

        if self._pool is None or getattr(self._pool, "_broken", False):
            if self._pool is not None:  # a worker died: a fresh pool (spilled objects stay on disk)
                log.warning("process pool broken; starting a new one")
                self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = ProcessPoolExecutor(self.workers, mp_context=pool_context(), initializer=_one_thread)
            for _ in range(self.workers):  # start every worker now, not at the first tasks
                self._pool.submit(_one_thread)
        return self._pool

    def _put(self, obj: Any, label: str) -> Any:
        path = self._dir / f"{len(self._shared)}.pkl"
        with open(path, "wb") as f:
            pickle.dump(obj, f, protocol=pickle.HIGHEST_PROTOCOL)
        return _Spilled(str(path), label)

    def _submit(self, task: Task) -> Any:
        return self._ensure_pool().submit(run_task, task)

    def _wait(self, pending: list[Any]) -> list[Any]:
        from concurrent.futures import FIRST_COMPLETED, wait

        return list(wait(pending, return_when=FIRST_COMPLETED).done)

    def _result(self, fut: Any) -> Any:
        return fut.result()

    def _cancel(self, pending: list[Any], interrupted: bool) -> None:
        for f in pending:
            f.cancel()
        if interrupted and self._pool is not None:
            # the running tasks too (a worker reports a KeyboardInterrupt as a result and goes on with
            # its queued calls): the pool's own processes (no public API for them before Python 3.14)
            procs = list((getattr(self._pool, "_processes", None) or {}).values())
            self._pool.shutdown(wait=False, cancel_futures=True)
            for proc in procs:
                proc.terminate()
            self._pool = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._cleanup()
        super().close()


# --- Ray --------------------------------------------------------------------------------------------


def _ray_call(task: Task, *shared: Any) -> Any:
    """The Ray task body: Ray resolved the top-level object refs ``shared`` (from its object store)."""
    _one_thread()
    return run_task(task, *shared)


class RayExecutor(Executor):
    """Ray tasks of one CPU each: on the cluster at ``address``, else on a local Ray of ``workers`` CPUs
    (an already initialized Ray is used as it is, and left running)."""

    kind = "ray"
    prefetch = 1

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise RuntimeError(RAY_HINT) from None
        self._ray = ray
        self._owned = not ray.is_initialized()
        if self._owned:
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False,
                         log_to_driver=False)
        super().__init__(int(ray.cluster_resources().get("CPU", 1)))
        self._remote = ray.remote(num_cpus=1, max_retries=0)(_ray_call)
        warm = ray.remote(num_cpus=1, max_retries=0)(_one_thread)
        self._warming = [warm.remote() for _ in range(self.workers)]  # the workers import while we prepare

    def _put(self, obj: Any, label: str) -> Any:
        return _RayRef(self._ray.put(obj), label)

    def _submit(self, task: Task) -> Any:
        refs = tuple(h.ref for h in task.shared)
        return self._remote.remote(replace(task, shared=tuple(_Label(h.label) for h in task.shared)), *refs)

    def _wait(self, pending: list[Any]) -> list[Any]:
        ready, rest = self._ray.wait(pending, num_returns=1)  # block for one, then take every other done
        more, _ = self._ray.wait(rest, num_returns=len(rest), timeout=0) if rest else ([], [])
        return ready + more

    def _result(self, fut: Any) -> Any:
        return self._ray.get(fut)

    def _cancel(self, pending: list[Any], interrupted: bool) -> None:
        for ref in pending:
            try:
                self._ray.cancel(ref, force=interrupted)
            except Exception:  # already finished or gone
                log.debug("ray.cancel", exc_info=True)

    def close(self) -> None:
        super().close()
        self._warming.clear()
        if self._owned and self._ray.is_initialized():
            self._ray.shutdown()


@dataclass(frozen=True)
class _RayRef:
    ref: Any
    label: str


@dataclass(frozen=True)
class _Label:
    """What a Ray task carries in place of a shared handle (the object itself comes as an argument)."""

    label: str


# --- plans and the scheduler ------------------------------------------------------------------------


@dataclass(frozen=True)
class Parallel:
    """A plan step: run ``plans`` side by side; the plan is sent the list of their return values."""

    plans: Sequence[Plan]


#: A plan: a generator that yields steps, either ``(description, tasks)`` (it is sent back the tasks'
#: results, in task order) or :class:`Parallel` (sub-plans), and returns its value. :func:`run_plans`
#: runs plans as a dependency graph: a step's tasks are submitted as soon as the step is reached, however
#: far the other plans are, so independent work fills the workers while a plan waits for its own step.
Plan = Generator[Any, Any, Any]


def one_step(desc: str, tasks: list[Task]) -> Plan:
    """A plan of one step, ``tasks``; returns their results (for :class:`Parallel`)."""
    results = yield desc, tasks
    return results


class _Scheduler:
    """The ready tasks of every plan in one priority queue (:attr:`Task.priority`), at most
    ``workers + prefetch`` of them on the engine at a time; a task's result goes to its step."""

    def __init__(self, ex: Executor, progress: bool) -> None:
        self.ex = ex
        self.ready: list[tuple[float, int, Task, Callable[[Any], None]]] = []  # heap
        self.running: dict[Any, tuple[int, Task, Callable[[Any], None]]] = {}
        self.retried: set[int] = set()
        self.seq = 0
        self.bar = progress_bar(0, progress, "tasks")
        self.descs: dict[str, None] = {}

    def add(self, desc: str, task: Task, done: Callable[[Any], None]) -> None:
        if desc not in self.descs:
            self.descs[desc] = None
            self.bar.set_description(" + ".join(self.descs), refresh=False)
        heapq.heappush(self.ready, (-float(task.priority), self.seq, task, done))
        self.seq += 1
        self.bar.total += 1  # shown at the next update

    def run(self) -> None:
        ex, limit = self.ex, self.ex.workers + self.ex.prefetch
        try:
            while self.ready or self.running:
                while self.ready and len(self.running) < limit:
                    _, seq, task, done = heapq.heappop(self.ready)
                    self.running[ex._submit(task)] = (seq, task, done)
                for fut in ex._wait(list(self.running)):
                    seq, task, done = self.running.pop(fut)
                    try:
                        result = ex._result(fut)
                    except Exception as exc:
                        if seq in self.retried:
                            raise TaskFailed(task, exc) from exc
                        self.retried.add(seq)
                        log.warning("task %s failed (%s: %s); retrying once", task.name,
                                    type(exc).__name__, exc)
                        self.running[ex._submit(task)] = (seq, task, done)
                        continue
                    self.bar.update(1)
                    done(result)  # may make further steps ready
        except BaseException as exc:
            ex._cancel(list(self.running), interrupted=isinstance(exc, KeyboardInterrupt))
            raise
        finally:
            self.bar.close()

    def start(self, plan: Plan, deliver: Callable[[Any], None]) -> None:
        """Advance ``plan`` to its first step that waits for work; ``deliver`` gets its return value."""
        self._advance(plan, None, deliver)

    def _advance(self, plan: Plan, value: Any, deliver: Callable[[Any], None]) -> None:
        while True:
            try:
                step = plan.send(value)
            except StopIteration as stop:
                deliver(stop.value)
                return
            if isinstance(step, Parallel):
                subs, value = list(step.plans), []
            else:
                desc, todo = step
                subs, value = list(todo), []
            if not subs:
                continue
            out: list[Any] = [None] * len(subs)
            left = [len(subs)]

            def got(i: int, v: Any, out: list[Any] = out, left: list[int] = left, plan: Plan = plan) -> None:
                out[i] = v
                left[0] -= 1
                if left[0] == 0:
                    self._advance(plan, out, deliver)

            for i, sub in enumerate(subs):
                if isinstance(step, Parallel):
                    self.start(sub, lambda v, i=i, got=got: got(i, v))
                else:
                    self.add(desc, sub, lambda v, i=i, got=got: got(i, v))
            return


def run_plans(ex: Executor, plans: Sequence[Plan], progress: bool = False) -> list[Any]:
    """Every plan's return value. Each plan advances on its own (a step's tasks start when it is
    reached) and gets its results in its own task order, whatever the completion order: the serial
    result. Ready tasks start by :attr:`Task.priority`."""
    out: list[Any] = [None] * len(plans)
    sched = _Scheduler(ex, progress)
    for i, plan in enumerate(plans):
        sched.start(plan, lambda v, i=i: out.__setitem__(i, v))
    sched.run()
    return out


def make_executor(kind: str = "serial", workers: int | None = None, address: str | None = None) -> Executor:
    """``serial``, ``process`` (``workers`` local processes, default all cores) or ``ray`` (``address``:
    join that cluster; otherwise a local Ray with ``workers`` CPUs)."""
    if kind == "serial":
        return SerialExecutor()
    if kind == "process":
        return ProcessExecutor(workers)
    if kind == "ray":
        return RayExecutor(workers, address)
    raise ValueError(f"unknown executor {kind!r} (known: {', '.join(EXECUTORS)})")
