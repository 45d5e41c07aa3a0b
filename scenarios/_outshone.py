"""Is a vehicle's direct return outshone in its own cell? (README "Wall reflection by
physics": why ghost removal collapses in the public tunnel with physical walls.)

    python scenarios/_outshone.py RUN_DIR SCENARIO.toml

For every 10th frame of the array-mode run in RUN_DIR, per in-region vehicle-frame: is
its strongest direct path beaten, in its own range-Doppler cell, by a ghost path less
than the array's beam half-width (2 / M rad, M virtual channels) away, and did the frame
keep a direct point of it? The paths are recomputed from the run's truth states with
the radar of SCENARIO.toml, so run it with the code (and settings) the run was made
with. Prints one JSON object."""
import json
import math
import sys
import tomllib

import numpy as np
import pandas as pd

from twin.scenario import from_dict
from radar_model import Radar
from sumo_networks.simulation import VEHICLE_STATE_DTYPE

run = sys.argv[1]
scn_path = sys.argv[2]
scn = from_dict(tomllib.loads(open(scn_path).read()), source=scn_path)
radar = Radar(scn.tunnel, scn.radar_spec, scn.radar_pose, seed=1)
aspec = scn.radar_spec.array_spec()
dr, dv = aspec.range_res_m, aspec.doppler_res_mps
beam = 2.0 / (aspec.n_tx * aspec.n_rx)     # ~ null-to-null half width of a filled lambda/2 ULA, rad
truth = pd.read_parquet(run + "/truth.parquet")
pts = pd.read_parquet(run + "/points.parquet")
frames = sorted(truth.frame.unique())[::10]
out = []
for fr in frames:
    tr = truth[truth.frame == fr]
    v = np.zeros(len(tr), VEHICLE_STATE_DTYPE)
    for c in ("x", "y", "heading", "speed", "length", "width", "height"):
        v[c] = tr[c].to_numpy()
    v["id"] = tr.vehicle_id.to_numpy(); v["vclass"] = tr.vclass.to_numpy()
    sc, bn = radar.propagate(v)
    p = radar.paths(sc, bn)
    own = sc.owner[p.sc]
    kr = np.floor(p.range / dr).astype(int); kd = np.round(p.v_d / dv).astype(int)
    fp = pts[pts.frame == fr]
    for j, row in enumerate(tr.itertuples()):
        if not row.in_region:
            continue
        d = np.flatnonzero((own == j) & (p.order == 1))
        if not len(d):
            continue
        k = d[np.argmax(p.snr_db[d])]
        same = np.flatnonzero((kr == kr[k]) & (kd == kd[k]) & (p.order > 1))
        has_direct = ((fp.vehicle_id == row.vehicle_id) & (fp.order == 1)).any()
        if len(same):
            g = same[np.argmax(p.snr_db[same])]
            rel = p.snr_db[g] - p.snr_db[k]; sep = abs(p.azimuth[g] - p.azimuth[k])
        else:
            rel, sep = -np.inf, np.nan
        out.append((has_direct, rel, sep, p.snr_db[k]))
a = pd.DataFrame(out, columns=["has_direct", "ghost_minus_direct_db", "sep_rad", "direct_snr"])
a["outshone_in_beam"] = (a.ghost_minus_direct_db > 0) & (a.sep_rad < beam)
print(json.dumps({"vehicle_frames": len(a), "beam_half_width_deg": round(math.degrees(beam), 1),
  "with_direct_point": round(a.has_direct.mean(), 3),
  "outshone_in_beam_share": round(a.outshone_in_beam.mean(), 3),
  "direct_point_if_outshone": round(a[a.outshone_in_beam].has_direct.mean(), 3),
  "direct_point_if_not": round(a[~a.outshone_in_beam].has_direct.mean(), 3),
  "median_sep_deg_outshone": round(math.degrees(a[a.outshone_in_beam].sep_rad.median()), 2),
  "median_ghost_minus_direct_db": round(a[np.isfinite(a.ghost_minus_direct_db)].ghost_minus_direct_db.median(), 1)}))
