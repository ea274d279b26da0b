"""The executors: serial, a local process pool and a local Ray give the same evaluation JSON byte for byte;
a failing task is retried once, then named with its inputs; results come back in task order."""

from __future__ import annotations

import time

import pytest

from app.eval_tables import results_json
from app.evaluate import Case, EvalConfig, evaluate, truth_displacements
from app.executor import ProcessExecutor, SerialExecutor, Task, TaskFailed, make_executor
from recordings.gnss_model import GnssErrorModel

CFG = EvalConfig(variants=("ekf", "wekf-rel"), seeds=2, r_scales=(1.0, 100.0), outage_lengths=(5.0,),
                 outage_positions=2, outage_settle_s=10.0,
                 gnss=GnssErrorModel(rate_hz=5.0, sigma_h=2.0, sigma_v=3.0))


@pytest.fixture(scope="module")
def suite() -> tuple[list[Case], list[Case], str]:
    """Two short simulated test drives and one validation drive, and the serial run's JSON."""
    from recordings.simulate import SimConfig, simulate
    from recordings.trajectories import single

    traj = single("weave", speed=1.0, amplitude=0.6, period=6.0)
    recs = [simulate(SimConfig(trajectory=traj, duration=40.0, seed=s, imu_ids=("RL",), name=f"drive-{s}"))
            for s in (3, 4, 5)]
    cases = [Case(r, truth_displacements(r, "RL", 0.2, 0.01, seed=i), "RL") for i, r in enumerate(recs)]
    test, val = cases[:2], cases[2:]
    return test, val, results_json(evaluate(test, val, CFG, progress=False, title="suite"))


def _run(suite: tuple, ex: object) -> str:
    test, val, _ = suite
    return results_json(evaluate(test, val, CFG, progress=False, title="suite", executor=ex))  # type: ignore


def _square_after(x: int, *, wait_s: float) -> int:
    time.sleep(wait_s)
    return x * x


def _fails(tag: str, *, calls: list) -> None:
    calls.append(tag)
    raise ValueError(f"bad input {tag}")


def _first_len(obj: list, *, k: int) -> int:
    return len(obj) + k


def _fake_train(recs: list) -> tuple:
    """A picklable stand-in for a network training: what it was trained on."""
    return tuple(r.name for r in recs)


def test_serial_retries_once_then_names_the_task_and_its_inputs() -> None:
    calls: list[str] = []
    ex = SerialExecutor()
    with pytest.raises(TaskFailed) as info:
        ex.map([Task("ok", _square_after, (), {"x": 3, "wait_s": 0.0}),
                Task("the bad one", _fails, (), {"tag": "x7", "calls": calls})])
    assert calls == ["x7", "x7"]  # tried, retried once, then reported
    msg = str(info.value)
    assert "'the bad one'" in msg and "tag='x7'" in msg and "ValueError: bad input x7" in msg
    assert info.value.task.name == "the bad one"


def test_shared_objects_are_shipped_once_and_resolved() -> None:
    big = list(range(1000))
    ex = SerialExecutor()
    h = ex.share(big, "big")
    assert ex.share(big) is h
    assert ex.map([Task(f"t{k}", _first_len, (h,), {"k": k}) for k in range(3)]) == [1000, 1001, 1002]


def test_evaluation_task_that_raises_is_reported_with_its_inputs(suite: tuple) -> None:
    from dataclasses import replace

    test, val, _ = suite
    broken = Case(replace(test[0].recording, truth=None, name="no-truth"), test[0].displacements, "RL")
    with pytest.raises(TaskFailed) as info:
        evaluate([broken], val, CFG, progress=False, chosen_r={"wekf-rel": 1.0})
    msg = str(info.value)
    assert "'ekf on no-truth (IMU RL, seed 0, K 1)'" in msg and "shared: 'no-truth'" in msg
    assert "imu='RL'" in msg and "seed=0" in msg and "truth" in msg


@pytest.mark.slow
def test_process_pool_matches_serial_byte_for_byte(suite: tuple) -> None:
    with ProcessExecutor(2) as ex:
        assert _run(suite, ex) == suite[2]
        # completion order is not task order: the first task finishes last
        tasks = [Task(f"sq{k}", _square_after, (), {"x": k, "wait_s": 0.4 * (k == 0)}) for k in range(4)]
        assert ex.map(tasks) == [0, 1, 4, 9]
        # the workers load the filter kernels from numba's disk cache (compiled by the serial run above)
        from app.kernel_cache import kernels_need_compiling

        assert ex.map([Task("kernel cache", kernels_need_compiling)]) == [False]
        calls: list[str] = []
        with pytest.raises(TaskFailed, match="'worker failure'.*tag='w'"):
            ex.map([Task("worker failure", _fails, (), {"tag": "w", "calls": calls})])
        assert len(list(ex._dir.iterdir())) == 6  # 3 recordings + their 3 fix sets, each spilled once
        # trainings are tasks too, side by side, on the recordings already shipped
        from app.study import train_networks

        recs = [c.recording for c in (*suite[0], *suite[1])]
        nets = train_networks(ex, [("a", recs[:2]), ("b", recs[1:])], _fake_train)
        assert nets == [("drive-3", "drive-4"), ("drive-4", "drive-5")]
        assert len(list(ex._dir.iterdir())) == 6


@pytest.mark.slow
def test_local_ray_matches_serial_byte_for_byte(suite: tuple) -> None:
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install -e '.[ray]')")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        ex = make_executor("ray")
        assert ex.workers == 2
        assert _run(suite, ex) == suite[2]
        with pytest.raises(TaskFailed, match="'ray failure'.*tag='r'"):
            ex.map([Task("ray failure", _fails, (), {"tag": "r", "calls": []})])
        ex.close()
        assert ray.is_initialized()  # a Ray it did not start is left running
    finally:
        ray.shutdown()


class _TwoWorkers(SerialExecutor):
    """Two "workers" in this process: at most two tasks submitted, the oldest one finishes first; logs
    every submission and completion (a deterministic stand-in for a pool of equal tasks)."""

    def __init__(self) -> None:
        super().__init__()
        self.workers = 2
        self.log: list[tuple[str, str]] = []

    def _submit(self, task: Task) -> object:
        self.log.append(("submit", task.name))
        return super()._submit(task)

    def _wait(self, pending: list) -> list:
        done = super()._wait(pending)
        self.log.append(("done", done[0].task.name))
        return done


def test_priority_orders_ready_tasks_and_results_stay_in_task_order() -> None:
    ex = _TwoWorkers()
    tasks = [Task(f"t{k}", _square_after, (), {"x": k, "wait_s": 0.0}, priority=p)
             for k, p in enumerate((1.0, 5.0, 3.0, 5.0))]
    assert ex.map(tasks) == [0, 1, 4, 9]
    assert [n for what, n in ex.log if what == "submit"] == ["t1", "t3", "t2", "t0"]  # ties: task order


def test_runs_without_wminet_start_beside_the_r_sweep(monkeypatch: pytest.MonkeyPatch) -> None:
    """The test runs that do not need the sweep's K are submitted while it runs, those that do only after
    it; the result is the serial one, runs in the serial order."""
    from types import SimpleNamespace

    import numpy as np

    import app.evaluate as ev

    def fake_run(case: Case, variant: str, cfg: EvalConfig, *, seed: int = 0, r_scale: float = 1.0,
                 outages: object = (), keep_series: bool = False) -> ev.ScoredRun:
        p = 1.0 + 0.1 * seed + (np.log10(r_scale) - 1.0) ** 2 + (variant == "ekf")
        return ev.ScoredRun(variant, case.name, seed, r_scale, p, p, 100.0, 10, imu=case.imu_id)

    monkeypatch.setattr(ev, "run_variant", fake_run)
    monkeypatch.setattr(ev, "_filter_start", lambda case, cfg: 0.0)
    monkeypatch.setattr(ev, "regnss", lambda rec, model, seed: rec)
    rec = [SimpleNamespace(name=f"d{k}", truth=SimpleNamespace(t=np.array([0.0, 100.0 + k])))
           for k in range(3)]
    test, val = [Case(r, object(), "RL") for r in rec[:2]], [Case(rec[2], object(), "RL")]  # type: ignore
    cfg = EvalConfig(variants=("ekf", "wekf-rel"), seeds=2, r_scales=(1.0, 10.0, 100.0), outage_lengths=())
    ref = evaluate(test, val, cfg, progress=False, executor=SerialExecutor())
    ex = _TwoWorkers()
    res = evaluate(test, val, cfg, progress=False, executor=ex)
    assert results_json(res) == results_json(ref) and res.chosen_r == {"wekf-rel": 10.0}
    assert [(r.recording, r.seed, r.variant) for r in res.runs] == [
        (c.name, s, v) for c in test for s in range(2) for v in ("ekf", "wekf-rel")]
    last_sweep = max(i for i, (what, n) in enumerate(ex.log) if what == "done" and n.startswith("R sweep"))
    before = [n for what, n in ex.log[:last_sweep] if what == "submit" and not n.startswith("R sweep")]
    assert before and all(n.startswith("ekf on") for n in before)
    assert sum(what == "submit" and n.startswith("wekf-rel on") for what, n in ex.log[last_sweep:]) == 4
    assert ex.log[0][1].startswith("R sweep") and ex.log[1][1].startswith("R sweep")  # critical path first
