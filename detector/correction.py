"""Ghost labelling and correction (mmTunnel Sections 2.1 and 2.4).

All functions are vectorized over ghosts x candidate sectors and return new
arrays. Frames: tunnel frame (x, y) metres; section coordinates (l, z) of one
side as in :mod:`detector.model`.
"""

from __future__ import annotations

import math

import numpy as np

from .constants import (MIN_DX_M, MIN_SLOPE, NEWTON_CONVERGED_M, NEWTON_ITERATIONS,
                        NEWTON_STEP_M)
from .model import TunnelModel, cubic, cubic_curvature, cubic_slope
from .params import Algorithm, DetectorRadar


def label_ghosts(model: TunnelModel, x, y):
    """Section 2.1: points outside the drivable-lane boundaries are ghosts.

    Returns:
        is_ghost (n,) bool; in_model (n,) bool (inside the modelled x range, i.e.
        between the first and last dividing interface); seg, s, n as
        :meth:`TunnelModel.locate`.
    """
    seg, s, n = model.locate(x, y)
    right, left = model.tunnel.lane_edges
    in_model = (seg >= 0) & (seg < model.n_segments)
    return (n < right) | (n > left), in_model, seg, s, n


def candidates(model: TunnelModel, radar: DetectorRadar, algo: Algorithm,
               gx, gy, seg, n_g, tangent=None, h_car=None):
    """True-point candidates of ghosts (Section 2.4.1, Eq. 5-13).

    For each ghost, every sector of its side that the radar-to-ghost line crosses
    in top view (its lateral band overlaps the line's lateral span) gives one
    candidate T, kept only if T lies inside the drivable lanes (ground plane).

    Args:
        gx, gy: (G,) ghost positions, tunnel frame, m; seg (G,) their segments;
            n_g (G,) signed distance to the segment's line (left positive), m.
        tangent: optional (m, b, n_g) per ghost replacing the segment's line (the
            curve model's local tangent, Appendix A); same shapes as gx.
        h_car: optional (G,) reflection height per ghost replacing the
            Algorithm's H_car (the twin's height oracle), m.

    Returns:
        idx_ghost (K,), sector (K,) 1-based, side (K,) +1 left / -1 right,
        tx, ty (K,) candidate positions, l_path (K,) L1 * L2 of Eq. 15 (m^2).
    """
    R, hc = model.tunnel.radius_m, model.tunnel.center_height_m
    theta, N = model.theta, model.n_sectors
    half = int(math.ceil(N / 2))
    G = len(gx)
    if G == 0:
        z = np.zeros(0)
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0, int), z, z, z
    j = np.clip(seg, 0, model.n_segments - 1)
    if tangent is None:
        m_line, left = model.slope[j], model.left[j]
        n_ghost = n_g
    else:
        m_line, _, n_ghost = tangent
        norm = np.sqrt(1 + m_line * m_line)
        left = np.stack([-m_line / norm, 1 / norm], axis=1)
    side = np.where(n_ghost >= 0, 1, -1)
    # radar's lateral offset in the ghost's segment frame, towards the ghost's side
    n_r = (radar.x - model.start[j, 0]) * left[:, 0] + (radar.y - model.start[j, 1]) * left[:, 1]
    l_radar = side * n_r
    l_ghost = np.abs(n_ghost)
    i = np.arange(1, half + 1)                                  # sectors of this side
    band_lo = np.minimum(model.vertex_l[i - 1], model.vertex_l[i])
    band_hi = np.maximum(model.vertex_l[i - 1], model.vertex_l[i])
    lo = np.maximum(np.minimum(l_radar, l_ghost), 0.0)[:, None]
    hi = np.maximum(l_radar, l_ghost)[:, None]
    crosses = (band_hi[None, :] >= lo) & (band_lo[None, :] <= hi)
    ig, ii = np.nonzero(crosses)
    sec = i[ii]
    # H_car per candidate: the Algorithm's one value, or the ghost's own
    h_car = algo.h_car_m if h_car is None else np.asarray(h_car, dtype=float)[ig]

    # Eq. 5: the triangle angles of sector i
    alpha = sec * theta - math.asin(hc / R)
    gamma = (math.pi - theta) / 2
    beta = math.pi - alpha - gamma
    with np.errstate(divide="ignore", invalid="ignore"):
        # Eq. 6: |AD| = R + (H_center - H_car) / sin(alpha)
        ad = R + (hc - h_car) / np.sin(alpha)
        # Eq. 7: |CD| = |AD| sin(gamma) / sin(beta)
        cd = ad * math.sin(gamma) / np.sin(beta)
        # Eq. 8-9: |DG| = dist_Center + (H_center - H_car) / tan(alpha)
        dg = l_ghost[ig] + (hc - h_car) / np.tan(alpha)
        # Eq. 10: dist_G2T = (|CD| - |DG|) (1 - cos 2 beta) / cos 2 beta
        c2b = np.cos(2 * beta)
        d_g2t = (cd - dg) * (1 - c2b) / c2b
    # Eq. 11-13: move perpendicular to the centerline, towards the axis. (Eq. 11's
    # phi = arctan(1/m) flips sign for m < 0; this is the perpendicular it means.)
    s_ig = side[ig]
    tx = gx[ig] - s_ig * d_g2t * left[ig, 0]
    ty = gy[ig] - s_ig * d_g2t * left[ig, 1]
    ok = np.isfinite(tx) & np.isfinite(ty) & np.isfinite(d_g2t) & (sec * theta > 0)
    h_car = np.broadcast_to(h_car, ig.shape)
    ig, sec, s_ig, tx, ty, h_car = ig[ok], sec[ok], s_ig[ok], tx[ok], ty[ok], h_car[ok]
    # ground plane: the true point must lie inside the drivable lanes
    _, _, n_t = model.locate(tx, ty)
    right_edge, left_edge = model.tunnel.lane_edges
    keep = (n_t >= right_edge) & (n_t <= left_edge)
    ig, sec, s_ig, tx, ty, h_car = (ig[keep], sec[keep], s_ig[keep], tx[keep], ty[keep],
                                    h_car[keep])
    l_path = path_length_product(model, radar, algo, tx, ty, j[ig], sec, s_ig, h_car)
    return ig, sec, s_ig, tx, ty, l_path


def path_length_product(model: TunnelModel, radar: DetectorRadar, algo: Algorithm,
                        tx, ty, seg, sector, side, h_car=None):
    """L1 * L2 of Eq. 14-15 for candidates T (at height H_car) reflecting off their
    sector: L1 = |O R|, L2 = |R T| with R the specular point where the line from the
    radar O to T's image crosses the facet plane (2D in the section; the along-
    segment coordinate is unchanged by the mirror). ``h_car``: T's height per
    candidate (default the Algorithm's H_car). m^2."""
    if len(tx) == 0:
        return np.zeros(0)
    vl, vz = model.vertex_l, model.vertex_z
    el, ez = vl[sector] - vl[sector - 1], vz[sector] - vz[sector - 1]
    c = np.hypot(el, ez)
    el, ez = el / c, ez / c
    nl, nz = -ez, el                                # chord normal; point it inwards
    flip = nl * (0 - vl[sector - 1]) + nz * (model.tunnel.center_height_m - vz[sector - 1]) < 0
    nl, nz = np.where(flip, -nl, nl), np.where(flip, -nz, nz)
    d = nl * vl[sector - 1] + nz * vz[sector - 1]
    # radar and T in the frame of the candidate's path segment (along, lateral)
    st, al, lf = model.start[seg], model.along[seg], model.left[seg]
    s_o = (radar.x - st[:, 0]) * al[:, 0] + (radar.y - st[:, 1]) * al[:, 1]
    n_o = (radar.x - st[:, 0]) * lf[:, 0] + (radar.y - st[:, 1]) * lf[:, 1]
    s_t = (tx - st[:, 0]) * al[:, 0] + (ty - st[:, 1]) * al[:, 1]
    n_tt = (tx - st[:, 0]) * lf[:, 0] + (ty - st[:, 1]) * lf[:, 1]
    lo, zo = side * n_o, radar.z
    lt, zt = side * n_tt, (algo.h_car_m if h_car is None else h_car)
    h_o = nl * lo + nz * zo - d
    h_t = nl * lt + nz * zt - d
    t = h_o / (h_o + h_t)
    # image of T, then R on the line from O to it
    il, iz = lt - 2 * h_t * nl, zt - 2 * h_t * nz
    rl, rz = lo + t * (il - lo), zo + t * (iz - zo)
    rs = s_o + t * (s_t - s_o)
    l1 = np.sqrt((rs - s_o) ** 2 + (rl - lo) ** 2 + (rz - zo) ** 2)
    l2 = np.sqrt((s_t - rs) ** 2 + (lt - rl) ** 2 + (zt - rz) ** 2)
    return l1 * l2


def _first_per_ghost(key, idx_ghost) -> np.ndarray:
    """Per ghost present in ``idx_ghost``, the index of its candidate with the least
    ``key`` (the earliest one on ties), in ghost order."""
    order = np.lexsort((key, idx_ghost))
    first = np.ones(len(order), bool)
    first[1:] = idx_ghost[order][1:] != idx_ghost[order][:-1]
    return order[first]


def path_loss_choice(idx_ghost, tx, ty, l_path, n_ghosts: int):
    """Eq. 15: per ghost, the candidate with the least L1 L2: (sig_x, sig_y), each
    (n_ghosts,), NaN where a ghost has no candidate. Ghost by ghost, so one call on
    the ghosts of many frames gives what one call per frame gives."""
    sig_x = np.full(n_ghosts, np.nan)
    sig_y = np.full(n_ghosts, np.nan)
    if len(idx_ghost):
        best_pl = _first_per_ghost(l_path, idx_ghost)
        g_pl = idx_ghost[best_pl]
        sig_x[g_pl], sig_y[g_pl] = tx[best_pl], ty[best_pl]
    return sig_x, sig_y


def distance_pick(idx_ghost, tx, ty, anchors: np.ndarray, d_max: float):
    """Eq. 16: per ghost, the candidate nearest to any anchor, if within d_max:
    (the ghosts of idx_ghost that have one, their candidates' indices)."""
    if len(idx_ghost) == 0 or len(anchors) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    dd = np.hypot(tx[:, None] - anchors[None, :, 0], ty[:, None] - anchors[None, :, 1]).min(axis=1)
    best_d = _first_per_ghost(dd, idx_ghost)
    near = dd[best_d] < d_max
    return idx_ghost[best_d][near], best_d[near]


def distance_choice(idx_ghost, tx, ty, anchors: np.ndarray, d_max: float, dist_x, dist_y):
    """Eq. 16's positions (:func:`distance_pick`) written into dist_x, dist_y (indexed
    like idx_ghost)."""
    g_d, c_d = distance_pick(idx_ghost, tx, ty, anchors, d_max)
    dist_x[g_d], dist_y[g_d] = tx[c_d], ty[c_d]


def fuse(sig_x, sig_y, dist_x, dist_y):
    """Eq. 17: T_final = (T_signal + T_dist) / 2, or T_signal when T_dist is absent."""
    has_d = np.isfinite(dist_x)
    return (np.where(has_d, 0.5 * (sig_x + dist_x), sig_x),
            np.where(has_d, 0.5 * (sig_y + dist_y), sig_y))


def select(idx_ghost, tx, ty, l_path, n_ghosts: int, anchors: np.ndarray, d_max: float,
           mode: str = "fused"):
    """Section 2.4.2: choose one candidate per ghost.

    Least path loss (Eq. 15): argmin L1 L2. Least spatial distance (Eq. 16): the
    candidate nearest to any anchor (the previous frame's detections, or the
    tracker's predictions), if within d_max. Fused (Eq. 17): their mean, or the
    path-loss choice alone when no anchor is within d_max.

    Args:
        mode: "fused" (mmTunnel), "path_loss" or "distance" (the baselines; a ghost
            with no candidate within d_max of an anchor is dropped by "distance").

    Returns:
        cx, cy (n_ghosts,) corrected positions, NaN where a ghost has none.
    """
    if len(idx_ghost) == 0:
        return np.full(n_ghosts, np.nan), np.full(n_ghosts, np.nan)
    sig_x, sig_y = path_loss_choice(idx_ghost, tx, ty, l_path, n_ghosts)
    if mode == "path_loss":
        return sig_x, sig_y
    dist_x = np.full(n_ghosts, np.nan)
    dist_y = np.full(n_ghosts, np.nan)
    distance_choice(idx_ghost, tx, ty, anchors, d_max, dist_x, dist_y)
    if mode == "distance":
        return dist_x, dist_y
    return fuse(sig_x, sig_y, dist_x, dist_y)


def curve_tangents(model: TunnelModel, radar: DetectorRadar, gx, gy, d_reflect,
                   side, iterations: int = NEWTON_ITERATIONS):
    """Appendix A, Eq. 19-24: the centerline point S whose normal meets the radar-to-
    ghost line at lateral distance d from the curved centerline, on the ghost's side
    (``side`` +1 left, -1 right), by Newton's method.

    Solves g(x_s) = (y(x_s) - b1 x_s - b0) sqrt(1 + m_s^2) + side d (b1 m_s + 1) = 0
    (Eq. 23 with its denominators multiplied out and d signed), m_s = y'(x_s). The
    sign: with Eq. 20-21, R - S = (-m_s, 1) (b0 + b1 x_s - y_s) / (b1 m_s + 1), so R lies
    a distance d to the left of S (along the left normal (-m_s, 1) / sqrt(1 + m_s^2))
    when y_s - b1 x_s - b0 = -d (b1 m_s + 1) / sqrt(1 + m_s^2). Eq. 23 as printed
    leaves the side to |.|; taking +side d there puts R on the far side of the
    centerline, which a straight tunnel never notices (its tangent is the same
    everywhere) but a curved one does (the tangent of a wrong station, or no root).

    Returns:
        m_s, b_s (Eq. 24) per (ghost, d) pair, and converged (bool).
    """
    a = model.tunnel.centerline
    dx = gx - radar.x
    dx = np.where(np.abs(dx) < MIN_DX_M, MIN_DX_M, dx)
    b1 = (gy - radar.y) / dx                                     # Eq. 19
    b0 = (radar.y * gx - gy * radar.x) / dx
    xs = 0.5 * (gx + radar.x)
    for _ in range(iterations):
        y, m, k = cubic(a, xs), cubic_slope(a, xs), cubic_curvature(a, xs)
        root = np.sqrt(1 + m * m)
        g = (y - b1 * xs - b0) * root + side * d_reflect * (b1 * m + 1)
        dg = (m - b1) * root + (y - b1 * xs - b0) * m * k / root + side * d_reflect * b1 * k
        step = g / np.where(np.abs(dg) < MIN_SLOPE, MIN_SLOPE, dg)
        xs = xs - step
        if np.all(np.abs(step) < NEWTON_STEP_M):
            break
    m_s = cubic_slope(a, xs)
    b_s = cubic(a, xs) - m_s * xs                                # Eq. 24
    return m_s, b_s, np.abs(step) < NEWTON_CONVERGED_M


def curve_candidates(model: TunnelModel, radar: DetectorRadar, algo: Algorithm, gx, gy, seg,
                     n_g, heights=None):
    """Appendix A's candidates: per ghost and sector of its side, the tangent at S
    (Newton on Eq. 23, :func:`curve_tangents`, with the sector chord midpoint's lateral
    offset as the reflection distance), then Eq. 5-13 along that tangent, each (ghost,
    sector) pair keeping only its own sector's candidate. ``heights`` (optional array):
    every pair at each of these H_car (default the Algorithm's alone).

    Returns:
        idx_ghost, sector, tx, ty, l_path (K,) as :func:`candidates`, and the height
        of each (K,).
    """
    half = int(math.ceil(model.n_sectors / 2))
    G = len(gx)
    h = np.array([algo.h_car_m] if heights is None else heights, dtype=float)
    if G == 0:
        z = np.zeros(0)
        return np.zeros(0, int), np.zeros(0, int), z, z, z, z
    sector_mid_l = 0.5 * (model.vertex_l[:-1] + model.vertex_l[1:])
    side = np.where(n_g >= 0, 1.0, -1.0)
    g2 = np.repeat(np.arange(G), half)
    s2 = np.tile(np.arange(1, half + 1), G)
    m_s, b_s, conv = curve_tangents(model, radar, gx[g2], gy[g2], sector_mid_l[s2 - 1],
                                    side[g2])
    # Eq. 9 with the tangent's (m_s, b_s): signed distance to the local centerline
    n_t = (gy[g2] - (m_s * gx[g2] + b_s)) / np.sqrt(1 + m_s * m_s)
    r3 = np.repeat(np.arange(len(g2)), len(h))          # every pair at every height
    h3 = np.tile(h, len(g2))
    ig, sec, _, tx, ty, lp = candidates(model, radar, algo, gx[g2[r3]], gy[g2[r3]],
                                        seg[g2[r3]], n_t[r3],
                                        tangent=(m_s[r3], b_s[r3], n_t[r3]), h_car=h3)
    own = (sec == s2[r3[ig]]) & conv[r3[ig]]
    return g2[r3[ig[own]]], sec[own], tx[own], ty[own], lp[own], h3[ig[own]]
