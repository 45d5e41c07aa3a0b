"""The closed loop: libsumo step -> vehicle states -> one radar frame -> every method
processes the same frame -> tables -> scoring -> the run directory.

Run directory (DESIGN.md): summary.json, truth.parquet, points.parquet,
corrections.parquet, detections.parquet, written into a temporary folder and
renamed into place file by file, summary.json last, so a folder with a
summary.json is complete.
"""

from __future__ import annotations

import inspect
import json
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

import detector
from radar_model import POINT_DTYPE, Radar
from sumo_networks import build_network, geometry
from sumo_networks.simulation import Simulation

from .bridge import detector_params
from .scenario import Scenario, load_plugin, plugin_name
from .scoring import score_method

RUN_FORMAT_VERSION = 1


class Progress:
    """A one-line progress bar on stderr for anything longer than a few seconds."""

    def __init__(self, total: int, label: str, quiet: bool = False):
        self.total, self.label, self.quiet = total, label, quiet
        self.t0 = time.perf_counter()
        self.last = 0.0

    def update(self, k: int) -> None:
        now = time.perf_counter()
        if self.quiet or now - self.last < 0.5 or now - self.t0 < 2.0:
            return
        self.last = now
        frac = k / max(self.total, 1)
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r{self.label} [{bar:<30}] {k}/{self.total} frames "
                         f"{k / (now - self.t0):.0f} fps")
        sys.stderr.flush()

    def close(self) -> None:
        if not self.quiet and time.perf_counter() - self.t0 >= 2.0:
            sys.stderr.write("\n")


class PluginAdapter:
    """A user's detector (``module:Class``) behind the pipeline's interface.

    The class is constructed with the DetectorParams if its constructor takes an
    argument, else with none. ``process(points, t)`` gets (n, 3) x, y, v_d and may
    return a FrameResult-like object (``tracks`` with x, y, track_id; optional
    ``is_ghost`` and ``corrected``) or the tracks array itself.
    """

    def __init__(self, spec: str, params):
        cls = load_plugin(spec)
        try:
            takes = len(inspect.signature(cls).parameters) > 0
        except (TypeError, ValueError):
            takes = False
        self.obj = cls(params) if takes else cls()
        self.name = plugin_name(spec)

    def process(self, points: np.ndarray, t: float):
        res = self.obj.process(points, t)
        tracks = getattr(res, "tracks", res)
        n = len(points)
        tr = np.zeros(len(tracks), detector.TRACK_DTYPE)
        names = getattr(getattr(tracks, "dtype", None), "names", None) or ()
        for f in ("track_id", "x", "y", "vx", "vy"):
            if f in names:
                tr[f] = np.asarray(tracks[f])
            elif f not in ("vx", "vy"):
                raise ValueError(f"plugin {self.name}: tracks have no field {f!r} "
                                 f"(need track_id, x, y; optional vx, vy)")
        is_ghost = np.asarray(getattr(res, "is_ghost", np.zeros(n, bool)), bool)
        corrected = np.asarray(getattr(res, "corrected", np.full((n, 2), np.nan)), float)
        return detector.FrameResult(is_ghost, corrected, tr)


def radar_road(scn: Scenario):
    """Station of the radar and the direction it looks along the road (+1 / -1)."""
    pose = scn.radar_pose
    s, _ = geometry.tunnel_to_road(scn.tunnel, pose.x, pose.y)
    _, _, h = geometry.centerline_at_s(scn.tunnel, float(s))
    return float(s), (1.0 if math.cos(pose.yaw - float(h)) >= 0 else -1.0)


def region(scn: Scenario, s: np.ndarray, s_radar: float, direction: float):
    """Distance from the radar along the road in its look direction, and whether that
    is inside the sensing region (and the station inside the tunnel)."""
    ds = (np.asarray(s) - s_radar) * direction
    lo, hi = scn.algorithm.sensing_m
    return ds, (ds >= lo) & (ds <= hi) & (np.asarray(s) >= 0) & (np.asarray(s) <= scn.tunnel.length_m)


#: frames per block written to the parquet files while a run goes (memory stays flat)
CHUNK_FRAMES = 2000


def simulate(scn: Scenario, quiet: bool = True, on_chunk=None, chunk_frames: int = CHUNK_FRAMES):
    """Run the loop. Every ``chunk_frames`` frames the block's four tables (truth,
    points - indexed by their row in the whole run -, corrections, detections) go to
    ``on_chunk`` and are dropped; without ``on_chunk`` they are kept and returned
    whole. Returns (truth, points, corrections, detections, busy, stage, sumo_stats),
    the tables None when streamed."""
    net = build_network(scn.tunnel)
    radar = Radar(scn.tunnel, scn.radar_spec, scn.radar_pose, seed=scn.radar_seed,
                  published_pose=scn.published_pose)
    # the detector believes the pose the radar publishes through (plus its own errors)
    params = detector_params(scn.tunnel, scn.published_pose, scn.algorithm, scn.calibration)
    methods = {m: detector.make(m, params) for m in scn.methods}
    for p in scn.plugins:
        methods[plugin_name(p)] = PluginAdapter(p, params)
    s_radar, direction = radar_road(scn)
    busy = {m: 0.0 for m in methods}
    stage = {"sumo": 0.0, "radar": 0.0, "detectors": 0.0}
    kept: list[tuple] = []
    rows = {"truth": [], "points": [], "corr": {m: [] for m in methods},
            "det": {m: [] for m in methods}, "first_point": 0}
    n_points = 0

    def flush():
        if not rows["truth"]:
            return
        block = (_truth_table(rows["truth"]), _points_table(rows["points"], rows["first_point"]),
                 pd.concat([_corr_table(m, r) for m, r in rows["corr"].items()], ignore_index=True),
                 pd.concat([_det_table(scn, m, r, s_radar, direction)
                            for m, r in rows["det"].items()], ignore_index=True))
        if on_chunk is None:
            kept.append(block)
        else:
            on_chunk(*block)
        rows["truth"], rows["points"], rows["first_point"] = [], [], n_points
        rows["corr"] = {m: [] for m in methods}
        rows["det"] = {m: [] for m in methods}

    bar = Progress(scn.frames, scn.name, quiet)
    with Simulation(net, scn.demand, seed=scn.seed, duration_s=scn.duration_s) as sim:
        for k in range(scn.frames):
            t0 = time.perf_counter()
            st = sim.step()
            t = sim.time
            t1 = time.perf_counter()
            fr = radar.frame(st, t)
            t2 = time.perf_counter()
            p = fr.points
            rows["truth"].append(_truth_frame(scn, k, t, st, fr, _ghost_points(st, p),
                                              s_radar, direction))
            rows["points"].append((k, t, p))
            pts = np.column_stack([p["x"], p["y"], p["v_d"]])
            for m, det in methods.items():
                a = time.perf_counter()
                res = det.process(pts, t)
                busy[m] += time.perf_counter() - a
                rows["corr"][m].append((k, n_points, res.is_ghost, res.corrected))
                if len(res.tracks):
                    rows["det"][m].append((k, t, res.tracks))
            n_points += len(p)
            stage["sumo"] += t1 - t0
            stage["radar"] += t2 - t1
            stage["detectors"] += time.perf_counter() - t2
            bar.update(k + 1)
            if (k + 1) % chunk_frames == 0:
                flush()
        flush()
        sumo_stats = sim.stats()
    bar.close()
    if on_chunk is not None:
        return None, None, None, None, busy, stage, sumo_stats
    tables = [pd.concat([b[i] for b in kept]) if kept else pd.DataFrame() for i in range(4)]
    truth, points, corrections, detections = tables
    truth = truth.reset_index(drop=True)
    corrections = corrections.reset_index(drop=True)
    detections = detections.reset_index(drop=True)
    return truth, points, corrections, detections, busy, stage, sumo_stats


def _ghost_points(st: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Per vehicle of st, how many reported points of order >= 2 it made."""
    if len(st) == 0:
        return np.zeros(0, int)
    ids, n = np.unique(p["vehicle_id"][p["order"] >= 2], return_counts=True)
    if len(ids) == 0:
        return np.zeros(len(st), int)
    pos = np.clip(np.searchsorted(ids, st["id"]), 0, len(ids) - 1)
    return np.where(ids[pos] == st["id"], n[pos], 0)


def _truth_table(rows) -> pd.DataFrame:
    return pd.DataFrame({c: np.concatenate([r[c] for r in rows]) for c in rows[0]})


def _truth_frame(scn, k, t, st, fr, ghost_pts, s_radar, direction) -> dict:
    ds, inr = region(scn, st["s"], s_radar, direction)
    _, _, rh = geometry.centerline_at_s(scn.tunnel, st["s"])
    n = len(st)
    return {"frame": np.full(n, k), "t": np.full(n, t), "vehicle_id": st["id"].astype(str),
            "vclass": st["vclass"].astype(str), "x": st["x"], "y": st["y"],
            "heading": st["heading"], "road_heading": np.asarray(rh, float).reshape(n),
            "s": st["s"], "n": st["n"], "ds": ds, "length": st["length"], "width": st["width"],
            "height": st["height"], "speed": st["speed"],
            "visible_fraction": fr.visible_fraction, "occluded": fr.occluded,
            "in_region": inr, "ghost_points": ghost_pts}


def _points_table(rows, first: int = 0) -> pd.DataFrame:
    """Points of a block of frames, indexed by their row in the whole run."""
    cols = ["x", "y", "v_d", "snr_db", "range", "azimuth", "vehicle_id", "order", "type",
            "facet", "sx", "sy", "sz", "qx", "qy", "qz"]
    allp = np.concatenate([r[2] for r in rows]) if rows else np.zeros(0, POINT_DTYPE)
    frame = np.concatenate([np.full(len(r[2]), r[0]) for r in rows]) if rows else np.zeros(0, int)
    t = np.concatenate([np.full(len(r[2]), r[1]) for r in rows]) if rows else np.zeros(0)
    df = pd.DataFrame({"frame": frame, "t": t, **{c: allp[c] for c in cols}},
                      index=pd.RangeIndex(first, first + len(allp)))
    df["vehicle_id"] = df["vehicle_id"].astype(str)
    return df


def _corr_table(method, rows) -> pd.DataFrame:
    n = sum(len(r[2]) for r in rows)
    if n == 0:
        return pd.DataFrame({"method": pd.Series(dtype=str), "frame": pd.Series(dtype="int64"),
                             "point": pd.Series(dtype="int64"), "is_ghost": pd.Series(dtype=bool),
                             "cx": pd.Series(dtype=float), "cy": pd.Series(dtype=float)})
    frame = np.concatenate([np.full(len(r[2]), r[0]) for r in rows])
    point = np.concatenate([r[1] + np.arange(len(r[2])) for r in rows])
    ghost = np.concatenate([r[2] for r in rows])
    corr = np.concatenate([r[3] for r in rows])
    return pd.DataFrame({"method": method, "frame": frame, "point": point, "is_ghost": ghost,
                         "cx": corr[:, 0], "cy": corr[:, 1]})


def _det_table(scn, method, rows, s_radar, direction) -> pd.DataFrame:
    cols = ("track_id", "x", "y", "vx", "vy")
    if not rows:
        return pd.DataFrame({"method": pd.Series(dtype=str), "frame": pd.Series(dtype="int64"),
                             "t": pd.Series(dtype=float),
                             **{c: pd.Series(dtype="int64" if c == "track_id" else float)
                                for c in cols},
                             "s": pd.Series(dtype=float), "ds": pd.Series(dtype=float),
                             "in_region": pd.Series(dtype=bool)})
    tr = np.concatenate([r[2] for r in rows])
    frame = np.concatenate([np.full(len(r[2]), r[0]) for r in rows])
    t = np.concatenate([np.full(len(r[2]), r[1]) for r in rows])
    s, _ = geometry.tunnel_to_road(scn.tunnel, tr["x"], tr["y"])
    ds, inr = region(scn, s, s_radar, direction)
    return pd.DataFrame({"method": method, "frame": frame, "t": t,
                         **{c: tr[c] for c in cols}, "s": s, "ds": ds, "in_region": inr})


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _section(scn: Scenario) -> tuple[float, float]:
    """(radius_m, center_height_m) of the true cross-section, for ghost_by_elevation."""
    return scn.tunnel.radius_m, scn.tunnel.center_height_m


def summarize(scn: Scenario, truth, points, corrections, detections, busy=None,
              sumo_stats=None, stage=None, ghost: dict | None = None,
              n_points: int | None = None, frames: int | None = None) -> dict:
    """summary.json's content from the tables (and timings, if measured). ``ghost``
    (per method, summed ghost_counts) replaces points/corrections for long runs;
    truth and detections may then hold only their in-region rows."""
    if frames is None:
        frames = int(truth["frame"].max()) + 1 if len(truth) else scn.frames
    names = list(dict.fromkeys(
        list(detections["method"].unique()) + list(ghost or {})
        + (list(corrections["method"].unique()) if corrections is not None else [])))
    methods = {}
    for m in names:
        if ghost is not None:
            sc = score_method(truth, detections[detections["method"] == m],
                              ghost=ghost.get(m))
        else:
            sc = score_method(truth, detections[detections["method"] == m], points,
                              corrections[corrections["method"] == m], section=_section(scn))
        if busy is not None and m in busy:
            sc["frames_per_s"] = frames / busy[m] if busy[m] > 0 else math.nan
        methods[m] = sc
    pose = scn.radar_pose
    summary = {
        "format_version": RUN_FORMAT_VERSION,
        "scenario": scn.name, "source": scn.source, "seed": scn.seed, "frames": frames,
        "duration_s": scn.duration_s, "placement": scn.placement,
        "tunnel": scn.tunnel.to_dict() | {"x_end": scn.tunnel.x_end},
        "radar_pose": {"x": pose.x, "y": pose.y, "z": pose.z, "yaw": pose.yaw},
        "radar_spec": scn.radar_spec.to_dict(),
        "points": int(n_points if n_points is not None else len(points)),
        "truth_vehicle_frames_in_region": int(truth["in_region"].sum()) if len(truth) else 0,
        "occluded_vehicle_frames_in_region": int((truth["in_region"] & truth["occluded"]).sum())
        if len(truth) else 0,
        "methods": methods,
    }
    if sumo_stats is not None:
        summary["sumo"] = sumo_stats
    if stage is not None:
        total = sum(stage.values())
        summary["stage_seconds"] = stage
        summary["loop_frames_per_s"] = frames / total if total else math.nan
    return _jsonable(summary)


def write_run(out_dir: Path, tables: dict[str, pd.DataFrame], summary: dict) -> None:
    """Write the run directory: every file into a temporary folder beside it, then
    renamed into place, summary.json last."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".writing-", dir=out))
    try:
        for name, df in tables.items():
            df.to_parquet(tmp / f"{name}.parquet", index=False)
        _land(tmp, out, list(tables), summary)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _land(tmp: Path, out: Path, names, summary: dict) -> None:
    """Move the finished tables from ``tmp`` into ``out``, summary.json last (a folder
    with a summary.json is complete; the old one goes first)."""
    (tmp / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False))
    stale = out / "summary.json"
    if stale.exists():
        stale.unlink()
    for name in names:
        os.replace(tmp / f"{name}.parquet", out / f"{name}.parquet")
    os.replace(tmp / "summary.json", out / "summary.json")




TABLES = ("truth", "points", "corrections", "detections")


class _BlockWriter:
    """The four parquet files of a run, one row group per block of frames."""

    def __init__(self, folder: Path):
        self.folder, self.writers, self.schemas = folder, {}, {}

    def write(self, name: str, df: pd.DataFrame) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pandas(df, preserve_index=False)
        if name not in self.writers:
            self.schemas[name] = table.schema
            self.writers[name] = pq.ParquetWriter(self.folder / f"{name}.parquet", table.schema)
        self.writers[name].write_table(table.cast(self.schemas[name]))

    def close(self) -> None:
        for w in self.writers.values():
            w.close()
        self.writers = {}


def run(scn: Scenario, out_dir: str | Path | None = None, quiet: bool = True,
        chunk_frames: int = CHUNK_FRAMES) -> dict:
    """Simulate, score and (with out_dir) write the run directory. Returns the summary.

    The tables are streamed to parquet block by block (``chunk_frames`` frames), so a
    one-hour run keeps only one block of points in memory; truth and detections are
    read back for scoring, ghost_in_box is summed block by block. Everything is
    written into a temporary folder and renamed into place, summary.json last."""
    from .scoring import add_ghost_counts, ghost_counts

    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".writing-", dir=out))
    writer = _BlockWriter(tmp)
    ghost: dict[str, dict] = {}
    count = {"points": 0}

    def on_chunk(truth, points, corrections, detections):
        for name, df in zip(TABLES, (truth, points, corrections, detections)):
            writer.write(name, df)
        count["points"] += len(points)
        for m, c in corrections.groupby("method"):
            ghost[m] = add_ghost_counts(ghost.get(m), ghost_counts(truth, points, c,
                                                                   _section(scn)))

    try:
        _, _, _, _, busy, stage, stats = simulate(scn, quiet, on_chunk, chunk_frames)
        writer.close()
        # scoring needs only the rows in the sensing region (ghost_in_box was summed
        # block by block): read back those, not the whole hour
        inr = [("in_region", "==", True)]
        truth = pd.read_parquet(tmp / "truth.parquet", filters=inr)
        detections = pd.read_parquet(tmp / "detections.parquet", filters=inr)
        summary = summarize(scn, truth, None, None, detections, busy, stats, stage,
                            ghost={m: ghost.get(m) for m in busy}, n_points=count["points"],
                            frames=scn.frames)
        if out is not None:
            _land(tmp, out, TABLES, summary)
        return summary
    finally:
        writer.close()
        shutil.rmtree(tmp, ignore_errors=True)


def load_run(run_dir: str | Path):
    """Read a run directory back: (summary, truth, points, corrections, detections)."""
    d = Path(run_dir)
    if not (d / "summary.json").exists():
        raise ValueError(f"{d} is not a complete run directory (no summary.json)")
    summary = json.loads((d / "summary.json").read_text())
    return (summary, *(pd.read_parquet(d / f"{n}.parquet")
                       for n in ("truth", "points", "corrections", "detections")))
