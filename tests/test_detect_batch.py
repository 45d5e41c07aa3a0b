"""The detector's batch path (Detector.process_frames, used by tunnel-twin detect) and
its fast paths give today's numbers bit for bit: against the per-frame algorithm
written out here (with scikit-learn's DBSCAN), against tables recorded with the code
before the batch path (commit 230ee0a), block size or not."""

from __future__ import annotations

import hashlib

import numpy as np
import pandas as pd
import pytest
from filterpy.common import Q_discrete_white_noise

import detector
import twin.detect as detect_mod
from detector import Algorithm, DetectorParams, DetectorRadar
from detector.clustering import cluster_centres, dbscan, dbscan_reference, scaled_features
from detector.correction import label_ghosts
from detector.tracking import white_noise_q
from sumo_networks import preset
from twin.bridge import detector_tunnel
from twin.detect import detect_log


def sparse_log(frames: int = 240, seed: int = 7) -> pd.DataFrame:
    """A seeded sparse log without the radar model: two or three vehicles on the
    lanes (y = -2, +2) of the straight tunnel, 2-4 points each a frame, and 0-3 ghosts
    behind the walls (|y| 6-9 m) near them; a NaN row now and then; ~9 points a frame."""
    rng = np.random.default_rng(seed)
    cast = [(-2.0, 15.0, 60.0), (2.0, 12.0, 150.0), (2.0, 14.0, -200.0)]
    rows = []
    for k in range(frames):
        t = 0.1 * k
        for lane, speed, x0 in cast:
            x = x0 + speed * t
            if not 40.0 <= x <= 360.0:
                continue
            m = int(rng.integers(2, 5))
            px = x + rng.normal(0, 1.0, m)
            py = lane + rng.normal(0, 0.4, m)
            vd = -speed * np.ones(m) + rng.normal(0, 0.2, m)
            rows += [(k, t, a, b, c) for a, b, c in zip(px, py, vd)]
            for _ in range(int(rng.integers(0, 4))):
                side = 1.0 if rng.random() < 0.5 else -1.0
                rows.append((k, t, x + rng.normal(0, 3.0), side * rng.uniform(6.0, 9.0),
                             -speed + rng.normal(0, 0.3)))
        if k % 37 == 5:
            rows.append((k, t, np.nan, 1.0, -3.0))
    return pd.DataFrame(rows, columns=["frame", "t", "x", "y", "v_d"])


def table_digest(df: pd.DataFrame) -> str:
    """sha256 of a table's column names, dtypes and every value's bits."""
    h = hashlib.sha256(",".join(f"{c}:{df[c].dtype}" for c in df.columns).encode())
    h.update(pd.util.hash_pandas_object(df, index=False).to_numpy().tobytes())
    return h.hexdigest()


#: detect_log's tables of sparse_log() with all six methods, recorded with the per-frame
#: code of commit 230ee0a (before the batch path)
RECORDED = {
    "straight": ("d244445636c4915253e8594477f2abcb5231e359b05a47821bec7e7b593e1c9e",
                 "01919edefee64bd8d9c4c93fff75d82e7a9a9871f1b821dbc15909097af0b254"),
    "curved": ("f3051bc084d4e6f225431ff5669286da4999419be6fd27aa189c53ec42ecee8c",
               "72f2823951eea69249799d878c06417041e7839f01b48d5037bc85fca8273b0b"),
}


def params_of(name: str, **algo) -> DetectorParams:
    return DetectorParams(detector_tunnel(preset(name)), DetectorRadar(0.0, 0.0, 5.1, 0.0),
                          Algorithm(**algo))


@pytest.mark.parametrize("block", [None, 7])
@pytest.mark.parametrize("tunnel", ["straight", "curved"])
def test_detect_tables_are_the_recorded_ones(tmp_path, monkeypatch, tunnel, block):
    """Every method, both tunnels, in blocks of 4096 frames or of 7 (blocks end
    mid-track): the tables of the per-frame code, value for value."""
    if block is not None:
        monkeypatch.setattr(detect_mod, "BLOCK_FRAMES", block)
    sparse_log().to_parquet(tmp_path / "log.parquet")
    detect_log(tmp_path / "log.parquet", params_of(tunnel), list(detector.PAPER_METHODS),
               tmp_path / "o")
    got = tuple(table_digest(pd.read_parquet(tmp_path / "o" / f"{n}.parquet"))
                for n in ("corrections", "detections"))
    assert got == RECORDED[tunnel]


def reference_process(det, points: np.ndarray, t: float):
    """Detector.process of commit 230ee0a, frame by frame, written out (with
    scikit-learn's DBSCAN): is_ghost, corrected, tracks, dropped."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    finite = np.isfinite(pts).all(axis=1)
    n = len(pts)
    corrected = np.full((n, 2), np.nan)
    is_ghost = np.zeros(n, bool)
    a = det.params.algorithm
    idx = np.flatnonzero(finite)
    x, y, v = pts[idx, 0], pts[idx, 1], pts[idx, 2]
    ghost, in_model, seg, s, lat = label_ghosts(det.model, x, y)
    is_ghost[idx] = ghost
    use_xy = np.column_stack([x, y])
    use = ~ghost
    if det.method == "raw":
        use = np.ones(len(idx), bool)
    elif det.method != "ghost_removal":
        g = np.flatnonzero(ghost & in_model)
        cx, cy = det._correct(x[g], y[g], seg[g], lat[g], t)
        ok = np.isfinite(cx)
        use_xy[g[ok]] = np.column_stack([cx[ok], cy[ok]])
        use[g[ok]] = True
    corrected[idx[use]] = use_xy[use]
    k = np.flatnonzero(use)
    if len(k):
        s_k, n_k = s[k].copy(), lat[k].copy()
        moved = ghost[k]
        if moved.any():
            _, s_k[moved], n_k[moved] = det.model.locate(use_xy[k[moved], 0], use_xy[k[moved], 1])
        labels = dbscan_reference(scaled_features(n_k, s_k, v[k], a.weights), a.d_clu,
                                  a.min_samples)
        centres, _ = cluster_centres(use_xy[k, 0], use_xy[k, 1], labels,
                                     moved if det._direct_first else None)
    else:
        centres = np.zeros((0, 2))
    tracks = det.tracker.step(centres, t)
    det._previous = np.column_stack([tracks["x"], tracks["y"], tracks["vx"], tracks["vy"]])
    return is_ghost, corrected, tracks, int(n - finite.sum())


VARIANTS = {"paper": {}, "predictions": {"use_predictions": True},
            "direct_centre": {"centre": "direct"}, "min_samples_2": {"min_samples": 2}}


@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.parametrize("tunnel", ["straight", "curved"])
def test_process_frames_is_process_frame_by_frame(tunnel, variant):
    log = sparse_log(frames=120, seed=3)
    xyz = log[["x", "y", "v_d"]].to_numpy()
    frames = log["frame"].to_numpy()
    bounds = np.r_[0, np.flatnonzero(np.diff(frames)) + 1, len(frames)]
    times = log["t"].to_numpy()[bounds[:-1]]
    params = params_of(tunnel, **VARIANTS[variant])
    for method in detector.PAPER_METHODS:
        ref, new = detector.make(method, params), detector.make(method, params)
        want = [reference_process(ref, xyz[a:b], float(t))
                for a, b, t in zip(bounds[:-1], bounds[1:], times)]
        got = [new.process_frames(xyz[bounds[f]:bounds[g]], bounds[f:g + 1] - bounds[f],
                                  times[f:g]) for f, g in ((0, 50), (50, 51), (51, 120))]
        is_ghost = np.concatenate([r.is_ghost for r in got])
        corrected = np.concatenate([r.corrected for r in got])
        tracks = np.concatenate([r.tracks for r in got])
        n_tracks = np.concatenate([r.n_tracks for r in got])
        np.testing.assert_array_equal(is_ghost, np.concatenate([w[0] for w in want]))
        np.testing.assert_array_equal(corrected, np.concatenate([w[1] for w in want]))
        np.testing.assert_array_equal(tracks, np.concatenate([w[2] for w in want]))
        np.testing.assert_array_equal(n_tracks, [len(w[2]) for w in want])
        np.testing.assert_array_equal(np.concatenate([r.dropped for r in got]),
                                      [w[3] for w in want])
        assert len(tracks) > 0, method


def test_process_frames_refuses_bad_times_before_changing_state():
    det = detector.make("mmtunnel", params_of("straight"))
    pts = np.array([[100.0, 2.0, -15.0], [101.0, 2.0, -15.0]])
    with pytest.raises(ValueError, match="went backwards: t=0.1 after t=0.2"):
        det.process_frames(pts, [0, 1, 2], [0.2, 0.1])
    with pytest.raises(ValueError, match="must be finite"):
        det.process_frames(pts, [0, 1, 2], [0.0, float("nan")])
    assert det._t is None and len(det.tracker.x) == 0


@pytest.mark.parametrize("min_samples", [1, 2, 4])
def test_brute_force_dbscan_is_the_tree_and_scikit_learn(rng, monkeypatch, min_samples):
    """Small frames (brute force) give the labels of cKDTree's pairs (today's dbscan),
    ties exactly eps apart included (where scikit-learn's own rounding may differ:
    compared with it without those), across the size limit."""
    import detector.clustering as clustering

    def tree(pts):
        monkeypatch.setattr(clustering, "SMALL_FRAME", 0)          # cKDTree, always
        try:
            return dbscan(pts, 4.0, min_samples)
        finally:
            monkeypatch.undo()

    seen = set()
    for k in [1, 2, 3, 9, 40, clustering.SMALL_FRAME, clustering.SMALL_FRAME + 1, 400]:
        pts = rng.normal(0, 6.0, (k, 3))
        pts = np.vstack([pts, pts[: k // 3]])                       # duplicates
        want = dbscan_reference(pts, 4.0, min_samples)
        np.testing.assert_array_equal(dbscan(pts, 4.0, min_samples), want)
        np.testing.assert_array_equal(tree(pts), want)
        seen |= set(want.tolist())
    assert len(seen) > 3                 # not all noise, not one cluster
    for _ in range(300):                 # ties along every axis: brute force = the tree
        pts = rng.normal(0, 6.0, (int(rng.integers(1, 12)), 3))
        pts = np.vstack([pts, pts[:1] + [4.0, 0, 0], pts[:1] + [0, 4.0, 0], pts[:1] + [0, 0, 4.0]])
        np.testing.assert_array_equal(dbscan(pts, 4.0, min_samples), tree(pts))


def test_cluster_centres_fast_path_is_the_weighted_one(rng):
    """Unweighted labels 0..C-1 take a shortcut; secondary all False takes the general
    weighted path: the same centres bit for bit."""
    for _ in range(50):
        k = int(rng.integers(1, 30))
        x, y = rng.normal(0, 50, k), rng.normal(0, 3, k)
        labels = dbscan(np.column_stack([x, y, np.zeros(k)]), 4.0, 1)
        fast, ids = cluster_centres(x, y, labels)
        slow, ids2 = cluster_centres(x, y, labels, np.zeros(k, bool))
        np.testing.assert_array_equal(fast, slow)
        np.testing.assert_array_equal(ids, ids2)
    # noise (-1) left out: the general path
    c, ids = cluster_centres(np.array([1.0, 2.0, 9.0]), np.array([0.0, 0.0, 1.0]),
                             np.array([0, 0, -1]))
    np.testing.assert_array_equal(c, [[1.5, 0.0]])


@pytest.mark.parametrize("dt", [0.1, 0.05, 0.2, 1e-3, 0.1 + 1e-12, 7.3, 1e6])
def test_white_noise_q_is_filterpys(dt):
    np.testing.assert_array_equal(white_noise_q(dt, 9.0),
                                  Q_discrete_white_noise(dim=2, dt=dt, var=9.0))


def test_detect_does_not_import_filterpy():
    """tunnel-twin detect starts ~0.6 s faster without filterpy (and scipy.stats)."""
    import subprocess
    import sys

    code = ("import sys, twin.cli, twin.detect, detector; detector.make('mmtunnel')"
            ".process([[100.0, 2.0, -15.0]], 0.0); print('filterpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"
