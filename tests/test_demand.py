"""Demand: route files, Poisson flows, validation (no SUMO run needed)."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from sumo_networks import (Demand, Flow, Incident, LaneClosure, ScriptedVehicle, SpeedLimit,
                           StopAndGo, congestion, occlusion, preset, public_flows)
from sumo_networks.demand import PUBLIC_MIX_PER_HOUR, scripted_depart_stations


def _departs(xml: str) -> list[float]:
    return [float(m) for m in re.findall(r'<vehicle [^>]*depart="([0-9.]+)"', xml)]


def test_routes_are_sorted_and_deterministic():
    spec = preset("public")
    d = Demand(vehicles=occlusion("entrance"), flows=public_flows(2.0),
               events=(Incident(lane=0, s_m=300.0, begin_s=30.0, duration_s=60.0),))
    a = d.routes_xml(spec, 600.0, seed=7)
    assert a == d.routes_xml(spec, 600.0, seed=7)
    assert a != d.routes_xml(spec, 600.0, seed=8)
    departs = _departs(a)
    assert departs == sorted(departs)
    assert 'id="incident0"' in a and 'duration="60.0"' in a


def test_poisson_flow_rate_and_mix():
    d = Demand(flows=public_flows(1.0))
    ins = d.insertions(3600.0, seed=3)
    for vclass, rate in PUBLIC_MIX_PER_HOUR.items():
        count = sum(1 for _, _, c in ins if c == vclass)
        assert abs(count - rate) <= 4 * math.sqrt(rate), (vclass, count)


def test_time_varying_profile_switches_a_flow_off():
    f = Flow("car", 3600.0, profile=((0.0, 1.0), (99.9, 1.0), (100.0, 0.0)))
    times = np.array([t for t, _, _ in Demand(flows=(f,)).insertions(200.0, seed=1)])
    assert (times <= 100.0).all() and len(times) > 60


def test_follower_starts_gap_behind_its_leader():
    spec = preset("straight")
    v = congestion(gap_m=1.5)
    pos = scripted_depart_stations(v, spec)
    assert pos[0] == -10.0
    assert pos[0] - 4.5 - 1.5 == pytest.approx(pos[1])
    inside = scripted_depart_stations((ScriptedVehicle("car", depart_station_m=150.0),), spec)
    assert inside == [150.0]


@pytest.mark.parametrize("demand, match", [
    (Demand(vehicles=(ScriptedVehicle("car", lane=2),)), r"traffic\.vehicle\[0\].*lane must be an integer in \[0, 1\]"),
    (Demand(vehicles=(ScriptedVehicle("lorry"),)), r"vclass must be one of.*got 'lorry'"),
    (Demand(vehicles=(ScriptedVehicle("car", leader=0, gap_m=2.0),)), r"leader must index an earlier vehicle"),
    (Demand(vehicles=(ScriptedVehicle("car", gap_m=2.0),)), r"gap_m needs a leader"),
    (Demand(vehicles=(ScriptedVehicle("car", speed_mps=-1.0),)), r"speed_mps must be in"),
    (Demand(vehicles=(ScriptedVehicle("car", depart_s=-1.0),)), r"depart_s must be"),
    (Demand(vehicles=(ScriptedVehicle("car", depart_pos_m=500.0),)), r"depart_pos_m is a position on the approach road"),
    (Demand(vehicles=(ScriptedVehicle("car", depart_station_m=2.0),)), r"allowed: stations"),
    (Demand(flows=(Flow("car", -5.0),)), r"traffic\.flow\[0\].*per_hour must be in"),
    (Demand(events=(SpeedLimit("exit_road", 5.0),)), r"edge must be one of.*'exit_road'"),
    (Demand(events=(LaneClosure("departure", 3),)), r"lane must be an integer in \[0, 1\]"),
    (Demand(events=(StopAndGo("departure", 10.0, 5.0, 30.0),)), r"low_mps < high_mps"),
    (Demand(events=(Incident(0, 900.0, 10.0, 10.0),)), r"s_m must be inside the tunnel"),
])
def test_invalid_demand_names_the_entry_and_field(demand, match):
    with pytest.raises(ValueError, match=match):
        demand.validate(preset("straight"))
