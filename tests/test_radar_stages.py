"""The radar's two stages on their own: the path functions (direct, order 3, order 2)
against independent calculations, and measurement as a function of Paths."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import helpers

from radar_model import Radar, RadarSpec, placement_pose
from radar_model import radar as rm
from radar_model.scene import scattering_centres
from sumo_networks import preset

STRAIGHT, CURVED = preset("straight"), preset("curved")
IDEAL = RadarSpec(ideal=True, **helpers.PRE14)


def states(spec, rows):
    """Vehicle states of (id, class, s, n) rows, heading along +s at 15 m/s."""
    return helpers.states(*(helpers.vehicle(vid, vclass, spec, s, n)
                            for vid, vclass, s, n in rows))


CARS = [("a", "car", 100.0, -2.0), ("b", "box_truck", 140.0, 2.0), ("c", "car", 220.0, -2.0)]


@pytest.mark.parametrize("tunnel", [STRAIGHT, CURVED], ids=["straight", "curved"])
def test_direct_paths_known_values(tunnel):
    radar = Radar(tunnel, IDEAL, placement_pose(tunnel, "entrance"))
    veh = states(tunnel, CARS)
    sc, _ = radar.propagate(veh)
    d = rm.direct_paths(sc, IDEAL)
    # independent: positions, rcs, velocity and face from the scene, the radar equation
    # by hand (SNR_ref + 10 log sigma/sigma_ref + 10 log cos^2 psi - 40 log r/R_ref; the
    # aspect factor is cos psi per leg)
    P, owner, rcs, vel, face = scattering_centres(veh, radar.xyz)
    ray = P - radar.xyz
    r = np.sqrt((ray ** 2).sum(axis=1))
    cos = np.clip((face * -ray).sum(axis=1) / r, 0.0, None)
    k = d.sc
    assert len(k) > 10 and (np.diff(k) > 0).all()
    np.testing.assert_allclose(d.range, r[k], rtol=1e-12)
    np.testing.assert_allclose(d.v_d, (ray[k] * vel[k]).sum(axis=1) / r[k], rtol=1e-12)
    expected = (IDEAL.snr_ref_db + 10 * np.log10(rcs[k] / IDEAL.rcs_ref_m2)
                + 20 * np.log10(np.maximum(cos[k], 1e-15)) - 40 * np.log10(r[k] / 100.0))
    np.testing.assert_allclose(d.snr_db, expected, rtol=0, atol=1e-9)
    az = np.arctan2(ray[k, 1], ray[k, 0]) - radar.pose.yaw
    np.testing.assert_allclose(d.azimuth, az, rtol=0, atol=1e-12)
    assert (d.order == 1).all() and (d.type == 0).all() and (d.facet == -1).all()
    assert np.isnan(d.q).all()
    # exactly the centres with a clear line of sight
    assert set(k.tolist()) == set(np.flatnonzero(~sc.blocked).tolist())


@pytest.mark.parametrize("tunnel", [STRAIGHT, CURVED], ids=["straight", "curved"])
def test_multipath_paths_follow_the_image(tunnel):
    radar = Radar(tunnel, IDEAL, placement_pose(tunnel, "entrance"))
    sc, bn = radar.propagate(states(tunnel, CARS))
    o3 = rm.order3_paths(sc, bn, IDEAL)
    o2 = rm.order2_paths(sc, bn, IDEAL)
    assert len(o3) > 0 and len(o2) > 0
    # order 3: the image P' = R + |P'-R| u' lies as far from Q as P does (unfolding)
    q = o3.q
    P = sc.xyz[o3.sc]
    np.testing.assert_allclose(o3.range, np.linalg.norm(q - radar.xyz, axis=1)
                               + np.linalg.norm(P - q, axis=1), rtol=1e-9)
    assert (o3.order == 3).all() and (o3.type == 2).all()
    # order 2: half type 1, half type 2, the same paths; range and Doppler the means of
    # the direct and the image path, azimuth from P (type 1) and from Q (type 2)
    n = len(o2) // 2
    assert len(o2) == 2 * n and (o2.type[:n] == 1).all() and (o2.type[n:] == 2).all()
    np.testing.assert_array_equal(o2.sc[:n], o2.sc[n:])
    lq = np.linalg.norm(o2.q[:n] - radar.xyz, axis=1)
    lp = np.linalg.norm(sc.xyz[o2.sc[:n]] - o2.q[:n], axis=1)
    np.testing.assert_allclose(o2.range[:n], 0.5 * (sc.range[o2.sc[:n]] + lq + lp), rtol=1e-9)
    np.testing.assert_allclose(o2.azimuth[:n], sc.azimuth[o2.sc[:n]], rtol=0, atol=0)
    dq = o2.q[n:, :2] - radar.xyz[:2]
    np.testing.assert_allclose(o2.azimuth[n:], np.arctan2(dq[:, 1], dq[:, 0]) - radar.pose.yaw,
                               rtol=0, atol=1e-9)
    # order 2 needs the direct leg too: no order-2 path from a blocked centre
    assert not sc.blocked[o2.sc].any()
    # specular SNR, by hand from the face's cosines towards R and Q (cos psi per leg):
    # order 2 - order 3 = 10 log(cos_R / cos_Q) + 20 log(|P'-R| / |P-R|) + one bounce loss
    snr3 = {(s, f): v for s, f, v in zip(o3.sc, o3.facet, o3.snr_db)}
    s2, f2 = o2.sc[:n], o2.facet[:n]
    P2, Q2 = sc.xyz[s2], o2.q[:n]
    face = sc.face[s2]
    cos_r = (face * (radar.xyz - P2)).sum(axis=1) / np.linalg.norm(radar.xyz - P2, axis=1)
    cos_q = (face * (Q2 - P2)).sum(axis=1) / np.linalg.norm(Q2 - P2, axis=1)
    seen = (cos_r > 0.05) & (cos_q > 0.05)
    assert seen.sum() >= 5
    expected = (10 * np.log10(cos_r / cos_q) + 20 * np.log10((lq + lp) / sc.range[s2])
                + radar.facets.loss_db[f2])
    got = o2.snr_db[:n] - np.array([snr3[(a, b)] for a, b in zip(s2, f2)])
    np.testing.assert_allclose(got[seen], expected[seen], rtol=0, atol=1e-9)


def test_paths_are_direct_then_order3_then_order2():
    radar = Radar(STRAIGHT, IDEAL, placement_pose(STRAIGHT, "entrance"))
    sc, bn = radar.propagate(states(STRAIGHT, CARS))
    p = radar.paths(sc, bn)
    labels = list(zip(p.order.tolist(), p.type.tolist()))
    firsts = [labels.index(x) for x in ((1, 0), (3, 2), (2, 1), (2, 2))]
    assert firsts == sorted(firsts)
    only1 = Radar(STRAIGHT, replace(IDEAL, orders=(1,)), radar.pose)
    sc1, bn1 = only1.propagate(states(STRAIGHT, CARS))
    assert bn1 is None and set(only1.paths(sc1, bn1).order.tolist()) == {1}


def test_measure_is_a_function_of_paths_and_leaves_them_alone():
    spec = RadarSpec(measurement="points")  # noise, merging, clutter
    radar = Radar(STRAIGHT, spec, placement_pose(STRAIGHT, "entrance"), seed=5)
    veh = states(STRAIGHT, CARS)
    sc, bn = radar.propagate(veh)
    paths = radar.paths(sc, bn)
    copies = {k: v.copy() for k, v in vars(paths).items()}
    a = rm.measure(paths, sc, veh["id"], spec, radar.rng(0.3), radar.pose)
    for k, v in vars(paths).items():
        np.testing.assert_array_equal(v, copies[k])
    b = rm.measure(paths, sc, veh["id"], spec, radar.rng(0.3), radar.pose)
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() == radar.frame(veh, 0.3).points.tobytes()
    # published through the pose: x, y from range and azimuth
    np.testing.assert_allclose(a["x"], radar.pose.x + a["range"] * np.cos(radar.pose.yaw
                                                                           + a["azimuth"]),
                               rtol=0, atol=1e-9)


def test_merge_cells_sums_power_and_leaves_its_input_alone():
    spec = RadarSpec(measurement="points")
    pts = np.zeros(3, rm.POINT_DTYPE)
    pts["range"] = [100.2, 100.9, 150.0]              # first two share a 2 m range cell
    pts["azimuth"] = [0.001, 0.002, 0.0]
    pts["v_d"] = [-10.01, -10.02, -10.0]
    pts["snr_db"] = [20.0, 20.0, 15.0]
    before = pts.copy()
    out = rm.merge_cells(pts, spec)
    assert pts.tobytes() == before.tobytes()
    assert len(out) == 2
    assert out["snr_db"][0] == pytest.approx(20.0 + 10 * math.log10(2), abs=1e-12)
    assert out["range"][0] == pytest.approx(100.55, abs=1e-12)
    assert out["range"][1] == 150.0


@pytest.mark.parametrize("tunnel", [STRAIGHT, CURVED], ids=["straight", "curved"])
def test_every_path_knows_the_direction_it_leaves_in_and_comes_back_from(tunnel):
    # independent: the azimuths, in the radar's frame, of the scattering centre P and
    # of the specular point Q, from their positions alone
    radar = Radar(tunnel, IDEAL, placement_pose(tunnel, "entrance"))
    sc, bn = radar.propagate(states(tunnel, CARS))

    def az_of(xyz):
        ray = xyz - radar.xyz
        return np.arctan2(ray[:, 1], ray[:, 0]) - radar.pose.yaw

    d, o3, o2 = rm.direct_paths(sc, IDEAL), rm.order3_paths(sc, bn, IDEAL), \
        rm.order2_paths(sc, bn, IDEAL)
    for p in (d, o3):   # one direction, both ways
        np.testing.assert_array_equal(p.az_dep, p.azimuth)
        np.testing.assert_array_equal(p.az_arr, p.azimuth)
    n = len(o2) // 2
    to_p, to_q = az_of(sc.xyz[o2.sc[:n]]), az_of(o2.q[:n])
    # type 1 = radar -> Q -> P -> radar, type 2 = radar -> P -> Q -> radar
    np.testing.assert_allclose(o2.az_dep[:n], to_q, atol=1e-9)
    np.testing.assert_allclose(o2.az_arr[:n], to_p, atol=1e-9)
    np.testing.assert_allclose(o2.az_dep[n:], to_p, atol=1e-9)
    np.testing.assert_allclose(o2.az_arr[n:], to_q, atol=1e-9)
    assert np.abs(to_p - to_q).max() > 1e-3           # the two directions differ
    both = rm.Paths.concat([d, o2])
    assert len(both.az_dep) == len(d) + len(o2)
