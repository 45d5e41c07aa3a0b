"""Writes the scenario library: the paper's four controlled scenarios x {straight,
curved} x {entrance, exit}, the close-occlusion variants and the public-tunnel
sequence. Run from the repository root: python scenarios/_generate.py. The
[expect] bounds are kept from _expect.toml (set from measured results)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import tomli_w

HERE = Path(__file__).parent
ALL = ["raw", "ghost_removal", "least_distance", "least_path_loss", "curve_model", "mmtunnel",
       "mmtunnel_plus"]


def veh(vclass, lane=0, speed=13.9, **kw):
    return {"vclass": vclass, "lane": lane, "speed_mps": speed, **kw}


def controlled(kind: str, placement: str, gap_m: float = 70.0):
    entrance = placement == "entrance"
    if kind == "cars":       # one car per lane, 4 s apart, 60 km/h
        return 40.0, [veh("car", 0, 16.7), veh("car", 1, 16.7, depart_s=4.0)]
    if kind == "trucks":     # box truck, tractor-trailer, flatbed, 50 km/h
        return 45.0, [veh("box_truck", 0, 13.9), veh("tractor_trailer", 1, 13.9, depart_s=5.0),
                      veh("flatbed", 0, 13.9, depart_s=10.0)]
    if kind == "congestion":  # two cars 1.5 m apart at 8 km/h, already inside the tunnel
        head = 60.0 if entrance else 300.0
        return 60.0, [veh("car", 0, 2.22, depart_station_m=head),
                      veh("car", 0, 2.22, leader=0, gap_m=1.5)]
    if kind == "occlusion":   # a car beyond a box truck in the same lane, as seen from the radar
        if entrance:         # traffic moves away: the car leads
            return 40.0, [veh("car"), veh("box_truck", leader=0, gap_m=gap_m)]
        return 45.0, [veh("box_truck"), veh("car", leader=0, gap_m=gap_m)]
    raise ValueError(kind)


def scenario(name, tunnel, placement, duration, vehicles, description, seed=1, flows=(),
             events=(), radar=None):
    d = {"name": name, "description": description, "seed": seed, "duration_s": duration,
         "tunnel": {"preset": tunnel},
         "radar": radar or {"placement": placement, "height_m": 5.1},
         "traffic": {}, "detector": {"methods": ALL}}
    if vehicles:
        d["traffic"]["vehicle"] = vehicles
    if flows:
        d["traffic"]["flow"] = list(flows)
    if events:
        d["traffic"]["event"] = list(events)
    return d


DESCR = {
    "cars": "Cars: two cars, one per lane, 60 km/h (mmTunnel 3.1).",
    "trucks": "Trucks: a box truck, a tractor-trailer and a flatbed, 50 km/h (mmTunnel 3.1).",
    "congestion": "Congestion: two cars 1.5 m apart at 8 km/h (mmTunnel 3.1).",
    "occlusion": "Occlusion: a car 70 m beyond a 12 m x 4 m box truck in the same lane: hidden "
                 "from direct view, reachable over the truck via the roof.",
    "occlusion-close": "Occlusion, close: the car 5 m beyond the truck, inside the part of the "
                       "shadow no specular path reaches.",
}


def library():
    out = {}
    for tunnel in ("straight", "curved"):
        for placement in ("entrance", "exit"):
            for kind in ("cars", "trucks", "congestion", "occlusion"):
                dur, veh_ = controlled(kind, placement)
                name = f"{kind}-{tunnel}-{placement}"
                out[name] = scenario(name, tunnel, placement, dur, veh_, DESCR[kind])
    for placement in ("entrance", "exit"):
        dur, veh_ = controlled("occlusion", placement, gap_m=5.0)
        name = f"occlusion-close-straight-{placement}"
        out[name] = scenario(name, "straight", placement, dur, veh_, DESCR["occlusion-close"])
    mix = {"car": 448.0, "flatbed": 59.0, "box_truck": 82.0}
    flows = [{"vclass": c, "per_hour": r * 2.5} for c, r in mix.items()]
    events = [{"kind": "speed_limit", "edge": "departure", "speed_mps": 5.0, "begin_s": 30.0},
              {"kind": "lane_closure", "edge": "departure", "lane": 1, "begin_s": 30.0}]
    out["public-dense"] = scenario(
        "public-dense", "public", "wall", 120.0, [],
        "The public tunnel: wall-mounted radar, the paper's class mix (448 cars, 59 flatbeds, "
        "82 box trucks an hour) at 2.5x, a lane drop and 5 m/s limit after the exit from "
        "30 s: a queue backs up through the sensed stretch (up to 12+ vehicles in range).",
        seed=3, flows=flows, events=events, radar={"placement": "wall", "height_m": 5.1})
    return out


def main():
    expect_file = HERE / "_expect.toml"
    expect = tomllib.loads(expect_file.read_text()) if expect_file.exists() else {}
    for name, d in library().items():
        if name in expect:
            d["expect"] = expect[name]
        (HERE / f"{name}.toml").write_text(tomli_w.dumps(d))
    print(f"wrote {len(library())} scenarios")


if __name__ == "__main__":
    main()
