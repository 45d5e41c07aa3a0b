"""Compiled kernel (numba) of walls.kirchhoff_d2's sums over the arc: a plain loop per
bounce over its samples instead of (bounces x samples) numpy arrays.
walls._kirchhoff_sum_numpy is its reference; tests/test_walls.py checks them equal.

cache=True: compiled once per machine into __pycache__ (numba's cache).
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def _arc_point(phi, nR, zR, nP, zP, xtot, a):
    """The path R -> arc point at phi -> P, axially stationary (walls._section_path),
    and its stationary-phase amplitude 1 / sqrt((D / path)^3 (1 / dR + 1 / dP))."""
    xn = a * math.sin(phi)
    xz = a * math.cos(phi)
    dR = math.hypot(nR - xn, zR - xz)
    dP = math.hypot(nP - xn, zP - xz)
    D = dR + dP
    path = math.sqrt(xtot * xtot + D * D)
    return path, 1.0 / math.sqrt((D / path) ** 3 * (1.0 / dR + 1.0 / dP))


@numba.njit(cache=True)
def _edge_taper(x, lo, hi, w_lo, w_hi):
    """1 on [lo, hi], 0 outside, falling as sin^2 over w_lo from lo and over w_hi to hi
    (a width 0 is a hard side: the surface's own end)."""
    if x < lo or x > hi:
        return 0.0
    if w_lo > 0.0 and x < lo + w_lo:
        s = math.sin(0.5 * math.pi * (x - lo) / w_lo)
        return s * s
    if w_hi > 0.0 and x > hi - w_hi:
        s = math.sin(0.5 * math.pi * (hi - x) / w_hi)
        return s * s
    return 1.0


@numba.njit(cache=True)
def cell_sum(lo, hi, w_lo, w_hi, nR, zR, nP, zP, xtot, a, k, ph0, n):
    """(K,): |sum of amp x taper x exp(-j k (path - ph0))| x dphi x a over n[i] samples
    of phi in the cell [lo, hi] (the trapezoid rule), each side tapered over its w
    (walls.arc_cells; 0 would be a hard side)."""
    K = lo.shape[0]
    out = np.zeros(K)
    for i in range(K):
        m = n[i]
        dphi = (hi[i] - lo[i]) / (m - 1)
        re = 0.0
        im = 0.0
        for j in range(m):
            phi = lo[i] + dphi * j
            path, amp = _arc_point(phi, nR[i], zR[i], nP[i], zP[i], xtot[i], a)
            w = _edge_taper(phi, lo[i], hi[i], w_lo[i], w_hi[i])
            if j == 0 or j == m - 1:
                w *= 0.5
            ph = -k * (path - ph0[i])
            re += w * amp * math.cos(ph)
            im += w * amp * math.sin(ph)
        out[i] = math.hypot(re, im) * dphi * a
    return out


@numba.njit(cache=True)
def kirchhoff_sum(lo, hi, w_lo, w_hi, lo_in, hi_in, w_lo_in, w_hi_in, nR, zR, nP, zP, xtot,
                  a, k, ph0, n):
    """(K, 2): |sum of amp x taper x exp(-j k (path - ph0))| x dphi x a over n[i] samples
    of phi in [lo, hi], with the taper of the whole window (column 0) and of the inner
    window [lo_in, hi_in] (column 1; walls.kirchhoff_d2's convergence check); tapers as
    _edge_taper's."""
    K = lo.shape[0]
    out = np.zeros((K, 2))
    for i in range(K):
        m = n[i]
        dphi = (hi[i] - lo[i]) / (m - 1)
        re0 = 0.0
        im0 = 0.0
        re1 = 0.0
        im1 = 0.0
        for j in range(m):
            phi = lo[i] + dphi * j
            path, amp = _arc_point(phi, nR[i], zR[i], nP[i], zP[i], xtot[i], a)
            ph = -k * (path - ph0[i])
            c = amp * math.cos(ph)
            s = amp * math.sin(ph)
            t0 = _edge_taper(phi, lo[i], hi[i], w_lo[i], w_hi[i])
            t1 = _edge_taper(phi, lo_in[i], hi_in[i], w_lo_in[i], w_hi_in[i])
            re0 += t0 * c
            im0 += t0 * s
            re1 += t1 * c
            im1 += t1 * s
        out[i, 0] = math.hypot(re0, im0) * dphi * a
        out[i, 1] = math.hypot(re1, im1) * dphi * a
    return out
