"""twin.mot against motmetrics, the reference (issue 17: tracking metrics computed
directly): the same MOTA, MOTP, IDF1, ID switches and fragmentations on random
sequences built to switch, fragment and tie, and on real runs."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from twin.mot import MotAccumulator, frames_of_tables
from twin.mot import motmetrics_reference as reference
from twin.scoring import _tracking_metrics, match

KEYS = ("mota", "motp", "idf1", "id_switches", "fragmentations")


def ours(frames) -> dict:
    acc = MotAccumulator()
    for o, h, d in frames:
        acc.update(o, h, d)
    return acc.metrics()


def same(a: dict, b: dict) -> None:
    for k in KEYS:
        x, y = a[k], b[k]
        if isinstance(y, float) and math.isnan(y):
            assert math.isnan(x), (k, x, y)
        elif k == "motp":
            assert x == pytest.approx(y, rel=1e-12, abs=1e-12), (k, x, y)
        else:
            assert x == y, (k, x, y)


def random_sequence(rng, n_frames=40):
    """Objects that come and go; hypotheses that follow them with noise, drop out,
    swap ids, are born anew, plus clutter; a gate that cuts some pairs (NaN)."""
    n_obj = int(rng.integers(1, 7))
    pos = rng.uniform(0, 30, n_obj)
    alive = rng.random(n_obj) < 0.8
    hyp_of = {o: o + 100 for o in range(n_obj)}
    next_h = 200
    frames = []
    for _ in range(n_frames):
        pos += rng.normal(1.0, 0.3, n_obj)
        alive ^= rng.random(n_obj) < 0.1
        oids = [o for o in range(n_obj) if alive[o]]
        hids, hx = [], []
        for o in oids:
            if rng.random() < 0.15:
                continue                                  # missed
            if rng.random() < 0.08:
                hyp_of[o] = next_h                        # a new id for the same object
                next_h += 1
            if rng.random() < 0.05 and len(oids) > 1:     # two objects swap their ids
                other = oids[int(rng.integers(len(oids)))]
                hyp_of[o], hyp_of[other] = hyp_of[other], hyp_of[o]
            if hyp_of[o] in hids:
                continue
            hids.append(hyp_of[o])
            hx.append(pos[o] + rng.normal(0, 0.8))
        for _ in range(int(rng.poisson(0.5))):            # clutter
            hids.append(next_h)
            next_h += 1
            hx.append(rng.uniform(0, 60))
        d = np.abs(np.array([pos[o] for o in oids])[:, None] - np.array(hx)[None, :]) \
            if oids and hids else np.zeros((len(oids), len(hids)))
        if rng.random() < 0.3 and d.size:                 # exact ties now and then
            d = np.round(d)
        d = np.where(d <= 2.5, d, np.nan)
        frames.append((oids, hids, d))
    return frames


@pytest.mark.parametrize("seed", range(60))
def test_equal_to_motmetrics_on_random_sequences(seed):
    rng = np.random.default_rng(seed)
    frames = random_sequence(rng)
    same(ours(frames), reference(frames))


def test_the_sequences_exercise_every_rule():
    """Across the seeds, switches, fragmentations, misses and false positives occur (a
    test on sequences without them would prove little)."""
    tot = {"id_switches": 0, "fragmentations": 0}
    for seed in range(60):
        m = ours(random_sequence(np.random.default_rng(seed)))
        for k in tot:
            tot[k] += m[k]
    assert tot["id_switches"] > 20 and tot["fragmentations"] > 20


def test_edge_cases():
    same(ours([]), reference([]))
    only_fp = [([], [1, 2], np.zeros((0, 2))), ([], [3], np.zeros((0, 1)))]
    same(ours(only_fp), reference(only_fp))
    only_miss = [([1], [], np.zeros((1, 0))), ([1, 2], [], np.zeros((2, 0)))]
    same(ours(only_miss), reference(only_miss))
    gated = [([1], [7], np.array([[np.nan]])), ([1], [7], np.array([[0.5]]))]
    same(ours(gated), reference(gated))


def _frames_by_groupby(tr, de):
    """The frames built independently: a table per frame (the scoring before issue 17)."""
    from twin.scoring import lon_limit, tp_box

    frames = []
    for f in np.union1d(tr["frame"].unique(), de["frame"].unique()):
        t, d = tr[tr["frame"] == f], de[de["frame"] == f]
        if len(t) and len(d):
            ok, dist, _, _ = tp_box(t["x"].to_numpy(), t["y"].to_numpy(),
                                    t["road_heading"].to_numpy(), d["x"].to_numpy(),
                                    d["y"].to_numpy(), lon_limit(t["length"].to_numpy()))
            dist = np.where(ok, dist, np.nan)
        else:
            dist = np.zeros((len(t), len(d)))
        frames.append((t["vehicle_id"].tolist(), d["track_id"].tolist(), dist))
    return frames


def test_equal_to_motmetrics_on_real_runs(tmp_path):
    """A real twin run (cars, trucks, an occlusion, all methods): each method's figures
    from scoring equal motmetrics' on the same matched tables."""
    from test_exit_codes import SMALL
    from twin.run import run
    from twin.scenario import from_dict

    scn = from_dict(SMALL | {"duration_s": 30.0, "traffic": {
        "flow": [{"vclass": "car", "per_hour": 1500.0}, {"vclass": "box_truck", "per_hour": 400.0}]},
        "detector": {"methods": ["raw", "ghost_removal", "mmtunnel"]}})
    out = tmp_path / "r"
    summary = run(scn, out)
    truth = pd.read_parquet(out / "truth.parquet")
    dets = pd.read_parquet(out / "detections.parquet")
    for m in ("raw", "ghost_removal", "mmtunnel"):
        tr, de = match(truth, dets[dets["method"] == m])
        frames = frames_of_tables(tr, de)
        # the scoring's feed (arrays sorted and sliced by frame) against a table per frame
        by_table = _frames_by_groupby(tr, de)
        assert len(frames) == len(by_table)
        for (o, h, d), (o2, h2, d2) in zip(frames, by_table):
            assert o == o2 and h == h2
            np.testing.assert_array_equal(d, d2)
        want = reference(frames)
        same(_tracking_metrics(tr, de), want)
        same({k: summary["methods"][m][k] for k in KEYS}, want)
        assert want["id_switches"] + want["fragmentations"] > 0 or m == "mmtunnel"


def _equal_figures(a, b, path=""):
    if isinstance(a, dict):
        assert list(a) == list(b), (path, list(a), list(b))
        for k in a:
            _equal_figures(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, float) and math.isnan(a):
        assert isinstance(b, float) and math.isnan(b), (path, a, b)
    else:
        assert a == b, (path, a, b)


def test_scoring_block_by_block_equals_the_whole(tmp_path):
    """twin.scoring.MethodScore fed a run's frames in blocks (as a long run streams
    them) gives every figure of score_method on the whole tables, to the bit."""
    from test_exit_codes import SMALL
    from twin.run import run
    from twin.scenario import from_dict
    from twin.scoring import MethodScore, score_method

    scn = from_dict(SMALL | {"duration_s": 25.0, "traffic": {
        "flow": [{"vclass": "car", "per_hour": 1800.0}, {"vclass": "box_truck", "per_hour": 500.0}]},
        "detector": {"methods": ["raw", "mmtunnel"]}})
    out = tmp_path / "r"
    run(scn, out)
    truth = pd.read_parquet(out / "truth.parquet")
    dets = pd.read_parquet(out / "detections.parquet")
    for m in ("raw", "mmtunnel"):
        d = dets[dets["method"] == m]
        whole = score_method(truth, d)
        for block in (1, 7, 64):
            score = MethodScore()
            for f0 in range(0, scn.frames, block):
                sel_t = truth["frame"].between(f0, f0 + block - 1)
                sel_d = d["frame"].between(f0, f0 + block - 1)
                score.add(truth[sel_t], d[sel_d])
            _equal_figures(score.result(), whole)
        assert whole["tp"] > 50 and whole["vehicles_in_region"] > 3


def test_the_12_plus_bin_counts_each_vehicle_frame_once():
    """Frames with 12 and with 13 vehicles in range: the 12+ bin holds their 25 vehicle-
    frames once (it counted the rows of every frame >= 12 once per distinct count)."""
    from twin.scoring import score_method

    rows = []
    for frame, n in ((0, 12), (1, 13), (2, 3)):
        for i in range(n):
            rows.append({"frame": frame, "t": 0.1 * (frame + 1), "vehicle_id": f"v{i}",
                         "vclass": "car", "x": 100.0 + 10 * i, "y": 0.0, "heading": 0.0,
                         "road_heading": 0.0, "s": 100.0 + 10 * i, "n": 0.0, "ds": 100.0,
                         "length": 4.5, "width": 1.8, "height": 1.5, "speed": 10.0,
                         "visible_fraction": 1.0, "occluded": False, "occluded_by": "",
                         "in_region": True, "ghost_points": 0})
    truth = pd.DataFrame(rows)
    dets = pd.DataFrame({"method": "x", "frame": [0], "t": [0.1], "track_id": [1],
                         "x": [100.0], "y": [0.0], "vx": [0.0], "vy": [0.0], "s": [100.0],
                         "ds": [100.0], "in_region": [True]})
    s = score_method(truth, dets)
    assert s["by_count"]["12+"] == {**s["by_count"]["12+"], "tp": 1, "fn": 24, "fp": 0}
    assert s["by_count"]["3"]["fn"] == 3 and list(s["by_count"]) == ["3", "12+"]


def test_a_streamed_run_scores_as_its_tables_do(tmp_path):
    """run() scores block by block as the loop streams (chunk_frames=16 here); its
    summary equals summarize() over the whole tables read back, figure for figure."""
    from test_exit_codes import SMALL
    from twin.run import run, summarize
    from twin.rundir import load_run
    from twin.scenario import from_dict

    scn = from_dict(SMALL | {"duration_s": 20.0, "traffic": {
        "flow": [{"vclass": "car", "per_hour": 1800.0}, {"vclass": "flatbed", "per_hour": 400.0}]},
        "detector": {"methods": ["raw", "ghost_removal", "mmtunnel"],
                     "plugins": ["plugins:NoTracks"]}})
    out = tmp_path / "r"
    streamed = run(scn, out, chunk_frames=16)
    assert streamed["methods"]["NoTracks"]["fn"] == streamed["truth_vehicle_frames_in_region"] > 0
    summary, truth, points, corrections, detections = load_run(out)
    whole = summarize(scn, truth, points, corrections, detections)
    for m, fig in streamed["methods"].items():
        fig = {k: v for k, v in fig.items() if k != "frames_per_s"}
        _equal_figures(json_roundtrip(fig), json_roundtrip(whole["methods"][m]))
    for k in ("points", "truth_vehicle_frames_in_region", "occluded_vehicle_frames_in_region"):
        assert streamed[k] == whole[k]


def json_roundtrip(d):
    import json

    return json.loads(json.dumps(d), parse_constant=lambda c: float(c))
