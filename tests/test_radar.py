"""The radar model: image method, known ghosts, occlusion, Doppler, SNR, measurement."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from radar_model import Radar, RadarPose, RadarSpec, build_facets, placement_pose
from radar_model import paths
from radar_model.export import export_frame
from radar_model.scene import scattering_centres
from radar_model.surface import sector_angle_for_error
from sumo_networks import geometry, preset
from sumo_networks.simulation import VEHICLE_STATE_DTYPE

from helpers import PRE14, states, traffic, vehicle

STRAIGHT, CURVED = preset("straight"), preset("curved")
IDEAL = RadarSpec(ideal=True, **PRE14)


@pytest.fixture(scope="module")
def entrance_radar():
    return Radar(STRAIGHT, IDEAL, placement_pose(STRAIGHT, "entrance"))


# -- surface ----------------------------------------------------------------------


def test_sector_angle_meets_the_error_bound_of_eq4():
    theta = sector_angle_for_error(5.5, 0.25)
    e_c = 2 * 5.5 * (math.sin(theta / 2) + math.sin(theta / 2) ** 2)
    assert e_c == pytest.approx(0.25, rel=1e-12)
    facets = build_facets(STRAIGHT)
    assert STRAIGHT.arc_span_rad / facets.n_sectors <= theta + 1e-12
    # the paper's own radar figures: 2 m -> theta < 18.08 deg
    assert math.degrees(sector_angle_for_error(5.5, 2.0)) == pytest.approx(18.08, abs=0.01)


@pytest.mark.parametrize("spec", [STRAIGHT, CURVED], ids=["straight", "curved"])
def test_facets_lie_on_the_circle_and_face_inwards(spec):
    facets = build_facets(spec)
    corners = facets.corners()
    s, n = geometry.tunnel_to_road(spec, corners[..., 0], corners[..., 1])
    r = np.hypot(n, corners[..., 2] - spec.center_height_m)
    np.testing.assert_allclose(r, spec.radius_m, atol=0.01)  # chord ends on the arc
    # every facet normal points towards the axis of the tunnel
    centre = np.stack([*geometry.road_to_tunnel(spec, s.mean(axis=1), 0.0),
                       np.full(len(s), spec.center_height_m)], axis=1)
    mid = corners.mean(axis=1)
    assert (np.einsum("ij,ij->i", facets.normal, centre - mid) > 0).all()
    mesh = facets.to_trimesh()
    assert len(mesh.faces) == 2 * facets.count
    # inscribed polygon: area = N chords x length, a little less than the arc's
    arc_area = spec.radius_m * spec.arc_span_rad * spec.length_m
    assert 0.995 * arc_area < mesh.area < arc_area


# -- image method -------------------------------------------------------------------

vec = st.floats(-10, 10)


@settings(max_examples=200, deadline=None)
@given(px=vec, py=vec, pz=vec, nx=vec, ny=vec, nz=vec, d=vec)
def test_reflecting_twice_is_the_identity(px, py, pz, nx, ny, nz, d):
    normal = np.array([nx, ny, nz])
    if np.linalg.norm(normal) < 1e-3:
        return
    normal = normal / np.linalg.norm(normal)
    p = np.array([[px, py, pz]])
    back = paths.mirror(paths.mirror(p, normal, d), normal, d)
    np.testing.assert_allclose(back, p, atol=1e-9)


@pytest.mark.parametrize("spec", [STRAIGHT, CURVED], ids=["straight", "curved"])
def test_specular_points_obey_the_law_of_reflection(spec):
    radar = Radar(spec, IDEAL, placement_pose(spec, "entrance"))
    P, *_ = scattering_centres(traffic(spec), radar.xyz)
    s_p, _ = geometry.tunnel_to_road(spec, P[:, 0], P[:, 1])
    ip, f, img, q, _ = paths.specular_points(radar.xyz, P, radar.facets, s_p, radar.station)
    assert len(ip) > 50
    fac, R, p = radar.facets, radar.xyz, P[ip]
    n = fac.normal[f]
    # on the facet's plane and inside its rectangle
    np.testing.assert_allclose(np.einsum("ij,ij->i", q, n), fac.offset[f], atol=1e-9)
    rel = q - fac.origin[f]
    u = np.einsum("ij,ij->i", rel, fac.along[f])
    w = np.einsum("ij,ij->i", rel, fac.across[f])
    assert (u >= -1e-9).all() and (u <= fac.length[f] + 1e-9).all()
    assert (w >= -1e-9).all() and (w <= fac.width[f] + 1e-9).all()
    # incidence equals reflection, in one plane with the normal
    a = (R - q) / np.linalg.norm(R - q, axis=1, keepdims=True)
    b = (p - q) / np.linalg.norm(p - q, axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("ij,ij->i", a, n), np.einsum("ij,ij->i", b, n),
                               atol=1e-9)
    np.testing.assert_allclose(np.einsum("ij,ij->i", np.cross(a, b), n), 0.0, atol=1e-9)
    # |radar - image| is the unfolded path length
    np.testing.assert_allclose(np.linalg.norm(R - img, axis=1),
                               np.linalg.norm(R - q, axis=1) + np.linalg.norm(q - p, axis=1),
                               rtol=1e-12)


@pytest.mark.parametrize("spec", [STRAIGHT, CURVED], ids=["straight", "curved"])
@pytest.mark.parametrize("placement", ["entrance", "exit"])
def test_section_search_equals_the_plain_3d_search(spec, placement):
    """The fast search (2D per path segment, prefiltered) finds exactly what testing
    every scatterer against every facet plane in 3D finds."""
    radar = Radar(spec, IDEAL, placement_pose(spec, placement))
    for seed in range(8):
        P, *_ = scattering_centres(traffic(spec, seed=seed), radar.xyz)
        s_p, _ = geometry.tunnel_to_road(spec, P[:, 0], P[:, 1])
        fast = paths.specular_points(radar.xyz, P, radar.facets, s_p, radar.station, lobe=True)
        ref = paths.specular_points_reference(radar.xyz, P, radar.facets, s_p, radar.station,
                                              lobe=True)
        assert len(ref[0]) > 20
        assert sorted(zip(fast[0], fast[1], fast[4])) == sorted(zip(ref[0], ref[1], ref[4]))
        of, orf = np.lexsort((fast[1], fast[0])), np.lexsort((ref[1], ref[0]))
        np.testing.assert_allclose(fast[3][of], ref[3][orf], atol=1e-9)   # same Q


# -- known values: a car at 100 m in the right lane ------------------------------------


def smooth_roof_image(p, radar, spec):
    """Independent computation on the smooth circular section (straight tunnel): the
    specular point is the stationary point of the cross-section path |R-C| + |C-P|
    on the right half of the roof; returns (apparent range, lateral y of the
    reported point) of the order-3 ghost."""
    hc, r = spec.center_height_m, spec.radius_m
    R2, P2 = np.array([radar[1], radar[2]]), np.array([p[1], p[2]])

    def length(phi):
        c = np.array([r * math.sin(phi), hc + r * math.cos(phi)])
        return np.linalg.norm(c - R2) + np.linalg.norm(c - P2)

    def slope(phi):
        return (length(phi + 1e-7) - length(phi - 1e-7)) / 2e-7

    phis = np.linspace(-spec.arc_span_rad / 2, 0.0, 2000)
    g = np.array([slope(x) for x in phis])
    k = np.flatnonzero(np.sign(g[1:]) != np.sign(g[:-1]))
    assert len(k) == 1
    phi = brentq(slope, phis[k[0]], phis[k[0] + 1])
    dx = p[0] - radar[0]
    rng = math.hypot(dx, length(phi))            # unfolded 3D length |R - P'|
    c = np.array([r * math.sin(phi), hc + r * math.cos(phi)])
    # arrival from the specular point; a 2D radar puts it at range rng along it
    xq = dx * np.linalg.norm(c - R2) / length(phi)
    az = math.atan2(c[0] - radar[1], xq)
    return rng, rng * math.sin(az)


def test_car_at_100m_right_lane_ghosts_off_the_right_roof(entrance_radar):
    car = states(vehicle("car", "car", STRAIGHT, 100.0, -2.0))
    fr = entrance_radar.frame(car, 0.0)
    pts = fr.points
    direct, ghosts = pts[pts["order"] == 1], pts[pts["order"] == 3]
    assert len(direct) >= 3 and len(ghosts) >= 3
    right = ghosts[ghosts["qy"] < 0]                      # off the right half of the roof
    assert len(right) == len(ghosts)
    for g in right:
        p = np.array([g["sx"], g["sy"], g["sz"]])
        rng, y = smooth_roof_image(p, entrance_radar.xyz, STRAIGHT)
        assert g["range"] == pytest.approx(rng, abs=0.02)   # the faceted roof's image error
        assert g["y"] == pytest.approx(y, abs=0.35)          # lateral: E_c x lever arm
        direct_range = float(np.linalg.norm(p - entrance_radar.xyz))
        assert 0.15 < g["range"] - direct_range < 0.35      # range alone cannot tell them
    # centres on the car's centre line and right half: ghosts outside the drivable lanes,
    # 2.5-4.5 m further right than the car
    outer = right[right["sy"] <= -2.0 + 1e-9]
    assert len(outer) >= 3
    assert (outer["y"] < -STRAIGHT.road_width_m / 2).all()
    assert ((-2.0 - outer["y"] > 2.2) & (-2.0 - outer["y"] < 4.5)).all()


# -- occlusion ----------------------------------------------------------------------


def occlusion_frame(radar, gap_m, lane_n=-2.0):
    """The paper's occlusion case: a 12 m, 4 m tall truck whose rear is 100 m from the
    radar, a car ``gap_m`` ahead of it in the same lane."""
    truck = vehicle("truck", "box_truck", STRAIGHT, 106.0, lane_n)
    car = vehicle("car", "car", STRAIGHT, 112.0 + gap_m + 2.25, lane_n)
    fr = radar.frame(states(truck, car), 0.0)
    return fr, fr.points[fr.points["vehicle_id"] == "car"]


@pytest.mark.parametrize("gap", [5.0, 20.0, 30.0, 40.0])
def test_car_close_ahead_of_the_truck_gives_no_points_at_all(entrance_radar, gap):
    fr, car_pts = occlusion_frame(entrance_radar, gap)
    assert len(car_pts) == 0
    assert fr.occluded[1] and fr.visible_fraction[1] == 0.0
    assert (fr.points["vehicle_id"] == "truck").sum() > 5     # the truck itself is seen


@pytest.mark.parametrize("gap", [70.0, 80.0])
def test_car_far_ahead_is_seen_only_through_roof_ghosts(entrance_radar, gap):
    fr, car_pts = occlusion_frame(entrance_radar, gap)
    assert fr.occluded[1]
    assert len(car_pts) >= 2
    assert set(car_pts["order"]) == {3}                      # no direct, no order 2
    # the paths go over the truck via the roof
    assert (car_pts["qz"] > 6.0).all()


def test_curved_inner_wall_hides_a_far_vehicle():
    radar = Radar(CURVED, IDEAL, placement_pose(CURVED, "entrance"))
    near = vehicle("near", "car", CURVED, 150.0, -2.0)
    far = vehicle("far", "car", CURVED, 480.0, 2.0)
    fr = radar.frame(states(near, far), 0.0)
    pts = fr.points
    assert ((pts["vehicle_id"] == "near") & (pts["order"] == 1)).sum() > 0
    assert ((pts["vehicle_id"] == "far") & (pts["order"] == 1)).sum() == 0
    assert fr.visible_fraction[1] == 0.0 and fr.occluded[1]


# -- ranges, SNR, Doppler -------------------------------------------------------------


@pytest.mark.parametrize("spec", [STRAIGHT, CURVED], ids=["straight", "curved"])
def test_ghost_range_never_shorter_than_direct(spec):
    radar = Radar(spec, IDEAL, placement_pose(spec, "entrance"))
    for seed in range(4):
        pts = radar.frame(traffic(spec, seed=seed), 0.0).points
        ghosts = pts[pts["order"] > 1]
        assert len(ghosts) > 20
        direct = np.linalg.norm(np.stack([ghosts["sx"], ghosts["sy"], ghosts["sz"]], axis=1)
                                - radar.xyz, axis=1)
        assert (ghosts["range"] >= direct - 1e-9).all()


def test_snr_falls_with_range(entrance_radar):
    snr = []
    for s in (60.0, 120.0, 200.0, 300.0):
        pts = entrance_radar.frame(states(vehicle("c", "car", STRAIGHT, s, -2.0)), 0.0).points
        snr.append(pts[pts["order"] == 1]["snr_db"].max())
    assert np.all(np.diff(snr) < 0)
    # 40 log10 R: from 60 to 120 m the direct return drops by ~12 dB
    assert snr[0] - snr[1] == pytest.approx(12.0, abs=0.5)


@pytest.mark.parametrize("direction, sign", [(1.0, 1.0), (-1.0, -1.0)])
def test_doppler_sign_and_magnitude(entrance_radar, direction, sign):
    car = states(vehicle("c", "car", STRAIGHT, 150.0, -2.0, speed=20.0, direction=direction))
    pts = entrance_radar.frame(car, 0.0).points
    d = pts[pts["order"] == 1]
    # radial speed = v cos(angle to the line of sight); the car is 150 m out, 2 m right,
    # 4.8 m below: cos ~ 0.9993
    line = np.stack([d["sx"], d["sy"], d["sz"]], axis=1) - entrance_radar.xyz
    expected = sign * 20.0 * line[:, 0] / np.linalg.norm(line, axis=1)
    np.testing.assert_allclose(d["v_d"], expected, rtol=1e-12)
    assert (np.sign(pts["v_d"]) == sign).all()
    assert np.abs(pts["v_d"]).max() <= 20.0 + 1e-9
    assert np.abs(pts["v_d"]).min() > 19.9


@pytest.mark.parametrize("spec", [STRAIGHT, CURVED], ids=["straight", "curved"])
def test_doppler_of_every_path_is_the_rate_of_half_its_length(spec):
    """Finite differences of the path lengths (mirroring the moved scatterer across
    the point's facet) against the analytic Doppler, for a car changing lanes."""
    radar = Radar(spec, IDEAL, placement_pose(spec, "entrance"))
    row = list(vehicle("c", "car", spec, 120.0, -1.0, speed=20.0))
    row[4] += math.radians(8.0)                      # heading off the road: a lane change
    pts = radar.frame(states(tuple(row)), 0.0).points
    assert set(pts["order"]) == {1, 2, 3}
    R, fac, dt = radar.xyz, radar.facets, 1e-4
    p0 = np.stack([pts["sx"], pts["sy"], pts["sz"]], axis=1)
    p1 = p0 + dt * 20.0 * np.array([math.cos(row[4]), math.sin(row[4]), 0.0])

    def half_length(p, order, f):
        direct = np.linalg.norm(p - R, axis=1)
        n, d = fac.normal[np.maximum(f, 0)], fac.offset[np.maximum(f, 0)]
        img = p - 2 * (np.einsum("ij,ij->i", p, n) - d)[:, None] * n
        mirrored = np.linalg.norm(img - R, axis=1)
        return np.select([order == 1, order == 2, order == 3],
                         [direct, 0.5 * (direct + mirrored), mirrored])

    rate = (half_length(p1, pts["order"], pts["facet"])
            - half_length(p0, pts["order"], pts["facet"])) / dt
    np.testing.assert_allclose(pts["v_d"], rate, atol=1e-4)


def test_stopped_vehicle_vanishes_behind_the_static_filter(entrance_radar):
    car = states(vehicle("c", "car", STRAIGHT, 150.0, -2.0, speed=0.0))
    assert len(entrance_radar.frame(car, 0.0).points) == 0
    unfiltered = Radar(STRAIGHT, RadarSpec(ideal=True, static_filter_mps=0.0),
                       placement_pose(STRAIGHT, "entrance"))
    assert len(unfiltered.frame(car, 0.0).points) > 0


# -- measurement --------------------------------------------------------------------


def test_same_seed_same_points_and_ideal_has_no_randomness():
    v = traffic(STRAIGHT)
    pose = placement_pose(STRAIGHT, "entrance")
    a = Radar(STRAIGHT, RadarSpec(), pose, seed=3).frame(v, 1.0).points
    b = Radar(STRAIGHT, RadarSpec(), pose, seed=3).frame(v, 1.0).points
    c = Radar(STRAIGHT, RadarSpec(), pose, seed=4).frame(v, 1.0).points
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes()
    i1 = Radar(STRAIGHT, IDEAL, pose, seed=1).frame(v, 1.0).points
    i2 = Radar(STRAIGHT, IDEAL, pose, seed=2).frame(v, 2.0).points
    assert i1.tobytes() == i2.tobytes()


def test_two_cars_under_2m_apart_merge_into_shared_cells():
    cars = states(vehicle("a", "car", STRAIGHT, 150.0, -2.0, speed=2.2),
                  vehicle("b", "car", STRAIGHT, 150.0 + 4.5 + 1.5, -2.0, speed=2.2))
    pose = placement_pose(STRAIGHT, "entrance")
    spec = RadarSpec(clutter_per_frame=0.0, static_filter_mps=0.0)
    ideal = Radar(STRAIGHT, RadarSpec(ideal=True, static_filter_mps=0.0), pose)
    n_ideal = len(ideal.frame(cars, 0.0).points)
    merged = [Radar(STRAIGHT, spec, pose, seed=k).frame(cars, 0.0).points for k in range(20)]
    assert max(len(m) for m in merged) < n_ideal
    # points of both cars fall in one cell: fewer distinct (range, azimuth) cells than cars x faces
    assert np.mean([len(m) for m in merged]) < 0.5 * n_ideal


def test_swerling_flicker_and_clutter():
    pose = placement_pose(STRAIGHT, "entrance")
    radar = Radar(STRAIGHT, RadarSpec(measurement="points", clutter_per_frame=2.0), pose,
                  seed=5)
    far = states(vehicle("c", "car", STRAIGHT, 330.0, -2.0))
    frames = [radar.frame(far, 0.1 * k).points for k in range(50)]
    counts = [int((f["vehicle_id"] == "c").sum()) for f in frames]
    assert len(set(counts)) > 2                                  # far, weak paths flicker
    clutter = np.concatenate([f[f["vehicle_id"] == ""] for f in frames])
    assert 50 < len(clutter) < 150                               # Poisson(2) x 50 frames
    assert (clutter["order"] == 0).all() and np.isnan(clutter["sx"]).all()
    half_fov = RadarSpec().azimuth_fov_rad / 2
    allp = np.concatenate(frames)
    assert (np.abs(allp["azimuth"]) <= half_fov + 5 * RadarSpec().azimuth_noise_rad).all()


def test_reported_point_is_horizontal_range_along_azimuth(entrance_radar):
    pts = entrance_radar.frame(states(vehicle("c", "car", STRAIGHT, 80.0, -2.0)), 0.0).points
    R = entrance_radar.xyz
    np.testing.assert_allclose(np.hypot(pts["x"] - R[0], pts["y"] - R[1]), pts["range"],
                               rtol=1e-12)
    d = pts[pts["order"] == 1]
    np.testing.assert_allclose(d["range"], np.linalg.norm(
        np.stack([d["sx"], d["sy"], d["sz"]], axis=1) - R, axis=1), rtol=1e-12)


def test_orders_and_options_are_honoured(entrance_radar):
    v = traffic(STRAIGHT)
    pose = placement_pose(STRAIGHT, "entrance")
    only_direct = Radar(STRAIGHT, RadarSpec(ideal=True, orders=(1,)), pose).frame(v, 0).points
    assert set(only_direct["order"]) == {1}
    base = entrance_radar.frame(v, 0).points
    relay = Radar(STRAIGHT, RadarSpec(ideal=True, wall_model="relay"), pose).frame(v, 0).points
    assert len(relay[relay["order"] > 1]) < len(base[base["order"] > 1])
    rough = Radar(STRAIGHT, RadarSpec(ideal=True, roughness_lobe_rad=math.radians(3)),
                  pose).frame(v, 0).points
    assert len(rough[rough["order"] > 1]) > len(base[base["order"] > 1])
    road = Radar(STRAIGHT, RadarSpec(ideal=True, road_bounces=True), pose)
    rp = road.frame(v, 0).points
    assert (road.facets.sector[rp["facet"][rp["facet"] >= 0]] == -1).any()
    mimo = Radar(STRAIGHT, RadarSpec(ideal=True, azimuth_mode="mimo"), pose).frame(v, 0).points
    o2 = mimo[mimo["order"] == 2]
    t1, t2 = o2[o2["type"] == 1], o2[o2["type"] == 2]
    np.testing.assert_allclose(t1["azimuth"], t2["azimuth"])


# -- bad input and empty frames ---------------------------------------------------------


def test_empty_frame_returns_empty_arrays(entrance_radar):
    fr = entrance_radar.frame(np.zeros(0, VEHICLE_STATE_DTYPE), 0.0)
    assert len(fr.points) == 0 and len(fr.visible_fraction) == 0
    assert fr.points.dtype.names[:4] == ("x", "y", "v_d", "snr_db")


@pytest.mark.parametrize("pose, match", [
    (RadarPose(0.0, 0.0, 8.0, 0.0), r"outside the tunnel cross-section"),
    (RadarPose(0.0, 6.0, 2.0, 0.0), r"outside the tunnel cross-section"),
    (RadarPose(0.0, 0.0, 5.1, math.pi / 2), r"faces away from the road"),
])
def test_bad_pose_is_rejected(pose, match):
    with pytest.raises(ValueError, match=match):
        Radar(STRAIGHT, IDEAL, pose)


@pytest.mark.parametrize("changes, match", [
    (dict(range_res_m=0.0), r"RadarSpec\.range_res_m must be a finite number > 0"),
    (dict(max_range_m=-5.0), r"RadarSpec\.max_range_m"),
    (dict(azimuth_res_rad=float("nan")), r"RadarSpec\.azimuth_res_rad"),
    (dict(pfa=1.5), r"RadarSpec\.pfa must be in \(0, 1\)"),
    (dict(orders=(1, 4)), r"RadarSpec\.orders"),
    (dict(azimuth_mode="average"), r"RadarSpec\.azimuth_mode"),
])
def test_bad_radar_spec_names_the_field(changes, match):
    with pytest.raises(ValueError, match=match):
        RadarSpec(**changes)


def test_nan_vehicle_state_names_the_field(entrance_radar):
    v = traffic(STRAIGHT, n=3)
    v["y"][1] = np.nan
    with pytest.raises(ValueError, match=r"vehicles\[1\]\.y is not finite"):
        entrance_radar.frame(v, 0.0)


def test_inputs_are_not_mutated(entrance_radar):
    v = traffic(STRAIGHT)
    before = v.copy()
    entrance_radar.frame(v, 0.0)
    assert v.tobytes() == before.tobytes()


def test_radar_spec_toml_roundtrip_and_placements():
    spec = RadarSpec(ideal=True, orders=(1, 3), azimuth_mode="mimo")
    assert RadarSpec.from_toml(spec.to_toml()) == spec
    with pytest.raises(ValueError, match=r"unknown key 'idael'.*did you mean 'ideal'"):
        RadarSpec.from_dict({"idael": True})
    ent = placement_pose(STRAIGHT, "entrance")
    ext = placement_pose(STRAIGHT, "exit")
    wall = placement_pose(preset("public"), "wall")
    assert (ent.x, ent.y, ent.z, ent.yaw) == pytest.approx((0.0, 0.0, 5.1, 0.0))
    assert (ext.x, ext.z) == pytest.approx((500.0, 5.1)) and ext.yaw == pytest.approx(math.pi)
    assert wall.y > 3.0 and wall.z == 5.1
    with pytest.raises(ValueError, match=r"placement must be one of .*did you mean 'exit'"):
        placement_pose(STRAIGHT, "exti")
    with pytest.raises(ValueError, match=r"outside the tunnel cross-section"):
        placement_pose(STRAIGHT, "entrance", height_m=7.5)


def test_exit_radar_sees_approaching_traffic():
    radar = Radar(STRAIGHT, IDEAL, placement_pose(STRAIGHT, "exit"))
    car = states(vehicle("c", "car", STRAIGHT, 300.0, -2.0, speed=20.0))
    pts = radar.frame(car, 0.0).points
    assert len(pts[pts["order"] == 1]) >= 3
    assert (pts["v_d"] < 0).all()                               # approaching: negative


def test_glb_and_ply_export(tmp_path, entrance_radar):
    v = traffic(STRAIGHT, n=4)
    fr = entrance_radar.frame(v, 0.0)
    glb = export_frame(tmp_path / "frame.glb", entrance_radar, v, fr, s_range=(0, 350))
    scene = trimesh.load(glb)
    assert "tunnel" in scene.geometry and "rays" in scene.geometry
    assert sum(name.startswith("vehicle") for name in scene.geometry) == 4
    ply = export_frame(tmp_path / "frame.ply", entrance_radar, v, fr)
    assert trimesh.load(ply).faces.shape[0] > 2 * entrance_radar.facets.count
    with pytest.raises(ValueError, match=r"\.glb or \.ply"):
        export_frame(tmp_path / "frame.obj", entrance_radar, v, fr)


def test_radar_calibration_error_rotates_the_published_points():
    pose = placement_pose(STRAIGHT, "entrance")
    off = RadarPose(pose.x, pose.y + 0.2, pose.z, pose.yaw + 0.01)
    v = states(vehicle("c", "car", STRAIGHT, 200.0, -2.0))
    true = Radar(STRAIGHT, IDEAL, pose).frame(v, 0.0).points
    cal = Radar(STRAIGHT, IDEAL, pose, published_pose=off).frame(v, 0.0).points
    np.testing.assert_array_equal(cal["range"], true["range"])      # the physics is the same
    np.testing.assert_array_equal(cal["azimuth"], true["azimuth"])
    # published through the believed pose: rotated by 0.01 rad about it, shifted 0.2 m
    ang = np.arctan2(cal["y"] - off.y, cal["x"] - off.x)
    np.testing.assert_allclose(ang, np.arctan2(true["y"], true["x"]) + 0.01, atol=1e-12)
    lateral = cal["y"] - true["y"]
    assert lateral.mean() == pytest.approx(0.2 + 200.0 * 0.01, abs=0.05)


def test_what_hides_an_occluded_vehicle_is_named():
    """RadarFrame.occluded_by: a car right behind a box truck in its lane is hidden by a
    vehicle; in the curved tunnel, from the exit, a car 300 m round the bend (the chord
    to it passes ~7 m inside the centerline, beyond the 5.5 m cross-section) is hidden
    by the wall; the truck itself is not occluded."""
    pose = placement_pose(STRAIGHT, "entrance")
    radar = Radar(STRAIGHT, RadarSpec(ideal=True), pose)
    st = states(vehicle("t", "box_truck", STRAIGHT, 150.0, -2.0),
                vehicle("c", "car", STRAIGHT, 150.0 + 6 + 2.25 + 5.0, -2.0))
    f = radar.frame(st, 0.0)
    assert list(f.occluded) == [False, True]
    assert list(f.occluded_by) == ["", "vehicle"]
    curved = preset("curved")
    r2 = Radar(curved, RadarSpec(ideal=True), placement_pose(curved, "exit"))
    f2 = r2.frame(states(vehicle("c", "car", curved, 200.0, 2.0, direction=-1)), 0.0)
    assert f2.occluded[0] and f2.occluded_by[0] == "wall"
    near = r2.frame(states(vehicle("c", "car", curved, 350.0, 2.0, direction=-1)), 0.0)
    assert not near.occluded[0] and near.occluded_by[0] == ""
