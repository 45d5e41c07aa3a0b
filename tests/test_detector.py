"""The mmTunnel detector: model numbers, Eq. 5-13 round trip, selection, clustering,
tracking, every method end to end on edge cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

import detector
from detector import Algorithm, DetectorParams, DetectorRadar, DetectorTunnel, build_model
from detector.clustering import dbscan, dbscan_reference, scaled_features
from detector.correction import candidates, select
from detector.model import cubic_slope
from detector.tracking import Tracker, cv_matrices

PAPER = DetectorTunnel(radius_m=5.5, center_height_m=1.6, lanes=2, lane_width_m=4.0)
CURVED = DetectorTunnel(centerline=(0.0, 0.0, 1.7e-4, 1.25e-7), x_range=(0.0, 495.36))
ALGO = Algorithm()


def test_paper_numbers():
    model = build_model(PAPER, ALGO)
    assert math.degrees(model.theta_limit) == pytest.approx(18.08, abs=0.005)
    assert math.degrees(model.path_angle_limit) == pytest.approx(1.15, abs=0.005)
    assert model.n_sectors == 12
    span = 2 * math.pi - 2 * math.acos(1.6 / 5.5)
    assert model.theta == pytest.approx(span / 12, rel=1e-15)          # Eq. 2
    assert model.e_c <= 2.0 and model.e_p <= 2.0                       # Eq. 4 budget


def test_curved_path_segments_respect_dphi_and_lmax():
    model = build_model(CURVED, ALGO)
    a = CURVED.centerline
    h = np.arctan(cubic_slope(a, model.plane_point[:, 0]))
    turn = np.abs(np.diff(h))
    assert (turn <= model.path_angle + 1e-9).all()
    assert (model.length <= ALGO.l_max_m + 1e-9).all()
    # all but the last segment end because the tangent turned by delta-phi (to the
    # 5 cm sampling of the centerline) or the chord reached L_max
    full = (turn[:-1] >= model.path_angle - 1e-9) | (model.length[:-1] >= ALGO.l_max_m - 1e-6)
    assert full.all()
    # the sensed stretch 50-350 m is cut into about seven segments (the paper's 7)
    inside = (model.end[:, 0] > 50) & (model.start[:, 0] < 350)
    assert 6 <= inside.sum() <= 9
    straight = build_model(PAPER, ALGO)
    assert straight.n_segments == 5 and np.allclose(straight.length, 100.0)


def _image_ghost(model, seg, side, sector, lateral, along, h_car):
    """Independent image method (written here): T at height h_car, lateral ``lateral``
    (outward, towards ``side``) from segment ``seg``'s chord line and ``along`` it;
    mirror across sector ``sector``'s plane; the ghost is the image's top view."""
    R, hc = model.tunnel.radius_m, model.tunnel.center_height_m
    th = (2 * math.pi - 2 * math.acos(hc / R)) / model.n_sectors
    psi = np.array([sector - 1, sector]) * th - math.asin(hc / R)
    # plane of the facet in 3D: through the two chord ends, containing the segment axis
    p0, d = model.start[seg], model.along[seg]
    out = side * model.left[seg]                       # outward lateral direction
    ends = [np.array([*(p0 + R * math.cos(q) * out), hc + R * math.sin(q)]) for q in psi]
    axis = np.array([*d, 0.0])
    normal = np.cross(axis, ends[1] - ends[0])
    normal /= np.linalg.norm(normal)
    T = np.array([*(p0 + along * d + lateral * out), h_car])
    image = T - 2 * np.dot(T - ends[0], normal) * normal
    return T[:2], image[:2]


@pytest.mark.parametrize("tunnel", [PAPER, DetectorTunnel(centerline=(0.0, 0.12, 0.0, 0.0),
                                                          x_range=(0.0, 400.0))],
                         ids=["straight", "tilted"])
@pytest.mark.parametrize("side", [-1, 1])
@pytest.mark.parametrize("sector", range(1, 7))
def test_candidate_inverts_the_image_method_exactly(tunnel, side, sector):
    model = build_model(tunnel, ALGO)
    radar = DetectorRadar(0.0, 0.0, 5.1, math.atan(tunnel.centerline[1]))
    seg = 1
    for lateral in (0.8, 2.0, 3.1):
        T, G = _image_ghost(model, seg, side, sector, lateral, 40.0, ALGO.h_car_m)
        _, _, n_g = model.locate(np.array([G[0]]), np.array([G[1]]))
        # the candidate of this sector, before the ground-plane filter and the
        # crossing test (tested separately below), is the inverse of the mirror
        ig, sec, sd, tx, ty, _ = candidates(model, radar, ALGO, np.array([G[0]]),
                                            np.array([G[1]]), np.array([seg]), n_g,
                                            tangent=None)
        k = np.flatnonzero(sec == sector)
        if abs(float(n_g[0])) <= 4.0 or len(k) == 0:
            # the image lies inside the lanes (not a ghost) or the sector is not
            # crossed: check the algebra directly with the crossing test bypassed
            tx, ty = _raw_candidate(model, G, seg, float(n_g[0]), sector)
        else:
            tx, ty = tx[k[0]], ty[k[0]]
        assert float(tx) == pytest.approx(T[0], abs=1e-6)
        assert float(ty) == pytest.approx(T[1], abs=1e-6)


def _raw_candidate(model, G, seg, n_g, sector):
    """Eq. 5-13 for one sector without the crossing and ground-plane filters: the same
    function with lanes made wide enough and the radar on the ghost's line."""
    wide = DetectorTunnel(radius_m=model.tunnel.radius_m, center_height_m=model.tunnel.center_height_m,
                          centerline=model.tunnel.centerline, x_range=model.tunnel.x_range,
                          lane_edges_m=(-50.0, 50.0))
    m2 = build_model(wide, ALGO)
    p = m2.start[seg] + 20.0 * m2.along[seg]
    radar = DetectorRadar(float(p[0]), float(p[1]), 5.1, 0.0)
    ig, sec, _, tx, ty, _ = candidates(m2, radar, ALGO, np.array([G[0]]), np.array([G[1]]),
                                       np.array([seg]), np.array([n_g]))
    k = np.flatnonzero(sec == sector)
    assert len(k) == 1
    return tx[k[0]], ty[k[0]]


def test_candidates_stay_on_the_ground_plane_and_cross_the_line():
    model = build_model(PAPER, ALGO)
    radar = DetectorRadar()
    gx, gy = np.array([120.0, 200.0]), np.array([-6.5, 7.0])
    seg, _, n = model.locate(gx, gy)
    ig, sec, side, tx, ty, lp = candidates(model, radar, ALGO, gx, gy, seg, n)
    assert len(ig) >= 2
    assert (np.abs(ty) <= 4.0).all()                       # inside the drivable lanes
    np.testing.assert_array_equal(side, np.where(gy[ig] > 0, 1, -1))
    np.testing.assert_allclose(tx, gx[ig])                 # moved perpendicular to the axis
    assert (lp > 0).all()


def test_selection_fuses_path_loss_and_distance():
    # one ghost, two candidates: A has the least path loss, B is nearest the anchor
    ig = np.array([0, 0])
    tx, ty = np.array([100.0, 104.0]), np.array([-1.0, 1.0])
    lp = np.array([10.0, 50.0])
    anchors = np.array([[104.5, 1.5]])
    cx, cy = select(ig, tx, ty, lp, 1, anchors, d_max=4.0)
    assert (cx[0], cy[0]) == pytest.approx((102.0, 0.0))          # Eq. 17: the mean
    cx, cy = select(ig, tx, ty, lp, 1, anchors, 4.0, mode="path_loss")
    assert (cx[0], cy[0]) == (100.0, -1.0)
    cx, cy = select(ig, tx, ty, lp, 1, anchors, 4.0, mode="distance")
    assert (cx[0], cy[0]) == (104.0, 1.0)
    # the anchor beyond d_max: path loss alone; "distance" drops the ghost
    far = np.array([[120.0, 1.0]])
    cx, cy = select(ig, tx, ty, lp, 1, far, 4.0)
    assert (cx[0], cy[0]) == (100.0, -1.0)
    cx, _ = select(ig, tx, ty, lp, 1, far, 4.0, mode="distance")
    assert np.isnan(cx[0])
    # a ghost with no candidate stays NaN
    cx, _ = select(ig, tx, ty, lp, 2, anchors, 4.0)
    assert np.isnan(cx[1])


def _two_cars(doppler_b):
    """Points of two cars 2 m apart (bumper to bumper) in one lane, 4 points each."""
    s_a = np.array([100.0, 100.5, 101.0, 101.5])
    s_b = s_a + 4.5 + 2.0
    n = np.array([-2.5, -1.5, -2.5, -1.5])
    v = np.r_[np.full(4, 2.0), np.full(4, doppler_b)]
    return np.r_[n, n], np.r_[s_a, s_b], v


def test_clustering_separates_close_cars_by_doppler_only():
    n, s, v = _two_cars(doppler_b=4.0)
    lab = dbscan(scaled_features(n, s, v, ALGO.weights), ALGO.d_clu, 2)
    assert len(set(lab)) == 2
    n, s, v = _two_cars(doppler_b=2.0)
    lab = dbscan(scaled_features(n, s, v, ALGO.weights), ALGO.d_clu, 2)
    assert len(set(lab)) == 1                       # the paper's congestion failure mode


@pytest.mark.parametrize("min_samples", [1, 2, 3, 5])
def test_scipy_dbscan_equals_scikit_learn(rng, min_samples):
    for trial in range(150):
        k = int(rng.integers(0, 60))
        pts = rng.normal(0, rng.uniform(1, 8), (k, 3))
        if k and trial % 3 == 0:                    # duplicates
            pts = np.vstack([pts, pts[: k // 2]])
        if k and trial % 5 == 0:                    # points exactly eps apart
            pts = np.vstack([pts, pts[:1] + [4.0, 0, 0]])
        np.testing.assert_array_equal(dbscan(pts, 4.0, min_samples),
                                      dbscan_reference(pts, 4.0, min_samples))


def test_batched_kalman_matches_filterpy(rng):
    tr = Tracker(gate_m=50.0, accel_noise=2.0, meas_noise_m=0.7)
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    kf.R = np.eye(2) * 0.49
    z0 = np.array([[10.0, 2.0]])
    tr.step(z0, 0.0)
    kf.x = np.array([10.0, 2.0, 0, 0])
    kf.P = np.diag([0.49, 0.49, 100.0, 100.0])
    t = 0.0
    for k in range(30):
        dt = 0.1 if k % 7 else 0.2
        t += dt
        z = np.array([[10.0 + 20 * t, 2.0 + 0.3 * t]]) + rng.normal(0, 0.5, (1, 2))
        kf.F, kf.Q = cv_matrices(dt, 2.0)
        kf.predict()
        kf.update(z[0])
        tr.step(z, t)
        np.testing.assert_allclose(tr.x[0], kf.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(tr.P[0], kf.P, rtol=0, atol=1e-12)


def test_track_confirmed_on_third_frame_and_dropped_after_five_misses():
    tr = Tracker()
    outs = [tr.step(np.array([[50.0 + 2 * k, 0.0]]), 0.1 * k) for k in range(3)]
    assert [len(o) for o in outs] == [0, 0, 1]
    tid = outs[2]["track_id"][0]
    # coast: reported (at its prediction) for the first 4 misses, gone at the 5th
    coast = [tr.step(np.zeros((0, 2)), 0.1 * (3 + k)) for k in range(5)]
    assert [len(o) for o in coast] == [1, 1, 1, 1, 0]
    assert all(o["coasting"][0] and o["track_id"][0] == tid for o in coast[:4])
    assert coast[0]["x"][0] > outs[2]["x"][0]             # predicted forward
    quiet = Tracker(output_coasting=False)
    for k in range(3):
        quiet.step(np.array([[50.0 + 2 * k, 0.0]]), 0.1 * k)
    assert len(quiet.step(np.zeros((0, 2)), 0.3)) == 0


def test_two_crossing_targets_keep_their_ids():
    tr = Tracker()
    ids = {}
    for k in range(40):
        t = 0.1 * k
        a = [50.0 + 15 * t, -2.0 + 1.0 * t]          # drifts left
        b = [52.0 + 15 * t, 2.0 - 1.0 * t]           # drifts right; paths cross at t=2
        out = tr.step(np.array([a, b]), t)
        for row in out:
            da = math.hypot(row["x"] - a[0], row["y"] - a[1])
            db = math.hypot(row["x"] - b[0], row["y"] - b[1])
            key = "a" if da < db else "b"
            ids.setdefault(key, set()).add(int(row["track_id"]))
    assert ids["a"] == {min(ids["a"])} and ids["b"] == {min(ids["b"])}
    assert ids["a"] != ids["b"]


@pytest.mark.parametrize("method", detector.METHODS)
def test_every_method_runs_on_empty_and_500_point_frames(method, rng):
    det = detector.make(method, DetectorParams(tunnel=CURVED))
    res = det.process(np.zeros((0, 3)), 0.0)
    assert len(res.is_ghost) == 0 and len(res.tracks) == 0
    for k in range(1, 4):
        pts = np.column_stack([rng.uniform(40, 360, 500), rng.uniform(-8, 40, 500),
                               rng.uniform(-25, 25, 500)])
        res = det.process(pts, 0.1 * k)
        assert res.corrected.shape == (500, 2) and res.is_ghost.shape == (500,)
        assert res.is_ghost.any() and (~res.is_ghost).any()
        assert res.tracks.dtype == detector.TRACK_DTYPE


def test_nan_points_dropped_and_counted_time_must_not_go_back():
    det = detector.make("mmtunnel")
    pts = np.array([[100.0, -2.0, 10.0], [np.nan, 1.0, 3.0], [100.5, -2.2, 10.0],
                    [101.0, np.inf, 1.0]])
    res = det.process(pts, 1.0)
    assert res.dropped == 2
    assert np.isnan(res.corrected[1]).all() and np.isnan(res.corrected[3]).all()
    assert np.isfinite(res.corrected[0]).all()
    with pytest.raises(ValueError, match=r"time went backwards: t=0\.5 after t=1\.0"):
        det.process(pts, 0.5)


def test_points_beyond_the_model_are_labelled_not_corrected():
    det = detector.make("mmtunnel", DetectorParams(tunnel=DetectorTunnel(x_range=(0.0, 300.0))))
    pts = np.array([[400.0, -7.0, 5.0], [400.0, -2.0, 5.0], [200.0, -7.0, 5.0]])
    res = det.process(pts, 0.0)
    np.testing.assert_array_equal(res.is_ghost, [True, False, True])
    assert np.isnan(res.corrected[0]).all()                  # ghost beyond: uncorrected
    np.testing.assert_allclose(res.corrected[1], [400.0, -2.0])


def test_unknown_method_and_params_roundtrip():
    with pytest.raises(ValueError, match=r"unknown detector method 'mmtunel'.*'mmtunnel'"):
        detector.make("mmtunel")
    p = DetectorParams(tunnel=CURVED, radar=DetectorRadar(500.0, 1.0, 5.1, math.pi),
                       algorithm=Algorithm(use_predictions=True, min_samples=2))
    assert DetectorParams.from_toml(p.to_toml()) == p
    with pytest.raises(ValueError, match=r"unknown key 'd_clus'.*did you mean 'd_clu'"):
        DetectorParams.from_dict({"algorithm": {"d_clus": 3.0}})
    with pytest.raises(ValueError, match=r"Algorithm\.d_max_m must be a finite number > 0"):
        Algorithm(d_max_m=-1.0)


def test_a_ghost_of_an_occluded_car_is_restored_into_the_lanes():
    """End to end on hand-made points: direct points of a car, then only its roof
    ghost; the corrected ghost lands within a metre of the car."""
    model = build_model(PAPER, ALGO)
    det = detector.make("mmtunnel", DetectorParams(tunnel=PAPER))
    for k in range(5):
        x = 100.0 + 2.0 * k
        det.process(np.array([[x, -2.0, 20.0], [x + 0.5, -1.6, 20.0]]), 0.1 * k)
    # sector 5 image of a roof point of the car, made by the independent image method
    T, G = _image_ghost(model, 1, -1, 5, 2.0, 10.0 + 2.0 * 5 - 0.0, ALGO.h_car_m)
    res = det.process(np.array([[G[0], G[1], 20.0]]), 0.5)
    assert res.is_ghost[0]
    assert np.hypot(*(res.corrected[0] - T)) < 1.0


def test_direct_first_centres_ignore_corrected_ghosts_where_direct_points_exist():
    from detector.clustering import cluster_centres
    x = np.array([100.0, 101.0, 100.5, 100.5, 100.5, 200.0, 202.0])
    y = np.array([-2.0, -2.0, 0.0, 0.0, 0.0, 1.0, 2.0])
    labels = np.array([0, 0, 0, 0, 0, 1, 1])
    corrected = np.array([False, False, True, True, True, True, True])
    mean, _ = cluster_centres(x, y, labels)
    assert mean[0] == pytest.approx([100.5, -0.8])           # pulled 1.2 m sideways
    direct, _ = cluster_centres(x, y, labels, corrected)
    assert direct[0] == pytest.approx([100.5, -2.0])         # its direct points only
    assert direct[1] == pytest.approx([201.0, 1.5])          # ghosts only: their mean
    with pytest.raises(ValueError, match=r"Algorithm\.centre must be one of mean, direct"):
        Algorithm(centre="median")


def test_direct_first_changes_only_clusters_that_mix_both_kinds():
    """Pipeline: a car seen directly plus its (biased) corrected ghost; the default
    mean moves towards the ghost, "direct" keeps the direct points' place; raw is
    untouched by the option (it corrects nothing)."""
    model = build_model(PAPER, ALGO)
    T, G = _image_ghost(model, 1, -1, 5, 2.0, 30.0, 2.5)      # a scatterer 1 m above H_car
    frame = np.array([[T[0], T[1], 20.0], [G[0], G[1], 20.0]])
    out = {}
    for centre in ("mean", "direct"):
        for method in ("mmtunnel", "raw"):
            det = detector.make(method, DetectorParams(tunnel=PAPER,
                                                       algorithm=Algorithm(centre=centre)))
            for k in range(4):
                res = det.process(frame, 0.1 * k)
            out[centre, method] = res
    ghost = out["mean", "mmtunnel"].corrected[1]
    assert np.hypot(*(ghost - T)) > 0.3                        # the height error shows
    mean_y = out["mean", "mmtunnel"].tracks["y"][0]
    direct_y = out["direct", "mmtunnel"].tracks["y"][0]
    assert abs(direct_y - T[1]) < 1e-6 < abs(mean_y - T[1])
    assert np.array_equal(out["mean", "raw"].tracks["y"], out["direct", "raw"].tracks["y"])
