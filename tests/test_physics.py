"""Known-value tests of the physics, each against an independent calculation.

The radar model, the detector's correction and the scoring are about to change a
lot; these tests pin what they compute today from first principles, so that a
change of a loss, a path length, a root or a rotation shows up as a red test.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import brentq

import detector
from detector import Algorithm, DetectorParams, DetectorRadar, DetectorTunnel, build_model
from detector.correction import curve_tangents, label_ghosts
from detector.model import cubic, cubic_slope
from radar_model import Radar, RadarSpec, build_facets, placement_pose
from radar_model.scene import scattering_centres
from radar_model.surface import MATERIAL_LOSS_DB
from sumo_networks import TunnelSpec, geometry, preset
from twin.bridge import detector_params
from twin.scoring import score_method

from helpers import PRE14, states, traffic, vehicle

STRAIGHT, CURVED = preset("straight"), preset("curved")


# -- the surface: segment length of Eq. 4's E_p = L tan(L / rho) -----------------------


def _root_segment_length(rho: float, error: float) -> float:
    """The L with L tan(L / rho) = error, by a plain bracketing solve."""
    return brentq(lambda L: L * math.tan(L / rho) - error, 1e-9, 0.999 * rho * math.pi / 2,
                  xtol=1e-15, rtol=1e-15)


def test_segments_meet_the_path_error_bound_of_eq4():
    # a tight curve (radius 50 m at x = 0): a fixed-point iteration for L there
    # oscillates about the root and stops 0.003 m long, so E_p exceeds the budget
    spec = TunnelSpec(length_m=60.0, centerline=(0.0, 0.0, 0.01, 0.0), approach_m=50.0,
                      departure_m=50.0)
    rho = spec.min_curvature_radius_m
    error = 0.25
    L = _root_segment_length(rho, error)
    # a stretch whose length is just over n segments of the root length
    n = 10
    span = n * (L + 0.5 * 0.0031)
    facets = build_facets(spec, max_error_m=error, s_range=(0.0, span))
    ds = np.diff(facets.seg_start_s)
    e_p = ds * np.tan(ds / rho)
    assert e_p.max() <= error * (1 + 1e-9)


# -- scoring ------------------------------------------------------------------------


def _truth(rows):
    cols = ["frame", "vehicle_id", "vclass", "x", "y", "heading", "road_heading", "ds",
            "length", "width", "occluded", "in_region", "ghost_points"]
    return pd.DataFrame(rows, columns=cols)


def _dets(rows):
    return pd.DataFrame(rows, columns=["frame", "track_id", "x", "y", "ds", "in_region"])


def test_strict_scoring_applies_to_the_tracking_metrics_too():
    # a 12 m truck seen at its near end, 6 m ahead of its centre, for 5 frames: a TP
    # under the default long-vehicle bound, an FP + FN under the paper's strict 5 m
    truth = _truth([[k, "t", "box_truck", 100.0 + k, -2.0, 0.0, 0.0, 100.0 + k, 12.0, 2.55,
                     False, True, 0] for k in range(5)])
    dets = _dets([[k, 7, 94.0 + k, -2.0, 94.0 + k, True] for k in range(5)])
    loose = score_method(truth, dets)
    assert loose["f1"] == pytest.approx(1.0, abs=0) and loose["mota"] == pytest.approx(1.0, abs=0)
    assert loose["idf1"] == pytest.approx(1.0, abs=0)
    strict = score_method(truth, dets, strict=True)
    assert strict["tp"] == 0 and strict["f1"] == pytest.approx(0.0, abs=0)
    # no match possible: every frame one miss and one false positive
    assert strict["mota"] == pytest.approx(1 - (5 + 5) / 5, abs=1e-12)
    assert strict["idf1"] == pytest.approx(0.0, abs=0)


@pytest.mark.parametrize("heading_deg", [30.0, -50.0, 140.0])
def test_scoring_rotates_errors_into_the_road_frame(heading_deg):
    # on a road heading h, a detection 4.0 m along the road and 1.2 m across is a TP;
    # the same offset as raw (dx, dy) would be an FP for a heading-0 rule
    h = math.radians(heading_deg)
    along, across = 4.0, 1.2
    dx = along * math.cos(h) - across * math.sin(h)
    dy = along * math.sin(h) + across * math.cos(h)
    assert abs(dy) > 1.5 or abs(dx) > 5.0                       # not a TP without rotation
    truth = _truth([[0, "c", "car", 100.0, 50.0, h, h, 100.0, 4.5, 1.8, False, True, 0]])
    s = score_method(truth, _dets([[0, 1, 100.0 + dx, 50.0 + dy, 100.0, True]]))
    assert s["tp"] == 1 and s["mota"] == pytest.approx(1.0, abs=0)
    # and 1.6 m across (over the lateral bound), 0.0 along: an FP whatever the heading
    dx, dy = -1.6 * math.sin(h), 1.6 * math.cos(h)
    s = score_method(truth, _dets([[0, 1, 100.0 + dx, 50.0 + dy, 100.0, True]]))
    assert s["tp"] == 0 and s["fp"] == 1 and s["mota"] == pytest.approx(-1.0, abs=1e-12)
    # and 5.5 m along (over the 5 m bound), 0.0 across: an FP, although its offset
    # in x or y alone may be well under 5 m
    dx, dy = 5.5 * math.cos(h), 5.5 * math.sin(h)
    s = score_method(truth, _dets([[0, 1, 100.0 + dx, 50.0 + dy, 100.0, True]]))
    assert s["tp"] == 0 and s["fp"] == 1 and math.isnan(s["motp"])
    # 4.9 m along and 1.4 m across is a TP only with lateral and longitudinal in the
    # right roles: swapped, 4.9 m across would be far over the lateral bound
    dx = 4.9 * math.cos(h) - 1.4 * math.sin(h)
    dy = 4.9 * math.sin(h) + 1.4 * math.cos(h)
    assert score_method(truth, _dets([[0, 1, 100.0 + dx, 50.0 + dy, 100.0, True]]))["tp"] == 1
    dx = 1.4 * math.cos(h) - 4.9 * math.sin(h)
    dy = 1.4 * math.sin(h) + 4.9 * math.cos(h)
    assert score_method(truth, _dets([[0, 1, 100.0 + dx, 50.0 + dy, 100.0, True]]))["tp"] == 0


def test_scoring_on_the_curved_preset_uses_the_road_heading_at_the_vehicle():
    # a car at s = 450 m on the curved preset (the road has turned ~10 deg), a
    # detection 1.3 m to its left in the road frame: a TP; the same offset applied in
    # the tunnel frame's y would put it ~1.3 m sideways and 0.2 m along, but a
    # rotation by the wrong heading (0) moves it beyond the lateral bound here
    s0, n0 = 450.0, -2.0
    x, y = geometry.road_to_tunnel(CURVED, s0, n0)
    _, _, rh = geometry.centerline_at_s(CURVED, s0)
    rh = float(rh)
    assert math.degrees(rh) > 5.0
    xd, yd = geometry.road_to_tunnel(CURVED, s0 + 4.8, n0 + 1.3)
    truth = _truth([[0, "c", "car", float(x), float(y), rh, rh, 400.0, 4.5, 1.8, False, True,
                     0]])
    s = score_method(truth, _dets([[0, 1, float(xd), float(yd), 400.0, True]]))
    assert s["tp"] == 1
    # the error seen with heading 0 is over a bound: the test can tell
    ex, ey = float(xd) - float(x), float(yd) - float(y)
    assert abs(ey) > 1.5 or abs(ex) > 5.0


# -- the radar equation for every path order --------------------------------------------


def _centre_table(vehicles, R):
    P, owner, rcs, vel, normal = scattering_centres(vehicles, R)
    return P, rcs, vel, normal


def _lookup(P, pts):
    """Row of P (scattering centres) for each point's truth (sx, sy, sz)."""
    s = np.column_stack([pts["sx"], pts["sy"], pts["sz"]])
    d = np.linalg.norm(s[:, None, :] - P[None, :, :], axis=2)
    k = d.argmin(axis=1)
    assert np.allclose(d[np.arange(len(k)), k], 0.0, atol=1e-9)
    return k


def _cos_towards(normal, p, a):
    d = a - p
    return np.clip(np.einsum("ij,ij->i", normal, d) / np.linalg.norm(d, axis=1), 0.0, None)


@pytest.mark.parametrize("spec", [STRAIGHT, CURVED], ids=["straight", "curved"])
def test_snr_and_range_of_every_order_from_path_lengths_and_wall_loss(spec):
    """Mosaic Eq. 1 for the specular image method, written out independently from the
    truth columns (scatterer P, specular point Q): with L_d = |RP| and L_w = |RQ| + |QP|,

        order 1: SNR = SNR_ref + 10 log(sigma/sigma_ref) + 10 log(cos^2 psi_R) - 40 log(L_d/R_ref)
        order 3: ... + 10 log(cos^2 psi_Q) - 40 log(L_w/R_ref) - 2 Gamma_dB
        order 2: ... + 10 log(cos psi_R cos psi_Q) - 20 log(L_d/R_ref) - 20 log(L_w/R_ref) - Gamma_dB

    and the reported range is L_d, L_w and (L_d + L_w) / 2."""
    radar_spec = RadarSpec(ideal=True, pfa=0.9999, **PRE14)   # threshold -40 dB: every path
    pose = placement_pose(spec, "entrance")
    radar = Radar(spec, radar_spec, pose)
    R = radar.xyz
    veh = states(vehicle("a", "car", spec, 160.0, -2.0), vehicle("b", "box_truck", spec, 230.0,
                                                                  2.0))
    pts = radar.frame(veh, 0.0).points
    P, rcs, _, normal = _centre_table(veh, R)
    gamma = MATERIAL_LOSS_DB[spec.wall_material]
    ref = radar_spec.range_ref_m
    for order in (1, 2, 3):
        assert (pts["order"] == order).sum() > 5, order
    k = _lookup(P, pts)
    p = P[k]
    q = np.column_stack([pts["qx"], pts["qy"], pts["qz"]])
    Rb = np.broadcast_to(R, p.shape)
    l_d = np.linalg.norm(p - R, axis=1)
    with np.errstate(invalid="ignore"):
        l_w = np.linalg.norm(q - R, axis=1) + np.linalg.norm(p - q, axis=1)
        c_r = _cos_towards(normal[k], p, Rb)
        c_q = _cos_towards(normal[k], p, np.where(np.isnan(q), 0.0, q))
    base = radar_spec.snr_ref_db + 10 * np.log10(rcs[k] / radar_spec.rcs_ref_m2)
    o = pts["order"]
    expect = np.where(o == 1, base + 10 * np.log10(c_r ** 2) - 40 * np.log10(l_d / ref), np.nan)
    expect = np.where(o == 3, base + 10 * np.log10(c_q ** 2) - 40 * np.log10(l_w / ref)
                      - 2 * gamma, expect)
    expect = np.where(o == 2, base + 10 * np.log10(c_r * c_q) - 20 * np.log10(l_d / ref)
                      - 20 * np.log10(l_w / ref) - gamma, expect)
    np.testing.assert_allclose(pts["snr_db"], expect, rtol=0, atol=1e-9)
    rng = np.where(o == 1, l_d, np.where(o == 3, l_w, 0.5 * (l_d + l_w)))
    np.testing.assert_allclose(pts["range"], rng, rtol=0, atol=1e-9)
    # the specular point lies on the wall: on its sector's chord (inside the circle by
    # at most Eq. 4's 0.25 m budget) and, in a curve, off the road frame's normal plane
    # by at most the path segment's sagitta L^2 / (8 rho)
    g = o >= 2
    _, n_q = geometry.tunnel_to_road(spec, q[g, 0], q[g, 1])
    r_q = np.hypot(n_q, q[g, 2] - spec.center_height_m)
    seg = np.diff(radar.facets.seg_start_s).max()
    sagitta = seg ** 2 / (8 * spec.min_curvature_radius_m)
    assert np.all(r_q <= spec.radius_m + sagitta + 1e-6)
    assert np.all(r_q >= spec.radius_m - 0.25 - sagitta - 1e-6)


def test_relay_wall_model_is_mosaic_eq1_with_the_wall_as_a_fresnel_zone_scatterer():
    """Mosaic Eq. 1 literally, the wall at Q a scatterer of RCS sigma_r = pi lambda a b /
    (a + b) * Gamma (first Fresnel zone area of the two legs a = |RQ|, b = |QP|):

        order 3: SNR_ref + sigma_dB + 10 log cos^2 psi_Q + 2 (10 log(sigma_r / 4 pi))
                 - 10 log(a^2 b^2 b^2 a^2 / R_ref^4)   (four legs R->Q->P->Q->R)
        order 2: SNR_ref + sigma_dB + 10 log(cos psi_R cos psi_Q) + 10 log(sigma_r / 4 pi)
                 - 10 log(L_d^2 a^2 b^2 / R_ref^4)"""
    spec = STRAIGHT
    # a very sensitive radar so that every path is reported, whatever its power
    radar_spec = RadarSpec(ideal=True, snr_ref_db=150.0, wall_model="relay", **PRE14)
    radar = Radar(spec, radar_spec, placement_pose(spec, "entrance"))
    R = radar.xyz
    veh = states(vehicle("a", "car", spec, 160.0, -2.0))
    pts = radar.frame(veh, 0.0).points
    pts = pts[pts["order"] >= 2]
    assert len(pts) > 5
    P, rcs, _, normal = _centre_table(veh, R)
    k = _lookup(P, pts)
    p = P[k]
    q = np.column_stack([pts["qx"], pts["qy"], pts["qz"]])
    a = np.linalg.norm(q - R, axis=1)
    b = np.linalg.norm(p - q, axis=1)
    l_d = np.linalg.norm(p - R, axis=1)
    lam = 299_792_458.0 / radar_spec.carrier_hz
    gamma_lin = 10 ** (-MATERIAL_LOSS_DB[spec.wall_material] / 10)
    sigma_r = math.pi * lam * a * b / (a + b) * gamma_lin
    relay = 10 * np.log10(sigma_r / (4 * math.pi))
    base = radar_spec.snr_ref_db + 10 * np.log10(rcs[k] / radar_spec.rcs_ref_m2)
    c_r = _cos_towards(normal[k], p, np.broadcast_to(R, p.shape))
    c_q = _cos_towards(normal[k], p, q)
    ref4 = radar_spec.range_ref_m ** 4
    o = pts["order"]
    expect = np.where(
        o == 3, base + 10 * np.log10(c_q ** 2) + 2 * relay - 10 * np.log10(a**4 * b**4 / ref4),
        base + 10 * np.log10(c_r * c_q) + relay - 10 * np.log10(l_d**2 * a**2 * b**2 / ref4))
    np.testing.assert_allclose(pts["snr_db"], expect, rtol=0, atol=1e-6)


# -- the detector: Appendix A's curve model ----------------------------------------------

DET_CURVED = DetectorTunnel(centerline=CURVED.centerline, x_range=(0.0, CURVED.x_end))


def _reflection_foot(a, radar, gx, gy, d, side):
    """x_s of the centerline point S whose normal, followed a distance d towards the
    ghost's side, reaches the radar-to-ghost line (Appendix A, Eq. 19-22, written from
    the geometry): R = S + side d (-m, 1) / sqrt(1 + m^2) with cross(R - O, G - O) = 0.
    Found by scanning for sign changes between the radar and the ghost, then brentq."""
    def f(x):
        y = a[0] + a[1] * x + a[2] * x * x + a[3] * x ** 3
        m = a[1] + 2 * a[2] * x + 3 * a[3] * x * x
        k = side * d / math.sqrt(1 + m * m)
        rx, ry = x - k * m, y + k
        return (rx - radar.x) * (gy - radar.y) - (ry - radar.y) * (gx - radar.x)

    xs = np.linspace(min(radar.x, gx), max(radar.x, gx), 4001)
    fs = np.array([f(x) for x in xs])
    roots = [brentq(f, xs[i], xs[i + 1], xtol=1e-13)
             for i in np.flatnonzero(np.sign(fs[:-1]) != np.sign(fs[1:]))]
    assert len(roots) == 1, roots
    return roots[0]


def test_curve_tangents_solve_eq23_as_a_plain_root_finder_does(rng):
    model = build_model(DET_CURVED, Algorithm())
    radar = DetectorRadar(0.0, 0.0, 5.1, 0.0)
    a = DET_CURVED.centerline
    G = 40
    gx = rng.uniform(80.0, 340.0, G)
    side = np.where(rng.random(G) < 0.5, 1.0, -1.0)
    off = rng.uniform(4.5, 9.0, G)                             # beyond the lane edges
    slope = cubic_slope(a, gx)
    yc = cubic(a, gx)
    gy = yc + side * off / np.sqrt(1 + slope ** 2)             # roughly off the centerline
    d = rng.uniform(1.0, 4.4, G)             # sector mid-chord distances, short of the ghost
    m_s, b_s, conv = curve_tangents(model, radar, gx, gy, d, side)
    assert conv.all()
    for i in range(G):
        x_ref = _reflection_foot(a, radar, gx[i], gy[i], d[i], side[i])
        m_ref = cubic_slope(a, x_ref)
        assert m_s[i] == pytest.approx(m_ref, abs=1e-10)                    # Eq. 24
        assert b_s[i] == pytest.approx(cubic(a, x_ref) - m_ref * x_ref, abs=1e-7)
        # and Eq. 20-22 with it: the normal at S meets the radar-ghost line at R,
        # |SR| = d, on the ghost's side
        b1 = (gy[i] - radar.y) / (gx[i] - radar.x)
        b0 = (radar.y * gx[i] - gy[i] * radar.x) / (gx[i] - radar.x)
        ys = cubic(a, x_ref)
        xr = (x_ref + m_ref * ys - m_ref * b0) / (b1 * m_ref + 1)           # Eq. 21
        yr = b1 * xr + b0
        assert math.hypot(xr - x_ref, yr - ys) == pytest.approx(d[i], abs=1e-8)
        assert (xr - x_ref) + m_ref * (yr - ys) == pytest.approx(0.0, abs=1e-8)   # SR _|_ t
        assert side[i] * (-(xr - x_ref) * m_ref + (yr - ys)) > 0


def _ideal_frame(spec, vehicles):
    radar = Radar(spec, RadarSpec(ideal=True, **PRE14), placement_pose(spec, "entrance"))
    return radar, radar.frame(vehicles, 0.0).points


def test_curve_model_moves_ghosts_where_the_segment_model_does():
    """Appendix A's curved surface and Section 2.3's planes model one tunnel: on the
    first frame (no anchors, so both pick by path loss, Eq. 15) they must correct the
    same ghosts to within the segmentation's error budget (Eq. 4: E_c, E_p <= the 2 m
    range resolution)."""
    radar, pts = _ideal_frame(CURVED, traffic(CURVED, n=12, seed=3))
    params = detector_params(CURVED, radar.pose)
    xyz = np.column_stack([pts["x"], pts["y"], pts["v_d"]])
    seg = detector.make("least_path_loss", params).process(xyz, 0.0)
    cur = detector.make("curve_model", params).process(xyz, 0.0)
    ghosts = seg.is_ghost & (pts["order"] >= 2)
    assert ghosts.sum() >= 20
    moved_seg = ghosts & np.isfinite(seg.corrected[:, 0])
    moved_cur = ghosts & np.isfinite(cur.corrected[:, 0])
    assert moved_seg.sum() >= 10
    assert moved_cur.sum() >= 0.8 * moved_seg.sum()
    both = moved_seg & moved_cur
    gap = np.hypot(*(cur.corrected[both] - seg.corrected[both]).T)
    assert np.median(gap) < 0.5 and np.quantile(gap, 0.9) < 2.0
    # and they are corrections: moved back into the lanes, off the ghost's place
    assert np.all(np.hypot(*(cur.corrected[moved_cur] - xyz[moved_cur, :2]).T) > 0.5)
    still_ghost, _, _, _, _ = label_ghosts(detector.make("curve_model", params).model,
                                           cur.corrected[moved_cur, 0],
                                           cur.corrected[moved_cur, 1])
    assert not still_ghost.any()               # every corrected ghost is inside the lanes


# -- the pipeline: anchors, inputs, the bridge -----------------------------------------


@pytest.mark.parametrize("use_predictions", [False, True])
def test_distance_anchors_are_the_last_tracks_or_their_predictions(use_predictions, monkeypatch):
    """Eq. 16's anchors: the previous frame's confirmed tracks, or (use_predictions)
    the constant-velocity prediction of each to this frame, x + vx dt, y + vy dt."""
    import detector.pipeline as pipeline

    seen = []
    real = pipeline.distance_pick          # Eq. 16 (mmtunnel's frame-by-frame part)

    def spy(*args, **kw):
        seen.append(np.array(args[3], dtype=float).copy())
        return real(*args, **kw)
    monkeypatch.setattr(pipeline, "distance_pick", spy)
    params = DetectorParams(algorithm=Algorithm(use_predictions=use_predictions))
    det = detector.make("mmtunnel", params)
    dt, v = 0.1, 20.0
    last = None
    for k in range(6):                       # one car at 20 m/s in the right lane
        x = 100.0 + v * dt * k
        last = det.process(np.array([[x, -2.0, v], [x + 0.4, -1.7, v]]), dt * k)
    assert len(last.tracks) == 1
    tr = last.tracks[0]
    assert tr["vx"] == pytest.approx(v, rel=0.1)            # the filter has nearly settled
    ghost = np.array([[130.0, -7.5, v]])      # outside the lanes: a ghost to correct
    det.process(ghost, dt * 6)
    anchors = seen[-1]
    want = ([tr["x"] + tr["vx"] * dt, tr["y"] + tr["vy"] * dt] if use_predictions
            else [tr["x"], tr["y"]])
    np.testing.assert_allclose(anchors, [want], rtol=0, atol=1e-9)


@pytest.mark.parametrize("method", detector.METHODS)
def test_process_does_not_mutate_its_input(method, rng):
    det = detector.make(method, DetectorParams())
    for k in range(4):
        pts = np.column_stack([rng.uniform(50, 350, 60), rng.uniform(-8, 8, 60),
                               rng.uniform(-25, 25, 60)])
        pts[3] = [np.nan, 1.0, 2.0]
        before = pts.copy()
        flags = pts.flags.writeable
        res = det.process(pts, 0.1 * k)
        np.testing.assert_array_equal(pts, before)          # NaN compares equal here
        assert pts.flags.writeable == flags
        assert not np.shares_memory(res.corrected, pts)


def test_bridge_calibration_is_what_the_detector_believes():
    spec = CURVED
    pose = placement_pose(spec, "entrance")
    cal = {"radius_m": 0.3, "center_height_m": -0.2, "x": 1.5, "y": -0.4, "z": 0.25,
           "yaw": 0.01}
    p = detector_params(spec, pose, calibration=cal)
    assert p.tunnel.radius_m == pytest.approx(spec.radius_m + 0.3, abs=1e-12)
    assert p.tunnel.center_height_m == pytest.approx(spec.center_height_m - 0.2, abs=1e-12)
    assert (p.radar.x, p.radar.y, p.radar.z, p.radar.yaw) == pytest.approx(
        (pose.x + 1.5, pose.y - 0.4, pose.z + 0.25, pose.yaw + 0.01), abs=1e-12)
    # what is not calibrated is the truth
    assert p.tunnel.centerline == spec.centerline and p.tunnel.lanes == spec.lanes
    assert p.tunnel.lane_width_m == spec.lane_width_m
    assert p.tunnel.x_range == pytest.approx((0.0, spec.x_end), abs=1e-12)
    with pytest.raises(ValueError, match=r"calibration: unknown keys \['radius'\]"):
        detector_params(spec, pose, calibration={"radius": 0.1})


def test_a_scenario_calibration_reaches_the_detector_at_run_time(monkeypatch):
    """[detector.calibration] in a scenario: every method of the run is built with
    the perturbed belief, and through the pose the radar publishes by."""
    import twin.run
    from twin.scenario import from_dict

    made = []
    real = detector.make

    def spy(method, params=None):
        made.append((method, params))
        return real(method, params)
    monkeypatch.setattr(twin.run.detector, "make", spy)
    scn = from_dict({"name": "cal", "seed": 1, "duration_s": 0.3,
                     "tunnel": {"preset": "straight"},
                     "radar": {"placement": "entrance", "calibration": {"yaw": 0.002}},
                     "traffic": {"vehicle": [{"vclass": "car", "speed_mps": 15.0}]},
                     "detector": {"methods": ["ghost_removal", "mmtunnel"],
                                  "calibration": {"radius_m": 0.2, "x": 0.5}}})
    twin.run.run(scn)
    assert [m for m, _ in made] == ["ghost_removal", "mmtunnel"]
    pub = scn.published_pose
    assert pub.yaw == pytest.approx(scn.radar_pose.yaw + 0.002, abs=1e-12)
    for _, p in made:
        assert p.tunnel.radius_m == pytest.approx(scn.tunnel.radius_m + 0.2, abs=1e-12)
        assert p.radar.x == pytest.approx(pub.x + 0.5, abs=1e-12)
        assert p.radar.yaw == pytest.approx(pub.yaw, abs=1e-12)


@pytest.mark.parametrize("orders", [(1,), (2,), (3,), (1, 2), (1, 3), (2, 3), (1, 2, 3)])
def test_a_spec_reports_exactly_its_path_orders(orders):
    spec = STRAIGHT
    radar = Radar(spec, RadarSpec(ideal=True, orders=orders), placement_pose(spec, "entrance"))
    pts = radar.frame(traffic(spec, n=12, seed=1), 0.0).points
    assert set(pts["order"].tolist()) == set(orders)
    if 2 in orders:     # both types of the bistatic bounce, one of each per path
        assert (pts["type"][pts["order"] == 2] == 1).sum() == (pts["type"][pts["order"] == 2]
                                                               == 2).sum() > 0
