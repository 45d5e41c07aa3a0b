"""Known values of the ghost correction (mmTunnel Section 2.4): Eq. 14-15's path
lengths from a 3D image method written here, Eq. 15-17's choices on hand-made
candidate tables, and the candidates' bookkeeping (sides, sectors, crossing test)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from detector import Algorithm, DetectorRadar, DetectorTunnel, build_model
from detector.correction import candidates, label_ghosts, path_length_product, select

ALGO = Algorithm()
#: a straight tunnel whose axis is turned by atan(0.12) ~ 6.8 deg from x: along and
#: left are not the tunnel frame's axes, so a swapped component shows
TILTED = DetectorTunnel(centerline=(3.0, 0.12, 0.0, 0.0), x_range=(0.0, 400.0))


def _facet_plane(model, seg, side, sector):
    """Point and unit normal (3D, tunnel frame) of sector ``sector`` (1-based) of
    ``side``'s wall along segment ``seg``, from the circle's vertex angles."""
    R, hc = model.tunnel.radius_m, model.tunnel.center_height_m
    psi = np.array([sector - 1, sector]) * model.theta - math.asin(hc / R)
    p0, d = model.start[seg], model.along[seg]
    out = side * model.left[seg]
    ends = [np.array([*(p0 + R * math.cos(q) * out), hc + R * math.sin(q)]) for q in psi]
    normal = np.cross(np.array([*d, 0.0]), ends[1] - ends[0])
    normal /= np.linalg.norm(normal)
    return ends[0], normal


def _path_product_3d(model, radar, h_car, tx, ty, seg, sector, side):
    """|O Q| |Q T| with Q where the line from the radar O to T's mirror image in the
    facet plane crosses the plane (the specular point), all in 3D."""
    a, n = _facet_plane(model, seg, side, sector)
    o = np.array([radar.x, radar.y, radar.z])
    T = np.array([tx, ty, h_car])
    img = T - 2 * np.dot(T - a, n) * n
    t = np.dot(a - o, n) / np.dot(img - o, n)
    q = o + t * (img - o)
    assert abs(np.dot(q - a, n)) < 1e-9                   # on the plane
    return np.linalg.norm(q - o) * np.linalg.norm(T - q), np.linalg.norm(img - o)


@pytest.mark.parametrize("side", [-1, 1])
def test_path_length_product_is_the_3d_specular_path(side):
    model = build_model(TILTED, ALGO)
    half = int(math.ceil(model.n_sectors / 2))
    # the radar off the axis, high on the wall; candidates in both lanes, 3 segments
    radar = DetectorRadar(x=-1.0, y=3.0 + 1.3, z=5.1, yaw=math.atan(0.12))
    rng = np.random.default_rng(20261215)
    rows = []
    for seg in (0, 1, 2):
        for sector in range(1, half + 1):
            along = rng.uniform(10.0, 90.0)
            lateral = rng.uniform(-3.5, 3.5)
            p = model.start[seg] + along * model.along[seg] + lateral * model.left[seg]
            rows.append((p[0], p[1], seg, sector))
    tx, ty, seg, sec = (np.array(c) for c in zip(*rows))
    seg, sec = seg.astype(int), sec.astype(int)
    sides = np.full(len(tx), side)
    got = path_length_product(model, radar, ALGO, tx, ty, seg, sec, sides)
    want = [_path_product_3d(model, radar, ALGO.h_car_m, *r[:2], r[2], r[3], side)[0]
            for r in rows]
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=0)
    # the inputs were not touched and nothing was cached between calls
    again = path_length_product(model, radar, ALGO, tx[::-1], ty[::-1], seg[::-1], sec[::-1],
                                sides)
    np.testing.assert_allclose(again, np.asarray(want)[::-1], rtol=1e-10, atol=0)


def test_path_length_product_of_nothing_is_empty():
    model = build_model(TILTED, ALGO)
    e = np.zeros(0)
    out = path_length_product(model, DetectorRadar(), ALGO, e, e, e.astype(int), e.astype(int),
                              e.astype(int))
    assert out.shape == (0,)


# -- Eq. 15-17 on hand-made candidate tables -----------------------------------------


def test_select_chooses_per_ghost_in_any_row_order():
    # ghost 0: three candidates; the least L1 L2 is row 4, the nearest to an anchor
    # row 0 (1.0 m from the second anchor). ghost 2: two candidates, none within
    # d_max of an anchor. ghost 1: no candidate. ghost 3: one candidate, 0.5 m from
    # the first anchor. Rows interleaved so that a per-ghost grouping must sort.
    idx = np.array([0, 2, 3, 0, 0, 2])
    tx = np.array([50.0, 300.0, 10.5, 60.0, 40.0, 310.0])
    ty = np.array([1.0, -1.0, 0.0, 2.0, -2.0, 1.0])
    lp = np.array([30.0, 9.0, 5.0, 20.0, 10.0, 7.0])
    anchors = np.array([[10.0, 0.0], [51.0, 1.0]])
    args = (idx, tx, ty, lp, 4, anchors)
    cx, cy = select(*args, d_max=3.0, mode="path_loss")
    np.testing.assert_array_equal(cx, [40.0, np.nan, 310.0, 10.5])
    np.testing.assert_array_equal(cy, [-2.0, np.nan, 1.0, 0.0])
    cx, cy = select(*args, d_max=3.0, mode="distance")
    np.testing.assert_array_equal(cx, [50.0, np.nan, np.nan, 10.5])
    np.testing.assert_array_equal(cy, [1.0, np.nan, np.nan, 0.0])
    cx, cy = select(*args, d_max=3.0)
    np.testing.assert_array_equal(cx, [0.5 * (40.0 + 50.0), np.nan, 310.0, 10.5])
    np.testing.assert_array_equal(cy, [0.5 * (-2.0 + 1.0), np.nan, 1.0, 0.0])
    # the distance rule is strict: a candidate exactly d_max away does not count
    cx, _ = select(*args, d_max=1.0, mode="distance")
    np.testing.assert_array_equal(cx, [np.nan, np.nan, np.nan, 10.5])
    cx, _ = select(*args, d_max=1.0 + 1e-9, mode="distance")
    np.testing.assert_array_equal(cx, [50.0, np.nan, np.nan, 10.5])
    # the inputs are not modified
    np.testing.assert_array_equal(idx, [0, 2, 3, 0, 0, 2])
    np.testing.assert_array_equal(lp, [30.0, 9.0, 5.0, 20.0, 10.0, 7.0])


def test_select_without_anchors_or_candidates():
    idx = np.array([1, 1])
    tx, ty, lp = np.array([5.0, 6.0]), np.array([0.5, -0.5]), np.array([2.0, 1.0])
    none = np.zeros((0, 2))
    for mode in ("fused", "path_loss"):
        cx, cy = select(idx, tx, ty, lp, 2, none, 4.0, mode=mode)
        np.testing.assert_array_equal(cx, [np.nan, 6.0])
        np.testing.assert_array_equal(cy, [np.nan, -0.5])
    cx, cy = select(idx, tx, ty, lp, 2, none, 4.0, mode="distance")
    assert np.isnan(cx).all() and np.isnan(cy).all()
    e = np.zeros(0)
    cx, cy = select(e.astype(int), e, e, e, 3, none, 4.0)
    assert cx.shape == (3,) and np.isnan(cx).all() and np.isnan(cy).all()


# -- candidates: which sectors, which side, what they return -------------------------


def test_candidates_cross_exactly_the_sectors_between_radar_and_ghost():
    # the paper's straight tunnel along x, radar on the axis: a ghost at lateral l_g
    # on the left crosses every left sector whose lateral band [min, max] of its two
    # vertices overlaps [0, l_g] (top view), and no sector of the right
    model = build_model(DetectorTunnel(lane_edges_m=(-1e6, 1e6)), ALGO)
    radar = DetectorRadar(x=0.0, y=0.0, z=5.1)
    half = int(math.ceil(model.n_sectors / 2))
    vl = model.vertex_l
    for side in (1, -1):
        for l_g in (5.0, 5.4, 6.5):
            gx, gy = np.array([120.0]), np.array([side * l_g])
            seg, _, n = model.locate(gx, gy)
            ig, sec, sd, tx, ty, lp = candidates(model, radar, ALGO, gx, gy, seg, n)
            bands = [(min(vl[i - 1], vl[i]), max(vl[i - 1], vl[i])) for i in range(1, half + 1)]
            want = [i + 1 for i, (lo, hi) in enumerate(bands) if hi >= 0.0 and lo <= l_g]
            assert sorted(sec.tolist()) == want, (side, l_g)
            assert (ig == 0).all() and (sd == side).all()
            # every candidate moves the ghost perpendicular to the axis
            np.testing.assert_array_equal(tx, gx[ig])
            want_lp = path_length_product(model, radar, ALGO, tx, ty, seg[ig], sec, sd)
            np.testing.assert_array_equal(lp, want_lp)


def test_candidates_use_the_given_tangent_line():
    # the curve model's tangent (Appendix A) replaces the segment's line: giving the
    # segment's own line as the tangent changes nothing; a tilted tangent moves the
    # candidates perpendicular to it instead
    model = build_model(DetectorTunnel(), ALGO)
    radar = DetectorRadar()
    gx, gy = np.array([150.0, 220.0]), np.array([-6.8, 6.2])
    seg, _, n = model.locate(gx, gy)
    base = candidates(model, radar, ALGO, gx, gy, seg, n)
    same = candidates(model, radar, ALGO, gx, gy, seg, n,
                      tangent=(np.zeros(2), np.zeros(2), n))
    for a, b in zip(base, same):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    m = np.full(2, 0.1)
    ig, sec, sd, tx, ty, _ = candidates(model, radar, ALGO, gx, gy, seg, n,
                                        tangent=(m, np.zeros(2), n))
    assert len(ig) > 0
    # the move (tx - gx, ty - gy) is along the tangent's normal (-m, 1) / |.|
    dx, dy = tx - gx[ig], ty - gy[ig]
    np.testing.assert_allclose(dx * 1.0 + dy * m[ig], 0.0, atol=1e-12)
    assert (np.abs(dx) > 1e-3).all()
    # towards the axis: opposite to the ghost's side
    assert (np.sign(dy) == -sd).all()


def test_candidates_of_no_ghost_and_ghost_labels():
    model = build_model(DetectorTunnel(), ALGO)
    e = np.zeros(0)
    out = candidates(model, DetectorRadar(), ALGO, e, e, e.astype(int), e)
    assert len(out) == 6 and all(a.shape == (0,) for a in out)
    assert [a.dtype.kind for a in out] == ["i", "i", "i", "f", "f", "f"]
    # lane edges +-4 m: a point beyond is a ghost, on the edge is not; the model's x
    # range is 0-500 m
    x = np.array([100.0, 100.0, 100.0, 100.0, -5.0, 505.0, 50.0])
    y = np.array([4.0, 4.01, -4.0, -4.01, 0.0, 0.0, 0.0])
    is_ghost, in_model, seg, s, n = label_ghosts(model, x, y)
    np.testing.assert_array_equal(is_ghost, [False, True, False, True, False, False, False])
    np.testing.assert_array_equal(in_model, [True, True, True, True, False, False, True])
    np.testing.assert_array_equal(seg, [1, 1, 1, 1, -1, 5, 0])
    np.testing.assert_allclose(n, y, atol=1e-12)


def test_candidates_outside_the_model_use_the_end_segments():
    # on a curved centerline the segments differ: a ghost before the first dividing
    # interface (seg -1) is corrected in the first segment's frame, one after the
    # last (seg M) in the last one's
    tunnel = DetectorTunnel(centerline=(0.0, 0.0, 1.7e-4, 1.25e-7), x_range=(0.0, 495.36))
    model = build_model(tunnel, ALGO)
    radar = DetectorRadar()
    M = model.n_segments
    gx = np.array([-20.0, 520.0])
    gy = np.array([-6.5, 60.0])
    seg, _, n = model.locate(gx, gy)
    assert seg.tolist() == [-1, M]
    got = candidates(model, radar, ALGO, gx, gy, seg, n)
    # the same ghosts with their segments given as the end ones; n from those frames
    j = np.array([0, M - 1])
    n_j = ((gx - model.start[j, 0]) * model.left[j, 0] + (gy - model.start[j, 1])
           * model.left[j, 1])
    want = candidates(model, radar, ALGO, gx, gy, j, n_j)
    assert len(got[0]) > 0 and set(got[0].tolist()) == {0, 1}
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)
    # and not those of the neighbouring segments
    other = candidates(model, radar, ALGO, gx, gy, np.array([1, M - 2]), n_j)
    assert not np.array_equal(other[4], got[4])
