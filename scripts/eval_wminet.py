"""WMINet evaluation: per-window displacement error and WMINet-only dead-reckoning TDE vs a physics
baseline (wheel spin x radius, heading from the chassis gyro).

Two modes:

- ``--sim CKPT [CKPT ...]``: the 2 held-out simulated periodic trajectories (``periodic_dataset("test")``),
  simulated with the skid-steer slip (the default, ``recordings.sim_slip.SkidSlipModel``) and/or with
  exact rolling (``--skid-slip on|off|both``, default both).
- ``--wid DIR``: trains a WMINet on WID trials 02/04/06 (fixed epochs, no validation set: there are
  only three training trials) into a temporary folder (never committed) and evaluates on trial 08.

Dead reckoning starts at the truth position / yaw of the first window and uses nothing else.
"WMINet (own heading)" turns with the heading change implied by the two predicted wheel
displacements; "WMINet + gyro heading" rotates the body-frame displacements with the baseline's
gyro heading (same heading source as the baseline, so only the displacement model differs).
``base_wheel_tde`` is the physics baseline without the chassis gyro (heading from the two wheels'
spin difference over the track, i.e. assuming rolling): the counterpart of "own heading".

Usage::

    .venv/bin/python scripts/eval_wminet.py --sim wminet/checkpoints/wminet_rosbot_sim.pt
    nice -n 10 .venv/bin/python scripts/eval_wminet.py --wid ../shared/data/wid-car --frame v
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from wminet.checkpoint import load_checkpoint  # noqa: E402
from wminet.deadreckon import dead_reckon, physics_baseline, prmse_tde, truth_midpoint  # noqa: E402
from wminet.inference import predict  # noqa: E402
from wminet.model import WMINet  # noqa: E402
from wminet.windows import make_windows  # noqa: E402


def window_errors(model: WMINet, rec) -> dict[str, float]:
    """Per-sub-interval and per-window displacement errors against truth [m]."""
    pr = predict(model, rec)
    ws = make_windows(rec, model.config)
    sel = np.searchsorted(pr.t_start[:, 0], ws.t_start[:, 0])
    d, y = pr.displacement[sel], ws.target
    e_sub = np.linalg.norm(d - y, axis=-1)  # (W, n_sub, 2)
    e_win = np.linalg.norm(d.sum(1) - y.sum(1), axis=-1)  # (W, 2)
    mag = np.linalg.norm(y.sum(1), axis=-1)
    per_k = np.sqrt(np.mean(e_sub**2, axis=(0, 2)))
    return {
        "sub_rmse_by_k_mm": " ".join(f"{1e3 * v:.1f}" for v in per_k),
        "sub_rmse_m": float(np.sqrt(np.mean(e_sub**2))),
        "win_rmse_m": float(np.sqrt(np.mean(e_win**2))),
        "win_mean_m": float(e_win.mean()),
        "win_rel_pct": float(100 * e_win.sum() / max(mag.sum(), 1e-9)),
    }


def aligned_yaw0(rec, cfg, t0: float) -> float:
    """Initial yaw shared by all dead-reckoning variants.

    Truth yaw from a GNSS course is poorly defined at standstill (WID trials start parked; trial 08's
    held standstill yaw is ~6 deg off), so take the truth yaw at the first epoch with more than half
    the maximum speed and carry it back to ``t0`` with the gyro heading change (initial alignment).
    """
    tr = rec.truth
    speed = np.linalg.norm(np.gradient(tr.p_n[:, :2], tr.t, axis=0), axis=1)
    t_ref = float(tr.t[np.argmax(speed > 0.5 * speed.max())])
    tm = truth_midpoint(rec, cfg, np.array([t0, t_ref]))
    g, _ = physics_baseline(rec, cfg, tm.p_n[0], 0.0, np.array([t0, t_ref]))
    return float(tm.yaw[1] - (g.yaw[1] - g.yaw[0]))


def evaluate(model: WMINet, rec) -> dict[str, float | str]:
    cfg = model.config
    pr = predict(model, rec)
    t0 = pr.t_start[0, 0]
    tm0 = truth_midpoint(rec, cfg, np.array([t0]))
    p0, yaw0 = tm0.p_n[0], aligned_yaw0(rec, cfg, t0)
    dr = dead_reckon(pr, p0, yaw0)
    truth = truth_midpoint(rec, cfg, dr.t)
    base, source = physics_baseline(rec, cfg, p0, yaw0, dr.t)
    out: dict[str, float | str] = {"name": rec.name, "frame": cfg.frame, "heading_source": source}
    prmse, tde, dist = prmse_tde(dr.p_n, truth.p_n)
    out |= {"path_m": dist, "wminet_prmse": prmse, "wminet_tde": tde}
    if cfg.frame == "v":
        dg = dead_reckon(pr, p0, yaw0, heading=(base.t, base.yaw))
        out["wminet_gyro_prmse"], out["wminet_gyro_tde"], _ = prmse_tde(dg.p_n, truth.p_n)
    out["base_prmse"], out["base_tde"], _ = prmse_tde(base.p_n, truth.p_n)
    # the same without the chassis gyro: heading from the two wheels' spin difference (rolling model)
    no_gyro = replace(rec, imus={k: v for k, v in rec.imus.items() if rec.platform.imu(k).role != "chassis"})
    base_w, _ = physics_baseline(no_gyro, cfg, p0, yaw0, dr.t)
    out["base_wheel_prmse"], out["base_wheel_tde"], _ = prmse_tde(base_w.p_n, truth.p_n)
    out |= window_errors(model, rec)
    return out


def print_table(rows: list[dict]) -> None:
    keys = [
        "name",
        "frame",
        "path_m",
        "wminet_prmse",
        "wminet_tde",
        "wminet_gyro_prmse",
        "wminet_gyro_tde",
        "base_prmse",
        "base_tde",
        "base_wheel_tde",
        "sub_rmse_m",
        "sub_rmse_by_k_mm",
        "win_rmse_m",
        "win_rel_pct",
    ]
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for r in rows:
        cells = []
        for k in keys:
            v = r.get(k, "")
            cells.append(f"{v:.3f}" if isinstance(v, float) else str(v))
        print("| " + " | ".join(cells) + " |")
    for k in ("wminet_tde", "wminet_gyro_tde", "base_tde", "base_wheel_tde"):
        vals = [r[k] for r in rows if k in r]
        if vals:
            print(f"mean {k}: {np.mean(vals):.2f} %")
    print(f"heading source of the baseline: {rows[0]['heading_source']}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim", nargs="+", type=Path, metavar="CKPT", help="evaluate checkpoints on sim:test")
    ap.add_argument("--wid", type=Path, metavar="DIR", help="train on WID 02/04/06, evaluate on 08")
    ap.add_argument("--frame", choices=("n", "v"), default="v", help="WID model output frame")
    ap.add_argument("--epochs", type=int, default=30, help="WID training epochs")
    ap.add_argument("--max-minutes", type=float, default=None, help="WID training time cap")
    ap.add_argument("--batch-size", type=int, default=32, help="WID training batch size")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(
        "--skid-slip",
        choices=("on", "off", "both"),
        default="both",
        help="simulate the test set with the skid-steer slip model, with exact rolling, or both",
    )
    a = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    import torch

    torch.set_num_threads(a.threads)
    if a.sim:
        from recordings.simulate import periodic_dataset, simulate

        variants = {"on": ["on"], "off": ["off"], "both": ["on", "off"]}[a.skid_slip]
        sets = {
            v: [simulate(c if v == "on" else replace(c, skid_slip=None)) for c in periodic_dataset("test")]
            for v in variants
        }
        for ck in a.sim:
            model, meta = load_checkpoint(ck)
            for v, recs in sets.items():
                print(
                    f"\n## {ck} (frame {model.config.frame}, trained on {len(meta.get('trained_on', []))} "
                    f"trajectories, best epoch {meta.get('best_epoch', -1) + 1}); test set skid slip {v}"
                )
                print_table([evaluate(model, r) for r in recs])
    if a.wid:
        from recordings.io import load
        from wminet.config import WMINetConfig
        from wminet.train import TrainConfig, train

        train_recs = [load(a.wid / f"trial{n}") for n in ("02", "04", "06")]
        test = load(a.wid / "trial08")
        cfg = WMINetConfig(frame=a.frame)
        sets = [make_windows(r, cfg) for r in train_recs]
        res = train(
            sets,
            [],
            cfg,
            TrainConfig(
                epochs=a.epochs, patience=a.epochs, seed=0, batch_size=a.batch_size, max_minutes=a.max_minutes
            ),
            progress=False,
        )
        with tempfile.TemporaryDirectory() as tmp:  # the WID model is not kept
            from wminet.checkpoint import save_checkpoint

            model, _ = load_checkpoint(save_checkpoint(res.model, Path(tmp) / "wid.pt"))
        h = res.history[-1]
        print(
            f"\n## WID: trained on 02/04/06 ({sum(len(s) for s in sets)} windows, {len(res.history)} epochs, "
            f"final train rmse {h['train_rmse_m']:.3f} m per sub-interval), evaluated on 08"
        )
        print_table([evaluate(model, test)])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
