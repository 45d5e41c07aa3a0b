"""The run directory (DESIGN.md "Run directory", the data contract) as code.

One place for: the columns of the five files, the record a frame of the loop
leaves (:class:`FrameRecord`), the table builders that turn a block of records
into the four tables, the block writer, the landing, :func:`load_run`, and the
one in-region rule (:func:`in_region`) that both ``tunnel-twin run`` (the twin's
truth and detections) and ``tunnel-twin detect`` (a real log) use.

Atomicity. Everything is written into a staging folder inside the target
(:func:`staging`, same filesystem) and moved into place by :func:`land`: the old
summary.json is removed first, then the tables are renamed in, summary.json
last. So a folder with a summary.json is complete and all its files come from
one run (landing refuses a folder holding other tables of the contract). A run
that fails before landing (an exception, a kill between blocks) changes
nothing in the target: the previous complete run stays intact, file for file
(a hard kill, SIGKILL, may leave its ``.writing-*`` staging folder behind, never
a file outside it). Only a crash between the renames of one landing leaves a
folder without summary.json, which :func:`load_run` refuses.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from radar_model import POINT_DTYPE
from sumo_networks import geometry

#: 2: the points table gained purity and n_paths (issue 13, measurement "array");
#: 3: the truth table gained occluded_by (issue 14); 4: the points table gained reflector
#: (issue 14: vehicle sides and tunnel fixtures reflect too)
RUN_FORMAT_VERSION = 4

SUMMARY = "summary.json"

#: the four tables of a run, in the order they are written and landed
TABLES = ("truth", "points", "corrections", "detections")

#: what else a run directory holds, written after landing (``compare``'s method table,
#: twin.plots.plot_run's figures): they belong to the run, so landing a new run
#: removes the old ones with the old summary.json
RUN_EXTRAS = ("methods.txt", "methods.png", "bird_eye.png", "f1_range.png", "f1_count.png",
              "replay.gif", "replay.rrd")

#: the run's SUMO files, a folder of the run directory landed with its tables: the
#: network, the routes, the events' additional file, a .sumocfg that replays the same
#: traffic (``sumo -c sumo/run.sumocfg``) and SUMO's FCD output of the run
#: (sumo_networks.simulation.SUMO_FILES)
SUMO_DIR = "sumo"
#: what a run's sumo/ folder may hold: sumo_networks.simulation.SUMO_FILES and
#: twin.sumo_gui's two files (a test keeps the three lists in step). A sumo/ folder
#: holding anything else is not a run's: never replaced, never deleted.
SUMO_DIR_FILES = ("network.net.xml", "routes.rou.xml", "events.add.xml", "run.sumocfg",
                  "fcd.xml.gz", "radar.add.xml", "view.xml")


def is_run_sumo_dir(path: Path) -> bool:
    """Whether ``path`` is a run's sumo/ folder: a folder of SUMO_DIR_FILES only."""
    path = Path(path)
    return path.is_dir() and not path.is_symlink() and all(
        p.name in SUMO_DIR_FILES and p.is_file() for p in path.iterdir())

#: prefix of the staging folders (:func:`staging`); a hard kill may leave one behind
STAGING_PREFIX = ".writing-"

_STR, _F8, _I8, _BOOL = pa.large_string(), pa.float64(), pa.int64(), pa.bool_()

#: the column schemas of the four parquet files, in file order (DESIGN.md's table;
#: metres, seconds, m/s, radians, tunnel frame; s, ds along the road)
SCHEMAS: dict[str, pa.Schema] = {
    "truth": pa.schema([
        ("frame", _I8), ("t", _F8), ("vehicle_id", _STR), ("vclass", _STR), ("x", _F8),
        ("y", _F8), ("heading", _F8), ("road_heading", _F8), ("s", _F8), ("n", _F8),
        ("ds", _F8), ("length", _F8), ("width", _F8), ("height", _F8), ("speed", _F8),
        ("visible_fraction", _F8), ("occluded", _BOOL), ("occluded_by", _STR),
        ("in_region", _BOOL), ("ghost_points", _I8)]),
    "points": pa.schema([
        ("frame", _I8), ("t", _F8), ("x", _F8), ("y", _F8), ("v_d", _F8), ("snr_db", _F8),
        ("range", _F8), ("azimuth", _F8), ("vehicle_id", _STR), ("order", pa.int8()),
        ("type", pa.int8()), ("facet", pa.int32()), ("sx", _F8), ("sy", _F8), ("sz", _F8),
        ("qx", _F8), ("qy", _F8), ("qz", _F8), ("purity", _F8), ("n_paths", pa.int32()),
        ("reflector", _STR)]),
    "corrections": pa.schema([
        ("method", _STR), ("frame", _I8), ("point", _I8), ("is_ghost", _BOOL), ("cx", _F8),
        ("cy", _F8)]),
    "detections": pa.schema([
        ("method", _STR), ("frame", _I8), ("t", _F8), ("track_id", _I8), ("x", _F8),
        ("y", _F8), ("vx", _F8), ("vy", _F8), ("s", _F8), ("ds", _F8), ("in_region", _BOOL)]),
}

#: the fifth file: summary.json's top-level keys of a twin run (``sumo``,
#: ``stage_seconds`` and ``loop_frames_per_s`` too when measured)
SUMMARY_KEYS = ("format_version", "scenario", "source", "seed", "frames", "duration_s",
                "placement", "tunnel", "radar_pose", "radar_spec", "sensing_m", "points",
                "truth_vehicle_frames_in_region", "occluded_vehicle_frames_in_region",
                "methods")

_POINT_COLUMNS = SCHEMAS["points"].names[2:]   # the POINT_DTYPE fields, after frame, t


def _empty(name: str) -> pd.DataFrame:
    """A table with no rows and the columns (and dtypes) of SCHEMAS[name]."""
    return SCHEMAS[name].empty_table().to_pandas()


# -- the in-region rule --------------------------------------------------------------


@dataclass(frozen=True)
class Road:
    """The centerline as run and detect both see it: the cubic of mmTunnel Eq. 1
    from the entrance portal (x = 0, station 0) to the exit portal (x = ``x_end``,
    station ``length_m``, arc length), straight beyond both (sumo_networks.geometry).

    It carries exactly what the geometry functions read of a TunnelSpec
    (centerline, x_end, length_m), so stations are computed by the same code on
    both sides."""

    centerline: tuple[float, float, float, float]
    x_end: float
    length_m: float

    @classmethod
    def of_spec(cls, spec) -> "Road":
        """The road of a sumo_networks TunnelSpec (the twin's true tunnel)."""
        return cls(spec.centerline, spec.x_end, spec.length_m)

    @classmethod
    def of_detector(cls, tunnel) -> "Road":
        """The road of a detector.DetectorTunnel (the detector's belief): the cubic up
        to the end of its ``x_range``, which is the exit portal."""
        a = tuple(float(v) for v in tunnel.centerline)
        x_end = float(tunnel.x_range[1])
        return cls(a, x_end, float(geometry.s_of_x_cubic(a, np.array([x_end]))[0]))

    def station(self, x, y) -> np.ndarray:
        """Station s (arc length from the entrance portal, m) of tunnel-frame points."""
        s, _ = geometry.tunnel_to_road(self, x, y)
        return s

    def heading(self, s) -> np.ndarray:
        """Road heading at station s, radians CCW from +x."""
        _, _, h = geometry.centerline_at_s(self, s)
        return h


def in_region(s, s_radar: float, direction: float, sensing_m: Sequence[float],
              length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """THE region rule of the run directory.

    ``ds`` = distance from the radar along the road in its look direction,
    (s - s_radar) * direction, m; in the region when near <= ds <= far
    (``sensing_m``) AND the station is inside the tunnel, 0 <= s <= length_m.

    Returns (ds, in_region), arrays shaped like ``s``.
    """
    s = np.asarray(s)
    ds = (s - s_radar) * direction
    lo, hi = sensing_m
    return ds, (ds >= lo) & (ds <= hi) & (s >= 0) & (s <= length_m)


@dataclass(frozen=True)
class Region:
    """A radar's sensing region on a road: its station, look direction (+1 / -1
    along s) and (near, far) sensing range, m."""

    road: Road
    s_radar: float
    direction: float
    sensing_m: tuple[float, float]

    @classmethod
    def facing(cls, road: Road, x: float, y: float, yaw: float,
               sensing_m: Sequence[float]) -> "Region":
        """The region of a radar at tunnel-frame (x, y), m, looking along ``yaw`` (rad):
        its station is that of its foot point, its direction the sign of the look
        along the road heading there."""
        s, _ = geometry.tunnel_to_road(road, x, y)
        _, _, h = geometry.centerline_at_s(road, float(s))
        direction = 1.0 if math.cos(yaw - float(h)) >= 0 else -1.0
        return cls(road, float(s), direction, (float(sensing_m[0]), float(sensing_m[1])))

    @classmethod
    def of_scenario(cls, scn) -> "Region":
        """The twin's truth: the true tunnel and the true radar pose of a Scenario."""
        pose = scn.radar_pose
        return cls.facing(Road.of_spec(scn.tunnel), pose.x, pose.y, pose.yaw,
                          scn.algorithm.sensing_m)

    @classmethod
    def of_detector(cls, params) -> "Region":
        """A detector's belief (detector.DetectorParams): its tunnel, radar, sensing."""
        r = params.radar
        return cls.facing(Road.of_detector(params.tunnel), r.x, r.y, r.yaw,
                          params.algorithm.sensing_m)

    def at(self, s) -> tuple[np.ndarray, np.ndarray]:
        """(ds, in_region) of stations s (m), by :func:`in_region`."""
        return in_region(s, self.s_radar, self.direction, self.sensing_m, self.road.length_m)

    def footprint(self, n_right: float, n_left: float, num: int = 200) -> np.ndarray:
        """The region's outline in the tunnel frame, (k, 2) x, y, closed: its stations
        (near..far from the radar in its look direction, inside the tunnel, as
        :func:`in_region` has them) between the lateral offsets ``n_right`` and
        ``n_left`` (m, left positive). (0, 2) when no station of it is in the tunnel."""
        near, far = self.sensing_m
        a, b = sorted((self.s_radar + self.direction * near, self.s_radar + self.direction * far))
        a, b = max(a, 0.0), min(b, self.road.length_m)
        if not a < b:
            return np.zeros((0, 2))
        s = np.linspace(a, b, num)
        right = np.column_stack(geometry.road_to_tunnel(self.road, s, np.full_like(s, n_right)))
        left = np.column_stack(geometry.road_to_tunnel(self.road, s, np.full_like(s, n_left)))
        return np.vstack([right, left[::-1], right[:1]])


# -- records and the table builders ---------------------------------------------------


@dataclass(frozen=True)
class FrameRecord:
    """What one frame of the loop leaves for the tables.

    Attributes:
        frame: frame index; t: time, s.
        first_point: row, in the run's points table, of this frame's first point.
        results: per method, in table order, its detector.FrameResult for the frame
            (is_ghost and corrected per point, tracks).
        points: POINT_DTYPE, the radar's points (None for a recorded log).
        vehicles: VEHICLE_STATE_DTYPE, the truth (None for a recorded log).
        visible_fraction, occluded, occluded_by: (V,) per vehicle, from the radar frame.
    """

    frame: int
    t: float
    first_point: int
    results: Mapping[str, Any]
    points: np.ndarray | None = None
    vehicles: np.ndarray | None = None
    visible_fraction: np.ndarray | None = None
    occluded: np.ndarray | None = None
    occluded_by: np.ndarray | None = None


def ghost_points(st: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Per vehicle of st, how many reported points of order >= 2 it made."""
    if len(st) == 0:
        return np.zeros(0, int)
    ids, n = np.unique(p["vehicle_id"][p["order"] >= 2], return_counts=True)
    if len(ids) == 0:
        return np.zeros(len(st), int)
    pos = np.clip(np.searchsorted(ids, st["id"]), 0, len(ids) - 1)
    return np.where(ids[pos] == st["id"], n[pos], 0)


def _truth_rows(rec: FrameRecord, region: Region) -> dict:
    # per frame, as the geometry's Newton iterations stop on the whole array
    st = rec.vehicles
    ds, inr = region.at(st["s"])
    rh = region.road.heading(st["s"])
    n = len(st)
    return {"frame": np.full(n, rec.frame), "t": np.full(n, rec.t),
            "vehicle_id": st["id"].astype(str), "vclass": st["vclass"].astype(str),
            "x": st["x"], "y": st["y"], "heading": st["heading"],
            "road_heading": np.asarray(rh, float).reshape(n), "s": st["s"], "n": st["n"],
            "ds": ds, "length": st["length"], "width": st["width"], "height": st["height"],
            "speed": st["speed"], "visible_fraction": rec.visible_fraction,
            "occluded": rec.occluded,
            "occluded_by": (np.asarray(rec.occluded_by, dtype=object) if rec.occluded_by is not None
                            else np.where(rec.occluded, "unknown", "").astype(object)),
            "in_region": inr,
            "ghost_points": ghost_points(st, rec.points)}


def truth_table(records: Sequence[FrameRecord], region: Region) -> pd.DataFrame:
    """truth.parquet's rows of a block: one per vehicle and frame."""
    if not records:
        return _empty("truth")
    rows = [_truth_rows(r, region) for r in records]
    return pd.DataFrame({c: np.concatenate([r[c] for r in rows]) for c in SCHEMAS["truth"].names})


def points_table(records: Sequence[FrameRecord]) -> pd.DataFrame:
    """points.parquet's rows of a block, indexed by their row in the whole run."""
    first = records[0].first_point if records else 0
    pts = [r.points for r in records]
    allp = np.concatenate(pts) if pts else np.zeros(0, POINT_DTYPE)
    frame = np.concatenate([np.full(len(p), r.frame) for r, p in zip(records, pts)]) \
        if pts else np.zeros(0, int)
    t = np.concatenate([np.full(len(p), r.t) for r, p in zip(records, pts)]) \
        if pts else np.zeros(0)
    df = pd.DataFrame({"frame": frame, "t": t, **{c: allp[c] for c in _POINT_COLUMNS}},
                      index=pd.RangeIndex(first, first + len(allp)))
    df["vehicle_id"] = df["vehicle_id"].astype(str)
    return df


def _methods(records: Sequence[FrameRecord]) -> list[str]:
    return list(records[0].results) if records else []


def _corrections_of(method: str, records: Sequence[FrameRecord]) -> pd.DataFrame:
    res = [r.results[method] for r in records]
    if sum(len(x.is_ghost) for x in res) == 0:
        return _empty("corrections")
    frame = np.concatenate([np.full(len(x.is_ghost), r.frame) for r, x in zip(records, res)])
    point = np.concatenate([r.first_point + np.arange(len(x.is_ghost))
                            for r, x in zip(records, res)])
    ghost = np.concatenate([x.is_ghost for x in res])
    corr = np.concatenate([x.corrected for x in res])
    return pd.DataFrame({"method": method, "frame": frame, "point": point, "is_ghost": ghost,
                         "cx": corr[:, 0], "cy": corr[:, 1]})


def corrections_table(records: Sequence[FrameRecord]) -> pd.DataFrame:
    """corrections.parquet's rows of a block: per method (in the records' order), per
    point; ``point`` is the row of points.parquet."""
    parts = [_corrections_of(m, records) for m in _methods(records)]
    return pd.concat(parts, ignore_index=True) if parts else _empty("corrections")


def _detections_of(method: str, records: Sequence[FrameRecord], region: Region) -> pd.DataFrame:
    with_tracks = [(r, r.results[method].tracks) for r in records
                   if len(r.results[method].tracks)]
    if not with_tracks:
        return _empty("detections")
    tr = np.concatenate([x for _, x in with_tracks])
    frame = np.concatenate([np.full(len(x), r.frame) for r, x in with_tracks])
    t = np.concatenate([np.full(len(x), r.t) for r, x in with_tracks])
    s = region.road.station(tr["x"], tr["y"])
    ds, inr = region.at(s)
    return pd.DataFrame({"method": method, "frame": frame, "t": t,
                         **{c: tr[c] for c in ("track_id", "x", "y", "vx", "vy")},
                         "s": s, "ds": ds, "in_region": inr})


def detections_table(records: Sequence[FrameRecord], region: Region) -> pd.DataFrame:
    """detections.parquet's rows of a block: per method, track and frame, with the
    station s, ds and in_region of ``region``."""
    parts = [_detections_of(m, records, region) for m in _methods(records)]
    return pd.concat(parts, ignore_index=True) if parts else _empty("detections")


def block_tables(records: Sequence[FrameRecord], region: Region):
    """The four tables (TABLES order) of a block of frames of the twin."""
    return (truth_table(records, region), points_table(records), corrections_table(records),
            detections_table(records, region))


# -- writing, landing, reading ---------------------------------------------------------


class BlockWriter:
    """Parquet files of a run in ``folder``, one row group per block of frames; every
    block is checked against SCHEMAS (column names and order) and cast to it."""

    def __init__(self, folder: Path):
        self.folder, self.writers, self.schemas = Path(folder), {}, {}

    def write(self, name: str, df: pd.DataFrame) -> None:
        schema = SCHEMAS[name]
        if list(df.columns) != schema.names:
            raise ValueError(f"{name}: columns {list(df.columns)} are not the run directory's "
                             f"{schema.names}")
        table = pa.Table.from_pandas(df, preserve_index=False)
        if name not in self.writers:
            # the contract's types, with this block's pandas metadata (dtypes read back)
            self.schemas[name] = schema.with_metadata(table.schema.metadata)
            self.writers[name] = pq.ParquetWriter(self.folder / f"{name}.parquet",
                                                  self.schemas[name])
        self.writers[name].write_table(table.cast(self.schemas[name]))

    def close(self) -> None:
        for w in self.writers.values():
            w.close()
        self.writers = {}


@contextmanager
def staging(out: Path | None) -> Iterator[Path]:
    """A fresh ``.writing-*`` folder inside ``out`` (created if missing), or in the
    system's temp folder without one; removed on exit, whatever happens (and ``out``
    too, if this created it and nothing landed in it)."""
    created = out is not None and not Path(out).exists()
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=out))
    try:
        yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        if created and not any(Path(out).iterdir()):
            Path(out).rmdir()      # a failed first run leaves no empty --out behind


class OutDirError(ValueError):
    """An output folder that cannot take a run: a file, or one holding other things."""


def check_folder(out: str | Path) -> bool:
    """OutDirError (one line) if ``out``, or the nearest existing path above it, is
    not a folder: nothing could be written there. True when ``out`` exists."""
    out = Path(out)
    existing = next((p for p in (out, *out.parents) if p.exists() or p.is_symlink()), None)
    if existing is not None and not existing.is_dir():
        what = "is a file" if existing == out else f"is below {existing}, which is a file"
        raise OutDirError(f"--out {out} {what}, not a folder")
    return existing == out


def check_out(out: str | Path, force: bool = False) -> bool:
    """Before any work: may a run directory be written to ``out``? True when it holds
    an earlier run that will be replaced (only with ``force``), False when it is new
    or empty (leftover ``.writing-*`` staging folders do not count). OutDirError, one
    line naming the folder, when ``out`` (or the nearest existing folder above it) is
    a file, when it holds anything that is not a run's (never deleted, even with
    ``force``), or when it holds an earlier run and ``force`` is not given."""
    out = Path(out)
    if not check_folder(out):
        return False
    entries = [e.name for e in out.iterdir() if not e.name.startswith(STAGING_PREFIX)]
    if not entries:
        return False
    ours = {SUMMARY, *RUN_EXTRAS, *(f"{n}.parquet" for n in TABLES)}
    other = sorted(n for n in entries if n not in ours
                   and not (n == SUMO_DIR and is_run_sumo_dir(out / n)))
    if other:
        shown = ", ".join(other[:3]) + (", ..." if len(other) > 3 else "")
        raise OutDirError(f"--out {out} holds files that are not a run's ({shown}); write a run "
                          f"to a new or empty folder")
    if not force:
        raise OutDirError(f"--out {out} already holds a run; add --force to replace it, or "
                          f"choose another folder")
    return True


def check_target(out: Path, names: Sequence[str]) -> None:
    """Refuse (ValueError) to land ``names`` where other tables of the contract lie:
    they would stand beside the new summary.json as if from the same run."""
    other = [f"{n}.parquet" for n in TABLES
             if n not in names and (Path(out) / f"{n}.parquet").exists()]
    if other:
        raise ValueError(f"{out} holds {', '.join(other)} of another run; write to another "
                         f"folder")


def land(tmp: Path, out: Path, names: Sequence[str], summary: dict,
         folders: Sequence[str] = ()) -> None:
    """Move the finished tables ``names`` (and the ``folders``: a run's :data:`SUMO_DIR`)
    from ``tmp`` into ``out``, summary.json last: the old summary.json goes first
    (with the old run's RUN_EXTRAS and its folders of those names, which would
    otherwise stand beside the new run; a folder of that name holding anything but a
    run's files is refused, before anything moves), then the tables and folders are
    renamed in one by one, then the new summary. A folder with a summary.json is
    complete and holds one run."""
    tmp, out = Path(tmp), Path(out)
    check_target(out, names)
    for folder in folders:        # only a run's own folder is ever replaced (deleted)
        if (out / folder).exists() and not is_run_sumo_dir(out / folder):
            raise ValueError(f"{out / folder} is not a run's {folder}/ folder (it holds other "
                             f"files); write the run to another folder")
    (tmp / SUMMARY).write_text(json.dumps(summary, indent=2, allow_nan=False))
    for stale in (SUMMARY, *RUN_EXTRAS):
        (out / stale).unlink(missing_ok=True)
    for folder in folders:
        if (out / folder).is_dir():
            shutil.rmtree(out / folder)
    for name in names:
        os.replace(tmp / f"{name}.parquet", out / f"{name}.parquet")
    for folder in folders:
        os.replace(tmp / folder, out / folder)
    os.replace(tmp / SUMMARY, out / SUMMARY)


def frame_times(n_frames: int, *tables: pd.DataFrame | None, rate_hz: float = 10.0
                ) -> np.ndarray:
    """t (s) of frames 0 .. n_frames - 1 from the tables' (frame, t) pairs: a frame's own
    t where a table has a row of it, linearly interpolated between and extrapolated
    beyond them (at ``rate_hz`` from a single pair); with no rows at all, the loop's
    clock, (frame + 1) / rate_hz (frame k is the state after k + 1 steps)."""
    frames = np.arange(n_frames, dtype=float)
    pairs = [df[["frame", "t"]] for df in tables if df is not None and len(df) and "t" in df]
    if not pairs:
        return (frames + 1.0) / rate_hz
    ft = pd.concat(pairs).drop_duplicates("frame").sort_values("frame")
    xp, fp = ft["frame"].to_numpy(float), ft["t"].to_numpy(float)
    if len(ft) == 1:
        return fp[0] + (frames - xp[0]) / rate_hz
    out = np.interp(frames, xp, fp)
    lo, hi = frames < xp[0], frames > xp[-1]
    out[lo] = fp[0] + (frames[lo] - xp[0]) * (fp[1] - fp[0]) / (xp[1] - xp[0])
    out[hi] = fp[-1] + (frames[hi] - xp[-1]) * (fp[-1] - fp[-2]) / (xp[-1] - xp[-2])
    return out


def spec_of_summary(summary: dict):
    """The true tunnel (sumo_networks TunnelSpec) of a run's summary.json."""
    from sumo_networks import TunnelSpec

    return TunnelSpec.from_dict({k: v for k, v in summary["tunnel"].items() if k != "x_end"})


def load_run(run_dir: str | Path):
    """Read a run directory back: (summary, truth, points, corrections, detections)."""
    d = Path(run_dir)
    if not (d / SUMMARY).exists():
        raise ValueError(f"{d} is not a complete run directory (no summary.json)")
    missing = [f"{n}.parquet" for n in TABLES if not (d / f"{n}.parquet").exists()]
    if missing:
        raise ValueError(f"{d} is not a run directory of tunnel-twin run (no {', '.join(missing)})")
    summary = json.loads((d / SUMMARY).read_text())
    return (summary, *(pd.read_parquet(d / f"{n}.parquet") for n in TABLES))
