"""Soak: a long simulated recording replayed at full speed with the Rerun sink, memory sampled.

CI runs a 5-minute recording (``scripts/soak.py`` in a fresh subprocess, so RSS is that process's
alone) and checks RSS growth after warm-up against the stated bound (40 MB allocator noise + 150 MB
per recording hour: the engine keeps every epoch's history by design), and that the ``.rrd`` holds
every error row the engine produced (nothing lost). The full hour: ``scripts/soak.py --duration 3600``
(~3-4 min on a loaded 2-core machine; numbers in docs/reliability.md). ``WEKF_SOAK_S`` overrides the
CI duration.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from .helpers import count

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "soak.py"
SOAK_S = float(os.environ.get("WEKF_SOAK_S", "300"))


@pytest.mark.slow
def test_soak_engine_with_rerun_sink_memory_bounded_nothing_lost(tmp_path: Path) -> None:
    out = tmp_path / "soak.json"
    rrd = tmp_path / "soak.rrd"
    proc = subprocess.run([sys.executable, str(SCRIPT), "--duration", str(SOAK_S), "--json", str(out),
                           "--rrd", str(rrd), "--sample-s", "0.05"],
                          capture_output=True, text=True, timeout=900)
    assert out.exists(), proc.stderr[-3000:]
    res = json.loads(out.read_text())
    count("soak.recording_s", int(SOAK_S))
    count("soak.epochs", sum(res["epochs"].values()))
    Path(os.environ.get("WEKF_RELIABILITY_SOAK", os.devnull)).write_text(json.dumps(res, indent=1))
    assert res["samples"] >= 10
    assert res["data_lost"] is False and all(v == 0 for v in res["error_rows_missing_from_rrd"].values())
    # up to ~7 epochs per second of recording (2 Hz ticks + 5 Hz GNSS); the Tracker produces none while
    # it re-aligns its heading after declaring itself lost, so only a loose lower bound here
    assert sum(res["epochs"].values()) > 2.0 * SOAK_S
    assert rrd.exists() and rrd.stat().st_size > 1e6
    assert res["growth_mb"] < res["bound_mb"], res
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="defect: every engine generation (backward seek / restart) leaves "
                   "~1 MB RSS behind with a Rerun file sink (~2.2 MB with the serve gRPC proxy) although no "
                   "Python object survives (gc: one RecordingStream, one RerunLogger alive): rerun-sdk 0.41 "
                   "internals or allocator; many seeks in a long serve session grow memory without bound")
def test_generations_do_not_accumulate_memory(tmp_path: Path) -> None:
    import numpy as np
    import psutil
    import rerun as rr

    from .test_servers import _session

    streams: list = []

    def factory(g: int):  # noqa: ANN202
        rec = rr.RecordingStream("wekf", recording_id=f"gen-{g}")
        rec.save(tmp_path / f"g{g}.rrd")
        if streams:
            streams[-1].flush(timeout_sec=2.0)
            streams[-1].disconnect()
        streams[:] = [rec]
        return rec

    eng = _session(20.0).engine(rerun_factory=factory)
    eng.seek_now(eng.t_start + 15.0)
    proc = psutil.Process()
    rss = []
    for k in range(30):
        eng.seek_now(eng.t_start + 14.0 + 0.5 * (k % 2))  # backward: a new generation each time
        rss.append(proc.memory_info().rss / 2**20)
    count("soak.generations", 30)
    per_gen = float(np.polyfit(np.arange(20), rss[10:], 1)[0])
    assert per_gen < 0.1, f"{per_gen:.2f} MB per generation"
