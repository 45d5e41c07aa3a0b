"""Issue 14 items 1, 3 and 6: scattering-centre templates as data, the flatbed's
occlusion parts, box bodies' sides as moving mirrors, tunnel fixtures as relays, and
bad template and fixture input - each against an independent calculation by hand."""

from __future__ import annotations

import math
import shutil
import tomllib

import numpy as np
import pytest

from radar_model import Radar, RadarSpec, placement_pose
from radar_model.constants import C4PI_DB, SURFACE_OFFSET_M
from radar_model.scene import occluder_boxes, scattering_centres, segments_blocked
from radar_model.vehicles import TEMPLATE_DIR, TemplateError, load_template, template_set
from sumo_networks.simulation import VEHICLE_STATE_DTYPE
from sumo_networks.spec import TunnelSpec
from sumo_networks.vtypes import VEHICLE_CLASSES

TUNNEL = TunnelSpec(600.0)


def vehicles(rows):
    """rows: (id, class, x, y, heading, speed) -> VEHICLE_STATE_DTYPE with the class's box."""
    v = np.zeros(len(rows), VEHICLE_STATE_DTYPE)
    for i, (vid, cls, x, y, h, sp) in enumerate(rows):
        c = VEHICLE_CLASSES[cls]
        v[i]["id"], v[i]["vclass"], v[i]["x"], v[i]["y"] = vid, cls, x, y
        v[i]["heading"], v[i]["speed"] = h, sp
        v[i]["length"], v[i]["width"], v[i]["height"] = c.length_m, c.width_m, c.height_m
    return v


# -- 1. templates as data ------------------------------------------------------------------


def test_every_shipped_template_loads_and_its_rcs_is_total_times_share():
    for c in VEHICLE_CLASSES:
        raw = tomllib.loads((TEMPLATE_DIR / f"{c}.toml").read_text())
        t = load_template(TEMPLATE_DIR / f"{c}.toml", c)
        for face in ("front", "rear", "side"):
            by_hand = [10 ** (raw["total_rcs_dbsm"][face] / 10) * r["share"] for r in raw[face]]
            np.testing.assert_allclose(t.centres[face][:, 3], by_hand, rtol=1e-12)
            assert math.isclose(sum(by_hand), 10 ** (raw["total_rcs_dbsm"][face] / 10))


def test_a_car_seen_from_behind_has_its_rear_and_side_centres_where_the_file_puts_them():
    raw = tomllib.loads((TEMPLATE_DIR / "car.toml").read_text())
    v = vehicles([("a", "car", 100.0, 1.0, 0.0, 20.0)])       # heading +x, radar behind, right
    R = np.array([0.0, -3.0, 5.0])
    P, owner, rcs, vel, normal = scattering_centres(v, R, "per_face")
    L, W = 4.5, 1.8
    rear, side = raw["rear"], raw["side"]
    assert len(P) == len(rear) + len(side)
    # by hand: rear face at x = 100 - u L - offset (u towards the rear end), v along +y
    # (the car's left); the side facing the radar is its right (-y), u towards the front
    exp = [(100 - r["u"] * L - SURFACE_OFFSET_M, 1.0 + r["v"] * W, r["z_m"]) for r in rear]
    exp += [(100 + r["u"] * L, 1.0 - r["v"] * W - SURFACE_OFFSET_M, r["z_m"]) for r in side]
    np.testing.assert_allclose(P, exp, atol=1e-12)
    np.testing.assert_allclose(normal[:len(rear)], [[-1, 0, 0]] * len(rear), atol=1e-12)
    np.testing.assert_allclose(normal[len(rear):], [[0, -1, 0]] * len(side), atol=1e-12)
    assert math.isclose(rcs[:len(rear)].sum(), 10.0) and math.isclose(rcs[len(rear):].sum(),
                                                                      10 ** 1.5)


def test_grid_templates_are_the_old_model():
    v = vehicles([("a", "box_truck", 100.0, 1.0, 0.0, 20.0)])
    P, owner, rcs, *_ = scattering_centres(v, np.array([0.0, 0.0, 5.0]))
    # the regular grid: 8 end centres + 2 wheels + 3 tall-vehicle + 4 side (12 m / 3 m)
    assert len(P) == 17 and np.allclose(rcs, 100.0 / 17)


# -- the flatbed's occlusion shadow ----------------------------------------------------------


def test_the_flatbed_hides_only_below_its_deck_behind_the_cab():
    """Radar at the origin 5.1 m up; a flatbed (9.5 m, rear at x = 45.25, cab 2.3 m long at
    its front) heading +x on the centre line. By hand: a ray to (52, 0, 1.5) sinks from
    1.97 m (x = 45.25) to 1.5 m over the bed (x <= 52.45): above the 1.3 m deck, clear;
    the envelope box (3.2 m) would hide it. A ray to (60, 0, 1.0) is at 2.41-2.21 m over
    the cab (x 52.45-54.75): below its 3.2 m roof, blocked either way. A ray to
    (50, 0, 0.9) is at 1.36 m above the bed's rear end and 0.99 m at x = 49.9: through
    the deck, blocked."""
    fb = vehicles([("f", "flatbed", 50.0, 0.0, 0.0, 20.0)])
    R = np.array([0.0, 0.0, 5.1])
    ends = np.array([[52.0, 0.0, 1.5], [60.0, 0.0, 1.0], [50.0, 0.0, 0.9]])
    for end in ends:                           # the hand numbers above
        z = lambda x: R[2] + (end[2] - R[2]) * x / end[0]   # noqa: E731
        print(end, z(45.25), z(min(52.45, end[0])))
    a = np.broadcast_to(R, ends.shape)
    parts = occluder_boxes(fb, "per_face")
    assert len(parts) == 2
    np.testing.assert_allclose(parts["height"], [3.2, 1.3])
    np.testing.assert_allclose(parts["x"] - parts["length"] / 2, [52.451, 45.25], atol=1e-3)
    assert segments_blocked(a, ends, parts).tolist() == [False, True, True]
    assert segments_blocked(a, ends, occluder_boxes(fb, "grid")).tolist() == [True, True, True]


def test_a_car_behind_a_flatbed_is_seen_over_the_deck_and_hidden_by_the_box():
    """End to end through Radar.frame: the exit radar (x = 600, 5.1 m up) faces oncoming
    traffic; a flatbed (front x = 544.75, cab to 542.45, deck to 535.25) and a car 100 m
    behind it (front face x = 439.98) in the same lane. By hand, a ray to the car's lowest
    front centre (z = 0.05) clears the cab (3.69 m > 3.2 at x = 544.75) and sinks to 3.06 m
    over the deck's far end (> 1.3 m): every centre is seen; the envelope box (3.2 m high
    to x = 535.25) hides the low ones."""
    y = 2.0
    v = vehicles([("flat", "flatbed", 540.0, y, 0.0, 20.0), ("car", "car", 442.25, y, 0.0, 20.0)])
    z = lambda x, z0: z0 + (5.1 - z0) * (x - 439.98) / (600 - 439.98)   # noqa: E731
    assert z(544.75, 0.05) > 3.2 and 1.3 < z(535.25, 0.05) < 3.2 < z(535.25, 1.45)
    seen = {}
    for tpl in ("grid", "per_face"):
        spec = RadarSpec(ideal=True, vehicle_templates=tpl)
        f = Radar(TUNNEL, spec, placement_pose(TUNNEL, "exit")).frame(v, 0.0)
        seen[tpl] = f.visible_fraction[1]
    assert seen["per_face"] == 1.0 and seen["grid"] < 0.9


# -- 3. vehicle sides as moving mirrors ------------------------------------------------------


def _mirror_case(speed_truck=20.0, speed_car=25.0):
    # box truck in the left lane (y = 3), its right side the plane y = 3 - 2.55/2 = 1.725;
    # a car in the right lane at x = 60; radar on the axis at the entrance, 5.1 m up
    v = vehicles([("truck", "box_truck", 24.0, 3.0, 0.0, speed_truck),
                  ("car", "car", 60.0, -1.5, 0.0, speed_car)])
    spec = RadarSpec(ideal=True, vehicle_templates="per_face", orders=(1, 2, 3))
    radar = Radar(TUNNEL, spec, placement_pose(TUNNEL, "entrance"))
    return v, radar


def test_a_truck_side_ghost_sits_at_the_image_of_the_car_in_the_side():
    v, radar = _mirror_case()
    sc, bn = radar.propagate(v)
    paths = radar.paths(sc, bn)
    sel = (paths.reflector == "vehicle:truck") & (paths.order == 3)
    assert sel.sum() >= 3
    R = radar.xyz
    plane_y = 3.0 - 2.55 / 2
    for k in np.flatnonzero(sel):
        P = sc.xyz[paths.sc[k]]
        img = np.array([P[0], 2 * plane_y - P[1], P[2]])     # mirror in y = plane_y
        t = (plane_y - R[1]) / (img[1] - R[1])
        Q = R + t * (img - R)
        assert math.isclose(paths.range[k], float(np.linalg.norm(img - R)), rel_tol=1e-12)
        assert math.isclose(paths.azimuth[k], math.atan2(img[1] - R[1], img[0] - R[0]),
                            abs_tol=1e-12)
        np.testing.assert_allclose(paths.q[k], Q, atol=1e-9)
        assert 18.0 <= Q[0] <= 24.0 + 0.29 * 12 and 1.2 <= Q[2] <= 4.0   # on the panel
        # a still-lateral mirror: the image moves as the car, Doppler u_RP' . v
        u = (img - R) / np.linalg.norm(img - R)
        assert math.isclose(paths.v_d[k], 25.0 * u[0], rel_tol=1e-12)
    # the ghost's published point (ideal: range along azimuth, 2D) lies beyond the truck
    pts = radar.frame(v, 0.0).points
    g = pts[pts["reflector"] == "vehicle:truck"]
    assert set(g["vehicle_id"]) == {"car"} and set(g["order"].tolist()) == {2, 3}
    assert (g[g["order"] == 3]["y"] > plane_y).all()


def test_a_yawed_truck_side_ghost_follows_the_tilted_image():
    """A truck yawed 0.02 rad: its side is the plane through x0 with normal n = (sin h,
    -cos h, 0); each ghost's range is |P' - R| and its Doppler u_RP' . v' with v' = v -
    2 ((v - w) . n) n worked by hand (w . n = 0 for a body moving along its heading, so
    the mirror's own motion drops out; the image's velocity is the mirrored v)."""
    v, radar = _mirror_case()
    h = -0.02
    v["heading"][0] = h
    sc, _ = radar.propagate(v)
    mb = sc.mirrors
    assert mb is not None and len(mb.ip) >= 3
    R = radar.xyz
    nrm = np.array([math.sin(h), -math.cos(h), 0.0])          # the truck's right side
    w = 20.0 * np.array([math.cos(h), math.sin(h), 0.0])
    x0 = np.array([24.0, 3.0, 0.0]) + nrm * 2.55 / 2
    moved = 0
    for i, a in enumerate(mb.ip):
        P, vel = sc.xyz[a], sc.vel[a]
        img = P - 2 * np.dot(P - x0, nrm) * nrm
        v_img = vel - 2 * np.dot(vel - w, nrm) * nrm
        u = (img - R) / np.linalg.norm(img - R)
        assert math.isclose(mb.range[i], float(np.linalg.norm(img - R)), rel_tol=1e-12)
        assert math.isclose(mb.v_d[i], float(u @ v_img), rel_tol=1e-12)
        # the mirrored velocity is not the car's own: the yaw tilts it
        moved += abs(float(u @ vel) - mb.v_d[i]) > 1e-4
    assert moved == len(mb.ip)


def test_grid_templates_have_no_vehicle_mirrors():
    v, _ = _mirror_case()
    radar = Radar(TUNNEL, RadarSpec(ideal=True, vehicle_templates="grid"),
                  placement_pose(TUNNEL, "entrance"))
    sc, bn = radar.propagate(v)
    assert sc.mirrors is None
    assert set(radar.paths(sc, bn).reflector.tolist()) <= {"", "wall"}


# -- 3. fixtures as relays --------------------------------------------------------------------


def test_a_fixture_relay_has_the_mosaic_relay_equation():
    tunnel = TunnelSpec(600.0, fixtures=({"kind": "jet_fan", "first_m": 40.0, "spacing_m": 500.0,
                                           "rcs_dbsm": 0.0},))
    v = vehicles([("car", "car", 60.0, -1.5, 0.0, 25.0)])
    spec = RadarSpec(ideal=True, vehicle_templates="per_face")
    radar = Radar(tunnel, spec, placement_pose(tunnel, "entrance"))
    sc, bn = radar.propagate(v)
    paths = radar.paths(sc, bn)
    F = np.array([40.0, 0.0, 1.6 + 5.5 - 0.875])
    assert np.allclose(radar.fixture_xyz, [F])
    R, ref = radar.xyz, spec.range_ref_m
    sel = np.flatnonzero(paths.reflector == "fixture:0")
    assert len(sel) > 4 and set(paths.order[sel].tolist()) == {2, 3}
    for k in sel:
        i = paths.sc[k]
        P, n = sc.xyz[i], sc.face[i]
        a, b, r = np.linalg.norm(F - R), np.linalg.norm(P - F), np.linalg.norm(P - R)
        cf = max(np.dot(n, F - P) / b, 0)
        cr = max(np.dot(n, R - P) / r, 0)
        if paths.order[k] == 3:
            snr = (spec.snr_ref_db + sc.sig_db[i] + 10 * math.log10(cf * cf)
                   + 2 * (0.0 - C4PI_DB) - 10 * math.log10((a * b) ** 4 / ref**4))
            rng = a + b
            vd = np.dot((P - F) / b, sc.vel[i])
        else:
            snr = (spec.snr_ref_db + sc.sig_db[i] + 10 * math.log10(cf * cr) + (0.0 - C4PI_DB)
                   - 10 * math.log10(r**2 * a**2 * b**2 / ref**4))
            rng = 0.5 * (a + b + r)
            vd = 0.5 * (np.dot((P - F) / b, sc.vel[i]) + np.dot((P - R) / r, sc.vel[i]))
        assert math.isclose(paths.snr_db[k], snr, abs_tol=1e-9)
        assert math.isclose(paths.range[k], rng, rel_tol=1e-12)
        assert math.isclose(paths.v_d[k], vd, rel_tol=1e-9, abs_tol=1e-12)


def test_no_fixtures_no_relay_paths_and_a_far_fixture_is_culled():
    far = TunnelSpec(600.0, fixtures=({"kind": "luminaire", "first_m": 500.0, "spacing_m": 1e3},))
    radar = Radar(far, RadarSpec(ideal=True), placement_pose(far, "entrance"))
    assert len(radar.fixture_xyz) == 0                # 500 m > max_range 400 m


# -- 6. bad input -----------------------------------------------------------------------------


def _copy(tmp_path, cls="car"):
    d = tmp_path / "tpl"
    d.mkdir(exist_ok=True)
    shutil.copy(TEMPLATE_DIR / f"{cls}.toml", d / f"{cls}.toml")
    return d, d / f"{cls}.toml"


@pytest.mark.parametrize("edit, field, what", [
    (("u = 0.5\nv = 0.0\nz_m = 0.05", "u = 0.7\nv = 0.0\nz_m = 0.05"), r"front\[0\]\.u", "in"),
    (("z_m = 0.05", "z_m = 1.9"), r"front\[0\]\.z_m", "in"),
    (("share = 0.20", "share = -0.20"), r"front\[0\]\.share", "> 0"),
    (("share = 0.20", "share = 0.25"), r"front\[\*\]\.share", "sum to 1"),
    (("\ntotal_rcs_dbsm =", "\ntotal_rcs ="), "total_rcs", "unknown key"),
])
def test_a_bad_template_names_the_file_and_field(tmp_path, edit, field, what):
    d, f = _copy(tmp_path)
    text = f.read_text()
    assert edit[0] in text
    f.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(ValueError, match=rf"car\.toml: {field}: .*{what}") as e:
        RadarSpec(vehicle_templates=str(d))
    assert "\n" not in str(e.value)
    template_set.cache_clear()


def test_a_flatbed_centre_above_its_deck_behind_the_cab_is_outside_its_box(tmp_path):
    d, f = _copy(tmp_path, "flatbed")
    text = f.read_text()
    old = "z_m = 1.30        # fold line at deck level"
    assert old in text
    f.write_text(text.replace(old, "z_m = 2.00        # fold line at deck level"))
    with pytest.raises(TemplateError, match=r"flatbed\.toml: rear\[7\]\.u, \.z_m: .*outside "
                                            r"every occlusion part"):
        load_template(f, "flatbed")


def test_an_unknown_mirror_material_and_a_stray_file_name_are_refused(tmp_path):
    d, f = _copy(tmp_path, "box_truck")
    f.write_text(f.read_text().replace('material = "steel"', 'material = "aluminum"'))
    with pytest.raises(TemplateError, match=r"box_truck\.toml: mirror\.material: unknown "
                                            r"material 'aluminum'; allowed: concrete"):
        load_template(f, "box_truck")
    d2 = tmp_path / "other"
    d2.mkdir()
    (d2 / "lorry.toml").write_text("")
    with pytest.raises(TemplateError, match=r"lorry\.toml: the file name must be a vehicle class"):
        template_set(str(d2))
    with pytest.raises(TemplateError, match="no such folder"):
        template_set(str(tmp_path / "missing"))


def test_a_users_folder_replaces_only_its_own_classes(tmp_path):
    d, f = _copy(tmp_path, "car")
    f.write_text(f.read_text().replace("front = 10.0, rear = 10.0", "front = 13.0, rear = 10.0"))
    ts = template_set(str(d))
    assert math.isclose(ts["car"].centres["front"][:, 3].sum(), 10 ** 1.3)
    assert ts["suv"].source == str(TEMPLATE_DIR / "suv.toml")


@pytest.mark.parametrize("row, msg", [
    ({"kind": "jet_fan", "lateral_m": 6.0}, r"fixtures\[0\]: the fixture at lateral_m = 6.0.*"
                                            "outside the tunnel's cross-section"),
    ({"kind": "jet_fan", "height_m": 7.5}, "outside the tunnel's cross-section"),
    ({"kind": "jet_fan", "first_m": 700.0}, r"fixtures\[0\]\.first_m must be in \[0, length_m"),
    ({"kind": "fan"}, r"Fixture\.kind must be one of jet_fan, luminaire, got 'fan'"),
    ({"kind": "jet_fan", "spacing_m": 0.0}, "spacing_m"),
])
def test_a_fixture_outside_the_tunnel_is_refused(row, msg):
    with pytest.raises(ValueError, match=msg):
        TunnelSpec(600.0, fixtures=(row,))


# -- the compiled slab test equals the numpy reference -------------------------------------


def test_the_compiled_slab_test_equals_the_numpy_reference():
    from radar_model import scene

    rng = np.random.default_rng(7)
    B, S = 30, 4000
    boxes = np.zeros(B, [("x", "f8"), ("y", "f8"), ("heading", "f8"), ("length", "f8"),
                         ("width", "f8"), ("height", "f8"), ("owner", "i8")])
    boxes["x"], boxes["y"] = rng.uniform(0, 100, B), rng.uniform(-4, 4, B)
    boxes["heading"] = rng.normal(0, 0.3, B)
    boxes["length"], boxes["width"] = rng.uniform(2, 17, B), rng.uniform(1.5, 2.6, B)
    boxes["height"], boxes["owner"] = rng.uniform(1.2, 4.2, B), rng.integers(0, 20, B)
    a = np.column_stack([rng.uniform(-10, 110, S), rng.uniform(-5, 5, S), rng.uniform(0, 7, S)])
    b = np.column_stack([rng.uniform(-10, 110, S), rng.uniform(-5, 5, S), rng.uniform(0, 7, S)])
    b[:50] = a[:50]                                      # zero-length legs
    b[50:100, 2] = a[50:100, 2]                          # level legs (the guard)
    skip = rng.integers(-1, 20, (S, 2))
    for sk in (None, skip[:, 0], skip):
        got = scene.segments_blocked(a, b, boxes, skip=sk)
        ref = scene._segments_blocked_numpy(a, b, boxes, skip=sk)
        assert (got == ref).all() and 0.1 < ref.mean() < 0.9
    # and on real frames: the radar's points are the same either way
    v, radar = _mirror_case()
    tunnel = TunnelSpec(600.0, fixtures=({"kind": "luminaire", "first_m": 6.0, "spacing_m": 12.0,
                                           "lateral_m": 3.0},))
    for r in (radar, Radar(tunnel, RadarSpec(vehicle_templates="per_face"),
                           placement_pose(tunnel, "entrance"), seed=3)):
        p1 = r.frame(v, 0.5).points
        scene.USE_KERNELS = False
        try:
            p0 = r.frame(v, 0.5).points
        finally:
            scene.USE_KERNELS = True
        assert len(p1) and len(p0) == len(p1)
        for name in p1.dtype.names:
            kind = p1.dtype[name].kind
            assert np.array_equal(p0[name], p1[name], equal_nan=kind == "f"), name


# -- review rev14b: the rules each mutation broke unnoticed ---------------------------------


def test_fixture_relays_reach_centres_inside_the_envelope_and_need_the_direct_leg():
    # the fan just beyond the truck's front (x = 58): it sees over the truck to the
    # hidden car's rear (x = 59.75) and the other car's
    tunnel = TunnelSpec(600.0, fixtures=({"kind": "jet_fan", "first_m": 58.5, "spacing_m": 500.0,
                                           "rcs_dbsm": 30.0},))
    # a car hidden behind a box truck (its direct legs blocked), another in view
    v = vehicles([("t", "box_truck", 52.0, 2.0, 0.0, 20.0), ("hid", "car", 62.0, 2.0, 0.0, 20.0),
                  ("see", "car", 70.0, -2.0, 0.0, 20.0)])
    radar = Radar(tunnel, RadarSpec(ideal=True, vehicle_templates="per_face"),
                  placement_pose(tunnel, "entrance"))
    sc, bn = radar.propagate(v)
    paths = radar.paths(sc, bn)
    rel = paths.reflector == "fixture:0"
    # order 2 uses the direct leg R-P: none for a blocked centre, order 3 does not
    assert not (rel & (paths.order == 2) & sc.blocked[paths.sc]).any()
    assert (rel & (paths.order == 3) & sc.blocked[paths.sc]).any()
    # the wheel houses sit inside the car's envelope (|v| = 0.45 W): F-P may cross it
    c = sc.owner[paths.sc] == 2
    P = sc.xyz[paths.sc]
    inside = np.abs(P[:, 1] - (-2.0)) < 0.9 - 1e-6
    inside &= np.abs(P[:, 0] - 70.0) < 2.25 - 1e-6
    assert (rel & c & inside).any()


def test_a_truck_side_ghost_needs_its_specular_point_on_the_panel():
    """A truck near the radar (panel x 10-19.48 m behind its cab, 1.2-4.0 m high) and a
    car at the right lane's edge: by hand, some of the car's centres have their
    specular point in the side plane above the body (t < 0.3, Q higher than 4 m) or on
    the cab; every bounce kept is on the panel, and exactly those by hand."""
    v = vehicles([("truck", "box_truck", 16.0, 3.0, 0.0, 20.0), ("car", "car", 60.0, -2.5, 0.0, 25.0)])
    radar = Radar(TUNNEL, RadarSpec(ideal=True, vehicle_templates="per_face"),
                  placement_pose(TUNNEL, "entrance"))
    sc, _ = radar.propagate(v)
    mb = sc.mirrors
    R, plane_y = radar.xyz, 3.0 - 2.55 / 2
    P = sc.xyz[sc.owner == 1]
    img = P.copy()
    img[:, 1] = 2 * plane_y - P[:, 1]
    t = (plane_y - R[1]) / (img[:, 1] - R[1])
    Q = R + t[:, None] * (img - R)
    on_x = (Q[:, 0] >= 10.0) & (Q[:, 0] <= 16.0 + 0.29 * 12)
    on_z = (Q[:, 2] >= 1.2) & (Q[:, 2] <= 4.0)
    assert (on_x & ~on_z).any() and (on_z & ~on_x).any()         # both bounds matter
    assert mb is not None and len(mb.ip) == int((on_x & on_z).sum()) > 0
    np.testing.assert_allclose(np.sort(mb.q[:, 2]), np.sort(Q[on_x & on_z, 2]), atol=1e-9)


@pytest.mark.parametrize("edit, field", [
    (("u = 0.5\nv = 0.0\nz_m = 0.05", "u = false\nv = 0.0\nz_m = 0.05"), r"front\[0\]\.u"),
    (('name = "headlamp_right"', 'name = "headlamp_left"'), r"front\[3\]\.name"),
    (("share = 0.20", "share = 0.0"), r"front\[0\]\.share"),
])
def test_booleans_duplicate_names_and_zero_shares_are_refused(tmp_path, edit, field):
    d, f = _copy(tmp_path)
    text = f.read_text()
    assert edit[0] in text
    f.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(TemplateError, match=rf"car\.toml: {field}"):
        load_template(f, "car")


def test_a_mirror_over_the_empty_deck_and_a_non_utf8_file_are_refused(tmp_path):
    d, f = _copy(tmp_path, "flatbed")
    f.write_text(f.read_text() + '\n[mirror]\nu_from = -0.5\nu_to = 0.2\nz_from_m = 1.5\n'
                 'z_to_m = 3.2\nmaterial = "steel"\n')
    with pytest.raises(TemplateError, match=r"flatbed\.toml: mirror: the panel .* not inside"):
        load_template(f, "flatbed")
    f.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(TemplateError, match=r"flatbed\.toml: cannot read"):
        load_template(f, "flatbed")


def test_fixtures_round_trip_through_toml():
    t = TunnelSpec(500.0, fixtures=({"kind": "jet_fan"},
                                    {"kind": "luminaire", "spacing_m": 12.0, "lateral_m": 3.0,
                                     "rcs_dbsm": -20.0}))
    assert TunnelSpec.from_toml(t.to_toml()) == t          # found end to end: None in TOML


@pytest.mark.slow
def test_a_scenario_with_fixtures_and_templates_runs_end_to_end(tmp_path):
    """Real SUMO, the CLI: a scenario file with [[tunnel.fixtures]] and per_face
    templates writes a format-4 run whose points name their reflectors."""
    import json
    import subprocess
    import sys

    import pandas as pd

    scn = tmp_path / "fx.toml"
    scn.write_text('''name = "fx"
duration_s = 20.0
seed = 3
[tunnel]
preset = "straight"
[[tunnel.fixtures]]
kind = "jet_fan"
first_m = 50.0
[[tunnel.fixtures]]
kind = "luminaire"
first_m = 6.0
spacing_m = 12.0
lateral_m = 3.0
[radar]
placement = "entrance"
vehicle_templates = "per_face"
[[traffic.flow]]
vclass = "car"
per_hour = 900.0
[[traffic.flow]]
vclass = "box_truck"
per_hour = 300.0
[detector]
methods = ["raw", "ghost_removal"]
''')
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "twin.cli", "run", str(scn), "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "summary.json").read_text())["format_version"] == 4
    lab = pd.read_parquet(out / "points.parquet")["reflector"]
    kinds = set(lab.str.split(":").str[0])
    assert kinds <= {"", "wall", "vehicle", "fixture"} and {"", "wall", "fixture"} <= kinds
