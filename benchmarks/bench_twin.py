"""End-to-end speed of the twin on the public-tunnel scenario: SUMO + radar + the
detector methods + scoring, frames per second and the share of time per stage.
Two configurations: all six methods, and mmtunnel alone. One JSON object each."""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

from twin.run import simulate, summarize
from twin.scenario import load

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "public-dense.toml"


def bench(methods: tuple[str, ...]) -> dict:
    scn = replace(load(SCENARIO), methods=methods)
    t0 = time.perf_counter()
    truth, points, corrections, detections, busy, stage, _ = simulate(scn)
    t1 = time.perf_counter()
    summarize(scn, truth, points, corrections, detections, busy, None, stage)
    t2 = time.perf_counter()
    stage = dict(stage, scoring=t2 - t1, tables=(t1 - t0) - sum(stage.values()))
    total = t2 - t0
    return {"benchmark": "twin_loop", "scenario": scn.name, "methods": list(methods),
            "frames": scn.frames, "frames_per_s": round(scn.frames / total, 1),
            "loop_frames_per_s_without_scoring": round(scn.frames / (t1 - t0), 1),
            "vehicle_frames_in_range": int(truth["in_region"].sum()),
            "points_per_frame": round(len(points) / scn.frames, 1),
            "share": {k: round(v / total, 3) for k, v in stage.items()},
            "per_method_frames_per_s": {m: round(scn.frames / s, 1) for m, s in busy.items()}}


if __name__ == "__main__":
    print(json.dumps(bench(("raw", "ghost_removal", "least_distance", "least_path_loss",
                            "curve_model", "mmtunnel"))), flush=True)
    print(json.dumps(bench(("mmtunnel",))), flush=True)
