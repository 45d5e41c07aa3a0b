"""Detector speed per method on realistic frames: 12 vehicles (cars and trucks) moving
through the straight tunnel, seen by the radar model (about 150 points a frame, a
third of them ghosts). One JSON object per method, then the speed ratios measured in
this run: mmtunnel / curve_model, and mmtunnel_plus / mmtunnel (issue 15 asks for at
least 0.5). Single process, one core.

    python benchmarks/bench_detector.py [--frames-file F.npz]

--frames-file: the frames are read from F.npz if it exists, else made and saved there,
so two commits' detectors run on the very same points (benchmarks/compare.py)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_radar import traffic  # noqa: E402

import detector  # noqa: E402
from radar_model import Radar, RadarSpec, placement_pose  # noqa: E402
from sumo_networks import preset  # noqa: E402
from twin.bridge import detector_params  # noqa: E402

FRAMES = 100


def frames(name: str = "straight", with_truth: bool = False):
    """(spec, pose, frames): each frame the (n, 3) points, or with ``with_truth`` the
    pair (points, the radar's POINT_DTYPE rows)."""
    spec = preset(name)
    pose = placement_pose(spec, "entrance")
    # resolution cells small enough that most scattering centres stay separate points,
    # as a high-resolution imaging radar reports them: ~150 points per frame
    radar = Radar(spec, RadarSpec(range_res_m=0.35, azimuth_res_rad=0.0035), pose, seed=1)
    v = traffic(spec, n=12, seed=0)
    out = []
    for k in range(FRAMES):
        step = v.copy()
        # 15 m/s; a vehicle leaving the 60-340 m stretch comes back at its start
        step["x"] = 60.0 + np.mod(step["x"] - 60.0 + 1.5 * k, 280.0)
        step["s"] = step["x"]
        p = radar.frame(step, 0.1 * k).points
        pts = np.column_stack([p["x"], p["y"], p["v_d"]])
        out.append((pts, p) if with_truth else pts)
    return spec, pose, out


def bench(method: str, params, seq, repeats: int = 5) -> dict:
    best = np.inf
    ghosts = points = 0
    for _ in range(repeats):
        det = detector.make(method, params)
        t0 = time.perf_counter()
        for k, pts in enumerate(seq):
            res = det.process(pts, 0.1 * k)
        best = min(best, time.perf_counter() - t0)
        ghosts = int(res.is_ghost.sum())
        points = len(res.is_ghost)
    return {"benchmark": "detector", "method": method, "frames": len(seq),
            "frames_per_s": round(len(seq) / best, 1), "ms_per_frame": round(1e3 * best / len(seq), 3),
            "points_last_frame": points, "ghosts_last_frame": ghosts}


def frames_cached(path: Path | None):
    """frames(), or read from / saved to ``path`` (npz: the points and the offsets)."""
    if path is None:
        return frames()
    if path.exists():
        d = np.load(path)
        bounds = d["bounds"]
        seq = [d["points"][a:b] for a, b in zip(bounds[:-1], bounds[1:])]
        return preset("straight"), placement_pose(preset("straight"), "entrance"), seq
    spec, pose, seq = frames()
    bounds = np.concatenate([[0], np.cumsum([len(p) for p in seq])])
    np.savez(path, points=np.concatenate(seq), bounds=bounds)
    return spec, pose, seq


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="detector speed per method")
    ap.add_argument("--frames-file", type=Path, help="read the frames from (or save them "
                                                     "to) this .npz file")
    spec, pose, seq = frames_cached(ap.parse_args().frames_file)
    params = detector_params(spec, pose)
    n_pts = np.mean([len(p) for p in seq])
    results = {}
    for m in detector.METHODS:
        r = bench(m, params, seq)
        r["mean_points_per_frame"] = round(float(n_pts), 1)
        results[m] = r
        print(json.dumps(r), flush=True)
    fps = {m: r["frames_per_s"] for m, r in results.items()}
    ratios = {"benchmark": "detector_ratio",
              "mmtunnel_over_curve_model": round(fps["mmtunnel"] / fps["curve_model"], 2)}
    if "mmtunnel_plus" in fps:          # not in a commit before issue 15
        ratios["mmtunnel_plus_over_mmtunnel"] = round(fps["mmtunnel_plus"] / fps["mmtunnel"], 2)
    print(json.dumps(ratios))
