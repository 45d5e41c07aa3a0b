"""The truth-assisted oracles (twin.oracle): each replaces exactly its stage of the
mmtunnel pipeline, and the fully truth-assisted chain inverts the radar's multipath
geometry - an end-to-end check of Eq. 5-13 against the radar model's image method."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import detector
from detector.correction import candidates, label_ghosts
from radar_model import Radar, RadarSpec, placement_pose
from radar_model.constants import FACET_MAX_ERROR_M
from sumo_networks import preset
from twin.bridge import detector_params
from twin.oracle import ORACLES, Oracle, true_sector

from helpers import PRE14, states, vehicle


def frame(name="straight", ideal=True, clutter=0.0, seed=1):
    """One radar frame of three vehicles (a car in each lane, a box truck), its truth
    rows, the (n, 3) points and the detector's parameters."""
    spec = preset(name)
    pose = placement_pose(spec, "entrance", 5.1)
    radar = Radar(spec, RadarSpec(measurement="points", ideal=ideal, clutter_per_frame=clutter),
                  pose, seed=seed)
    st = states(vehicle("a", "car", spec, 120.0, -1.8), vehicle("b", "box_truck", spec, 200.0, 1.8),
                vehicle("c", "car", spec, 80.0, 1.8), vehicle("d", "suv", spec, 260.0, -1.8))
    p = radar.frame(st, 0.0).points
    return p, np.column_stack([p["x"], p["y"], p["v_d"]]), detector_params(spec, pose), radar


def errors(res, p, mask):
    return np.hypot(res.corrected[mask, 0] - p["sx"][mask], res.corrected[mask, 1] - p["sy"][mask])


def test_the_fully_truth_assisted_chain_puts_every_wall_ghost_on_its_scatterer():
    # true height + true sector + the truth surface's resolution: Eq. 5-13 then invert
    # the radar model's mirror images (its own facets, E_c <= 0.25 m each), so every
    # ghost of a wall bounce lands within the two chord errors of its scatterer
    p, pts, params, _ = frame()
    res = Oracle("chain", params, stages={"height", "sector", "resolution"}).process(pts, 0.0, p)
    wall = res.is_ghost & (p["facet"] >= 0) & (p["order"] >= 2)
    assert wall.sum() >= 20
    e = errors(res, p, wall)
    assert np.isfinite(e).all()
    assert e.max() < 2 * FACET_MAX_ERROR_M
    # the paper's detector alone is metres off on the same ghosts (what the budget measures)
    mm = detector.make("mmtunnel", params).process(pts, 0.0)
    assert np.nanmedian(errors(mm, p, wall)) > 4 * np.median(e)


def test_oracle_moves_every_correctable_ghost_onto_its_scatterer_and_drops_clutter():
    p, pts, params, _ = frame(ideal=False, clutter=20.0)
    res = Oracle("oracle", params).process(pts, 0.0, p)
    ghost, in_model, *_ = label_ghosts(detector.make("mmtunnel", params).model, pts[:, 0], pts[:, 1])
    assert np.array_equal(res.is_ghost, ghost)                      # the paper's labelling
    veh = p["vehicle_id"] != ""
    g = ghost & in_model & veh
    assert g.sum() >= 10 and (ghost & ~veh).sum() >= 3
    assert np.array_equal(res.corrected[g], np.column_stack([p["sx"][g], p["sy"][g]]))
    assert np.isnan(res.corrected[ghost & ~veh]).all()                # clutter off the lanes
    assert np.array_equal(res.corrected[~ghost], pts[~ghost, :2])     # in-lane points as they are


def test_oracle_all_also_moves_in_lane_ghosts_and_oracle_does_not():
    p, pts, params, _ = frame()
    inlane_ghost = ~Oracle("oracle", params).process(pts, 0.0, p).is_ghost & (p["order"] >= 2)
    assert inlane_ghost.sum() >= 3
    one = Oracle("oracle", params).process(pts, 0.0, p)
    all_ = Oracle("oracle_all", params).process(pts, 0.0, p)
    assert np.array_equal(one.corrected[inlane_ghost], pts[inlane_ghost, :2])
    assert all_.is_ghost[inlane_ghost].all()
    direct_inlane = ~one.is_ghost & (p["order"] == 1)
    assert direct_inlane.sum() >= 5 and not all_.is_ghost[direct_inlane].any()
    assert np.array_equal(all_.corrected[inlane_ghost],
                          np.column_stack([p["sx"], p["sy"]])[inlane_ghost])


def _same_outside_ghosts(a, b):
    assert np.array_equal(a.is_ghost, b.is_ghost)
    n = ~a.is_ghost
    assert np.array_equal(a.corrected[n], b.corrected[n], equal_nan=True)


@pytest.mark.parametrize("name", ["oracle_height", "oracle_sector", "oracle_resolution",
                                  "oracle_segment"])
def test_a_correction_stage_oracle_changes_only_the_ghosts_corrections(name):
    p, pts, params, _ = frame("curved")
    mm = detector.make("mmtunnel", params).process(pts, 0.0)
    res = Oracle(name, params).process(pts, 0.0, p)
    _same_outside_ghosts(res, mm)
    changed = ~np.isclose(res.corrected, mm.corrected, equal_nan=True).all(axis=1)
    assert changed.any() and res.is_ghost[changed].all()


def test_the_cluster_oracle_changes_nothing_before_clustering_and_groups_by_vehicle():
    p, pts, params, _ = frame(ideal=False, clutter=20.0)
    mm = detector.make("mmtunnel", params).process(pts, 0.0)
    o = Oracle("oracle_cluster", params)
    res = o.process(pts, 0.0, p)
    assert np.array_equal(res.is_ghost, mm.is_ghost)
    assert np.array_equal(res.corrected, mm.corrected, equal_nan=True)
    o._truth = p
    rows = np.arange(len(p))
    labels = o._cluster(None, None, None, rows)
    vid = p["vehicle_id"]
    assert (labels[vid == ""] == -1).all()
    for v in np.unique(vid[vid != ""]):                       # one label per vehicle
        assert len(np.unique(labels[vid == v])) == 1
    assert len(np.unique(labels[vid != ""])) == len(np.unique(vid[vid != ""]))


def test_the_height_oracle_is_mmtunnel_with_the_true_height_as_h_car():
    # an independent route: with every scatterer at 0.7 m it must equal mmtunnel with
    # H_car = 0.7 m; with every scatterer at the Algorithm's H_car, mmtunnel itself
    p, pts, params, _ = frame("curved")
    for h in (0.7, params.algorithm.h_car_m):
        q = p.copy()
        q["sz"] = h
        want = detector.make("mmtunnel", replace(params, algorithm=replace(
            params.algorithm, h_car_m=h))).process(pts, 0.0)
        got = Oracle("oracle_height", params).process(pts, 0.0, q)
        assert np.array_equal(got.corrected, want.corrected, equal_nan=True)


def test_the_height_oracle_gives_each_ghost_its_own_scatterers_height():
    # ghost by ghost: Eq. 5-15 for that ghost alone with H_car = its true height, and
    # (first frame, no anchors) the least-L1-L2 candidate is the corrected point
    p, pts, params, _ = frame("straight")
    p = p.copy()      # a distinct height for every point, so no two ghosts share one
    p["sz"] = np.random.default_rng(3).uniform(0.3, 2.5, len(p))
    res = Oracle("oracle_height", params).process(pts, 0.0, p)
    m = detector.make("mmtunnel", params).model
    ghost, in_model, seg, _, lat = label_ghosts(m, pts[:, 0], pts[:, 1])
    rows = np.flatnonzero(ghost & in_model & (p["vehicle_id"] != ""))
    checked = 0
    for r in rows:
        algo = replace(params.algorithm, h_car_m=float(p["sz"][r]))
        ig, _, _, tx, ty, lp = candidates(m, params.radar, algo, pts[r:r + 1, 0],
                                          pts[r:r + 1, 1], seg[r:r + 1], lat[r:r + 1])
        if len(ig) == 0:
            assert np.isnan(res.corrected[r]).all()
            continue
        k = int(np.argmin(lp))
        assert res.corrected[r] == pytest.approx([tx[k], ty[k]], abs=1e-9)
        checked += 1
    assert checked >= 10


def test_the_resolution_oracle_models_the_tunnel_as_finely_as_the_truth_surface():
    p, pts, params, radar = frame()
    o = Oracle("oracle_resolution", params)
    n_true = int(radar.facets.sector.max()) + 1
    assert o.model.n_sectors == n_true
    assert detector.make("mmtunnel", params).model.n_sectors < n_true / 4
    want = detector.make("mmtunnel", replace(params, algorithm=replace(
        params.algorithm, range_res_m=FACET_MAX_ERROR_M))).process(pts, 0.0)
    assert np.array_equal(o.process(pts, 0.0).corrected, want.corrected, equal_nan=True)


def test_in_a_straight_tunnel_the_segment_oracle_is_mmtunnel():
    # every path segment of a straight tunnel lies on one line: the bounce's segment
    # and the ghost's give the same Eq. 9 distances
    p, pts, params, _ = frame("straight")
    mm = detector.make("mmtunnel", params).process(pts, 0.0)
    res = Oracle("oracle_segment", params).process(pts, 0.0, p)
    assert np.allclose(res.corrected, mm.corrected, equal_nan=True, atol=1e-9)


def test_the_sector_oracle_takes_the_candidate_of_the_true_sector():
    p, pts, params, _ = frame("straight")
    o = Oracle("oracle_sector", params)
    res = o.process(pts, 0.0, p)
    mm = detector.make("mmtunnel", params).process(pts, 0.0)
    m = o.model
    ghost, in_model, seg, _, lat = label_ghosts(m, pts[:, 0], pts[:, 1])
    g = np.flatnonzero(ghost & in_model)
    ig, sec, _, tx, ty, _ = candidates(m, params.radar, params.algorithm, pts[g, 0], pts[g, 1],
                                       seg[g], lat[g])
    want = true_sector(m, p["qx"][g], p["qy"][g], p["qz"][g])
    taken = kept = 0
    for k, row in enumerate(g):
        mine = (ig == k) & (sec == want[k])
        if p["facet"][row] >= 0 and p["vehicle_id"][row] != "" and mine.any():
            assert res.corrected[row] == pytest.approx([tx[mine][0], ty[mine][0]], abs=1e-12)
            taken += 1
        else:   # no wall bounce, or its sector offers nothing: mmtunnel's own choice
            assert np.array_equal(res.corrected[row], mm.corrected[row], equal_nan=True)
            kept += 1
    assert taken >= 10 and kept >= 3
    # a selection oracle never changes which ghosts are corrected
    assert np.array_equal(np.isfinite(res.corrected), np.isfinite(mm.corrected))


def test_the_segment_oracle_measures_each_ghost_on_its_bounces_segment():
    # by hand: the segment holding Q, the ghost's signed distance to that segment's
    # chord as the cross product with its direction, then Eq. 5-15 and Eq. 15's choice
    p, pts, params, _ = frame("curved")
    res = Oracle("oracle_segment", params).process(pts, 0.0, p)
    m = detector.make("mmtunnel", params).model
    ghost, in_model, seg, _, lat = label_ghosts(m, pts[:, 0], pts[:, 1])
    rows = np.flatnonzero(ghost & in_model & (p["facet"] >= 0))
    moved = 0
    for r in rows:
        j = int(np.clip(m.locate(p["qx"][r:r + 1], p["qy"][r:r + 1])[0][0], 0,
                        m.n_segments - 1))
        a = m.along[j]
        dx, dy = pts[r, 0] - m.start[j, 0], pts[r, 1] - m.start[j, 1]
        n_j = a[0] * dy - a[1] * dx
        ig, _, _, tx, ty, lp = candidates(m, params.radar, params.algorithm, pts[r:r + 1, 0],
                                          pts[r:r + 1, 1], np.array([j]), np.array([n_j]))
        if len(ig) == 0:
            assert np.isnan(res.corrected[r]).all()
            continue
        k = int(np.argmin(lp))
        assert res.corrected[r] == pytest.approx([tx[k], ty[k]], abs=1e-9)
        moved += j != seg[r]
    assert moved >= 3                        # bounces on another segment than the ghost's


def test_true_sector_finds_the_sector_of_points_on_each_chord():
    _, _, params, _ = frame()
    m = detector.make("mmtunnel", params).model
    half = math.ceil(m.n_sectors / 2)
    k = np.arange(1, half + 1)
    for side in (1.0, -1.0):
        # chord midpoints of sectors 1..half, on the left (+) and right (-) side, at x = 150
        lm = 0.5 * (m.vertex_l[k - 1] + m.vertex_l[k])
        zm = 0.5 * (m.vertex_z[k - 1] + m.vertex_z[k])
        got = true_sector(m, np.full(half, 150.0), side * lm, zm)
        assert np.array_equal(got[lm > 1e-9], k[lm > 1e-9])
    assert true_sector(m, np.array([np.nan]), np.array([0.0]), np.array([0.0]))[0] == 0


def test_an_oracle_refuses_to_run_without_the_truth():
    p, pts, params, _ = frame()
    with pytest.raises(ValueError, match="needs the frame's truth"):
        Oracle("oracle", params).process(pts, 0.0)
    with pytest.raises(ValueError, match="truth rows for"):
        Oracle("oracle", params).process(pts, 0.0, p[:-1])
    with pytest.raises(ValueError, match="unknown oracle 'orcale'"):
        Oracle("orcale", params)
    assert set(ORACLES) >= {"oracle", "oracle_all"}


def _tp_fp(tracks, st, margin=1.0):
    """Confirmed tracks inside a vehicle's box grown by ``margin`` (one per vehicle)
    and the rest."""
    hit = set()
    fp = 0
    for x, y in zip(tracks["x"], tracks["y"]):
        inside = [i for i, v in enumerate(st)
                  if abs(x - v["x"]) <= v["length"] / 2 + margin
                  and abs(y - v["y"]) <= v["width"] / 2 + margin and i not in hit]
        if inside:
            hit.add(inside[0])
        else:
            fp += 1
    return len(hit), fp


@pytest.mark.parametrize("tunnel, placement, lane_n, gap", [
    ("straight", "entrance", -1.875, 70.0), ("straight", "entrance", 1.875, 90.0),
    ("public", "wall", -1.875, 70.0), ("curved", "entrance", 1.875, 80.0)])
def test_on_hand_built_frames_the_oracle_never_scores_below_ghost_removal(tunnel, placement,
                                                                        lane_n, gap):
    # the paper's Occlusion geometry: a box truck with its rear at 100 m and a car
    # ``gap`` m beyond it in the same lane, both at 15 m/s, 1.5 s of frames (ideal)
    spec = preset(tunnel)
    pose = placement_pose(spec, placement, 5.1)
    radar = Radar(spec, RadarSpec(ideal=True, **PRE14), pose, seed=1)
    params = detector_params(spec, pose)
    gr, orc = detector.make("ghost_removal", params), Oracle("oracle", params)
    for k in range(15):
        t = 0.1 * k
        s_truck = 106.0 + 15.0 * t
        st = states(vehicle("truck", "box_truck", spec, s_truck, lane_n),
                    vehicle("car", "car", spec, s_truck + 6.0 + gap + 2.25, lane_n))
        p = radar.frame(st, t).points
        pts = np.column_stack([p["x"], p["y"], p["v_d"]])
        a, b = gr.process(pts, t), orc.process(pts, t, p)
    (tp_g, fp_g), (tp_o, fp_o) = _tp_fp(a.tracks, st), _tp_fp(b.tracks, st)
    assert tp_o >= tp_g and fp_o <= fp_g
    assert tp_o == 2


def test_in_a_run_the_oracles_put_every_corrected_ghost_in_its_box(tmp_path):
    # the paper's Occlusion case in ideal mode, through SUMO, scoring and the tables
    from twin.run import run
    from twin.scenario import from_dict

    scn = from_dict({
        "name": "oracle-occlusion", "seed": 1, "duration_s": 20.0,
        "tunnel": {"preset": "straight"}, "radar": {"placement": "entrance", "ideal": True},
        "traffic": {"vehicle": [
            {"vclass": "box_truck", "lane": 0, "speed_mps": 13.9, "depart_station_m": 40.0},
            {"vclass": "car", "lane": 0, "speed_mps": 13.9, "depart_station_m": 122.0},
            {"vclass": "car", "lane": 1, "speed_mps": 15.0, "depart_station_m": 70.0}]},
        "detector": {"methods": ["ghost_removal", "mmtunnel", *ORACLES]}})
    m = run(scn, tmp_path / "r")["methods"]
    assert m["oracle"]["ghost_in_box"] == 1.0 and m["oracle_all"]["ghost_in_box"] == 1.0
    assert m["mmtunnel"]["ghost_in_box"] < 0.9
    # no more than one boundary frame apart from ghost removal (found: perfectly
    # corrected ghosts on the truck's rear face pull its track 0.4 m back across
    # the region's 50 m edge in one frame)
    assert m["oracle"]["tp"] >= m["ghost_removal"]["tp"] - 1
    assert m["oracle"]["fp"] <= m["ghost_removal"]["fp"]


def test_an_oracle_reads_the_truth_of_the_right_rows_when_points_are_dropped():
    # a non-finite point is dropped before the stages: the others keep their truth
    p, pts, params, _ = frame(ideal=False, clutter=5.0)
    bad = pts.copy()
    bad[0] = np.nan
    bad[len(bad) // 2, 1] = np.inf
    keep = np.isfinite(bad).all(axis=1)
    for name in ORACLES:
        full = Oracle(name, params).process(bad, 0.0, p)
        sub = Oracle(name, params).process(bad[keep], 0.0, p[keep])
        assert full.dropped == 2
        assert np.array_equal(full.corrected[keep], sub.corrected, equal_nan=True), name


@pytest.mark.parametrize("tunnel, placement, predictions", [
    ("straight", "entrance", None), ("curved", "exit", None), ("public", "wall", None),
    ("curved", "entrance", "flip")])
def test_with_no_stage_replaced_the_oracle_is_mmtunnel_to_the_bit(tunnel, placement,
                                                                   predictions):
    # the oracle's own frame-by-frame pipeline against the detector's batched one, over
    # 30 frames of moving mixed traffic with noise and clutter (tracks, anchors, Eq. 17)
    from helpers import traffic

    spec = preset(tunnel)
    pose = placement_pose(spec, placement, 5.1)
    radar = Radar(spec, RadarSpec(measurement="points", clutter_per_frame=3.0), pose, seed=2)
    params = detector_params(spec, pose)
    if predictions:
        params = replace(params, algorithm=replace(
            params.algorithm, use_predictions=not params.algorithm.use_predictions))
    mm, o = detector.make("mmtunnel", params), Oracle("plain", params, stages=set())
    v = traffic(spec, n=10, seed=4)
    n_ghost_frames = 0
    for k in range(30):
        st = v.copy()
        st["x"] = st["x"] + 1.5 * k
        st["s"] = st["s"] + 1.5 * k
        p = radar.frame(st, 0.1 * k).points
        pts = np.column_stack([p["x"], p["y"], p["v_d"]])
        a, b = mm.process(pts, 0.1 * k), o.process(pts, 0.1 * k, p)
        assert np.array_equal(a.is_ghost, b.is_ghost)
        assert np.array_equal(a.corrected, b.corrected, equal_nan=True)
        assert np.array_equal(a.tracks, b.tracks)
        n_ghost_frames += bool(np.isfinite(a.corrected[a.is_ghost]).any())
    assert n_ghost_frames >= 20 and len(a.tracks) >= 3
