"""Coverage maps (Mosaic's ray-traced coverage, adapted to the tunnel).

For a radar pose, a grid over the road (station x lateral offset): a car is placed
at each cell, with a truck between it and the radar at a given gap, and the
radar model (ideal mode: exact geometry, fixed SNR threshold; no detector)
says which path orders reach the car: direct, only through ghosts (order 3, or
order 2), or nothing. The shares of the *occluded* area (the car's direct view
mostly blocked) that each path order recovers are the tunnel analogue of Mosaic
Table 2: direct only, + order 3, + order 2.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from radar_model import Radar, placement_pose
from sumo_networks import geometry
from sumo_networks.simulation import VEHICLE_STATE_DTYPE
from sumo_networks.vtypes import vehicle_class

from .run import radar_road
from .scenario import Scenario

#: cell classes
NONE, GHOST2, GHOST3, DIRECT = 0, 1, 2, 3
LABELS = {NONE: "not seen", GHOST2: "order 2 only", GHOST3: "ghosts (order 3)", DIRECT: "direct"}


#: Speed of the placed car and truck, m/s (~54 km/h: any speed above the static
#: filter gives the same map; ideal mode has no noise).
GRID_SPEED_MPS = 15.0
#: The grid's lateral extent stops this far inside the carriageway's edges, m (a car's
#: centre can be no nearer the edge than ~its half-width, 0.9 m).
GRID_EDGE_MARGIN_M = 1.0


def _vehicle(scn: Scenario, vid: str, vclass: str, s: float, n: float):
    """A VEHICLE_STATE_DTYPE row: box centre at road frame (s, n), heading along +s."""
    c = vehicle_class(vclass)
    x, y = geometry.road_to_tunnel(scn.tunnel, s, n)
    _, _, h = geometry.centerline_at_s(scn.tunnel, s)
    return (vid, vclass, float(x), float(y), float(h), GRID_SPEED_MPS, 0.0, c.length_m,
            c.width_m, c.height_m, 0, s, n)


def coverage_map(scn: Scenario, truck_gap_m: float = 10.0, truck: str = "box_truck",
                 ds_step: float = 5.0, n_step: float = 0.5):
    """Classify every grid cell for the scenario's radar pose.

    Returns a DataFrame: ds (m from the radar along the road), n (lateral, m), cls,
    visible_fraction, occluded, orders (which orders reached the car).
    """
    # the exact geometry of points mode, whatever the scenario measures with (the map is
    # which path orders reach the car; the radar's sensitivity snr_ref_db is kept)
    radar = Radar(scn.tunnel, replace(scn.radar_spec, ideal=True, measurement="points",
                                      antenna_pattern=False, road_lobing=False),
                  scn.radar_pose)
    s_radar, direction = radar_road(scn)
    lo, hi = scn.algorithm.sensing_m
    half = scn.tunnel.road_width_m / 2 - GRID_EDGE_MARGIN_M
    car_len = vehicle_class("car").length_m
    t_len = vehicle_class(truck).length_m
    rows = []
    for ds in np.arange(lo, hi + 1e-9, ds_step):
        s_car = s_radar + direction * ds
        s_truck = s_car - direction * (car_len / 2 + truck_gap_m + t_len / 2)
        if not (0 <= s_car <= scn.tunnel.length_m):
            continue
        for n in np.arange(-half, half + 1e-9, n_step):
            v = [_vehicle(scn, "car", "car", s_car, n)]
            if 0 <= s_truck <= scn.tunnel.length_m:
                v.append(_vehicle(scn, "truck", truck, s_truck, n))
            st = np.zeros(len(v), VEHICLE_STATE_DTYPE)
            for i, r in enumerate(v):
                st[i] = r
            fr = radar.frame(st, 0.0)
            orders = set(fr.points["order"][fr.points["vehicle_id"] == "car"].tolist())
            cls = DIRECT if 1 in orders else GHOST3 if 3 in orders else GHOST2 if 2 in orders else NONE
            rows.append({"ds": ds, "n": n, "cls": cls, "visible_fraction": fr.visible_fraction[0],
                         "occluded": bool(fr.occluded[0]),
                         "orders": ",".join(str(o) for o in sorted(orders))})
    return pd.DataFrame(rows)


def shares(df: pd.DataFrame) -> dict:
    """Mosaic Table 2 for the tunnel: of the occluded cells, the share seen by direct
    paths only, with order 3 added, and with order 2 added."""
    occ = df[df["occluded"]]
    if len(occ) == 0:
        return {"occluded_cells": 0, "direct": float("nan"), "direct+3": float("nan"),
                "direct+3+2": float("nan")}
    d = (occ["cls"] == DIRECT).mean()
    d3 = (occ["cls"] >= GHOST3).mean()
    d32 = (occ["cls"] >= GHOST2).mean()
    return {"occluded_cells": int(len(occ)), "cells": int(len(df)), "direct": float(d),
            "direct+3": float(d3), "direct+3+2": float(d32)}


def compare_poses(scn: Scenario, poses: list[str], out_dir: str | Path, truck_gap_m: float = 10.0,
                  height_m: float = 5.1) -> pd.DataFrame:
    """Maps for several placements side by side (coverage.png) and their shares
    (coverage.csv, coverage.md)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    maps, table = {}, []
    for p in poses:
        s = replace(scn, radar_pose=placement_pose(scn.tunnel, p, height_m), placement=p)
        maps[p] = coverage_map(s, truck_gap_m)
        table.append({"pose": p, **shares(maps[p])})
    fig = Figure(figsize=(10, 2.2 * len(poses)))
    axes = fig.subplots(len(poses), 1, squeeze=False)
    cmap = ListedColormap(["#222222", "#e69138", "#3d85c6", "#93c47d"])
    for ax, (p, m) in zip(axes[:, 0], maps.items()):
        grid = m.pivot(index="n", columns="ds", values="cls")
        ax.imshow(grid.to_numpy(), origin="lower", aspect="auto", cmap=cmap, vmin=0, vmax=3,
                  extent=[grid.columns.min(), grid.columns.max(), grid.index.min(), grid.index.max()])
        occ = m.pivot(index="n", columns="ds", values="occluded").to_numpy().astype(float)
        ax.contour(grid.columns, grid.index, occ, levels=[0.5], colors="white", linewidths=0.8)
        ax.set_title(f"{scn.tunnel.name}, radar at {p}: car behind a truck {truck_gap_m:.0f} m "
                     f"ahead (white: occluded)", fontsize=9)
        ax.set_ylabel("lateral n (m)")
    axes[-1, 0].set_xlabel("distance from the radar along the road (m)")
    handles = [Rectangle((0, 0), 1, 1, color=cmap(i)) for i in range(4)]
    fig.legend(handles, [LABELS[i] for i in range(4)], loc="upper right", fontsize=7, ncol=4)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(out / "coverage.png", dpi=90)
    t = pd.DataFrame(table)
    t.to_csv(out / "coverage.csv", index=False)
    (out / "coverage.md").write_text(t.to_markdown(index=False, floatfmt=".3f") + "\n")
    return t
