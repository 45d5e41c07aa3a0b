"""Helpers shared by the tests: vehicle states at road-frame positions."""

from __future__ import annotations

import math

import numpy as np

from sumo_networks import geometry
from sumo_networks.simulation import VEHICLE_STATE_DTYPE
from sumo_networks.vtypes import vehicle_class


def vehicle(vid, vclass, spec, s, n, speed=15.0, direction=1.0):
    """One vehicle state: box centre at road frame (s, n), heading along the road."""
    c = vehicle_class(vclass)
    x, y = geometry.road_to_tunnel(spec, s, n)
    _, _, h = geometry.centerline_at_s(spec, s)
    heading = float(h) if direction > 0 else float(h) + math.pi
    return (vid, vclass, float(x), float(y), heading, speed, 0.0, c.length_m, c.width_m,
            c.height_m, 0, s, n)


def states(*rows):
    """A VEHICLE_STATE_DTYPE array of ``vehicle`` rows."""
    out = np.zeros(len(rows), VEHICLE_STATE_DTYPE)
    for i, r in enumerate(rows):
        out[i] = r
    return out


def traffic(spec, n=12, seed=0):
    """A realistic frame: n vehicles of mixed classes in both lanes, 60-340 m."""
    rng = np.random.default_rng(seed)
    classes = ["car", "car", "suv", "box_truck", "flatbed", "tractor_trailer"]
    s = np.sort(rng.uniform(60, 340, n))
    return states(*(vehicle(f"v{i}", classes[i % 6], spec, float(s[i]), [-2.0, 2.0][i % 2])
                    for i in range(n)))
