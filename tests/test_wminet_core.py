"""WMINet: config validation, windows and targets, model shapes, loss, checkpoints, inference."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from test_wminet_synth import synth_recording

from wminet.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from wminet.config import WMINetConfig
from wminet.inference import (
    NumpyWMINet,
    blas_threads,
    load_inference_model,
    predict,
    predict_windows,
    read_checkpoint_numpy,
)
from wminet.model import WMINet, n_parameters, wheel_separation, wminet_loss
from wminet.windows import (
    fit_normalization,
    imu_grid,
    make_windows,
    split_by_trajectory,
    truth_wheel_positions,
    wheel_centres_v,
)

# --- config -------------------------------------------------------------------------------------


def test_default_config_gives_5hz_windows_of_five_sub_intervals():
    c = WMINetConfig()
    assert (c.window_samples, c.sub_samples, c.stride_samples) == (120, 24, 24)
    assert c.n_outputs == 20 and c.imu_ids == ("RL", "RR")
    assert 1.0 / c.stride_s == pytest.approx(5.0)


@pytest.mark.parametrize(
    "kw",
    [
        {"window_s": 1.005},  # 120.6 samples
        {"stride_s": 0.21},  # 25.2 samples
        {"n_sub": 7},  # 120 / 7 samples per sub-interval
        {"imu_rate_hz": 100.0, "window_s": 0.333},
        {"frame": "b"},
        {"imu_ids": ("RL", "RL")},
        {"distance_weight": -1.0},
    ],
)
def test_config_refuses_bad_values(kw):
    with pytest.raises(ValueError):
        WMINetConfig(**kw)


def test_config_dict_round_trip():
    c = WMINetConfig(frame="v", variance_head=True, imu_ids=("FL", "FR"), imu_rate_hz=100.0, stride_s=0.5)
    assert WMINetConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="unknown"):
        WMINetConfig.from_dict({**c.to_dict(), "bogus": 1})


# --- windows ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rec():
    return synth_recording(seed=3, duration=40.0, yaw0=0.7)


def test_window_shapes_and_times(rec):
    c = WMINetConfig()
    ws = make_windows(rec, c)
    n_expected = (len(rec.imus["RL"]) - c.window_samples) // c.stride_samples + 1
    # the last window ends one sample period after the last truth epoch: no target for it
    assert len(make_windows(rec, c, targets=False)) == n_expected
    n_expected -= 1
    assert len(ws) == n_expected
    assert ws.x.shape == (n_expected, 120, 12) and ws.x.dtype == np.float32
    assert ws.target.shape == (n_expected, 5, 2, 2)
    np.testing.assert_allclose(np.diff(ws.t_start[:, 0]), 0.2, atol=1e-9)
    np.testing.assert_allclose(ws.t_end - ws.t_start, 0.2, atol=1e-9)
    np.testing.assert_allclose(ws.t_start[:, 1:], ws.t_end[:, :-1])


def test_targets_are_truth_wheel_centre_displacements(rec):
    c = WMINetConfig(frame="n")
    ws = make_windows(rec, c)
    centres = wheel_centres_v(rec, c)
    # independent check: wheel centre = origin + R(yaw) center_v at the window's start and end
    w = 37
    tr = rec.truth
    ends = []
    for tt in (ws.t_start[w, 0], ws.t_end[w, -1]):
        yaw = np.interp(tt, tr.t, tr.yaw)
        p = np.array([np.interp(tt, tr.t, tr.p_n[:, 0]), np.interp(tt, tr.t, tr.p_n[:, 1])])
        R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        ends.append(p + (R @ centres[:, :2].T).T)
    np.testing.assert_allclose(ws.target[w].sum(axis=0), ends[1] - ends[0], atol=1e-9)
    # the truth targets satisfy the wheel-distance constraint exactly
    sep = wheel_separation(torch.from_numpy(ws.target), torch.from_numpy(ws.b0)).numpy()
    np.testing.assert_allclose(sep, 0.4, atol=1e-9)
    # the robot moves ~0.1 m per 0.2 s: targets are not trivially zero
    assert 0.03 < np.abs(ws.target).max() < 0.5


def test_v_frame_targets_are_n_targets_rotated_by_window_start_yaw(rec):
    wn = make_windows(rec, WMINetConfig(frame="n"))
    wv = make_windows(rec, WMINetConfig(frame="v"))
    c, s = np.cos(wn.yaw0), np.sin(wn.yaw0)
    R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    np.testing.assert_allclose(np.einsum("wij,wskj->wski", R, wv.target), wn.target, atol=1e-12)
    # forward motion: wheel forward displacement positive, lateral small in the first sub-interval
    assert np.all(wv.target[:, 0, :, 0] > 0)
    assert np.abs(wv.target[:, 0, :, 1]).max() < 0.2 * np.abs(wv.target[:, 0, :, 0]).max()
    np.testing.assert_allclose(wv.b0, [[0.0, -0.4]] * len(wv))


def test_grid_interpolates_offset_clocks_and_drops_gap_windows(rec):
    c = WMINetConfig()
    r2 = dataclasses.replace(rec, imus=dict(rec.imus))
    rr = rec.imus["RR"]
    shift = 0.5 / c.imu_rate_hz
    r2.imus["RR"] = dataclasses.replace(rr, t=rr.t + shift)
    t, x, gap = imu_grid(r2, c)
    assert t[0] == pytest.approx(shift)  # grid starts where both streams exist
    # column layout: f_s of IMU 0, f_s of IMU 1, w_s of IMU 0, w_s of IMU 1; RL lands between its samples
    np.testing.assert_allclose(x[:, 9], rr.w_s[: len(t), 0], atol=1e-12)
    rl = rec.imus["RL"]
    np.testing.assert_allclose(x[:-1, 0], 0.5 * (rl.f_s[:-1, 0] + rl.f_s[1:, 0])[: len(t) - 1], atol=1e-9)
    assert not gap.any()
    # cut 1 s out of the left stream: windows overlapping the hole are dropped, not filled
    rl = rec.imus["RL"]
    keep = (rl.t < 10.0) | (rl.t > 11.0)
    r3 = dataclasses.replace(
        rec,
        imus={**rec.imus, "RL": dataclasses.replace(rl, t=rl.t[keep], f_s=rl.f_s[keep], w_s=rl.w_s[keep])},
    )
    full, holed = make_windows(rec, c), make_windows(r3, c)
    lost = len(full) - len(holed)
    assert 5 <= lost <= 11
    assert not np.any((holed.t_start[:, 0] < 11.0) & (holed.t_end[:, -1] > 10.0))


def test_rate_mismatch_is_refused(rec):
    from recordings.model import RecordingError

    with pytest.raises(RecordingError, match="rate"):
        make_windows(rec, WMINetConfig(imu_rate_hz=100.0))
    with pytest.raises(RecordingError, match="IMU 'FL'"):
        make_windows(rec, WMINetConfig(imu_ids=("FL", "RR")))


def test_split_is_by_trajectory():
    names = [f"traj{i}" for i in range(10)]
    tr, va = split_by_trajectory(names, 0.2, seed=1)
    assert len(va) == 2 and len(tr) == 8 and not set(tr) & set(va)
    assert split_by_trajectory(names, 0.2, seed=1) == (tr, va)


def test_truth_positions_use_wheel_offsets(rec):
    c = wheel_centres_v(rec, WMINetConfig())
    pw, _ = truth_wheel_positions(rec, c, np.array([0.0]))
    np.testing.assert_allclose(np.linalg.norm(pw[0, 1] - pw[0, 0]), 0.4)


# --- model and loss -----------------------------------------------------------------------------


def test_model_shapes_and_size():
    torch.manual_seed(0)
    for vh in (False, True):
        m = WMINet(WMINetConfig(variance_head=vh))
        d, lv = m(torch.randn(7, 120, 12))
        assert d.shape == (7, 5, 2, 2)
        assert (lv is not None) == vh and (lv is None or lv.shape == (7, 5, 2, 2))
    assert n_parameters(m) < 1_000_000  # < 4 MB of float32
    with pytest.raises(ValueError, match="expects"):
        m(torch.randn(2, 100, 12))


def test_loss_distance_term_zero_for_truth_and_positive_otherwise(rec):
    ws = make_windows(rec, WMINetConfig(frame="v"))
    y, b0 = torch.from_numpy(ws.target), torch.from_numpy(ws.b0)
    track = torch.full((len(ws),), ws.track, dtype=torch.float64)
    loss, parts = wminet_loss(y, y, b0, track, 1.0)
    assert float(loss) == pytest.approx(0.0, abs=1e-12)
    bad = y.clone()
    bad[:, :, 1, 1] += 0.05  # right wheel drifts 5 cm left per sub-interval
    _, p0 = wminet_loss(bad, y, b0, track, 0.0)
    loss1, p1 = wminet_loss(bad, y, b0, track, 1.0)
    assert p1["dist_m2"] > 1e-3 and float(loss1) > p0["mse_m2"]


# --- checkpoint and inference --------------------------------------------------------------------


@pytest.fixture(scope="module")
def model(rec):
    cfg = WMINetConfig(frame="v", variance_head=True)
    torch.manual_seed(0)
    return WMINet(cfg, fit_normalization([make_windows(rec, cfg)]))


def test_checkpoint_round_trip(model, rec, tmp_path):
    p = save_checkpoint(model, tmp_path / "m.pt", meta={"note": "x"})
    m2, meta = load_checkpoint(p)
    assert meta == {"note": "x"} and m2.config == model.config and m2.normalization == model.normalization
    a, b = predict(model, rec), predict(m2, rec)
    np.testing.assert_array_equal(a.displacement, b.displacement)
    assert p.stat().st_size < 5e6
    assert not list(tmp_path.glob(".*.tmp"))  # atomic write leaves no temp file


def test_corrupted_truncated_foreign_checkpoints_refused(model, tmp_path):
    good = save_checkpoint(model, tmp_path / "good.pt")
    raw = good.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(raw[: len(raw) // 2])
    flipped = bytearray(raw)
    flipped[len(raw) // 2] ^= 0xFF
    (tmp_path / "flip.pt").write_bytes(bytes(flipped))
    (tmp_path / "text.pt").write_text("hello, not a model\n")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    torch.save({"config": WMINetConfig(), "model": model}, tmp_path / "pickle.pt")  # needs unpickling code
    obj = torch.load(good, weights_only=True)
    key = next(iter(obj["tensors"]))
    obj["tensors"][key] = obj["tensors"][key] + 1.0
    torch.save(obj, tmp_path / "tampered.pt")
    obj2 = torch.load(good, weights_only=True)
    obj2["version"] = 99
    torch.save(obj2, tmp_path / "future.pt")
    expect = {
        "trunc": "truncated",
        "flip": "truncated|digest|inconsistent",
        "text": "truncated",
        "foreign": "not a WMINet checkpoint",
        "pickle": "weights_only|Unsupported",
        "tampered": "digest",
        "future": "version",
        "missing": "no such file",
    }
    for name, msg in expect.items():
        with pytest.raises(CheckpointError, match=msg):
            load_checkpoint(tmp_path / f"{name}.pt")
        # the torch-free reader accepts none of them and hands each to torch's loader: same errors
        assert read_checkpoint_numpy(tmp_path / f"{name}.pt") is None
        with pytest.raises(CheckpointError, match=msg):
            load_inference_model(tmp_path / f"{name}.pt")


def test_inference_batch_equals_per_window(model, rec):
    pr = predict(model, rec)
    ws = make_windows(rec, model.config, targets=False)
    assert len(pr) == len(ws) and pr.frame == "v" and pr.imu_ids == ("RL", "RR")
    assert pr.variance is not None and np.all(pr.variance > 0)
    with torch.inference_mode():
        for w in (0, 11, len(ws) - 1):
            d, _ = model(torch.from_numpy(ws.x[w : w + 1]))
            np.testing.assert_allclose(pr.displacement[w], d[0].double().numpy(), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(pr.window_start, ws.t_start[:, 0])
    np.testing.assert_allclose(pr.window_displacement(0), pr.displacement[:, :, 0].sum(1))


# --- the numpy forward pass and the torch-free checkpoint reader ---------------------------------


@pytest.mark.parametrize(
    "kw",
    [
        {"frame": "v", "variance_head": True},  # the shipped layout, plus a variance head
        {"frame": "n", "kernel_t": 3, "head_stride_t": 1, "fuse_stride_t": 3},  # other taps / strides
        {"head_channels": (8, 12), "fuse_channels": 20, "kernel_t": 7, "head_stride_t": 3},
    ],
)
def test_numpy_forward_equals_torch(kw, rec):
    cfg = WMINetConfig(**kw)
    torch.manual_seed(1)
    model = WMINet(cfg, fit_normalization([make_windows(rec, cfg)])).eval()
    with torch.no_grad():  # non-zero biases, so a bias or flatten-order slip cannot cancel out
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    x1 = make_windows(rec, cfg, targets=False).x
    x = np.concatenate([x1, x1[::-1]])[:300]  # 300 windows: two numpy chunks, one partial
    with torch.inference_mode():
        d_t, lv_t = model(torch.from_numpy(x))
    d_n, lv_n = NumpyWMINet.from_torch(model)(x)
    assert d_n.dtype == np.float32 and d_n.shape == (300, cfg.n_sub, 2, 2)
    scale = float(d_t.abs().max())
    assert scale > 1e-3  # a non-trivial output, so the comparison below means something
    np.testing.assert_allclose(d_n, d_t.numpy(), rtol=0, atol=2e-5 * scale)
    if cfg.variance_head:
        np.testing.assert_allclose(lv_n, lv_t.numpy(), rtol=0, atol=2e-5 * float(lv_t.abs().max()))
    else:
        assert lv_n is None and lv_t is None


@pytest.mark.parametrize(
    "kw",
    [
        {"frame": "v", "variance_head": True},
        {"frame": "n", "kernel_t": 3, "head_stride_t": 1, "fuse_stride_t": 3},
        {"head_channels": (8, 12), "fuse_channels": 20, "kernel_t": 7, "head_stride_t": 3},
        {"stride_s": 0.025},  # 3-sample stride, not a multiple of the 4-sample conv phase: fallback
    ],
)
def test_shared_stream_forward_equals_torch_per_window(kw, rec):
    """Overlapping windows share their conv work; the outputs stay those of separate windows."""
    cfg = WMINetConfig(**kw)
    torch.manual_seed(2)
    model = WMINet(cfg, fit_normalization([make_windows(rec, cfg)])).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    nm = NumpyWMINet.from_torch(model)
    ws = make_windows(rec, cfg, targets=False)
    keep = np.ones(len(ws), bool)
    keep[40:47] = False  # a hole in the windows (as when windows touching a data gap are dropped)
    x, starts = ws.x[keep], ws.starts[keep]
    grid = imu_grid(rec, cfg)[1].astype(np.float32)
    assert np.array_equal(x[5], grid[starts[5] : starts[5] + cfg.window_samples])
    with torch.inference_mode():
        d_t, _ = model(torch.from_numpy(x))
    scale = float(d_t.abs().max())
    d_s, _ = nm.forward_windows(x, starts, batch=64)  # several batches, one across the hole
    np.testing.assert_allclose(d_s, d_t.numpy(), rtol=0, atol=2e-5 * scale)
    # windows that are not slices of one stream (edited data) take the per-window path
    x2 = x.copy()
    x2[10, 60] += 1.0
    d_2, _ = nm.forward_windows(x2, starts, batch=64)
    np.testing.assert_array_equal(d_2[64:], d_s[64:])  # other batches unchanged
    np.testing.assert_allclose(d_2, nm(x2)[0], rtol=0, atol=2e-5 * scale)
    assert np.abs(d_2[10] - d_s[10]).max() > 1e-4 * scale  # the edit is seen, not overwritten


def test_numpy_model_refuses_a_state_dict_of_another_shape(model):
    state = {n: v.numpy() for n, v in model.state_dict().items()}
    state["fc.1.weight"] = state["fc.1.weight"][:, :-1]
    with pytest.raises(ValueError, match="does not fit the config"):
        NumpyWMINet(model.config, model.normalization, state)
    with pytest.raises(ValueError, match="expects"):
        NumpyWMINet.from_torch(model)(np.zeros((2, 100, 12), np.float32))


def test_torch_free_reader_equals_torch_loader(model, rec, tmp_path):
    p = save_checkpoint(model, tmp_path / "m.pt", meta={"note": "x"})
    obj = read_checkpoint_numpy(p)
    assert obj is not None and obj["meta"] == {"note": "x"} and obj["kind"] == "model"
    ref = {n: v.numpy() for n, v in model.state_dict().items()}
    assert set(obj["tensors"]) == set(ref)
    for n, v in ref.items():
        assert obj["tensors"][n].dtype == v.dtype
        np.testing.assert_array_equal(obj["tensors"][n], v)
    nm = load_inference_model(p)
    assert nm.config == model.config and nm.normalization == model.normalization
    a, b = predict(model, rec), predict(p, rec)  # torch model vs checkpoint path (numpy path)
    assert b.variance is not None and a.variance is not None
    tol = 1e-5 * np.abs(a.displacement).max()
    np.testing.assert_allclose(b.displacement, a.displacement, rtol=0, atol=tol)
    np.testing.assert_allclose(b.variance, a.variance, rtol=1e-4)
    np.testing.assert_array_equal(b.t_start, a.t_start)


def test_predict_windows_batches_and_restores_training_mode(model, rec):
    ws1 = make_windows(rec, model.config, targets=False)
    ws = dataclasses.replace(ws1, x=np.concatenate([ws1.x, ws1.x[::-1]]))
    assert len(ws) > 256  # more than one torch batch
    model.train()
    d, v = predict_windows(model, ws)
    assert model.training
    model.eval()
    with torch.inference_mode():
        d1, lv1 = model(torch.from_numpy(ws.x))  # one call over every window
    np.testing.assert_allclose(d, d1.double().numpy(), rtol=0, atol=1e-6)
    np.testing.assert_allclose(v, np.exp(lv1.double().numpy()), rtol=1e-5)


def test_blas_threads_limits_and_restores_across_threads():
    import threading

    from wminet.inference import _openblas_api

    api = _openblas_api()
    if api is None:
        pytest.skip("numpy is not linked to its bundled OpenBLAS here")
    get, set_ = api
    before = get()
    set_(2)
    try:
        inside = []
        entered, release = threading.Event(), threading.Event()

        def other() -> None:
            with blas_threads(1):
                entered.set()
                release.wait(5)

        th = threading.Thread(target=other)
        th.start()
        entered.wait(5)
        with blas_threads(1):
            inside.append(get())
        inside.append(get())  # the other thread is still inside: the limit stays
        release.set()
        th.join(5)
        assert inside == [1, 1] and get() == 2  # restored when the last block left
    finally:
        set_(before)
