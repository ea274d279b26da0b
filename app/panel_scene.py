"""The panel's live top-down view: viser's 3D scene seen from above, drawn as the replay goes.

Ground truth is drawn once; every run's track, the GNSS fixes, the absolute WMINet fixes and each
run's current k-sigma covariance ellipse are added on every :meth:`LiveScene.refresh` (the panel's
refresh thread, a few times a second): only what is new since the last refresh goes out, as one
line-segment or point-cloud node per series, so a browser draws a few small nodes per refresh
however long the session. Every :data:`MERGE_EVERY` chunks a series is re-sent as one node (fewer
nodes for three.js to walk). A restart or a backward seek (a new engine generation, or a run's
results cut back) clears the dynamic nodes and draws again from the run's results.

Reads the engine's :meth:`~app.engine.ReplayEngine.results` chunk lists while the engine appends to
them: a chunk is read only once all three of ``t``, ``p_n``, ``P_pp`` have it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .rerun_paths import GNSS_COLOR, GT_COLOR, WMINET_COLOR, ellipse_points, run_color

MERGE_EVERY = 40
"""Chunks of one series before they are replaced by one node."""
MAX_TRUTH_POINTS = 5000
"""Ground truth is decimated to at most this many points (it is drawn once)."""


TRACK_Z = 0.05
"""Height [m] tracks and ellipses are drawn at, above the fixes (z = 0), so a dense cloud of fixes
does not hide a track."""


def segments(points: np.ndarray, z: float = TRACK_Z) -> np.ndarray:
    """A polyline (N, 2|3) -> line segments (N-1, 2, 3) in the plane at height ``z``, float32."""
    p = np.full((len(points), 3), z, dtype=np.float32)
    p[:, :2] = np.asarray(points, dtype=float)[:, :2]
    return np.stack([p[:-1], p[1:]], axis=1)


class _Series:
    """One growing series drawn as chunk nodes, merged every :data:`MERGE_EVERY` chunks."""

    def __init__(self, scene: Any, name: str, color: tuple[int, int, int], kind: str, size: float) -> None:
        self.scene, self.name, self.color, self.kind, self.size = scene, name, color, kind, size
        self.chunks: list[Any] = []  # handles of the chunk nodes
        self.points: list[np.ndarray] = []  # everything drawn, for the merge
        self.merged: Any = None
        self.last: np.ndarray | None = None  # the last track point (a new chunk starts there)

    def _node(self, name: str, pts: np.ndarray) -> Any:
        if self.kind == "line":
            return self.scene.add_line_segments(name, segments(pts), self.color, thickness=self.size,
                                                thickness_units="screen")
        p = np.zeros((len(pts), 3), dtype=np.float32)
        p[:, :2] = pts[:, :2]
        return self.scene.add_point_cloud(name, p, self.color, point_size=self.size, point_shape="circle",
                                          precision="float32")

    def append(self, pts: np.ndarray) -> None:
        pts = np.asarray(pts, dtype=float)
        if not len(pts):
            return
        if self.kind == "line" and self.last is not None:
            pts = np.vstack([self.last[None], pts])
        if self.kind == "line":
            self.last = pts[-1]
            if len(pts) < 2:
                return
        self.points.append(pts)
        self.chunks.append(self._node(f"{self.name}/c{len(self.points)}", pts))
        if len(self.chunks) >= MERGE_EVERY:
            whole = np.vstack(self.points) if self.kind != "line" else _join_polyline(self.points)
            self.points = [whole]
            self.merged = self._node(f"{self.name}/merged", whole)  # same name: replaces the old merge
            for h in self.chunks:
                h.remove()
            self.chunks = []

    def clear(self) -> None:
        for h in [*self.chunks, *([self.merged] if self.merged is not None else [])]:
            h.remove()
        self.chunks, self.points, self.merged, self.last = [], [], None, None


def _join_polyline(parts: list[np.ndarray]) -> np.ndarray:
    """Chunks that each start at the previous chunk's last point -> one polyline."""
    return np.vstack([parts[0], *[p[1:] for p in parts[1:]]])


class LiveScene:
    """The top-down view of one engine in a viser server's scene."""

    def __init__(self, server: Any, engine: Any, k_sigma: float) -> None:
        self.scene = server.scene
        self.engine = engine
        self.k_sigma = k_sigma
        rec = engine.recording
        self.scene.set_up_direction("+z")
        extent_pts = []
        if rec.truth is not None and len(rec.truth) >= 2:
            p = np.asarray(rec.truth.p_n, float)
            step = max(1, len(p) // MAX_TRUTH_POINTS)
            self.scene.add_line_segments("/truth", segments(p[::step]), GT_COLOR, thickness=2.0,
                                         thickness_units="screen")
            extent_pts.append(p[:, :2])
        if rec.gnss is not None and len(rec.gnss):
            extent_pts.append(np.asarray(rec.gnss.p_n, float)[:, :2])
        self._camera(np.vstack(extent_pts) if extent_pts else np.zeros((1, 2)), server)
        self._runs = [s.name for s in engine.specs]
        self._absolute_wminet = {s.name: bool(s.config.wminet) and s.config.wminet_mode == "absolute"
                                 for s in engine.specs}
        self._generation: int | None = None
        self._reset()

    def _camera(self, en: np.ndarray, server: Any) -> None:
        lo, hi = np.nanmin(en, axis=0), np.nanmax(en, axis=0)
        centre = 0.5 * (lo + hi)
        span = float(max(np.max(hi - lo), 5.0))
        cam = server.initial_camera
        cam.look_at = (float(centre[0]), float(centre[1]), 0.0)
        # straight above, nudged south so "up" on screen is north (a view along +z has no up)
        cam.position = (float(centre[0]), float(centre[1]) - 0.02 * span, 1.1 * span)

    def draw_smoothed(self, generation: int, run: str, p_n: np.ndarray) -> bool:
        """Draw a run's smoothed track (engine generation ``generation``; dropped when the scene has
        moved on to another). Call under the panel's refresh lock. Returns whether it was drawn."""
        from .rerun_paths import smoothed_color

        if generation != self.engine.status.generation or len(p_n) < 2:
            return False
        if self._generation != generation:  # the scene has not seen this generation yet: catch up first
            self._reset()
            self._generation = generation
        self._smoothed[run] = self.scene.add_line_segments(
            f"/runs/{run}/smoothed", segments(p_n, 2 * TRACK_Z), smoothed_color(self._runs.index(run)),
            thickness=2.5, thickness_units="screen")
        return True

    def _reset(self) -> None:
        for s in getattr(self, "_series", {}).values():
            s.clear()
        for h in getattr(self, "_smoothed", {}).values():
            h.remove()
        self._smoothed: dict[str, Any] = {}  # run -> the smoothed track's node
        self._series: dict[str, _Series] = {"gnss": _Series(self.scene, "/gnss", GNSS_COLOR, "points", 0.25)}
        for i, name in enumerate(self._runs):
            self._series[f"{name}.track"] = _Series(self.scene, f"/runs/{name}/track", run_color(i), "line",
                                                    2.5)
            self._series[f"{name}.wminet"] = _Series(self.scene, f"/runs/{name}/wminet", WMINET_COLOR,
                                                     "points", 0.12)
        self._cursor = {name: 0 for name in self._runs}  # result chunks drawn
        self._upd_cursor = {name: 0 for name in self._runs}
        self._gnss_cursor = 0

    def refresh(self) -> None:
        """Draw what the engine produced since the last call (any thread; one at a time)."""
        st = self.engine.status
        results = self.engine.results()
        cut = any(len(results[n].t) < self._cursor[n] or len(results[n].updates) < self._upd_cursor[n]
                  for n in self._runs if n in results)
        if st.generation != self._generation or cut:
            self._reset()
            self._generation = st.generation
        g = self.engine.recording.gnss
        if g is not None and len(g):
            k = int(np.searchsorted(g.t, st.t, side="right"))
            if k > self._gnss_cursor:
                self._series["gnss"].append(np.asarray(g.p_n[self._gnss_cursor:k], float))
                self._gnss_cursor = k
        for name in self._runs:
            r = results.get(name)
            if r is None:
                continue
            n = min(len(r.t), len(r.p_n), len(r.P_pp))
            if n > self._cursor[name]:
                new = r.p_n[self._cursor[name]:n]
                self._series[f"{name}.track"].append(np.vstack(new))
                self._cursor[name] = n
                P = np.asarray(r.P_pp[n - 1][-1], float)[:2, :2]
                centre = np.asarray(r.p_n[n - 1][-1], float)[:2]
                ring = ellipse_points(centre[None], P[None], self.k_sigma)[0]
                color = self._series[f"{name}.track"].color
                self.scene.add_line_segments(f"/runs/{name}/ellipse", segments(ring), color, thickness=1.5,
                                             thickness_units="screen")
            ups = r.updates[self._upd_cursor[name]:]
            self._upd_cursor[name] += len(ups)
            if self._absolute_wminet[name]:
                z = [u.z[:2] for u in ups if u.kind == "wminet" and u.z is not None and u.z.size in (2, 3)]
                if z:
                    self._series[f"{name}.wminet"].append(np.asarray(z))
