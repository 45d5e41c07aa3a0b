"""Vectorized tunnel geometry: centerline, arc length, road frame, lanes, cross-section.

Every function takes numpy arrays (or scalars) and returns new arrays; inputs
are never modified. Frames (DESIGN.md):

* tunnel frame (x, y, z): origin on the centerline at road level at the
  entrance portal, x along the initial direction, y left, z up; metres.
* road frame (s, n): station s = arc length along the centerline from the
  entrance portal (negative on the approach road, > length_m on the
  departure road), lateral offset n, left positive; metres.

The centerline is the cubic of mmTunnel Eq. 1 for 0 <= s <= length_m and its
straight tangent extensions outside the portals (the approach and departure
roads), so the whole road is C1.
"""

from __future__ import annotations

import numpy as np

from .spec import TunnelSpec

# Gauss-Legendre nodes/weights on [-1, 1] for the arc-length integral; the
# integrand sqrt(1 + y'^2) is analytic and, for road-like curvature, 24 nodes
# give ~1e-13 relative accuracy over the whole tunnel (checked against
# scipy.integrate.quad in the tests).
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(24)
_NEWTON_ITER = 12
_NEWTON_TOL_M = 1e-11  # stop once every Newton step is below this


def _d1(a, x):
    return a[1] + 2 * a[2] * x + 3 * a[3] * x * x


def _d2(a, x):
    return 2 * a[2] + 6 * a[3] * x


def _poly(a, x):
    return a[0] + x * (a[1] + x * (a[2] + x * a[3]))


def s_of_x_cubic(a, x) -> np.ndarray:
    """Arc length of the cubic from x=0 to x: integral of sqrt(1 + y'(u)^2) du, metres.

    Args:
        a: (a0, a1, a2, a3) coefficients.
        x: (...,) float, tunnel-frame x, metres (negative gives negative s).
    """
    x = np.asarray(x, dtype=float)
    half = x[..., None] / 2.0
    u = half * (_GL_NODES + 1.0)
    return np.sum(half * _GL_WEIGHTS * np.sqrt(1.0 + _d1(a, u) ** 2), axis=-1)


def x_of_s_cubic(a, s) -> np.ndarray:
    """Inverse of :func:`s_of_x_cubic` by Newton's method (ds/dx = sqrt(1 + y'^2)), metres."""
    s = np.asarray(s, dtype=float)
    x = s.copy()
    for _ in range(_NEWTON_ITER):
        dx = (s_of_x_cubic(a, x) - s) / np.sqrt(1.0 + _d1(a, x) ** 2)
        x = x - dx
        if not np.any(np.abs(dx) > _NEWTON_TOL_M):
            break
    return x


# -- centerline ------------------------------------------------------------------------


def centerline_y(spec: TunnelSpec, x) -> np.ndarray:
    """Centerline y at tunnel-frame x (Eq. 1) on the cubic part, metres."""
    return _poly(spec.centerline, np.asarray(x, dtype=float))


def centerline_heading_at_x(spec: TunnelSpec, x) -> np.ndarray:
    """Centerline heading at tunnel-frame x, radians CCW from +x (atan of Eq. 1's slope).

    Outside [0, x_end] the heading is that of the straight extension.
    """
    x = np.clip(np.asarray(x, dtype=float), 0.0, spec.x_end)
    return np.arctan(_d1(spec.centerline, x))


def _ends(spec: TunnelSpec):
    a = spec.centerline
    h0 = float(np.arctan(_d1(a, 0.0)))
    h1 = float(np.arctan(_d1(a, spec.x_end)))
    p1 = np.array([spec.x_end, float(_poly(a, spec.x_end))])
    return h0, h1, p1


def s_of_x(spec: TunnelSpec, x) -> np.ndarray:
    """Station s of the centerline point with tunnel-frame x, metres (whole road)."""
    x = np.asarray(x, dtype=float)
    h0, h1, _ = _ends(spec)
    inside = s_of_x_cubic(spec.centerline, np.clip(x, 0.0, spec.x_end))
    before = x / np.cos(h0)
    after = spec.length_m + (x - spec.x_end) / np.cos(h1)
    return np.where(x < 0, before, np.where(x > spec.x_end, after, inside))


def x_of_s(spec: TunnelSpec, s) -> np.ndarray:
    """Tunnel-frame x of the centerline point at station s, metres (whole road)."""
    s = np.asarray(s, dtype=float)
    h0, h1, _ = _ends(spec)
    inside = x_of_s_cubic(spec.centerline, np.clip(s, 0.0, spec.length_m))
    before = s * np.cos(h0)
    after = spec.x_end + (s - spec.length_m) * np.cos(h1)
    return np.where(s < 0, before, np.where(s > spec.length_m, after, inside))


def centerline_at_s(spec: TunnelSpec, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centerline point and heading at station s.

    Returns:
        x, y: (...,) float, tunnel frame, metres; heading: (...,) radians CCW from +x.
    """
    s = np.asarray(s, dtype=float)
    h0, h1, p1 = _ends(spec)
    xc = x_of_s_cubic(spec.centerline, np.clip(s, 0.0, spec.length_m))
    yc = _poly(spec.centerline, xc)
    hc = np.arctan(_d1(spec.centerline, xc))
    before = s < 0
    after = s > spec.length_m
    ds = np.where(before, s, np.where(after, s - spec.length_m, 0.0))
    h = np.where(before, h0, np.where(after, h1, hc))
    x = np.where(before | after, np.where(before, 0.0, p1[0]) + ds * np.cos(h), xc)
    y = np.where(before | after, np.where(before, 0.0, p1[1]) + ds * np.sin(h), yc)
    return x, y, h


# -- road frame ---------------------------------------------------------------------


def road_to_tunnel(spec: TunnelSpec, s, n) -> tuple[np.ndarray, np.ndarray]:
    """Road frame (s, n) -> tunnel frame (x, y), metres. n is left positive."""
    n = np.asarray(n, dtype=float)
    xc, yc, h = centerline_at_s(spec, s)
    return xc - n * np.sin(h), yc + n * np.cos(h)


def tunnel_to_road(spec: TunnelSpec, x, y) -> tuple[np.ndarray, np.ndarray]:
    """Tunnel frame (x, y) -> road frame (s, n), metres.

    The foot point on the cubic minimizes (u - x)^2 + (f(u) - y)^2; Newton on its
    derivative g(u) = (u - x) + (f(u) - y) f'(u), g'(u) = 1 + f'^2 + (f - y) f''.
    Points whose foot lies beyond a portal are projected on the straight road there.
    Unique for |n| below the radius of curvature (TunnelSpec guarantees it inside
    the tunnel).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    x, y = np.broadcast_arrays(x, y)
    a = spec.centerline
    u = x.copy()
    for _ in range(_NEWTON_ITER):
        f = _poly(a, u)
        d1 = _d1(a, u)
        g = (u - x) + (f - y) * d1
        dg = 1.0 + d1 * d1 + (f - y) * _d2(a, u)
        du = g / dg
        u = u - du
        if not np.any(np.abs(du) > _NEWTON_TOL_M):
            break
    f = _poly(a, u)
    d1 = _d1(a, u)
    norm = np.sqrt(1.0 + d1 * d1)
    s_in = s_of_x_cubic(a, u)
    n_in = (1.0 * (y - f) - d1 * (x - u)) / norm  # cross(t, p - c), t = (1, d1)/norm

    h0, h1, p1 = _ends(spec)
    # straight approach road through the origin with heading h0
    s_b = x * np.cos(h0) + y * np.sin(h0)
    n_b = -x * np.sin(h0) + y * np.cos(h0)
    # straight departure road from the exit portal with heading h1
    dx, dy = x - p1[0], y - p1[1]
    s_a = spec.length_m + dx * np.cos(h1) + dy * np.sin(h1)
    n_a = -dx * np.sin(h1) + dy * np.cos(h1)

    before = (u < 0) & (s_b < 0)
    after = (u > spec.x_end) & (s_a > spec.length_m)
    s = np.where(before, s_b, np.where(after, s_a, s_in))
    n = np.where(before, n_b, np.where(after, n_a, n_in))
    return s, n


# -- lanes and the drivable boundary ------------------------------------------------


def lane_offsets(spec: TunnelSpec) -> np.ndarray:
    """Lateral offset n of each lane centre, (lanes,), metres; index 0 is the rightmost
    lane (SUMO's lane index)."""
    k = np.arange(spec.lanes, dtype=float)
    return (k + 0.5 - spec.lanes / 2.0) * spec.lane_width_m


def lane_center(spec: TunnelSpec, lane: int, s) -> tuple[np.ndarray, np.ndarray]:
    """Tunnel-frame (x, y) of lane ``lane``'s centre line at stations s, metres."""
    if not 0 <= lane < spec.lanes:
        raise ValueError(f"lane must be in [0, {spec.lanes - 1}], got {lane!r}")
    s = np.asarray(s, dtype=float)
    return road_to_tunnel(spec, s, np.full_like(s, lane_offsets(spec)[lane]))


def drivable_boundary(spec: TunnelSpec, s) -> tuple[np.ndarray, np.ndarray]:
    """The drivable-lane boundary lines at stations s: (right, left), each (..., 2)
    tunnel-frame xy, metres. Points between them are 'normal', outside 'ghost'
    (mmTunnel Section 2.1)."""
    s = np.asarray(s, dtype=float)
    half = spec.road_width_m / 2.0
    right = np.stack(road_to_tunnel(spec, s, np.full_like(s, -half)), axis=-1)
    left = np.stack(road_to_tunnel(spec, s, np.full_like(s, half)), axis=-1)
    return right, left


def on_road(spec: TunnelSpec, x, y) -> np.ndarray:
    """True where tunnel-frame (x, y) lies within the drivable lanes (|n| <= width/2)."""
    _, n = tunnel_to_road(spec, x, y)
    return np.abs(n) <= spec.road_width_m / 2.0


# -- cross-section ------------------------------------------------------------------


def cross_section(spec: TunnelSpec, num: int = 181) -> tuple[np.ndarray, np.ndarray]:
    """The true cross-section: the circular arc above the road, sampled at ``num``
    points from the right floor edge over the roof to the left one.

    Returns:
        n: (num,) lateral offset, metres (left positive); z: (num,) height above the
        road, metres. The arc spans 2 pi - 2 arccos(H_center / R) (Eq. 2, N = 1)
        and meets the road at n = -+sqrt(R^2 - H_center^2).
    """
    half_span = spec.arc_span_rad / 2.0
    # angle from the upward vertical, measured towards the left (+n)
    phi = np.linspace(-half_span, half_span, num)
    return spec.radius_m * np.sin(phi), spec.center_height_m + spec.radius_m * np.cos(phi)


def roof_height(spec: TunnelSpec, n) -> np.ndarray:
    """Height of the tunnel surface above the road at lateral offset n, metres;
    NaN outside the floor (|n| > sqrt(R^2 - H_center^2))."""
    n = np.asarray(n, dtype=float)
    r2 = spec.radius_m**2 - n * n
    out = np.full(n.shape, np.nan)
    ok = np.abs(n) <= spec.floor_half_width_m
    out[ok] = spec.center_height_m + np.sqrt(r2[ok])
    return out


def inside_cross_section(spec: TunnelSpec, n, z) -> np.ndarray:
    """True where (n, z) is inside the tunnel's free cross-section (above the road,
    inside the circle)."""
    n = np.asarray(n, dtype=float)
    z = np.asarray(z, dtype=float)
    return (z >= 0) & (n * n + (z - spec.center_height_m) ** 2 <= spec.radius_m**2)
