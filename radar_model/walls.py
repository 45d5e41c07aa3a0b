"""Wall reflection by physics (issue 14): the power loss of one specular bounce from the
wall's material, the bounce's grazing angle, the radar's polarisation, the surface's
roughness and the curvature of the true (circular) cross-section. Replaces the
constant loss per material of surface.MATERIAL_LOSS_DB when ``RadarSpec.wall_reflection``
is "physical" (the constant stays as "constant").

Per bounce at the specular point Q of a facet with unit normal n (into the tunnel), an
incident unit direction k (from the radar's side towards Q), grazing angle psi
(sin psi = -k . n), the reflected direction k' = k - 2 (k . n) n:

1. **Fresnel** (ITU-R P.2040 Section 2.2.1, Eqs. 31-32, lobing.fresnel_reflection):
   Gamma_TE, Gamma_TM of a half space of the material's complex permittivity at the
   carrier (ITU-R P.2040 Table 3 rows, MATERIALS below).
2. **Polarisation**: the radar's field on every leg is its polarisation vector
   projected normal to the leg ("V": the vertical, "H": the horizontal normal to the
   leg). With e_s = k x n / |k x n| (normal to the plane of incidence), e_p = e_s x k,
   e_p' = e_s x k', the co-polar coefficient of the bounce is

       Gamma = Gamma_TE (p . e_s)(p' . e_s) + Gamma_TM (p . e_p)(p' . e_p')

   (p, p' the polarisation on the incident and reflected legs; the cross-polar part
   is not received by a single-polarisation radar). A vertical field on a side wall
   is TE, on the roof TM: the wall loss now depends on where the bounce is.
3. **Roughness** (Ament 1953; Beckmann & Spizzichino 1963): a Gaussian surface of rms
   height h reduces the specular power by exp(-g), g = (4 pi h sin psi / lambda)^2.
4. **Divergence of the curved section**: the facets are flat chords of a circle of
   radius a, but the true wall is curved across (a cylinder along the segment): a
   concave mirror focuses. The reflected wave of a point source at distance s1 has
   curvature matrix Q_r = I / s1 - 2 cos(theta) Theta^-T C Theta^-1 (Deschamps 1972,
   "Ray techniques in electromagnetics", Proc. IEEE 60(9), reflection at a curved
   surface; concave: minus), C = diag(1 / a, 0) in the (circumferential, axial)
   tangent basis, Theta the projection of the ray's transverse basis on it,
   cos(theta) = sin psi. C has rank one, so one principal plane focuses, with
   kappa = 2 cos(theta) |Theta^-T e_c|^2 / a; the power at s2 beyond Q relative to a
   flat mirror is then

       D^2 = (s1 + s2) / |s1 + s2 - kappa s1 s2| = 1 / |1 - kappa L|,  L = s1 s2 / (s1 + s2)

   (symmetric in s1, s2, so the way back has the same factor). At a crown bounce with
   the ray along the axis kappa = 2 sin psi / a, with the ray in the cross-section
   kappa = 2 / (a cos theta): the two closed forms of a circular mirror. Near the
   caustic (kappa L -> 1) geometrical optics diverges. The Kirchhoff integral over the
   mirror's transverse coordinate x gives the same D^2 = 1 / |1 - kappa L| from its
   quadratic phase (a flat mirror's |integral| is sqrt(lambda L)); where that phase
   vanishes, higher orders decide, and they can cancel too (found in review: at the
   crown's caustic with s1 = s2 = a / sin psi the path length is the same over the
   whole arc). So the cap is the integral's one sure bound, |integral| <= W, the width
   of the lit arc (the cross-section's arc length a x arc span, at most): D^2 <=
   W^2 / (lambda L). Near the caustic (GO above CAUSTIC_GO_D2) the integral itself is
   taken (kirchhoff_d2: a window about the specular angle, where it converges; else
   arc_cell_d2: the bounce's cell of the arc between the circle's stationary points);
   the cap stays only where R or P lies outside the bounce segment's circle (a curved
   tunnel's far end). Not modelled: the curve in plan (a curved tunnel's side walls
   focus or defocus too, kappa = 2 / (R_plan sin psi) in the plane of incidence, about
   half the cross-section's at 4.7 deg for R_plan = 2000 m; found in review).
5. **Order 3** (radar -> Q -> P -> Q -> radar): the field is followed through both
   bounces (round_trip_coefficient), the scatterer keeping its polarisation (a sphere's
   backscatter), and projected on the radar's polarisation at the end: a facet that turns
   a vertical field horizontal on the way out turns it back on the way in (found in
   review: a 45 deg steel facet's round trip is lossless, twice its one-way co-polar loss
   is 97 dB). Roughness and focusing apply at both bounces.

loss_db = -10 log10(|Gamma|^2 exp(-g) D^2) per bounce (negative where focusing wins);
the order-3 loss -10 log10(|Gamma_rt|^2 exp(-2 g) D^4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .lobing import ITU_CONCRETE_ABCD, fresnel_reflection, itu_permittivity


@dataclass(frozen=True)
class Material:
    """A wall material: ITU-R P.2040 Table 3 (a, b, c, d) (eps' = a f^b, sigma = c f^d,
    f GHz) or a perfect conductor (abcd None), and the rms height of its surface, m."""

    abcd: tuple[float, float, float, float] | None
    roughness_rms_m: float
    source: str


#: Wall materials (sumo_networks.spec.WALL_MATERIALS). Permittivities: ITU-R P.2040-1
#: Table 3 (the edition lobing.py uses; P.2040-3 gives concrete (5.24, 0, 0.0462, 0.7822),
#: under 0.1 dB apart at grazing, docs/research/issue14/sources.md). No measured rms
#: roughness of tunnel linings was found (docs/research/issue14/): every height is an
#: assumption, stated beside it.
MATERIALS: dict[str, Material] = {
    "concrete": Material(ITU_CONCRETE_ABCD, 0.5e-3,
                         "ITU-R P.2040-1 Table 3 concrete; roughness assumed: formwork-"
                         "finished cast concrete, sub-millimetre texture"),
    "shotcrete": Material(ITU_CONCRETE_ABCD, 5.0e-3,
                          "ITU-R P.2040-1 concrete (P.2040 has no shotcrete row); roughness "
                          "assumed: sprayed linings are uneven at the mm-cm scale"),
    "tile": Material((6.27, 0.0, 0.0043, 1.1925), 0.1e-3,
                     "ITU-R P.2040-1 Table 3 glass (a glazed ceramic tile's surface; "
                     "assumed); roughness assumed: glazed finish"),
    "steel": Material(None, 0.1e-3,
                      "a perfect conductor (ITU-R P.2040 metal: sigma 1e7 S/m, |Gamma| = 1 "
                      "to 1e-3 dB); roughness assumed: rolled sheet"),
}


def material(name: str) -> Material:
    if name not in MATERIALS:
        raise ValueError(f"wall material must be one of {', '.join(MATERIALS)}, got {name!r}")
    return MATERIALS[name]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _polarisation(k: np.ndarray, pol: str) -> np.ndarray:
    """(K, 3) the radar's polarisation on a leg of direction k: the vertical ("V") or
    the horizontal normal to k ("H"), projected normal to k."""
    z = np.array([0.0, 0.0, 1.0])
    if pol == "V":
        p = z - (k @ z)[:, None] * k
    else:
        p = np.cross(z, k)
    return _unit(p)


def _reflect(E, k, n, g_te, g_tm):
    """The reflected field (K, 3) of fields E (K, 3) on rays k (K, 3) off planes of unit
    normal n: E_r = Gamma_TE (E . e_s) e_s + Gamma_TM (E . e_p) e_p', e_s = k x n / |k x n|,
    e_p = e_s x k, e_p' = e_s x k'; and the reflected directions k'."""
    sin_psi = np.clip(-np.einsum("ij,ij->i", k, n), 0.0, 1.0)
    k2 = k + 2 * sin_psi[:, None] * n                  # k - 2 (k . n) n
    es = np.cross(k, n)
    ns = np.linalg.norm(es, axis=1)
    # normal incidence: any transverse direction (both coefficients agree there)
    es = np.where(ns[:, None] > 1e-12, es / np.where(ns > 1e-12, ns, 1.0)[:, None],
                  _unit(np.cross(k, np.where(np.abs(k[:, :1]) < 0.9, [[1.0, 0, 0]],
                                             [[0, 1.0, 0]]))))
    ep, ep2 = np.cross(es, k), np.cross(es, k2)
    a = np.einsum("ij,ij->i", E, es)
    b = np.einsum("ij,ij->i", E, ep)
    return g_te[:, None] * a[:, None] * es + g_tm[:, None] * b[:, None] * ep2, k2


def _gammas(k, n, eps):
    sin_psi = np.clip(-np.einsum("ij,ij->i", k, n), 0.0, 1.0)
    if eps is None:
        return np.full(len(k), -1.0 + 0j), np.full(len(k), 1.0 + 0j)
    psi = np.arcsin(sin_psi)
    return fresnel_reflection(psi, eps, "H"), fresnel_reflection(psi, eps, "V")


def _copolar(k: np.ndarray, n: np.ndarray, eps: complex | None, polarization: str):
    """(K,) the co-polar coefficient of one bounce and (K,) of an order-3 path's two
    bounces (the field out along k, reflected towards the scatterer, sent back unchanged,
    reflected again towards the radar, projected on the radar's polarisation)."""
    g_te, g_tm = _gammas(k, n, eps)
    E1, k2 = _reflect(_polarisation(k, polarization).astype(complex), k, n, g_te, g_tm)
    one = np.einsum("ij,ij->i", E1, _polarisation(k2, polarization))
    E2, k3 = _reflect(E1, -k2, n, g_te, g_tm)
    return one, np.einsum("ij,ij->i", E2, _polarisation(k3, polarization))


def fresnel_coefficient(k: np.ndarray, normal: np.ndarray, eps: complex | None,
                        polarization: str) -> np.ndarray:
    """(K,) complex co-polar reflection coefficient of a bounce (module docstring 1-2):
    k (K, 3) unit incident directions, normal (K, 3) unit normals against k (k . n < 0),
    eps the half space's permittivity (None: a perfect conductor, Gamma_TE = -1,
    Gamma_TM = +1 in this convention, so a vertical field off a roof keeps its sign)."""
    return _copolar(np.asarray(k, float), np.asarray(normal, float), eps, polarization)[0]


def round_trip_coefficient(k: np.ndarray, normal: np.ndarray, eps: complex | None,
                           polarization: str) -> np.ndarray:
    """(K,) complex coefficient of an order-3 path's two bounces (module docstring 5)."""
    return _copolar(np.asarray(k, float), np.asarray(normal, float), eps, polarization)[1]


def roughness_factor(sin_psi, roughness_rms_m: float, wavelength_m: float) -> np.ndarray:
    """Power factor exp(-g), g = (4 pi h sin psi / lambda)^2 (module docstring 3)."""
    g = (4 * math.pi * roughness_rms_m * np.asarray(sin_psi, dtype=float) / wavelength_m) ** 2
    return np.exp(-g)


def focusing_curvature(k: np.ndarray, normal: np.ndarray, axis: np.ndarray,
                       radius_m: float) -> np.ndarray:
    """(K,) kappa of the module docstring 4 (1/m): the focusing of a cylinder of radius
    ``radius_m`` with unit ``axis`` (K, 3) (concave side towards -normal's origin) for
    rays k (K, 3) meeting it at unit normals ``normal``."""
    k = np.asarray(k, dtype=float)
    n = np.asarray(normal, dtype=float)
    u_ax = _unit(np.asarray(axis, dtype=float) - np.einsum("ij,ij->i", axis, n)[:, None] * n)
    u_c = np.cross(n, u_ax)
    cos_t = np.clip(-np.einsum("ij,ij->i", k, n), 1e-12, 1.0)
    x1 = np.cross(k, n)
    bad = np.linalg.norm(x1, axis=1) < 1e-12
    x1[bad] = u_ax[bad]
    x1 = _unit(x1)
    x2 = np.cross(x1, k)
    # Theta[i, j] = x_i . u_j, u_1 = u_c (curved), u_2 = u_ax (straight)
    th = np.stack([np.stack([np.einsum("ij,ij->i", x1, u_c), np.einsum("ij,ij->i", x1, u_ax)],
                            axis=1),
                   np.stack([np.einsum("ij,ij->i", x2, u_c), np.einsum("ij,ij->i", x2, u_ax)],
                            axis=1)], axis=1)                      # (K, 2, 2)
    # w = Theta^-T e_c: solve Theta^T w = (1, 0)
    w = np.linalg.solve(np.transpose(th, (0, 2, 1)), np.broadcast_to([1.0, 0.0], (len(k), 2))
                        [..., None])[..., 0]
    return 2 * cos_t * np.einsum("ij,ij->i", w, w) / radius_m


def divergence_factor(kappa, s1, s2, wavelength_m: float, aperture_m: float) -> np.ndarray:
    """Power D^2 relative to a flat mirror (module docstring 4), bounded at the caustic
    by the lit arc's width ``aperture_m``: D^2 <= aperture^2 / (lambda L)."""
    kappa = np.asarray(kappa, dtype=float)
    s1 = np.asarray(s1, dtype=float)
    L = s1 * s2 / (s1 + s2)
    go = 1.0 / np.maximum(np.abs(1.0 - kappa * L), 1e-300)
    cap = aperture_m ** 2 / (wavelength_m * L)
    return np.where(kappa > 0, np.minimum(go, cap), 1.0)


#: Near the caustic the divergence factor is the Kirchhoff integral's (kirchhoff_d2):
#: where geometrical optics gives D^2 above this. Below it GO is within 0.6 dB of the
#: converged integral (5-95 %: -0.18 to +0.13 dB for GO 2-4, 1,570 bounces of six
#: mounts; within 2 % below 2: tests/test_walls.py), and the integral costs ~10x the frame.
CAUSTIC_GO_D2 = 4.0
#: The integral's window: this many of the smallest of the Fresnel, Airy and quartic
#: scales either side of the specular point, tapered (Tukey, the outer quarter); the
#: result is accepted only where the window of half as many scales gives the same
#: within KIRCHHOFF_AGREE_DB (the integral has converged; review rev14c: a fixed window
#: of 4 scales moved a fifth of the curved tunnels' and a quarter of the wall mount's
#: caustic bounces by more than 0.5 dB).
KIRCHHOFF_SCALES = 16.0
KIRCHHOFF_AGREE_DB = 0.5
#: Samples over the window: at least this many, and enough that the phase moves at most
#: pi / 2 a step where it moves fastest (the window's ends; review rev14c: a fixed count
#: aliases where the Airy or quartic scale sets the window); at most the second.
KIRCHHOFF_SAMPLES = 129
KIRCHHOFF_MAX_SAMPLES = 16385
#: The specular angle is accepted when the phase's slope there, over one scale, is below
#: this (rad); otherwise (no stationary point on the lit arc) the bounce takes the cell
#: integral (arc_cell_d2), and where R or P lies outside the segment's circle geometrical
#: optics stays, capped by the lit arc.
KIRCHHOFF_STATIONARY_RAD = 0.3


def _section_path(phi, nR, zR, nP, zP, xtot, a):
    """Path length R -> X(phi) -> P over the cylinder's generator through X(phi) =
    (a sin phi, a cos phi) in the cross-section (lateral n, height z from the centre):
    the axially stationary one, sqrt(xtot^2 + (dR + dP)^2) (a straight cylinder unfolds
    along its axis), and dR, dP the cross-section distances."""
    xn, xz = a * np.sin(phi), a * np.cos(phi)
    dR = np.hypot(nR - xn, zR - xz)
    dP = np.hypot(nP - xn, zP - xz)
    return np.sqrt(xtot ** 2 + (dR + dP) ** 2), dR, dP


#: False: kirchhoff_d2 sums in numpy (_kirchhoff_sum_numpy, the reference).
USE_KERNELS = True


def _taper_numpy(grid, lo, hi, w_lo, w_hi):
    """_wall_kernels._edge_taper on a grid: 1 on [lo, hi], 0 outside, sin^2 over w_lo
    and w_hi at the sides (0: a hard side)."""
    inside = (grid >= lo) & (grid <= hi)
    w = np.where(inside, 1.0, 0.0)
    low = inside & (grid < lo + w_lo) if w_lo > 0 else np.zeros(grid.shape, bool)
    w[low] = np.sin(0.5 * np.pi * (grid[low] - lo) / w_lo) ** 2
    if w_hi > 0:
        e = inside & (grid > hi - w_hi) & ~low      # the low side first, as the kernel
        w[e] = np.sin(0.5 * np.pi * (hi - grid[e]) / w_hi) ** 2
    return w


def _kirchhoff_sum_numpy(lo, hi, w_lo, w_hi, lo_in, hi_in, w_lo_in, w_hi_in, nR, zR, nP,
                         zP, xtot, a, k, ph0, n) -> np.ndarray:
    """kirchhoff_d2's two curved integrals in numpy, n[i] samples for bounce i, the
    whole window's taper and the inner window's (the compiled kernel's reference)."""
    out = np.zeros((len(lo), 2))
    for i in range(len(lo)):
        grid = lo[i] + (hi[i] - lo[i]) / (n[i] - 1) * np.arange(int(n[i]))
        path, dR, dP = _section_path(grid, nR[i], zR[i], nP[i], zP[i], xtot[i], a)
        D = dR + dP
        amp = 1.0 / np.sqrt((D / path) ** 3 * (1 / dR + 1 / dP))
        e = amp * np.exp(-1j * k * (path - ph0[i]))
        step = (hi[i] - lo[i]) / (n[i] - 1) * a
        out[i, 0] = abs(np.sum(e * _taper_numpy(grid, lo[i], hi[i], w_lo[i], w_hi[i]))) * step
        out[i, 1] = abs(np.sum(e * _taper_numpy(grid, lo_in[i], hi_in[i], w_lo_in[i],
                                                w_hi_in[i]))) * step
    return out


def _sample_count(lo, hi, nR, zR, nP, zP, xtot, a, k) -> np.ndarray:
    """(K,) samples over [lo, hi] so that the phase moves at most pi / 2 a step where it
    moves fastest (the ends, or any of 17 probes between), within [KIRCHHOFF_SAMPLES,
    KIRCHHOFF_MAX_SAMPLES]."""
    probe = lo[:, None] + (hi - lo)[:, None] * np.linspace(0, 1, 17)[None, :]
    hs = 1e-5
    args = (nR[:, None], zR[:, None], nP[:, None], zP[:, None], xtot[:, None], a)
    slope = k * np.abs(_section_path(probe + hs, *args)[0]
                       - _section_path(probe - hs, *args)[0]) / (2 * hs)
    return np.clip(np.ceil((hi - lo) * slope.max(axis=1) / (0.5 * np.pi)) + 1,
                   KIRCHHOFF_SAMPLES, KIRCHHOFF_MAX_SAMPLES).astype(np.int64)


def kirchhoff_d2(nR, zR, nP, zP, xtot, a, arc_half, wavelength_m, phi_guess):
    """(K,) power of a bounce off the circular cross-section relative to a flat mirror,
    from the Kirchhoff integral over the arc angle phi (module docstring 4): the axial
    coordinate by stationary phase per phi (_section_path; its amplitude 1 / sqrt of the
    path's second axial derivative, (D / Phi)^3 (1 / dR + 1 / dP)), the angle
    numerically over KIRCHHOFF_SCALES of the smallest of the Fresnel, Airy and quartic
    scales either side of the exact specular angle (Newton from ``phi_guess``, kept on
    the lit arc |phi| <= ``arc_half``), sampled finely enough for the phase. The flat
    mirror: the tangent plane's stationary-phase value. NaN where there is no
    stationary point on the lit arc (KIRCHHOFF_STATIONARY_RAD), where the window has not
    converged, or where R or P lies outside the circle (a curved tunnel's far end, seen
    in the bounce's segment frame): bounce_losses_db then takes arc_cell_d2, or
    (outside the circle) geometrical optics capped by the lit arc. Cross-section coordinates from the circle's
    centre, m (K,) each; xtot (K,) the axial distance R to P."""
    k = 2 * np.pi / wavelength_m
    nR, zR, nP, zP, xtot = (np.asarray(v, float) for v in (nR, zR, nP, zP, xtot))
    arc_half = np.broadcast_to(np.asarray(arc_half, float), nR.shape)
    f = lambda ph: _section_path(ph, nR, zR, nP, zP, xtot, a)[0]   # noqa: E731
    phi = np.clip(np.asarray(phi_guess, float), -arc_half, arc_half)
    h = 1e-4
    for _ in range(12):                     # the exact circle's specular angle, on the arc
        fp, f0, fm = f(phi + h), f(phi), f(phi - h)
        d2 = (fp - 2 * f0 + fm) / h ** 2
        step = -((fp - fm) / (2 * h)) / np.where(np.abs(d2) > 1e-12, d2, 1e-12)
        phi = np.clip(phi + np.clip(step, -0.05, 0.05), -arc_half, arc_half)
    h = 2e-3
    v = [f(phi + j * h) for j in (-2, -1, 0, 1, 2)]
    d1 = (v[3] - v[1]) / (2 * h)
    d2 = (v[3] - 2 * v[2] + v[1]) / h ** 2
    d3 = (v[4] - 2 * v[3] + 2 * v[1] - v[0]) / (2 * h ** 3)
    d4 = (v[4] - 4 * v[3] + 6 * v[2] - 4 * v[1] + v[0]) / h ** 4
    tiny = 1e-300
    scale = np.minimum.reduce([np.sqrt(2 * np.pi / (k * np.maximum(np.abs(d2), tiny))),
                               np.cbrt(12 * np.pi / (k * np.maximum(np.abs(d3), tiny))),
                               (48 * np.pi / (k * np.maximum(np.abs(d4), tiny))) ** 0.25])
    ok = ((k * np.abs(d1) * scale < KIRCHHOFF_STATIONARY_RAD)
          & (np.hypot(nR, zR) < a) & (np.hypot(nP, zP) < a))
    w = np.minimum(KIRCHHOFF_SCALES * scale, 2 * arc_half)
    lo = np.maximum(phi - w, -arc_half)
    hi = np.minimum(phi + w, arc_half)
    lo_in = np.maximum(phi - 0.5 * w, -arc_half)
    hi_in = np.minimum(phi + 0.5 * w, arc_half)
    ok &= hi_in > lo_in
    # each side a Tukey taper over the window's outer quarter, also where the window is
    # the arc's end (the edge's diffraction is not modelled: an edge where the arc meets
    # the road is a corner with another reflector, and a hard end, physical optics' edge,
    # moved the accepted values by up to 29 dB against a wider window)
    w_lo = w_hi = 0.25 * (hi - lo)
    w_lo_in = w_hi_in = 0.25 * (hi_in - lo_in)
    out = np.full(nR.shape, np.nan)
    i = np.flatnonzero(ok)
    if not len(i):
        return out
    nR, zR, nP, zP, xtot, phi, lo, hi, lo_in, hi_in, w_lo, w_hi, w_lo_in, w_hi_in = (
        x[i] for x in (nR, zR, nP, zP, xtot, phi, lo, hi, lo_in, hi_in, w_lo, w_hi, w_lo_in,
                       w_hi_in))
    f = lambda ph: _section_path(ph, nR, zR, nP, zP, xtot, a)[0]   # noqa: E731
    n = _sample_count(lo, hi, nR, zR, nP, zP, xtot, a, k)
    ph0 = f(phi)
    args = (lo, hi, w_lo, w_hi, lo_in, hi_in, w_lo_in, w_hi_in, nR, zR, nP, zP, xtot)
    if USE_KERNELS:
        from ._wall_kernels import kirchhoff_sum

        sums = kirchhoff_sum(*(np.ascontiguousarray(x, dtype=float) for x in args), float(a),
                             float(k), np.ascontiguousarray(ph0, dtype=float), n)
    else:
        sums = _kirchhoff_sum_numpy(*args, a, k, ph0, n)
    agree = np.abs(20 * np.log10(np.maximum(sums[:, 0], tiny) / np.maximum(sums[:, 1], tiny)))
    curved = np.where(agree <= KIRCHHOFF_AGREE_DB, sums[:, 0], np.nan)
    out[i] = (curved / _flat_abs(nR, zR, nP, zP, xtot, a, k, phi)) ** 2   # NaN: not converged
    return out


def _flat_abs(nR, zR, nP, zP, xtot, a, k, phi):
    """|integral| of the flat mirror: the tangent line at phi on the circle, by
    stationary phase (kirchhoff_d2's and arc_cell_d2's reference)."""
    xn, xz = a * np.sin(phi), a * np.cos(phi)
    tn, tz = np.cos(phi), -np.sin(phi)

    def flat(t):
        pn, pz = xn + t * tn, xz + t * tz
        dr, dp = np.hypot(nR - pn, zR - pz), np.hypot(nP - pn, zP - pz)
        return np.sqrt(xtot ** 2 + (dr + dp) ** 2), dr, dp

    ht = 1e-3
    ft0, dr0, dp0 = flat(0.0)
    fd2 = (flat(ht)[0] - 2 * ft0 + flat(-ht)[0]) / ht ** 2
    amp0 = 1.0 / np.sqrt(((dr0 + dp0) / ft0) ** 3 * (1 / dr0 + 1 / dp0))
    return amp0 * np.sqrt(2 * np.pi / (k * np.maximum(fd2, 1e-300)))


#: arc_cell_d2: the arc is scanned at this many angles for the circle's stationary
#: points (2.2 mrad apart on the paper's 4.5 rad arc; closer pairs are one caustic).
CELL_SCAN = 2049


def arc_cells(nR, zR, nP, zP, xtot, a, arc_half, wavelength_m, phi, path=None):
    """(lo, hi, w_lo, w_hi, own) (K,) each: the part of the lit arc |phi| <= arc_half
    that belongs to the bounce at ``phi`` (arc_cell_d2), and whether the bounce owns it.
    The exact circle's stationary points of the path (R -> arc -> P) are found on a
    CELL_SCAN scan; the angles of every bounce of the same path (``path``: (K,) labels,
    one per path of one R, P and segment frame; None: each bounce its own) join them
    as points. Consecutive points whose path lengths differ by less than a wavelength
    are one group (their phases differ by under 2 pi: not separable rays, the caustic's
    Airy regime); a bounce's group is the one its own angle falls in (a stationary
    point's when within a wavelength of its path, its Fresnel zone; else a group of its
    own: the dark side of a fold caustic, where the facets see a specular point the
    circle lacks). Its cell runs to the midpoints towards the neighbouring groups or to
    the arc's ends, each side tapered (sin^2) over the outer half of the way from it to
    the group (w_lo, w_hi; at the arc's ends as kirchhoff_d2's window: the edge's
    diffraction is not modelled), so the cells of one path's bounces never overlap.
    Where two bounces of one path fall in one group (one ray the facets see twice), the
    one nearest the group's stationary points owns the cell and the others nothing
    (own False; review rev14d: they had shared it). No stationary point and no other
    bounce on the arc: the whole arc, its outer quarters tapered."""
    nR, zR, nP, zP, xtot, phi = (np.asarray(v, float) for v in (nR, zR, nP, zP, xtot, phi))
    arc_half = np.broadcast_to(np.asarray(arc_half, float), nR.shape)
    phi = np.clip(phi, -arc_half, arc_half)
    K = len(nR)
    path = np.arange(K) if path is None else np.asarray(path)
    u = np.linspace(-1.0, 1.0, CELL_SCAN)
    grid = arc_half[:, None] * u[None, :]                                    # (K, G)
    f = _section_path(grid, nR[:, None], zR[:, None], nP[:, None], zP[:, None],
                      xtot[:, None], a)[0]
    d = np.diff(f, axis=1)
    lo, hi = -arc_half.copy(), arc_half.copy()
    w_lo, w_hi = 0.5 * arc_half.copy(), 0.5 * arc_half.copy()   # the whole arc's quarters
    own = np.ones(K, bool)
    fg = _section_path(phi, nR, zR, nP, zP, xtot, a)[0]
    for i in range(K):
        j = np.flatnonzero(np.sign(d[i, 1:]) != np.sign(d[i, :-1])) + 1    # grid index
        mates = np.flatnonzero(path == path[i])                   # i and its path's others
        if not len(j) and len(mates) == 1:
            continue                           # no stationary point: the whole arc
        sp = np.concatenate([grid[i, j], phi[mates]])
        fs = np.concatenate([f[i, j], fg[mates]])
        tag = np.concatenate([np.full(len(j), -1), mates])     # -1: a stationary point
        order = np.argsort(sp, kind="stable")
        sp, fs, tag = sp[order], fs[order], tag[order]
        cut = np.abs(np.diff(fs)) >= wavelength_m      # a new group after this point
        gid = np.concatenate([[0], np.cumsum(cut)])
        inner = np.flatnonzero(gid == gid[np.flatnonzero(tag == i)[0]])
        members = tag[inner]
        twins = members[members >= 0]
        if len(twins) > 1:                     # one ray seen by two facets: one owns it
            stat = sp[inner][members < 0]
            centre = stat.mean() if len(stat) else sp[inner].mean()
            own[i] = twins[np.argmin(np.abs(phi[twins] - centre))] == i
        if inner[0] > 0:
            lo[i] = 0.5 * (sp[inner[0] - 1] + sp[inner[0]])
        if inner[-1] < len(sp) - 1:
            hi[i] = 0.5 * (sp[inner[-1]] + sp[inner[-1] + 1])
        w_lo[i] = 0.5 * (sp[inner[0]] - lo[i])
        w_hi[i] = 0.5 * (hi[i] - sp[inner[-1]])
    return lo, hi, w_lo, w_hi, own


def _cell_sum_numpy(lo, hi, w_lo, w_hi, nR, zR, nP, zP, xtot, a, k, ph0, n
                    ) -> np.ndarray:
    """_wall_kernels.cell_sum in numpy (its reference)."""
    out = np.zeros(len(lo))
    for i in range(len(lo)):
        grid = lo[i] + (hi[i] - lo[i]) / (n[i] - 1) * np.arange(int(n[i]))
        path, dR, dP = _section_path(grid, nR[i], zR[i], nP[i], zP[i], xtot[i], a)
        D = dR + dP
        amp = 1.0 / np.sqrt((D / path) ** 3 * (1 / dR + 1 / dP))
        w = _taper_numpy(grid, lo[i], hi[i], w_lo[i], w_hi[i])
        w[[0, -1]] *= 0.5
        step = (hi[i] - lo[i]) / (n[i] - 1) * a
        out[i] = abs(np.sum(w * amp * np.exp(-1j * k * (path - ph0[i])))) * step
    return out


def arc_cell_d2(nR, zR, nP, zP, xtot, a, arc_half, wavelength_m, phi, path=None):
    """(K,) power of a bounce off the circular cross-section relative to the flat
    mirror tangent at ``phi`` (its facet's specular angle), where kirchhoff_d2's window
    does not converge (a sharp caustic, stationary points that merge, or a specular
    point by the arc's end): the same Kirchhoff integral (physical optics) over the
    bounce's cell of the lit arc (arc_cells: ``path`` labels the bounces of one path),
    so that two bounces of one path never share a stationary point's power (0 for a
    bounce that does not own its cell). Arguments as kirchhoff_d2's; R and P inside the
    circle."""
    k = 2 * np.pi / wavelength_m
    nR, zR, nP, zP, xtot, phi = (np.asarray(v, float) for v in (nR, zR, nP, zP, xtot, phi))
    lo, hi, w_lo, w_hi, own = arc_cells(nR, zR, nP, zP, xtot, a, arc_half, wavelength_m,
                                        phi, path)
    phi = np.clip(phi, -np.asarray(arc_half, float), np.asarray(arc_half, float))
    n = _sample_count(lo, hi, nR, zR, nP, zP, xtot, a, k)
    ph0 = _section_path(phi, nR, zR, nP, zP, xtot, a)[0]
    args = (lo, hi, w_lo, w_hi, nR, zR, nP, zP, xtot)
    if USE_KERNELS:
        from ._wall_kernels import cell_sum

        sums = cell_sum(*(np.ascontiguousarray(x, dtype=float) for x in args), float(a),
                        float(k), np.ascontiguousarray(ph0, dtype=float), n)
    else:
        sums = _cell_sum_numpy(*args, a, k, ph0, n)
    return np.where(own, (sums / _flat_abs(nR, zR, nP, zP, xtot, a, k, phi)) ** 2, 0.0)


def bounce_losses_db(k, normal, axis, s1, s2, material_name: str, carrier_hz: float,
                     polarization: str, radius_m: float | None,
                     aperture_m: float | None = None, section=None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(K,) power loss of each bounce and (K,) of an order-3 path's two bounces at it
    together (docstring 5), dB (module docstring): Fresnel with polarisation, roughness,
    and (radius_m not None: a curved facet of that cross-section radius, its lit arc
    ``aperture_m`` wide) the divergence factor. ``section``: (nR, zR, nP, zP, xtot,
    arc_half, phi) per bounce (kirchhoff_d2's arguments), to take the Kirchhoff
    integral where geometrical optics gives more than CAUSTIC_GO_D2. Negative where
    focusing outweighs the reflection loss."""
    mat = material(material_name)
    wl = 299_792_458.0 / carrier_hz
    eps = None if mat.abcd is None else itu_permittivity(carrier_hz, mat.abcd)
    k = np.asarray(k, float)
    n = np.asarray(normal, float)
    one, rt = _copolar(k, n, eps, polarization)
    sin_psi = np.clip(-np.einsum("ij,ij->i", k, n), 0.0, 1.0)
    f = roughness_factor(sin_psi, mat.roughness_rms_m, wl)
    if radius_m is not None:
        d2 = divergence_factor(focusing_curvature(k, n, axis, radius_m), s1, s2, wl,
                               aperture_m)
        near = np.flatnonzero(d2 > CAUSTIC_GO_D2) if section is not None else []
        if len(near):
            nR, zR, nP, zP, xtot, arc_half, phi = (np.asarray(x) for x in section)
            d2 = d2.copy()
            kd = kirchhoff_d2(nR[near], zR[near], nP[near], zP[near], xtot[near],
                              radius_m, arc_half[near], wl, phi[near])
            good = np.isfinite(kd)
            d2[near[good]] = kd[good]
            # not converged, R and P inside the circle: the integral over the bounce's
            # cell of the arc (a curved tunnel's far end, outside it: geometrical optics)
            cell = ~good & (np.hypot(nR[near], zR[near]) < radius_m) & (
                np.hypot(nP[near], zP[near]) < radius_m)
            if cell.any():
                c = near[cell]
                # the bounces of one path: one scatterer, one segment frame
                _, path = np.unique(np.stack([nP[c], zP[c], xtot[c]], axis=1), axis=0,
                                    return_inverse=True)
                d2[c] = arc_cell_d2(nR[c], zR[c], nP[c], zP[c], xtot[c], radius_m,
                                    arc_half[c], wl, phi[c], path.ravel())
        f = f * d2
    p1 = (one.real ** 2 + one.imag ** 2) * f
    p2 = (rt.real ** 2 + rt.imag ** 2) * f * f
    return (-10 * np.log10(np.maximum(p1, 1e-30)), -10 * np.log10(np.maximum(p2, 1e-30)))


def bounce_loss_db(k, normal, axis, s1, s2, material_name: str, carrier_hz: float,
                   polarization: str, radius_m: float | None, aperture_m: float | None = None,
                   round_trip: bool = False) -> np.ndarray:
    """One of bounce_losses_db's two: the single bounce's, or (``round_trip``) an order-3
    path's two bounces'."""
    return bounce_losses_db(k, normal, axis, s1, s2, material_name, carrier_hz, polarization,
                            radius_m, aperture_m)[1 if round_trip else 0]
