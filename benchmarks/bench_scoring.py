"""Scoring speed (issue 17): the tracking metrics (MOTA, MOTP, IDF1, switches,
fragmentations) computed directly (twin.mot, frames sliced from sorted arrays) against
motmetrics (its accumulator fed per frame from grouped tables: the scoring before
issue 17), on one run of public-dense with all six methods, in one process; and the
whole scoring of that run (summarize) with each. One JSON object per method, then the
totals and their ratio.

    python benchmarks/bench_scoring.py [--duration S]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import pandas as pd

from twin import scoring
from twin.mot import frames_of_tables, motmetrics_reference
from twin.run import run
from twin.scenario import load

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "public-dense.toml"
METHODS = ["raw", "ghost_removal", "least_distance", "least_path_loss", "curve_model",
           "mmtunnel"]


def best(f, repeats=3):
    t = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = f()
        t = min(t, time.perf_counter() - t0)
    return t, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=120.0, help="simulated seconds (120)")
    a = ap.parse_args()
    scn = load(SCENARIO, duration_s=a.duration, methods=METHODS)
    with tempfile.TemporaryDirectory() as d:
        run(scn, Path(d) / "r")
        truth = pd.read_parquet(Path(d) / "r" / "truth.parquet")
        dets = pd.read_parquet(Path(d) / "r" / "detections.parquet")
    tot_new = tot_ref = 0.0
    for m in METHODS:
        tr, de = scoring.match(truth, dets[dets["method"] == m])
        t_new, new = best(lambda: scoring._tracking_metrics(tr, de))
        t_ref, ref = best(lambda: motmetrics_reference(frames_of_tables(tr, de)))
        tot_new, tot_ref = tot_new + t_new, tot_ref + t_ref
        print(json.dumps({"benchmark": "tracking_metrics", "method": m, "frames": scn.frames,
                          "truth_rows": len(tr), "detection_rows": len(de),
                          "ms_direct": round(1e3 * t_new, 2), "ms_motmetrics": round(1e3 * t_ref, 2),
                          "speedup": round(t_ref / t_new, 1),
                          "equal": all(new[k] == ref[k] or (new[k] != new[k] and ref[k] != ref[k])
                                       or abs(new[k] - ref[k]) < 1e-12 for k in new)}),
              flush=True)
    print(json.dumps({"benchmark": "tracking_metrics_total", "methods": len(METHODS),
                      "ms_direct": round(1e3 * tot_new, 1), "ms_motmetrics": round(1e3 * tot_ref, 1),
                      "speedup": round(tot_ref / tot_new, 1)}), flush=True)


if __name__ == "__main__":
    main()
