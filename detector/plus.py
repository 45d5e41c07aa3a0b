"""mmtunnel_plus: ghost correction that uses a corrected ghost only where it adds
information (issue 15; beyond the paper).

The paper's pipeline (Sections 2.1-2.5) corrects every ghost and clusters it with
the direct points. The twin's error budget showed where that loses: in curves the
ghost's own path segment is the wrong mirror; a corrected ghost of a vehicle
already in direct view lands beside it and drags its cluster or bridges two
queued cars; a mis-corrected ghost makes a false vehicle of its own; DBSCAN merges
queued vehicles. mmtunnel_plus keeps the paper's equations and changes what a
corrected ghost may do. Each idea is a field of :class:`~detector.params.Plus`
and can be switched off on its own (the README's ablation):

1. ``geometry = "tangent"`` - **the bounce's own mirror**: a ghost is mirrored
   across the centerline's tangent where the radar-to-ghost line meets the
   sector's reflection distance (Appendix A, Eq. 19-24, solved per sector), not
   across the path segment that holds the ghost (Eq. 9).
2. ``explain`` - **evidence-gated correction**: a ghost with any candidate within
   d_clu (Eq. 18's distance: it would join that point's cluster) of a direct point
   of its frame is explained by that vehicle; it is support and never moves a
   cluster. Only unexplained ghosts - the occluded case - are clustered.
3. ``conditioning`` - **a candidate's uncertainty**: a cluster's centre weighs a
   direct point 1 and a corrected ghost 1 / (1 + (S sigma_H / sigma)^2), S its
   sector's lateral shift per metre of scatterer height (Eq. 6-10 differentiated
   in H_car), sigma_H = ``height_sigma_m``, sigma the tracker's measurement noise
   (inverse-variance weighting); off, a ghost beside direct points weighs 0
   (Algorithm.centre = "direct") and 1 in a ghost-only cluster.
4. ``ghost_gate`` - **ghost-only clusters only where there is no direct
   evidence**: a cluster without a direct point updates a track only within d_max
   (Eq. 16's gate) of its prediction and starts a new track only farther than
   d_max from every track.
5. ``split`` - **track-guided clustering**: a cluster whose points lie nearest to
   two or more confirmed tracks' predictions (each within d_max) is split between
   them (queued vehicles that DBSCAN's 5.7 m longitudinal reach merges).
6. ``anchors = "tracks"`` - Eq. 16's references are every track's prediction for
   this frame (tentative ones too: an occluded vehicle's track is young), not the
   previous frame's reported detections.
7. Measured and left off by default (README): ``ghost_confirm_hits`` (a track that
   never had a direct cluster needs more hits), ``motion_check`` (and is confirmed
   only when it moves along the road), ``heights_m`` (several H_car hypotheses),
   ``max_sensitivity`` (no path-loss choice through ill-conditioned sectors).

The association is one global nearest-neighbour assignment over all clusters
(direct ones first was measured worse: it lets a direct cluster take a track an
occluded vehicle's ghosts were keeping). It uses only what a 2D radar reports
(x, y, v_d) and imports nothing from the other packages.
"""

from __future__ import annotations

import math

import numpy as np

from .clustering import dbscan, scaled_features
from .correction import _first_per_ghost, candidates, curve_candidates, label_ghosts
from .params import DetectorParams
from .tracking import TRACK_DTYPE, Tracker, tracks_of


def height_sensitivity(model, sector) -> np.ndarray:
    """|d dist_G2T / d H_car| (m/m) of Eq. 6-10 for 1-based sectors: how far a
    candidate moves across the road per metre its scatterer sits off H_car.

    dist_G2T = (|CD| - |DG|) (1 - cos 2 beta) / cos 2 beta with |CD| = |AD| sin(gamma)
    / sin(beta), |AD| = R + (H_c - H) / sin(alpha), |DG| = l_G + (H_c - H) / tan(alpha),
    so d/dH = (-sin(gamma) / (sin(alpha) sin(beta)) + 1 / tan(alpha)) (1 - cos 2 beta)
    / cos 2 beta: a property of the sector, the same for every ghost."""
    sector = np.asarray(sector, dtype=float)
    theta = model.theta
    hc, R = model.tunnel.center_height_m, model.tunnel.radius_m
    alpha = sector * theta - math.asin(hc / R)                  # Eq. 5
    gamma = (math.pi - theta) / 2
    beta = math.pi - alpha - gamma
    c2b = np.cos(2 * beta)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.abs((-math.sin(gamma) / (np.sin(alpha) * np.sin(beta)) + 1 / np.tan(alpha))
                   * (1 - c2b) / c2b)
    # where Eq. 6-10 have no value (a chord through the crown: 0 / 0) no candidate
    # exists either (detector.correction.candidates drops it)
    return np.where(np.isfinite(d), d, np.inf)


def track_split(labels, px, py, predictions, d_max: float) -> np.ndarray:
    """Track-guided splitting: each point claims its nearest prediction (n, 2) if
    within d_max; a cluster whose points claim two or more predictions is split
    between those, every point of it to the nearest of them (the first keeps the
    cluster's label, the others get new ones). Returns new labels."""
    out = np.asarray(labels).copy()
    if len(predictions) == 0 or len(out) == 0:
        return out
    d = np.hypot(px[:, None] - predictions[None, :, 0], py[:, None] - predictions[None, :, 1])
    near = d.argmin(axis=1)
    claim = np.where(d[np.arange(len(px)), near] < d_max, near, -1)
    nxt = out.max() + 1
    for c in np.unique(out[(claim >= 0) & (out >= 0)]):
        inc = np.flatnonzero(labels == c)
        claimed = np.unique(claim[inc][claim[inc] >= 0])
        if len(claimed) < 2:
            continue
        sub = d[np.ix_(inc, claimed)].argmin(axis=1)
        for q in range(1, len(claimed)):
            out[inc[sub == q]] = nxt
            nxt += 1
    return out


class PlusTracker(Tracker):
    """The GNN tracker with two kinds of measurement: clusters with a direct point and
    ghost-only clusters, associated in one assignment. ``ghost_gate`` (m, or None):
    a ghost-only cluster pairs with a track only within it, and starts a track only
    farther than it from every track. A track that never matched a direct cluster is
    confirmed after ``ghost_confirm`` hits and, if ``motion_ok(states)`` is given, only
    in a frame where that is true (once confirmed it stays so; a still track is never
    confirmed by it: a traffic radar's static-target filter leaves none)."""

    def __init__(self, *args, ghost_confirm: int = 3, ghost_gate: float | None = None,
                 motion_ok=None, **kw):
        super().__init__(*args, **kw)
        self.ghost_confirm = ghost_confirm
        self.ghost_gate = ghost_gate
        self.motion_ok = motion_ok
        self.direct = np.zeros(0, bool)      # has ever matched a cluster with a direct point

    def advance_two(self, direct: np.ndarray, ghost_only: np.ndarray, t: float):
        """Advance to t with the direct clusters' centres (k, 2) and the ghost-only
        clusters' (g, 2); returns what :meth:`Tracker.advance` returns."""
        self._predict_to(t)
        n = len(self.x)
        z = np.concatenate([np.reshape(direct, (-1, 2)), np.reshape(ghost_only, (-1, 2))])
        is_direct = np.r_[np.ones(len(direct), bool), np.zeros(len(ghost_only), bool)]
        matched_t = np.zeros(n, bool)
        matched_c = np.zeros(len(z), bool)
        ggate = self.gate if self.ghost_gate is None else self.ghost_gate
        if n and len(z):
            rows, cols = self._associate(z, np.where(is_direct, self.gate, ggate))
            self._update(rows, z[cols])
            matched_t[rows] = True
            matched_c[cols] = True
            self.direct[rows] |= is_direct[cols]
        new_direct = z[~matched_c & is_direct]
        new_ghost = z[~matched_c & ~is_direct]
        self.hits = np.where(matched_t, self.hits + 1, 0)
        self.misses = np.where(matched_t, 0, self.misses + 1)
        ok = self.hits >= np.where(self.direct, self.confirm, self.ghost_confirm)
        if self.motion_ok is not None and (ok & ~self.direct & ~self.confirmed).any():
            ok &= self.direct | self.confirmed | self.motion_ok(self.x)
        self.confirmed |= ok
        keep = self.misses < self.max_misses
        if not keep.all():
            self._keep(keep)
        if len(new_direct):
            self._spawn_flagged(new_direct, True)
        if self.ghost_gate is not None and len(new_ghost):
            # a ghost-only cluster starts a track only farther than the gate from every
            # track, those of this frame (direct ones first, then in order) included
            keep_g = []
            for zz in new_ghost:
                placed = np.concatenate([self.x[:, :2], np.reshape(keep_g, (-1, 2))])
                if not len(placed) or np.hypot(*(placed - zz).T).min() > self.ghost_gate:
                    keep_g.append(zz)
            new_ghost = np.reshape(keep_g, (-1, 2))
        if len(new_ghost):
            self._spawn_flagged(new_ghost, False)
        show = self.confirmed & ((self.misses == 0) | self.output_coasting)
        return self.ids[show], self.x[show], self.misses[show] > 0

    def _spawn_flagged(self, z, flag: bool) -> None:
        """New tentative tracks at z, marked as born of a direct cluster or not."""
        self._spawn(z)
        self.direct = np.concatenate([self.direct, np.full(len(z), flag)])
        self.confirmed[-len(z):] = (self.confirm if flag else self.ghost_confirm) <= 1

    def _keep(self, keep) -> None:
        super()._keep(keep)
        self.direct = self.direct[keep]


class PlusDetector:
    """mmtunnel_plus, with the interface of detector.Detector (``process``,
    ``process_frames``; the same numbers frame by frame or in blocks). Built by
    ``detector.make("mmtunnel_plus", params)``; its own parameters are
    ``params.plus``."""

    method = "mmtunnel_plus"

    def __init__(self, params: DetectorParams, model=None):
        from .model import build_model

        self.params = params
        self.model = model if model is not None else build_model(params.tunnel, params.algorithm)
        a, p = params.algorithm, params.plus
        self.tracker = PlusTracker(a.gate_m, a.confirm_hits, a.max_misses, a.accel_noise,
                                   a.meas_noise_m, a.output_coasting,
                                   ghost_confirm=max(p.ghost_confirm_hits, a.confirm_hits),
                                   ghost_gate=a.d_max_m if p.ghost_gate else None,
                                   motion_ok=self._along_road if p.motion_check else None)
        self._t: float | None = None
        self._previous = np.zeros((0, 2))      # the previous frame's reported tracks
        m = self.model
        self._heights = np.array([a.h_car_m] + [h for h in p.heights_m if h != a.h_car_m])
        half = int(math.ceil(m.n_sectors / 2))
        # per sector (index 0 unused): lateral shift per metre of height, and the weight
        # of a ghost corrected through it in a cluster with direct points
        self._sens = np.r_[np.inf, height_sensitivity(m, np.arange(1, half + 1))]
        self._weight = 1.0 / (1.0 + (self._sens * p.height_sigma_m / a.meas_noise_m) ** 2)

    def _along_road(self, states: np.ndarray) -> np.ndarray:
        """True where a state's velocity runs along the centerline (either way) within
        Plus.max_heading_deg."""
        seg, _, _ = self.model.locate(states[:, 0], states[:, 1])
        al = self.model.along[np.clip(seg, 0, self.model.n_segments - 1)]
        speed = np.hypot(states[:, 2], states[:, 3])
        cos = np.abs(states[:, 2] * al[:, 0] + states[:, 3] * al[:, 1]) / np.maximum(speed, 1e-9)
        return cos >= math.cos(math.radians(self.params.plus.max_heading_deg))

    def process(self, points, t: float):
        """One frame, as detector.Detector.process."""
        from .pipeline import FrameResult

        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        res = self.process_frames(pts, np.array([0, len(pts)]), [t])
        return FrameResult(res.is_ghost, res.corrected, res.tracks, int(res.dropped[0]))

    def process_frames(self, points, bounds, times):
        """Consecutive frames, as detector.Detector.process_frames (the same numbers as
        frame by frame): labels and features for all frames at once, the rest frame by
        frame."""
        from .pipeline import FramesResult, frame_times

        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        bounds = np.asarray(bounds, dtype=np.int64)
        times = frame_times(times, self._t)
        a = self.params.algorithm
        n = len(pts)
        finite = np.isfinite(pts).all(axis=1)
        idx = np.flatnonzero(finite)
        fb = np.searchsorted(idx, bounds)        # frame f's finite points: idx[fb[f]:fb[f+1]]
        dropped = np.diff(bounds) - np.diff(fb)
        x, y, v = pts[idx, 0], pts[idx, 1], pts[idx, 2]
        # Section 2.1
        ghost, in_model, seg, s, lat = label_ghosts(self.model, x, y)
        is_ghost = np.zeros(n, bool)
        is_ghost[idx] = ghost
        corrected = np.full((n, 2), np.nan)
        corrected[idx[~ghost]] = np.column_stack([x[~ghost], y[~ghost]])
        feat = scaled_features(lat, s, v, a.weights)               # Eq. 18
        g = np.flatnonzero(ghost & in_model)
        gb = np.searchsorted(g, fb)              # frame f's ghosts: g[gb[f]:gb[f+1]]
        tracks = []
        for f in range(len(times)):
            t = times[f]
            k = np.arange(fb[f], fb[f + 1])
            kd = k[~ghost[k]]
            gf = g[gb[f]:gb[f + 1]]
            # Eq. 5-15 for the frame's ghosts (frame by frame: Appendix A's Newton stops
            # on the whole array, so a batch would change the last bits)
            gg, pos, w = self._ghosts_of_frame(t, kd, feat, x[gf], y[gf], seg[gf], lat[gf],
                                               v[gf])
            if len(gg):
                corrected[idx[gf[gg]]] = pos
            cd, co = self._clusters(t, kd, x, y, feat, pos, w, v[gf[gg]])
            step = self.tracker.advance_two(cd, co, t)
            self._previous = step[1][:, :2]
            tracks.append(step)
        if times:
            self._t = times[-1]
        counts = np.array([len(ids) for ids, _, _ in tracks], dtype=np.int64)
        all_tracks = tracks_of(*(np.concatenate(c) for c in zip(*tracks))) if tracks else \
            np.zeros(0, TRACK_DTYPE)
        return FramesResult(is_ghost, corrected, all_tracks, counts, dropped)

    def _ghosts_of_frame(self, t, kd, feat, gx, gy, seg, lat, gv):
        """The frame's ghosts (gx, gy, their segment, lateral offset and v_d) that are
        used: their indices, positions (m, 2) and weights in a cluster's centre."""
        a, p = self.params.algorithm, self.params.plus
        none = np.zeros(0, int), np.zeros((0, 2)), np.zeros(0)
        gi, sec, tx, ty, lp, nominal = self._candidates(gx, gy, seg, lat)
        if len(gi) == 0:
            return none
        use = np.zeros(len(gx), bool)
        use[gi] = True
        if p.explain and len(kd):
            # a candidate that would join a direct point's cluster (Eq. 18's d <= d_clu)
            _, cs, cn = self.model.locate(tx, ty)
            cfeat = scaled_features(cn, cs, gv[gi], a.weights)
            d2 = ((cfeat[:, None, :] - feat[None, kd, :]) ** 2).sum(axis=2)
            use[gi[d2.min(axis=1) <= a.d_clu * a.d_clu]] = False
        # Eq. 15: the path-loss choice (nominal H_car, sectors within max_sensitivity)
        chosen = np.full(len(gx), -1)
        u = np.flatnonzero(nominal & (self._sens[sec] <= p.max_sensitivity))
        if len(u):
            b = u[_first_per_ghost(lp[u], gi[u])]
            chosen[gi[b]] = b
        px = np.where(chosen >= 0, tx[np.maximum(chosen, 0)], np.nan)
        py = np.where(chosen >= 0, ty[np.maximum(chosen, 0)], np.nan)
        # Eq. 17: its mean with Eq. 16's candidate nearest an anchor, within d_max
        anchors = self._anchors(t)
        if len(anchors):
            dd = np.hypot(tx[:, None] - anchors[None, :, 0],
                          ty[:, None] - anchors[None, :, 1]).min(axis=1)
            best = _first_per_ghost(dd, gi)
            near = best[dd[best] < a.d_max_m]
            has = np.isfinite(px[gi[near]])
            gn, cn_ = gi[near][has], near[has]
            px[gn] = 0.5 * (px[gn] + tx[cn_])
            py[gn] = 0.5 * (py[gn] + ty[cn_])
        use &= np.isfinite(px)
        loc = np.flatnonzero(use)
        return loc, np.column_stack([px[loc], py[loc]]), self._weight[sec[chosen[loc]]]

    def _clusters(self, t, kd, x, y, feat, pos, w, v_g):
        """Section 2.5 on the frame's direct points and used ghosts: (direct clusters'
        centres, ghost-only clusters' centres)."""
        a, p = self.params.algorithm, self.params.plus
        nd = len(kd)
        if nd + len(pos) == 0:
            return np.zeros((0, 2)), np.zeros((0, 2))
        if len(pos):
            _, us, un = self.model.locate(pos[:, 0], pos[:, 1])
            fe = np.concatenate([feat[kd], scaled_features(un, us, v_g, a.weights)])
        else:
            fe = feat[kd]
        px = np.concatenate([x[kd], pos[:, 0]])
        py = np.concatenate([y[kd], pos[:, 1]])
        lab = dbscan(fe, a.d_clu, a.min_samples)
        if p.split and self.tracker.confirmed.any():
            pred = self.tracker.predict(t)[self.tracker.confirmed]
            lab = track_split(lab, px, py, pred, a.d_max_m)
        ok = lab >= 0                        # DBSCAN's noise (min_samples > 1) is no cluster
        if not ok.any():
            return np.zeros((0, 2)), np.zeros((0, 2))
        n_c = lab.max() + 1
        has_d = np.bincount(lab[:nd][ok[:nd]], minlength=n_c) > 0
        # a direct point counts 1, a ghost its weight (Plus.conditioning); without
        # conditioning a ghost counts 0 beside direct points, 1 in a ghost-only cluster
        lg = lab[nd:]
        wg = w if p.conditioning else np.where(has_d[np.maximum(lg, 0)], 0.0, 1.0)
        wt = np.r_[np.ones(nd), wg][ok]
        lb, px, py = lab[ok], px[ok], py[ok]
        sw = np.bincount(lb, weights=wt, minlength=n_c)
        cx = np.bincount(lb, weights=wt * px, minlength=n_c)
        cy = np.bincount(lb, weights=wt * py, minlength=n_c)
        present = sw > 0
        cc = np.column_stack([cx[present] / sw[present], cy[present] / sw[present]])
        return cc[has_d[present]], cc[~has_d[present]]

    def _anchors(self, t: float) -> np.ndarray:
        """Eq. 16's references: every track's prediction for this frame (Plus.anchors
        = "tracks"), or the previous frame's reported tracks ("detections", the
        paper's)."""
        if self.params.plus.anchors == "tracks":
            return self.tracker.predict(t)
        return self._previous

    def _candidates(self, gx, gy, seg, lat):
        """Every (ghost, sector, height) candidate, sorted by ghost: ghost index, sector,
        tx, ty, L1 L2 (Eq. 15) and whether its height is Algorithm.h_car_m."""
        m, a, p = self.model, self.params.algorithm, self.params.plus
        G, H = len(gx), len(self._heights)
        if G == 0:
            z = np.zeros(0)
            return np.zeros(0, int), np.zeros(0, int), z, z, z, np.zeros(0, bool)
        if p.geometry == "segment":
            # Eq. 5-13 on the ghost's own path segment (Eq. 9), at each height
            gi = np.repeat(np.arange(G), H)
            hg = np.tile(self._heights, G)
            ig, sec, _, tx, ty, lp = candidates(m, self.params.radar, a, gx[gi], gy[gi],
                                                seg[gi], lat[gi], h_car=hg)
            ig_g, hh = gi[ig], hg[ig]
        else:
            # Appendix A: per (ghost, sector of its side) the tangent at S (Eq. 19-24),
            # then Eq. 5-13 along it, each sector keeping only its own candidate
            ig_g, sec, tx, ty, lp, hh = curve_candidates(m, self.params.radar, a, gx, gy,
                                                         seg, lat, self._heights)
        order = np.argsort(ig_g, kind="stable")
        return (ig_g[order], sec[order], tx[order], ty[order], lp[order],
                hh[order] == a.h_car_m)
