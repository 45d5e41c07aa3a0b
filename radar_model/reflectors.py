"""Reflectors besides the tunnel: vehicles' flat sides as moving planar mirrors, and
tunnel fixtures as relay scatterers.

1. Vehicle mirrors (issue 14 item 3). A vehicle whose template has a ``[mirror]``
   (radar_model/vehicles.py: box bodies) turns its radar-facing side into a vertical
   plane, normal n (horizontal, outward), through the side face. For a scattering
   centre P of another vehicle on the same side of it as the radar, the image method
   of a plane (radar_model/paths.py):

       P' = P - 2 ((P - X0) . n) n,     Q = R + t (P' - R),  t = (X0 - R) . n / ((P' - R) . n)

   X0 a point of the plane. The path counts where Q lies on the panel (its u and z
   bounds) and the legs R-Q and Q-P are clear of every other vehicle. The mirror moves
   with velocity w: the image moves with v' = v - 2 ((v - w) . n) n (the derivative of
   P'), so its Doppler is u_RP' . v'. The paths are the walls' (order 3 type 2 and
   order 2 types 1 and 2: radar.order3_paths / order2_paths), with the reflection
   loss of the panel's material (radar_model.walls: Fresnel, roughness; flat, so no
   focusing) whatever RadarSpec.wall_reflection says: a metal panel has no
   "constant" of the tunnel's lining.

   Not modelled (both reflectors): a vehicle has centres only on the faces that face
   the radar (radar_model/scene.py), so a mirror or fixture that lights its other side
   finds none there, and such ghosts are undercounted (review rev14b).

2. Fixtures (jet fans, luminaires: sumo_networks.spec.Fixture) as Mosaic's quasi-
   omnidirectional relay reflectors (Mosaic Section 2.4, Eq. 1): a point F that
   re-radiates what reaches it with a bistatic RCS sigma_F over every direction the
   paths use. Order 2 (R -> F -> P -> R and its reverse) and order 3 (R -> F -> P ->
   F -> R), with a = |R - F|, b = |F - P|, r = |R - P|:

       SNR_2 = SNR_ref + sigma_P + g + 10 log(sigma_F / 4 pi) - 10 log(r^2 a^2 b^2 / R_ref^4)
       SNR_3 = SNR_ref + sigma_P + g + 20 log(sigma_F / 4 pi) - 10 log(a^4 b^4 / R_ref^4)

   (sigma in dB re 1 m^2, g the centre's aspect gains), the relay wall's equations
   (radar.order2_paths / order3_paths "relay") with sigma_F for the wall's Fresnel-
   zone area. Range (r + a + b) / 2 and a + b, Doppler 0.5 (u_FP + u_RP) . v_P and
   u_FP . v_P (F is still); order 2 type 1 arrives from P, type 2 from F.
"""

from __future__ import annotations


import numpy as np

from .constants import C4PI_DB, SURFACE_OFFSET_M
from .scene import aspect_gain, segments_blocked
from .walls import bounce_losses_db

#: A fixture pair is kept only where its mean SNR reaches this far below the floor (the
#: points mode's threshold, the array mode's path floor): the occlusion test is spent
#: only on the rest. A tolerance, not a bound: a Swerling I draw exceeds its mean by 10
#: dB with probability e^-10 = 4.5e-5, but the array mode's road lobing can add up to
#: (1 + |Gamma|)^4, +7.7 dB at 100 m (review rev14b: in a 40-vehicle frame with
#: luminaires, of 10,438 culled paths none would have reached the -20 dB path floor
#: without a draw; 10 came within 5 dB of it).
FIXTURE_MARGIN_DB = 10.0


def mirror_bounces(sc, vehicles: np.ndarray, boxes: np.ndarray, templates: str,
                   radar_xyz: np.ndarray, spec, azimuth, ids: np.ndarray):
    """The (scatterer, vehicle side) pairs with a specular point on a mirror panel, as
    radar.Bounces (facet -1; ``reflector`` "vehicle:<id>"), or None when no vehicle
    has a mirror. ``boxes`` the occluders (scene.occluder_boxes), ``azimuth`` the
    radar's azimuth function of tunnel points, ``ids`` the vehicles' ids."""
    from .radar import Bounces, _db
    from .scene import _class_template

    if templates == "grid" or not len(vehicles) or not len(sc.xyz):
        return None
    rows, mir = [], []
    for i, k in enumerate(vehicles["vclass"]):
        t = _class_template(templates, str(k))
        if t is not None and t.mirror is not None:
            rows.append(i)
            mir.append(t.mirror)
    if not rows:
        return None
    R = np.asarray(radar_xyz, float)
    m = np.array(rows)
    veh = vehicles[m]
    h = veh["heading"]
    cu, su = np.cos(h), np.sin(h)
    axis = np.stack([cu, su, np.zeros(len(m))], axis=1)           # along the vehicle
    left = np.stack([-su, cu, np.zeros(len(m))], axis=1)
    side = np.where((R[0] - veh["x"]) * -su + (R[1] - veh["y"]) * cu >= 0, 1.0, -1.0)
    n = left * side[:, None]                                      # outward, radar side
    x0 = np.stack([veh["x"], veh["y"], np.zeros(len(m))], axis=1) + n * (veh["width"] / 2)[:, None]
    P = sc.xyz
    hp = np.einsum("pk,mk->pm", P, n) - np.einsum("mk,mk->m", x0, n)[None, :]   # (P, M)
    hr = np.einsum("mk,mk->m", R[None, :] - x0, n)                    # (M,)
    ok = (hp > 0) & (hr[None, :] > 0) & (sc.owner[:, None] != m[None, :])
    ip, jm = np.nonzero(ok)
    if not len(ip):
        return None
    nn = n[jm]
    img = P[ip] - 2 * hp[ip, jm][:, None] * nn
    t = hr[jm] / (hr[jm] + hp[ip, jm])          # (X0 - R) . n / ((P' - R) . n), exactly
    q = R + t[:, None] * (img - R)
    # on the panel: along the vehicle and in height
    uq = np.einsum("kj,kj->k", q - np.stack([veh["x"], veh["y"], np.zeros(len(m))], 1)[jm],
                   axis[jm])
    L = veh["length"][jm]
    panel = np.array([(x.u_from, x.u_to, x.z_from_m, x.z_to_m) for x in mir])[jm]
    lo, hi, z0 = panel[:, 0] * L, panel[:, 1] * L, panel[:, 2]
    z1 = np.minimum(panel[:, 3], veh["height"][jm])
    on = (uq >= lo) & (uq <= hi) & (q[:, 2] >= z0) & (q[:, 2] <= z1)
    ip, jm, img, q, nn = ip[on], jm[on], img[on], q[on], nn[on]
    if not len(ip):
        return None
    qo = q + SURFACE_OFFSET_M * nn                  # just off the panel, for the legs
    K = len(ip)
    mrow = m[jm]
    # R-Q may cross only the mirror vehicle (it ends on it); Q-P the mirror's and P's own
    blocked = segments_blocked(np.concatenate([np.broadcast_to(R, qo.shape), qo]),
                               np.concatenate([qo, P[ip]]), boxes,
                               skip=np.stack([np.concatenate([mrow, mrow]),
                                              np.concatenate([mrow, sc.owner[ip]])], axis=1))
    clear = ~blocked[:K] & ~blocked[K:]
    w = np.stack([veh["speed"] * cu, veh["speed"] * su, np.zeros(len(m))], axis=1)[jm]
    v = sc.vel[ip]
    v_img = v - 2 * np.einsum("kj,kj->k", v - w, nn)[:, None] * nn
    ri = np.linalg.norm(img - R, axis=1)
    ui = (img - R) / ri[:, None]
    k = q - R
    s1 = np.linalg.norm(k, axis=1)
    k = k / s1[:, None]
    s2 = np.linalg.norm(P[ip] - q, axis=1)
    loss = np.zeros(K)
    loss_rt = np.zeros(K)
    mats = np.array([x.material for x in mir])[jm]
    for name in np.unique(mats):
        sel = mats == name
        loss[sel], loss_rt[sel] = bounce_losses_db(
            k[sel], nn[sel], axis[jm][sel], s1[sel], s2[sel], str(name), spec.carrier_hz,
            spec.polarization, None)
    face = sc.face[ip]
    Rb = np.broadcast_to(R, q.shape)
    return Bounces(
        ip=ip, facet=np.full(K, -1), q=q, clear=clear, range=ri,
        v_d=np.einsum("ij,ij->i", ui, v_img), azimuth=azimuth(img),
        gain_q_db=_db(aspect_gain(face, P[ip], q, q)),
        gain_rq_db=_db(aspect_gain(face, P[ip], Rb, q)),
        loss_db=loss, a_len=s1, b_len=s2, loss_rt_db=loss_rt,
        reflector=np.char.add("vehicle:", np.asarray(ids)[mrow].astype(str)))



def fixture_paths(sc, fixtures: np.ndarray, rcs_dbsm: np.ndarray, radar_xyz: np.ndarray,
                  spec, boxes: np.ndarray, tunnel_blocked, azimuth, floor_db: float,
                  index: np.ndarray | None = None):
    """Paths via the tunnel's fixtures as quasi-omni relays (module docstring 2): a list
    of radar.Paths (order 3 type 2, order 2 types 1 and 2), ``reflector``
    "fixture:<k>". ``fixtures`` (F, 3) tunnel frame, m; ``rcs_dbsm`` (F,) their
    bistatic RCS; ``tunnel_blocked(a, b)`` the legs that leave the tunnel; a pair
    whose order-2 and order-3 mean SNRs are both under ``floor_db`` -
    FIXTURE_MARGIN_DB is dropped before its legs are tested. ``index`` (F,) the
    fixtures' numbers in the tunnel's list (TunnelSpec.fixture_points), for the labels."""
    from .radar import Paths, _db, _mean_angle

    if not len(fixtures) or not len(sc.xyz):
        return []
    R = np.asarray(radar_xyz, float)
    P = sc.xyz
    ref = spec.range_ref_m
    d_rf = fixtures - R
    a = np.linalg.norm(d_rf, axis=1)                               # (F,)
    d_fp = P[:, None, :] - fixtures[None, :, :]                    # (P, F, 3)
    b = np.linalg.norm(d_fp, axis=2)
    relay = rcs_dbsm - C4PI_DB                                     # 10 log(sigma_F / 4 pi)
    # bound first, from distances alone (aspect gains <= 1): only the pairs that could
    # reach the floor get their gains and legs computed
    base = (spec.snr_ref_db + sc.sig_db)[:, None] + relay[None, :]            # (P, F)
    l3 = base + relay[None, :] - 40 * np.log10(a[None, :] * b / ref)
    l2 = np.where(sc.blocked[:, None], -np.inf,
                  base - 20 * np.log10(sc.range[:, None] * a[None, :] * b / ref**2))
    ip, jf = np.nonzero(np.maximum(l2, l3) >= floor_db - FIXTURE_MARGIN_DB)
    if not len(ip):
        return []
    aa, bb = a[jf], b[ip, jf]
    Fk = fixtures[jf]
    g_ff = _db(aspect_gain(sc.face[ip], P[ip], Fk, Fk))
    g_rf = _db(aspect_gain(sc.face[ip], P[ip], np.broadcast_to(R, Fk.shape), Fk))
    snr3 = l3[ip, jf] + g_ff
    snr2 = l2[ip, jf] + g_rf                                       # order 2 needs R-P
    keep = np.maximum(snr2, snr3) >= floor_db - FIXTURE_MARGIN_DB
    ip, jf, aa, bb, Fk, snr2, snr3 = (x[keep] for x in (ip, jf, aa, bb, Fk, snr2, snr3))
    if not len(ip):
        return []
    # legs: R-F (per fixture) and F-P (may cross P's own vehicle)
    used = np.unique(jf)
    rf_blocked = np.zeros(len(fixtures), bool)
    Rb = np.broadcast_to(R, (len(used), 3))
    rf_blocked[used] = (segments_blocked(Rb, fixtures[used], boxes)
                        | tunnel_blocked(Rb, fixtures[used]))
    fp_blocked = (segments_blocked(Fk, P[ip], boxes, skip=sc.owner[ip])
                  | tunnel_blocked(Fk, P[ip]))
    clear = ~rf_blocked[jf] & ~fp_blocked
    ip, jf, aa, bb, Fk, snr2, snr3 = (x[clear] for x in (ip, jf, aa, bb, Fk, snr2, snr3))
    if not len(ip):
        return []
    u_fp = (P[ip] - Fk) / bb[:, None]
    vd_fp = np.einsum("ij,ij->i", u_fp, sc.vel[ip])
    az_f = azimuth(Fk)
    az_p = sc.azimuth[ip]
    num = jf if index is None else np.asarray(index)[jf]
    label = np.char.add("fixture:", num.astype(str))
    facet = np.full(len(ip), -1)
    parts = []
    k3 = np.isfinite(snr3)
    parts.append(Paths.of(ip[k3], aa[k3] + bb[k3], az_f[k3], vd_fp[k3], snr3[k3], 3, 2,
                          facet[k3], Fk[k3], Fk[k3], reflector=label[k3]))
    k2 = np.isfinite(snr2)
    i2 = ip[k2]
    rng2 = 0.5 * (sc.range[i2] + aa[k2] + bb[k2])
    vd2 = 0.5 * (sc.v_d[i2] + vd_fp[k2])
    if spec.azimuth_mode == "arrival":
        az1, az2 = az_p[k2], az_f[k2]
    else:
        az1 = az2 = _mean_angle(az_p[k2], az_f[k2])
    q, p = Fk[k2], P[i2]
    parts.append(Paths.of(i2, rng2, az1, vd2, snr2[k2], 2, 1, facet[k2], q, q,
                          az_dep=az_f[k2], az_arr=az_p[k2], p_arr=p, reflector=label[k2]))
    parts.append(Paths.of(i2, rng2, az2, vd2, snr2[k2], 2, 2, facet[k2], q, p,
                          az_dep=az_p[k2], az_arr=az_f[k2], p_arr=q, reflector=label[k2]))
    return parts
