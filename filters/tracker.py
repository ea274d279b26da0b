"""``Tracker``: steps one filter configuration through a recording's events, live-switchable.

The recording's streams become one time-ordered schedule of epochs: GNSS fixes, displacement windows
(WMINet, from a plain-array :class:`~filters.config.DisplacementFixes` source: filters never imports
wminet), wheel-speed / NHC updates at a configured rate and history ticks. Between two epochs all IMU
samples are predicted in one vectorized block (:meth:`filters.esekf.ESEKF.predict`). IMU samples come
from the recording (:meth:`Tracker.advance_to`) or are pushed one at a time or in blocks by a live source
(:meth:`Tracker.push_imu`, as TLIO's ``on_imu_measurement``); both take the same block path. Switches
(:meth:`Tracker.set_switch`) take effect from the current time on. :meth:`snapshot` / :meth:`restore`
copy the full state cheaply (for seek): a :class:`TrackerSnapshot` is made of its parts' snapshots.
Outputs grow as the filter runs: :attr:`history` (per epoch, :mod:`filters.history`), :attr:`updates`
(innovation, S, NIS, accepted) and :attr:`events`.

The parts: :mod:`filters.config` (settings), :mod:`filters.heading` (levelling, GNSS heading alignment,
lost detection, re-alignment), :mod:`filters.imu_gaps` (IMU faults and coasting), :mod:`filters.history`.

Initialization (after ``align_s`` seconds at the start, assumed at rest): level, wheel angle and gyro
bias from the rest window (:func:`filters.heading.rest_alignment`), position from the latest GNSS fix
(antenna lever arm removed), heading from ``heading``: ``"truth"`` (ground truth, an explicit choice for
experiments), ``"given"`` (``initial_yaw``) or ``"gnss"``: the filter starts with an arbitrary heading,
aided by wheel speed + NHC only (heading-invariant updates that keep tilt, wheel angle and vehicle-frame
velocity right) until :class:`filters.heading.HeadingAligner` finds it from fixes taken while the
vehicle drives forward. Meanwhile the history records the position from GNSS alone (epochs marked
``aligning``); ``t_start`` is when the heading became known, ``t_estimates`` when estimates begin.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from filters.config import (
    SWITCH_CHOICES,
    SWITCH_NAMES,
    HeadingSource,
    TrackerConfig,
    WminetAnchor,
    WminetMode,
)
from filters.displacements import DisplacementFixes, DisplacementWindows, WindowsSnapshot
from filters.esekf import ESEKF, EsekfSnapshot, UpdateRecord, chi2_gate, pack_updates, unpack_updates
from filters.gap_bridge import GapBridge, drop_bridge, is_open
from filters.heading import HeadingAligner, HeadingSnapshot, initial_state, truth_yaw_track, wheel_geometries
from filters.history import HIST_FIELDS, Event, History, HistoryBuffer, record_epoch
from filters.imu_gaps import ImuSamples, coast, gap_event, yaw_rate_before
from filters.measurements import ImuGeometry, Measurement, gnss_position, gnss_std_table, nhc, wheel_speed
from filters.mechanization import MechanizationSettings
from filters.odometry import HeadingIncrement, axle_tilt, chassis_imu, end_intervals, heading_increments
from filters.small import dcm1
from filters.smoother_align import smooth_tracker
from filters.smoother_store import SmootherStore, StoreSnapshot
from filters.standstill import StandstillTest, zero_velocity
from filters.state import NominalState
from filters.wheel_epoch import OtherStreams, odometry_pair, other_streams, other_wheels, stacked_update
from filters.wheel_scale import skid_steers
from recordings.conventions import EARTH_RATE
from recordings.model import Recording

__all__ = ["SWITCH_CHOICES", "SWITCH_NAMES", "DisplacementFixes", "Event", "HeadingSource", "History",
           "Tracker", "TrackerConfig", "TrackerSnapshot", "WminetAnchor", "WminetMode"]

_ZERO3 = np.zeros(3)  # the tracked point itself (no vehicle-frame offset); never written
MAX_BLOCK = 4096  # samples per vectorized block (bounds memory; blocks are split beyond it)
PUSH_HORIZON_S = 600.0  # pushed samples: the wheel / history ticks are scheduled this far ahead at a time

# schedule kinds, in processing order at equal times
_K_GNSS, _K_WM_END, _K_WHEEL, _K_WM_START, _K_TICK = 0, 1, 2, 3, 4


@dataclass
class TrackerState:
    """The Tracker's own mutable state (besides the filter and its parts); copied whole by snapshots."""

    t: float  # the time the tracker has been advanced to
    i_imu: int = 0  # next IMU sample to integrate
    i_evt: int = 0  # next schedule entry
    t_events: float = -math.inf  # schedule entries up to this time are consumed
    switches: dict[str, Any] = field(default_factory=dict)
    in_outage: bool = False
    rejects: dict[str, int] = field(default_factory=dict)  # consecutive gate rejections per kind
    changes: list[tuple[float, str, Any]] = field(default_factory=list)  # switch changes (t, name, value)


@dataclass
class TrackerSnapshot:
    """A restorable copy of a Tracker: its parts' snapshots and the lengths of its outputs."""

    ekf: EsekfSnapshot | None
    heading: HeadingSnapshot
    windows: WindowsSnapshot | None  # DisplacementWindows.snapshot()
    state: TrackerState
    n_hist: int
    n_upd: int
    n_evt: int
    smoother: StoreSnapshot | None = None


class Tracker:
    """One filter configuration stepped through a :class:`~recordings.model.Recording` (see module doc).

    With ``imu_period_s`` the recording's samples of the filter IMU are not used: they are pushed with
    :meth:`push_imu` (``imu_period_s`` is the nominal sample period, for the gap detection); the
    recording still gives the platform, GNSS and truth.
    """

    def __init__(self, recording: Recording, config: TrackerConfig | None = None,
                 wminet: DisplacementFixes | None = None, *, imu_period_s: float | None = None) -> None:
        self.recording = recording
        cfg = self.cfg = config or TrackerConfig()
        if (cfg.wheel_scale_std > 0.0 or cfg.wheel_toe_std > 0.0) and skid_steers(recording.platform):
            cfg = self.cfg = replace(cfg, wheel_scale_std=0.0, wheel_toe_std=0.0)  # filters.wheel_scale
        if cfg.imu_id not in recording.imus:
            raise ValueError(f"recording {recording.name!r} has no IMU stream {cfg.imu_id!r} "
                             f"(has {sorted(recording.imus)})")
        self.geom = ImuGeometry.from_platform(recording.platform, cfg.imu_id)
        if (cfg.wheel_speed or cfg.nhc or cfg.zupt) and self.geom.role != "wheel":
            raise ValueError("wheel_speed / nhc / zupt need a wheel-mounted IMU")
        if cfg.heading == "gnss" and self.geom.role != "wheel":
            raise ValueError("heading='gnss' aligns with wheel speed + NHC: it needs a wheel IMU "
                             "(use heading='given' or 'truth' for a chassis IMU)")
        if cfg.heading == "gnss" and (recording.gnss is None or len(recording.gnss) < 10):
            raise ValueError("heading='gnss' needs GNSS fixes")
        self.pushed = imu_period_s is not None
        self.imu = (ImuSamples(cfg.imu_id, float(imu_period_s), cfg.imu_gap_factor) if self.pushed
                    else self._scan_recording_imu())
        self.others = other_wheels(recording, cfg, self.geom)
        self._oth: OtherStreams | None = None  # their speed tables, built at the first wheel epoch
        self._odo_pair = odometry_pair(recording, cfg, self.geom)
        self._chassis = chassis_imu(recording, cfg, self.geom)  # the chassis heading increment's IMU
        # the heading-increment sources (filters.odometry) and wheel epochs per interval, built at first use
        self._odo: tuple[tuple[HeadingIncrement, int], ...] | None = None
        self._bridge: GapBridge | None = None  # the other streams over an IMU gap, built at the first gap
        self._nhc_vars = np.array([s**2 for s in cfg.nhc_std[: 2 if cfg.nhc_vertical else 1]])
        self._gate1 = chi2_gate(cfg.gate_prob, 1) if cfg.gate_prob is not None else math.inf
        self.displacements = wminet
        self._windows = None if wminet is None else DisplacementWindows(
            wminet, self.geom, cfg.wminet_std, cfg.wminet_reanchor_s,
            truth_yaw_track(recording) if cfg.wminet_chain_heading == "truth" else None)
        lat = recording.origin.lat_deg if recording.origin is not None else 0.0
        omega = None
        if cfg.earth_rate:
            phi = math.radians(lat)
            omega = EARTH_RATE * np.array([0.0, math.cos(phi), math.sin(phi)])
        spin = self.geom.axle_b / np.linalg.norm(self.geom.axle_b) if self.geom.role == "wheel" else None
        self.settings = MechanizationSettings(cfg.gravity, omega, spin_axis_b=spin, samples=cfg.imu_samples)
        self.ekf: ESEKF | None = None
        self.heading = HeadingAligner(cfg, self.geom, wheel_geometries(recording.platform, cfg.imu_id))
        self._still = (StandstillTest.build(recording, self.heading.others, cfg.zupt_speed_mps)
                       if cfg.zupt is not False and self.geom.role == "wheel" else None)  # filters.standstill
        self._s = TrackerState(t=-math.inf, switches={
            "gnss": cfg.gnss, "wminet": cfg.wminet, "gnss_r_scale": cfg.gnss_r_scale,
            "wminet_r_scale": cfg.wminet_r_scale, "gnss_outage": False,
            "wheel_speed": cfg.wheel_speed, "nhc": cfg.nhc, "wminet_mode": cfg.wminet_mode,
            "wminet_anchor": cfg.wminet_anchor})
        self._hist = HistoryBuffer()
        # the RTS smoother's per-epoch rows (cfg.store_smoother), one per history epoch
        self.smoother_store: SmootherStore | None = SmootherStore() if cfg.store_smoother else None
        self._hist_cache: History | None = None
        self._gnss_std_tab: np.ndarray | None = None  # see _gnss_std
        self.updates: list[UpdateRecord] = []
        self.events: list[Event] = []
        self._wheel_scheduled = bool(cfg.wheel_speed or cfg.nhc or cfg.zupt or cfg.heading == "gnss")
        self._horizon = -math.inf
        self._ev_t = np.zeros(0)
        self._ev_lists: tuple[list[float], list[int], list[int]] | None = None
        if len(self.imu):
            self._build_schedule()
            self._s.t = float(self.imu.t[0])

    def _scan_recording_imu(self, log_drops: bool = True) -> ImuSamples:
        s = self.recording.imus[self.cfg.imu_id]
        return ImuSamples.scan(self.cfg.imu_id, np.asarray(s.t, dtype=float), np.asarray(s.f_s, dtype=float),
                               np.asarray(s.w_s, dtype=float), self.cfg.imu_gap_factor, log_drops)

    # --- pickling (parallel replay) ---------------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        """Everything but the recording and the IMU samples taken from it (see :meth:`reattach`)."""
        state = self.__dict__.copy()
        state["recording"] = None
        state["_oth"] = None  # the other wheels' speed tables: rebuilt from the recording when needed
        state["_odo"] = None  # the same for the heading increments
        state["_bridge"] = None  # and for the IMU gap bridge
        state["_ev_lists"] = None  # rebuilt from the schedule arrays
        if not self.pushed:
            state["imu"] = None
        state["updates"] = pack_updates(self.updates)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.updates = unpack_updates(state["updates"])

    def reattach(self, recording: Recording) -> None:
        """Give an unpickled Tracker its recording back (the one it was built on) before using it."""
        self.recording = recording
        if not self.pushed:
            self.imu = self._scan_recording_imu(log_drops=False)

    # --- schedule ---------------------------------------------------------------------------------
    def _build_schedule(self) -> None:
        """The epochs: GNSS fixes, displacement window ends / starts (and frame times), wheel ticks and
        history ticks from the first IMU sample to the last (pushed samples: to ``_horizon``)."""
        gnss, cfg = self.recording.gnss, self.cfg
        t0 = float(self.imu.t[0])
        t1 = self._horizon if self.pushed else float(self.imu.t[-1])
        times, kinds, idx = [], [], []
        if gnss is not None and len(gnss):
            tg = np.asarray(gnss.t, dtype=float)
            times.append(tg)
            kinds.append(np.full(tg.size, _K_GNSS))
            idx.append(np.arange(tg.size))
        if self.geom.role == "wheel" and self._wheel_scheduled:
            tw = np.arange(t0, t1, 1.0 / cfg.wheel_rate_hz)
            times.append(tw)
            kinds.append(np.full(tw.size, _K_WHEEL))
            idx.append(np.arange(tw.size))
        th = np.arange(t0, t1, 1.0 / cfg.history_rate_hz)
        times.append(th)
        kinds.append(np.full(th.size, _K_TICK))
        idx.append(np.arange(th.size))
        fx = self.displacements
        if fx is not None and len(fx):
            n = len(fx)
            times += [np.asarray(fx.t_end, float), np.asarray(fx.t_start, float)]
            kinds += [np.full(n, _K_WM_END), np.full(n, _K_WM_START)]
            idx += [np.arange(n), np.arange(n)]
            if fx.t_frame is not None:
                times.append(np.asarray(fx.t_frame, float))
                kinds.append(np.full(n, _K_WM_START))
                idx.append(np.arange(n) + n)  # marks of the frame times: index + n
        # epochs closer than 1 us are one epoch (0.2 * 3 != 0.6 in floating point)
        t = np.round(np.concatenate(times), 6)
        k = np.concatenate(kinds)
        i = np.concatenate(idx)
        order = np.lexsort((i, k, t))
        self._ev_t, self._ev_k, self._ev_i = t[order], k[order], i[order]
        self._ev_lists = None  # the same as Python lists, for the per-epoch loop (built at first use)
        self._s.i_evt = int(np.searchsorted(self._ev_t, self._s.t_events, side="right"))

    @property
    def _t_start(self) -> float:
        """Time of the first filter state: the end of the rest alignment window."""
        return float(self.imu.t[0]) + self.cfg.align_s

    # --- public API -------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """The time the tracker has been advanced to."""
        return self._s.t

    @property
    def switches(self) -> dict[str, Any]:
        """Current switch values (read-only view: change them with :meth:`set_switch`)."""
        return self._s.switches

    @property
    def state(self) -> NominalState | None:
        return None if self.ekf is None else self.ekf.x

    @property
    def P(self) -> np.ndarray | None:
        return None if self.ekf is None else self.ekf.P

    @property
    def t_estimates(self) -> float:
        """When the history begins: the end of the rest window (``heading='gnss'``: position from GNSS
        alone until the heading is aligned, see ``History.aligning``)."""
        return self._t_start

    @property
    def t_start(self) -> float:
        """When the heading is known: the end of the rest window, or for ``heading='gnss'`` the moment of
        the GNSS heading alignment (found by a private dry run on the
        recording's samples when this tracker has not got there yet; ``inf`` if it never aligns)."""
        if self.cfg.heading != "gnss":
            return self._t_start
        if self.heading.t_aligned is not None:
            return self.heading.t_aligned
        dry = Tracker(self.recording, replace(self.cfg, wminet=False), None)
        t, t_last = dry._t_start, float(dry.imu.t[-1])
        while dry.heading.t_aligned is None and t < t_last:
            t = min(t + 5.0, t_last)
            dry.advance_to(t)
        return dry.heading.t_aligned if dry.heading.t_aligned is not None else math.inf

    @property
    def switch_changes(self) -> tuple[tuple[float, str, Any], ...]:  # (time, name, new value), so far
        return tuple(self._s.changes)

    @property
    def finished(self) -> bool:
        return self._s.i_imu >= len(self.imu)

    def set_switch(self, name: str, value: Any) -> None:
        """Change a switch from the current time on: see :data:`filters.config.SWITCH_NAMES`."""
        if name not in SWITCH_NAMES:
            raise KeyError(f"unknown switch {name!r}; known: {SWITCH_NAMES}")
        if name in ("gnss_r_scale", "wminet_r_scale"):
            value = float(value)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
        elif name in SWITCH_CHOICES:
            if value not in SWITCH_CHOICES[name]:
                raise ValueError(f"{name} must be one of {SWITCH_CHOICES[name]}, got {value!r}")
            if name == "wminet_mode" and self.ekf is not None:
                self.ekf.drop_all_clones()
        else:
            value = bool(value)
        if (name in ("wheel_speed", "nhc")) and value and self.geom.role != "wheel":
            raise ValueError(f"{name} needs a wheel-mounted IMU")
        sw = self._s.switches
        old = sw.get(name)
        sw[name] = value
        if name in ("wheel_speed", "nhc") and value and not self._wheel_scheduled:
            self._wheel_scheduled = True
            self._s.t_events = self._s.t
            if len(self.imu):
                self._build_schedule()
        if old != value:
            self.events.append(Event(self._s.t, f"switch {name}: {old} -> {value}"))
            self._s.changes.append((self._s.t, name, value))

    def advance_to(self, t: float) -> None:
        """Process every IMU sample and update epoch with time <= ``t``."""
        t = float(t)
        if not len(self.imu):
            return
        if self.ekf is None and t >= self._t_start:
            self._initialize()
        if self.ekf is None:
            self._s.t = max(self._s.t, min(t, self._t_start))
            return
        self._process_epochs(t)
        self._predict_to(t)
        self._s.t = max(self._s.t, t)

    def push_imu(self, t: Any, f_s: Any, w_s: Any) -> None:
        """Add IMU samples (a time and its f_s / w_s (3,), or arrays of them) and process every epoch up
        to the newest sample. The samples after the last epoch wait for the next one, so the blocks (and
        the results) are those of :meth:`advance_to` on the same samples (needs ``imu_period_s``)."""
        if not self.pushed:
            raise ValueError("push_imu needs a Tracker built with imu_period_s (its samples are pushed)")
        first = len(self.imu) == 0
        self.imu.append(t, f_s, w_s)
        if not len(self.imu):
            return
        t_last = float(self.imu.t[-1])
        if first:
            self._s.t = float(self.imu.t[0])
        if t_last >= self._horizon:
            self._horizon = t_last + PUSH_HORIZON_S
            self._build_schedule()
        if self.ekf is None and t_last >= self._t_start:
            self._initialize()
        if self.ekf is not None:
            self._process_epochs(t_last)
        self._s.t = max(self._s.t, t_last)

    def _process_epochs(self, t: float) -> None:
        """Predict to and apply every schedule epoch with time <= ``t``."""
        if self._ev_lists is None:  # Python lists: indexing numpy arrays per event costs more than the loop
            self._ev_lists = (self._ev_t.tolist(), self._ev_k.tolist(), self._ev_i.tolist())
        ev_t, ev_k, ev_i = self._ev_lists
        s = self._s
        n = len(ev_t)
        while s.i_evt < n and ev_t[s.i_evt] <= t:
            j = s.i_evt
            te = ev_t[j]
            k = j
            while k < n and ev_t[k] == te:
                k += 1
            if not self._idle_epoch(te, ev_k, j, k):  # an idle epoch does not split the IMU block
                self._predict_to(te)
                for e in range(j, k):
                    self._apply_event(te, ev_k[e], ev_i[e])
                self._record(te)
            s.i_evt = k
            s.t_events = te

    def _idle_epoch(self, te: float, ev_k: list[int], j: int, k: int) -> bool:
        """True when events j:k at te (kinds ``ev_k``) would change nothing: wheel ticks with wheel aiding
        off, history ticks within one history period of the last recorded epoch."""
        last_t = self._hist.last_t
        aligning, sw = self.heading.aligning, self._s.switches
        for e in range(j, k):
            kind = ev_k[e]
            if kind == _K_WHEEL:
                if aligning or sw["wheel_speed"] or sw["nhc"]:
                    return False
            elif kind == _K_TICK:
                if aligning or last_t is None or te - last_t >= 1.0 / self.cfg.history_rate_hz - 1e-9:
                    return False
            else:
                return False
        return True

    def run(self) -> Tracker:
        """Process the whole recording."""
        self.advance_to(float(self.imu.t[-1]))
        return self

    def snapshot(self) -> TrackerSnapshot:
        return TrackerSnapshot(None if self.ekf is None else self.ekf.snapshot(), self.heading.snapshot(),
                               None if self._windows is None else self._windows.snapshot(),
                               copy.deepcopy(self._s), len(self._hist), len(self.updates), len(self.events),
                               None if self.smoother_store is None else self.smoother_store.snapshot())

    def restore(self, s: TrackerSnapshot) -> None:
        if s.ekf is None:
            self.ekf = None
        else:
            if self.ekf is None:
                self._initialize()
            assert self.ekf is not None
            self.ekf.restore(s.ekf)
        self.heading.restore(s.heading)
        if self._windows is not None and s.windows is not None:
            self._windows.restore(s.windows)
        self._s = copy.deepcopy(s.state)
        self._hist.truncate(s.n_hist)
        self._hist_cache = None
        del self.updates[s.n_upd:]
        del self.events[s.n_evt:]
        st = self.smoother_store
        if st is not None and s.smoother is not None:
            st.restore(s.smoother)
            if self.ekf is not None:
                self.ekf.transitions = st.log

    @property
    def history(self) -> History:
        """Per-epoch arrays (copies); rebuilt only when epochs were added or dropped since the last access."""
        c = self._hist_cache
        if c is None or len(c.t) != len(self._hist):
            self._hist_cache = History(**self._hist.slice(0, len(self._hist)))
        return self._hist_cache

    def smoothed_history(self, through_alignment: bool = True) -> History:
        """The RTS-smoothed history of the epochs so far (needs ``TrackerConfig.store_smoother``; through a
        GNSS heading alignment by a hindsight second pass: :func:`filters.smoother_align.smooth_tracker`)."""
        if self.smoother_store is None:
            raise ValueError("smoothing needs TrackerConfig(store_smoother=True) (nothing was recorded)")
        return smooth_tracker(self, through_alignment)

    @property
    def n_epochs(self) -> int:
        """Number of history epochs recorded so far (grows as the tracker advances)."""
        return len(self._hist)

    def history_slice(self, a: int, b: int, fields: tuple[str, ...] = HIST_FIELDS) -> dict[str, np.ndarray]:
        """Epochs ``a:b`` of the history as arrays, converting only that slice (cheap to poll
        incrementally, unlike :attr:`history`, which materializes everything)."""
        unknown = set(fields) - set(HIST_FIELDS)
        if unknown:
            raise KeyError(f"unknown history fields {sorted(unknown)}; known: {HIST_FIELDS}")
        return self._hist.slice(a, b, fields)

    def counts(self) -> dict[str, dict[str, int]]:
        """Accepted and rejected update counts per kind."""
        acc: dict[str, int] = {}
        rej: dict[str, int] = {}
        for u in self.updates:
            d = acc if u.accepted else rej
            d[u.kind] = d.get(u.kind, 0) + 1
        return {"accepted": acc, "rejected": rej}

    # --- prediction and IMU gaps ------------------------------------------------------------------
    def _coast(self, t: float, last: int, resume: int | None = None) -> None:
        """Bridge the gap after sample ``last`` up to ``t`` (to sample ``resume``, if given)."""
        ekf, cfg, imu = self.ekf, self.cfg, self.imu
        assert ekf is not None
        r = None if resume is None else (imu.f[resume], imu.w[resume])
        br = None  # the other streams' bridge (filters.gap_bridge), with wheel speed on
        if cfg.gap_bridge and self._s.switches["wheel_speed"]:
            br = self._bridge = self._bridge or GapBridge(self.recording, cfg, self.geom, float(imu.t[0]))
            if not (br.open(ekf) if ekf.t <= imu.t[last] else is_open(ekf)):
                br = None
            else:  # the bridge measures the gap with the same samples: no heading increment spans it
                end_intervals(ekf)
        yaw_rate = None if br is None else br.mean_yaw_rate(ekf.t, t)
        if yaw_rate is None and self.geom.role == "wheel":
            k0 = int(np.searchsorted(imu.t, imu.t[last] - cfg.gap_yaw_rate_window_s))
            yaw_rate = yaw_rate_before(dcm1(ekf.x.q_nb), self.geom.axle_b, imu.t[k0:last + 1],
                                       imu.w[k0:last + 1], ekf.x.b_g)
        coast(ekf, self.geom, t, cfg.gap_accel_std, cfg.gap_att_rate_std, cfg.gap_tilt_std, r,
              yaw_rate or 0.0, float(t - imu.t[last]))
        m = None if br is None or resume is None else br.close(ekf)
        if m is not None:
            self._update(t, m)
        if resume is not None:
            drop_bridge(ekf)
        if self.heading.aligning:
            self.heading.path_break()

    def _predict_to(self, t: float) -> None:
        ekf, imu, s = self.ekf, self.imu, self._s
        assert ekf is not None
        t_imu, f, w = imu.t, imu.f, imu.w
        j = int(t_imu.searchsorted(t, side="right"))  # the method: no wrapper call
        i = s.i_imu
        gaps = imu.gap_idx
        if gaps.size == 0:
            while i < j:
                k = min(j, i + MAX_BLOCK)
                ekf.predict(t_imu[i:k], f[i:k], w[i:k])
                i = k
        else:
            while i < j:
                a = int(np.searchsorted(gaps, i))
                g = int(gaps[a]) if a < gaps.size else j
                if g == i:  # samples resume at i after a gap: bridge to it
                    self._coast(float(t_imu[i]), i - 1, resume=i)
                    self.events.append(gap_event(self.cfg.imu_id, float(t_imu[i - 1]), float(t_imu[i]),
                                                 self.geom.role == "wheel"))
                    i += 1
                    continue
                k = min(j, i + MAX_BLOCK, g)
                ekf.predict(t_imu[i:k], f[i:k], w[i:k])
                i = k
            a = int(np.searchsorted(gaps, j))
            if a < gaps.size and gaps[a] == j and t > ekf.t:
                self._coast(t, j - 1)  # an epoch inside a gap
        if imu.skip_idx.size:
            self.events.extend(imu.skip_events(s.i_imu, j))
        s.i_imu = max(s.i_imu, j)
        self._drain_notes()

    # --- updates ----------------------------------------------------------------------------------
    def _gnss_blocked(self, t: float) -> bool:
        s = self._s
        in_cfg = any(a <= t < b for a, b in self.cfg.gnss_outages)
        outage = in_cfg or bool(s.switches["gnss_outage"])
        if outage != s.in_outage:
            s.in_outage = outage
            self.events.append(Event(t, "GNSS outage started" if outage else "GNSS outage ended", "WARN"))
        return outage or not s.switches["gnss"]

    def _apply_event(self, t: float, kind: int, i: int) -> None:
        ekf, sw, aligning = self.ekf, self._s.switches, self.heading.aligning
        assert ekf is not None
        if kind == _K_GNSS:
            if not self._gnss_blocked(t):
                if aligning:
                    g = self.recording.gnss
                    assert g is not None
                    ev = self.heading.collect(ekf, t, g.p_n[i], self._gnss_std(i), self.imu.t, self.imu.w,
                                              self.recording)
                    if ev is not None:
                        self.events.append(ev)
                else:
                    self._update(t, self._gnss_measurement(t, i))
        elif kind == _K_WHEEL and not is_open(ekf):  # a bridged IMU gap: the bridge has the wheels
            if sw["wheel_speed"] or sw["nhc"]:
                self._wheel_epoch(t, sw["wheel_speed"] or aligning, sw["nhc"] or aligning)
                if sw["wheel_speed"] and not aligning and (self._odo_pair or self._chassis):
                    self._increment_epoch(t, i)
            elif aligning:  # the aiding of the heading alignment alone: own wheel speed, then NHC
                self._update(t, wheel_speed(ekf.x, self.geom, ekf.w_prev, self.cfg.wheel_speed_std))
                std_v = self.cfg.nhc_std[1] if self.cfg.nhc_vertical else None
                self._update(t, nhc(ekf.x, self.geom, ekf.w_prev, self.cfg.nhc_std[0], std_v))
            on = self._still is not None and (sw["wheel_speed"] or aligning or self.cfg.zupt)
            if on and self._still.still(self.geom, ekf.w_prev, self.imu.t, self.imu.w,
                                        t - 1.0 / self.cfg.wheel_rate_hz, t):
                self._update(t, zero_velocity(ekf.x, self.cfg.zupt_std))
        elif kind == _K_WM_START and not aligning:
            assert self._windows is not None
            self._windows.start(ekf, t, i, sw["wminet"] and sw["wminet_mode"] == "relative")
        elif kind == _K_WM_END and not aligning:
            assert self._windows is not None
            self._windows.end(ekf, t, i, sw["wminet"], sw["wminet_mode"] == "relative", sw["wminet_anchor"],
                              sw["wminet_r_scale"], lambda m: self._update(t, m))

    def _wheel_epoch(self, t: float, speed: bool, constrain: bool) -> None:
        """The own wheel speed, the NHC and the other wheels' speeds as one stacked update, gated per row
        (:func:`filters.wheel_kernels.wheel_epoch`, :meth:`filters.esekf.ESEKF.apply_rows`); one update record
        per kind (``wheel_speed``, ``nhc``, ``wheel_speed:<imu>``). Another wheel counts where its stream
        has samples around the state's time (no gap)."""
        ekf, cfg, geom = self.ekf, self.cfg, self.geom
        assert ekf is not None
        o = self._oth
        if o is None:
            o = self._oth = other_streams(self.recording, cfg, self.others, float(self.imu.t[0]),
                                          self._nhc_vars.size)
        stacked_update(ekf, cfg, geom, o, self._nhc_vars, self._gate1, self._s.rejects, speed, constrain, t,
                       self.updates, self.events, self._drain_notes)

    def _increment_epoch(self, t: float, i: int) -> None:
        """At wheel epoch ``i``: each heading-increment source whose interval ends closes it (its update)
        and opens the next one (:mod:`filters.odometry`; one clone per source, see docs/filter.md)."""
        ekf = self.ekf
        assert ekf is not None
        if self._odo is None:
            self._odo = heading_increments(self.recording, self.cfg, self.geom, self._odo_pair, self._chassis,
                                           float(self.imu.t[0]), self.events)
        for src, every in self._odo:
            if i % every == 0:
                m = src.close(ekf)
                if m is not None:
                    self._update(t, m)
                src.open(ekf)

    def _update(self, t: float, m: Measurement, kind: str | None = None) -> UpdateRecord | None:
        """Gated update. After ``gate_max_rejects`` consecutive rejections of GNSS fixes a wheel-IMU
        filter that is lost (:meth:`filters.heading.HeadingAligner.lost`) re-aligns its heading; any
        other kind re-opens its gate once."""
        assert self.ekf is not None
        cfg, rejects = self.cfg, self._s.rejects
        k = kind or m.kind
        n_rej = rejects.get(k, 0)
        may_realign = k == "gnss" and self.geom.role == "wheel" and cfg.gate_prob is not None and cfg.realign
        if may_realign and n_rej >= cfg.gate_max_rejects and self.heading.lost(t):
            rejects[k] = 0
            self.events.append(self.heading.start_realign(self.ekf, t, n_rej))
            return None
        gate = cfg.gate_prob if n_rej < cfg.gate_max_rejects or may_realign else None
        if gate is None and cfg.gate_prob is not None:
            self.events.append(Event(t, f"{k}: {n_rej} consecutive rejections, gate re-opened", "WARN"))
        upd = self.ekf.update(k, m.z, m.h, m.H, m.R, gate_prob=gate, t=t)
        self.updates.append(upd)
        self._drain_notes()
        if upd.accepted:
            rejects[k] = 0
            if k == "gnss":
                self.heading.clear_rejected()
        elif upd.reason:  # refused before gating (NaN/Inf): says nothing about the filter, not counted
            self.events.append(Event(t, f"{upd.kind} update rejected ({upd.reason})", "WARN"))
        else:
            rejects[k] = n_rej + 1
            if may_realign:
                sig = math.sqrt(0.5 * (float(m.R[0, 0]) + float(m.R[1, 1])))
                self.heading.note_rejected(t, upd.z, upd.innovation, sig)
            gate_txt = "no gate" if upd.gate is None else f"> {upd.gate:.1f}"
            self.events.append(Event(t, f"{upd.kind} update rejected (NIS {upd.nis:.1f} {gate_txt})", "WARN"))
        return upd

    def _drain_notes(self) -> None:
        """Move the ESEKF's repair notes (covariance repairs) into the event log."""
        assert self.ekf is not None
        if self.ekf.notes:
            self.events.extend(Event(t, text, "WARN") for t, text in self.ekf.notes)
            self.ekf.notes.clear()

    def _gnss_std(self, i: int) -> np.ndarray:
        """1-sigma E, N, U of fix i [m] (:func:`filters.measurements.gnss_std_table`, built once) times
        sqrt of the current R inflation."""
        tab = self._gnss_std_tab
        if tab is None:
            g = self.recording.gnss
            assert g is not None
            tab = self._gnss_std_tab = gnss_std_table(g, self.cfg.gnss_std, self.cfg.gnss_default_std)
        return tab[i] * math.sqrt(self._s.switches["gnss_r_scale"])

    def _gnss_measurement(self, t: float, i: int) -> Measurement:
        g = self.recording.gnss
        assert g is not None and self.ekf is not None
        return gnss_position(self.ekf.x, self.geom, g.p_n[i], self._gnss_std(i), dt=t - self.ekf.t,
                             tilt=axle_tilt(self.ekf, self.geom) if self.cfg.axle_tilt_models else None)

    def _record(self, t: float) -> None:
        assert self.ekf is not None
        h = self._hist
        if h.n and h.last_t >= t:
            return
        ref = None
        if self.heading.aligning:  # a held GNSS-only position changes at fixes: recorded at them and ticks
            ref = self.heading.gnss_reference(self.ekf.x, t - self.ekf.t)
            t_fix = self.heading.s.t_last_fix
            if ref is None or (not ref[2] and h.n and t_fix is not None and t_fix <= h.last_t
                               and t - h.last_t < 1.0 / self.cfg.history_rate_hz - 1e-9):
                return
        record_epoch(h, t, self.ekf.x, self.ekf.P, t - self.ekf.t, self.geom,
                     None if ref is None else ref[:2])
        if self.smoother_store is not None:
            self.smoother_store.mark(self.ekf.x, self.ekf.P, t - self.ekf.t, self.ekf)

    # --- initialization ---------------------------------------------------------------------------
    def _initialize(self) -> None:
        imu = self.imu
        ini = initial_state(self.cfg, self.geom, self.recording, imu.t, imu.f, imu.w)
        k0, t0 = ini.k0, float(imu.t[ini.k0])
        self.events.extend(ini.events)
        self.ekf = ESEKF(ini.x, ini.P0, t0, imu.f[k0], imu.w[k0], self.cfg.noise, self.settings,
                         self.cfg.discretization, repair_indefinite=True)
        if self.smoother_store is not None:
            self.ekf.transitions = self.smoother_store.log
        s = self._s
        s.i_imu = k0 + 1
        s.i_evt = int(np.searchsorted(self._ev_t, t0, side="right"))
        s.t_events = t0
        s.t = t0
        if self.cfg.heading == "gnss":
            self.heading.begin(t0)
        else:
            self.heading.known(t0)
        self._record(t0)
