"""Compiled kernel (numba) of scene.segments_blocked's slab test: a plain loop over
segments and boxes that stops at the first box a segment crosses, instead of the dense
(segments x boxes x 3) numpy arrays. scene._segments_blocked_numpy is its reference;
tests/test_reflectors.py checks them equal on random and on real frames.

cache=True: compiled once per machine into __pycache__ (numba's cache).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def slab_any(a, b, cx, cy, cz, cu, su, hu, hv, hz, own, skip, eps, guard):
    """(S,) bool: segment a[s] -> b[s] crosses some box j (centre cx, cy, cz; heading
    cos cu, sin su; half sizes hu, hv, hz) with own[j] not in skip[s, :], strictly
    between its ends (parametric eps); directions under ``guard`` are set to it, as in
    the numpy reference."""
    S = a.shape[0]
    B = cx.shape[0]
    K = skip.shape[1]
    out = np.zeros(S, np.bool_)
    for s in range(S):
        rx = b[s, 0] - a[s, 0]
        ry = b[s, 1] - a[s, 1]
        rz = b[s, 2] - a[s, 2]
        for j in range(B):
            skipped = False
            for k in range(K):
                if own[j] == skip[s, k]:
                    skipped = True
            if skipped:
                continue
            dx = a[s, 0] - cx[j]
            dy = a[s, 1] - cy[j]
            dz = a[s, 2] - cz[j]
            tmin = -np.inf
            tmax = np.inf
            for ax in range(3):
                if ax == 0:
                    p = dx * cu[j] + dy * su[j]
                    q = rx * cu[j] + ry * su[j]
                    h = hu[j]
                elif ax == 1:
                    p = -dx * su[j] + dy * cu[j]
                    q = -rx * su[j] + ry * cu[j]
                    h = hv[j]
                else:
                    p = dz
                    q = rz
                    h = hz[j]
                if abs(q) < guard:
                    q = guard
                t1 = (-h - p) / q
                t2 = (h - p) / q
                lo = min(t1, t2)
                hi = max(t1, t2)
                if lo > tmin:
                    tmin = lo
                if hi < tmax:
                    tmax = hi
            if tmin < tmax and tmax > eps and tmin < 1 - eps:
                out[s] = True
                break
    return out
