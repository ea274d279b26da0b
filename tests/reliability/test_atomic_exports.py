"""Exports survive SIGKILL: recordings (``recordings.save``), ``.rrd`` (``app.export.write_rrd``) and WMINet
checkpoints (``wminet.checkpoint.save_checkpoint``) are written atomically.

For real: a child process writes numbered versions of a large export to one target path in a loop
and is killed with SIGKILL at seeded random moments (many of them in the middle of a write). After
every kill the target is absent (nothing written yet) or loads completely and equals exactly one of
the versions the child began; never a truncated or mixed file. Left-over temporary files (a killed
writer cannot clean up) are counted and must never be mistaken for the target.
"""

from __future__ import annotations

import os
import queue
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from . import export_versions as ev
from .helpers import count

CHILD = Path(__file__).resolve().parent / "export_child.py"
KILLS = {"recording": 6, "rrd": 6, "checkpoint": 6}
MAX_DELAY_S = {"recording": 1.2, "rrd": 1.5, "checkpoint": 1.0}


class Zygote:
    def __init__(self, kind: str, target: Path) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1")
        self.p = subprocess.Popen([sys.executable, str(CHILD), kind, str(target)], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.put(line.strip())

    def expect(self, prefix: str, timeout: float = 120.0) -> tuple[str, list[str]]:
        """Wait for a line starting with ``prefix``; returns it and every line seen before it."""
        seen = []
        end = time.monotonic() + timeout
        while True:
            try:
                line = self.lines.get(timeout=max(0.01, end - time.monotonic()))
            except queue.Empty:
                err = self.p.stderr.read() if self.p.poll() is not None and self.p.stderr else ""
                raise AssertionError(f"child: no {prefix!r} within {timeout} s; saw {seen[-5:]}; {err}") \
                    from None
            if line.startswith(prefix):
                return line, seen
            seen.append(line)

    def send(self, text: str) -> None:
        assert self.p.stdin is not None
        self.p.stdin.write(text + "\n")
        self.p.stdin.flush()

    def close(self) -> None:
        try:
            self.send("quit")
            self.p.wait(timeout=20)
        except (OSError, subprocess.TimeoutExpired):
            self.p.kill()
            self.p.wait()


def _check(kind: str, path: Path, base: object) -> int:
    if kind in ("recording", ev.CONTROL):
        return ev.check_recording(path, base)
    if kind == "rrd":
        return ev.check_rrd(path)
    return ev.check_checkpoint(path)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ev.KINDS)
def test_sigkill_mid_export_leaves_previous_or_no_file(kind: str, tmp_path: Path) -> None:
    target = tmp_path / {"recording": "out.wekf", "rrd": "out.rrd", "checkpoint": "out.pt"}[kind]
    base = ev.base_recording() if kind == "recording" else None
    rnd = random.Random(f"sigkill-{kind}")
    z = Zygote(kind, target)
    mid_write = 0
    completed: set[int] = set()
    found: list[int | None] = []
    try:
        z.expect("ready")
        for r in range(KILLS[kind]):
            start = 1000 * (r + 1)
            z.send(f"go {start}")
            pid = int(z.expect(f"pid {start}")[0].split()[2])
            # let it write at least once in most rounds; some kills land before the first write ends
            time.sleep(rnd.uniform(0.0, MAX_DELAY_S[kind]))
            os.kill(pid, signal.SIGKILL)
            line, seen = z.expect(f"dead {start}")
            assert int(line.split()[2]) & 0x7F == signal.SIGKILL, line  # it was really killed
            begun = [int(s.split()[1]) for s in seen if s.startswith("begin")]
            wrote = [int(s.split()[1]) for s in seen if s.startswith("wrote")]
            completed.update(wrote)
            if begun and (not wrote or begun[-1] > wrote[-1]):
                mid_write += 1
            if target.exists():
                k = _check(kind, target, base)  # loads completely and equals version k exactly
                # the newest completed version, or the one being written when the rename had happened;
                # in a round that completed nothing, also the file the previous check found (it may be a
                # version renamed in place just before that round's kill, whose "wrote" never came)
                newest = max(completed) if completed else None
                allowed = {newest} | ({begun[-1]} if begun else set())
                if not wrote and found:
                    allowed.add(found[-1])
                assert k in allowed, (k, allowed, seen)
                found.append(k)
            else:
                assert not completed, f"{target.name} vanished after versions {sorted(completed)}"
                found.append(None)
    finally:
        z.close()
    leftovers = [p.name for p in tmp_path.iterdir() if p.name != target.name]
    assert all(name.startswith(f".{target.name}.") and name.endswith(".tmp") for name in leftovers), leftovers
    count(f"sigkill.{kind}.kills", KILLS[kind])
    count(f"sigkill.{kind}.kills_mid_write", mid_write)
    count(f"sigkill.{kind}.versions_written", len(completed))
    count(f"sigkill.{kind}.stale_temp_files", len(leftovers))
    assert mid_write >= KILLS[kind] // 2, f"only {mid_write} kills landed mid-write: test too weak"
    assert any(k is not None for k in found)


@pytest.mark.slow
def test_control_a_non_atomic_writer_is_caught(tmp_path: Path) -> None:
    """The same kill schedule against an in-place writer must find damaged files: the test has teeth."""
    from recordings.model import RecordingError

    target = tmp_path / "naive.wekf"
    base = ev.base_recording()
    rnd = random.Random("sigkill-control")
    z = Zygote(ev.CONTROL, target)
    damaged = 0
    try:
        z.expect("ready")
        for r in range(6):
            start = 1000 * (r + 1)
            z.send(f"go {start}")
            pid = int(z.expect(f"pid {start}")[0].split()[2])
            time.sleep(rnd.uniform(0.1, 1.2))
            os.kill(pid, signal.SIGKILL)
            z.expect(f"dead {start}")
            try:
                _check(ev.CONTROL, target, base)
            except (RecordingError, AssertionError):
                damaged += 1
    finally:
        z.close()
    count("sigkill.control.kills", 6)
    count("sigkill.control.damaged_files_found", damaged)
    assert damaged >= 1
