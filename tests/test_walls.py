"""radar_model.walls: wall reflection by physics, against independent calculations
(the incidence-angle Fresnel formulas with the ITU-R P.2040 permittivity worked by hand,
a rotated frame for the polarisation, the circular mirror's equation, and a numerical
ray tube reflected off the exact cylinder)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from radar_model import walls
from radar_model.lobing import ITU_CONCRETE_ABCD

F = 77e9
LAM = 299_792_458.0 / F
EPS0 = 8.8541878128e-12


def _eps_by_hand(abcd=ITU_CONCRETE_ABCD):
    a, b, c, d = abcd
    f = F / 1e9
    return a * f ** b - 1j * (c * f ** d) / (2 * math.pi * F * EPS0)


def _fresnel_incidence(theta, eps):
    """Textbook Fresnel with the incidence angle theta from the normal (Born & Wolf)."""
    root = np.sqrt(eps - np.sin(theta) ** 2 + 0j)
    te = (np.cos(theta) - root) / (np.cos(theta) + root)
    tm = (eps * np.cos(theta) - root) / (eps * np.cos(theta) + root)
    return te, tm


def _ray(psi, normal):
    """A unit ray meeting a plane of unit ``normal`` at grazing angle psi, travelling
    along +x as far as the plane allows."""
    n = np.asarray(normal, dtype=float)
    t = np.array([1.0, 0.0, 0.0]) - n[0] * n
    t /= np.linalg.norm(t)
    return math.cos(psi) * t - math.sin(psi) * n


@pytest.mark.parametrize("psi_deg", [2.0, 10.0, 30.0])
def test_fresnel_of_a_side_wall_and_the_roof_against_the_textbook_formula(psi_deg):
    """A vertical field: TE on a vertical side wall, TM on the roof; |Gamma| with the
    ITU-R P.2040-1 concrete permittivity worked by hand (5.31 - 0.256j at 77 GHz)."""
    psi = math.radians(psi_deg)
    eps = _eps_by_hand()
    assert eps == pytest.approx(5.31 - 0.2557j, abs=1e-3)
    te, tm = _fresnel_incidence(math.pi / 2 - psi, eps)
    side = np.array([[0.0, 1.0, 0.0]])                     # the left wall, normal to +y
    roof = np.array([[0.0, 0.0, -1.0]])
    g_side = walls.fresnel_coefficient(_ray(psi, side[0])[None], side, eps, "V")
    g_roof = walls.fresnel_coefficient(_ray(psi, roof[0])[None], roof, eps, "V")
    assert abs(g_side[0]) == pytest.approx(abs(te), rel=1e-12)
    assert abs(g_roof[0]) == pytest.approx(abs(tm), rel=1e-12)
    # horizontal polarisation swaps the roles
    assert abs(walls.fresnel_coefficient(_ray(psi, roof[0])[None], roof, eps, "H")[0]) == (
        pytest.approx(abs(te), rel=1e-12))


def test_the_bounce_loss_at_the_twins_median_grazing_angle():
    """4.7 deg (the median grazing angle of the twin's bounces): 0.7 dB as TE, 3.7 dB as
    TM (docs/research/issue14/sources.md, table M2, computed independently), against the
    constant 6 dB of the constant model; concrete's 0.5 mm roughness adds 0.08 dB."""
    psi = math.radians(4.7)
    te, tm = _fresnel_incidence(math.pi / 2 - psi, _eps_by_hand())
    assert -20 * math.log10(abs(te)) == pytest.approx(0.7, abs=0.06)
    assert -20 * math.log10(abs(tm)) == pytest.approx(3.7, abs=0.06)
    side = np.array([[0.0, 1.0, 0.0]])
    loss = walls.bounce_loss_db(_ray(psi, side[0])[None], side, np.array([[1.0, 0, 0]]),
                                np.array([50.0]), np.array([50.0]), "concrete", F, "V", None)
    g = (4 * math.pi * 0.5e-3 * math.sin(psi) / LAM) ** 2
    assert loss[0] == pytest.approx(-20 * math.log10(abs(te)) + 10 * g / math.log(10),
                                    abs=1e-9)
    assert 10 * g / math.log(10) == pytest.approx(0.076, abs=0.005)


@pytest.mark.parametrize("beta_deg", [0.0, 30.0, 45.0, 70.0, 90.0])
def test_the_polarisation_splits_on_a_tilted_facet_as_in_its_own_frame(beta_deg):
    """A facet of the arc tilted beta from the roof (normal beta off the downward
    vertical): in a frame rotated so the facet is the roof, the TE basis is y' and
    the TM basis the x'z' plane; the co-polar coefficient worked there by hand."""
    beta, psi = math.radians(beta_deg), math.radians(5.0)
    eps = _eps_by_hand()
    rot = Rotation.from_rotvec([beta, 0.0, 0.0])           # about the tunnel axis x
    n = rot.apply([0.0, 0.0, -1.0])
    k = _ray(psi, n)
    got = walls.fresnel_coefficient(k[None], n[None], eps, "V")[0]
    # the facet's own frame: rotate everything back so that n' = -z
    back = rot.inv()
    kp = back.apply(k)
    z = np.array([0.0, 0.0, 1.0])
    p = z - (z @ k) * k
    p /= np.linalg.norm(p)
    k2 = k - 2 * (k @ n) * n
    p2 = z - (z @ k2) * k2
    p2 /= np.linalg.norm(p2)
    pp, pp2, kp2 = back.apply(p), back.apply(p2), back.apply(k2)
    # roof frame: TE along y'; TM unit vectors e_p = y' x k (incident), y' x k2 (reflected)
    y = np.array([0.0, 1.0, 0.0])
    te, tm = _fresnel_incidence(math.pi / 2 - psi, eps)
    # the sign of e_s (here +y' or -y') drops out of both products
    want = te * (pp @ y) * (pp2 @ y) + tm * (pp @ np.cross(y, kp)) * (pp2 @ np.cross(y, kp2))
    assert got == pytest.approx(complex(want), abs=1e-12)
    if beta_deg == 0.0:
        assert got == pytest.approx(complex(tm), abs=1e-12)
    if beta_deg == 90.0:
        assert got == pytest.approx(complex(te), abs=1e-9)


def test_roughness_factor_by_hand():
    h, psi = 1.0e-3, math.radians(10.0)
    g = (4 * math.pi * h * math.sin(psi) / LAM) ** 2
    assert walls.roughness_factor(math.sin(psi), h, LAM) == pytest.approx(math.exp(-g), rel=1e-12)
    assert g == pytest.approx(0.3139, abs=1e-3)
    assert walls.roughness_factor(0.0, h, LAM) == 1.0


def test_focusing_at_the_crown_is_the_circular_mirrors():
    """A cylinder of radius a along x. A ray along the axis meeting the crown at grazing
    psi focuses in the transverse plane with kappa = 2 sin psi / a; a ray in the
    cross-section at incidence theta obeys the mirror equation 1/s1 + 1/s' = 2/(a cos
    theta), and the power at s2 relative to a flat mirror is |s'/(s' - s2)| (s1 + s2)/s1."""
    a = 5.5
    crown_n = np.array([[0.0, 0.0, -1.0]])
    axis = np.array([[1.0, 0.0, 0.0]])
    psi = math.radians(4.0)
    k = _ray(psi, crown_n[0])[None]
    kap = walls.focusing_curvature(k, crown_n, axis, a)
    assert kap[0] == pytest.approx(2 * math.sin(psi) / a, rel=1e-12)
    theta = math.radians(25.0)                              # in the cross-section (y, z)
    k = np.array([[0.0, math.sin(theta), math.cos(theta)]])
    kap = walls.focusing_curvature(k, crown_n, axis, a)
    assert kap[0] == pytest.approx(2 / (a * math.cos(theta)), rel=1e-12)
    for s1, s2 in [(3.0, 8.0), (1.0, 0.5), (2.0, 30.0)]:
        sp = 1 / (2 / (a * math.cos(theta)) - 1 / s1)
        want = abs(sp / (sp - s2)) * (s1 + s2) / s1
        got = walls.divergence_factor(kap, s1, s2, LAM, 1e3)[0]
        assert got == pytest.approx(want, rel=1e-9)


def _hit_cylinder(o, d, a):
    """Ray o + t d (t > 0) against the cylinder y^2 + z^2 = a^2 from inside."""
    A = d[..., 1] ** 2 + d[..., 2] ** 2
    B = 2 * (o[..., 1] * d[..., 1] + o[..., 2] * d[..., 2])
    C = o[..., 1] ** 2 + o[..., 2] ** 2 - a * a
    t = (-B + np.sqrt(B * B - 4 * A * C)) / (2 * A)
    return o + t[..., None] * d


def _tube_area(R, k, a, s2, delta, flat_normal=None):
    """Area at distance s2 beyond the mirror of a ray tube of three rays leaving R (the
    central one along k, two tilted by delta): reflected off the cylinder of radius a,
    or off the plane tangent to it at the central hit (flat_normal given)."""
    e1 = np.cross(k, [1.0, 0.3, 0.2])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(k, e1)
    dirs = np.stack([k, k + delta * e1, k + delta * e2])
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    q0 = _hit_cylinder(R, k, a)
    if flat_normal is None:
        q = _hit_cylinder(np.broadcast_to(R, dirs.shape), dirs, a)
        n = -np.column_stack([np.zeros(3), q[:, 1], q[:, 2]]) / a
    else:
        t = ((q0 - R) @ flat_normal) / (dirs @ flat_normal)
        q = R + t[:, None] * dirs
        n = np.broadcast_to(flat_normal, (3, 3))
    r = dirs - 2 * np.einsum("ij,ij->i", dirs, n)[:, None] * n
    c = q[0] + s2 * r[0]                                    # the plane normal to the
    t = ((c - q) @ r[0]) / (r @ r[0])                       # central reflected ray
    x = q + t[:, None] * r
    return np.linalg.norm(np.cross(x[1] - x[0], x[2] - x[0]))


@pytest.mark.parametrize("case", range(6))
def test_divergence_against_a_numerical_ray_tube_off_the_exact_cylinder(case):
    """Oblique rays (lateral and vertical components, as a radar on the axis sees a car
    off the axis via the wall): D^2 = tube area off the tangent plane / off the
    cylinder, three rays 1e-6 rad apart, away from the caustic."""
    rng = np.random.default_rng(40 + case)
    a = 5.5
    while True:                     # geometries away from the caustic (see the next test)
        R = np.array([0.0, rng.uniform(-4.0, 4.0), rng.uniform(-2.5, 2.5)])
        az, el = rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.4)
        k = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        k /= np.linalg.norm(k)
        q0 = _hit_cylinder(R, k, a)
        n0 = -np.array([0.0, q0[1], q0[2]]) / a
        s1 = np.linalg.norm(q0 - R)
        s2 = rng.uniform(0.1, 2.0) * s1
        kap = walls.focusing_curvature(k[None], n0[None], np.array([[1.0, 0.0, 0.0]]), a)
        if abs(1 - kap[0] * s1 * s2 / (s1 + s2)) > 0.3:
            break
    d2 = walls.divergence_factor(kap, s1, s2, LAM, 1e3)[0]
    tube = _tube_area(R, k, a, s2, 1e-6, flat_normal=None)
    flat = _tube_area(R, k, a, s2, 1e-6, flat_normal=n0)
    assert d2 == pytest.approx(flat / tube, rel=2e-3)


def test_the_caustic_is_bounded_by_the_lit_arc_and_the_factor_is_reciprocal():
    kap = np.array([0.04])
    s1 = 50.0
    s2 = 1 / (kap[0] - 1 / s1)                                # exactly on the caustic
    W = 5.5 * 2.5                                             # the lit arc's width, m
    d2 = walls.divergence_factor(kap, s1, s2, LAM, W)[0]
    L = s1 * s2 / (s1 + s2)
    assert d2 == pytest.approx(W ** 2 / (LAM * L), rel=1e-12)  # |integral| <= W
    off = walls.divergence_factor(kap, s1, 0.5 * s2, LAM, W)[0]
    assert off == pytest.approx(1 / abs(1 - kap[0] * s1 * 0.5 * s2 / (s1 + 0.5 * s2)), rel=1e-12)
    # the way back: s1 and s2 swapped, the same factor
    for a, b in [(20.0, 80.0), (5.0, 300.0)]:
        assert walls.divergence_factor(kap, a, b, LAM, W)[0] == pytest.approx(
            walls.divergence_factor(kap, b, a, LAM, W)[0], rel=1e-12)


def _kirchhoff_crown_d2(a, psi, s1, s2, span_rad, n=40001):
    """(From review rev14a.) Power of a crown bounce off the exact cylinder (radius a,
    axis x) relative to a flat mirror, by a Kirchhoff integral over the circumferential
    angle (the axial one by stationary phase, per angle, from the exact path lengths), a
    soft taper at +-span/2."""
    k = 2 * math.pi / LAM
    S = np.array([-s1 * math.cos(psi), 0.0, a - s1 * math.sin(psi)])
    T = np.array([s2 * math.cos(psi), 0.0, a - s2 * math.sin(psi)])
    phi = np.linspace(-span_rad / 2, span_rad / 2, n)
    out = []
    for cyl in (True, False):
        def path(X):
            M = (np.stack([X, a * np.sin(phi), a * np.cos(phi)], -1) if cyl else
                 np.stack([X, a * phi, np.full_like(phi, a)], -1))
            return np.linalg.norm(M - S, axis=-1) + np.linalg.norm(M - T, axis=-1)
        X, h = np.zeros_like(phi), 1e-3
        for _ in range(20):
            f0, fp, fm = path(X), path(X + h), path(X - h)
            X = X - (fp - fm) / (2 * h) / ((fp - 2 * f0 + fm) / h ** 2)
        f0, h = path(X), 1e-2
        amp = np.sqrt(2 * math.pi / (k * (path(X + h) - 2 * f0 + path(X - h)) / h ** 2))
        w = np.exp(-(phi / (0.4 * span_rad)) ** 8)
        out.append(abs(np.sum(amp * w * np.exp(-1j * k * (f0 - s1 - s2)))))
    return (out[0] / out[1]) ** 2


def test_the_focusing_against_a_kirchhoff_integral_over_the_arc():
    """(Review rev14a.) Off the caustic the integral over the exact cylinder is the
    geometrical-optics D^2; on the crown's caustic (s1 = s2 = a / sin psi: the path
    length is the same over the whole arc) it stays under the lit-arc bound W^2 /
    (lambda L) (an earlier cap from the circle's quartic term alone was 5 dB under it)."""
    a, psi, span = 5.5, math.radians(4.7), 1.2
    kap = 2 * math.sin(psi) / a
    s1 = s2 = 40.0
    go = walls.divergence_factor(np.array([kap]), s1, s2, LAM, a * span)[0]
    assert _kirchhoff_crown_d2(a, psi, s1, s2, span) == pytest.approx(go, rel=0.02)
    s = a / math.sin(psi)
    cap = walls.divergence_factor(np.array([kap]), s, s, LAM, a * span)[0]
    kirchhoff = _kirchhoff_crown_d2(a, psi, s, s, span)
    assert kirchhoff <= cap and kirchhoff > 0.1 * cap, (kirchhoff, cap)


def _kirchhoff_general_d2(S, T, a, hc, span_rad, n=40001):
    """A bounce off the exact cylinder (axis x, centre height hc, radius a) between 3D
    points S and T, relative to the tangent plane at its specular point: the Kirchhoff
    integral over the whole lit arc |phi| <= span/2 (soft taper at its ends), the axial
    coordinate by stationary phase per angle from the exact 3D path lengths (Newton on
    x), as _kirchhoff_crown_d2; the tangent plane's integral the same way."""
    k = 2 * math.pi / LAM
    S, T = np.asarray(S, float), np.asarray(T, float)

    def total(M):
        return np.linalg.norm(M - S, axis=-1) + np.linalg.norm(M - T, axis=-1)

    def integral(points, weights):
        X = np.zeros(len(weights)) + 0.5 * (S[0] + T[0])
        h = 1e-3
        for _ in range(60):         # Newton, steps clipped (the path is convex in x)
            f0, fp, fm = total(points(X)), total(points(X + h)), total(points(X - h))
            curv = np.maximum((fp - 2 * f0 + fm) / h ** 2, 1e-9)
            X = X - np.clip((fp - fm) / (2 * h) / curv, -5.0, 5.0)
        f0, h = total(points(X)), 1e-2
        amp = np.sqrt(2 * math.pi / (k * (total(points(X + h)) - 2 * f0 + total(points(X - h)))
                                     / h ** 2))
        return np.sum(amp * weights * np.exp(-1j * k * f0)), f0

    phi = np.linspace(-span_rad / 2, span_rad / 2, n)
    taper = np.exp(-(phi / (0.45 * span_rad)) ** 16)
    arc = lambda X: np.stack([X, a * np.sin(phi), hc + a * np.cos(phi)], -1)   # noqa: E731
    curved, path = integral(arc, taper * a * (phi[1] - phi[0]))
    p0 = phi[np.argmin(path)]                           # the specular angle
    t = np.linspace(-3.0, 3.0, n)       # +-3 m: ~10 Fresnel zones, clear of a wall radar
    x0 = np.array([a * math.sin(p0), hc + a * math.cos(p0)])
    tau = np.array([math.cos(p0), -math.sin(p0)])
    plane = lambda X: np.stack([X, x0[0] + t * tau[0], x0[1] + t * tau[1]], -1)  # noqa: E731
    flat, _ = integral(plane, np.exp(-(t / 2.7) ** 16) * (t[1] - t[0]))
    return abs(curved / flat) ** 2


@pytest.mark.parametrize("S, T", [
    ((0.0, 0.0, 5.1), (80.0, -2.0, 0.5)),        # axis mount, a car's bumper: near the caustic
    ((0.0, 0.0, 5.1), (120.0, 2.0, 0.05)),       # a road-fold centre
    ((0.0, -3.6, 5.1), (100.0, 2.0, 0.5)),       # wall mount
    ((0.0, 0.0, 5.1), (60.0, 1.8, 1.5)),         # off the caustic
])
def test_the_caustic_focusing_is_the_kirchhoff_integral(S, T):
    """walls.kirchhoff_d2 (a window of a few Fresnel/Airy/quartic scales, >= 129 samples,
    the unfolded axial path) against the brute-force integral over the whole lit arc
    (40001 samples, 3D Newton per angle), within 0.5 dB; off the caustic both are the
    geometrical-optics value."""
    a, hc = 5.5, 1.6
    span = 2 * math.pi - 2 * math.acos(hc / a)
    ref = _kirchhoff_general_d2(S, T, a, hc, span)
    S, T = np.array(S), np.array(T)
    # the specular angle by brute force, for the guess
    phi = np.linspace(-span / 2, span / 2, 20001)
    d = (np.hypot(S[1] - a * np.sin(phi), S[2] - hc - a * np.cos(phi))
         + np.hypot(T[1] - a * np.sin(phi), T[2] - hc - a * np.cos(phi)))
    got = walls.kirchhoff_d2(np.array([S[1]]), np.array([S[2] - hc]), np.array([T[1]]),
                             np.array([T[2] - hc]), np.array([T[0] - S[0]]), a, span / 2, LAM,
                             np.array([phi[np.argmin(d)]]))[0]
    assert abs(10 * math.log10(got / ref)) < 0.5, (got, ref)


def test_the_crowns_caustic_is_the_kirchhoff_integral_not_the_bound():
    """At the crown's caustic (s1 = s2 = a / sin psi) walls.kirchhoff_d2 is the
    integral of _kirchhoff_crown_d2 within 0.5 dB; off it, both are the GO value."""
    a, psi, span = 5.5, math.radians(4.7), 1.2
    for s in (a / math.sin(psi), 40.0, 80.0):
        z = a - s * math.sin(psi) - 0.0
        got = walls.kirchhoff_d2(np.array([0.0]), np.array([z]), np.array([0.0]), np.array([z]),
                                 np.array([2 * s * math.cos(psi)]), a, span / 2, LAM,
                                 np.array([0.01]))[0]
        ref = _kirchhoff_crown_d2(a, psi, s, s, span)
        assert abs(10 * math.log10(got / ref)) < 0.5, (s, got, ref)


def _reflect_field(E, k, n, g_te, g_tm):
    """(From review rev14a.) The reflected field vector of a plane wave (field E,
    direction k) off a plane of unit normal n: TE / TM components (basis e_s = k x n,
    e_p = e_s x k) times their coefficients, on the reflected basis (e_s, e_s x k')."""
    es = np.cross(k, n)
    es /= np.linalg.norm(es)
    k2 = k - 2 * (k @ n) * n
    return g_te * (E @ es) * es + g_tm * (E @ np.cross(es, k)) * np.cross(es, k2), k2


def _vertical(k):
    z = np.array([0.0, 0.0, 1.0])
    p = z - (k @ z) * k
    return p / np.linalg.norm(p)


@pytest.mark.parametrize("tilt_deg, material", [(45.0, "steel"), (20.0, "steel"),
                                                (45.0, "concrete"), (70.0, "concrete")])
def test_order3_follows_the_field_through_both_bounces(tilt_deg, material):
    """(Review rev14a.) A perfect conductor tilted 45 deg in the cross-section turns a
    vertical field horizontal at grazing (co-polar |Gamma| ~ 0.004, 48 dB one way); a
    polarisation-keeping scatterer sends that back and the second bounce turns it vertical
    again: the round trip is lossless, where twice the one-way co-polar loss would be
    ~97 dB. The order-3 loss against the field traced by hand, both bounces."""
    b, psi = math.radians(tilt_deg), math.radians(4.7)
    n = np.array([0.0, -math.sin(b), -math.cos(b)])
    t = np.array([1.0, 0.0, 0.0]) - n[0] * n
    t /= np.linalg.norm(t)
    k = math.cos(psi) * t - math.sin(psi) * n
    eps = None if material == "steel" else _eps_by_hand()
    if eps is None:
        g_te, g_tm = -1.0, 1.0
    else:
        te, tm = _fresnel_incidence(math.pi / 2 - psi, eps)
        g_te, g_tm = complex(te), complex(tm)
    e_p, k2 = _reflect_field(_vertical(k).astype(complex), k, n, g_te, g_tm)   # at P
    e_r, k3 = _reflect_field(e_p, -k2, n, g_te, g_tm)                         # back
    want = -10 * math.log10(abs(e_r @ _vertical(k3)) ** 2)
    h = walls.MATERIALS[material].roughness_rms_m
    g = (4 * math.pi * h * math.sin(psi) / LAM) ** 2
    got = walls.bounce_loss_db(k[None], n[None], np.array([[1.0, 0, 0]]), np.array([30.0]),
                               np.array([30.0]), material, F, "V", None, round_trip=True)[0]
    assert got == pytest.approx(want + 2 * 10 * g / math.log(10), abs=1e-9)
    if material == "steel" and tilt_deg == 45.0:
        assert want == pytest.approx(0.0, abs=0.01)
        one = walls.bounce_loss_db(k[None], n[None], np.array([[1.0, 0, 0]]), np.array([30.0]),
                                   np.array([30.0]), "steel", F, "V", None)[0]
        assert 2 * one > 90.0                     # what the one-way co-polar model charged


def test_a_perfect_conductor_and_an_unknown_material():
    side = np.array([[0.0, 1.0, 0.0]])
    k = _ray(math.radians(3.0), side[0])[None]
    loss = walls.bounce_loss_db(k, side, np.array([[1.0, 0, 0]]), np.array([40.0]),
                                np.array([40.0]), "steel", F, "V", None)
    g = (4 * math.pi * 0.1e-3 * math.sin(math.radians(3.0)) / LAM) ** 2
    assert loss[0] == pytest.approx(10 * g / math.log(10), abs=1e-12)
    with pytest.raises(ValueError, match="wall material must be one of"):
        walls.material("marble")


def test_the_wall_materials_are_the_tunnels():
    from sumo_networks.spec import WALL_MATERIALS
    assert tuple(walls.MATERIALS) == WALL_MATERIALS


@pytest.mark.parametrize("name", ["straight", "curved"])
def test_a_radar_with_physical_walls_loses_per_bounce_what_its_geometry_says(name):
    """Ideal points mode, the same frame with wall_reflection "constant" and "physical":
    direct paths unchanged; each order-2 path differs by one bounce's (6 dB - loss),
    each order-3 path by two, the loss worked from the path's own specular point,
    facet normal, scatterer and the tunnel's radius (Fresnel bounded by its TE and TM
    values, side walls TE, the focusing of the cross-section, 0.5 mm roughness)."""
    from dataclasses import replace

    from helpers import traffic

    from radar_model import Radar, RadarSpec, placement_pose
    from radar_model.lobing import fresnel_reflection
    from sumo_networks import preset

    tunnel = preset(name)
    pose = placement_pose(tunnel, "entrance")
    base = RadarSpec(ideal=True, vehicle_templates="grid")   # wall bounces only
    veh = traffic(tunnel, n=6, seed=3)
    out = {}
    for wr in ("constant", "physical"):
        radar = Radar(tunnel, replace(base, wall_reflection=wr), pose)
        sc, b = radar.propagate(veh)
        out[wr] = radar.paths(sc, b)
    c, f = out["constant"], out["physical"]
    assert len(c.range) == len(f.range) and (c.order == f.order).all()
    assert np.array_equal(c.snr_db[c.order == 1], f.snr_db[f.order == 1])
    fac = radar.facets
    eps = _eps_by_hand()
    for order in (2, 3):
        k = np.flatnonzero(c.order == order)
        assert len(k) > 10
        q, nrm = c.q[k], fac.normal[c.facet[k]]
        ray = (q - radar.xyz) / np.linalg.norm(q - radar.xyz, axis=1)[:, None]
        sin_psi = -np.einsum("ij,ij->i", ray, nrm)
        psi = np.arcsin(sin_psi)
        # the share of the vertical field that is TE: (z . e_s)^2 for a near-grazing ray
        es = np.cross(ray, nrm)
        es /= np.linalg.norm(es, axis=1)[:, None]
        g = (4 * math.pi * 0.5e-3 * sin_psi / LAM) ** 2
        te, tm = np.abs(fresnel_reflection(psi, eps, "H")), np.abs(fresnel_reflection(psi, eps, "V"))
        s1 = np.linalg.norm(q - radar.xyz, axis=1)
        s2 = np.linalg.norm(sc.xyz[c.sc[k]] - q, axis=1)          # Q to the scatterer
        kap = walls.focusing_curvature(ray, nrm, fac.along[c.facet[k]], tunnel.radius_m)
        d2 = walls.divergence_factor(kap, s1, s2, LAM, tunnel.radius_m * tunnel.arc_span_rad)
        assert (d2 > 1.0).mean() > 0.5                           # the roof focuses
        # near the caustic, the Kirchhoff integral in the bounce's segment cross-section
        near = np.flatnonzero(d2 > walls.CAUSTIC_GO_D2)
        if len(near):
            j = fac.segment[c.facet[k][near]]
            o, m, al = fac.seg_origin[j], fac.seg_left[j], fac.seg_along[j]
            P = sc.xyz[c.sc[k][near]]
            R, hc = radar.xyz, tunnel.center_height_m
            qq = q[near]
            sec = ((R[0] - o[:, 0]) * m[:, 0] + (R[1] - o[:, 1]) * m[:, 1],
                   np.full(len(near), R[2] - hc),
                   (P[:, 0] - o[:, 0]) * m[:, 0] + (P[:, 1] - o[:, 1]) * m[:, 1], P[:, 2] - hc,
                   (P[:, 0] - R[0]) * al[:, 0] + (P[:, 1] - R[1]) * al[:, 1])
            ang = np.arctan2((qq[:, 0] - o[:, 0]) * m[:, 0] + (qq[:, 1] - o[:, 1]) * m[:, 1],
                             qq[:, 2] - hc)
            kd = walls.kirchhoff_d2(*sec, tunnel.radius_m, tunnel.arc_span_rad / 2, LAM, ang)
            d2[near[np.isfinite(kd)]] = kd[np.isfinite(kd)]
            # not converged, R and P inside the circle: the integral over the bounce's cell
            cell = ~np.isfinite(kd) & (np.hypot(sec[0], sec[1]) < tunnel.radius_m) & (
                np.hypot(sec[2], sec[3]) < tunnel.radius_m)
            if cell.any():
                d2[near[cell]] = walls.arc_cell_d2(
                    *(x[cell] for x in sec), tunnel.radius_m,
                    np.full(int(cell.sum()), tunnel.arc_span_rad / 2), LAM, ang[cell])
        loss = (-20 * np.log10(abs(walls.fresnel_coefficient(ray, nrm, eps, "V")))
                + 10 * g / math.log(10) - 10 * np.log10(d2))
        if order == 2:
            np.testing.assert_allclose(f.snr_db[k] - c.snr_db[k], 6.0 - loss, atol=1e-9)
        else:                   # the field through both bounces (test_order3_follows...)
            rt = (-20 * np.log10(abs(walls.round_trip_coefficient(ray, nrm, eps, "V")))
                  + 2 * 10 * g / math.log(10) - 2 * 10 * np.log10(d2))
            np.testing.assert_allclose(f.snr_db[k] - c.snr_db[k], 12.0 - rt, atol=1e-9)
            # concrete: within 0.2 dB of twice the one-way co-polar loss (review rev14a)
            assert np.abs(rt - 2 * loss).max() < 0.3
        # bounds: between the TM and TE losses (the mix of the two), and side walls TE
        lo = -20 * np.log10(np.maximum(te, tm))
        hi = -20 * np.log10(np.minimum(te, tm))
        core = loss - 10 * g / math.log(10) + 10 * np.log10(d2)
        assert (core >= lo - 0.3).all() and (core <= hi + 0.3).all()
        side = np.abs(es[:, 2]) > 0.99
        if side.any():
            np.testing.assert_allclose(core[side], -20 * np.log10(te[side]), atol=0.1)


def test_a_bad_wall_reflection_is_one_line_naming_the_field():
    from radar_model import RadarSpec
    with pytest.raises(ValueError, match=r"^\[radar\] .*wall_reflection must be one of "
                                         r"constant, fresnel, physical") as e:
        RadarSpec.from_dict({"wall_reflection": "ray-traced"})
    assert "\n" not in str(e.value)
    assert RadarSpec().wall_reflection == "physical"        # the default since issue 14


def _compiled_and_numpy(monkeypatch, fn, *args):
    """fn(*args) with the compiled kernels, then with the numpy references."""
    got = fn(*args)
    monkeypatch.setattr(walls, "USE_KERNELS", False)
    ref = fn(*args)
    monkeypatch.undo()
    return got, ref


def _random_sections(rng, K):
    """K random bounces in a cross-section of radius 5.5 m: radar and scatterer
    coordinates from the circle's centre, 20-300 m apart along the tunnel."""
    return (rng.uniform(-4, 4, K), rng.uniform(-1.5, 3.5, K), rng.uniform(-4, 4, K),
            rng.uniform(-1.5, 0.5, K), rng.uniform(20, 300, K))


def test_the_compiled_kirchhoff_sum_equals_the_numpy_reference(monkeypatch):
    nR, zR, nP, zP, xtot = _random_sections(np.random.default_rng(5), 200)
    phi = np.arctan2(0.5 * (nR + nP), 3.0)
    got, ref = _compiled_and_numpy(monkeypatch, walls.kirchhoff_d2, nR, zR, nP, zP, xtot,
                                   5.5, 2.4, LAM, phi)
    np.testing.assert_allclose(got, ref, rtol=1e-9)          # NaN where both are
    assert np.isfinite(ref).mean() > 0.3 and np.nanmax(ref) > 1.5


def _sections(radar, sc, bn):
    """The cross-section coordinates Radar._physical_loss gives kirchhoff_d2, built here
    from the facets' segment frames."""
    fac, R, hc = radar.facets, radar.xyz, radar.tunnel.center_height_m
    j = fac.segment[bn.facet]
    o, m, al = fac.seg_origin[j], fac.seg_left[j], fac.seg_along[j]
    p = sc.xyz[bn.ip]

    def lat(pt):
        return (pt[..., 0] - o[:, 0]) * m[:, 0] + (pt[..., 1] - o[:, 1]) * m[:, 1]

    return (lat(np.broadcast_to(R, bn.q.shape)), np.full(len(j), R[2] - hc), lat(p), p[:, 2] - hc,
            (p[:, 0] - R[0]) * al[:, 0] + (p[:, 1] - R[1]) * al[:, 1],
            np.arctan2(lat(bn.q), bn.q[:, 2] - hc))


@pytest.mark.parametrize("name, place", [("curved", "entrance"), ("straight", "wall"),
                                         ("arc", "exit")])
def test_the_accepted_kirchhoff_values_have_converged_on_real_frames(name, place, monkeypatch):
    """(Review rev14c.) On real frames of the curved tunnels and the wall mount: every value
    kirchhoff_d2 accepts (its 8- and 16-scale windows agree) is within 3 dB of the
    integral over 40 scales at >= 1025 samples or of the bounce's cell, 95 % within
    0.5 dB; a specular-angle guess three sectors off gives the same values."""
    from dataclasses import replace

    from helpers import traffic

    from radar_model import Radar, RadarSpec, placement_pose
    from sumo_networks import preset

    t = preset(name)
    radar = Radar(t, replace(RadarSpec(ideal=True), wall_reflection="physical"),
                  placement_pose(t, place))
    parts = []
    for seed in range(4):
        sc, bn = radar.propagate(traffic(t, n=12, seed=seed))
        arc = np.flatnonzero(radar.facets.sector[bn.facet] >= 0)
        parts.append([x[arc] for x in _sections(radar, sc, bn)])
    nR, zR, nP, zP, xt, ph = (np.concatenate(c) for c in zip(*parts))
    args = (nR, zR, nP, zP, xt, t.radius_m, t.arc_span_rad / 2, LAM)
    got = walls.kirchhoff_d2(*args, ph)
    off = walls.kirchhoff_d2(*args, ph + 3 * t.arc_span_rad / radar.facets.n_sectors)
    both = np.isfinite(got) & np.isfinite(off)
    assert both.sum() > 10
    assert np.abs(10 * np.log10(got[both] / off[both])).max() < 0.1   # Newton's tolerance
    monkeypatch.setattr(walls, "KIRCHHOFF_SCALES", 40.0)
    monkeypatch.setattr(walls, "KIRCHHOFF_SAMPLES", 1025)
    monkeypatch.setattr(walls, "KIRCHHOFF_AGREE_DB", 1e9)
    ref = walls.kirchhoff_d2(*args, ph)
    ok = np.isfinite(got) & np.isfinite(ref)
    monkeypatch.undo()
    # or the integral over the bounce's cell (arc_cell_d2): a 40-scale window can reach
    # the next stationary point (found on the wall mount's road-fold centres, 0.05 m
    # high: the window 5.9 dB under the accepted value, the cell 0.0-0.5 dB from it)
    cell = walls.arc_cell_d2(nR[ok], zR[ok], nP[ok], zP[ok], xt[ok], t.radius_m,
                             np.full(int(ok.sum()), t.arc_span_rad / 2), LAM, ph[ok])
    err = np.minimum(np.abs(10 * np.log10(got[ok] / ref[ok])),
                     np.abs(10 * np.log10(got[ok] / cell)))
    assert ok.sum() > 10 and err.max() < 3.0 and (err < 0.5).mean() > 0.95, err.max()


def test_the_loss_uses_the_integral_at_the_caustic():
    """bounce_losses_db with the cross-section: at the crown's caustic (s1 = s2 = a /
    sin psi) the focusing is the integral's (~22.7 dB), not the lit-arc bound's."""
    a, psi = 5.5, math.radians(4.7)
    s = a / math.sin(psi)
    n = np.array([[0.0, 0.0, -1.0]])
    k = np.array([[math.cos(psi), 0.0, math.sin(psi)]])
    axis = np.array([[1.0, 0.0, 0.0]])
    z = a - s * math.sin(psi)
    sec = (np.array([0.0]), np.array([z]), np.array([0.0]), np.array([z]),
           np.array([2 * s * math.cos(psi)]), np.array([1.2 / 2]), np.array([0.0]))
    go, _ = walls.bounce_losses_db(k, n, axis, np.array([s]), np.array([s]), "steel", F, "V",
                                   a, a * 1.2)
    ki, _ = walls.bounce_losses_db(k, n, axis, np.array([s]), np.array([s]), "steel", F, "V",
                                   a, a * 1.2, section=sec)
    ref = 10 * math.log10(_kirchhoff_crown_d2(a, psi, s, s, 1.2))
    assert go[0] < ki[0] - 2 and abs(-ki[0] - ref) < 0.6, (go, ki, ref)


# A wall-mounted radar's frame in the public tunnel (R 5.6 m, centre 2.0 m above the road,
# the lit arc +-1.936 rad): the radar at lateral 4.364 m, 5.1 m high, and two centres
# 58.5 m down the tunnel (cross-section coordinates from the circle's centre).
PUB_A, PUB_HC, PUB_HALF = 5.6, 2.0, 1.936
PUB_R = (4.364, 5.1 - 2.0)
PUB_TWO = (-2.63, 0.9 - 2.0, 58.5)      # three stationary points on the arc
PUB_DARK = (-2.0, 0.9 - 2.0, 58.5)      # the dark side of a fold caustic


def _path3d(S, T, a, hc, phi, n_bisect=50):
    """(len(phi),) the exact 3D path S -> arc point -> T over the cylinder's generator at
    each angle, stationary along the axis by bisection (independent of
    walls._section_path's unfolding), and the path's axial second derivative there."""
    def total(X):
        M = np.stack([X, a * np.sin(phi), hc + a * np.cos(phi)], -1)
        return np.linalg.norm(M - S, axis=-1) + np.linalg.norm(M - T, axis=-1)
    # the path is convex along the axis: bisect its slope between S and T
    lo, hi = np.full_like(phi, min(S[0], T[0])), np.full_like(phi, max(S[0], T[0]))
    for _ in range(n_bisect):
        X = 0.5 * (lo + hi)
        up = total(X + 1e-7) > total(X - 1e-7)
        hi, lo = np.where(up, X, hi), np.where(up, lo, X)
    X = 0.5 * (lo + hi)
    f0, h = total(X), 1e-2
    return f0, (total(X + h) - 2 * f0 + total(X - h)) / h ** 2


def _cell_ref_d2(S, T, a, hc, lo, hi, w_lo, w_hi, phi_flat, n=40001):
    """The Kirchhoff integral over [lo, hi] of the arc (sin^2 tapers over w_lo, w_hi),
    the axial coordinate by stationary phase from exact 3D paths, relative to the tangent
    plane at phi_flat (its integral the same way over +-3 m)."""
    k = 2 * math.pi / LAM
    S, T = np.asarray(S, float), np.asarray(T, float)
    phi = np.linspace(lo, hi, n)
    w = np.ones(n)
    e = phi < lo + w_lo
    w[e] = np.sin(0.5 * math.pi * (phi[e] - lo) / w_lo) ** 2
    e = phi > hi - w_hi
    w[e] = np.sin(0.5 * math.pi * (hi - phi[e]) / w_hi) ** 2
    f0, c2 = _path3d(S, T, a, hc, phi)
    curved = np.sum(np.sqrt(2 * math.pi / (k * c2)) * w * a * (phi[1] - phi[0])
                    * np.exp(-1j * k * f0))
    t = np.linspace(-3.0, 3.0, n)
    x0 = np.array([a * math.sin(phi_flat), hc + a * math.cos(phi_flat)])
    tau = np.array([math.cos(phi_flat), -math.sin(phi_flat)])

    def total(X):
        M = np.stack([X, x0[0] + t * tau[0], x0[1] + t * tau[1]], -1)
        return np.linalg.norm(M - S, axis=-1) + np.linalg.norm(M - T, axis=-1)
    X, h = np.zeros(n) + 0.5 * (S[0] + T[0]), 1e-3
    for _ in range(60):
        g0, gp, gm = total(X), total(X + h), total(X - h)
        X = X - np.clip((gp - gm) / (2 * h) / np.maximum((gp - 2 * g0 + gm) / h ** 2, 1e-9),
                        -5.0, 5.0)
    g0, h = total(X), 1e-2
    amp = np.sqrt(2 * math.pi / (k * (total(X + h) - 2 * g0 + total(X - h)) / h ** 2))
    flat = np.sum(amp * np.exp(-(t / 2.7) ** 16) * (t[1] - t[0]) * np.exp(-1j * k * g0))
    return abs(curved / flat) ** 2


def _stationary_3d(S, T, a, hc, half, n=20001):
    """The exact circle's stationary angles of the 3D path on |phi| <= half, and the
    path there (brute force)."""
    phi = np.linspace(-half, half, n)
    f, _ = _path3d(S, T, a, hc, phi)
    j = np.flatnonzero(np.sign(np.diff(f)[1:]) != np.sign(np.diff(f)[:-1])) + 1
    return phi[j], f[j]


def _pub(P):
    S = np.array([0.0, PUB_R[0], PUB_R[1] + PUB_HC])
    T = np.array([P[2], P[0], P[1] + PUB_HC])
    return S, T


def test_the_cells_split_the_arc_between_the_circles_stationary_points():
    """walls.arc_cells against stationary points found by brute force on the exact 3D
    paths: a bounce's cell holds its stationary point (and any whose path is within a
    wavelength) untapered and ends halfway to the next; cells of one path do not overlap;
    a facet's specular angle the circle lacks is a cell of its own."""
    S, T = _pub(PUB_TWO)
    sp, fs = _stationary_3d(S, T, PUB_A, PUB_HC, PUB_HALF)
    # the foot of the far wall twice, and the radar's own wall beside it
    assert len(sp) == 3 and (np.abs(np.diff(fs)) >= LAM).all()      # three groups
    args = [np.full(3, v) for v in (*PUB_R, *PUB_TWO)]
    lo, hi, w_lo, w_hi, own = walls.arc_cells(*args, PUB_A, PUB_HALF, LAM, sp + 1e-3)
    assert own.all()
    mid = 0.5 * (sp[1:] + sp[:-1])
    np.testing.assert_allclose(lo, [-PUB_HALF, *mid], atol=3e-3)
    np.testing.assert_allclose(hi, [*mid, PUB_HALF], atol=3e-3)
    # tapered over the outer half of the way from each side to its point, untapered there
    np.testing.assert_allclose(w_lo, 0.5 * (sp + 1e-3 - lo), atol=3e-3)
    np.testing.assert_allclose(w_hi, 0.5 * (hi - sp - 1e-3), atol=3e-3)
    assert (lo + w_lo < sp).all() and (sp < hi - w_hi).all()
    assert (hi[:-1] <= lo[1:] + 1e-3).all()       # no overlap (but the guesses' offset)
    # the dark side of a fold caustic: the circle's one stationary point is the radar's
    # own wall; the facets' specular angle there is a cell of its own, up to halfway
    S, T = _pub(PUB_DARK)
    sp, _ = _stationary_3d(S, T, PUB_A, PUB_HC, PUB_HALF)
    assert len(sp) == 1 and sp[0] > 0.9
    lo, hi, _, _, _ = walls.arc_cells(*(np.array([v]) for v in (*PUB_R, *PUB_DARK)), PUB_A,
                                   PUB_HALF, LAM, np.array([-1.652]))
    assert lo[0] == -PUB_HALF and hi[0] == pytest.approx(0.5 * (sp[0] - 1.652), abs=3e-3)


@pytest.mark.parametrize("P, guess", [(PUB_TWO, -1.742), (PUB_TWO, -1.134),
                                      (PUB_DARK, -1.652)])
def test_a_cells_focusing_is_the_brute_force_integral_over_it(P, guess):
    """walls.arc_cell_d2 (the unfolded path, the compiled sum) against the integral over
    the same cell from exact 3D paths (40001 samples, Newton along the axis per angle),
    within 0.5 dB; at the dark side of a fold caustic (no stationary point: geometrical
    optics there gave a facet's 37 dB, the lit-arc bound 37 dB) it is far below the bound."""
    args = [np.array([v]) for v in (*PUB_R, *P)]
    got = walls.arc_cell_d2(*args, PUB_A, PUB_HALF, LAM, np.array([guess]))[0]
    lo, hi, w_lo, w_hi, _ = (x[0] for x in walls.arc_cells(*args, PUB_A, PUB_HALF, LAM,
                                                         np.array([guess])))
    S, T = _pub(P)
    ref = _cell_ref_d2(S, T, PUB_A, PUB_HC, lo, hi, w_lo, w_hi, guess)
    assert abs(10 * math.log10(got / ref)) < 0.5, (got, ref)
    if P is PUB_DARK:
        L = 1.0 / (1 / 20.0 + 1 / 40.0)
        bound = (PUB_A * 2 * PUB_HALF) ** 2 / (LAM * L)
        assert 10 * math.log10(bound / got) > 20


def test_the_compiled_cell_sum_equals_the_numpy_reference(monkeypatch):
    rng = np.random.default_rng(7)
    nR, zR, nP, zP, xtot = _random_sections(rng, 60)
    phi = rng.uniform(-2.0, 2.0, 60)
    got, ref = _compiled_and_numpy(monkeypatch, walls.arc_cell_d2, nR, zR, nP, zP, xtot,
                                   5.5, 2.2, LAM, phi)
    np.testing.assert_allclose(got, ref, rtol=1e-9)
    assert np.isfinite(ref).all() and ref.max() > 1.0


def test_where_the_window_does_not_converge_the_loss_is_the_cells(monkeypatch):
    """bounce_losses_db: a bounce whose window never converges (forced) takes the cell's
    integral, not geometrical optics capped by the lit arc."""
    P = PUB_TWO
    S, T = _pub(P)
    q = np.array([[25.0, PUB_A * math.sin(-1.742), PUB_HC + PUB_A * math.cos(-1.742)]])
    k = (q - S) / np.linalg.norm(q - S)
    n = -np.array([[0.0, math.sin(-1.742), math.cos(-1.742)]])
    axis = np.array([[1.0, 0.0, 0.0]])
    s1, s2 = np.linalg.norm(q - S, axis=1), np.linalg.norm(T - q, axis=1)
    sec = (np.array([PUB_R[0]]), np.array([PUB_R[1]]), np.array([P[0]]), np.array([P[1]]),
           np.array([P[2]]), np.array([PUB_HALF]), np.array([-1.742]))
    go, _ = walls.bounce_losses_db(k, n, axis, s1, s2, "steel", F, "V", PUB_A,
                                   PUB_A * 2 * PUB_HALF)
    monkeypatch.setattr(walls, "CAUSTIC_GO_D2", -1.0)          # every bounce near
    monkeypatch.setattr(walls, "KIRCHHOFF_AGREE_DB", -1.0)     # never converged
    got, _ = walls.bounce_losses_db(k, n, axis, s1, s2, "steel", F, "V", PUB_A,
                                    PUB_A * 2 * PUB_HALF, section=sec)
    cell = walls.arc_cell_d2(*(x for x in sec[:5]), PUB_A, sec[5], LAM, sec[6])[0]
    steel = walls.bounce_losses_db(k, n, axis, s1, s2, "steel", F, "V", None)[0]
    assert got[0] == pytest.approx(steel[0] - 10 * math.log10(cell), abs=1e-9)
    assert abs(got[0] - go[0]) > 0.3


def test_two_facet_bounces_of_one_path_never_share_a_cell():
    """(Review rev14d.) The bounces of one path (the same R, P and segment) partition the
    arc between them: a bounce at the circle's one stationary point and a facet's
    specular point on the dark side of a fold caustic get disjoint cells (the first had
    taken the whole arc, the second a cell inside it); two facets whose specular angles
    are both within a wavelength of one stationary point's path are one ray: one of them
    owns its cell, the other gets no power, and the owner's value is the lone bounce's
    (within 0.01 dB)."""
    a, half = 5.6, 1.936
    two = (0.0, 3.1, 2.0, -1.95, 129.52)
    args = [np.full(2, v) for v in two]
    phi = np.array([0.3085, 1.6055])
    lo, hi, _, _, own = walls.arc_cells(*args, a, half, LAM, phi, path=np.array([0, 0]))
    assert own.all() and hi[0] <= lo[1] + 1e-12 and lo[0] <= phi[0] <= hi[0]
    alone = walls.arc_cells(*args, a, half, LAM, phi)
    assert alone[1][0] == pytest.approx(half)              # alone, the whole arc
    twins = (0.0, 3.1, 2.892, -1.5, 316.52)
    args = [np.full(2, v) for v in twins]
    phi = np.array([0.7935, 1.5671])
    got = walls.arc_cell_d2(*args, a, half, LAM, phi, path=np.array([0, 0]))
    assert (got > 0).sum() == 1
    k = int(np.argmax(got))
    lone = walls.arc_cell_d2(*(x[k:k + 1] for x in args), a, half, LAM, phi[k:k + 1])[0]
    # the twin's angle widens the group's untapered part: within 0.01 dB
    assert abs(10 * math.log10(got[k] / lone)) < 0.01


def test_the_loss_groups_a_paths_bounces_into_cells(monkeypatch):
    """bounce_losses_db labels the cell bounces of one path by their scatterer and
    segment frame: two facet bounces of one path at one stationary point give one ray's
    power, not two; a second path's bounce is not grouped with them."""
    a, half = 5.6, 1.936
    nR, zR, nP, zP, xt = 0.0, 3.1, 2.892, -1.5, 316.52
    phi = np.array([0.7935, 1.5671, 0.7935])
    nPs = np.array([nP, nP, nP - 0.2])                      # the third: another scatterer
    q = np.stack([np.full(3, 100.0), a * np.sin(phi), 2.0 + a * np.cos(phi)], 1)
    S = np.array([0.0, nR, zR + 2.0])
    k = (q - S) / np.linalg.norm(q - S, axis=1)[:, None]
    n = -np.stack([np.zeros(3), np.sin(phi), np.cos(phi)], 1)
    axis = np.tile([1.0, 0.0, 0.0], (3, 1))
    sec = (np.full(3, nR), np.full(3, zR), nPs, np.full(3, zP), np.full(3, xt),
           np.full(3, half), phi)
    monkeypatch.setattr(walls, "CAUSTIC_GO_D2", -1.0)          # every bounce near
    monkeypatch.setattr(walls, "KIRCHHOFF_AGREE_DB", -1.0)     # never converged
    s1 = np.full(3, 150.0)
    got, _ = walls.bounce_losses_db(k, n, axis, s1, s1, "steel", F, "V", a, a * 2 * half,
                                    section=sec)
    assert (got[:2] > 250).sum() == 1 and got[2] < 250         # one of the twins: no power
