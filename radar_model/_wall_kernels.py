"""Compiled kernel (numba) of walls.kirchhoff_d2's sum over the arc: a plain loop per
bounce over its samples instead of (bounces x samples) numpy arrays.
walls._kirchhoff_sum_numpy is its reference; tests/test_walls.py checks them equal.

cache=True: compiled once per machine into __pycache__ (numba's cache).
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def kirchhoff_sum(lo, hi, nR, zR, nP, zP, xtot, a, k, ph0, n):
    """(K,) |sum over n samples of phi in [lo, hi] of amp x taper x exp(-j k (path -
    ph0))| x dphi x a (walls.kirchhoff_d2's curved integral)."""
    K = lo.shape[0]
    out = np.zeros(K)
    for i in range(K):
        dphi = (hi[i] - lo[i]) / (n - 1)
        re = 0.0
        im = 0.0
        for j in range(n):
            u = j / (n - 1)
            phi = lo[i] + (hi[i] - lo[i]) * u
            xn = a * math.sin(phi)
            xz = a * math.cos(phi)
            dR = math.hypot(nR[i] - xn, zR[i] - xz)
            dP = math.hypot(nP[i] - xn, zP[i] - xz)
            D = dR + dP
            path = math.sqrt(xtot[i] * xtot[i] + D * D)
            amp = 1.0 / math.sqrt((D / path) ** 3 * (1.0 / dR + 1.0 / dP))
            edge = min(u, 1.0 - u) / 0.25
            if edge >= 1.0:
                taper = 1.0
            else:
                s = math.sin(0.5 * math.pi * max(edge, 0.0))
                taper = s * s
            ph = -k * (path - ph0[i])
            w = amp * taper
            re += w * math.cos(ph)
            im += w * math.sin(ph)
        out[i] = math.hypot(re, im) * dphi * a
    return out
