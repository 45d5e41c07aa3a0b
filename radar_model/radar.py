"""The radar: one frame of points from the vehicles on the road.

    frame(vehicles, t) -> RadarFrame(points, vehicle_ids, visible_fraction, occluded)

Two stages, kept apart so either can be replaced (coherent cells, CFAR):

* paths: :meth:`Radar.propagate` (scattering centres, specular points, occlusion)
  then one pure function per path kind, :func:`direct_paths`,
  :func:`order3_paths`, :func:`order2_paths`, each returning :class:`Paths`
  (parallel arrays, one row per path: noiseless range, azimuth, Doppler, mean SNR
  and truth labels);
* measurement: :func:`measure` (field of view, fluctuation, threshold, static
  filter, noise, cell merging, clutter, the point budget) turns Paths into
  POINT_DTYPE rows in the tunnel frame.

Paths (labels in the Radar Ghost Dataset convention, DESIGN.md):

* order 1, type 0: radar -> P -> radar (direct);
* order 3, type 2: radar -> Q -> P -> Q -> radar (the mirror image P');
* order 2, type 1: radar -> Q -> P -> radar (last bounce on the vehicle);
* order 2, type 2: radar -> P -> Q -> radar (last bounce on the wall).

Power by the generalized radar equation (Mosaic Eq. 1), written relative to the
radar's reference SNR (a direct return from rcs_ref at range_ref):

    specular walls (image method, default):
        SNR = SNR_ref + 10 log(sigma/sigma_ref) - 20 log(L_out/R_ref) - 20 log(L_in/R_ref)
              - sum(bounce losses)
      with L_out, L_in the unfolded lengths of the outgoing and returning paths.
    relay scatterer (Mosaic Eq. 1 literally, the wall as a scatterer of RCS
    sigma_r = A_fresnel * Gamma at the specular point):
        SNR = SNR_ref + 10 log(sigma/sigma_ref) + sum(10 log(sigma_r / 4 pi))
              - 10 log(prod R_i^2 / R_ref^4)

The specular model is the default: tunnel walls are large smooth planes compared
with the first Fresnel zone (~0.3 m across at 77 GHz and 50 m), where physical
optics reduces to the image method; the relay form suits small reflectors
(posts, signs) and under-counts a wall's coherent gain.

Doppler of every path is the rate of change of half its total length, from the
scatterer's velocity v (and its mirror v' = v - 2 (n.v) n for images):
direct u.v, order 3 u'.v', order 2 (u.v + u'.v') / 2, with u, u' unit vectors
from the radar to P and P'; negative when approaching.
"""


from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from sumo_networks import geometry
from sumo_networks.spec import TunnelSpec

from .constants import (C4PI_DB, CELL_KEY_BITS, CLUTTER_EXCESS_DB, CLUTTER_MAX_SPEED_MPS,
                        CLUTTER_MIN_SPEED_MPS, FACET_MAX_ERROR_M, LEG_SAMPLES,
                        MAX_YAW_OFF_ROAD_RAD, OCCLUDED_BELOW, POWER_FLOOR, SPEED_OF_LIGHT_MPS,
                        WALL_CLEARANCE_M)
from .paths import mirror_vectors, specular_points
from .scene import aspect_gain, occluder_boxes, scattering_centres, segments_blocked
from .spec import RadarPose, RadarSpec
from .surface import Facets, build_facets

#: One row per reported point. x, y tunnel frame (m); v_d radial speed (m/s, negative
#: approaching); snr_db; range (m), azimuth (rad, CCW from boresight) as measured;
#: truth: vehicle_id ("" for clutter), order (0 clutter), type, facet (-1 none),
#: sx, sy, sz scattering centre and qx, qy, qz specular point (NaN when none) of the
#: path that gave the point most power; purity, that path's share of the power of all
#: paths feeding the point (1 for an unmerged path), n_paths how many fed it (0 clutter);
#: reflector, what the path bounced off: "" none (direct, clutter), "wall" (a wall or road
#: facet, see facet), "vehicle:<id>" (a box body's flat side), "fixture:<k>" (fixture k
#: of the tunnel's fixtures, a relay scatterer).
POINT_DTYPE = np.dtype([
    ("x", "f8"), ("y", "f8"), ("v_d", "f8"), ("snr_db", "f8"),
    ("range", "f8"), ("azimuth", "f8"),
    ("vehicle_id", "U32"), ("order", "i1"), ("type", "i1"), ("facet", "i4"),
    ("sx", "f8"), ("sy", "f8"), ("sz", "f8"), ("qx", "f8"), ("qy", "f8"), ("qz", "f8"),
    ("purity", "f8"), ("n_paths", "i4"), ("reflector", "U40"),
])

_REQUIRED = ("x", "y", "heading", "speed", "length", "width", "height")


@dataclass(frozen=True)
class RadarFrame:
    """One frame: the points and, per input vehicle, its visibility."""

    t: float
    points: np.ndarray            # POINT_DTYPE
    vehicle_ids: np.ndarray       # (V,) str, the input order
    visible_fraction: np.ndarray  # (V,) share of its scattering centres in direct view
    occluded: np.ndarray          # (V,) bool, visible_fraction < OCCLUDED_BELOW
    # (V,) str: what hides an occluded vehicle, "vehicle" (the other vehicles alone
    # would: their boxes block its direct legs) or "wall" (they would not: the tunnel
    # wall does, inside a bend, or with them); "" when not occluded
    occluded_by: np.ndarray | None = None


# -- the stages' arrays -----------------------------------------------------------------


@dataclass(frozen=True)
class Scatterers:
    """The frame's scattering centres as seen from the radar; every array (P, ...).

    xyz (P, 3) tunnel frame, m; owner (P,) vehicle row; sig_db (P,) 10 log10(rcs /
    rcs_ref), dB; vel (P, 3) m/s; face (P, 3) outward unit normal of its face;
    range (P,) direct range |P - R|, m; v_d (P,) direct Doppler, m/s; azimuth (P,)
    direct azimuth, rad CCW from boresight; proj (P,) sqrt of the monostatic aspect
    gain (projected-area weight, cos psi); blocked (P,) bool, direct leg occluded;
    blocked_by_vehicle (P,) bool, the direct leg crosses another vehicle's box.
    mirrors: Bounces off the vehicles' mirror sides (radar_model/reflectors.py) or None;
    relays: the Paths via the tunnel's fixtures (a list, empty without fixtures).
    """

    xyz: np.ndarray
    owner: np.ndarray
    sig_db: np.ndarray
    vel: np.ndarray
    face: np.ndarray
    range: np.ndarray
    v_d: np.ndarray
    azimuth: np.ndarray
    proj: np.ndarray
    blocked: np.ndarray
    blocked_by_vehicle: np.ndarray | None = None
    mirrors: Bounces | None = None
    relays: tuple = ()


@dataclass(frozen=True)
class Bounces:
    """(scatterer, facet) pairs with a specular point on a wall; every array (K, ...).

    ip (K,) scatterer row; facet (K,); q (K, 3) specular point, tunnel frame, m;
    clear (K,) bool, both legs R-Q and Q-P unoccluded; range (K,) |P' - R|, m (P'
    the image); v_d (K,) Doppler of the image, m/s; azimuth (K,) of the image, rad
    CCW from boresight; gain_q_db, gain_rq_db (K,) aspect gains, dB, of the
    centre for both legs via Q and for one leg via Q, one from R; loss_db (K,)
    reflection loss of one bounce (with the rough-wall lobe), dB; a_len (K,) |Q -
    R|, b_len (K,) |P - Q|, m; loss_rt_db (K,) the loss of an order-3 path's two bounces
    together (2 loss_db for the constant loss; radar_model.walls follows the field
    through both), dB; reflector (K,) str or None ("wall" for every pair).
    """

    ip: np.ndarray
    facet: np.ndarray
    q: np.ndarray
    clear: np.ndarray
    range: np.ndarray
    v_d: np.ndarray
    azimuth: np.ndarray
    gain_q_db: np.ndarray
    gain_rq_db: np.ndarray
    loss_db: np.ndarray
    a_len: np.ndarray
    b_len: np.ndarray
    loss_rt_db: np.ndarray | None = None
    reflector: np.ndarray | None = None


@dataclass(frozen=True)
class Paths:
    """Propagation paths before measurement; parallel arrays, one row per path (K,).

    sc (K,) scatterer row; range (K,) half the unfolded path length, m; azimuth (K,)
    rad CCW from boresight (the direction of arrival, or the MIMO mean); v_d (K,)
    m/s, negative approaching; snr_db (K,) mean SNR, dB; order, type (K,) int8
    labels (DESIGN.md); facet (K,) wall facet (-1 none); q (K, 3) specular point,
    tunnel frame, m (NaN when none); az_dep, az_arr (K,) rad, the direction the path
    leaves the radar in and the one it comes back from (equal for orders 1 and 3; an
    order-2 path's differ - what a MIMO array measures of it, Mosaic Section 3);
    p_dep, p_arr (K, 3) the far ends of the outgoing and returning radar legs (P or
    Q), for the antenna pattern and the road lobing of each leg; reflector (K,) str,
    what the path bounced off (POINT_DTYPE).
    """

    sc: np.ndarray
    range: np.ndarray
    azimuth: np.ndarray
    v_d: np.ndarray
    snr_db: np.ndarray
    order: np.ndarray
    type: np.ndarray
    facet: np.ndarray
    q: np.ndarray
    az_dep: np.ndarray
    az_arr: np.ndarray
    p_dep: np.ndarray
    p_arr: np.ndarray
    reflector: np.ndarray

    @classmethod
    def of(cls, sc, range_m, azimuth, v_d, snr_db, order: int, typ: int, facet, q,
           p_dep, az_dep=None, az_arr=None, p_arr=None, reflector=None) -> Paths:
        """Paths of one kind: a single order and type for every row. ``p_dep``/``p_arr``
        (K, 3): the first and last point the path touches away from the radar (the
        end of its outgoing and of its returning radar leg), tunnel frame, m;
        ``p_arr`` defaults to ``p_dep``, the directions to ``azimuth``; ``reflector``
        (K,) str (POINT_DTYPE's) to "wall" where a facet is given, else ""."""
        az = np.asarray(azimuth, dtype=float)
        return cls(sc, range_m, azimuth, v_d, snr_db, np.full(len(sc), order, np.int8),
                   np.full(len(sc), typ, np.int8), facet, q,
                   az if az_dep is None else np.asarray(az_dep, dtype=float),
                   az if az_arr is None else np.asarray(az_arr, dtype=float),
                   p_dep, p_dep if p_arr is None else p_arr,
                   np.where(np.asarray(facet) >= 0, "wall", "") if reflector is None
                   else np.asarray(reflector))

    @classmethod
    def concat(cls, parts: list[Paths]) -> Paths:
        """The rows of ``parts`` one after the other (at least one part)."""
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)))

    def __len__(self) -> int:
        return len(self.sc)


# -- the radar --------------------------------------------------------------------------


class Radar:
    """A radar of ``spec`` at ``pose`` in tunnel ``tunnel``; ``seed`` fixes its noise.

    frame() is a pure function of (vehicles, t, seed): the random stream of frame k
    = round(t * frame_rate) is numpy's PCG64 seeded with (seed, k).
    """

    def __init__(self, tunnel: TunnelSpec, spec: RadarSpec, pose: RadarPose, seed: int = 0,
                 facets: Facets | None = None, max_error_m: float = FACET_MAX_ERROR_M,
                 published_pose: RadarPose | None = None):
        self.tunnel, self.spec, self.pose, self.seed = tunnel, spec, pose, int(seed)
        #: the pose the radar believes it has (its calibration): measured range and
        #: azimuth are published in the tunnel frame through it. Default: the true pose.
        self.published_pose = published_pose or pose
        self.xyz = np.array([pose.x, pose.y, pose.z], dtype=float)
        s, n = geometry.tunnel_to_road(tunnel, pose.x, pose.y)
        self.station = float(s)
        if not bool(geometry.inside_cross_section(tunnel, float(n), pose.z)) or not (
                -tunnel.approach_m <= self.station <= tunnel.length_m + tunnel.departure_m):
            raise ValueError(
                f"radar pose (x={pose.x}, y={pose.y}, z={pose.z}) is outside the tunnel "
                f"cross-section (lateral {float(n):.2f} m, R={tunnel.radius_m}, "
                f"H_center={tunnel.center_height_m})")
        _, _, road_h = geometry.centerline_at_s(tunnel, self.station)
        look = math.cos(pose.yaw - float(road_h))
        if abs(look) < math.cos(MAX_YAW_OFF_ROAD_RAD):
            raise ValueError(
                f"radar yaw={pose.yaw:.3f} rad faces away from the road (road heading "
                f"{float(road_h):.3f} rad); allowed: within "
                f"{math.degrees(MAX_YAW_OFF_ROAD_RAD):.0f} deg of the road, either way")
        # the tunnel's fixtures within max_range of the radar (a path via a farther one
        # is longer than the range gate: its range is at least |R - F|)
        fs, fn, fz, frcs = tunnel.fixture_points()
        fx, fy = geometry.road_to_tunnel(tunnel, fs, fn)
        fxyz = np.stack([np.asarray(fx, float), np.asarray(fy, float), fz], axis=1) \
            if len(fs) else np.zeros((0, 3))
        near = np.linalg.norm(fxyz - self.xyz, axis=1) <= spec.max_range_m
        self.fixture_xyz, self.fixture_rcs_dbsm = fxyz[near], frcs[near]
        self.fixture_index = np.flatnonzero(near)
        self.facets = facets if facets is not None else build_facets(
            tunnel, max_error_m=max_error_m, road=spec.road_bounces)
        self._curved = not math.isinf(tunnel.min_curvature_radius_m)
        #: the specular search; paths.specular_points_reference computes the same
        #: the plain 3D way (the tests check they agree)
        self._specular = specular_points

    # -- geometry helpers -------------------------------------------------------------

    def _azimuth(self, pts: np.ndarray) -> np.ndarray:
        d = pts[:, :2] - self.xyz[:2]
        az = np.arctan2(d[:, 1], d[:, 0]) - self.pose.yaw
        return (az + np.pi) % (2 * np.pi) - np.pi

    def _tunnel_blocked(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Legs that leave the tunnel's free cross-section (the inner wall of a curve).

        Samples along each leg are placed in the frame of the path segment whose x
        range holds them (lateral offset from the chord line: within the chord's
        sagitta, ~3 cm, of the road frame's n) and tested against the circle
        enlarged by WALL_CLEARANCE_M.
        """
        if not self._curved or len(a) == 0:
            return np.zeros(len(a), bool)
        fac = self.facets
        f = LEG_SAMPLES[None, :]
        px = a[:, 0, None] + f * (b[:, 0] - a[:, 0])[:, None]
        py = a[:, 1, None] + f * (b[:, 1] - a[:, 1])[:, None]
        pz = a[:, 2, None] + f * (b[:, 2] - a[:, 2])[:, None]
        j = np.clip(np.searchsorted(fac.seg_origin[:, 0], px, side="right") - 1, 0,
                    len(fac.seg_origin) - 1)
        o, m = fac.seg_origin[j], fac.seg_left[j]
        n = (px - o[..., 0]) * m[..., 0] + (py - o[..., 1]) * m[..., 1]
        r2 = n * n + (pz - self.tunnel.center_height_m) ** 2
        return (r2 > (self.tunnel.radius_m + WALL_CLEARANCE_M) ** 2).any(axis=1)

    # -- the frame -----------------------------------------------------------------

    def frame(self, vehicles: np.ndarray, t: float) -> RadarFrame:
        """Points of one frame at time t (s) from ``vehicles`` (box centres, see
        sumo_networks.simulation.VEHICLE_STATE_DTYPE); deterministic per (seed, t)."""
        _validate(vehicles)
        V = len(vehicles)
        ids = _vehicle_ids(vehicles)
        sc, bounces = self.propagate(vehicles)
        if len(sc.xyz) == 0:
            return RadarFrame(t, np.zeros(0, POINT_DTYPE), np.asarray(ids), np.zeros(V),
                              np.zeros(V, bool), np.full(V, "", dtype=object))
        visible = visible_fraction(sc, V)
        occluded = visible < OCCLUDED_BELOW
        by_vehicle = visible_fraction(sc, V, sc.blocked_by_vehicle) < OCCLUDED_BELOW
        occluded_by = np.where(occluded, np.where(by_vehicle, "vehicle", "wall"), "").astype(object)
        if self.spec.measurement == "array":
            pts = measure_array(self.paths(sc, bounces), sc, ids, self.spec, self.rng(t),
                                self.published_pose, self.xyz, self.pose.yaw)
        else:
            pts = measure(self.paths(sc, bounces), sc, ids, self.spec, self.rng(t),
                          self.published_pose)
        return RadarFrame(t, pts, np.asarray(ids), visible, occluded, occluded_by)

    def rng(self, t: float) -> np.random.Generator:
        """The random stream of the frame at t (s): PCG64 seeded with (seed, frame)."""
        k_frame = int(round(t * self.spec.frame_rate_hz))
        return np.random.default_rng([self.seed, max(k_frame, 0)])

    # -- stage 1: paths ---------------------------------------------------------------

    def paths(self, sc: Scatterers, bounces: Bounces | None) -> Paths:
        """The paths of the spec's orders, in the order direct, 3, 2 (type 1, type 2)."""
        orders = self.spec.orders
        parts = []
        if 1 in orders:
            parts.append(direct_paths(sc, self.spec))
        if bounces is not None and 3 in orders:
            parts.append(order3_paths(sc, bounces, self.spec))
        if bounces is not None and 2 in orders:
            parts.append(order2_paths(sc, bounces, self.spec))
        if sc.mirrors is not None:     # vehicle sides: specular whatever wall_model says
            if 3 in orders:
                parts.append(order3_paths(sc, sc.mirrors, self.spec, specular=True))
            if 2 in orders:
                parts.append(order2_paths(sc, sc.mirrors, self.spec, specular=True))
        for p in sc.relays:
            if int(p.order[0]) in orders:
                parts.append(p)
        return Paths.concat(parts)

    def propagate(self, vehicles: np.ndarray) -> tuple[Scatterers, Bounces | None]:
        """Geometry of the frame: scattering centres, their direct legs and, when the
        spec asks for multipath, their specular points with every leg's occlusion
        in one test (R-P, R-Q, Q-P). Bounces is None without multipath."""
        spec = self.spec
        R = self.xyz
        P, owner, rcs, vel, face = scattering_centres(vehicles, R, spec.vehicle_templates)
        boxes = occluder_boxes(vehicles, spec.vehicle_templates)
        Rb = np.broadcast_to(R, P.shape)
        found = None
        # a leg that ends at a centre may cross its own vehicle's boxes (a template's
        # centre may sit inside the envelope; its face's aspect gain decides whether
        # the vehicle's own body faces the leg); a leg to a wall may not
        if (2 in spec.orders or 3 in spec.orders) and len(P):
            s_p, _ = geometry.tunnel_to_road(self.tunnel, P[:, 0], P[:, 1])
            found = self._specular(R, P, self.facets, s_p, self.station,
                                   lobe=spec.roughness_lobe_rad > 0)
            ip, q = found[0], found[3]
            K = len(ip)
            a = np.concatenate([Rb, np.broadcast_to(R, q.shape), q])
            b = np.concatenate([P, q, P[ip]])
            skip = np.concatenate([owner, np.full(K, -1), owner[ip]])
            by_vehicle = segments_blocked(a, b, boxes, skip=skip)
            blocked = by_vehicle | self._tunnel_blocked(a, b)
            direct_blocked, direct_by_vehicle = blocked[:len(P)], by_vehicle[:len(P)]
            clear = ~blocked[len(P):len(P) + K] & ~blocked[len(P) + K:]
        else:
            direct_by_vehicle = segments_blocked(Rb, P, boxes, skip=owner)
            direct_blocked = direct_by_vehicle | self._tunnel_blocked(Rb, P)
        rp = np.linalg.norm(P - R, axis=1)
        u = (P - R) / rp[:, None]
        sc = Scatterers(xyz=P, owner=owner, sig_db=10 * np.log10(rcs / spec.rcs_ref_m2),
                        vel=vel, face=face, range=rp, v_d=np.einsum("ij,ij->i", u, vel),
                        azimuth=self._azimuth(P), proj=np.sqrt(aspect_gain(face, P, Rb, Rb)),
                        blocked=direct_blocked, blocked_by_vehicle=direct_by_vehicle)
        if 2 in spec.orders or 3 in spec.orders:
            sc = self._reflectors(sc, vehicles, boxes)
        if found is None:
            return sc, None
        return sc, self._bounces(sc, *found, clear)

    def _reflectors(self, sc: Scatterers, vehicles: np.ndarray, boxes: np.ndarray
                    ) -> Scatterers:
        """sc with the bounces off vehicles' mirror sides and the paths via the tunnel's
        fixtures (radar_model/reflectors.py)."""
        from dataclasses import replace

        from .reflectors import fixture_paths, mirror_bounces

        spec = self.spec
        ids = _vehicle_ids(vehicles)
        mb = mirror_bounces(sc, vehicles, boxes, spec.vehicle_templates, self.xyz, spec,
                            self._azimuth, ids)
        if mb is not None and self._curved:
            Rb = np.broadcast_to(self.xyz, mb.q.shape)
            out = self._tunnel_blocked(np.concatenate([Rb, mb.q]),
                                       np.concatenate([mb.q, sc.xyz[mb.ip]]))
            mb = replace(mb, clear=mb.clear & ~out[:len(mb.ip)] & ~out[len(mb.ip):])
        relays = ()
        if len(self.fixture_xyz):
            # the least mean SNR a path can be placed with: the array's path floor
            # (None: every path) or the points mode's threshold
            floor = (spec.array_spec().path_floor_snr_db if spec.measurement == "array"
                     else spec.threshold_db)
            floor = -np.inf if floor is None else floor
            relays = tuple(fixture_paths(sc, self.fixture_xyz, self.fixture_rcs_dbsm,
                                         self.xyz, spec, boxes, self._tunnel_blocked,
                                         self._azimuth, floor, self.fixture_index))
        return replace(sc, mirrors=mb, relays=relays)

    def _physical_loss(self, q: np.ndarray, f: np.ndarray, p: np.ndarray,
                       focusing: bool) -> tuple[np.ndarray, np.ndarray]:
        """(K,) loss of the bounce at q on facet f between the radar and the scatterer at
        p, dB: radar_model.walls.bounce_losses_db for the ray from the radar (the specular
        geometry and the focusing are the same both ways): the tunnel's wall material and
        (``focusing``) the cross-section's focusing on the arc (its lit width at most the
        arc's length); ITU-R P.2040 concrete, flat, on the road (as the road lobing,
        lobing.py). Returns (K,) the one bounce's loss and (K,) an order-3 path's two
        bounces' (walls docstring 5), dB."""
        from .walls import bounce_losses_db

        fac, spec = self.facets, self.spec
        k = q - self.xyz
        s1 = np.linalg.norm(k, axis=1)
        k = k / s1[:, None]
        s2 = np.linalg.norm(p - q, axis=1)
        road = fac.sector[f] < 0
        loss, loss_rt = np.zeros(len(f)), np.zeros(len(f))
        arc_radius = self.tunnel.radius_m if focusing else None
        arc_width = self.tunnel.radius_m * self.tunnel.arc_span_rad
        section = None
        if focusing:     # the bounce in its segment's cross-section (walls.kirchhoff_d2)
            j = fac.segment[f]
            o, m, al = fac.seg_origin[j], fac.seg_left[j], fac.seg_along[j]
            hc = self.tunnel.center_height_m
            R = self.xyz

            def lat(pt):
                return (pt[..., 0] - o[:, 0]) * m[:, 0] + (pt[..., 1] - o[:, 1]) * m[:, 1]

            qn = lat(q)
            section = (lat(np.broadcast_to(R, q.shape)), np.full(len(f), R[2] - hc), lat(p),
                       p[:, 2] - hc,
                       (p[:, 0] - R[0]) * al[:, 0] + (p[:, 1] - R[1]) * al[:, 1],
                       np.full(len(f), 0.5 * self.tunnel.arc_span_rad),
                       np.arctan2(qn, q[:, 2] - hc))
        for sel, name, radius in ((~road, self.tunnel.wall_material, arc_radius),
                                  (road, "concrete", None)):
            if sel.any():
                loss[sel], loss_rt[sel] = bounce_losses_db(
                    k[sel], fac.normal[f[sel]], fac.along[f[sel]], s1[sel], s2[sel], name,
                    spec.carrier_hz, spec.polarization, radius, arc_width,
                    None if section is None or radius is None
                    else tuple(x[sel] for x in section))
        return loss, loss_rt

    def _bounces(self, sc: Scatterers, ip, f, img, q, steps, clear) -> Bounces:
        """Per (scatterer, facet) pair: the image's range, Doppler and azimuth, the
        centre's aspect gains and the wall's loss."""
        spec, fac, R = self.spec, self.facets, self.xyz
        P, face = sc.xyz, sc.face
        ri = np.linalg.norm(img - R, axis=1)
        ui = (img - R) / ri[:, None]
        vel_i = mirror_vectors(sc.vel[ip], fac.normal[f])
        if spec.wall_reflection != "constant":      # per bounce, by its geometry (walls.py)
            loss, loss_rt = self._physical_loss(q, f, P[ip], spec.wall_reflection == "physical")
        else:
            loss = fac.loss_db[f]
            loss_rt = None
        if spec.roughness_lobe_rad > 0:  # off-specular members of a branch: the rough lobe
            dev = steps * (self.tunnel.arc_span_rad / fac.n_sectors)
            lobe_db = spec.roughness_loss_db + 10 * math.log10(math.e) * 0.5 * (
                dev / spec.roughness_lobe_rad) ** 2
            lobe = np.where(steps > 0, lobe_db, 0.0)
            loss = loss + lobe
            if loss_rt is not None:
                loss_rt = loss_rt + 2 * lobe
        return Bounces(
            ip=ip, facet=f, q=q, clear=clear, range=ri, v_d=np.einsum("ij,ij->i", ui, vel_i),
            azimuth=self._azimuth(img),
            gain_q_db=_db(aspect_gain(face[ip], P[ip], q, q)),        # both legs via Q
            gain_rq_db=_db(aspect_gain(face[ip], P[ip], np.broadcast_to(R, q.shape), q)),
            loss_db=loss, loss_rt_db=2 * loss if loss_rt is None else loss_rt,
            a_len=np.linalg.norm(q - R, axis=1),
            b_len=np.linalg.norm(P[ip] - q, axis=1))


def visible_fraction(sc: Scatterers, n_vehicles: int, blocked: np.ndarray | None = None
                     ) -> np.ndarray:
    """(V,) per vehicle, the share of its radar-facing projected area (each centre
    weighted by cos psi towards the radar) with a clear direct line of sight (or not
    ``blocked``, e.g. sc.blocked_by_vehicle: only the other vehicles counted)."""
    blocked = sc.blocked if blocked is None else blocked
    total = np.bincount(sc.owner, weights=sc.proj, minlength=n_vehicles)
    seen = np.bincount(sc.owner, weights=sc.proj * ~blocked, minlength=n_vehicles)
    return np.where(total > 0, seen / np.where(total > 0, total, 1.0), 0.0)


# Radar equations relative to the reference SNR (module docstring); ref = range_ref_m.


def direct_paths(sc: Scatterers, spec: RadarSpec) -> Paths:
    """Order 1, type 0: radar -> P -> radar for every unoccluded centre.

        SNR = SNR_ref + 10 log(sigma/sigma_ref) + 10 log(cos^2 psi) - 40 log(r/R_ref)
    """
    k = np.flatnonzero(~sc.blocked)
    snr = (spec.snr_ref_db + sc.sig_db[k] + _db(sc.proj[k] ** 2)
           - 40 * np.log10(sc.range[k] / spec.range_ref_m))
    return Paths.of(k, sc.range[k], sc.azimuth[k], sc.v_d[k], snr, 1, 0,
                    np.full(len(k), -1), np.full((len(k), 3), np.nan), sc.xyz[k])


def order3_paths(sc: Scatterers, bn: Bounces, spec: RadarSpec,
                 specular: bool | None = None) -> Paths:
    """Order 3, type 2: radar -> Q -> P -> Q -> radar (the mirror image P'), both
    legs clear. Specular: SNR_ref + sigma + gains - 40 log(|P'-R|/R_ref) - 2 loss;
    relay: two relay scatterers on the four legs a, b, b, a (a = |RQ|, b = |QP|),
    - 10 log(a^2 b^2 b^2 a^2 / R_ref^4) (Mosaic Eq. 1). ``specular`` overrides
    spec.wall_model (vehicle mirrors)."""
    k = np.flatnonzero(bn.clear)
    i, ref = bn.ip[k], spec.range_ref_m
    if (spec.wall_model == "specular") if specular is None else specular:
        snr = (spec.snr_ref_db + sc.sig_db[i] + bn.gain_q_db[k]
               - 40 * np.log10(bn.range[k] / ref) - bn.loss_rt_db[k])
    else:
        snr = (spec.snr_ref_db + sc.sig_db[i] + bn.gain_q_db[k] + 2 * _relay_db(bn, spec)[k]
               - 10 * np.log10((bn.a_len[k] * bn.b_len[k]) ** 4 / ref**4))
    return Paths.of(i, bn.range[k], bn.azimuth[k], bn.v_d[k], snr, 3, 2, bn.facet[k], bn.q[k],
                    bn.q[k], reflector=None if bn.reflector is None else bn.reflector[k])


def order2_paths(sc: Scatterers, bn: Bounces, spec: RadarSpec,
                 specular: bool | None = None) -> Paths:
    """Order 2: radar -> Q -> P -> radar (type 1) and its reverse (type 2), all three
    legs clear; range and Doppler the means of the direct and image paths. Azimuth:
    "arrival" gives type 1 P's and type 2 Q's (= the image's) direction, "mimo"
    both the mean of departure and arrival. ``specular`` overrides spec.wall_model."""
    k = np.flatnonzero(bn.clear & ~sc.blocked[bn.ip])
    i, ref = bn.ip[k], spec.range_ref_m
    rng2 = 0.5 * (sc.range[i] + bn.range[k])
    vd2 = 0.5 * (sc.v_d[i] + bn.v_d[k])
    if (spec.wall_model == "specular") if specular is None else specular:
        snr = (spec.snr_ref_db + sc.sig_db[i] + bn.gain_rq_db[k]
               - 20 * np.log10(sc.range[i] / ref)
               - 20 * np.log10(bn.range[k] / ref) - bn.loss_db[k])
    else:
        snr = (spec.snr_ref_db + sc.sig_db[i] + bn.gain_rq_db[k] + _relay_db(bn, spec)[k]
               - 10 * np.log10(sc.range[i] ** 2 * bn.a_len[k] ** 2 * bn.b_len[k] ** 2
                               / ref**4))
    az_p, az_i = sc.azimuth[i], bn.azimuth[k]
    if spec.azimuth_mode == "arrival":
        az1, az2 = az_p, az_i      # type 1 arrives from P, type 2 from Q
    else:
        az1 = az2 = _mean_angle(az_p, az_i)
    # type 1 leaves towards Q (the image's direction) and comes back from P; type 2 the
    # reverse (DESIGN's labels): kept for a measurement that models the array
    q, p = bn.q[k], sc.xyz[i]
    lab = None if bn.reflector is None else bn.reflector[k]
    return Paths.concat([Paths.of(i, rng2, az1, vd2, snr, 2, 1, bn.facet[k], q, q,
                                  az_dep=az_i, az_arr=az_p, p_arr=p, reflector=lab),
                         Paths.of(i, rng2, az2, vd2, snr, 2, 2, bn.facet[k], q, p,
                                  az_dep=az_p, az_arr=az_i, p_arr=q, reflector=lab)])


def _relay_db(bn: Bounces, spec: RadarSpec) -> np.ndarray:
    """A wall as a relay scatterer: 10 log(sigma_r / 4 pi) with sigma_r the first
    Fresnel zone's area pi lambda a b / (a + b) times the reflection coefficient."""
    fresnel = math.pi * spec.wavelength_m * bn.a_len * bn.b_len / (bn.a_len + bn.b_len)
    return 10 * np.log10(fresnel) - bn.loss_db - C4PI_DB


# -- stage 2: measurement ---------------------------------------------------------------


def measure(paths: Paths, sc: Scatterers, ids: np.ndarray, spec: RadarSpec,
            rng: np.random.Generator, published_pose: RadarPose) -> np.ndarray:
    """What the radar reports of ``paths``: POINT_DTYPE rows, x, y in the tunnel frame
    through ``published_pose``. Field of view and range gate, Swerling I fluctuation,
    threshold, static filter, measurement noise, cell merging, clutter, the
    max_points budget (the ideal spec skips the random parts). The draws from
    ``rng`` come in a fixed order: fluctuation, noise, clutter."""
    r, az, vd, snr = paths.range, paths.azimuth, paths.v_d, paths.snr_db
    keep = ((np.abs(az) <= spec.azimuth_fov_rad / 2) & (r >= spec.min_range_m)
            & (r <= spec.max_range_m))
    if spec.ideal:
        obs = snr
    else:  # Swerling I: exponential power, independent from frame to frame
        obs = snr + 10 * np.log10(rng.exponential(1.0, len(snr)))
    keep &= obs >= spec.threshold_db
    keep &= np.abs(vd) >= spec.static_filter_mps
    idx = np.flatnonzero(keep)
    r, az, vd, obs = r[idx], az[idx], vd[idx], obs[idx]
    if not spec.ideal and len(idx):
        r = r + rng.normal(0, spec.range_noise_m, len(idx))
        az = az + rng.normal(0, spec.azimuth_noise_rad, len(idx))
        vd = vd + rng.normal(0, spec.doppler_noise_mps, len(idx))
    si = paths.sc[idx]
    out = np.zeros(len(idx), POINT_DTYPE)
    out["range"], out["azimuth"], out["v_d"], out["snr_db"] = r, az, vd, obs
    out["vehicle_id"] = np.asarray(ids)[sc.owner[si]] if len(idx) else []
    out["order"], out["type"], out["facet"] = paths.order[idx], paths.type[idx], paths.facet[idx]
    out["sx"], out["sy"], out["sz"] = sc.xyz[si].T if len(idx) else ([], [], [])
    q = paths.q[idx]
    out["qx"], out["qy"], out["qz"] = q.T if len(idx) else ([], [], [])
    out["purity"], out["n_paths"] = 1.0, 1
    out["reflector"] = paths.reflector[idx]
    if not spec.ideal:
        out = merge_cells(out, spec)
        out = np.concatenate([out, clutter(spec, rng)])
    return _budget_and_publish(out, spec, published_pose)


def _budget_and_publish(out: np.ndarray, spec: RadarSpec, cal: RadarPose) -> np.ndarray:
    """The strongest max_points rows, x, y through the pose the radar believes it has
    (``out`` is filled in place): a 2D radar reports horizontal distance r along az (it
    cannot know elevation)."""
    if len(out) > spec.max_points:
        out = out[np.argsort(-out["snr_db"], kind="stable")[:spec.max_points]]
    heading = cal.yaw + out["azimuth"]
    out["x"] = cal.x + out["range"] * np.cos(heading)
    out["y"] = cal.y + out["range"] * np.sin(heading)
    return out


def path_amplitudes(paths: Paths, n_scatterers: int, spec: RadarSpec, radar_xyz: np.ndarray,
                    yaw: float, rng: np.random.Generator | None) -> np.ndarray:
    """(K,) complex amplitude per virtual channel of every path, for measurement
    "array" (radar_model.array.measure_paths; noise power 1 per channel and cell):

        a = sqrt(SNR / M) exp(-j 2 pi L / lambda) sqrt(G_tx(dep) G_rx(arr)) F_dep F_arr g_s

    SNR the path's mean SNR (radar equation, the beamformed peak of a matched
    filter: M channels add coherently), L = 2 range its total length; G the one-way
    antenna power patterns at the outgoing leg's departure and the returning leg's
    arrival direction (antenna_pattern); F the road lobing of a radar leg
    (road_lobing):

        F = 1 + Gamma(psi) sqrt(G(el_road) / G(el)) (r1 / r2) exp(-j k (r2 - r1))

    for a leg from the radar (height H) to the point X at height h and horizontal
    distance d: r1 = |X - R|, r2 = sqrt(d^2 + (H + h)^2) the road-reflected ray (image
    of X below the road), psi = atan((H + h) / d) its grazing angle, Gamma the Fresnel
    coefficient of ITU-R P.2040 concrete in ``polarization`` (lobing.py; over a flat
    road F_dep F_arr is exactly the two-ray field of lobing.two_ray_power). g_s: the
    Swerling I draw CN(0, 1) of the path's scatterer, one per scatterer per frame,
    shared by all its paths (None ``rng``: 1)."""
    from .antenna import DEFAULT_FLOOR_DB, FOUR_LN2, direction_angles, gaussian_gain
    from .array import path_phase
    from .lobing import fresnel_reflection, itu_permittivity

    from . import array as _array

    M = spec.array.n_tx * spec.array.n_rx
    if _array._USE_KERNELS:                  # the same arithmetic, compiled
        g = rng.standard_normal((n_scatterers, 2)) if rng is not None else np.zeros((0, 2))
        return _array._kernels().amplitudes(
            paths.snr_db, paths.range, np.stack([paths.az_dep, paths.az_arr]),
            np.stack([paths.p_dep, paths.p_arr]), np.asarray(radar_xyz, dtype=float), float(M),
            spec.carrier_hz / SPEED_OF_LIGHT_MPS,
            np.array([spec.tx_az_bw_rad, spec.rx_az_bw_rad]),
            np.array([spec.tx_el_bw_rad, spec.rx_el_bw_rad]), float(spec.tilt_rad),
            10.0 ** (DEFAULT_FLOOR_DB / 10.0), FOUR_LN2, bool(spec.antenna_pattern),
            bool(spec.road_lobing), 2 * math.pi / spec.wavelength_m,
            complex(itu_permittivity(spec.carrier_hz)), spec.polarization == "V", g,
            np.asarray(paths.sc, dtype=np.int64))
    amp = np.sqrt(10.0 ** (paths.snr_db / 10.0) / M) * path_phase(2.0 * paths.range,
                                                                   spec.carrier_hz)
    if spec.antenna_pattern or spec.road_lobing:
        # both legs in one pass: row 0 the outgoing leg (TX beam at its departure), row 1
        # the returning one (RX beam at its arrival); antenna.Beam.gain's arithmetic with
        # the beamwidths as (2, 1) columns (the same roundings, element by element)
        az_bw = np.array([[spec.tx_az_bw_rad], [spec.rx_az_bw_rad]])
        el_bw = np.array([[spec.tx_el_bw_rad], [spec.rx_el_bw_rad]])
        floor = 10.0 ** (DEFAULT_FLOOR_DB / 10.0)
        az = np.stack([paths.az_dep, paths.az_arr])
        g_az = gaussian_gain(az, az_bw)

        def gain(el):
            return np.maximum(g_az * gaussian_gain(el + spec.tilt_rad, el_bw), floor)

        pt = np.stack([paths.p_dep, paths.p_arr])                      # (2, K, 3)
        _, el = direction_angles(radar_xyz, yaw, pt)
        g1 = gain(el)
        factor = [[], []]
        if spec.antenna_pattern:
            sg = np.sqrt(g1)
            factor = [[sg[0]], [sg[1]]]
        if spec.road_lobing:
            H = float(radar_xyz[2])
            k = 2 * math.pi / spec.wavelength_m
            eps = itu_permittivity(spec.carrier_hz)
            h = np.maximum(pt[..., 2], 0.0)
            d = np.hypot(pt[..., 0] - radar_xyz[0], pt[..., 1] - radar_xyz[1])
            r1 = np.sqrt(d * d + (H - h) ** 2)
            r2 = np.sqrt(d * d + (H + h) ** 2)
            psi = np.arctan2(H + h, d)
            gamma = fresnel_reflection(psi, eps, spec.polarization)
            # r2 - r1 = 4 H h / (r1 + r2), without the cancellation
            ratio = np.sqrt(gain(-psi) / g1) if spec.antenna_pattern else 1.0
            lob = 1.0 + gamma * ratio * (r1 / r2) * np.exp(-1j * k * 4.0 * H * h / (r1 + r2))
            factor[0].append(lob[0])
            factor[1].append(lob[1])
        for f in factor[0] + factor[1]:          # the per-leg order: pattern, then lobing
            amp = amp * f
    if rng is not None:
        g = rng.standard_normal((n_scatterers, 2))
        amp = amp * ((g[:, 0] + 1j * g[:, 1]) / math.sqrt(2.0))[paths.sc]
    return amp


def measure_array(paths: Paths, sc: Scatterers, ids: np.ndarray, spec: RadarSpec,
                  rng: np.random.Generator, published_pose: RadarPose, radar_xyz: np.ndarray,
                  yaw: float) -> np.ndarray:
    """Measurement "array": what a MIMO FMCW radar of ``spec`` reports of ``paths``
    (POINT_DTYPE rows, x, y through ``published_pose``). The paths' complex amplitudes
    (path_amplitudes: Swerling I per scatterer, carrier phase, antenna pattern and
    road lobing per leg) go through radar_model.array.measure_paths (coherent
    range-Doppler cells per virtual channel, thermal noise, CA-CFAR, beamforming, up
    to K angle peaks a cell); then the range gate, the static filter, the noise false
    alarms of the cells that were not computed, and the max_points budget. Each
    point's truth is its strongest path's (purity, n_paths as measure_paths gives
    them). Draws from ``rng``, in order: fluctuation, channel noise, false alarms."""
    from .array import measure_paths

    aspec = spec.array_spec()
    amp = path_amplitudes(paths, len(sc.xyz), spec, radar_xyz, yaw, rng)
    pk = measure_paths(aspec, rng, paths.range, paths.v_d, paths.az_dep, paths.az_arr, amp)
    pk = pk[(pk["range"] >= spec.min_range_m) & (pk["range"] <= spec.max_range_m)
            & (np.abs(pk["v_d"]) >= spec.static_filter_mps)]
    j = pk["path"]
    si = paths.sc[j]
    out = np.zeros(len(pk), POINT_DTYPE)
    for name in ("range", "azimuth", "v_d", "snr_db", "purity", "n_paths"):
        out[name] = pk[name]
    out["vehicle_id"] = np.asarray(ids)[sc.owner[si]] if len(pk) else []
    out["order"], out["type"], out["facet"] = paths.order[j], paths.type[j], paths.facet[j]
    out["sx"], out["sy"], out["sz"] = sc.xyz[si].T if len(pk) else ([], [], [])
    out["qx"], out["qy"], out["qz"] = paths.q[j].T if len(pk) else ([], [], [])
    out["reflector"] = paths.reflector[j]
    out = np.concatenate([out, array_false_alarms(spec, aspec, rng)])
    return _budget_and_publish(out, spec, published_pose)


def array_false_alarms(spec: RadarSpec, aspec, rng: np.random.Generator) -> np.ndarray:
    """Noise false alarms of the range-Doppler cells measure_paths did not compute
    (POINT_DTYPE, no truth): the cells inside the range gate whose Doppler bin passes
    the static filter are CA-CFAR detections with probability pfa each (the alpha of
    array.cfar_alpha is exact for the M channels): a Poisson number of them, uniform
    over those cells, each then reported as measure_paths would report a detected
    noise-only cell (array.noise_cell_peaks: an angle peak must pass too, so
    far fewer than pfa per cell end as points - found in review, where every
    uncomputed alarm was reported and cells away from traffic false-alarmed 5x more
    than cells near it). The few cells computed about the paths are counted as
    uncomputed: at most 9 x paths x pfa extra detections (~5e-3 a frame)."""
    from .array import noise_cell_peaks

    dr, dv = aspec.range_res_m, aspec.doppler_res_mps
    nd = aspec.n_chirps
    k_lo = math.ceil(spec.min_range_m / dr)
    k_hi = math.floor(spec.max_range_m / dr)
    signed = (np.arange(nd) + nd // 2) % nd - nd // 2            # Doppler bin k <-> k dv
    moving = np.flatnonzero(np.abs(signed * dv) >= spec.static_filter_mps)
    n_cells = max(k_hi - k_lo + 1, 0) * len(moving)
    n = rng.poisson(spec.pfa * n_cells)
    if n == 0:
        return np.zeros(0, POINT_DTYPE)
    kr = rng.integers(k_lo, k_hi + 1, n)
    kd = moving[rng.integers(0, len(moving), n)]
    pk = noise_cell_peaks(aspec, rng, kr, kd)
    out = np.zeros(len(pk), POINT_DTYPE)
    for name in ("range", "azimuth", "v_d", "snr_db", "purity", "n_paths"):
        out[name] = pk[name]
    out["facet"] = -1
    for c in ("sx", "sy", "sz", "qx", "qy", "qz"):
        out[c] = np.nan
    return out[(out["range"] >= spec.min_range_m) & (out["range"] <= spec.max_range_m)
               & (np.abs(out["v_d"]) >= spec.static_filter_mps)]


def merge_cells(pts: np.ndarray, spec: RadarSpec) -> np.ndarray:
    """Points in one range-azimuth-Doppler resolution cell become one: power-weighted
    mean of the measurements, summed power, the strongest member's truth. A new
    array; ``pts`` is not changed."""
    if len(pts) < 2:
        return pts
    order = np.argsort(-pts["snr_db"], kind="stable")
    pts = pts[order]
    # one int64 key per cell: range, azimuth and Doppler bins packed in CELL_KEY_BITS each
    half = 1 << (CELL_KEY_BITS - 1)
    kr = np.floor(pts["range"] / spec.range_res_m).astype(np.int64)
    ka = np.floor(pts["azimuth"] / spec.azimuth_res_rad).astype(np.int64) + half
    kv = np.floor(pts["v_d"] / spec.doppler_res_mps).astype(np.int64) + half
    keys = (kr << (2 * CELL_KEY_BITS)) | (ka << CELL_KEY_BITS) | kv
    _, first, inv = np.unique(keys, return_index=True, return_inverse=True)
    inv = inv.ravel()
    w = 10 ** (pts["snr_db"] / 10)
    wsum = np.bincount(inv, weights=w)
    out = pts[first].copy()
    for name in ("range", "azimuth", "v_d"):
        out[name] = np.bincount(inv, weights=w * pts[name]) / wsum
    out["snr_db"] = 10 * np.log10(wsum)
    out["purity"] = w[first] / wsum
    out["n_paths"] = np.bincount(inv, weights=pts["n_paths"]).astype(np.int32)
    return out[np.argsort(first)]


def clutter(spec: RadarSpec, rng: np.random.Generator) -> np.ndarray:
    """False alarms of one frame (POINT_DTYPE, no truth): a Poisson number, uniform in
    range and azimuth over the field of view, see constants.CLUTTER_*."""
    n = rng.poisson(spec.clutter_per_frame)
    out = np.zeros(n, POINT_DTYPE)
    out["range"] = rng.uniform(spec.min_range_m, spec.max_range_m, n)
    out["azimuth"] = rng.uniform(-spec.azimuth_fov_rad / 2, spec.azimuth_fov_rad / 2, n)
    out["v_d"] = rng.choice([-1.0, 1.0], n) * rng.uniform(
        max(spec.static_filter_mps, CLUTTER_MIN_SPEED_MPS), CLUTTER_MAX_SPEED_MPS, n)
    out["snr_db"] = spec.threshold_db + rng.exponential(CLUTTER_EXCESS_DB, n)
    out["facet"] = -1
    for c in ("sx", "sy", "sz", "qx", "qy", "qz"):
        out[c] = np.nan
    out["purity"] = 1.0
    return out


def _db(x):
    return 10 * np.log10(np.maximum(x, POWER_FLOOR))


def _mean_angle(a, b):
    return np.arctan2(np.sin(a) + np.sin(b), np.cos(a) + np.cos(b))


def _vehicle_ids(vehicles: np.ndarray) -> np.ndarray:
    """(V,) the vehicles' ids, or their row numbers as strings when they carry none."""
    if "id" in (vehicles.dtype.names or ()):
        return vehicles["id"]
    return np.arange(len(vehicles)).astype(str)


def _validate(vehicles: np.ndarray) -> None:
    names = vehicles.dtype.names or ()
    for name in _REQUIRED:
        if name not in names:
            raise ValueError(f"vehicles: missing field {name!r}; need {', '.join(_REQUIRED)}")
        col = vehicles[name]
        if len(col) and not np.isfinite(col).all():
            bad = int(np.flatnonzero(~np.isfinite(col))[0])
            raise ValueError(f"vehicles[{bad}].{name} is not finite ({col[bad]!r})")
    if "vclass" not in names:
        raise ValueError("vehicles: missing field 'vclass'")
    for name in ("length", "width", "height"):
        if len(vehicles) and (vehicles[name] <= 0).any():
            raise ValueError(f"vehicles.{name} must be > 0")
