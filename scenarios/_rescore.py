"""Run detector methods (and the oracles) again on the radar points a library run
already recorded, and score them against its truth - no SUMO, no radar model.

    python scenarios/_rescore.py runs/lib/array mmtunnel mmtunnel_plus oracle
    python scenarios/_rescore.py runs/lib/array mmtunnel_plus --only 'cars-*' --json out.json

DIR holds one run directory per library scenario (``scenarios/_validate.py DIR``
writes DIR/<mode>/<scenario>/). Each method runs over the run's points.parquet as
``tunnel-twin detect`` runs it on a log (twin.detect.method_tables: the same frames,
the empty ones included), the oracles frame by frame with the points' truth columns;
every method is scored by twin.scoring.score_method against the run's truth.parquet
(the figures of summary.json, without the ghost counts). ``--set KEY=VALUE`` changes
one field of mmtunnel_plus's ``[plus]`` table (detector.params.Plus) for all runs:
the ablation of issue 15. Prints per scenario F1 and occluded recall, the micro
averages (TP, FP, FN summed) and, when ghost_removal, mmtunnel and oracle are among
the methods, issue 15's criteria for each other method.
"""

from __future__ import annotations

import argparse
import dataclasses
import fnmatch
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parent))

from radar_model import POINT_DTYPE  # noqa: E402
from twin.bridge import detector_params  # noqa: E402
from twin.detect import _frame_bounds, detections_table, method_tables  # noqa: E402
from twin.oracle import ORACLES, Oracle  # noqa: E402
from twin.rundir import Region  # noqa: E402
from twin.scenario import load  # noqa: E402
from twin.scoring import score_method  # noqa: E402


def _parse_value(text: str):
    if text.startswith("["):
        return json.loads(text)
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _oracle_detections(points: pd.DataFrame, params, name: str, region: Region, bounds):
    bounds, frame_of, t_of = bounds
    orc = Oracle(name, params)
    truth = np.zeros(len(points), POINT_DTYPE)
    for c in POINT_DTYPE.names:
        if c in points:
            truth[c] = points[c].to_numpy()
    xyz = points[["x", "y", "v_d"]].to_numpy(dtype=float)
    tracks, per_frame = [], []
    for f in range(len(frame_of)):
        a, b = int(bounds[f]), int(bounds[f + 1])
        tr = orc.process(xyz[a:b], float(t_of[f]), truth[a:b]).tracks
        tracks.append(tr)
        per_frame.append(len(tr))
    return detections_table(name, np.concatenate(tracks), np.array(per_frame), frame_of, t_of,
                            region)


def rescore(run_dir: Path, methods, plus: dict | None = None, algo_set: dict | None = None
            ) -> dict:
    """{method: score_method's figures} for one run directory."""
    name = run_dir.name
    scn = load(HERE / f"{name}.toml")
    algo = dataclasses.replace(scn.algorithm, **(algo_set or {}))
    params = detector_params(scn.tunnel, scn.published_pose, algo, scn.calibration, scn.plus)
    if plus:
        params = dataclasses.replace(params, plus=dataclasses.replace(params.plus, **plus))
    region = Region.of_scenario(scn)
    summary = json.loads((run_dir / "summary.json").read_text())
    points = pd.read_parquet(run_dir / "points.parquet")
    truth = pd.read_parquet(run_dir / "truth.parquet")
    bounds = _frame_bounds(points, params.algorithm.max_misses + 1, int(summary["frames"]))
    out = {}
    for m in methods:
        if m in ORACLES:
            dets = _oracle_detections(points, params, m, region, bounds)
        else:
            dets = [df for kind, df, _ in method_tables(points, params, m, region, bounds)
                    if kind == "detections"][0]
        sc = score_method(truth, dets)
        out[m] = {k: sc[k] for k in ("tp", "fp", "fn", "f1", "precision", "recall",
                                     "occluded_recall", "occluded_frames")}
        out[m]["occluded_tp"] = (0 if not sc["occluded_frames"] else
                                 int(round(sc["occluded_recall"] * sc["occluded_frames"])))
    return out


def _job(args):
    run_dir, methods, plus, algo_set = args
    return run_dir.name, rescore(run_dir, methods, plus, algo_set)


def micro(results: dict, method: str) -> dict:
    tp = sum(r[method]["tp"] for r in results.values())
    fp = sum(r[method]["fp"] for r in results.values())
    fn = sum(r[method]["fn"] for r in results.values())
    occ = sum(r[method]["occluded_frames"] for r in results.values())
    otp = sum(r[method]["occluded_tp"] for r in results.values())
    f1 = 2 * tp / (2 * tp + fp + fn) if tp else 0.0
    return {"f1": f1, "occluded_recall": otp / occ if occ else math.nan}


def criteria(results: dict, method: str) -> dict:
    """Issue 15's four criteria for ``method`` against ghost_removal, mmtunnel, oracle."""
    names = sorted(results)
    best = {n: max(results[n]["ghost_removal"]["f1"], results[n]["mmtunnel"]["f1"])
            for n in names}
    lib_best = max(micro(results, "ghost_removal")["f1"], micro(results, "mmtunnel")["f1"])
    f1 = micro(results, method)["f1"]
    out = {"micro_f1": f1, "micro_best_baseline": lib_best, "micro_gain": f1 - lib_best}
    if "oracle" in next(iter(results.values())):
        head = micro(results, "oracle")["f1"] - lib_best
        out["micro_headroom"] = head
        out["gain_needed"] = 0.02 if head >= 0.04 else 0.5 * head
        heads = [results[n]["oracle"]["f1"] - best[n] for n in names]
        gains = [results[n][method]["f1"] - best[n] for n in names]
        out["mean_headroom"] = float(np.mean(heads))
        out["mean_gain"] = float(np.mean(gains))
        out["share_of_headroom"] = out["mean_gain"] / out["mean_headroom"]
    worst = min(names, key=lambda n: results[n][method]["f1"] - best[n])
    out["worst_scenario"] = worst
    out["worst_drop"] = results[worst][method]["f1"] - best[worst]
    out["occluded_recall"] = micro(results, method)["occluded_recall"]
    out["occluded_recall_mmtunnel"] = micro(results, "mmtunnel")["occluded_recall"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", type=Path, help="folder of library run directories")
    ap.add_argument("methods", nargs="+", help="detector methods and oracles")
    ap.add_argument("--only", default="*", help="scenario name pattern")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a field of mmtunnel_plus's [plus] table, for every run")
    ap.add_argument("--algo", action="append", default=[], metavar="KEY=VALUE",
                    help="a field of [detector.algorithm] (detector.params.Algorithm), for "
                         "every method and run")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path, help="write the per-scenario figures here")
    args = ap.parse_args(argv)
    plus = {}
    for kv in args.set:
        k, _, v = kv.partition("=")
        plus[k] = _parse_value(v)
    algo_set = {}
    for kv in args.algo:
        k, _, v = kv.partition("=")
        algo_set[k] = _parse_value(v)
    runs = sorted(p for p in args.dir.iterdir()
                  if (p / "summary.json").exists() and fnmatch.fnmatch(p.name, args.only))
    if not runs:
        raise SystemExit(f"no run directories matching {args.only!r} in {args.dir}")
    jobs = [(r, args.methods, plus, algo_set) for r in runs]
    with ProcessPoolExecutor(args.workers) as ex:
        results = dict(ex.map(_job, jobs))
    width = max(len(n) for n in results)
    print(f"{'scenario':<{width}}  " + "  ".join(f"{m[:18]:>18}" for m in args.methods))
    for n in sorted(results):
        print(f"{n:<{width}}  " + "  ".join(
            f"{results[n][m]['f1']:7.3f} occ {results[n][m]['occluded_recall']:5.2f}"
            for m in args.methods))
    print(f"{'micro':<{width}}  " + "  ".join(
        f"{micro(results, m)['f1']:7.3f} occ {micro(results, m)['occluded_recall']:5.2f}"
        for m in args.methods))
    if {"ghost_removal", "mmtunnel"} <= set(args.methods):
        for m in args.methods:
            if m not in ("ghost_removal", "mmtunnel", *ORACLES):
                print(m, json.dumps({k: (round(v, 4) if isinstance(v, float) else v)
                                     for k, v in criteria(results, m).items()}))
    if args.json:
        args.json.write_text(json.dumps({"plus": plus, "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
