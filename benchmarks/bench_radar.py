"""Radar model speed: frames per second of Radar.frame() with 12 vehicles (cars and
trucks, both lanes, 60-340 m) in the straight and curved presets, all three path
orders on, default (non-ideal) radar, in both measurement modes ("points" and
"array", issue 13) interleaved in one run; with --measurement MODE [--frames N], one
mode only, and the time per frame at 5, 10, 20, 40 vehicles (issue 17). By default,
both interleaved, so their ratio is measured on one machine
state. The radar is the default one (since issue 14: per_face templates, physical
walls). Prints one JSON object per preset and mode, then per preset the ratio
array / points of the time per frame, and for array mode the time per frame at
3, 6, 12 and 24 vehicles (it should grow linearly). --walls: physical over constant
walls; --reflectors: the vehicle mirrors and fixtures over the same radar without."""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
import time

from pathlib import Path

import numpy as np

from radar_model import Radar, RadarSpec, placement_pose
from sumo_networks import geometry, preset
from sumo_networks.simulation import VEHICLE_STATE_DTYPE
from sumo_networks.vtypes import vehicle_class

CLASSES = ["car", "car", "suv", "box_truck", "flatbed", "tractor_trailer"]


def traffic(spec, n=12, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    s = np.sort(rng.uniform(60, 340, n))
    out = np.zeros(n, VEHICLE_STATE_DTYPE)
    for i in range(n):
        c = vehicle_class(CLASSES[i % 6])
        lane_n = (-1) ** (i + 1) * spec.lane_width_m / 2
        x, y = geometry.road_to_tunnel(spec, s[i], lane_n)
        _, _, h = geometry.centerline_at_s(spec, s[i])
        out[i] = (f"v{i}", c.name, x, y, h, 15.0, 0.0, c.length_m, c.width_m, c.height_m,
                  i % 2, s[i], lane_n)
    return out


def _time(radar, scenes, frames):
    counts, orders = [], np.zeros(4, int)
    t0 = time.perf_counter()
    for k in range(frames):
        pts = radar.frame(scenes[k % len(scenes)], 0.1 * k).points
        counts.append(len(pts))
        orders += np.bincount(pts["order"], minlength=4)
    return time.perf_counter() - t0, counts, orders


#: The fixtures of the reflector benchmark (issue 14): jet fans every 100 m; lamps every
#: 100 m (the issue's "lamp rows every ~100 m"); and a row of luminaires every 12 m 3 m
#: off the axis (a lighting row: flicker rule > 8.9 m at 80 km/h,
#: docs/research/issue14/sources.md 4).
JET_FANS = {"kind": "jet_fan", "first_m": 50.0, "spacing_m": 100.0}
LAMPS_100 = {"kind": "luminaire", "first_m": 0.0, "spacing_m": 100.0, "lateral_m": 3.0}
LIGHTING_ROW = {"kind": "luminaire", "first_m": 6.0, "spacing_m": 12.0, "lateral_m": 3.0}
FIXTURES = (JET_FANS, LIGHTING_ROW)


def no_mirrors(folder: Path) -> str:
    """A template folder: the shipped templates with every [mirror] removed."""
    from radar_model.vehicles import TEMPLATE_DIR

    for f in TEMPLATE_DIR.glob("*.toml"):
        text = f.read_text()
        if "\n[mirror]" in text:
            text = text[:text.index("\n[mirror]")] + "\n"
        (folder / f.name).write_text(text)
    return str(folder)


def bench(name: str, frames: int = 400, measurement: str = "points", n: int = 12,
          templates: str | None = None, fixtures: tuple = (), walls: str | None = None
          ) -> dict:
    """One radar's frames/s; templates and walls None: the RadarSpec defaults (since
    issue 14 per_face and physical; before it the grid and the constant loss)."""
    spec = preset(name)
    if fixtures:
        spec = dataclasses.replace(spec, fixtures=fixtures)
    default = RadarSpec()
    radar = Radar(spec, RadarSpec(measurement=measurement,
                                  vehicle_templates=templates or default.vehicle_templates,
                                  wall_reflection=walls or default.wall_reflection),
                  placement_pose(spec, "entrance"), seed=1)
    templates = radar.spec.vehicle_templates
    scenes = [traffic(spec, n=n, seed=k) for k in range(8)]
    radar.frame(scenes[0], 0.0)
    dt, counts, orders = _time(radar, scenes, frames)
    return {"benchmark": "radar_frame", "preset": name, "measurement": measurement,
            "vehicles": n, "templates": Path(templates).name, "fixtures": len(radar.fixture_xyz),
            "facets": radar.facets.count, "sectors": radar.facets.n_sectors,
            "frames": frames, "frames_per_s": round(frames / dt, 1),
            "ms_per_frame": round(1e3 * dt / frames, 3),
            "points_per_frame": round(float(np.mean(counts)), 1),
            "share_by_order": {str(o): round(float(orders[o] / orders.sum()), 3)
                               for o in range(4)}}


def best_of(rounds: int, runs: dict) -> dict[str, dict]:
    """``runs`` (key -> a call returning a bench() row) in ``rounds`` interleaved rounds,
    so their ratio is measured on one machine state; the fastest round of each counts."""
    best: dict[str, dict] = {}
    for _ in range(rounds):
        for key, run in runs.items():
            r = run()
            if key not in best or r["ms_per_frame"] < best[key]["ms_per_frame"]:
                best[key] = r
    return best


def compare(name: str, frames: int = 200, rounds: int = 3) -> list[dict]:
    """Both modes, ``rounds`` interleaved rounds each (the best round counts)."""
    best = best_of(rounds, {m: (lambda m=m: bench(name, frames, m)) for m in ("points", "array")})
    ratio = {"benchmark": "radar_array_vs_points", "preset": name, "vehicles": 12,
             "rounds": rounds, "array_over_points": round(
                 best["array"]["ms_per_frame"] / best["points"]["ms_per_frame"], 2)}
    return [best["points"], best["array"], ratio]


def compare_reflectors(name: str, measurement: str, fixtures: tuple = FIXTURES,
                       frames: int = 200, rounds: int = 3) -> dict:
    """Issue 14: per_face templates with the box bodies' mirrors and ``fixtures`` over
    the same templates without either, ``rounds`` interleaved rounds (best counts)."""
    with tempfile.TemporaryDirectory() as d:
        plain = no_mirrors(Path(d))
        best = best_of(rounds, {
            "without": lambda: bench(name, frames, measurement, templates=plain),
            "with": lambda: bench(name, frames, measurement, templates="per_face",
                                  fixtures=fixtures)})
    return {"benchmark": "radar_reflectors", "preset": name, "measurement": measurement,
            "vehicles": 12, "rounds": rounds,
            "fixture_kinds": "+".join(sorted({f["kind"] for f in fixtures})),
            "fixtures": best["with"]["fixtures"],
            "ms_without": best["without"]["ms_per_frame"], "ms_with": best["with"]["ms_per_frame"],
            "with_over_without": round(best["with"]["ms_per_frame"]
                                       / best["without"]["ms_per_frame"], 2)}


def compare_walls(name: str, measurement: str, templates: str = "grid", frames: int = 200,
                  rounds: int = 3) -> dict:
    """Issue 14: wall_reflection "physical" (Fresnel, roughness, focusing with the
    Kirchhoff integral near the caustic) over "constant", interleaved rounds."""
    best = best_of(rounds, {w: (lambda w=w: bench(name, frames, measurement,
                                                  templates=templates, walls=w))
                            for w in ("constant", "physical")})
    return {"benchmark": "radar_walls", "preset": name, "measurement": measurement,
            "templates": templates, "vehicles": 12, "rounds": rounds,
            "ms_constant": best["constant"]["ms_per_frame"],
            "ms_physical": best["physical"]["ms_per_frame"],
            "physical_over_constant": round(best["physical"]["ms_per_frame"]
                                            / best["constant"]["ms_per_frame"], 2)}


def by_vehicles(measurement: str, frames: int) -> list[dict]:
    """Issue 17: one mode, both presets at 12 vehicles, then the straight preset's time
    per frame at 5, 10, 20 and 40 vehicles (it should grow at most linearly)."""
    rows = [bench(name, frames, measurement) for name in ("straight", "curved")]
    for n in (5, 10, 20, 40):
        r = bench("straight", frames, measurement, n=n)
        rows.append({"benchmark": "radar_by_vehicles", "preset": "straight",
                     "measurement": measurement, "vehicles": n,
                     "ms_per_frame": r["ms_per_frame"], "points_per_frame": r["points_per_frame"]})
    return rows


if __name__ == "__main__":
    if "--measurement" in sys.argv:
        import argparse

        ap = argparse.ArgumentParser(description="one measurement mode: frames/s at 12 "
                                                 "vehicles, ms per frame at 5-40 vehicles")
        ap.add_argument("--measurement", choices=("points", "array"), required=True,
                        help="the radar's measurement chain")
        ap.add_argument("--frames", type=int, default=200, help="frames per case (200)")
        a = ap.parse_args()
        for row in by_vehicles(a.measurement, a.frames):
            print(json.dumps(row), flush=True)
        sys.exit(0)
    if "--walls" in sys.argv:
        for tpl in ("grid", "per_face"):
            for name in ("straight", "curved"):
                for mode in ("points", "array"):
                    print(json.dumps(compare_walls(name, mode, tpl)), flush=True)
        sys.exit(0)
    if "--reflectors" in sys.argv:
        for fx in ((JET_FANS,), (JET_FANS, LAMPS_100), FIXTURES):   # the row: a stress case
            for name in ("straight", "curved"):
                for mode in ("points", "array"):
                    print(json.dumps(compare_reflectors(name, mode, fx)), flush=True)
        sys.exit(0)
    for name in ("straight", "curved"):
        for row in compare(name):
            print(json.dumps(row), flush=True)
    for n in (3, 6, 12, 24):
        r = bench("straight", 200, "array", n=n)
        print(json.dumps({"benchmark": "radar_array_by_vehicles", "vehicles": n,
                          "ms_per_frame": r["ms_per_frame"],
                          "points_per_frame": r["points_per_frame"]}), flush=True)
