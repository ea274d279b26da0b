"""``wekf export``: TUM / KITTI / CSV trajectories of the runs, checked with evo as a user runs it.

evo's APE (no alignment) must equal the project's RMSE at the same epochs: its 2D form
(``--project_to_plane xy``) the horizontal one, its default 3D form the 3D one. The PRMSE replay / export
print is scored on a uniform truth grid (:mod:`app.scoring`): close to it on a run without holes.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from bagfactory import map_text, write_ros2

from app.cli import main
from filters.metrics import interp_positions, prmse
from recordings.conventions import quat_to_dcm
from recordings.default import default_recording
from recordings.ops import slice_time

EVO_APE = Path(sys.executable).parent / "evo_ape"


def _tum(path: Path) -> np.ndarray:
    return np.loadtxt(path, ndmin=2)


def _evo_rmse(gt: Path, est: Path, *extra: str) -> float:
    out = subprocess.run([str(EVO_APE), "tum", str(gt), str(est), *extra], capture_output=True, text=True,
                         check=True, timeout=120).stdout
    return float(re.search(r"rmse\s+([0-9.]+)", out).group(1))


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, float]:
    """The bundled default recording's ekf run exported as TUM; returns (dir, printed PRMSE)."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("tum")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["export", "--runs", "ekf", "--out", str(out)]) == 0
    printed = float(re.search(r"ekf: PRMSE ([0-9.]+) m", buf.getvalue()).group(1))
    return out, printed


def test_tum_files_and_evo_equals_prmse(exported: tuple[Path, float]) -> None:
    out, printed = exported
    assert sorted(p.name for p in out.iterdir()) == ["ekf.tum", "gt.tum"]  # nothing half-written left
    gt, est = _tum(out / "gt.tum"), _tum(out / "ekf.tum")
    assert gt.shape[1] == est.shape[1] == 8
    np.testing.assert_allclose(np.linalg.norm(est[:, 4:], axis=1), 1.0, atol=1e-8)
    # every run epoch has a truth row with exactly its stamp (evo pairs them one to one)
    assert np.isin(est[:, 0], gt[:, 0]).all()
    p_true = interp_positions(gt[:, 0], gt[:, 1:4], est[:, 0])
    ours_2d, ours_3d = prmse(p_true, est[:, 1:4]), prmse(p_true, est[:, 1:4], horizontal=False)
    assert ours_2d == pytest.approx(printed, rel=0.1)  # epochs vs the uniform grid, no holes in this run
    evo_2d = _evo_rmse(out / "gt.tum", out / "ekf.tum", "--project_to_plane", "xy")
    evo_3d = _evo_rmse(out / "gt.tum", out / "ekf.tum")
    assert evo_2d == pytest.approx(ours_2d, abs=0.01)
    assert evo_3d == pytest.approx(ours_3d, abs=0.01)
    assert evo_3d > evo_2d + 0.5  # on this drive the filter's height error dominates evo's default (3D)


def test_kitti_and_csv(tmp_path: Path) -> None:
    assert main(["export", "--runs", "ekf", "--format", "kitti", "--out", str(tmp_path)]) == 0
    gt, est = np.loadtxt(tmp_path / "gt.kitti"), np.loadtxt(tmp_path / "ekf.kitti")
    assert gt.shape == est.shape and gt.shape[1] == 12  # KITTI pairs by line: same epochs
    R = est.reshape(-1, 3, 4)[:, :, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-6)
    assert main(["export", "--runs", "ekf", "--format", "csv", "--out", str(tmp_path)]) == 0
    import csv

    with open(tmp_path / "ekf.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == "t,x,y,z,qw,qx,qy,qz,vx,vy,vz,P_xx,P_xy,P_xz,P_yy,P_yz,P_zz".split(",")
    P = np.array([[float(r[k]) for k in ("P_xx", "P_xy", "P_yy")] for r in rows])
    assert (P[:, 0] > 0).all() and (P[:, 2] > 0).all() and (P[:, 0] * P[:, 2] >= P[:, 1] ** 2).all()
    v = np.array([[float(r[k]) for k in ("vx", "vy")] for r in rows])
    assert 0.3 < np.median(np.hypot(v[:, 0], v[:, 1])) < 2.0  # the robot drives at ~1 m/s


def test_kitti_poses_match_tum(tmp_path: Path) -> None:
    assert main(["export", "--runs", "ekf", "--at", "truth", "--out", str(tmp_path)]) == 0
    assert main(["export", "--runs", "ekf", "--format", "kitti", "--out", str(tmp_path)]) == 0
    tum, kitti = _tum(tmp_path / "ekf.tum"), np.loadtxt(tmp_path / "ekf.kitti").reshape(-1, 3, 4)
    assert tum.shape[0] == kitti.shape[0]
    np.testing.assert_allclose(kitti[:, :, 3], tum[:, 1:4], atol=1e-6)
    q = tum[:, [7, 4, 5, 6]]
    np.testing.assert_allclose(kitti[:, :, :3], quat_to_dcm(q), atol=1e-6)


@pytest.mark.slow
def test_export_from_rrd(tmp_path: Path, exported: tuple[Path, float]) -> None:
    rrd = tmp_path / "r.rrd"
    assert main(["replay", "--runs", "ekf", "--rrd", str(rrd)]) == 0
    assert main(["export", str(rrd), "--out", str(tmp_path / "x")]) == 0
    est, ref = _tum(tmp_path / "x" / "ekf.tum"), _tum(exported[0] / "ekf.tum")
    # the .rrd's position markers are the run's epochs decimated to at most 20 Hz (the aligning span
    # records an epoch per wheel-speed update, faster than that): each is one of the API's epochs, with
    # its position, and no two are more than a GNSS period (0.2 s) apart
    k = np.searchsorted(ref[:, 0], est[:, 0])
    k = np.clip(k, 0, ref.shape[0] - 1)
    np.testing.assert_allclose(est[:, 0], ref[k, 0], atol=1e-6)
    assert est.shape[0] >= 0.8 * ref.shape[0]
    assert np.diff(est[:, 0]).max() <= 0.2 + 1e-6
    np.testing.assert_allclose(est[:, 1:3], ref[k, 1:3], atol=1e-3)  # float32 in the .rrd
    assert (est[:, 3] == 0).all()  # horizontal only
    # truth only at the 1 s track-piece ends: evo pairs one epoch in five, so its number is the PRMSE of
    # that sample, near the PRMSE, not equal (the GNSS-only epochs before the heading alignment scatter
    # by the fix noise, 2.5 m here: a 1-in-5 sample of them moves the RMS by several percent)
    evo = _evo_rmse(tmp_path / "x" / "gt.tum", tmp_path / "x" / "ekf.tum", "--t_max_diff", "0.06")
    assert evo == pytest.approx(exported[1], rel=0.1)
    with pytest.raises(SystemExit, match="csv needs a recording"):
        main(["export", str(rrd), "--format", "csv", "--out", str(tmp_path / "y")])


@pytest.mark.slow
def test_bag_replays_and_exports_in_one_command(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    rec = slice_time(default_recording(), 0.0, 30.0)
    bag = write_ros2(rec, tmp_path / "drive", "mcap")
    (tmp_path / "robot.toml").write_text(map_text(rec))
    m = str(tmp_path / "robot.toml")
    assert main(["replay", str(bag), "--map", m, "--runs", "ekf", "--rrd", str(tmp_path / "d.rrd")]) == 0
    replayed = float(re.search(r"ekf: PRMSE ([0-9.]+) m", capsys.readouterr().out).group(1))
    assert (tmp_path / "d.rrd").stat().st_size > 100_000
    assert main(["export", str(bag), "--map", m, "--runs", "ekf", "--out", str(tmp_path / "t")]) == 0
    exported = float(re.search(r"ekf: PRMSE ([0-9.]+) m", capsys.readouterr().out).group(1))
    assert exported == replayed < 5.0  # the same run scored by the same function (app.scoring)
    evo_2d = _evo_rmse(tmp_path / "t" / "gt.tum", tmp_path / "t" / "ekf.tum", "--project_to_plane", "xy")
    gt, est = _tum(tmp_path / "t" / "gt.tum"), _tum(tmp_path / "t" / "ekf.tum")
    at_epochs = prmse(interp_positions(gt[:, 0], gt[:, 1:4], est[:, 0]), est[:, 1:4])
    assert evo_2d == pytest.approx(at_epochs, abs=0.01)  # evo pairs the filter epochs, as we do here
