"""The true tunnel surface as planar facets (the truth, not the detector's model).

The roof arc is split into N equal sectors and the centerline into M straight
path segments, as mmTunnel Section 2.3 does, but much finer: the sector angle
and the segment length are chosen from the paper's own error bound (Eq. 4) so
that the image-point error stays below ``max_error_m`` (0.25 m):

    E_c = 2 R (sin(theta/2) + sin^2(theta/2)) <= max_error_m        (Eq. 4)
    E_p = L tan(dphi) <= max_error_m, with dphi = L / rho_min       (Eq. 4)

Each facet is the sector's chord (cross-section) extruded along the segment's
chord (top view). Arrays are per facet (index f = segment * N + sector).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sumo_networks import geometry
from sumo_networks.spec import TunnelSpec

from .constants import FACET_MAX_ERROR_M

#: Power reflection loss of one specular bounce per wall material at 77 GHz, dB.
#: Concrete: measured |Gamma|^2 of -5 to -8 dB at mm-wave near normal incidence
#: (e.g. Langen et al., and the ITU-R P.2040 concrete model); steel ~0 dB.
MATERIAL_LOSS_DB = {"concrete": 6.0, "shotcrete": 9.0, "tile": 4.0, "steel": 0.5}
ROAD_LOSS_DB = 8.0  # asphalt at grazing-to-moderate incidence


def sector_angle_for_error(radius_m: float, max_error_m: float) -> float:
    """Largest theta (rad) with E_c = 2R(sin(theta/2) + sin^2(theta/2)) <= max_error_m."""
    # x = sin(theta/2) solves x^2 + x - E/(2R) = 0
    c = max_error_m / (2 * radius_m)
    x = (-1 + math.sqrt(1 + 4 * c)) / 2
    return 2 * math.asin(x)


#: Longest path segment of a curved tunnel, m (the paper's L_max, Section 2.3.3).
MAX_SEGMENT_M = 100.0


def segment_length_for_error(rho_m: float, max_error_m: float) -> float:
    """Longest path segment L (m) on a centerline of radius of curvature ``rho_m`` with
    E_p = L tan(L / rho) <= max_error_m (Eq. 4 with the segment's turn dphi = L / rho).

    L tan(L / rho) rises monotonically from 0 on (0, pi rho / 2), so the root is
    bracketed there; L ~ sqrt(E rho) for E << rho. (A fixed-point iteration
    L <- E / tan(L / rho) does not converge: its slope at the root is ~ -1.)
    """
    from scipy.optimize import brentq

    f = lambda L: L * math.tan(L / rho_m) - max_error_m
    return brentq(f, 0.0, 0.5 * math.pi * rho_m * (1 - 1e-9), xtol=1e-12, rtol=1e-15)


@dataclass(frozen=True)
class Facets:
    """Planar facets of the tunnel surface. All arrays are indexed by facet.

    Attributes:
        origin: (F, 3) one corner (segment start, sector start), tunnel frame, m.
        along: (F, 3) unit vector along the segment.
        across: (F, 3) unit vector along the sector chord (within the plane).
        normal: (F, 3) unit normal pointing into the tunnel.
        length: (F,) extent along ``along``, m; width: (F,) extent along ``across``, m.
        offset: (F,) plane offset d = normal . origin, m.
        segment, sector: (F,) int indices (sector -1 = road surface).
        loss_db: (F,) reflection loss of one bounce, dB.
        seg_start_s: (M + 1,) stations of the segment ends, m.
        seg_origin, seg_along, seg_left: (M, 2) each segment's start point on the
            centerline and its unit along/left vectors (top view), tunnel frame.
        n_sectors: N; vertex_n, vertex_z: (N + 1,) sector vertices in the cross-
            section (lateral, height), m.
    """

    origin: np.ndarray
    along: np.ndarray
    across: np.ndarray
    normal: np.ndarray
    length: np.ndarray
    width: np.ndarray
    offset: np.ndarray
    segment: np.ndarray
    sector: np.ndarray
    loss_db: np.ndarray
    seg_start_s: np.ndarray
    n_sectors: int
    seg_origin: np.ndarray
    seg_along: np.ndarray
    seg_left: np.ndarray
    vertex_n: np.ndarray
    vertex_z: np.ndarray

    @property
    def count(self) -> int:
        return len(self.offset)

    def corners(self) -> np.ndarray:
        """(F, 4, 3) the facet's corners, tunnel frame, m."""
        o, a, c = self.origin, self.along * self.length[:, None], self.across * self.width[:, None]
        return np.stack([o, o + a, o + a + c, o + c], axis=1)

    def to_trimesh(self):
        """The facets as a trimesh mesh (two triangles per facet), with per-face
        attributes ``facet``, ``sector``, ``segment`` and ``loss_db``."""
        import trimesh

        corners = self.corners().reshape(-1, 3)
        base = 4 * np.arange(self.count)[:, None]
        tri = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=0)
        fid = np.concatenate([np.arange(self.count)] * 2)
        mesh = trimesh.Trimesh(vertices=corners, faces=tri, process=False)
        mesh.face_attributes.update(facet=fid, sector=self.sector[fid],
                                    segment=self.segment[fid], loss_db=self.loss_db[fid])
        return mesh


def build_facets(spec: TunnelSpec, max_error_m: float = FACET_MAX_ERROR_M, road: bool = False,
                 s_range: tuple[float, float] | None = None) -> Facets:
    """Facets of the true surface of ``spec`` over ``s_range`` (default the tunnel).

    Sector angle from Eq. 4's E_c; segment length L from E_p = L tan(L / rho_min)
    (one segment per tunnel if straight, capped at MAX_SEGMENT_M otherwise).
    """
    span = spec.arc_span_rad
    theta_max = sector_angle_for_error(spec.radius_m, max_error_m)
    n_sec = int(math.ceil(span / theta_max))
    s0, s1 = s_range if s_range is not None else (0.0, spec.length_m)
    rho = spec.min_curvature_radius_m
    if math.isinf(rho):
        n_seg = 1
    else:
        L = segment_length_for_error(rho, max_error_m)
        n_seg = int(math.ceil((s1 - s0) / min(L, MAX_SEGMENT_M)))
    stations = np.linspace(s0, s1, n_seg + 1)
    px, py, _ = geometry.centerline_at_s(spec, stations)
    p = np.stack([px, py], axis=1)
    chord = p[1:] - p[:-1]
    seg_len = np.linalg.norm(chord, axis=1)
    t2 = chord / seg_len[:, None]
    m2 = np.stack([-t2[:, 1], t2[:, 0]], axis=1)  # left normal of each segment

    # sector vertices in the cross-section: angle phi from the upward vertical, +n left
    phi = np.linspace(-span / 2, span / 2, n_sec + 1)
    vn = spec.radius_m * np.sin(phi)
    vz = spec.center_height_m + spec.radius_m * np.cos(phi)

    seg_idx, sec_idx = np.meshgrid(np.arange(n_seg), np.arange(n_sec), indexing="ij")
    seg_idx, sec_idx = seg_idx.ravel(), sec_idx.ravel()
    origin = np.column_stack([p[seg_idx] + vn[sec_idx, None] * m2[seg_idx], vz[sec_idx]])
    nxt = np.column_stack([p[seg_idx] + vn[sec_idx + 1, None] * m2[seg_idx], vz[sec_idx + 1]])
    along = np.column_stack([t2[seg_idx], np.zeros(len(seg_idx))])
    across_v = nxt - origin
    width = np.linalg.norm(across_v, axis=1)
    across = across_v / width[:, None]
    normal = np.cross(along, across)
    # orient into the tunnel: towards the circle centre line
    centre = np.column_stack([p[seg_idx], np.full(len(seg_idx), spec.center_height_m)])
    flip = np.einsum("ij,ij->i", normal, centre - origin) < 0
    normal[flip] *= -1
    loss = np.full(len(seg_idx), MATERIAL_LOSS_DB[spec.wall_material])
    length = seg_len[seg_idx]
    segment, sector = seg_idx, sec_idx
    if road:
        half = spec.floor_half_width_m
        r_origin = np.column_stack([p[:-1] - half * m2, np.zeros(n_seg)])
        r_along = np.column_stack([t2, np.zeros(n_seg)])
        r_across = np.column_stack([m2, np.zeros(n_seg)])
        origin = np.vstack([origin, r_origin])
        along = np.vstack([along, r_along])
        across = np.vstack([across, r_across])
        normal = np.vstack([normal, np.tile([0.0, 0.0, 1.0], (n_seg, 1))])
        length = np.concatenate([length, seg_len])
        width = np.concatenate([width, np.full(n_seg, 2 * half)])
        loss = np.concatenate([loss, np.full(n_seg, ROAD_LOSS_DB)])
        segment = np.concatenate([segment, np.arange(n_seg)])
        sector = np.concatenate([sector, np.full(n_seg, -1)])
    offset = np.einsum("ij,ij->i", normal, origin)
    return Facets(origin, along, across, normal, length, width, offset, segment, sector, loss,
                  stations, n_sec, p[:-1].copy(), t2, m2, vn, vz)
