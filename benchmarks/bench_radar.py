"""Radar model speed: frames per second of Radar.frame() with 12 vehicles (cars and
trucks, both lanes, 60-340 m) in the straight and curved presets, all three path
orders on, default (non-ideal) radar. Prints one JSON object per preset."""

from __future__ import annotations

import json
import time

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


def bench(name: str, frames: int = 400) -> dict:
    spec = preset(name)
    radar = Radar(spec, RadarSpec(), placement_pose(spec, "entrance"), seed=1)
    scenes = [traffic(spec, seed=k) for k in range(8)]
    radar.frame(scenes[0], 0.0)
    counts, orders = [], np.zeros(4, int)
    t0 = time.perf_counter()
    for k in range(frames):
        pts = radar.frame(scenes[k % 8], 0.1 * k).points
        counts.append(len(pts))
        orders += np.bincount(pts["order"], minlength=4)
    dt = time.perf_counter() - t0
    return {"benchmark": "radar_frame", "preset": name, "vehicles": 12,
            "facets": radar.facets.count, "sectors": radar.facets.n_sectors,
            "frames": frames, "frames_per_s": round(frames / dt, 1),
            "ms_per_frame": round(1e3 * dt / frames, 3),
            "points_per_frame": round(float(np.mean(counts)), 1),
            "share_by_order": {str(o): round(float(orders[o] / orders.sum()), 3)
                               for o in range(4)}}


if __name__ == "__main__":
    for name in ("straight", "curved"):
        print(json.dumps(bench(name)), flush=True)
