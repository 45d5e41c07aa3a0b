"""CLEAR MOT and ID measures computed directly, frame by frame, with a state of a few
dictionaries (issue 17: no event table, so a long run's scoring stays flat in memory
and costs no pandas per frame).

The same rules as motmetrics 1.4's MOTAccumulator and metrics (its reference use in
tests/test_mot.py: equal figures on recorded and random sequences):

- per frame (Bernardin & Stiefelhagen 2008, CLEAR MOT): a truth object keeps the
  hypothesis it was matched to last if that one is present and within the gate;
  the rest are assigned by minimum total distance (scipy's linear_sum_assignment on
  the distances, an out-of-gate pair given motmetrics' large finite cost); a match
  to another hypothesis than the object's last is an ID switch; the unmatched
  objects are misses, the unmatched hypotheses false positives;
- MOTA = 1 - (misses + switches + false positives) / objects; MOTP = mean distance
  of the matches (switches included);
- a fragmentation: an object's track interrupted (a miss after a match, followed by
  a match again: misses before its first or after its last match do not count);
- IDF1 (Ristani et al. 2016) = 2 IDTP / (objects + hypotheses), IDTP the largest
  number of object-frames a one-to-one map of object ids to hypothesis ids explains,
  a pair counting in every frame where both are present within the gate (motmetrics'
  min-cost formulation has the same optimum: its cost is objects + hypotheses -
  2 IDTP, so the optimum is unique in IDTP whatever the ties).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment


def _finite_costs(d: np.ndarray) -> np.ndarray:
    """motmetrics.lap.add_expensive_edges: NaN / inf -> a cost no optimum takes."""
    valid = np.isfinite(d)
    if valid.all():
        return d.copy()
    if not valid.any():
        return np.zeros_like(d)
    c = np.abs(d[valid]).max() + 1
    return np.where(valid, d, 2 * min(d.shape) * c + 1)


class MotAccumulator:
    """``update(oids, hids, dists)`` once per frame (dists: objects x hypotheses, NaN
    where a pair may not match), in frame order; ``metrics()`` at any time."""

    def __init__(self):
        self.last: dict = {}              # object -> the hypothesis it was last matched to
        self.objects = self.hypotheses = 0
        self.misses = self.false_positives = self.switches = self.matches = 0
        self.distance = 0.0
        self.fragmentations = 0
        self._tracked: dict = {}          # object -> matched before (True)
        self._gap: dict = {}              # object -> missed since its last match
        self._frames_o: dict = {}         # id -> frames present (IDF1)
        self._frames_h: dict = {}
        self._pairs: dict = {}            # (object, hypothesis) -> frames within the gate
        self.frames = 0

    def update(self, oids, hids, dists) -> None:
        oids, hids = list(oids), list(hids)
        no, nh = len(oids), len(hids)
        d = np.asarray(dists, dtype=float).reshape(no, nh).copy()
        self.frames += 1
        self.objects += no
        self.hypotheses += nh
        for o in oids:
            self._frames_o[o] = self._frames_o.get(o, 0) + 1
        for h in hids:
            self._frames_h[h] = self._frames_h.get(h, 0) + 1
        ii, jj = np.nonzero(np.isfinite(d))
        for i, j in zip(ii.tolist(), jj.tolist()):
            key = (oids[i], hids[j])
            self._pairs[key] = self._pairs.get(key, 0) + 1
        o_done = np.zeros(no, bool)
        h_done = np.zeros(nh, bool)
        matched = []
        if no and nh:
            where = {h: j for j, h in enumerate(hids)}
            # 1. an object keeps its last hypothesis while that one is in the gate
            for i, o in enumerate(oids):
                h = self.last.get(o)
                j = where.get(h) if h is not None else None
                if j is not None and not h_done[j] and math.isfinite(d[i, j]):
                    o_done[i] = h_done[j] = True
                    self.matches += 1
                    self.distance += d[i, j]
                    matched.append(o)
            # 2. the others by minimum total distance
            d[o_done, :] = np.nan
            d[:, h_done] = np.nan
            if np.isfinite(d).any():
                rows, cols = linear_sum_assignment(_finite_costs(d))
                for i, j in zip(rows.tolist(), cols.tolist()):
                    if not math.isfinite(d[i, j]):
                        continue
                    o, h = oids[i], hids[j]
                    if o in self.last and self.last[o] != h:
                        self.switches += 1
                    else:
                        self.matches += 1
                    self.distance += d[i, j]
                    self.last[o] = h
                    o_done[i] = h_done[j] = True
                    matched.append(o)
        for o in matched:                          # fragmentation: a gap closed by a match
            if self._gap.get(o):
                self.fragmentations += 1
                self._gap[o] = False
            self._tracked[o] = True
        for i in np.flatnonzero(~o_done).tolist():
            o = oids[i]
            self.misses += 1
            if self._tracked.get(o):
                self._gap[o] = True
        self.false_positives += int((~h_done).sum())

    def idtp(self) -> int:
        """The largest number of object-frames one id-to-id map explains."""
        if not self._pairs:
            return 0
        os_ = sorted({o for o, _ in self._pairs})
        hs = sorted({h for _, h in self._pairs})
        oi = {o: k for k, o in enumerate(os_)}
        hi = {h: k for k, h in enumerate(hs)}
        w = np.zeros((len(os_), len(hs)))
        for (o, h), n in self._pairs.items():
            w[oi[o], hi[h]] = n
        r, c = linear_sum_assignment(w, maximize=True)
        return int(w[r, c].sum())

    def metrics(self) -> dict:
        """mota, motp, idf1, id_switches, fragmentations (NaN where undefined, as
        motmetrics' quiet division gives: no object, no match)."""
        if self.frames == 0:
            return {"mota": math.nan, "motp": math.nan, "idf1": math.nan, "id_switches": 0,
                    "fragmentations": 0}
        det = self.matches + self.switches
        with np.errstate(divide="ignore", invalid="ignore"):
            mota = 1.0 - np.true_divide(self.misses + self.switches + self.false_positives,
                                        self.objects)
            motp = np.true_divide(self.distance, det)
            idf1 = np.true_divide(2 * self.idtp(), self.objects + self.hypotheses)
        return {"mota": float(mota), "motp": float(motp), "idf1": float(idf1),
                "id_switches": int(self.switches), "fragmentations": int(self.fragmentations)}


class _Frames(list):
    """Records what twin.scoring feeds an accumulator: (oids, hids, dists) per frame."""

    def update(self, oids, hids, dists) -> None:
        self.append((list(oids), list(hids), np.asarray(dists, dtype=float)))


def frames_of_tables(tr, de, strict: bool = False) -> list[tuple[list, list, np.ndarray]]:
    """(oids, hids, dists) per frame of matched truth and detection tables
    (twin.scoring.match's), exactly as twin.scoring feeds them to
    :class:`MotAccumulator`: the input of :func:`motmetrics_reference`."""
    from .scoring import _feed_tracking

    frames = _Frames()
    _feed_tracking(frames, tr, de, strict)
    return list(frames)


def motmetrics_reference(frames) -> dict:
    """The same figures from motmetrics (the reference: tests/test_mot.py,
    benchmarks/bench_scoring.py), frames as :func:`frames_of_tables` gives them."""
    import motmetrics as mm

    if not frames:
        return {"mota": math.nan, "motp": math.nan, "idf1": math.nan, "id_switches": 0,
                "fragmentations": 0}
    acc = mm.MOTAccumulator(auto_id=False)
    number: dict = {}                   # motmetrics wants numeric object ids
    for f, (o, h, d) in enumerate(frames):
        acc.update([number.setdefault(x, len(number)) for x in o], h, d, frameid=f)
    s = mm.metrics.create().compute(
        acc, metrics=["mota", "motp", "idf1", "num_switches", "num_fragmentations"], name="m")
    return {"mota": float(s["mota"].iloc[0]), "motp": float(s["motp"].iloc[0]),
            "idf1": float(s["idf1"].iloc[0]), "id_switches": int(s["num_switches"].iloc[0]),
            "fragmentations": int(s["num_fragmentations"].iloc[0])}
