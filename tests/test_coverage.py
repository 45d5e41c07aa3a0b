"""Coverage maps: the radar model decides which cells a car behind a truck is seen in."""

from __future__ import annotations

from radar_model import Radar
from sumo_networks import geometry
from sumo_networks.vtypes import vehicle_class
from twin.coverage import DIRECT, GHOST3, NONE, compare_poses, coverage_map, shares
from twin.scenario import load


def test_coverage_map_classes_and_shares(tmp_path):
    scn = load("scenarios/cars-straight-entrance.toml")
    m = coverage_map(scn, truck_gap_m=10.0, ds_step=25.0, n_step=1.0)
    assert {NONE, GHOST3, DIRECT} <= set(m["cls"])
    # an independent top view of the nearest, farthest-off-axis cell (ds 50 m, n -3 m):
    # the car's inner side-face centre nearest the radar (0.4 L towards it, W/2 + 2 cm
    # towards the axis) is seen past the inner edge of the truck ahead of it
    radar = Radar(scn.tunnel, scn.radar_spec, scn.radar_pose)
    _, n_r = geometry.tunnel_to_road(scn.tunnel, radar.xyz[0], radar.xyz[1])
    car, truck = vehicle_class("car"), vehicle_class("box_truck")
    n_c, ds_c = -3.0 + car.width_m / 2 + 0.02, 50.0 - 0.4 * car.length_m
    ds_t = 50.0 - (car.length_m / 2 + 10.0 + truck.length_m / 2)     # the truck's centre
    for ds in (ds_t - truck.length_m / 2, ds_t + truck.length_m / 2):   # its two ends
        n_ray = float(n_r) + (n_c - float(n_r)) * ds / ds_c
        assert n_ray - (-3.0 + truck.width_m / 2) > 0.05                # passes beside it
    assert m[(m["ds"] == 50.0) & (m["n"] == -3.0)]["cls"].item() == DIRECT
    # right behind a truck on the radar's axis the car is never seen directly
    centre = m[(m["n"].abs() < 0.6) & (m["ds"] >= 100)]
    assert (centre["cls"] != DIRECT).all() and centre["occluded"].all()
    sh = shares(m)
    assert 0 <= sh["direct"] <= sh["direct+3"] <= sh["direct+3+2"] <= 1
    # with no truck gap the whole map... a huge gap puts the truck behind the radar:
    far = coverage_map(scn, truck_gap_m=400.0, ds_step=50.0, n_step=2.0)
    assert (far["cls"] == DIRECT).all() and not far["occluded"].any()
    t = compare_poses(scn, ["entrance", "wall"], tmp_path, truck_gap_m=10.0)
    assert list(t["pose"]) == ["entrance", "wall"]
    assert t.loc[1, "direct+3"] > t.loc[0, "direct+3"]       # the wall mount sees more
    assert (tmp_path / "coverage.png").stat().st_size > 10_000
