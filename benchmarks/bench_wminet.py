"""Benchmark: WMINet inference on a 10-minute recording, the old torch path vs the numpy path.

Usage: ``.venv/bin/python benchmarks/bench_wminet.py [--checkpoint PATH] [--threads N] [--repeat R]``.
Uses the shipped pretrained checkpoint if present (else an untrained default network) and a
10-minute simulated robot recording. All numbers come from this one run (CPU time, best of R):

1. forward pass over every window: the previous ``predict_windows`` (one torch call over all
   windows), torch in batches of ``TORCH_BATCH``, :class:`wminet.inference.NumpyWMINet` window by
   window, and its shared-stream path (``forward_windows``: what ``predict`` uses);
2. what ``wekf replay`` pays for WMINet in a fresh process: imports + checkpoint load + windows +
   forward, old (``import torch``, ``load_checkpoint``, torch forward) vs new
   (``load_inference_model`` + numpy forward, torch never imported). CPU of that region only
   (interpreter start-up and reading the recording excluded).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from wminet.inference import TORCH_BATCH, NumpyWMINet, load_inference_model, predict_windows  # noqa: E402
from wminet.windows import make_windows  # noqa: E402

PRETRAINED = REPO / "wminet" / "checkpoints" / "wminet_rosbot_sim.pt"

# Child process: the WMINet part of a replay's setup, timed from its first import on.
_CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, {repo!r})
from recordings import load
rec = load({rec!r})
def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
c0, t0 = cpu(), time.perf_counter()
if {mode!r} == "old":
    import numpy as np
    import torch
    torch.set_num_threads({threads})
    from wminet.checkpoint import load_checkpoint
    from wminet.windows import make_windows
    model, _ = load_checkpoint({ck!r})
    ws = make_windows(rec, model.config, targets=False)
    with torch.inference_mode():  # the previous predict_windows: one call over all windows
        d, _ = model(torch.from_numpy(np.ascontiguousarray(ws.x, dtype=np.float32)))
    n = len(d)
else:
    from wminet.inference import predict
    n = len(predict({ck!r}, rec))
print(json.dumps(dict(cpu=cpu() - c0, wall=time.perf_counter() - t0, n=n, torch="torch" in sys.modules)))
"""


def ten_minute_recording():
    from recordings.simulate import SimConfig, simulate

    return simulate(SimConfig(duration=600.0))


def _best_cpu(fn, repeat: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        c0 = time.process_time()
        out = fn()
        best = min(best, time.process_time() - c0)
    return best, out


def _child(mode: str, rec_path: Path, ck: Path, threads: int, repeat: int) -> dict:
    code = _CHILD.format(repo=str(REPO), rec=str(rec_path), ck=str(ck), mode=mode, threads=threads)
    runs = []
    for _ in range(repeat):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    return min(runs, key=lambda r: r["cpu"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--checkpoint", type=Path, default=PRETRAINED)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    import torch

    from wminet.checkpoint import load_checkpoint, save_checkpoint
    from wminet.config import WMINetConfig
    from wminet.model import WMINet, n_parameters

    torch.set_num_threads(a.threads)
    with tempfile.TemporaryDirectory() as tmp:
        ck = a.checkpoint
        if not ck.is_file():
            ck = save_checkpoint(WMINet(WMINetConfig()), Path(tmp) / "untrained.pt")
        model, _ = load_checkpoint(ck)
        nm = load_inference_model(ck)
        rec = ten_minute_recording()
        print(f"model: {ck} ({n_parameters(model)} parameters); recording: {rec.duration:.0f} s simulated; "
              f"torch threads {a.threads}; CPU seconds, best of {a.repeat}")
        t_win, ws = _best_cpu(lambda: make_windows(rec, model.config, targets=False), a.repeat)
        x = np.ascontiguousarray(ws.x, dtype=np.float32)

        def torch_one_call():
            with torch.inference_mode():
                return model(torch.from_numpy(x))[0].double().numpy()

        t_old, d_old = _best_cpu(torch_one_call, a.repeat)
        t_tb, (d_tb, _) = _best_cpu(lambda: predict_windows(model, ws), a.repeat)
        t_npw, (d_npw, _) = _best_cpu(lambda: nm(x), a.repeat)
        t_np, (d_np, _) = _best_cpu(lambda: predict_windows(nm, ws), a.repeat)
        scale = float(np.abs(d_old).max())
        print(f"windows: {len(ws)} x {model.config.window_samples} samples; make_windows {t_win:.3f} s")
        print(f"forward, torch one call (old)     {t_old:.3f} s")
        print(f"forward, torch batches of {TORCH_BATCH}     {t_tb:.3f} s  ({t_old / t_tb:.2f}x vs old)")
        print(f"forward, numpy per window         {t_npw:.3f} s  ({t_old / t_npw:.2f}x vs old); max |numpy - "
              f"torch| {np.abs(d_npw - d_old).max():.2g} m of max {scale:.2g} m")
        print(f"forward, numpy shared stream      {t_np:.3f} s  ({t_old / t_np:.2f}x vs old, "
              f"{t_npw / t_np:.2f}x vs per window); max |numpy - torch| {np.abs(d_np - d_old).max():.2g} m")
        assert isinstance(nm, NumpyWMINet) and np.all(np.isfinite(d_np))

        from recordings import save

        rec_path = Path(tmp) / "rec600.wekf"
        save(rec, rec_path)
        old = _child("old", rec_path, ck, a.threads, a.repeat)
        new = _child("new", rec_path, ck, a.threads, a.repeat)
        print("replay's WMINet part in a fresh process (imports + load + windows + forward):")
        print(f"  old (torch): CPU {old['cpu']:.2f} s, wall {old['wall']:.2f} s")
        print(f"  new (numpy): CPU {new['cpu']:.2f} s, wall {new['wall']:.2f} s, "
              f"torch imported: {new['torch']}")
        print(f"  ratio old / new CPU: {old['cpu'] / new['cpu']:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
