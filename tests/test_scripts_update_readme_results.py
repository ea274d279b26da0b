"""scripts/update_readme_results.py: the per-seed improvement table it computes from a suite's json."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _script():
    path = ROOT / "scripts" / "update_readme_results.py"
    spec = importlib.util.spec_from_file_location("update_readme_results", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_seed_improvement_averages_recordings_per_seed_then_seeds() -> None:
    # ekf: seed 0 avg 2.0, seed 1 avg 4.0; wekf: seed 0 avg 1.0 (+50 %), seed 1 avg 3.0 (+25 %).
    runs = [
        {"variant": v, "recording": r, "seed": s, "prmse": p}
        for v, s, r, p in [
            ("ekf", 0, "a", 1.0), ("ekf", 0, "b", 3.0), ("ekf", 1, "a", 4.0), ("ekf", 1, "b", 4.0),
            ("wekf", 0, "a", 0.5), ("wekf", 0, "b", 1.5), ("wekf", 1, "a", 3.0), ("wekf", 1, "b", 3.0),
        ]
    ]
    md = _script().seed_improvement({"runs": runs, "test": ["a", "b"], "chosen_r_scale": {"wekf": 10.0}})
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in md.splitlines() if line.startswith("| ") and "`" in line}
    ekf = next(v for k, v in rows.items() if "(`ekf`)" in k)
    wekf = next(v for k, v in rows.items() if "(`wekf`)" in k)
    assert ekf == ["-", "3.00 +- 1.41", "+0.0 +- 0.0"]
    # mean of 50 and 25 = 37.5, std (ddof 1) = 17.7; PRMSE mean 2.0, std 1.41
    assert wekf == ["10", "2.00 +- 1.41", "+37.5 +- 17.7"]
    assert "over 2 seeds" in md
