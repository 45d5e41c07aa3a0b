"""The mmTunnel pipeline and its five baselines behind one interface.

    det = detector.make("mmtunnel", params)
    result = det.process(points, t)    # points: (n, 3) x, y, v_d, tunnel frame

Methods (mmTunnel Section 3.2.1): ``raw`` (all points clustered), ``ghost_removal``
(ghosts dropped), ``least_distance`` and ``least_path_loss`` (one selection
criterion), ``curve_model`` (Appendix A's curved centerline instead of path
segments) and ``mmtunnel`` (both criteria fused, Eq. 17).

Points with non-finite coordinates are dropped before anything else (filterpy-
style filters turn a whole state into NaN after one NaN measurement); their
count is in ``FrameResult.dropped``. Points beyond the modelled tunnel are
labelled (ghost or not) but never corrected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .clustering import cluster_centres, dbscan, scaled_features
from .correction import (candidates, curve_candidates, distance_choice, distance_pick,
                         label_ghosts, path_loss_choice, select)
from .model import TunnelModel, build_model
from .params import NAME_HINT_CUTOFF, DetectorParams, nearest_name
from .tracking import TRACK_DTYPE, Tracker, tracks_of

#: the paper's method and its five baselines (detector.Detector)
PAPER_METHODS = ("raw", "ghost_removal", "least_distance", "least_path_loss", "curve_model",
                 "mmtunnel")
#: every method :func:`make` builds: the paper's and mmtunnel_plus (detector.plus)
METHODS = PAPER_METHODS + ("mmtunnel_plus",)


@dataclass(frozen=True)
class FrameResult:
    """What one frame gives.

    Attributes:
        is_ghost: (n,) per input point, outside the drivable lanes (Section 2.1).
        corrected: (n, 2) position used for clustering (the point itself when
            normal; the corrected position of a ghost; NaN when the point was not
            used: a ghost with no candidate, a ghost the method drops, a ghost
            beyond the modelled tunnel, or a non-finite input).
        tracks: TRACK_DTYPE confirmed tracks (id, x, y, vx, vy, coasting).
        dropped: number of non-finite input points.
    """

    is_ghost: np.ndarray
    corrected: np.ndarray
    tracks: np.ndarray
    dropped: int = 0


@dataclass(frozen=True)
class FramesResult:
    """What :meth:`Detector.process_frames` gives for consecutive frames.

    Attributes:
        is_ghost, corrected: per input point, as in FrameResult.
        tracks: TRACK_DTYPE, every frame's tracks one after the other.
        n_tracks: (F,) how many of them each frame has.
        dropped: (F,) non-finite input points per frame.
    """

    is_ghost: np.ndarray
    corrected: np.ndarray
    tracks: np.ndarray
    n_tracks: np.ndarray
    dropped: np.ndarray


def frame_times(times, last: float | None) -> list[float]:
    """The frames' times as floats, checked: finite, and never earlier than the one
    before (``last``: the detector's previous frame's, or None)."""
    times = [float(t) for t in times]
    for t in times:
        if not math.isfinite(t):
            raise ValueError(f"frame time t must be finite, got {t!r}")
        if last is not None and t < last:
            raise ValueError(f"frame time went backwards: t={t} after t={last}")
        last = t
    return times


class Detector:
    """One method of the pipeline; stateful (tracker, previous detections)."""

    def __init__(self, method: str, params: DetectorParams, model: TunnelModel | None = None):
        if method not in PAPER_METHODS:
            raise ValueError(f"unknown detector method {method!r}"
                             f"{nearest_name(method, METHODS, NAME_HINT_CUTOFF)}; allowed: "
                             f"{', '.join(METHODS)}")
        self.method, self.params = method, params
        self.model = model if model is not None else build_model(params.tunnel, params.algorithm)
        a = params.algorithm
        self.tracker = Tracker(a.gate_m, a.confirm_hits, a.max_misses, a.accel_noise,
                               a.meas_noise_m, a.output_coasting)
        self._previous = np.zeros((0, 4))     # the previous frame's tracks: x, y, vx, vy
        self._t: float | None = None
        # Algorithm.centre = "direct": corrected ghosts place a cluster only when it has
        # no direct point (raw uses its ghosts uncorrected, as measured points)
        self._direct_first = a.centre == "direct" and method != "raw"

    def process(self, points: np.ndarray, t: float) -> FrameResult:
        """One frame: points (n, 3) x, y (tunnel frame, m), v_d (m/s); t in s,
        not earlier than the previous frame's."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        res = self.process_frames(pts, np.array([0, len(pts)]), [t])
        return FrameResult(res.is_ghost, res.corrected, res.tracks, int(res.dropped[0]))

    def process_frames(self, points: np.ndarray, bounds, times) -> "FramesResult":
        """Consecutive frames at once, the same as :meth:`process` frame by frame (the
        same numbers, bit for bit): frame f is points[bounds[f]:bounds[f + 1]] at
        times[f].

        What does not depend on the tracker is computed for all frames in one go:
        ghost labels, candidates, the path-loss choice, and for mmtunnel every place
        a ghost can end up (the path-loss choice, or its mean with one of its
        candidates, Eq. 17) with its road frame and clustering features. Frame by
        frame remain the distance choice (it needs the previous frame's tracks),
        DBSCAN, the cluster centres and the tracker."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        bounds = np.asarray(bounds, dtype=np.int64)
        times = frame_times(times, self._t)
        n_frames = len(times)
        finite = np.isfinite(pts).all(axis=1)
        n = len(pts)
        corrected = np.full((n, 2), np.nan)
        is_ghost = np.zeros(n, bool)
        a = self.params.algorithm
        idx = np.flatnonzero(finite)
        # frame f's finite points are idx[fb[f]:fb[f + 1]]
        fb = np.searchsorted(idx, bounds)
        dropped = np.diff(bounds) - np.diff(fb)
        x, y, v = pts[idx, 0], pts[idx, 1], pts[idx, 2]
        ghost, in_model, seg, s, lat = label_ghosts(self.model, x, y)
        is_ghost[idx] = ghost
        use_xy = np.column_stack([x, y])
        use = ~ghost
        method = self.method
        g = gb = ig = tx = ty = cb = sig_x = sig_y = None
        if method == "raw":
            use = np.ones(len(idx), bool)
        elif method != "ghost_removal":
            g = np.flatnonzero(ghost & in_model)
            gb = np.searchsorted(g, fb)                # frame f's ghosts: g[gb[f]:gb[f + 1]]
            if method != "curve_model":
                ig, _, _, tx, ty, lp = candidates(self.model, self.params.radar, a, x[g], y[g],
                                                  seg[g], lat[g])
                cb = np.searchsorted(ig, gb)           # frame f's candidates: [cb[f]:cb[f + 1]]
                sig_x, sig_y = path_loss_choice(ig, tx, ty, lp, len(g))
            if method in ("least_path_loss", "mmtunnel"):
                # a ghost with a candidate is used either way: at its path-loss choice,
                # or (mmtunnel) moved to a mean with a candidate near an anchor below
                self._apply(g, sig_x, sig_y, use_xy, use)
        if method in ("least_distance", "curve_model"):
            tracks = self._frames_by_frame(times, fb, g, gb, x, y, v, seg, s, lat, ghost,
                                           use_xy, use, ig, tx, ty, cb)
        else:
            # corrected ghosts are clustered in the road frame of their new place
            s_use, n_use = s.copy(), lat.copy()
            moved_all = ghost & use
            if moved_all.any():
                _, s_use[moved_all], n_use[moved_all] = self.model.locate(use_xy[moved_all, 0],
                                                                          use_xy[moved_all, 1])
            features = scaled_features(n_use, s_use, v, a.weights)
            used = np.flatnonzero(use)                 # frame f's: used[ub[f]:ub[f + 1]]
            ub = np.searchsorted(used, fb).tolist()
            fused = None
            if method == "mmtunnel" and len(ig):
                # Eq. 17 for every candidate: the mean with the ghost's path-loss choice
                fx = 0.5 * (sig_x[ig] + tx)
                fy = 0.5 * (sig_y[ig] + ty)
                _, fs, fn = self.model.locate(fx, fy)
                fused = (np.column_stack([fx, fy]),
                         scaled_features(fn, fs, v[g[ig]], a.weights),
                         (np.cumsum(use) - 1)[g])      # row in ``used`` of each ghost
                pick = np.full(len(g), -1)
                cb = cb.tolist()
            tracks = []
            direct_first = self._direct_first
            for f in range(n_frames):
                t = times[f]
                k = used[ub[f]:ub[f + 1]]
                if len(k):
                    xy_k = use_xy[k]
                    feat = features[k]
                    if fused is not None and cb[f + 1] > cb[f]:
                        c0, c1 = cb[f], cb[f + 1]
                        anchors = self._anchors(t)
                        gd, cd = distance_pick(ig[c0:c1], tx[c0:c1], ty[c0:c1], anchors,
                                               a.d_max_m)
                        if len(gd):
                            cd = cd + c0
                            pick[gd] = cd
                            rows = fused[2][gd] - ub[f]
                            xy_k[rows] = fused[0][cd]
                            feat[rows] = fused[1][cd]
                    labels = dbscan(feat, a.d_clu, a.min_samples)
                    centres, _ = cluster_centres(xy_k[:, 0], xy_k[:, 1], labels,
                                                 ghost[k] if direct_first else None)
                else:
                    centres = np.zeros((0, 2))
                step = self.tracker.advance(centres, t)
                self._previous = step[1]
                tracks.append(step)
            if fused is not None:
                moved = pick >= 0
                use_xy[g[moved]] = fused[0][pick[moved]]
        if n_frames:
            self._t = times[-1]
        corrected[idx[use]] = use_xy[use]
        counts = np.array([len(ids) for ids, _, _ in tracks], dtype=np.int64)
        all_tracks = tracks_of(*(np.concatenate(c) for c in zip(*tracks))) if tracks else \
            np.zeros(0, TRACK_DTYPE)
        return FramesResult(is_ghost, corrected, all_tracks, counts, dropped)

    def _frames_by_frame(self, times, fb, g, gb, x, y, v, seg, s, lat, ghost, use_xy, use,
                         ig, tx, ty, cb) -> list:
        """least_distance and curve_model: which ghosts are used depends on the
        tracks, so the correction, the road frame of the corrected ghosts and the
        features are computed frame by frame too."""
        a = self.params.algorithm
        method = self.method
        fb, gb = fb.tolist(), gb.tolist()
        if cb is not None:
            cb = cb.tolist()
        tracks = []
        for f in range(len(times)):
            t = times[f]
            f0, f1 = fb[f], fb[f + 1]
            if gb[f + 1] > gb[f]:
                gf = g[gb[f]:gb[f + 1]]
                if method == "curve_model":
                    cx, cy = self._correct(x[gf], y[gf], seg[gf], lat[gf], t)
                else:                                   # least_distance
                    c0, c1 = cb[f], cb[f + 1]
                    cx = np.full(len(gf), np.nan)
                    cy = np.full(len(gf), np.nan)
                    if c1 > c0:
                        distance_choice(ig[c0:c1] - gb[f], tx[c0:c1], ty[c0:c1],
                                        self._anchors(t), a.d_max_m, cx, cy)
                self._apply(gf, cx, cy, use_xy, use)
            k = f0 + np.flatnonzero(use[f0:f1])
            if len(k):
                moved = ghost[k]                 # corrected ghosts: road frame of the new place
                s_k, n_k = s[k], lat[k]
                if moved.any():
                    _, s_k[moved], n_k[moved] = self.model.locate(use_xy[k[moved], 0],
                                                                  use_xy[k[moved], 1])
                labels = dbscan(scaled_features(n_k, s_k, v[k], a.weights), a.d_clu,
                                a.min_samples)
                xy_k = use_xy[k]
                centres, _ = cluster_centres(xy_k[:, 0], xy_k[:, 1], labels,
                                             moved if self._direct_first else None)
            else:
                centres = np.zeros((0, 2))
            step = self.tracker.advance(centres, t)
            self._previous = step[1]
            tracks.append(step)
        return tracks

    @staticmethod
    def _apply(gi, cx, cy, use_xy, use) -> None:
        """Ghosts gi with a finite correction (cx, cy) are used, at that place."""
        ok = np.isfinite(cx)
        use_xy[gi[ok]] = np.column_stack([cx[ok], cy[ok]])
        use[gi[ok]] = True

    def _anchors(self, t: float) -> np.ndarray:
        """Eq. 16's reference positions: the previous frame's detections, or the
        tracker's predictions of the confirmed tracks for this frame."""
        if self.params.algorithm.use_predictions:
            pred = self.tracker.predict(t)
            return pred[self.tracker.confirmed]
        return self._previous[:, :2]

    def _correct(self, gx, gy, seg, lat, t):
        a = self.params.algorithm
        mode = {"least_distance": "distance", "least_path_loss": "path_loss"}.get(
            self.method, "fused")
        if self.method == "curve_model":
            ig, tx, ty, lp = self._curve_candidates(gx, gy, seg, lat)
        else:
            ig, _, _, tx, ty, lp = candidates(self.model, self.params.radar, a, gx, gy, seg, lat)
        return select(ig, tx, ty, lp, len(gx), self._anchors(t), a.d_max_m, mode)

    def _curve_candidates(self, gx, gy, seg, lat):
        """Appendix A: per ghost and sector of its side, the tangent at S (Newton on
        Eq. 23), then Eq. 5-13 along that tangent (:func:`correction.curve_candidates`)."""
        ig, _, tx, ty, lp, _ = curve_candidates(self.model, self.params.radar,
                                                self.params.algorithm, gx, gy, seg, lat)
        return ig, tx, ty, lp


def make(method: str, params: DetectorParams | None = None):
    """The detector of ``method`` (one of :data:`METHODS`) with ``params``: a
    :class:`Detector`, or for mmtunnel_plus a :class:`detector.plus.PlusDetector`."""
    params = params if params is not None else DetectorParams()
    if method == "mmtunnel_plus":
        from .plus import PlusDetector
        return PlusDetector(params)
    return Detector(method, params)


__all__ = ["Detector", "FrameResult", "FramesResult", "METHODS", "PAPER_METHODS", "TRACK_DTYPE",
           "make"]
