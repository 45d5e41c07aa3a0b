"""Vehicles as boxes with scattering centres, and vectorized segment-box occlusion.

Box frame of a vehicle: u along its heading, v to its left, z up from the road;
the box spans |u| <= L/2, |v| <= W/2, 0 <= z <= H around its centre.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from .constants import OCCLUDED_BELOW as OCCLUDED_BELOW  # re-exported: radar_model.OCCLUDED_BELOW
from .constants import PARALLEL_GUARD, SEGMENT_END_EPS, SURFACE_OFFSET_M

#: Total RCS per class, m^2 (77 GHz, rear/front aspect; cars ~10 dBsm, trucks 20+ dBsm:
#: Kamel et al. 2017 / Mosaic Table 3 ranges), split evenly over the class's centres.
CLASS_RCS_M2 = {"car": 10.0, "suv": 15.0, "flatbed": 60.0, "box_truck": 100.0,
                "tractor_trailer": 150.0}
DEFAULT_RCS_M2 = 10.0

# Template rows: (u_frac, v_frac, z_frac, z_abs, face) with u_frac measured towards the
# radar-facing end (+0.5 = that end) and v_frac towards the radar-facing side.
# face: 0 end face, 1 side face. z = z_frac * H + z_abs.
_END = [(0.5, v, 0.0, 0.3, 0) for v in (-0.35, 0.0, 0.35)] \
    + [(0.5, v, 0.6, 0.0, 0) for v in (-0.35, 0.0, 0.35)] \
    + [(0.5, v, 1.0, 0.0, 0) for v in (-0.3, 0.3)]            # roof edge of the end
_WHEELS = [(u, 0.5, 0.0, 0.35, 1) for u in (0.33, -0.33)]      # wheel houses


def class_template(length_m: float, height_m: float) -> np.ndarray:
    """(K, 5) scattering-centre template of a box of this length and height: end face
    at three heights (a fourth for tall vehicles), roof edge, wheel houses and one
    side centre every ~3 m. So a car gets 12 centres, a 12 m truck 17."""
    rows = list(_END) + list(_WHEELS)
    if height_m > 2.5:
        rows += [(0.5, v, 0.9, 0.0, 0) for v in (-0.35, 0.0, 0.35)]
    n_side = max(2, int(round(length_m / 3.0)))
    rows += [(u, 0.5, 0.5, 0.0, 1) for u in np.linspace(-0.4, 0.4, n_side)]
    return np.array(rows, dtype=float)


@lru_cache(maxsize=64)
def _template(length_m: float, height_m: float) -> np.ndarray:
    tpl = class_template(length_m, height_m)
    tpl.setflags(write=False)
    return tpl


def scattering_centres(vehicles: np.ndarray, radar_xyz: np.ndarray, templates: str = "grid"):
    """Scattering centres on the radar-facing faces of each vehicle box.

    Args:
        vehicles: structured array with x, y (box centre, tunnel frame, m), heading
            (rad CCW from +x), speed (m/s), length, width, height (m), vclass.
        radar_xyz: (3,) radar position, tunnel frame, m.
        templates: RadarSpec.vehicle_templates, the template set (radar_model.vehicles):
            "grid" the regular grid (class_template; a class without a template also
            gets it), "per_face" or a folder.

    Returns:
        xyz (P, 3) positions, m; owner (P,) vehicle row; rcs (P,) m^2 (at normal
        incidence); vel (P, 3) velocity, m/s (the vehicle's; yaw rate neglected);
        normal (P, 3) outward unit normal of the face the centre sits on.

    A centre's RCS falls with the angle psi between a ray and its face normal as
    cos^2(psi) per pair of legs (:func:`aspect_gain`): a flank seen at grazing
    incidence returns almost nothing, as a flat panel does. With templates, the
    radar-facing end face's centres (front or rear) and the radar-facing side's, each
    with its RCS total_rcs(face) x share.
    """
    V = len(vehicles)
    if V == 0:
        return (np.zeros((0, 3)), np.zeros(0, int), np.zeros(0), np.zeros((0, 3)),
                np.zeros((0, 3)))
    h = vehicles["heading"]
    cu, su = np.cos(h), np.sin(h)
    dx = radar_xyz[0] - vehicles["x"]
    dy = radar_xyz[1] - vehicles["y"]
    e = np.where(dx * cu + dy * su >= 0, 1.0, -1.0)      # radar-facing end: +1 front
    sd = np.where(-dx * su + dy * cu >= 0, 1.0, -1.0)    # radar-facing side: +1 left
    length, width, height = vehicles["length"], vehicles["width"], vehicles["height"]
    classes = [str(k) for k in vehicles["vclass"]]
    tpls = [_rows(templates, k, float(a), float(b), bool(ee > 0))
            for k, a, b, ee in zip(classes, length, height, e)]
    counts = np.array([len(x) for x in tpls])
    tpl = np.concatenate(tpls)
    owner = np.repeat(np.arange(V), counts)
    E, S, L, W, H = e[owner], sd[owner], length[owner], width[owner], height[owner]
    end = tpl[:, 4] == 0
    roof = tpl[:, 2] == 1.0
    # end rows: u towards the radar-facing end; side rows (templates): u towards the front
    u_sign = np.where(end | (tpl[:, 6] == 0), E, 1.0)
    u = tpl[:, 0] * L * u_sign + np.where(end, SURFACE_OFFSET_M * E, 0.0)
    v_sign = np.where(end & (tpl[:, 6] == 1), 1.0, S)
    v = tpl[:, 1] * W * v_sign + np.where(end, 0.0, SURFACE_OFFSET_M * S)
    z = np.minimum(tpl[:, 2] * H + tpl[:, 3], H) + np.where(roof, SURFACE_OFFSET_M, 0.0)
    c, s = cu[owner], su[owner]
    xyz = np.stack([vehicles["x"][owner] + u * c - v * s,
                    vehicles["y"][owner] + u * s + v * c, z], axis=1)
    # outward normal of the face each centre sits on (grid roof edges: end + up)
    nu = np.where(end, E, 0.0)
    nv = np.where(end, 0.0, S)
    nz = np.where(roof, 1.0, 0.0)
    normal = np.stack([nu * c - nv * s, nu * s + nv * c, nz], axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    # grid rows: the class's total split evenly (rcs column NaN); template rows: their own
    total = np.array([CLASS_RCS_M2.get(k, DEFAULT_RCS_M2) for k in classes])
    rcs = np.where(np.isnan(tpl[:, 5]), (total / counts)[owner], tpl[:, 5])
    speed = vehicles["speed"][owner]
    vel = np.stack([speed * c, speed * s, np.zeros(len(owner))], axis=1)
    return xyz, owner, rcs, vel, normal


# Row layout of _rows: (u_frac, v_frac, z_frac, z_abs, face 0 end / 1 side, rcs m^2 or NaN
# for the grid's even split, 1 for a template row / 0 a grid row).
@lru_cache(maxsize=256)
def _rows(templates: str, vclass: str, length_m: float, height_m: float,
          front: bool) -> np.ndarray:
    t = _class_template(templates, vclass)
    if t is None:
        g = _template(length_m, height_m)
        out = np.column_stack([g, np.full(len(g), np.nan), np.zeros(len(g))])
    else:
        endc, side = t.centres["front" if front else "rear"], t.centres["side"]
        c = np.concatenate([endc, side])
        n_end = len(endc)
        out = np.column_stack([c[:, 0], c[:, 1], np.zeros(len(c)), c[:, 2],
                               (np.arange(len(c)) >= n_end).astype(float), c[:, 3],
                               np.ones(len(c))])
    out.setflags(write=False)
    return out


def occluder_boxes(vehicles: np.ndarray, templates: str = "grid") -> np.ndarray:
    """The boxes that occlude: one envelope box per vehicle, or its template's parts
    ([[box]]: a flatbed's cab and load bed). Structured array x, y (part centre,
    tunnel frame, m), heading, length, width, height (m), owner (vehicle row)."""
    out_dt = np.dtype([("x", "f8"), ("y", "f8"), ("heading", "f8"), ("length", "f8"),
                       ("width", "f8"), ("height", "f8"), ("owner", "i8")])
    V = len(vehicles)
    parts = [_parts(templates, str(k)) for k in vehicles["vclass"]] if V else []
    counts = np.array([len(p) for p in parts], dtype=int)
    owner = np.repeat(np.arange(V), counts)
    out = np.zeros(len(owner), out_dt)
    if not len(owner):
        return out
    pr = np.concatenate(parts)                  # (B, 3): u_from, u_to, top (NaN: full)
    L = vehicles["length"][owner]
    hd = vehicles["heading"][owner]
    mid = 0.5 * (pr[:, 0] + pr[:, 1]) * L
    out["x"] = vehicles["x"][owner] + mid * np.cos(hd)
    out["y"] = vehicles["y"][owner] + mid * np.sin(hd)
    out["heading"] = hd
    out["length"] = (pr[:, 1] - pr[:, 0]) * L
    out["width"] = vehicles["width"][owner]
    out["height"] = np.fmin(pr[:, 2], vehicles["height"][owner])
    out["owner"] = owner
    return out


_FULL = np.array([[-0.5, 0.5, np.nan]])


def _parts(templates: str, vclass: str) -> np.ndarray:
    t = _class_template(templates, vclass)
    return _FULL if t is None else t.boxes


def _class_template(templates: str, vclass: str):
    """The Template of ``vclass`` in set ``templates``, None for the grid (or a class
    the set has none for)."""
    if templates == "grid":
        return None
    from .vehicles import template_set
    return template_set(templates).get(vclass)


def aspect_gain(normal: np.ndarray, p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Aspect factor of centres at ``p`` with face ``normal`` for a path arriving from
    ``a`` and leaving towards ``b`` (all (K, 3)): cos(psi_a) cos(psi_b), clipped at 0
    (cos^2 psi when monostatic). Dimensionless power factor."""
    da = a - p
    db = b - p
    ca = np.einsum("ij,ij->i", normal, da) / np.linalg.norm(da, axis=1)
    cb = np.einsum("ij,ij->i", normal, db) / np.linalg.norm(db, axis=1)
    return np.clip(ca, 0.0, None) * np.clip(cb, 0.0, None)


def segments_blocked(a: np.ndarray, b: np.ndarray, vehicles: np.ndarray,
                     eps: float = SEGMENT_END_EPS, skip: np.ndarray | None = None
                     ) -> np.ndarray:
    """Which segments a->b pass through any vehicle box (slab test, vectorized).

    Args:
        a, b: (S, 3) segment end points, tunnel frame, m.
        vehicles: structured array (x, y, heading, length, width, height).
        eps: parametric tolerance at both ends (end points on a surface do not count).
        skip: (S,) or (S, k) per segment the vehicle rows whose boxes it may cross
            (the vehicles its end points sit on: a template's centre may lie inside its
            envelope), -1 none; the boxes' rows are ``vehicles["owner"]`` if it has that field, else
            their own rows.

    Returns:
        (S,) bool, True where some box is crossed strictly between the ends.
    """
    S = len(a)
    if S == 0 or len(vehicles) == 0:
        return np.zeros(S, bool)
    if not USE_KERNELS:
        return _segments_blocked_numpy(a, b, vehicles, eps, skip)
    from ._scene_kernels import slab_any

    h = vehicles["heading"]
    names = vehicles.dtype.names or ()
    own = (vehicles["owner"] if "owner" in names else np.arange(len(vehicles))).astype(np.int64)
    sk = (np.full((S, 1), -2, np.int64) if skip is None
          else np.ascontiguousarray(np.asarray(skip).reshape(S, -1), dtype=np.int64))
    f8 = lambda x: np.ascontiguousarray(x, dtype=float)   # noqa: E731
    return slab_any(f8(a), f8(b), f8(vehicles["x"]), f8(vehicles["y"]),
                    f8(vehicles["height"] / 2), f8(np.cos(h)), f8(np.sin(h)),
                    f8(vehicles["length"] / 2), f8(vehicles["width"] / 2),
                    f8(vehicles["height"] / 2), own, sk, float(eps), PARALLEL_GUARD)


#: False: segments_blocked runs the numpy reference below (the tests compare them).
USE_KERNELS = True


def _segments_blocked_numpy(a, b, vehicles, eps=SEGMENT_END_EPS, skip=None) -> np.ndarray:
    """segments_blocked in numpy: dense over segments x boxes (the reference)."""
    S = len(a)
    if S == 0 or len(vehicles) == 0:
        return np.zeros(S, bool)
    h = vehicles["heading"]
    cu, su = np.cos(h), np.sin(h)
    half = np.stack([vehicles["length"] / 2, vehicles["width"] / 2,
                     vehicles["height"] / 2], axis=1)               # (B, 3)
    centre = np.stack([vehicles["x"], vehicles["y"], vehicles["height"] / 2], axis=1)
    d = a[:, None, :] - centre[None, :, :]                         # (S, B, 3)
    r = b - a                                                      # (S, 3)
    # rotate into each box frame
    pu = d[..., 0] * cu + d[..., 1] * su
    pv = -d[..., 0] * su + d[..., 1] * cu
    pz = d[..., 2]
    ru = r[:, None, 0] * cu + r[:, None, 1] * su
    rv = -r[:, None, 0] * su + r[:, None, 1] * cu
    rz = np.broadcast_to(r[:, None, 2], ru.shape)
    tmin = np.full(pu.shape, -np.inf)
    tmax = np.full(pu.shape, np.inf)
    for p, q, hk in ((pu, ru, half[:, 0]), (pv, rv, half[:, 1]), (pz, rz, half[:, 2])):
        q = np.where(np.abs(q) < PARALLEL_GUARD, PARALLEL_GUARD, q)
        t1 = (-hk - p) / q
        t2 = (hk - p) / q
        tmin = np.maximum(tmin, np.minimum(t1, t2))
        tmax = np.minimum(tmax, np.maximum(t1, t2))
    hit = (tmin < tmax) & (tmax > eps) & (tmin < 1 - eps)
    if skip is not None:
        names = vehicles.dtype.names or ()
        own = vehicles["owner"] if "owner" in names else np.arange(len(vehicles))
        sk = np.asarray(skip).reshape(S, -1)
        for c in range(sk.shape[1]):
            hit &= own[None, :] != sk[:, c, None]
    return hit.any(axis=1)
