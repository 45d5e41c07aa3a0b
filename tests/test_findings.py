"""The geometric findings the README reports, each from an independent computation.

The public tunnel's radar sits on the upper side wall. Most of its ghosts bounce
off the wall it is mounted on, 30-60 deg up the section; the detector's chord there
(sector 4 of 13, its normal 39 deg up) is close to a 45 deg mirror, which turns
height into lateral position: the ghost's top-view position depends little on
where the vehicle is across the road and much on how high its scatterer is, so
Eq. 5-13 (Eq. 10 divides by cos 2 beta) put it back metres off when the scatterer
is not at H_car.
"""

from __future__ import annotations

import math

import numpy as np

from detector import Algorithm, build_model
from radar_model import Radar, RadarSpec, placement_pose
from sumo_networks import geometry, preset
from helpers import states, vehicle     # vehicle states at road-frame (s, n)
from twin.bridge import detector_tunnel

PUBLIC = preset("public")


def _image_lateral(R, hc, th, sector, lateral, height):
    """Top-view lateral of the image of a point (lateral, height) across the chord of
    ``sector`` (1-based from the road edge), by reflecting the point across the line
    through the chord's two vertices (written here, not the detector's Eq. 5-10)."""
    psi = np.array([sector - 1, sector]) * th - math.asin(hc / R)
    a = np.array([R * math.cos(psi[0]), hc + R * math.sin(psi[0])])
    b = np.array([R * math.cos(psi[1]), hc + R * math.sin(psi[1])])
    t = (b - a) / np.linalg.norm(b - a)
    n = np.array([-t[1], t[0]])
    p = np.array([lateral, height])
    return float((p - 2 * np.dot(p - a, n) * n)[0])


def test_the_chord_near_45_degrees_hides_the_lateral_position():
    model = build_model(detector_tunnel(PUBLIC), Algorithm())
    R, hc, th = PUBLIC.radius_m, PUBLIC.center_height_m, model.theta
    assert model.n_sectors == 13           # Eq. 4 with R 5.6 m and the 2 m budget
    lateral, height = {}, {}
    for sector in range(1, 7):
        # the ghost's shift when the vehicle moves 1 m across the road, or 1 m up
        g = _image_lateral(R, hc, th, sector, 3.0, 1.5) - _image_lateral(R, hc, th, sector, 2.0, 1.5)
        h = _image_lateral(R, hc, th, sector, 2.0, 2.5) - _image_lateral(R, hc, th, sector, 2.0, 1.5)
        lateral[sector] = 1.0 / abs(g)     # m of correction error per m of ghost error
        height[sector] = abs(h / g)        # m of correction error per m of height error
    # the radar's mount elevation lies in the worst-conditioned sector
    pose = placement_pose(PUBLIC, "wall")
    mount = math.asin((pose.z - hc) / R)
    mount_sector = int((mount + math.asin(hc / R)) // th) + 1
    assert mount_sector == 4 == max(height, key=height.get)
    # a scatterer 0.6 m below H_car (a car's 0.9 m) lands > 2.5 m beside its place
    assert height[4] * 0.6 > 2.5 and lateral[4] > 4
    assert all(height[s] < 1.0 and lateral[s] < 1.5 for s in (1, 2, 3, 6))   # benign


def test_the_wall_radar_sees_most_ghosts_through_its_own_wall():
    pose = placement_pose(PUBLIC, "wall")
    radar = Radar(PUBLIC, RadarSpec(ideal=True), pose)
    v = states(*(vehicle(f"v{i}", vclass, PUBLIC, s, n) for i, (vclass, s, n) in enumerate(
        [("car", 120.0, 2.2), ("car", 200.0, -2.2), ("box_truck", 160.0, -2.2),
         ("car", 260.0, 2.2)])))
    pts = radar.frame(v, 0.0).points
    ghosts = pts[(pts["type"] == 2) & np.isfinite(pts["qz"])]
    assert len(ghosts) >= 10
    elev = np.degrees(np.arcsin((ghosts["qz"] - PUBLIC.center_height_m) / PUBLIC.radius_m))
    # bounces on the radar's side of the section
    _, n_q = geometry.tunnel_to_road(PUBLIC, ghosts["qx"], ghosts["qy"])
    own_wall = (elev >= 30) & (elev <= 60) & (np.asarray(n_q) > 0)
    assert own_wall.mean() > 0.5
