"""The radar: one frame of points from the vehicles on the road.

    frame(vehicles, t) -> RadarFrame(points, vehicle_ids, visible_fraction, occluded)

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
from dataclasses import dataclass

import numpy as np

from sumo_networks import geometry
from sumo_networks.spec import TunnelSpec

from .paths import mirror_vectors, specular_points
from .scene import OCCLUDED_BELOW, aspect_gain, scattering_centres, segments_blocked
from .spec import RadarPose, RadarSpec
from .surface import Facets, build_facets

#: One row per reported point. x, y tunnel frame (m); v_d radial speed (m/s, negative
#: approaching); snr_db; range (m), azimuth (rad, CCW from boresight) as measured;
#: truth: vehicle_id ("" for clutter), order (0 clutter), type, facet (-1 none),
#: sx, sy, sz scattering centre and qx, qy, qz specular point (NaN when none).
POINT_DTYPE = np.dtype([
    ("x", "f8"), ("y", "f8"), ("v_d", "f8"), ("snr_db", "f8"),
    ("range", "f8"), ("azimuth", "f8"),
    ("vehicle_id", "U32"), ("order", "i1"), ("type", "i1"), ("facet", "i4"),
    ("sx", "f8"), ("sy", "f8"), ("sz", "f8"), ("qx", "f8"), ("qy", "f8"), ("qz", "f8"),
])

_REQUIRED = ("x", "y", "heading", "speed", "length", "width", "height")
_LEG_SAMPLES = np.linspace(0.05, 0.95, 10)
_C4PI_DB = 10 * math.log10(4 * math.pi)


@dataclass(frozen=True)
class RadarFrame:
    """One frame: the points and, per input vehicle, its visibility."""

    t: float
    points: np.ndarray            # POINT_DTYPE
    vehicle_ids: np.ndarray       # (V,) str, the input order
    visible_fraction: np.ndarray  # (V,) share of its scattering centres in direct view
    occluded: np.ndarray          # (V,) bool, visible_fraction < OCCLUDED_BELOW


class Radar:
    """A radar of ``spec`` at ``pose`` in tunnel ``tunnel``; ``seed`` fixes its noise.

    frame() is a pure function of (vehicles, t, seed): the random stream of frame k
    = round(t * frame_rate) is numpy's PCG64 seeded with (seed, k).
    """

    def __init__(self, tunnel: TunnelSpec, spec: RadarSpec, pose: RadarPose, seed: int = 0,
                 facets: Facets | None = None, max_error_m: float = 0.25,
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
        if abs(look) < math.cos(math.radians(60)):
            raise ValueError(
                f"radar yaw={pose.yaw:.3f} rad faces away from the road (road heading "
                f"{float(road_h):.3f} rad); allowed: within 60 deg of the road, either way")
        self.direction = 1.0 if look > 0 else -1.0   # +1 looks along +s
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
        sagitta, ~3 cm, of the road frame's n) and tested against the circle.
        """
        if not self._curved or len(a) == 0:
            return np.zeros(len(a), bool)
        fac = self.facets
        f = _LEG_SAMPLES[None, :]
        px = a[:, 0, None] + f * (b[:, 0] - a[:, 0])[:, None]
        py = a[:, 1, None] + f * (b[:, 1] - a[:, 1])[:, None]
        pz = a[:, 2, None] + f * (b[:, 2] - a[:, 2])[:, None]
        j = np.clip(np.searchsorted(fac.seg_origin[:, 0], px, side="right") - 1, 0,
                    len(fac.seg_origin) - 1)
        o, m = fac.seg_origin[j], fac.seg_left[j]
        n = (px - o[..., 0]) * m[..., 0] + (py - o[..., 1]) * m[..., 1]
        r2 = n * n + (pz - self.tunnel.center_height_m) ** 2
        return (r2 > (self.tunnel.radius_m + 0.05) ** 2).any(axis=1)

    def _blocked(self, a, b, vehicles):
        return segments_blocked(a, b, vehicles) | self._tunnel_blocked(a, b)

    # -- the frame -----------------------------------------------------------------

    def frame(self, vehicles: np.ndarray, t: float) -> RadarFrame:
        """Points of one frame at time t (s) from ``vehicles`` (box centres, see
        sumo_networks.simulation.VEHICLE_STATE_DTYPE); deterministic per (seed, t)."""
        _validate(vehicles)
        spec = self.spec
        R = self.xyz
        P, owner, rcs, vel, face = scattering_centres(vehicles, R)
        V = len(vehicles)
        ids = vehicles["id"] if "id" in (vehicles.dtype.names or ()) else np.arange(V).astype(str)
        if len(P) == 0:
            return RadarFrame(t, np.zeros(0, POINT_DTYPE), np.asarray(ids), np.zeros(V),
                              np.zeros(V, bool))
        Rb = np.broadcast_to(R, P.shape)
        multipath = 2 in spec.orders or 3 in spec.orders
        if multipath:
            s_p, _ = geometry.tunnel_to_road(self.tunnel, P[:, 0], P[:, 1])
            rough = spec.roughness_lobe_rad > 0
            ip, f, img, q, steps = self._specular(R, P, self.facets, s_p, self.station,
                                                  lobe=rough)
            K = len(ip)
            # every leg of the frame in one occlusion test: R-P, R-Q, Q-P
            a = np.concatenate([Rb, np.broadcast_to(R, q.shape), q])
            b = np.concatenate([P, q, P[ip]])
            blocked = self._blocked(a, b, vehicles)
            direct_blocked = blocked[:len(P)]
            clear = ~blocked[len(P):len(P) + K] & ~blocked[len(P) + K:]
        else:
            direct_blocked = self._blocked(Rb, P, vehicles)
        # visible_fraction: share of the radar-facing projected area (each centre
        # weighted by cos psi towards the radar) with a clear direct line of sight
        proj = np.sqrt(aspect_gain(face, P, Rb, Rb))
        total = np.bincount(owner, weights=proj, minlength=V)
        seen = np.bincount(owner, weights=proj * ~direct_blocked, minlength=V)
        visible = np.where(total > 0, seen / np.where(total > 0, total, 1.0), 0.0)

        rp = np.linalg.norm(P - R, axis=1)
        u = (P - R) / rp[:, None]
        vd_direct = np.einsum("ij,ij->i", u, vel)
        sig_db = 10 * np.log10(rcs / spec.rcs_ref_m2)
        ref = spec.range_ref_m
        cols: dict[str, list] = {k: [] for k in (
            "range", "az", "vd", "snr", "sc", "order", "type", "facet", "q")}

        def add(sc, rng_, az, vd, snr, order, typ, facet, q):
            cols["sc"].append(sc); cols["range"].append(rng_); cols["az"].append(az)
            cols["vd"].append(vd); cols["snr"].append(snr)
            cols["order"].append(np.full(len(sc), order, np.int8))
            cols["type"].append(np.full(len(sc), typ, np.int8))
            cols["facet"].append(facet); cols["q"].append(q)

        az_direct = self._azimuth(P)
        if 1 in spec.orders:
            ok = ~direct_blocked
            sc = np.flatnonzero(ok)
            add(sc, rp[sc], az_direct[sc], vd_direct[sc],
                spec.snr_ref_db + sig_db[sc] + _db(proj[sc] ** 2)
                - 40 * np.log10(rp[sc] / ref), 1, 0,
                np.full(len(sc), -1), np.full((len(sc), 3), np.nan))
        if multipath:
            fac = self.facets
            ri = np.linalg.norm(img - R, axis=1)
            ui = (img - R) / ri[:, None]
            vel_i = mirror_vectors(vel[ip], fac.normal[f])
            vd_img = np.einsum("ij,ij->i", ui, vel_i)
            az_img = self._azimuth(img)
            g_q = _db(aspect_gain(face[ip], P[ip], q, q))        # both legs via Q
            g_rq = _db(aspect_gain(face[ip], P[ip], np.broadcast_to(R, q.shape), q))
            loss = fac.loss_db[f]
            if rough:  # off-specular members of a branch: the rough wall's lobe
                dev = steps * (self.tunnel.arc_span_rad / fac.n_sectors)
                lobe_db = spec.roughness_loss_db + 10 * math.log10(math.e) * 0.5 * (
                    dev / spec.roughness_lobe_rad) ** 2
                loss = loss + np.where(steps > 0, lobe_db, 0.0)
            a_len = np.linalg.norm(q - R, axis=1)
            b_len = np.linalg.norm(P[ip] - q, axis=1)
            if spec.wall_model == "relay":
                lam = spec.wavelength_m
                fresnel = math.pi * lam * a_len * b_len / (a_len + b_len)
                relay_db = 10 * np.log10(fresnel) - loss - _C4PI_DB
            if 3 in spec.orders:
                k = np.flatnonzero(clear)
                if spec.wall_model == "specular":
                    snr = (spec.snr_ref_db + sig_db[ip[k]] + g_q[k]
                           - 40 * np.log10(ri[k] / ref) - 2 * loss[k])
                else:
                    snr = (spec.snr_ref_db + sig_db[ip[k]] + g_q[k] + 2 * relay_db[k]
                           - 20 * np.log10(a_len[k] ** 2 * b_len[k] ** 2 / ref**4))
                add(ip[k], ri[k], az_img[k], vd_img[k], snr, 3, 2, f[k], q[k])
            if 2 in spec.orders:
                k = np.flatnonzero(clear & ~direct_blocked[ip])
                rng2 = 0.5 * (rp[ip[k]] + ri[k])
                vd2 = 0.5 * (vd_direct[ip[k]] + vd_img[k])
                if spec.wall_model == "specular":
                    snr = (spec.snr_ref_db + sig_db[ip[k]] + g_rq[k]
                           - 20 * np.log10(rp[ip[k]] / ref)
                           - 20 * np.log10(ri[k] / ref) - loss[k])
                else:
                    snr = (spec.snr_ref_db + sig_db[ip[k]] + g_rq[k] + relay_db[k]
                           - 10 * np.log10(rp[ip[k]] ** 2 * a_len[k] ** 2 * b_len[k] ** 2
                                           / ref**4))
                az_p, az_i = az_direct[ip[k]], az_img[k]
                if spec.azimuth_mode == "arrival":
                    az1, az2 = az_p, az_i      # type 1 arrives from P, type 2 from Q
                else:
                    mid = _mean_angle(az_p, az_i)
                    az1 = az2 = mid
                add(ip[k], rng2, az1, vd2, snr, 2, 1, f[k], q[k])
                add(ip[k], rng2, az2, vd2, snr, 2, 2, f[k], q[k])
        paths = {k: np.concatenate(v) for k, v in cols.items()}
        pts = self._measure(paths, P, owner, ids, t)
        return RadarFrame(t, pts, np.asarray(ids), visible, visible < OCCLUDED_BELOW)

    # -- measurement ----------------------------------------------------------------

    def _measure(self, p: dict, P, owner, ids, t: float) -> np.ndarray:
        spec = self.spec
        k_frame = int(round(t * spec.frame_rate_hz))
        rng = np.random.default_rng([self.seed, max(k_frame, 0)])
        r, az, vd, snr = p["range"], p["az"], p["vd"], p["snr"]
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
        sc = p["sc"][idx]
        out = np.zeros(len(idx), POINT_DTYPE)
        out["range"], out["azimuth"], out["v_d"], out["snr_db"] = r, az, vd, obs
        out["vehicle_id"] = np.asarray(ids)[owner[sc]] if len(idx) else []
        out["order"], out["type"], out["facet"] = p["order"][idx], p["type"][idx], p["facet"][idx]
        out["sx"], out["sy"], out["sz"] = P[sc].T if len(idx) else ([], [], [])
        q = p["q"][idx]
        out["qx"], out["qy"], out["qz"] = q.T if len(idx) else ([], [], [])
        if not spec.ideal:
            out = self._merge(out)
            out = np.concatenate([out, self._clutter(rng)])
        if len(out) > spec.max_points:
            out = out[np.argsort(-out["snr_db"], kind="stable")[:spec.max_points]]
        # a 2D radar reports horizontal distance r along az (it cannot know elevation)
        cal = self.published_pose
        heading = cal.yaw + out["azimuth"]
        out["x"] = cal.x + out["range"] * np.cos(heading)
        out["y"] = cal.y + out["range"] * np.sin(heading)
        return out

    def _merge(self, pts: np.ndarray) -> np.ndarray:
        """Points in one range-azimuth-Doppler resolution cell become one: power-weighted
        mean of the measurements, summed power, the strongest member's truth."""
        if len(pts) < 2:
            return pts
        spec = self.spec
        order = np.argsort(-pts["snr_db"], kind="stable")
        pts = pts[order]
        # one int64 key per cell: range, azimuth and Doppler bins packed in 21 bits each
        kr = np.floor(pts["range"] / spec.range_res_m).astype(np.int64)
        ka = np.floor(pts["azimuth"] / spec.azimuth_res_rad).astype(np.int64) + (1 << 20)
        kv = np.floor(pts["v_d"] / spec.doppler_res_mps).astype(np.int64) + (1 << 20)
        keys = (kr << 42) | (ka << 21) | kv
        _, first, inv = np.unique(keys, return_index=True, return_inverse=True)
        inv = inv.ravel()
        w = 10 ** (pts["snr_db"] / 10)
        wsum = np.bincount(inv, weights=w)
        out = pts[first].copy()
        for name in ("range", "azimuth", "v_d"):
            out[name] = np.bincount(inv, weights=w * pts[name]) / wsum
        out["snr_db"] = 10 * np.log10(wsum)
        return out[np.argsort(first)]

    def _clutter(self, rng: np.random.Generator) -> np.ndarray:
        spec = self.spec
        n = rng.poisson(spec.clutter_per_frame)
        out = np.zeros(n, POINT_DTYPE)
        out["range"] = rng.uniform(spec.min_range_m, spec.max_range_m, n)
        out["azimuth"] = rng.uniform(-spec.azimuth_fov_rad / 2, spec.azimuth_fov_rad / 2, n)
        out["v_d"] = rng.choice([-1.0, 1.0], n) * rng.uniform(max(spec.static_filter_mps, 0.1),
                                                              20.0, n)
        out["snr_db"] = spec.threshold_db + rng.exponential(2.0, n)
        out["facet"] = -1
        for c in ("sx", "sy", "sz", "qx", "qy", "qz"):
            out[c] = np.nan
        return out


def _db(x):
    return 10 * np.log10(np.maximum(x, 1e-30))


def _mean_angle(a, b):
    return np.arctan2(np.sin(a) + np.sin(b), np.cos(a) + np.cos(b))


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
