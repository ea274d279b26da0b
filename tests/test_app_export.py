"""Atomic writing and the .rrd export: complete files only, never a truncated one."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import rerun as rr

from app.export import DeferringStream, RrdVerifyError, atomic_write_bytes, verify_rrd, write_rrd


def _leftovers(d):
    return [p.name for p in d.iterdir() if p.name.endswith(".tmp")]


def test_atomic_write_replaces_and_leaves_no_temp(tmp_path):
    target = tmp_path / "sub" / "x.bin"
    atomic_write_bytes(target, b"first")
    atomic_write_bytes(target, b"second")
    assert target.read_bytes() == b"second"
    assert _leftovers(target.parent) == []


def test_atomic_write_failure_keeps_old_file(tmp_path):
    target = tmp_path / "x.rrd"

    def fill(rec):
        rec.log("a", rr.Scalars([1.0]))

    write_rrd(target, fill)
    before = target.read_bytes()

    def bad(rec):
        rec.log("a", rr.Scalars([2.0]))
        raise RuntimeError("boom mid-export")

    with pytest.raises(RuntimeError, match="boom"):
        write_rrd(target, bad)
    assert target.read_bytes() == before
    assert _leftovers(tmp_path) == []


def test_write_rrd_counts_rows(tmp_path):
    n = 5000
    t = np.arange(n) * 0.01

    def fill(rec):
        rec.send_columns("imu/RL/acc", indexes=[rr.TimeColumn("time", duration=t)],
                         columns=rr.Scalars.columns(scalars=np.ones((n, 3))))

    s = write_rrd(tmp_path / "o.rrd", fill, recording_id="abc")
    assert s.rows["/imu/RL/acc"] == n
    assert s.recording_id == "abc"
    assert s.size_bytes == (tmp_path / "o.rrd").stat().st_size


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_verify_rejects_truncated(tmp_path):
    t = np.arange(20000) * 0.01

    def fill(rec):
        rec.send_columns("x", indexes=[rr.TimeColumn("time", duration=t)],
                         columns=rr.Scalars.columns(scalars=np.sin(t)))

    s = write_rrd(tmp_path / "ok.rrd", fill)
    data = s.path.read_bytes()
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(RrdVerifyError):
        verify_rrd(bad)
    # also a file whose footer was cut off
    bad.write_bytes(data[:-16])
    with pytest.raises(RrdVerifyError):
        verify_rrd(bad)


def test_write_rrd_runs_flush_hooks_before_closing(tmp_path):
    """Rows a logger holds back and sends from its flush hook end up in the verified file."""
    t = np.arange(300) * 0.1
    calls = []

    def fill(rec):
        assert isinstance(rec, DeferringStream) and rec.stream.get_recording_id() == "hooked"

        def hook():
            calls.append("hook")
            rec.send_columns("late", indexes=[rr.TimeColumn("time", duration=t)],
                             columns=rr.Scalars.columns(scalars=np.cos(t)))

        rec.add_flush_hook(hook)
        rec.log("early", rr.Scalars([1.0]))
        # a copy (as pickling / copy.copy build it, without __init__) must not recurse in __getattr__
        assert copy.copy(rec).stream is rec.stream

    s = write_rrd(tmp_path / "h.rrd", fill, recording_id="hooked")
    assert calls == ["hook"]
    assert s.rows["/late"] == 300

    def plain(rec):
        assert not hasattr(rec, "add_flush_hook")  # deferred=False: the SDK's own stream

    write_rrd(tmp_path / "p.rrd", plain, deferred=False)
