"""How far the Rerun web viewer lags behind the live engine, and what the engine sheds when it lags.

The viewer reports what it holds: the page ``wekf serve`` hands out runs a small probe
(:mod:`app.viewer_probe`) that reads the wasm viewer's own state once a second (``WebHandle.
viewer_state()``: the encoded ``GetStateResponse`` of Rerun's viewer-control API, rerun-sdk 0.41) and
posts it back. :func:`decode_viewer_state` reads the newest time each recording holds on the ``time``
timeline; :class:`BacklogMeter` compares it with what the engine sent, in wall seconds: the age of the
newest data the viewer has ingested. Without a report (no viewer open, or its tab hidden) there is no
measurement, and nothing is shed.

Why shedding, and what: the viewer ingests messages only a few milliseconds per frame it draws, and a
software-rendered viewer draws a frame every one to several seconds (docs/rerun-layout.md), so its
backlog grows without bound once the engine sends more messages than it ingests. A viewer that is
still loading (page requested, no report yet) ingests nothing while its wasm compiles, and what is sent
meanwhile waits for it: it counts as behind (:meth:`BacklogMeter.page_requested`). :func:`shed_level`
decides (with hysteresis, relative to the viewer's measured frame interval) how much to shed from the
viewer's ingest backlog; :class:`Shedder` adds a dwell before stepping down, with a backoff for levels
the viewer could not take; :func:`live_plan` turns the level into sends: longer batches with coarser
IMU plots, then fewer entities per send (no IMU plots, no covariance ellipses, NIS and WMINet fixes held
for longer), then longer batches again. The ``.rrd`` file sink is never shed (``wekf replay`` writes
every row).
"""

from __future__ import annotations

import bisect
import math
import statistics
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

TIMELINE_NAME = "time"


# --- the viewer's report (protobuf wire format, no schema needed) ----------------------------------


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    out = shift = 0
    while True:
        if i >= len(buf):
            raise ValueError("truncated varint")
        b = buf[i]
        i += 1
        out |= (b & 0x7F) << shift
        if not b & 0x80:
            return out, i
        shift += 7


def wire_fields(buf: bytes) -> dict[int, list[int | bytes]]:
    """One protobuf message's fields by number: varints as int, length-delimited fields as bytes
    (fixed 32/64-bit fields are skipped: the viewer state has none that matter here)."""
    out: dict[int, list[int | bytes]] = {}
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        num, wt = key >> 3, key & 7
        val: int | bytes
        if wt == 0:
            val, i = _varint(buf, i)
        elif wt == 2:
            n, i = _varint(buf, i)
            if i + n > len(buf):
                raise ValueError("truncated field")
            val, i = buf[i:i + n], i + n
        elif wt == 1:
            i += 8
            continue
        elif wt == 5:
            i += 4
            continue
        else:
            raise ValueError(f"unsupported wire type {wt}")
        out.setdefault(num, []).append(val)
    return out


def _sub(fields: dict[int, list[int | bytes]], num: int) -> dict[int, list[int | bytes]]:
    v = fields.get(num, [b""])[0]
    return wire_fields(v) if isinstance(v, bytes) else {}


def _int64(v: int) -> int:
    return v - (1 << 64) if v >= 1 << 63 else v


@dataclass(frozen=True)
class ViewerRecording:
    """One recording the viewer holds: its store id and the span it holds on ``time`` [s]."""

    store_id: str
    t_first: float | None
    t_last: float | None
    t_cursor: float | None  # the viewer's time cursor on ``time`` (None: elsewhere or unset)


def decode_viewer_state(buf: bytes) -> list[ViewerRecording]:
    """The recordings in an encoded ``GetStateResponse`` (rerun 0.41 ``viewer_control.proto``:
    ``recordings = 3 {store_id = 1, timelines = 2 {timeline = 1 {name = 1}, time_range = 3 {start = 1,
    end = 2}}, current_time = 3 {timeline = 1 {name = 1}, time = 3 {time = 1}}}``, times in ns).
    Raises ``ValueError`` on a malformed message."""
    out = []
    for raw in wire_fields(buf).get(3, []):
        if not isinstance(raw, bytes):
            continue
        rec = wire_fields(raw)
        sid = rec.get(1, [b""])[0]
        store_id = sid.decode("utf-8", "replace") if isinstance(sid, bytes) else ""
        first = last = cursor = None
        for tl_raw in rec.get(2, []):
            if not isinstance(tl_raw, bytes):
                continue
            tl = wire_fields(tl_raw)
            name = _sub(tl, 1).get(1, [b""])[0]
            if name != TIMELINE_NAME.encode():
                continue
            rng = _sub(tl, 3)
            a, b = rng.get(1, [None])[0], rng.get(2, [None])[0]
            first = _int64(a) / 1e9 if isinstance(a, int) else None
            last = _int64(b) / 1e9 if isinstance(b, int) else None
        cur = _sub(rec, 3)
        if _sub(cur, 1).get(1, [b""])[0] == TIMELINE_NAME.encode():
            c = _sub(cur, 3).get(1, [None])[0]
            cursor = _int64(c) / 1e9 if isinstance(c, int) else None
        out.append(ViewerRecording(store_id, first, last, cursor))
    return out


# --- shedding --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ShedPolicy:
    """Backlog thresholds [s of wall time beyond one viewer frame interval]: step up a level above
    ``frame + up_s[level]``, step down below ``frame + down_s[level - 1]`` (hysteresis: a level is not
    left the moment the backlog shrinks). ``frame`` is the viewer's measured frame interval
    (:meth:`BacklogMeter.frame_s`): a viewer ingests only in its frames, so one that keeps up still
    lacks up to one frame interval of sends whenever it is asked; only what is beyond that is a backlog
    that grows. The backlog itself is the viewer's *ingest* backlog (:meth:`BacklogMeter.ingest_backlog_s`),
    which does not count the batching interval: a viewer that holds everything sent has none, whatever
    the level (thresholds on a backlog that counts the batch interval kept the shedder at its top level
    for good once a level's batches were longer than the step-down threshold: docs/rerun-layout.md)."""

    up_s: tuple[float, ...] = (1.5, 3.0, 5.0)  # 0 -> 1, 1 -> 2, 2 -> 3
    down_s: tuple[float, ...] = (0.5, 1.5, 3.0)  # 1 -> 0, 2 -> 1, 3 -> 2
    # a viewer report older than this, or than ``stale_frames`` of that viewer's own frame intervals if
    # that is longer (up to ``max_stale_s``), is no measurement: a slow viewer reports only between its
    # frames, seconds apart, and must not count as gone (nothing shed) while it is merely slow
    stale_s: float = 5.0
    stale_frames: float = 3.0
    max_stale_s: float = 30.0
    # a viewer page requested this long ago that has not reported yet is still loading (its wasm
    # compiles for tens of seconds on a slow machine, ingesting nothing): it counts as that far behind,
    # up to this age (a request that never turns into a viewer stops counting then)
    load_s: float = 180.0
    max_frame_s: float = 10.0  # the frame interval used in the thresholds is capped here
    # step down only after the backlog stayed below the step-down threshold this long at the level (or
    # ``dwell_frames`` viewer frames, if longer): up at once, down slowly, so a viewer is not flooded
    # again the moment it has drained (each flood costs it many frames to drain)
    dwell_s: float = 5.0
    dwell_frames: float = 3.0
    # the level a viewer's first measurement starts from (after none: no viewer, or it was gone): it
    # then steps down as it keeps up, instead of starting with everything and draining a flood
    start_level: int = 2

    def __post_init__(self) -> None:
        if len(self.up_s) != len(self.down_s) or not self.up_s:
            raise ValueError("ShedPolicy: up_s and down_s need one threshold per level")
        if any(not 0 <= d < u for d, u in zip(self.down_s, self.up_s, strict=True)):
            raise ValueError("ShedPolicy: each down_s threshold must be below its up_s one")
        if not self.max_frame_s >= 0:
            raise ValueError("ShedPolicy.max_frame_s must be >= 0")
        if not (self.dwell_s >= 0 and self.dwell_frames >= 0 and 0 <= self.start_level <= len(self.up_s)):
            raise ValueError("ShedPolicy: dwell_s and dwell_frames must be >= 0, start_level a level")
        if not (self.stale_s > 0 and self.stale_frames >= 0 and self.max_stale_s >= self.stale_s):
            raise ValueError("ShedPolicy: stale_s must be positive, stale_frames >= 0 and "
                             "max_stale_s >= stale_s")

    @property
    def max_level(self) -> int:
        return len(self.up_s)


def _frame(frame_s: float, policy: ShedPolicy) -> float:
    return min(max(frame_s, 0.0), policy.max_frame_s) if frame_s == frame_s else 0.0


def below_down(backlog_s: float | None, level: int, policy: ShedPolicy, frame_s: float = 0.0) -> bool:
    """Whether ``backlog_s`` is below ``level``'s step-down threshold (``False`` at level 0)."""
    if backlog_s is None or backlog_s != backlog_s or level <= 0:
        return False
    return backlog_s < _frame(frame_s, policy) + policy.down_s[min(level, policy.max_level) - 1]


def shed_level(backlog_s: float | None, level: int, policy: ShedPolicy, frame_s: float = 0.0,
               low_for_s: float = math.inf) -> int:
    """The shedding level after a backlog measurement (``None``: no measurement -> 0, nothing shed),
    for a viewer that draws a frame every ``frame_s`` seconds (the thresholds are beyond that), whose
    backlog has been below this level's step-down threshold for ``low_for_s`` seconds.

    Moves at most one level per measurement, so a single slow frame does not drop everything; up at
    once, down only after the dwell (``ShedPolicy.dwell_s``, or ``dwell_frames`` frames if longer)."""
    if backlog_s is None or backlog_s != backlog_s:  # None or NaN
        return 0
    frame = _frame(frame_s, policy)
    level = min(max(level, 0), policy.max_level)
    if level < policy.max_level and backlog_s > frame + policy.up_s[level]:
        return level + 1
    dwell = max(policy.dwell_s, policy.dwell_frames * frame)
    if below_down(backlog_s, level, policy, frame_s) and low_for_s >= dwell:
        return level - 1
    return level


@dataclass(frozen=True)
class LivePlan:
    """What the live engine sends at a shedding level."""

    level: int
    send_every_s: float  # wall seconds between batched sends
    imu_stride: int  # extra factor on the IMU plots' decimation (1: as configured)
    imu_plots: bool  # send the IMU plots at all
    ellipses: bool  # send the covariance ellipses
    error_rate_hz: float  # rows a second of each run's error plot (the filter runs at the IMU rate)
    # NIS, chi-square bounds and WMINet fixes held until they span this much recording time (0: every send)
    updates_every_s: float = 0.0


def live_plan(level: int, live_log_s: float) -> LivePlan:
    """Level 0: everything every ``live_log_s``, the error plot at 20 Hz (a display rate; the filter
    runs at the IMU rate); 1: batches twice as long, IMU plots 4x coarser, errors at 10 Hz; 2: batches
    twice as long, no IMU plots, no covariance ellipses, errors at 5 Hz, and the NIS plots and WMINet
    fixes once per eight ``live_log_s`` (tracks, markers, errors and GNSS stay as fresh as at level 1);
    3 (and above): as 2 in batches four times as long. Tracks, position markers, GNSS fixes and events
    are always sent (events at once, whatever the level). Why: each send is one message per entity, and
    a slow viewer's ingest is bounded in messages, not bytes (docs/rerun-layout.md); a batch interval
    B puts the newest data shown up to B behind, so the levels cut entities per send before they
    lengthen B."""
    if level <= 0:
        return LivePlan(0, live_log_s, 1, True, True, 20.0)
    if level == 1:
        return LivePlan(1, 2.0 * live_log_s, 4, True, True, 10.0)
    if level == 2:
        return LivePlan(2, 2.0 * live_log_s, 1, False, False, 5.0, 8.0 * live_log_s)
    return LivePlan(level, 4.0 * live_log_s, 1, False, False, 5.0, 8.0 * live_log_s)


# --- the meter -------------------------------------------------------------------------------------


class BacklogMeter:
    """Thread-safe: the engine notes what it sent (:meth:`sent`), the probes what their viewers hold
    (:meth:`report`); :meth:`backlog_s` is the wall age of the newest data the *slowest* viewer has.

    Several viewers (pages) can be open at once, each reporting under its own id; the backlog is the
    largest over the viewers that reported within ``policy.stale_s`` (or three of their own frame
    intervals, if longer: :class:`ShedPolicy`; a closed or hidden page stops
    counting then). Why the slowest: a viewer that ingests less than is sent falls behind without bound
    however fast the others are, and shedding is what lets it catch up."""

    FRAME_REPORTS = 9  # report spacings of the last this many reports give a viewer's frame interval
    MAX_VIEWERS = 64  # reports from more distinct ids than this drop the stalest (a page reload is a new id)

    def __init__(self, policy: ShedPolicy | None = None, clock: Callable[[], float] | None = None) -> None:
        self.policy = policy or ShedPolicy()
        self._clock = clock or time.monotonic
        self._lock = threading.Lock()
        self._sent: dict[str, tuple[list[float], list[float]]] = {}  # recording id -> (t, wall)
        # viewer id -> recording id -> (t_last, wall of the report)
        self._viewers: dict[str, dict[str, tuple[float, float]]] = {}
        self._report_walls: dict[str, list[float]] = {}  # viewer id -> its last reports' wall times
        self._loading: list[float] = []  # wall times of viewer pages requested that have not reported yet
        self.reports = 0

    def page_requested(self) -> None:
        """A viewer page was handed out: a viewer is loading (until its first report, see ``load_s``)."""
        now = self._clock()
        with self._lock:
            self._loading = [w for w in self._loading if now - w <= self.policy.load_s][-self.MAX_VIEWERS:]
            self._loading.append(now)

    def sent(self, recording_id: str, t: float) -> None:
        """The engine sent data up to recording time ``t`` of ``recording_id`` now."""
        now = self._clock()
        with self._lock:
            ts, walls = self._sent.setdefault(recording_id, ([], []))
            if not ts or t > ts[-1]:
                ts.append(t)
                walls.append(now)
                if len(ts) > 4096:  # keep the last hour or so at 1 send/s
                    del ts[:1024], walls[:1024]

    def report(self, recordings: list[ViewerRecording], viewer: str = "") -> None:
        """Viewer ``viewer``'s state: the newest time it holds of each recording."""
        now = self._clock()
        with self._lock:
            self.reports += 1
            if viewer not in self._viewers and self._loading:
                self._loading.pop(0)  # a new viewer's first report: the oldest page load is done
            held = self._viewers.pop(viewer, {})
            for r in recordings:
                rid = r.store_id.rsplit(":", 1)[-1]
                if r.t_last is not None:
                    held[rid] = (r.t_last, now)
            self._viewers[viewer] = held  # newest report last (dicts keep insertion order)
            walls = self._report_walls.pop(viewer, [])
            self._report_walls[viewer] = (walls + [now])[-self.FRAME_REPORTS:]
            while len(self._viewers) > self.MAX_VIEWERS:
                old = next(iter(self._viewers))
                del self._viewers[old]
                self._report_walls.pop(old, None)

    def backlog_s(self, recording_id: str) -> float | None:
        """Wall seconds since the engine sent the newest data the slowest fresh viewer holds of
        ``recording_id`` (0 when every viewer has everything sent; ``None`` without a fresh report);
        a viewer still loading counts as behind by the time since its page was requested."""
        now = self._clock()
        with self._lock:
            views = self._fresh_views(recording_id, now)
            loading = [now - w for w in self._loading if now - w <= self.policy.load_s]
        lags = [lag for lag in (self.latency_s(recording_id, t) for t in views) if lag is not None]
        return max(lags + loading) if lags or loading else None

    def _frame_of(self, viewer: str) -> float:
        """Median spacing of ``viewer``'s last reports [s] (0 without two); call with the lock held."""
        walls = self._report_walls.get(viewer, [])
        if len(walls) < 2:
            return 0.0
        return statistics.median(b - a for a, b in zip(walls, walls[1:], strict=False))

    def _stale_after(self, viewer: str) -> float:
        """How old ``viewer``'s report may be and still count [s]; call with the lock held."""
        p = self.policy
        return min(max(p.stale_s, p.stale_frames * self._frame_of(viewer)), p.max_stale_s)

    def _fresh_views(self, recording_id: str, now: float) -> list[float]:
        """The newest time of ``recording_id`` each viewer with a fresh report holds; lock held."""
        return [v[recording_id][0] for vid, v in self._viewers.items()
                if recording_id in v and now - v[recording_id][1] <= self._stale_after(vid)]

    def frame_s(self) -> float:
        """The slowest fresh viewer's frame interval [s]: the median spacing of its last reports (the
        probe posts once a second, but only between the viewer's frames, which under software rendering
        are seconds apart); 0 without two reports."""
        now = self._clock()
        with self._lock:
            spans = [self._frame_of(vid) for vid, walls in self._report_walls.items()
                     if len(walls) >= 2 and now - walls[-1] <= self._stale_after(vid)]
        return max(spans, default=0.0)

    def ingest_backlog_s(self, recording_id: str) -> float | None:
        """What the shedder acts on: wall seconds since the engine made the oldest send of which the
        slowest fresh viewer holds nothing (0 when it holds some of every send; ``None`` without a fresh
        report); a viewer still loading counts as behind by the time since its page was requested.

        Unlike :meth:`latency_s` this does not count the rows the engine holds between sends: a viewer
        holding data newer than the previous send's time has (some of) the last send, whatever the
        batch interval, so a level with long batches does not look like a viewer that lags."""
        now = self._clock()
        with self._lock:
            views = self._fresh_views(recording_id, now)
            loading = [now - w for w in self._loading if now - w <= self.policy.load_s]
            sent = self._sent.get(recording_id)
            lags = []
            if sent is not None:
                ts, walls = sent
                for t_view in views:
                    # send j carries the rows in (ts[j-1], ts[j]]: the viewer has some of it once it holds
                    # a time past ts[j-1]; the first send it has none of is one past the last such j
                    j = bisect.bisect_left(ts, t_view - 1e-9) + 1
                    lags.append(0.0 if j >= len(ts) else max(0.0, now - walls[j]))
        return max(lags + loading) if lags or loading else None

    def latency_s(self, recording_id: str, t_view: float) -> float | None:
        """How long ago the engine sent the first data after recording time ``t_view`` (what a viewer
        holding data up to ``t_view`` lacks): 0 if nothing was sent after it, ``None`` if nothing at all."""
        now = self._clock()
        with self._lock:
            sent = self._sent.get(recording_id)
            if sent is None:
                return None
            ts, walls = sent
            i = bisect.bisect_right(ts, t_view + 1e-9)  # sends the viewer has in full
            return 0.0 if i >= len(ts) else max(0.0, now - walls[i])

class Shedder:
    """The engine's side: after each live send, note it and re-plan from the measured backlog.

    ``history`` keeps ``(wall time, ingest backlog [s] or None, level, frame interval [s])`` of every
    re-plan (benchmarks read it).
    ``enabled=False`` measures only and stays at level 0 (a diagnostic: what the viewer does unshed).
    A viewer's first measurement (after none) starts from ``ShedPolicy.start_level``; the time the
    backlog has stayed below the current level's step-down threshold is kept for the dwell, which
    doubles for a level the viewer could not take (left upwards within ``FAILED_WITHIN`` dwells of
    the step down to it), up to ``MAX_BACKOFF`` times.
    """

    FAILED_WITHIN = 4.0  # a step up within this many dwells of the step down to the level: it failed
    MAX_BACKOFF = 8.0

    def __init__(self, meter: BacklogMeter, live_log_s: float, enabled: bool = True) -> None:
        self.meter = meter
        self.live_log_s = live_log_s
        self.enabled = enabled
        self.plan = live_plan(0, live_log_s)
        self.history: list[tuple[float, float | None, int, float]] = []
        self._measured = False  # the last re-plan had a measurement
        self._low_since: float | None = None  # meter clock time the backlog went below the step-down
        # backoff: a step down to a level that had to be left upwards soon after (the viewer could not
        # take it) doubles the dwell before the next step down to it (up to MAX_BACKOFF times)
        self._backoff: dict[int, float] = {}  # level -> dwell multiplier
        self._last_down: tuple[int, float] | None = None  # (level stepped down to, meter clock time)

    def after_send(self, recording_id: str, t_sent: float) -> LivePlan:
        """The engine sent everything up to recording time ``t_sent``: the plan for the next sends."""
        self.meter.sent(recording_id, t_sent)
        backlog = self.meter.ingest_backlog_s(recording_id)
        frame = self.meter.frame_s()
        pol, now, level = self.meter.policy, self.meter._clock(), self.plan.level
        if backlog is not None and not self._measured:  # a viewer (again): start cautious
            level, self._low_since = max(level, pol.start_level), None
        self._measured = backlog is not None
        if below_down(backlog, level, pol, frame):
            self._low_since = now if self._low_since is None else self._low_since
        else:
            self._low_since = None
        low_for = 0.0 if self._low_since is None else now - self._low_since
        low_for /= self._backoff.get(level - 1, 1.0)  # the dwell of a step down to level - 1, backed off
        new = shed_level(backlog, level, pol, frame, low_for) if self.enabled else 0
        if new != level:
            self._low_since = None
            dwell = max(pol.dwell_s, pol.dwell_frames * min(frame, pol.max_frame_s))
            if new < level:
                self._last_down = (new, now)
            elif self._last_down is not None and self._last_down[0] == level \
                    and now - self._last_down[1] < self.FAILED_WITHIN * max(dwell, 1.0):
                self._backoff[level] = min(self.MAX_BACKOFF, 2.0 * self._backoff.get(level, 1.0))
        level = new
        if level != self.plan.level:
            self.plan = live_plan(level, self.live_log_s)
        if len(self.history) < 100_000:
            self.history.append((time.time(), backlog, level, frame))
        return self.plan
