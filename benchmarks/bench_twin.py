"""End-to-end speed of the twin on the public-tunnel scenario: SUMO + radar + the
detector methods + scoring, frames per second and the share of time per stage.
Two configurations: all six methods, and mmtunnel alone. One JSON object each.

    python benchmarks/bench_twin.py [--measurement points|array] [--duration S]

--measurement: the radar's measurement chain (default: the scenario's radar, whose
default is RadarSpec's); --duration: simulated seconds (default the scenario's 120)."""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

from twin.run import simulate, summarize
from twin.scenario import load

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "public-dense.toml"


def bench(methods: tuple[str, ...], measurement: str | None = None,
          duration_s: float | None = None) -> dict:
    scn = replace(load(SCENARIO, duration_s=duration_s), methods=methods)
    if measurement is not None:
        scn = replace(scn, radar_spec=replace(scn.radar_spec, measurement=measurement))
    t0 = time.perf_counter()
    truth, points, corrections, detections, busy, stage, _ = simulate(scn)
    t1 = time.perf_counter()
    summarize(scn, truth, points, corrections, detections, busy, None, stage)
    t2 = time.perf_counter()
    stage = dict(stage, scoring=t2 - t1, tables=(t1 - t0) - sum(stage.values()))
    total = t2 - t0
    return {"benchmark": "twin_loop", "scenario": scn.name, "methods": list(methods),
            "measurement": scn.radar_spec.measurement, "duration_s": scn.duration_s,
            "frames": scn.frames, "frames_per_s": round(scn.frames / total, 1),
            "loop_frames_per_s_without_scoring": round(scn.frames / (t1 - t0), 1),
            "vehicle_frames_in_range": int(truth["in_region"].sum()),
            "points_per_frame": round(len(points) / scn.frames, 1),
            "share": {k: round(v / total, 3) for k, v in stage.items()},
            "per_method_frames_per_s": {m: round(scn.frames / s, 1) for m, s in busy.items()}}


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--measurement", choices=("points", "array"),
                    help="the radar's measurement chain (default: the scenario's)")
    ap.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    a = ap.parse_args()
    print(json.dumps(bench(("raw", "ghost_removal", "least_distance", "least_path_loss",
                            "curve_model", "mmtunnel"), a.measurement, a.duration)), flush=True)
    print(json.dumps(bench(("mmtunnel",), a.measurement, a.duration)), flush=True)
