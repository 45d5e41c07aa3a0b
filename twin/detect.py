"""Running a detector method on a points table (a real radar log or a twin run) and
writing corrections.parquet and detections.parquet (DESIGN.md's schema).

Input columns: ``frame`` (int) and/or ``t`` (s), ``x``, ``y`` (tunnel frame, m),
``v_d`` (m/s, negative approaching). Rows must be in time order; rows with a
non-finite x, y or v_d are dropped by the detector and counted.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

import detector
from detector import DetectorParams

REQUIRED = ("x", "y", "v_d")


def read_points(path: str | Path, frame_rate_hz: float = 10.0) -> pd.DataFrame:
    """Read a points table (.parquet or .csv), validated: the columns exist and are
    numeric, time never goes backwards. Adds whichever of ``frame``/``t`` is missing
    (t = frame / frame_rate_hz; frame = index of distinct t)."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"points file not found: {path}")
    suffix = path.suffix.lower()
    if suffix not in (".parquet", ".csv"):
        raise ValueError(f"points file must be .parquet or .csv, got {path.name!r}")
    try:
        df = pd.read_parquet(path) if suffix == ".parquet" else pd.read_csv(path)
    except Exception as exc:  # pyarrow / pandas parser errors
        raise ValueError(f"{path}: could not parse the points table: {exc}") from None
    missing = [c for c in REQUIRED if c not in df.columns]
    if "frame" not in df.columns and "t" not in df.columns:
        missing.append("frame or t")
    if missing:
        raise ValueError(f"{path}: missing column(s) {missing}; the table needs frame and/or t, "
                         f"and x, y, v_d (found: {list(df.columns)})")
    for c in [*REQUIRED, *(k for k in ("frame", "t") if k in df.columns)]:
        if not pd.api.types.is_numeric_dtype(df[c]):
            bad = pd.to_numeric(df[c], errors="coerce").isna() & df[c].notna()
            row = int(np.flatnonzero(bad.to_numpy())[0]) if bad.any() else 0
            raise ValueError(f"{path}: column {c!r} must be numeric (row {row}: {df[c].iloc[row]!r})")
    df = df.reset_index(drop=True)
    if "t" not in df.columns:
        df["t"] = df["frame"].astype(float) / frame_rate_hz
    if "frame" not in df.columns:
        df["frame"] = pd.factorize(df["t"], sort=False)[0]
    for c in ("t", "frame"):
        v = df[c].to_numpy(dtype=float)
        if not np.isfinite(v).all():
            row = int(np.flatnonzero(~np.isfinite(v))[0])
            raise ValueError(f"{path}: column {c!r} is not finite at row {row}")
        back = np.flatnonzero(np.diff(v) < 0)
        if len(back):
            r = int(back[0]) + 1
            raise ValueError(f"{path}: time goes backwards at row {r}: {c}={v[r]} after {v[r - 1]}")
    return df


def run_method(points: pd.DataFrame, params: DetectorParams, method: str):
    """Run ``method`` frame by frame. Returns (corrections, detections, dropped)."""
    det = detector.make(method, params)
    model = det.model
    algo = params.algorithm
    _, s_radar, _ = model.locate(np.array([params.radar.x]), np.array([params.radar.y]))
    j = int(np.clip(model.locate(np.array([params.radar.x]), np.array([params.radar.y]))[0][0],
                    0, model.n_segments - 1))
    look = math.cos(params.radar.yaw - math.atan2(model.along[j, 1], model.along[j, 0]))
    direction = 1.0 if look >= 0 else -1.0
    frames = points["frame"].to_numpy()
    ts = points["t"].to_numpy(dtype=float)
    xyz = points[list(REQUIRED)].to_numpy(dtype=float)
    bounds = np.flatnonzero(np.diff(frames)) + 1
    starts = np.r_[0, bounds]
    ends = np.r_[bounds, len(frames)]
    corr, dets, dropped = [], [], 0
    for a, b in zip(starts, ends):
        if b <= a:
            continue
        res = det.process(xyz[a:b], float(ts[a]))
        dropped += res.dropped
        corr.append(pd.DataFrame({
            "method": method, "frame": frames[a], "point": np.arange(a, b),
            "is_ghost": res.is_ghost, "cx": res.corrected[:, 0], "cy": res.corrected[:, 1]}))
        tr = res.tracks
        if len(tr):
            _, s, _ = model.locate(tr["x"], tr["y"])
            ds = (s - s_radar[0]) * direction
            dets.append(pd.DataFrame({
                "method": method, "frame": frames[a], "t": ts[a], "track_id": tr["track_id"],
                "x": tr["x"], "y": tr["y"], "vx": tr["vx"], "vy": tr["vy"], "s": s,
                "in_region": (ds >= algo.sensing_m[0]) & (ds <= algo.sensing_m[1])}))
    corrections = pd.concat(corr, ignore_index=True) if corr else pd.DataFrame(
        columns=["method", "frame", "point", "is_ghost", "cx", "cy"])
    detections = pd.concat(dets, ignore_index=True) if dets else pd.DataFrame(
        {"method": pd.Series(dtype=str), "frame": pd.Series(dtype="int64"),
         "t": pd.Series(dtype=float), "track_id": pd.Series(dtype="int64"),
         **{c: pd.Series(dtype=float) for c in ("x", "y", "vx", "vy", "s")},
         "in_region": pd.Series(dtype=bool)})
    return corrections, detections, dropped


def write_atomic(df: pd.DataFrame, path: Path) -> None:
    """Write parquet to a temporary file beside ``path``, then rename it into place."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        df.to_parquet(tmp, index=False)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def detect_log(points_path, params: DetectorParams, methods, out_dir) -> dict:
    """The ``tunnel-twin detect`` job: read, run every method, write the two tables
    and a small summary.json. Returns the summary."""
    points = read_points(points_path)
    for m in methods:
        if m not in detector.METHODS:
            detector.make(m, params)  # raises the clear error
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    allc, alld, summary = [], [], {"points": int(len(points)),
                                   "frames": int(points["frame"].nunique()), "methods": {}}
    for m in methods:
        c, d, dropped = run_method(points, params, m)
        allc.append(c)
        alld.append(d)
        summary["methods"][m] = {"dropped_non_finite": int(dropped),
                                 "ghosts": int(c["is_ghost"].sum()),
                                 "tracks": int(d["track_id"].nunique()) if len(d) else 0}
    write_atomic(pd.concat(allc, ignore_index=True), out / "corrections.parquet")
    write_atomic(pd.concat(alld, ignore_index=True), out / "detections.parquet")
    tmp = out / ".summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2))
    tmp.replace(out / "summary.json")
    return summary
