"""SUMO networks built with the real netconvert from a TunnelSpec."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import sumolib

from sumo_networks import NetconvertError, build_network, geometry, network, preset

from conftest import TOL_LANE_M


def _densified_lane_points(lane, per_segment: int = 20) -> np.ndarray:
    shape = np.array(lane.getShape())
    f = np.linspace(0.0, 1.0, per_segment + 1)[:-1, None]
    pts = [a + (b - a) * f for a, b in zip(shape[:-1], shape[1:])]
    return np.vstack(pts + [shape[-1:]])


@pytest.mark.parametrize("name", ["straight", "curved", "public"])
def test_sumo_lane_centres_match_the_spec(networks, name):
    spec = preset(name)
    net = sumolib.net.readNet(str(networks[name].net_file))
    offsets = geometry.lane_offsets(spec)
    covered = 0.0
    for edge_id in network.EDGES:
        edge = net.getEdge(edge_id)
        assert len(edge.getLanes()) == spec.lanes
        for lane in edge.getLanes():
            p = _densified_lane_points(lane)
            s, n = geometry.tunnel_to_road(spec, p[:, 0], p[:, 1])
            err = np.abs(n - offsets[lane.getIndex()])
            assert err.max() <= TOL_LANE_M, (edge_id, lane.getIndex(), err.max())
            if edge_id == "tunnel":
                covered = max(covered, s.max() - s.min())
    # the tunnel edge's lanes cover the tunnel from portal to portal
    assert covered >= spec.length_m - 1.0


def test_network_is_in_the_tunnel_frame(networks):
    root = ET.parse(networks["curved"].net_file).getroot()
    assert root.find("location").get("netOffset") == "0.000,0.000"
    net = sumolib.net.readNet(str(networks["curved"].net_file))
    entrance = net.getNode("entrance").getCoord()
    assert entrance == pytest.approx((0.0, 0.0), abs=1e-3)
    spec = preset("curved")
    x, y, _ = geometry.centerline_at_s(spec, spec.length_m)
    assert net.getNode("exit").getCoord() == pytest.approx((float(x), float(y)), abs=1e-3)


def test_cache_reuses_the_built_network(networks, tmp_path):
    first = build_network(preset("straight"), cache_dir=tmp_path)
    mtime = os.stat(first.net_file).st_mtime_ns
    again = build_network(preset("straight"), cache_dir=tmp_path)
    assert again.net_file == first.net_file
    assert os.stat(again.net_file).st_mtime_ns == mtime
    other = build_network(preset("curved"), cache_dir=tmp_path)
    assert other.net_file != first.net_file


def test_netconvert_failure_carries_stderr(tmp_path):
    with pytest.raises(NetconvertError, match=r"(?s)netconvert exited.*stderr.*Error") as err:
        network.run_netconvert(["--node-files", "missing.nod.xml"], cwd=tmp_path)
    assert "missing.nod.xml" in err.value.stderr


def test_failed_build_leaves_nothing_in_the_cache(tmp_path, monkeypatch):
    monkeypatch.setattr(network, "edges_xml", lambda spec: "<edges><edge id='x' from='nowhere'/></edges>")
    with pytest.raises(NetconvertError):
        build_network(preset("straight"), cache_dir=tmp_path)
    assert list(tmp_path.iterdir()) == []
