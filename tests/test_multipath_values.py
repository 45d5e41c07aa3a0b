"""Known values of the multipath radar model: mirror images written out by hand,
road-surface bounces against the image method done here, the rough wall's lobe
loss, the measurement noise, clutter and point budget, and the radar's pose checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from radar_model import Radar, RadarPose, RadarSpec, build_facets, placement_pose
from radar_model.paths import mirror, mirror_vectors, specular_points
from sumo_networks import geometry, preset
from sumo_networks.simulation import VEHICLE_STATE_DTYPE
from sumo_networks.vtypes import vehicle_class
from helpers import PRE14

STRAIGHT, CURVED = preset("straight"), preset("curved")


def _vehicles(spec, rows):
    """Vehicle states from (id, class, s, n) rows, heading along the road, 15 m/s."""
    out = np.zeros(len(rows), VEHICLE_STATE_DTYPE)
    for i, (vid, vclass, s, n) in enumerate(rows):
        c = vehicle_class(vclass)
        x, y = geometry.road_to_tunnel(spec, s, n)
        _, _, h = geometry.centerline_at_s(spec, s)
        out[i] = (vid, vclass, float(x), float(y), float(h), 15.0, 0.0, c.length_m, c.width_m,
                  c.height_m, 0, s, n)
    return out


# -- images ------------------------------------------------------------------------


def test_mirror_and_mirror_vectors_by_hand():
    # plane z = 0.5: (1, 2, 3) -> (1, 2, -2); plane 0.6 x + 0.8 y = 1: distance
    # 0.6 + 1.6 - 1 = 1.2, image (1, 2, 3) - 2.4 (0.6, 0.8, 0)
    p = np.array([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    n = np.array([[0.0, 0.0, 1.0], [0.6, 0.8, 0.0]])
    np.testing.assert_allclose(mirror(p, n, np.array([0.5, 1.0])),
                               [[1.0, 2.0, -2.0], [-0.44, 0.08, 3.0]], rtol=0, atol=1e-12)
    # free vectors: the offset does not enter; v . n = 2.2 for the tilted plane
    np.testing.assert_allclose(mirror_vectors(p, n), [[1.0, 2.0, -3.0], [-1.64, -1.52, 3.0]],
                               rtol=0, atol=1e-12)
    # batched over leading axes, inputs untouched
    pb, nb = np.broadcast_to(p, (4, 2, 3)).copy(), np.broadcast_to(n, (4, 2, 3)).copy()
    out = mirror(pb, nb, np.full((4, 2), 0.5))
    assert out.shape == (4, 2, 3)
    np.testing.assert_allclose(out[:, 0], np.tile([1.0, 2.0, -2.0], (4, 1)), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(pb[0], p)


def test_specular_points_of_no_scatterer():
    fac = build_facets(CURVED)
    ip, f, img, q, steps = specular_points(np.array([0.0, 0.0, 5.1]), np.zeros((0, 3)), fac,
                                           np.zeros(0), 0.0)
    assert [a.shape for a in (ip, f, img, q, steps)] == [(0,), (0,), (0, 3), (0, 3), (0,)]
    assert [a.dtype.kind for a in (ip, f, steps)] == ["i", "i", "i"]


def _points(spec, n, seed):
    rng = np.random.default_rng(seed)
    s = rng.uniform(30.0, 420.0, n)
    lat = rng.uniform(-4.0, 4.0, n)
    z = rng.uniform(0.3, 3.5, n)
    x, y = geometry.road_to_tunnel(spec, s, lat)
    return np.column_stack([x, y, z]), s


@pytest.mark.parametrize("spec", [STRAIGHT, CURVED], ids=["straight", "curved"])
def test_specular_points_default_to_one_per_branch(spec):
    fac = build_facets(spec)
    pose = placement_pose(spec, "entrance")
    R = np.array([pose.x, pose.y, pose.z])
    P, s = _points(spec, 60, 7)
    one = specular_points(R, P, fac, s, 0.0)
    lobe = specular_points(R, P, fac, s, 0.0, lobe=True)
    assert (one[4] == 0).all() and (lobe[4] > 0).any()
    assert one[4].dtype.kind == "i" and lobe[4].dtype.kind == "i"
    best = lobe[4] == 0
    for a, b in zip(one, lobe):
        np.testing.assert_array_equal(a, b[best])
    # a lobe member is a neighbour sector of its branch's best facet, same scatterer
    key = {(i, fac.sector[f]) for i, f in zip(lobe[0][best], lobe[1][best])}
    for i, f, k in zip(lobe[0], lobe[1], lobe[4]):
        if k > 0:
            assert (i, fac.sector[f] - k) in key or (i, fac.sector[f] + k) in key


def _road_frame(spec, lobe=False):
    fac = build_facets(spec, road=True)
    pose = placement_pose(spec, "entrance")
    R = np.array([pose.x, pose.y, pose.z])
    P, s = _points(spec, 80, 11)
    out = specular_points(R, P, fac, s, 0.0, lobe=lobe)
    return fac, R, P, s, out


@pytest.mark.parametrize("spec", [STRAIGHT, CURVED], ids=["straight", "curved"])
@pytest.mark.parametrize("lobe", [False, True], ids=["branch", "lobe"])
def test_road_bounces_are_the_image_in_the_road_plane(spec, lobe):
    """The road z = 0: P' = (x, y, -z), Q = R + t (P' - R) with t = z_R / (z_R + z_P);
    at most one road bounce per scatterer, at that Q, and none where Q is off the road;
    with ``lobe`` (every valid facet) every scatterer whose Q is on the road has one."""
    fac, R, P, s, (ip, f, img, q, steps) = _road_frame(spec, lobe)
    road = fac.sector[f] < 0
    assert road.any() and (~road).any()
    img_want = P * np.array([1.0, 1.0, -1.0])
    t = R[2] / (R[2] + P[:, 2])
    q_want = R + t[:, None] * (img_want - R)
    np.testing.assert_allclose(img[road], img_want[ip[road]], rtol=0, atol=1e-9)
    np.testing.assert_allclose(q[road], q_want[ip[road]], rtol=0, atol=1e-9)
    assert len(set(ip[road].tolist())) == road.sum()            # one per scatterer
    # which scatterers: Q on the road, away from its edges by more than the chords'
    # sagitta (curved) and inside the tunnel's length
    s_q, n_q = geometry.tunnel_to_road(spec, q_want[:, 0], q_want[:, 1])
    half = spec.floor_half_width_m
    surely = (np.abs(n_q) < half - 0.05) & (s_q > 0.5) & (s_q < spec.length_m - 0.5)
    never = (np.abs(n_q) > half + 0.05) | (s_q < -0.5)
    have = np.zeros(len(P), bool)
    have[ip[road]] = True
    assert surely.any() and not have[never].any()
    if lobe:
        assert have[surely].all()
        # the walls' pairs are the same with and without road facets
        wall = specular_points(R, P, build_facets(spec), s, 0.0, lobe=True)
        np.testing.assert_array_equal(ip[~road], wall[0])
        np.testing.assert_allclose(q[~road], wall[3], rtol=0, atol=1e-9)


def test_a_road_bounce_is_its_own_branch():
    # on the curved preset 3 of the 80 scatterers lose their road bounce to the
    # wall's sector 0 (their road facet gets steps 1, 2 and 9)
    fac, R, P, s, (ip, f, img, q, steps) = _road_frame(CURVED, lobe=True)
    road = fac.sector[f] < 0
    assert (steps[road] == 0).all()
    one = specular_points(R, P, fac, s, 0.0)
    assert (fac.sector[one[1]] < 0).sum() == road.sum()


# -- the rough wall's lobe -----------------------------------------------------------


def test_rough_wall_lobe_loss_is_gaussian_in_the_facet_steps():
    """Lobe members lose roughness_loss_db + 10 log10(e) (dev / lobe)^2 / 2 per bounce,
    dev = steps * arc_span / n_sectors; the branch's best facet loses nothing extra.
    Two frames that differ only in roughness_loss_db (by 3 dB) or in the lobe width
    (0.05 vs 0.1 rad) differ by that per bounce: 2 bounces for order 3, 1 for order 2."""
    spec = STRAIGHT
    veh = _vehicles(spec, [("a", "car", 120.0, -2.0), ("b", "box_truck", 180.0, 2.0)])
    pose = placement_pose(spec, "entrance")

    def frame(**kw):
        rs = RadarSpec(ideal=True, pfa=1 - 1e-12, **kw)
        return Radar(spec, rs, pose).frame(veh, 0.0).points

    a = frame(roughness_lobe_rad=0.05, roughness_loss_db=10.0)
    b = frame(roughness_lobe_rad=0.05, roughness_loss_db=13.0)
    c = frame(roughness_lobe_rad=0.10, roughness_loss_db=10.0)
    smooth = frame()
    for other in (b, c):
        np.testing.assert_array_equal(other["facet"], a["facet"])
        np.testing.assert_array_equal(other["range"], a["range"])
    bounces = np.where(a["order"] == 3, 2, np.where(a["order"] == 2, 1, 0))
    d_loss = a["snr_db"] - b["snr_db"]
    lobe = np.abs(d_loss) > 1e-9
    assert lobe.sum() > 10 and (~lobe & (bounces > 0)).sum() > 10
    np.testing.assert_allclose(d_loss[lobe], 3.0 * bounces[lobe], rtol=0, atol=1e-9)
    assert (bounces[lobe] > 0).all()
    # the Gaussian term: (a - c) = bounces * 10 log10(e) / 2 * dev^2 (1/0.05^2 - 1/0.1^2)
    d_width = c["snr_db"] - a["snr_db"]
    np.testing.assert_array_equal(np.abs(d_width) > 1e-9, lobe)
    unit = spec.arc_span_rad / build_facets(spec).n_sectors
    per = 10 * math.log10(math.e) * 0.5 * unit ** 2 * (1 / 0.05 ** 2 - 1 / 0.1 ** 2)
    steps2 = d_width[lobe] / (bounces[lobe] * per)
    np.testing.assert_allclose(steps2, np.round(np.sqrt(steps2)) ** 2, rtol=0, atol=1e-6)
    assert (np.round(np.sqrt(steps2)) >= 1).all()
    # the best facets' points are the smooth wall's, with the same power
    best = ~lobe
    assert best.sum() == len(smooth)
    np.testing.assert_allclose(np.sort(a["snr_db"][best]), np.sort(smooth["snr_db"]),
                               rtol=0, atol=1e-9)


# -- measurement: noise, clutter, the point budget -----------------------------------


def test_measurement_noise_is_zero_mean_with_the_spec_spreads():
    # a lone car: the measured range/azimuth/Doppler of its direct points minus the
    # ideal radar's, over 150 frames (a merged cell's power-weighted mean adds a little
    # spread and bias: measured 0.91, 1.10, 0.93 sd and -0.23 sd bias in azimuth)
    spec = STRAIGHT
    pose = placement_pose(spec, "entrance")
    rs = RadarSpec(measurement="points", clutter_per_frame=0.0, pfa=1 - 1e-12, **PRE14)
    radar = Radar(spec, rs, pose, seed=3)
    ideal = Radar(spec, RadarSpec(ideal=True, pfa=1 - 1e-12, **PRE14), pose)
    err = {"range": [], "azimuth": [], "v_d": []}
    for k in range(150):
        veh = _vehicles(spec, [("a", "car", 150.0 + 0.1 * k, -2.0)])
        t = k / rs.frame_rate_hz
        got = radar.frame(veh, t).points
        want = ideal.frame(veh, t).points
        one = (want["order"] == 1)
        want = want[one]
        # the direct point of the strongest scattering centre, found by its truth
        g = got[(got["order"] == 1)]
        for p in g:
            m = ((want["sx"] == p["sx"]) & (want["sy"] == p["sy"]) & (want["sz"] == p["sz"]))
            if m.sum() == 1:
                w = want[m][0]
                err["range"].append(p["range"] - w["range"])
                err["azimuth"].append(p["azimuth"] - w["azimuth"])
                err["v_d"].append(p["v_d"] - w["v_d"])
    for key, sd in (("range", rs.range_noise_m), ("azimuth", rs.azimuth_noise_rad),
                    ("v_d", rs.doppler_noise_mps)):
        e = np.asarray(err[key])
        assert len(e) > 100, key
        assert abs(e.mean()) < 0.4 * sd, key
        assert 0.75 * sd < e.std() < 1.3 * sd, key


def test_clutter_is_drawn_from_the_spec_ranges():
    spec = STRAIGHT
    rs = RadarSpec(measurement="points", clutter_per_frame=4.0)
    radar = Radar(spec, rs, placement_pose(spec, "entrance"), seed=5)
    veh = _vehicles(spec, [("a", "car", 200.0, -2.0)])
    pts = np.concatenate([radar.frame(veh, k / rs.frame_rate_hz).points for k in range(120)])
    cl = pts[pts["vehicle_id"] == ""]
    assert 380 < len(cl) < 580                                   # Poisson, mean 480
    assert (cl["order"] == 0).all() and (cl["facet"] == -1).all()
    for c in ("sx", "sy", "sz", "qx", "qy", "qz"):
        assert np.isnan(cl[c]).all()
    r = cl["range"]
    assert r.min() >= rs.min_range_m and r.max() <= rs.max_range_m
    mid = 0.5 * (rs.min_range_m + rs.max_range_m)
    assert abs(r.mean() - mid) < 0.1 * mid
    az = cl["azimuth"]
    assert np.abs(az).max() <= rs.azimuth_fov_rad / 2
    assert az.min() < -0.3 * rs.azimuth_fov_rad and az.max() > 0.3 * rs.azimuth_fov_rad
    assert abs(az.mean()) < 0.1 * rs.azimuth_fov_rad
    v = cl["v_d"]
    assert np.abs(v).min() >= rs.static_filter_mps and np.abs(v).max() <= 20.0
    assert 0.35 < (v > 0).mean() < 0.65
    assert abs(np.abs(v).mean() - 0.5 * (rs.static_filter_mps + 20.0)) < 1.5
    excess = cl["snr_db"] - rs.threshold_db
    assert excess.min() >= 0 and abs(excess.mean() - 2.0) < 0.3   # exponential, mean 2 dB


def test_point_budget_keeps_the_strongest():
    spec = STRAIGHT
    pose = placement_pose(spec, "entrance")
    veh = _vehicles(spec, [("a", "car", 120.0, -2.0), ("b", "box_truck", 180.0, 2.0)])
    full = Radar(spec, RadarSpec(ideal=True), pose).frame(veh, 0.0).points
    assert len(full) > 8
    some = Radar(spec, RadarSpec(ideal=True, max_points=5), pose).frame(veh, 0.0).points
    order = np.argsort(-full["snr_db"], kind="stable")[:5]
    same = Radar(spec, RadarSpec(ideal=True, max_points=len(full)), pose).frame(veh, 0.0).points
    for name in full.dtype.names:                     # field by field: NaN == NaN there
        np.testing.assert_array_equal(some[name], full[name][order])
        np.testing.assert_array_equal(same[name], full[name])


def test_visible_fraction_of_clear_and_hidden_vehicles():
    spec = STRAIGHT
    radar = Radar(spec, RadarSpec(ideal=True), placement_pose(spec, "entrance"))
    # a car alone in the lane at 90 m, then the same car right behind a box truck
    fr = radar.frame(_vehicles(spec, [("c", "car", 90.0, -2.0)]), 0.0)
    assert fr.visible_fraction.tolist() == [1.0] and fr.occluded.tolist() == [False]
    fr = radar.frame(_vehicles(spec, [("t", "box_truck", 60.0, -2.0),
                                      ("c", "car", 75.0, -2.0)]), 0.0)
    assert fr.vehicle_ids.tolist() == ["t", "c"]
    assert fr.visible_fraction[0] == 1.0 and fr.visible_fraction[1] == 0.0
    assert fr.occluded.tolist() == [False, True]
    assert fr.t == 0.0


# -- the pose ------------------------------------------------------------------------


def test_radar_direction_and_the_60_degree_yaw_rule_on_a_curve():
    from twin.rundir import Region, Road

    def direction(spec, pose):     # the look direction the twin scores by
        return Region.facing(Road.of_spec(spec), pose.x, pose.y, pose.yaw, (50, 350)).direction

    assert direction(STRAIGHT, placement_pose(STRAIGHT, "entrance")) == 1.0
    assert direction(STRAIGHT, placement_pose(STRAIGHT, "exit")) == -1.0
    # on the curved preset at s = 450 m the road heading is well away from 0: the
    # 60 deg rule is about the road there, not the x axis
    s = 450.0
    x, y = geometry.road_to_tunnel(CURVED, s, 0.0)
    _, _, h = geometry.centerline_at_s(CURVED, s)
    h = float(h)
    assert math.degrees(h) > 5.0
    for dyaw, ok in ((59.0, True), (-59.0, True), (61.0, False), (-61.0, False),
                     (180.0 - 59.0, True), (180.0 + 61.0, False)):
        pose = RadarPose(float(x), float(y), 5.1, h + math.radians(dyaw))
        if ok:
            Radar(CURVED, RadarSpec(), pose)
            assert direction(CURVED, pose) == (1.0 if abs(dyaw) < 90 else -1.0)
        else:
            with pytest.raises(ValueError, match="faces away from the road"):
                Radar(CURVED, RadarSpec(), pose)


def test_radar_station_limits_are_inclusive():
    spec = STRAIGHT
    for s in (-spec.approach_m, spec.length_m + spec.departure_m):
        x, y = geometry.road_to_tunnel(spec, s, 0.0)
        Radar(spec, RadarSpec(), RadarPose(float(x), float(y), 5.1, 0.0))
    x, y = geometry.road_to_tunnel(spec, -spec.approach_m - 1.0, 0.0)
    with pytest.raises(ValueError, match="outside the tunnel"):
        Radar(spec, RadarSpec(), RadarPose(float(x), float(y), 5.1, 0.0))
