"""mmtunnel_plus (detector.plus, issue 15): each piece on hand-made frames with
known answers, its geometry against independent computations, its batch path
against frame by frame, its parameters' errors."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import detector
from detector import Algorithm, DetectorParams, DetectorRadar, Plus, build_model
from detector.plus import PlusDetector, PlusTracker, height_sensitivity, track_split
from sumo_networks import preset
from test_detect_batch import sparse_log
from test_findings import _image_lateral
from twin.bridge import detector_tunnel

STRAIGHT = detector_tunnel(preset("straight"))
CURVED = detector_tunnel(preset("curved"))


def params(tunnel=STRAIGHT, **plus) -> DetectorParams:
    return DetectorParams(tunnel, DetectorRadar(0.0, 0.0, 5.1, 0.0), Algorithm(), Plus(**plus))


# -- the geometry ------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["straight", "curved", "public"])
def test_height_sensitivity_is_the_mirror_images(name):
    """The closed-form d dist_G2T / dH of Eq. 6-10 equals the shift of the image of a
    point across the sector's chord per metre of height over its shift per metre
    across the road (an independent reflection, tests/test_findings.py)."""
    spec = preset(name)
    model = build_model(detector_tunnel(spec), Algorithm())
    half = math.ceil(model.n_sectors / 2)
    want = []
    for s in range(1, half + 1):
        R, hc, th = spec.radius_m, spec.center_height_m, model.theta
        across = _image_lateral(R, hc, th, s, 3.0, 1.5) - _image_lateral(R, hc, th, s, 2.0, 1.5)
        up = _image_lateral(R, hc, th, s, 2.0, 2.5) - _image_lateral(R, hc, th, s, 2.0, 1.5)
        want.append(abs(up / across))
    got = height_sensitivity(model, np.arange(1, half + 1))
    finite = np.isfinite(got)
    # the crown's chord (odd N) is horizontal: Eq. 6-10 have no value there, nor a candidate
    assert finite.sum() >= half - 1
    np.testing.assert_allclose(got[finite], np.array(want)[finite], rtol=1e-9, atol=1e-9)


def test_height_sensitivity_is_the_derivative_of_the_candidates():
    """A numerical derivative of detector.correction.candidates in H_car, sector by sector."""
    p = params()
    model = build_model(p.tunnel, p.algorithm)
    from detector.correction import candidates

    gx, gy = np.full(40, 150.0), np.linspace(4.5, 12.0, 40)
    seg, _, lat = model.locate(gx, gy)
    h, dh = 1.5, 1e-4
    a0 = candidates(model, p.radar, p.algorithm, gx, gy, seg, lat, h_car=np.full(40, h))
    a1 = candidates(model, p.radar, p.algorithm, gx, gy, seg, lat, h_car=np.full(40, h + dh))
    k0 = {(g, s): y for g, s, y in zip(a0[0], a0[1], a0[4])}
    k1 = {(g, s): y for g, s, y in zip(a1[0], a1[1], a1[4])}
    both = sorted(set(k0) & set(k1))
    assert len(both) > 20
    num = np.array([abs(k1[k] - k0[k]) / dh for k in both])
    sec = np.array([k[1] for k in both])
    np.testing.assert_allclose(num, height_sensitivity(model, sec), rtol=1e-4)


def test_tangent_candidates_are_appendix_as_and_the_segments_in_a_straight_tunnel():
    """geometry = "tangent" gives the curve model's candidates (Appendix A) in the
    curved tunnel, and in a straight one the same as the path segment (Eq. 9)."""
    rng = np.random.default_rng(5)
    gx = rng.uniform(60, 340, 80)
    gy = rng.choice([-1, 1], 80) * rng.uniform(5, 10, 80)
    for tunnel in (CURVED, STRAIGHT):
        plus = PlusDetector(params(tunnel))
        ref = detector.make("curve_model", params(tunnel))
        y = gy + np.polyval(tunnel.centerline[::-1], gx)
        seg, _, lat = plus.model.locate(gx, y)
        ig, _, tx, ty, _, nominal = plus._candidates(gx, y, seg, lat)
        rg, rx, ry, _ = ref._curve_candidates(gx, y, seg, lat)
        order = np.lexsort((rx, rg))
        mine = np.lexsort((tx, ig))
        np.testing.assert_array_equal(ig[mine], rg[order])
        np.testing.assert_allclose(tx[mine], rx[order], atol=1e-9)
        np.testing.assert_allclose(ty[mine], ry[order], atol=1e-9)
        assert nominal.all()
    seg_plus = PlusDetector(params(STRAIGHT, geometry="segment"))
    seg, _, lat = seg_plus.model.locate(gx, gy)
    a = seg_plus._candidates(gx, gy, seg, lat)
    b = PlusDetector(params(STRAIGHT))._candidates(gx, gy, seg, lat)
    for u, w in zip(a[:4], b[:4]):
        np.testing.assert_allclose(np.sort(u), np.sort(w), atol=1e-6)


def test_heights_add_candidates_and_only_h_car_is_nominal():
    det = PlusDetector(params(heights_m=(0.75, 1.5, 3.0)))
    gx, gy = np.array([150.0, 200.0]), np.array([7.0, -8.0])
    seg, _, lat = det.model.locate(gx, gy)
    ig, sec, tx, ty, lp, nominal = det._candidates(gx, gy, seg, lat)
    one = PlusDetector(params())._candidates(gx, gy, seg, lat)
    assert nominal.sum() == len(one[0]) and len(ig) > len(one[0])
    np.testing.assert_allclose(np.sort(tx[nominal]), np.sort(one[2]))


# -- track-guided splitting ------------------------------------------------------------

def test_track_split_between_the_tracks_a_cluster_reaches():
    # one DBSCAN cluster (label 0) over two queued cars 7 m apart, a lone cluster (1)
    # near a single track, and a noise point (-1)
    px = np.array([100.0, 101.0, 102.5, 105.0, 107.5, 108.5, 150.0, 151.0, 130.0])
    py = np.zeros(9)
    labels = np.array([0, 0, 0, 0, 0, 0, 1, 1, -1])
    pred = np.array([[101.0, 0.0], [108.0, 0.0], [150.5, 0.0]])
    out = track_split(labels, px, py, pred, d_max=4.0)
    # 100-102.5 and 105 (4 m from 101, 3 m from 108: the nearer) and 107.5-108.5
    np.testing.assert_array_equal(out, [0, 0, 0, 2, 2, 2, 1, 1, -1])
    # one prediction only, or none within d_max: nothing changes
    np.testing.assert_array_equal(track_split(labels, px, py, pred[:1], 4.0), labels)
    np.testing.assert_array_equal(track_split(labels, px, py, pred + [0, 10.0], 4.0), labels)
    np.testing.assert_array_equal(track_split(labels, px, py, np.zeros((0, 2)), 4.0), labels)


# -- the tracker's rules for ghost-only clusters ----------------------------------------

def _tracker(**kw):
    a = Algorithm()
    return PlusTracker(a.gate_m, a.confirm_hits, a.max_misses, a.accel_noise, a.meas_noise_m,
                       a.output_coasting, **kw)


def test_a_ghost_only_cluster_near_a_track_starts_none_and_far_from_it_updates_none():
    tr = _tracker(ghost_gate=4.0)
    for k in range(3):
        tr.advance_two(np.array([[100.0, 0.0]]), np.zeros((0, 2)), 0.1 * k)
    assert len(tr.x) == 1 and tr.confirmed.all() and tr.direct.all()
    # a direct cluster on the track and a ghost-only one 3 m off: no new track
    tr.advance_two(np.array([[100.0, 0.0]]), np.array([[103.0, 0.0]]), 0.3)
    assert len(tr.x) == 1
    # 6 m off: a new, tentative, ghost-only track
    tr.advance_two(np.array([[100.0, 0.0]]), np.array([[106.0, 0.0]]), 0.4)
    assert len(tr.x) == 2 and not tr.direct[1] and not tr.confirmed[1]
    # a ghost-only cluster 6 m from a coasting track does not update it (the direct
    # gate, 8 m, would)
    t2 = _tracker(ghost_gate=4.0)
    for k in range(3):
        t2.advance_two(np.array([[100.0, 0.0]]), np.zeros((0, 2)), 0.1 * k)
    t2.advance_two(np.zeros((0, 2)), np.array([[100.0, 6.0]]), 0.3)
    assert t2.misses[0] == 1 and len(t2.x) == 2
    t3 = _tracker(ghost_gate=None)
    for k in range(3):
        t3.advance_two(np.array([[100.0, 0.0]]), np.zeros((0, 2)), 0.1 * k)
    t3.advance_two(np.zeros((0, 2)), np.array([[100.0, 6.0]]), 0.3)
    assert t3.misses[0] == 0 and len(t3.x) == 1


@pytest.mark.parametrize("need", [3, 6])
def test_a_ghost_only_track_is_reported_after_ghost_confirm_hits(need):
    tr = _tracker(ghost_confirm=need)
    shown = []
    for k in range(8):
        ids, _, _ = tr.advance_two(np.zeros((0, 2)), np.array([[100.0 + 1.5 * k, 0.0]]), 0.1 * k)
        shown.append(len(ids))
    assert shown == [0] * (need - 1) + [1] * (9 - need)
    # a track born of a direct cluster keeps the ordinary 3
    tr = _tracker(ghost_confirm=need)
    got = [len(tr.advance_two(np.array([[100.0 + 1.5 * k, 0.0]]), np.zeros((0, 2)),
                              0.1 * k)[0]) for k in range(4)]
    assert got == [0, 0, 1, 1]


def test_the_motion_check_holds_back_a_ghost_only_track_moving_across_the_road():
    det = PlusDetector(params(motion_check=True))
    tr = det.tracker
    across = [len(tr.advance_two(np.zeros((0, 2)), np.array([[150.0, -3.0 + 1.0 * k]]),
                                 0.1 * k)[0]) for k in range(6)]
    assert across == [0] * 6
    det = PlusDetector(params(motion_check=True))
    along = [len(det.tracker.advance_two(np.zeros((0, 2)), np.array([[150.0 + 2.0 * k, -2.0]]),
                                         0.1 * k)[0]) for k in range(6)]
    assert along[-1] == 1
    assert det._along_road(np.array([[150.0, 0.0, 20.0, 3.0], [150.0, 0.0, 3.0, 20.0],
                                     [150.0, 0.0, -20.0, -1.0]])).tolist() == [True, False, True]


# -- evidence gating and conditioning on a hand-made frame -----------------------------

def _frame(p):
    """A ghost behind the left wall (its candidates 1.2-1.9 m left of the axis), and
    three direct points around its path-loss
    candidate (same v_d): the ghost, its candidate and the frame."""
    det = PlusDetector(p)
    gx, gy = np.array([150.0]), np.array([9.0])
    seg, _, lat = det.model.locate(gx, gy)
    ig, sec, tx, ty, lp, _ = det._candidates(gx, gy, seg, lat)
    best = int(np.argmin(lp))
    c = np.array([tx[best], ty[best]])
    # not centred on c (their mean is 0.4 m ahead and 0.2 m left of it): a weight shows
    direct = c + np.array([[-0.2, 0.5], [0.4, -0.1], [1.0, 0.2]])
    pts = np.vstack([np.column_stack([direct, np.full(3, -15.0)]), [[150.0, 9.0, -15.0]]])
    return pts, c, int(sec[best]), direct.mean(axis=0)


def _three_frames(p, pts):
    det = PlusDetector(p)
    for k in range(3):
        res = det.process(pts, 0.1 * k)
    return res


def test_an_explained_ghost_is_support_and_never_moves_the_cluster():
    p = params(anchors="detections")
    pts, _, _, centre = _frame(p)
    res = _three_frames(p, pts)
    assert res.is_ghost.tolist() == [False, False, False, True]
    assert np.isnan(res.corrected[3]).all()                 # not used: support only
    assert len(res.tracks) == 1
    np.testing.assert_allclose([res.tracks["x"][0], res.tracks["y"][0]], centre, atol=1e-9)


def test_an_unexplained_ghost_weighs_by_its_conditioning():
    p = params(anchors="detections", explain=False)
    pts, c, sector, _ = _frame(p)
    model = build_model(p.tunnel, p.algorithm)
    s = float(height_sensitivity(model, [sector])[0])
    w = 1.0 / (1.0 + (s * p.plus.height_sigma_m / p.algorithm.meas_noise_m) ** 2)
    want = (pts[:3, :2].sum(axis=0) + w * c) / (3 + w)
    res = _three_frames(p, pts)
    np.testing.assert_allclose(res.corrected[3], c, atol=1e-12)
    np.testing.assert_allclose([res.tracks["x"][0], res.tracks["y"][0]], want, atol=1e-9)
    assert 0 < w < 1
    assert np.hypot(*(want - pts[:3, :2].mean(axis=0))) > 0.01      # the weight is visible
    # without conditioning the ghost beside direct points counts 0 ("direct" centre)
    p0 = params(anchors="detections", explain=False, conditioning=False)
    res = _three_frames(p0, pts)
    np.testing.assert_allclose([res.tracks["x"][0], res.tracks["y"][0]],
                               pts[:3, :2].mean(axis=0), atol=1e-9)


def test_an_occluded_vehicle_is_found_from_its_ghost_alone():
    """A ghost with no direct point anywhere: a ghost-only cluster at its candidate,
    reported after three frames (the ordinary rule) as a track there."""
    p = params(anchors="detections")
    pts, c, _, _ = _frame(p)
    res = _three_frames(p, pts[3:])
    assert len(res.tracks) == 1
    np.testing.assert_allclose([res.tracks["x"][0], res.tracks["y"][0]], c, atol=1e-9)


# -- the batch path, the interface, the parameters ---------------------------------------

@pytest.mark.parametrize("tunnel", [STRAIGHT, CURVED])
def test_process_frames_is_process_frame_by_frame(tunnel):
    log = sparse_log(frames=150, seed=11)
    xyz = log[["x", "y", "v_d"]].to_numpy()
    frames = log["frame"].to_numpy()
    bounds = np.r_[0, np.flatnonzero(np.diff(frames)) + 1, len(frames)]
    times = log["t"].to_numpy()[bounds[:-1]]
    a, b = detector.make("mmtunnel_plus", params(tunnel)), \
        detector.make("mmtunnel_plus", params(tunnel))
    want = [a.process(xyz[i:j], float(t)) for i, j, t in zip(bounds[:-1], bounds[1:], times)]
    got = [b.process_frames(xyz[bounds[f]:bounds[g]], bounds[f:g + 1] - bounds[f], times[f:g])
           for f, g in ((0, 60), (60, 61), (61, 150))]
    np.testing.assert_array_equal(np.concatenate([r.tracks for r in got]),
                                  np.concatenate([w.tracks for w in want]))
    np.testing.assert_array_equal(np.concatenate([r.corrected for r in got]),
                                  np.concatenate([w.corrected for w in want]))
    assert sum(len(w.tracks) for w in want) > 100


def test_plus_parameters_round_trip_and_bad_values_name_the_field():
    p = params(geometry="segment", heights_m=(1.0, 2.0), max_sensitivity=3.0)
    assert DetectorParams.from_toml(p.to_toml()) == p
    assert DetectorParams.from_toml(params().to_toml()) == params()     # inf round-trips
    for bad, msg in ((dict(geometry="curve"), r"Plus\.geometry must be one of tangent, "
                                               r"segment, got 'curve'"),
                     (dict(anchors="previous"), r"Plus\.anchors must be one of"),
                     (dict(ghost_confirm_hits=0), r"Plus\.ghost_confirm_hits must be an integer"),
                     (dict(height_sigma_m=-1.0), r"Plus\.height_sigma_m must be"),
                     (dict(heights_m=(1.0, math.nan)), r"Plus\.heights_m must be"),
                     (dict(max_heading_deg=0.0), r"Plus\.max_heading_deg must be in"),
                     (dict(max_sensitivity=0.0), r"Plus\.max_sensitivity must be")):
        with pytest.raises(ValueError, match=msg):
            Plus(**bad)
    for bad, msg in ((dict(heights_m=1.5), r"Plus\.heights_m must be a list"),
                     (dict(heights_m="15"), r"Plus\.heights_m must be a list"),
                     (dict(heights_m=(1.0, 1.0)), r"must not repeat a height"),
                     (dict(height_sigma_m=True), r"Plus\.height_sigma_m must be a number"),
                     (dict(height_sigma_m=1e308), r"in \[0, 30\] m"),
                     (dict(max_sensitivity=True), r"Plus\.max_sensitivity must be"),
                     (dict(split=1), r"Plus\.split must be true or false")):
        with pytest.raises(ValueError, match=msg):
            Plus(**bad)
    assert Plus(height_sigma_m=np.float32(0.5), ghost_confirm_hits=np.int64(4)).ghost_confirm_hits == 4
    with pytest.raises(ValueError, match=r"Plus\.heights_m: 20 m is above the tunnel's crown"):
        params(heights_m=(1.5, 20.0))
    with pytest.raises(ValueError, match=r"\[plus\] unknown key 'splt' \(did you mean 'split'"):
        DetectorParams.from_dict({"plus": {"splt": True}})
    with pytest.raises(ValueError, match=r"unknown table \[pluss\]"):
        DetectorParams.from_dict({"pluss": {}})


def test_make_builds_it_and_rejects_a_near_miss():
    assert isinstance(detector.make("mmtunnel_plus"), PlusDetector)
    assert "mmtunnel_plus" in detector.METHODS and "mmtunnel_plus" not in detector.PAPER_METHODS
    with pytest.raises(ValueError, match=r"did you mean 'mmtunnel_plus'"):
        detector.make("mmtunnel_pls")


def test_explain_is_eq_18s_distance_to_a_direct_point():
    """Explained exactly when a candidate lies within d_clu of a direct point in Eq. 18's
    features: along the road that is d_clu / sqrt(0.5) = 5.66 m."""
    p = params(anchors="detections")
    pts, c, _, _ = _frame(p)
    reach = p.algorithm.d_clu / math.sqrt(p.algorithm.weights[1])
    for along, used in ((0.97 * reach, False), (1.03 * reach, True)):
        # one direct point only, straight ahead of the candidate along the road
        frame = np.vstack([[c[0] + along, c[1], -15.0], pts[3]])
        det = PlusDetector(p)
        res = det.process(frame, 0.0)
        assert np.isfinite(res.corrected[1]).all() == used, along


def test_eq_17_fuses_with_the_candidate_nearest_an_anchor_within_d_max():
    det = PlusDetector(params(anchors="detections", explain=False))
    gx, gy = np.array([150.0]), np.array([9.0])
    seg, _, lat = det.model.locate(gx, gy)
    gi, sec, tx, ty, lp, _ = det._candidates(gx, gy, seg, lat)
    pl = int(np.argmin(lp))
    other = int(np.argmax(np.hypot(tx - tx[pl], ty - ty[pl])))
    assert other != pl
    empty = np.zeros((0, 3))
    for offset, fused in ((0.9, True), (1.1, False)):
        # an anchor d_max x offset beside the other candidate, away from the path-loss one
        away = np.array([tx[other] - tx[pl], ty[other] - ty[pl]])
        away /= np.hypot(*away)
        det._previous = np.array([[tx[other], ty[other]]]) + offset * det.params.algorithm.d_max_m * away
        loc, pos, w = det._ghosts_of_frame(0.0, np.zeros(0, int), empty, gx, gy, seg, lat,
                                           np.array([-15.0]))
        want = (0.5 * (np.array([tx[pl], ty[pl]]) + [tx[other], ty[other]]) if fused
                else np.array([tx[pl], ty[pl]]))
        np.testing.assert_allclose(pos[0], want, atol=1e-12)
        # the weight is the path-loss candidate's sector's
        assert w[0] == det._weight[sec[pl]]


def test_a_ghosts_weight_is_its_own_candidates_sector():
    """Two ghosts in a frame (the second's candidate rows come after the first's): each
    gets the weight of the sector of its own path-loss candidate."""
    det = PlusDetector(params(anchors="detections", explain=False))
    gx, gy = np.array([150.0, 220.0]), np.array([9.0, -10.0])
    seg, _, lat = det.model.locate(gx, gy)
    gi, sec, tx, ty, lp, _ = det._candidates(gx, gy, seg, lat)
    loc, pos, w = det._ghosts_of_frame(0.0, np.zeros(0, int), np.zeros((0, 3)), gx, gy, seg,
                                       lat, np.array([-15.0, -15.0]))
    assert loc.tolist() == [0, 1]
    for g in (0, 1):
        rows = np.flatnonzero(gi == g)
        best = rows[np.argmin(lp[rows])]
        np.testing.assert_allclose(pos[g], [tx[best], ty[best]])
        assert w[g] == det._weight[sec[best]]
    assert len(set(w.tolist())) == 2


def test_a_cluster_with_one_direct_point_is_a_direct_cluster():
    det = PlusDetector(params(conditioning=False))
    x = np.array([150.0])
    y = np.array([0.5])
    feat = np.array([[0.5, 150.0 * math.sqrt(0.5), -30.0]])
    cd, co = det._clusters(0.0, np.array([0]), x, y, feat, np.array([[151.0, 0.6]]),
                           np.array([0.5]), np.array([-15.0]))
    np.testing.assert_allclose(cd, [[150.0, 0.5]])                  # the ghost weighs 0
    assert len(co) == 0
    det = PlusDetector(params(conditioning=True))
    cd, co = det._clusters(0.0, np.array([0]), x, y, feat, np.array([[151.0, 0.6]]),
                           np.array([0.5]), np.array([-15.0]))
    np.testing.assert_allclose(cd, [[(150.0 + 0.5 * 151.0) / 1.5, (0.5 + 0.5 * 0.6) / 1.5]])
    assert len(co) == 0


def _confirmed_pair(det, gap=7.0):
    """Two queued cars' tracks, confirmed over three frames of separate clusters."""
    for k in range(3):
        pts = np.array([[150.0 + 1.5 * k, -2.0, -15.0], [150.0 + gap + 1.5 * k, -2.0, -15.0]])
        det.process(pts, 0.1 * k)
    assert det.tracker.confirmed.sum() == 2


def test_the_detector_splits_a_merged_queue_between_its_confirmed_tracks():
    """Points that bridge two queued cars make one DBSCAN cluster; the split keeps both
    tracks matched (without it one coasts and is dropped after max_misses)."""
    bridge = np.array([[154.5, -2.0, -15.0], [156.8, -2.0, -15.0], [158.5, -2.0, -15.0],
                       [161.5, -2.0, -15.0]])
    for split, kept in ((True, 2), (False, 1)):
        det = PlusDetector(params(split=split))
        _confirmed_pair(det)
        for k in range(3, 3 + det.params.algorithm.max_misses + 1):
            res = det.process(bridge + [1.5 * (k - 3), 0, 0], 0.1 * k)
        assert len(res.tracks) == kept
        assert (res.tracks["coasting"] == False).all()          # noqa: E712


def test_the_split_uses_only_confirmed_tracks():
    det = PlusDetector(params())
    _confirmed_pair(det)
    # a third, tentative track between them (one hit)
    det.tracker.advance_two(np.zeros((0, 2)), np.zeros((0, 2)), 0.3)
    det.tracker._spawn_flagged(np.array([[158.0, -2.0]]), True)
    x = np.array([155.0, 157.0, 159.5, 162.0])
    y = np.full(4, -2.0)
    _, s, n = det.model.locate(x, y)
    from detector.clustering import scaled_features
    feat = scaled_features(n, s, np.full(4, -15.0), det.params.algorithm.weights)
    cd, _ = det._clusters(0.4, np.arange(4), x, y, feat, np.zeros((0, 2)), np.zeros(0),
                          np.zeros(0))
    assert len(cd) == 2                 # split in two (the confirmed pair), not in three


def test_anchors_are_every_tracks_prediction_or_the_reported_ones():
    det = PlusDetector(params())
    det.process(np.array([[150.0, -2.0, -15.0]]), 0.0)              # one tentative track
    assert len(det._anchors(0.1)) == 1 and not det.tracker.confirmed.any()
    det = PlusDetector(params(anchors="detections"))
    det.process(np.array([[150.0, -2.0, -15.0]]), 0.0)
    assert len(det._anchors(0.1)) == 0


def test_min_samples_noise_frames_give_no_cluster():
    p = DetectorParams(STRAIGHT, DetectorRadar(0.0, 0.0, 5.1, 0.0), Algorithm(min_samples=2),
                       Plus())
    for conditioning in (True, False):
        det = PlusDetector(dataclasses.replace(p, plus=Plus(conditioning=conditioning)))
        assert len(det.process(np.array([[150.0, 0.5, -15.0]]), 0.0).tracks) == 0
        assert len(det.process(np.array([[150.0, 0.5, -15.0], [150.0, 9.0, -15.0],
                                         [np.nan, 0.0, 0.0]]), 0.1).tracks) == 0


def test_a_ghost_only_cluster_next_to_one_spawned_this_frame_starts_none():
    tr = _tracker(ghost_gate=4.0)
    tr.advance_two(np.array([[100.0, 0.0]]), np.array([[102.0, 0.0], [103.0, 1.0],
                                                         [110.0, 0.0], [111.0, 0.5]]), 0.0)
    np.testing.assert_allclose(tr.x[:, :2], [[100.0, 0.0], [110.0, 0.0]])
    assert tr.direct.tolist() == [True, False]
