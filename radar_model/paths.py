"""Specular multipath by the image method, vectorized over scatterers x facets.

For a scatterer P and a facet plane (unit normal n pointing into the tunnel,
offset d = n . X on the plane):

    P' = P - 2 (n . P - d) n                    image of P in the plane
    Q  = R + t (P' - R),  t = (d - n . R) / (n . (P' - R))

Q is the specular point of both the monostatic double bounce (order 3, radar
-> Q -> P -> Q -> radar, apparent position P') and the bistatic bounce (order 2,
radar -> P -> Q -> radar and its reverse): |R - Q| + |Q - P| = |R - P'|. A
reflection counts only when Q lies inside its facet.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .constants import (BISECT_EXTRA_STEPS, PARALLEL_GUARD, PREFILTER_FRAMES,
                        PREFILTER_MARGIN_M, ROAD_SEGMENT_ITERATIONS)
from .surface import Facets


def mirror(points: np.ndarray, normal: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Image of ``points`` (..., 3) in planes (normal (..., 3), offset (...)), m."""
    dist = np.einsum("...k,...k->...", points, normal) - offset
    return points - 2.0 * dist[..., None] * normal


def mirror_vectors(vec: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Mirror of free vectors (velocities) in planes with unit ``normal``."""
    return vec - 2.0 * np.einsum("...k,...k->...", vec, normal)[..., None] * normal


def specular_points(radar: np.ndarray, points: np.ndarray, facets: Facets,
                    point_station: np.ndarray, radar_station: float, lobe: bool = False):
    """All (scatterer, facet) pairs with a specular point inside the facet, one per
    branch (see :func:`_branches`), or every member of a branch with ``lobe``.
    Dense over scatterers x sectors.

    A facet of path segment j contains the segment's direction, so its normal is
    perpendicular to it and the reflection separates exactly: in segment j's
    cross-section (lateral n along its left vector, height z) the specular point
    is the 2D image-method point on the sector's chord line, and along the segment
    it sits at the fraction t = h_R / (h_R + h_P) of the way from radar to
    scatterer (h = distances to the plane). In a segmented (curved) tunnel the
    (scatterer, sector) pairs are prefiltered in a few segment frames and each
    candidate's segment, the one that holds its own specular point, is found by
    bisection (:func:`_search_curved`). Road facets (sector -1) are tested in 3D.

    Args:
        radar: (3,) radar position; points: (P, 3) scatterers, tunnel frame, m.
        point_station, radar_station: stations s of the scatterers and radar, m.

    Returns:
        idx_point (K,), idx_facet (K,), image (K, 3), q (K, 3) specular points,
        steps (K,) sectors from the branch's best facet (all 0 without ``lobe``).
    """
    P = len(points)
    n_seg = len(facets.seg_start_s) - 1
    if P == 0:
        return _empty()
    sec = _Sections.of(radar, points, facets)
    with np.errstate(divide="ignore", invalid="ignore"):
        if n_seg == 1:
            h_r, h_p, tt, w, u = sec.section(np.zeros(P, dtype=np.intp))
            ok = ((h_r > 0) & (h_p > 0) & (w >= 0) & (w <= sec.chord) & (u >= 0)
                  & (u <= sec.seg_len[0]))
            ip, isec = np.nonzero(ok)
            f = isec
            wf = w[ok] / sec.chord[isec]
        else:
            ip, isec, f, wf = _search_curved(sec, radar_station, point_station)
    if (facets.sector < 0).any():  # road facets, one per segment: 3D test
        rip, rf, rwf = _road_pairs(radar, points, facets, point_station, radar_station)
        ip, f, wf = np.concatenate([ip, rip]), np.concatenate([f, rf]), np.concatenate([wf, rwf])
    return _finish(radar, points, facets, ip, f, wf, lobe)


@dataclass(frozen=True)
class _Sections:
    """The section search's arrays: radar and scatterers seen in every path segment's
    frame, and every sector's chord line in the cross-section.

    Per sector (N,): the chord's unit normal (nu_n, nu_z) into the tunnel and its
    offset d (nu . X on the chord), its first vertex (vn0, vz0), unit direction (en,
    ez) and length chord, m. Per segment (M,): edges (M + 1,) stations, seg_len,
    and the radar's along/lateral coordinates ra, rn; pa, pn (P, M) the scatterers'.
    rz radar height, pz (P, 1) scatterer heights, m. wr0 (N,), dz_e (P, N): the
    parts of the chord coordinate w that do not depend on the segment.
    """

    nu_n: np.ndarray
    nu_z: np.ndarray
    d: np.ndarray
    vn0: np.ndarray
    vz0: np.ndarray
    en: np.ndarray
    ez: np.ndarray
    chord: np.ndarray
    edges: np.ndarray
    seg_len: np.ndarray
    ra: np.ndarray
    rn: np.ndarray
    pa: np.ndarray
    pn: np.ndarray
    rz: float
    pz: np.ndarray
    wr0: np.ndarray
    dz_e: np.ndarray

    @classmethod
    def of(cls, radar: np.ndarray, points: np.ndarray, facets: Facets) -> _Sections:
        vn, vz = facets.vertex_n, facets.vertex_z
        en, ez = vn[1:] - vn[:-1], vz[1:] - vz[:-1]
        chord = np.hypot(en, ez)
        en, ez = en / chord, ez / chord
        hc = _centre_height(vn, vz)
        nu_n, nu_z = ez, -en                        # chord normal; orient into the tunnel
        flip = nu_n * (0.0 - vn[:-1]) + nu_z * (hc - vz[:-1]) < 0
        nu_n, nu_z = np.where(flip, -nu_n, nu_n), np.where(flip, -nu_z, nu_z)
        d = nu_n * vn[:-1] + nu_z * vz[:-1]         # (N,)
        # along/lateral coordinates of radar and points in every segment's frame
        o, ta, m = facets.seg_origin, facets.seg_along, facets.seg_left        # (M, 2)
        dr = radar[:2] - o
        dpx = points[:, 0, None] - o[None, :, 0]
        dpy = points[:, 1, None] - o[None, :, 1]
        vn0, vz0 = vn[:-1], vz[:-1]
        rz = radar[2]
        pz = points[:, 2][:, None]
        return cls(
            nu_n=nu_n, nu_z=nu_z, d=d, vn0=vn0, vz0=vz0, en=en, ez=ez, chord=chord,
            edges=facets.seg_start_s, seg_len=np.diff(facets.seg_start_s),
            ra=dr[:, 0] * ta[:, 0] + dr[:, 1] * ta[:, 1],                       # (M,)
            rn=dr[:, 0] * m[:, 0] + dr[:, 1] * m[:, 1],
            pa=dpx * ta[None, :, 0] + dpy * ta[None, :, 1],                     # (P, M)
            pn=dpx * m[None, :, 0] + dpy * m[None, :, 1],
            rz=rz, pz=pz,
            wr0=-(vn0 * en + vz0 * ez),             # (N,) parts of w that do not depend on R, P
            dz_e=(pz - rz) * ez)                    # (P, N)

    def section(self, sg: np.ndarray, w_only: bool = False):
        """Dense (P, N): plane distances, t, chord coordinate w and along-segment
        coordinate u of Q, each point seen in the frame of its segment sg[p]."""
        rows = np.arange(len(self.pz))
        rn = self.rn[sg][:, None]
        pn = self.pn[rows, sg][:, None]
        rz, pz = self.rz, self.pz
        h_r = self.nu_n * rn + (self.nu_z * rz - self.d)
        h_p = self.nu_n * pn + (self.nu_z * pz - self.d)
        tt = h_r / (h_r + h_p)
        # Q = R + t (P' - R) in the section; along the chord, w = (R - V).e + t (P - R).e
        # since the image P' - P is along the normal
        en = self.en
        w = (rn * en + (rz * self.ez + self.wr0)) + tt * ((pn - rn) * en + self.dz_e)
        if w_only:
            return w
        ra, pa = self.ra[sg][:, None], self.pa[rows, sg][:, None]
        return h_r, h_p, tt, w, ra + tt * (pa - ra)


def specular_points_reference(radar: np.ndarray, points: np.ndarray, facets: Facets,
                              point_station: np.ndarray, radar_station: float,
                              lobe: bool = False):
    """The same as :func:`specular_points`, computed the plain way: every scatterer
    against every facet plane in 3D (mirror, intersect, bounds). For checking."""
    P = len(points)
    n_sec = facets.n_sectors
    n_seg = len(facets.seg_start_s) - 1
    if P == 0:
        return _empty()
    edges = facets.seg_start_s
    ip = np.repeat(np.arange(P), n_sec)
    isec = np.tile(np.arange(n_sec), P)
    pts = points[ip]

    def along(idx, sg):
        f = sg * n_sec + isec[idx]
        _, q, _ = _intersect(radar, pts[idx], facets.normal[f], facets.offset[f])
        return np.einsum("ij,ij->i", q - facets.origin[f], facets.along[f])

    seg = np.zeros(len(ip), dtype=np.intp)
    if n_seg > 1:
        seg = _bisect_segments(along, edges, np.full(len(ip), radar_station),
                               point_station[ip])
    f = seg * n_sec + isec
    img, q, t = _intersect(radar, pts, facets.normal[f], facets.offset[f])
    ok, wf = _inside(radar, pts, facets, f, q, t)
    ip, f, wf = ip[ok], f[ok], wf[ok]
    if (facets.sector < 0).any():
        rip, rf, rwf = _road_pairs(radar, points, facets, point_station, radar_station)
        ip, f, wf = np.concatenate([ip, rip]), np.concatenate([f, rf]), np.concatenate([wf, rwf])
    return _finish(radar, points, facets, ip, f, wf, lobe)


def _inside(radar, pts, facets: Facets, f, q, t):
    """Specular point inside its facet and both ends on the tunnel side; w fraction."""
    rel = q - facets.origin[f]
    u = np.einsum("ij,ij->i", rel, facets.along[f])
    w = np.einsum("ij,ij->i", rel, facets.across[f])
    side_p = np.einsum("ij,ij->i", pts, facets.normal[f]) - facets.offset[f]
    side_r = facets.normal[f] @ radar - facets.offset[f]
    ok = ((t > 0) & (t < 1) & (u >= 0) & (u <= facets.length[f]) & (w >= 0)
          & (w <= facets.width[f]) & (side_p > 0) & (side_r > 0))
    return ok, w / facets.width[f]


def _road_pairs(radar, points, facets: Facets, point_station, radar_station):
    n_sec = facets.n_sectors
    n_seg = len(facets.seg_start_s) - 1
    edges = facets.seg_start_s
    P = len(points)
    s_q = radar_station + 0.5 * (point_station - radar_station)
    seg = np.clip(np.searchsorted(edges, s_q, side="right") - 1, 0, n_seg - 1)
    for _ in range(ROAD_SEGMENT_ITERATIONS):
        f = n_seg * n_sec + seg
        img, q, t = _intersect(radar, points, facets.normal[f], facets.offset[f])
        u = np.einsum("ij,ij->i", q - facets.origin[f], facets.along[f])
        new = np.clip(np.searchsorted(edges, edges[seg] + u, side="right") - 1, 0, n_seg - 1)
        if np.array_equal(new, seg):
            break
        seg = new
    f = n_seg * n_sec + seg
    img, q, t = _intersect(radar, points, facets.normal[f], facets.offset[f])
    ok, wf = _inside(radar, points, facets, f, q, t)
    return np.arange(P)[ok], f[ok], wf[ok]


def _search_curved(sec: _Sections, radar_station: float, point_station: np.ndarray):
    """(scatterer, sector) pairs of a segmented tunnel: prefilter densely in
    PREFILTER_FRAMES segment frames spread from the radar's segment to the point's,
    then find each candidate's segment by bisection and test it exactly.

    Returns idx_point, idx_sector, idx_facet, w fraction along the chord (K,) each.
    """
    P = len(sec.pz)
    n_sec = len(sec.chord)
    edges = sec.edges
    seg_a = _segment_of(edges, np.full(P, radar_station))
    seg_b = _segment_of(edges, point_station)
    wmin = wmax = None
    for k in range(PREFILTER_FRAMES):
        sg = seg_a + ((seg_b - seg_a) * k) // (PREFILTER_FRAMES - 1)
        w = sec.section(sg, w_only=True)
        wmin = w if wmin is None else np.minimum(wmin, w)
        wmax = w if wmax is None else np.maximum(wmax, w)
    cand = (wmax >= -PREFILTER_MARGIN_M) & (wmin <= sec.chord + PREFILTER_MARGIN_M)
    fp, fs = np.nonzero(cand)
    pz = sec.pz[fp, 0]
    nu_n, nu_z, d, rz = sec.nu_n[fs], sec.nu_z[fs], sec.d[fs], sec.rz

    def along(idx, sg):
        k = fp[idx]
        h_r = nu_n[idx] * sec.rn[sg] + nu_z[idx] * rz - d[idx]
        h_p = nu_n[idx] * sec.pn[k, sg] + nu_z[idx] * pz[idx] - d[idx]
        tt = h_r / (h_r + h_p)
        ra = sec.ra[sg]
        return h_r, h_p, tt, ra + tt * (sec.pa[k, sg] - ra)

    seg = _bisect_segments(lambda idx, sg: along(idx, sg)[3], edges,
                           np.full(len(fp), radar_station), point_station[fp])
    h_r, h_p, tt, u = along(np.arange(len(fp)), seg)
    rn, pn = sec.rn[seg], sec.pn[fp, seg]
    en, ez = sec.en[fs], sec.ez[fs]
    w = (((rn - sec.vn0[fs]) * en + (rz - sec.vz0[fs]) * ez)
         + tt * ((pn - rn) * en + (pz - rz) * ez))
    ok = ((h_r > 0) & (h_p > 0) & (w >= 0) & (w <= sec.chord[fs]) & (u >= 0)
          & (u <= sec.seg_len[seg]))
    return fp[ok], fs[ok], seg[ok] * n_sec + fs[ok], w[ok] / sec.chord[fs[ok]]


def _bisect_segments(along, edges: np.ndarray, s_a: np.ndarray, s_b: np.ndarray) -> np.ndarray:
    """For each pair, the path segment that holds its own specular point.

    ``along(idx, seg)`` gives, for pairs ``idx`` assumed in segments ``seg``, the
    specular point's coordinate along that segment. The specular point lies
    between the two ends' stations s_a and s_b; the segment whose specular point
    falls inside it is found by bisection over the segments spanning them (the
    offset s_Q(j) - s_j falls from the radar's side to the scatterer's).
    Pairs without such a segment keep the last one tried (they fail the facet
    bounds later).
    """
    lo = _segment_of(edges, np.minimum(s_a, s_b))
    hi = _segment_of(edges, np.maximum(s_a, s_b))
    seg = (lo + hi) // 2
    active = np.arange(len(lo))
    for _ in range(int(np.ceil(np.log2(len(edges)))) + BISECT_EXTRA_STEPS):
        if len(active) == 0:
            break
        sg = (lo[active] + hi[active]) // 2
        seg[active] = sg
        s_q = edges[sg] + along(active, sg)
        before = s_q < edges[sg]
        after = s_q > edges[sg + 1]
        hi[active[before]] = sg[before] - 1
        lo[active[after]] = sg[after] + 1
        active = active[(before | after) & (lo[active] <= hi[active])]
    return seg


def _segment_of(edges: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Index of the path segment holding station s (clipped to the first/last)."""
    if len(edges) == 2:
        return np.zeros(np.shape(s), dtype=np.intp)
    # build_facets spaces segments uniformly: index by arithmetic, not a search
    step = (edges[-1] - edges[0]) / (len(edges) - 1)
    idx = np.floor((np.asarray(s) - edges[0]) / step).astype(np.intp)
    return np.clip(idx, 0, len(edges) - 2)


def _centre_height(vn: np.ndarray, vz: np.ndarray) -> float:
    """Height of the circle's centre from the (symmetric) arc vertices: the apex is
    at H + r and the floor ends at (+-n0, 0) with n0^2 + H^2 = r^2."""
    top = vz.max()
    n0 = abs(vn[0])
    return (top * top - n0 * n0) / (2 * top)


def _empty():
    z = np.zeros(0, int)
    return z, z, np.zeros((0, 3)), np.zeros((0, 3)), z


def _finish(radar, points, facets: Facets, ip, f, wf, lobe: bool):
    best, steps = _branches(ip, facets.sector[f], wf)
    keep = np.arange(len(ip)) if lobe else np.flatnonzero(steps == 0)
    ip, f, steps = ip[keep], f[keep], steps[keep]
    img, q, _ = _intersect(radar, points[ip], facets.normal[f], facets.offset[f])
    return ip, f, img, q, steps


def _branches(ip: np.ndarray, sector: np.ndarray, w_frac: np.ndarray):
    """Group valid facets into branches: runs of adjacent sectors of one scatterer.

    A planar facet accepts every specular point inside it, so on a concave roof a
    run of 2-4 neighbouring facets all 'reflect' one scatterer, their images spread
    by ~11 m x the normal's tilt. The smooth surface has one stationary point per
    run: its best facet is the one whose specular point is nearest its chord's
    midpoint, where chord and arc normals agree (image error then within Eq. 4's
    E_c). The other members are the diffuse lobe of a rough wall.

    Returns:
        best (K,) bool, steps (K,) |sector - best sector| within the run.
    """
    if len(ip) == 0:
        return np.zeros(0, bool), np.zeros(0, int)
    order = np.lexsort((sector, ip))
    ip_s, sec_s = ip[order], sector[order]
    new_run = np.ones(len(order), bool)
    # a road facet (sector -1) is a branch of its own: no run continues into or out of
    # it (sorted, it sits just before the same scatterer's sector 0)
    new_run[1:] = ((ip_s[1:] != ip_s[:-1]) | (sec_s[1:] != sec_s[:-1] + 1) | (sec_s[1:] < 0)
                   | (sec_s[:-1] < 0))
    run = np.cumsum(new_run) - 1
    score = np.abs(w_frac[order] - 0.5)
    by_score = np.lexsort((score, run))
    first = np.ones(len(by_score), bool)
    first[1:] = run[by_score][1:] != run[by_score][:-1]
    best_sorted = np.zeros(len(order), bool)
    best_sorted[by_score[first]] = True
    best_sec = np.zeros(run[-1] + 1, dtype=sec_s.dtype)
    best_sec[run[best_sorted]] = sec_s[best_sorted]
    best = np.zeros(len(ip), bool)
    steps = np.zeros(len(ip), int)
    best[order] = best_sorted
    steps[order] = np.abs(sec_s - best_sec[run])
    return best, steps


def _intersect(radar, pts, normal, offset):
    img = mirror(pts, normal, offset)
    ray = img - radar
    denom = np.einsum("ij,ij->i", ray, normal)
    denom = np.where(np.abs(denom) < PARALLEL_GUARD, PARALLEL_GUARD, denom)
    t = (offset - normal @ radar) / denom
    return img, radar + t[:, None] * ray, t
