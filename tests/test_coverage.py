"""Coverage maps: the radar model decides which cells a car behind a truck is seen in."""

from __future__ import annotations

from dataclasses import replace

from helpers import states, vehicle
from radar_model import Radar
from sumo_networks.vtypes import vehicle_class
from twin.coverage import DIRECT, GHOST2, GHOST3, NONE, compare_poses, coverage_map, shares
from twin.scenario import load


def test_coverage_map_classes_and_shares(tmp_path):
    scn = load("scenarios/cars-straight-entrance.toml")
    m = coverage_map(scn, truck_gap_m=10.0, ds_step=25.0, n_step=1.0)
    # each cell's class is the best path order that reached the car: recomputed here
    # from the orders column, and for one cell of each class from a radar frame
    best = m["orders"].map(lambda o: DIRECT if "1" in o.split(",") else GHOST3
                           if "3" in o.split(",") else GHOST2 if "2" in o.split(",") else NONE)
    assert (m["cls"] == best).all()
    assert {NONE, GHOST3, DIRECT} <= set(m["cls"])
    radar = Radar(scn.tunnel, replace(scn.radar_spec, ideal=True), scn.radar_pose)
    car_len, t_len = vehicle_class("car").length_m, vehicle_class("box_truck").length_m
    for cls in (NONE, GHOST3, DIRECT):
        row = m[m["cls"] == cls].iloc[0]
        s_car = radar.station + row["ds"]          # the entrance radar looks along +s
        s_truck = s_car - (car_len / 2 + 10.0 + t_len / 2)
        fr = radar.frame(states(vehicle("car", "car", scn.tunnel, s_car, row["n"]),
                                vehicle("truck", "box_truck", scn.tunnel, s_truck, row["n"])), 0.0)
        got = set(fr.points["order"][fr.points["vehicle_id"] == "car"].tolist())
        assert got == {int(o) for o in row["orders"].split(",") if o}, (cls, row.to_dict())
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
