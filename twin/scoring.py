"""Scoring detections against the simulated truth. Pure functions of the run
directory's tables (DESIGN.md), so anyone can recompute summary.json from them.

Rules (mmTunnel Section 3.1, DESIGN.md):

* truth = vehicles whose box centre is in the sensing region (``in_region``:
  50-350 m from the radar along the road, inside the tunnel); detections outside
  the region are ignored;
* per frame, Hungarian minimum-distance matching between detections and truth
  (scipy's linear_sum_assignment); a matched pair is a TP when, in the road frame
  at the truth vehicle, |lateral error| <= 1.5 m and |longitudinal error| <= 5 m,
  else one FP and one FN; unmatched detections are FP, unmatched truth FN.
  Pairs that cannot be a TP cost 1e6 extra, so the matching maximizes TPs first
  and minimizes distance among them.

The paper chose 5 m "to account for the size of large trucks, which can exceed
10 m": a detection anywhere on a ~10 m truck counts. A radar sees a long vehicle
at its near end, 6 m (12 m box truck) to 8.25 m (tractor-trailer) from its centre,
so the centre rule alone could never count one. Nor can a bound of exactly L/2:
the near-end detection then sits *on* the bound and range noise decides it (the
twin measured a box truck's detections at -5.99 m median from its centre, a TP in
55 % of frames for a perfect detector). The longitudinal bound is therefore
max(5 m, L/2 + 2 m): the paper's 5 m for every vehicle up to 6 m, and for longer
ones anywhere on the body plus one range cell (the 2 m range resolution of the
paper's radar) past either end (``strict=True`` keeps 5 m for all).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from .mot import MotAccumulator

LAT_MAX_M = 1.5
LON_MAX_M = 5.0
#: past the end of a long vehicle, m: one range cell of the paper's radar (ASN850).
LON_END_MARGIN_M = 2.0
RANGE_BINS_M = (50, 100, 150, 200, 250, 300, 350)
#: ghost_in_box counts a corrected point within this of the box: scattering centres
#: sit on the faces (2 cm out), and range noise is 0.25 m (1 sigma).
BOX_MARGIN_M = 0.25
_BIG = 1e6


def prf(tp: int, fp: int, fn: int) -> dict:
    """Precision, recall, F1 (NaN when undefined) with the counts."""
    p = tp / (tp + fp) if tp + fp else math.nan
    r = tp / (tp + fn) if tp + fn else math.nan
    f = 2 * p * r / (p + r) if tp else (0.0 if (tp + fp) and (tp + fn) else math.nan)
    return {"precision": p, "recall": r, "f1": f, "tp": int(tp), "fp": int(fp), "fn": int(fn)}


def lon_limit(length, strict: bool = False):
    """Longitudinal TP bound per truth vehicle, m: max(5, length / 2 + 2) (5 if strict)."""
    length = np.asarray(length, dtype=float)
    if strict:
        return np.full(length.shape, LON_MAX_M)
    return np.maximum(LON_MAX_M, length / 2 + LON_END_MARGIN_M)


def tp_box(tx, ty, th, dx, dy, lon_max=LON_MAX_M):
    """The TP rule for every (truth, detection) pair of one frame, in the road frame at
    the truth vehicle: error (ex, ey) rotated by the road heading th into
    longitudinal lon = ex cos th + ey sin th and lateral lat = -ex sin th + ey cos th.

    Args:
        tx, ty, th: (T,) truth centres (m) and road headings (rad, CCW from +x);
            dx, dy: (D,) detections (m); lon_max: scalar or (T,) longitudinal bound (m).

    Returns:
        ok (T, D) bool |lat| <= LAT_MAX_M and |lon| <= lon_max; dist (T, D) Euclidean
        distance, m; lat, lon (T, D), m.
    """
    ex = np.asarray(dx, dtype=float)[None, :] - np.asarray(tx, dtype=float)[:, None]
    ey = np.asarray(dy, dtype=float)[None, :] - np.asarray(ty, dtype=float)[:, None]
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    lon = ex * c + ey * s
    lat = -ex * s + ey * c
    lon_max = np.broadcast_to(np.asarray(lon_max, dtype=float), np.shape(tx))[:, None]
    ok = (np.abs(lat) <= LAT_MAX_M) & (np.abs(lon) <= lon_max)
    return ok, np.hypot(ex, ey), lat, lon


def match_frame(tx, ty, th, dx, dy, lon_max=LON_MAX_M):
    """Match one frame. tx, ty, th: truth centres and road headings; dx, dy:
    detections; lon_max: scalar or per-truth longitudinal bound (m). Returns
    (pairs (k, 2) [truth, det], tp (k,) bool, lat (k,), lon (k,))."""
    if len(tx) == 0 or len(dx) == 0:
        z = np.zeros(0)
        return np.zeros((0, 2), int), np.zeros(0, bool), z, z
    ok, dist, lat, lon = tp_box(tx, ty, th, dx, dy, lon_max)
    cost = dist + np.where(ok, 0.0, _BIG)
    r, k = linear_sum_assignment(cost)
    return np.column_stack([r, k]), ok[r, k], lat[r, k], lon[r, k]


def match(truth: pd.DataFrame, dets: pd.DataFrame, strict: bool = False):
    """Frame-by-frame matching of one method. Adds ``tp`` (and matched track) to copies
    of the in-region truth and detection rows."""
    tr = truth[truth["in_region"]].copy()
    de = dets[dets["in_region"]].copy()
    tr["tp"] = False
    tr["track_id"] = -1
    de["tp"] = False
    tr_groups = {f: g.index.to_numpy() for f, g in tr.groupby("frame")}
    de_groups = {f: g.index.to_numpy() for f, g in de.groupby("frame")}
    t_tp = np.zeros(len(tr), bool)
    t_track = np.full(len(tr), -1)
    d_tp = np.zeros(len(de), bool)
    tpos = pd.Series(np.arange(len(tr)), index=tr.index)
    dpos = pd.Series(np.arange(len(de)), index=de.index)
    txa, tya, tha = tr["x"].to_numpy(), tr["y"].to_numpy(), tr["road_heading"].to_numpy()
    tlim = lon_limit(tr["length"].to_numpy(), strict)
    dxa, dya = de["x"].to_numpy(), de["y"].to_numpy()
    dtrack = de["track_id"].to_numpy()
    for f, ti in tr_groups.items():
        di = de_groups.get(f)
        if di is None:
            continue
        a, b = tpos[ti].to_numpy(), dpos[di].to_numpy()
        pairs, tp, _, _ = match_frame(txa[a], tya[a], tha[a], dxa[b], dya[b], tlim[a])
        if len(pairs):
            ta, db = a[pairs[tp, 0]], b[pairs[tp, 1]]
            t_tp[ta] = True
            d_tp[db] = True
            t_track[ta] = dtrack[db]
    tr["tp"], tr["track_id"], de["tp"] = t_tp, t_track, d_tp
    return tr, de


def score_method(truth: pd.DataFrame, dets: pd.DataFrame, points: pd.DataFrame | None = None,
                 corrections: pd.DataFrame | None = None, strict: bool = False,
                 ghost: dict | None = None,
                 section: tuple[float, float] | None = None) -> dict:
    """All figures of one method. ``truth`` and ``dets`` as in truth.parquet and
    detections.parquet (one method); ``points``/``corrections`` for ghost_in_box, or
    ``ghost``, the ghost_counts already summed over the run's blocks. One block of
    :class:`MethodScore`."""
    score = MethodScore(strict)
    score.add(truth, dets)
    if ghost is None and points is not None and corrections is not None:
        ghost = ghost_counts(truth, points, corrections, section)
    return score.result(ghost)


class MethodScore:
    """Every figure of one method, block by block: :meth:`add` the truth and detection
    rows of whole frames, in frame order (a run's blocks); :meth:`result` at the end.
    :func:`score_method` is one block. The state is counters and a few dictionaries
    (the per-vehicle entry and first-TP distances, twin.mot's), so a long run's
    scoring stays flat in memory."""

    def __init__(self, strict: bool = False):
        self.strict = strict
        self.tp = self.fp = self.fn = 0
        # (frames, TPs) of: occluded, occluded with a ghost point, occluded by a
        # vehicle, by the wall, visible
        self.groups = {k: [0, 0] for k in ("occluded", "reachable", "vehicle", "wall",
                                           "visible")}
        self.by_class: dict[str, list[int]] = {}
        self.by_range = [[0, 0, 0] for _ in range(len(RANGE_BINS_M) - 1)]   # tp, fp, fn
        self.by_count: dict[int, list[int]] = {}                             # tp, fp, fn
        self.entry: dict[str, float] = {}       # vehicle -> ds where it entered the region
        self.first_tp: dict[str, float] = {}    # vehicle -> ds of its first TP
        self.mot = MotAccumulator()

    def add(self, truth: pd.DataFrame, dets: pd.DataFrame) -> None:
        tr, de = match(truth, dets, self.strict)
        ttp, dtp = tr["tp"].to_numpy(bool), de["tp"].to_numpy(bool)
        self.tp += int(ttp.sum())
        self.fn += int(len(tr) - ttp.sum())
        self.fp += int(len(de) - dtp.sum())
        occ = tr["occluded"].to_numpy(bool)
        cause = tr["occluded_by"].to_numpy() if "occluded_by" in tr else np.full(len(tr), "")
        for k, sel in (("occluded", occ), ("reachable", occ & (tr["ghost_points"].to_numpy() > 0)),
                       ("vehicle", occ & (cause == "vehicle")), ("wall", occ & (cause == "wall")),
                       ("visible", ~occ)):
            self.groups[k][0] += int(sel.sum())
            self.groups[k][1] += int(ttp[sel].sum())
        for c, g in tr.groupby("vclass"):
            n = self.by_class.setdefault(c, [0, 0])
            n[0] += int(g["tp"].sum())
            n[1] += int((~g["tp"]).sum())
        bins = np.array(RANGE_BINS_M)
        tb = np.digitize(tr["ds"], bins) - 1
        db = np.digitize(de["ds"], bins) - 1
        for i in range(len(bins) - 1):
            tpi = int(ttp[tb == i].sum())
            self.by_range[i][0] += tpi
            self.by_range[i][1] += int((~dtp[db == i]).sum())
            self.by_range[i][2] += int((tb == i).sum()) - tpi
        # the number of vehicles in range in the frame, truth's; a detection takes its
        # frame's (0: none in range, in no bin)
        count = tr.groupby("frame")["vehicle_id"].transform("size").to_numpy()
        fcount = pd.Series(count, index=tr["frame"].to_numpy()).groupby(level=0).first()
        dcount = de["frame"].map(fcount).fillna(0).astype(int).to_numpy()
        for n in np.unique(count).tolist():
            b = self.by_count.setdefault(min(n, 12), [0, 0, 0])
            sel_t, sel_d = count == n, dcount == n
            tpi = int(ttp[sel_t].sum())
            b[0] += tpi
            b[1] += int((~dtp[sel_d]).sum())
            b[2] += int(sel_t.sum()) - tpi
        # spatial lag: where each vehicle entered, where it was first a TP
        first = tr.sort_values("frame", kind="stable")
        for table, rows in ((self.entry, first), (self.first_tp, first[first["tp"]])):
            rows = rows.drop_duplicates("vehicle_id")      # each vehicle's first frame
            for v, d in zip(rows["vehicle_id"].tolist(), rows["ds"].tolist()):
                table.setdefault(v, d)
        _feed_tracking(self.mot, tr, de, self.strict)

    def result(self, ghost: dict | None = None) -> dict:
        out = prf(self.tp, self.fp, self.fn)

        def share(k):
            n, t = self.groups[k]
            return t / n if n else math.nan

        out["occluded_frames"] = self.groups["occluded"][0]
        out["occluded_recall"] = share("occluded")
        out["occluded_reachable_frames"] = self.groups["reachable"][0]
        out["occluded_recall_reachable"] = share("reachable")
        for cause in ("vehicle", "wall"):
            out[f"occluded_frames_{cause}"] = self.groups[cause][0]
            out[f"occluded_recall_{cause}"] = share(cause)
        out["visible_recall"] = share("visible")
        out["by_class"] = {c: {"tp": t, "fn": f, "recall": t / (t + f)}
                           for c, (t, f) in sorted(self.by_class.items())}
        bins = RANGE_BINS_M
        out["by_range"] = {f"{bins[i]}-{bins[i + 1]}": prf(*self.by_range[i])
                           for i in range(len(bins) - 1)}
        out["by_count"] = {(str(n) if n < 12 else "12+"): prf(*v)
                           for n, v in sorted(self.by_count.items())}
        if self.first_tp:
            first = pd.Series(self.first_tp).sort_index()
            entry = pd.Series(self.entry).reindex(first.index)
            out["spatial_lag_m"] = float((first - entry).abs().mean())
        else:
            out["spatial_lag_m"] = math.nan
        out["vehicles_detected"], out["vehicles_in_region"] = len(self.first_tp), len(self.entry)
        out.update(self.mot.metrics())
        if ghost is not None:
            out.update(ghost_figures(ghost))
        return out


def _tracking_metrics(tr: pd.DataFrame, de: pd.DataFrame, strict: bool = False) -> dict:
    """MOTA, MOTP, IDF1, ID switches and fragmentations of matched tables (twin.mot,
    motmetrics' rules; tests/test_mot.py keeps them equal to motmetrics)."""
    acc = MotAccumulator()
    _feed_tracking(acc, tr, de, strict)
    return acc.metrics()


def _feed_tracking(acc: MotAccumulator, tr: pd.DataFrame, de: pd.DataFrame,
                   strict: bool = False) -> None:
    """Feed the frames of matched truth and detection tables to ``acc``, in frame
    order; distances are Euclidean, NaN (no match possible) outside the TP box
    (:func:`tp_box`, the same rule and ``strict`` as the matching). Objects are the
    vehicle ids, hypotheses the track ids; frames are sliced from arrays sorted by
    frame, no table per frame."""
    tf, df_ = tr["frame"].to_numpy(), de["frame"].to_numpy()
    to, do = np.argsort(tf, kind="stable"), np.argsort(df_, kind="stable")
    tf, df_ = tf[to], df_[do]
    tx, ty = tr["x"].to_numpy()[to], tr["y"].to_numpy()[to]
    th = tr["road_heading"].to_numpy()[to]
    tl = lon_limit(tr["length"].to_numpy()[to], strict)
    oid = tr["vehicle_id"].to_numpy()[to]
    dx, dy = de["x"].to_numpy()[do], de["y"].to_numpy()[do]
    hid = de["track_id"].to_numpy()[do]
    frames = np.union1d(tf, df_)
    t0, t1 = np.searchsorted(tf, frames, "left"), np.searchsorted(tf, frames, "right")
    d0, d1 = np.searchsorted(df_, frames, "left"), np.searchsorted(df_, frames, "right")
    for a, b, c, e in zip(t0.tolist(), t1.tolist(), d0.tolist(), d1.tolist()):
        if b > a and e > c:
            ok, dist, _, _ = tp_box(tx[a:b], ty[a:b], th[a:b], dx[c:e], dy[c:e], tl[a:b])
            dist = np.where(ok, dist, np.nan)
        else:
            dist = np.zeros((b - a, e - c))
        acc.update(oid[a:b].tolist(), hid[c:e].tolist(), dist)


#: bins of where a ghost's bounce lands on the cross-section: the elevation of its
#: reflection point about the section's centre, degrees (side walls below the centre,
#: lower walls, upper walls around 45 deg, roof). Eq. 10's 1 / cos(2 beta) makes the
#: correction ill-conditioned for facets near 45 deg: a height error dz moves the
#: corrected point sideways by ~dz tan(2 phi) for a facet whose normal is at phi.
ELEVATION_BINS_DEG = (-90.0, 0.0, 30.0, 60.0, 90.0)
_ELEVATION_LABELS = tuple(f"{a:g}..{b:g}" for a, b in zip(ELEVATION_BINS_DEG[:-1],
                                                         ELEVATION_BINS_DEG[1:]))


def ghost_counts(truth: pd.DataFrame, points: pd.DataFrame, corrections: pd.DataFrame,
                 section: tuple[float, float] | None = None) -> dict:
    """Counts behind ghost_in_box for one block of frames (points indexed by their row
    in points.parquet): ghost points from vehicles, how many were corrected, how many
    landed within BOX_MARGIN_M of their vehicle's box, per class and - with
    ``section`` = (radius_m, center_height_m) of the tunnel - per elevation of the
    ghost's reflection point (ELEVATION_BINS_DEG; from its height qz). Blocks add up."""
    c = corrections[corrections["is_ghost"]]
    p = points.loc[c["point"].to_numpy()]
    from_vehicle = (p["vehicle_id"] != "").to_numpy()
    c, p = c[from_vehicle], p[from_vehicle]
    out = {"n": int(len(c)), "corrected": 0, "inside": 0, "by_class": {}, "by_elevation": {}}
    if len(c) == 0:
        return out
    key = pd.MultiIndex.from_arrays([p["frame"].to_numpy(), p["vehicle_id"].to_numpy()])
    tv = truth.set_index(["frame", "vehicle_id"]).reindex(key)
    ex = c["cx"].to_numpy() - tv["x"].to_numpy()
    ey = c["cy"].to_numpy() - tv["y"].to_numpy()
    h = tv["heading"].to_numpy()
    u = ex * np.cos(h) + ey * np.sin(h)
    v = -ex * np.sin(h) + ey * np.cos(h)
    inside = ((np.abs(u) <= tv["length"].to_numpy() / 2 + BOX_MARGIN_M)
              & (np.abs(v) <= tv["width"].to_numpy() / 2 + BOX_MARGIN_M))
    inside &= np.isfinite(ex)
    cls = tv["vclass"].to_numpy().astype(str)
    out["corrected"] = int(np.isfinite(c["cx"].to_numpy()).sum())
    out["inside"] = int(inside.sum())
    for k in np.unique(cls):
        out["by_class"][str(k)] = [int((cls == k).sum()), int(inside[cls == k].sum())]
    if section is not None:
        radius, hc = section
        qz = p["qz"].to_numpy(dtype=float)
        elev = np.degrees(np.arcsin(np.clip((qz - hc) / radius, -1.0, 1.0)))
        b = np.digitize(elev, ELEVATION_BINS_DEG[1:-1])
        known = np.isfinite(qz)
        for i, label in enumerate(_ELEVATION_LABELS):
            sel = known & (b == i)
            out["by_elevation"][label] = [int(sel.sum()), int(inside[sel].sum())]
    return out


def add_ghost_counts(a: dict | None, b: dict) -> dict:
    """Sum of two ghost_counts blocks."""
    if a is None:
        return b
    out = {k: a[k] + b[k] for k in ("n", "corrected", "inside")}
    for part in ("by_class", "by_elevation"):
        by = {k: list(v) for k, v in a.get(part, {}).items()}
        for k, (n, i) in b.get(part, {}).items():
            old = by.get(k, [0, 0])
            by[k] = [old[0] + n, old[1] + i]
        out[part] = by
    return out


def ghost_figures(counts: dict | None) -> dict:
    """ghost_in_box (share of ghost points from vehicles corrected to within
    BOX_MARGIN_M of their vehicle's box; uncorrected ones count as outside),
    ghost_corrected, the per-class shares and, per elevation bin of the reflection
    point, the share of the ghost points that bounce there and their ghost_in_box."""
    if not counts or counts["n"] == 0:
        return {"ghost_points": 0, "ghost_in_box": math.nan, "ghost_corrected": math.nan,
                "ghost_in_box_by_class": {}, "ghost_by_elevation": {}}
    n = counts["n"]
    return {"ghost_points": n, "ghost_in_box": counts["inside"] / n,
            "ghost_corrected": counts["corrected"] / n,
            "ghost_in_box_by_class": {k: i / m for k, (m, i) in counts["by_class"].items() if m},
            "ghost_by_elevation": {k: {"share": m / n, "in_box": (i / m) if m else math.nan}
                                   for k, (m, i) in counts.get("by_elevation", {}).items()}}


def ghost_in_box(truth: pd.DataFrame, points: pd.DataFrame, corrections: pd.DataFrame,
                 section: tuple[float, float] | None = None) -> dict:
    """Ghost-correction accuracy of one method over whole tables (see ghost_figures)."""
    return ghost_figures(ghost_counts(truth, points, corrections, section))
