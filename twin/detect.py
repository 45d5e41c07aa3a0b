"""Running a detector method on a points table (a real radar log or a twin run) and
writing corrections.parquet and detections.parquet (DESIGN.md's schema).

Input columns: ``frame`` (int) and/or ``t`` (s), ``x``, ``y`` (tunnel frame, m),
``v_d`` (m/s, negative approaching). Rows must be in time order; rows with a
non-finite x, y or v_d are dropped by the detector and counted.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np
import pandas as pd

import detector
from detector import DetectorParams

from .plugins import PluginAdapter
from .rundir import BlockWriter, Region, _empty, check_target, land, staging
from .scenario import plugin_name

REQUIRED = ("x", "y", "v_d")

#: largest |t| accepted, s (about 31,700 years: epoch seconds fit). Beyond it float64
#: cannot resolve a 10 Hz frame spacing finely (its ulp passes 1e-4 s at 1e12 s), and the
#: tracker's process noise grows as dt^4, which overflows a float for dt > ~1e77 s (t =
#: 1e300 was a traceback from filterpy's Q_discrete_white_noise).
MAX_ABS_T_S = 1e12

#: what ``tunnel-twin detect`` writes, beside its summary.json
TABLES_OF_DETECT = ("corrections", "detections")


#: Frame rate of a log without times (t = frame / rate), and the period of its trailing
#: empty frames when it has a single frame: the paper's radar, 10 Hz.
DEFAULT_FRAME_RATE_HZ = 10.0


def read_points(path: str | Path, frame_rate_hz: float = DEFAULT_FRAME_RATE_HZ) -> pd.DataFrame:
    """Read a points table (.parquet or .csv), validated (ValueError naming the column
    and row): it has rows, the columns exist and are numeric (not bool), ``frame``
    holds integers, |t| <= MAX_ABS_T_S, time never goes backwards. Adds whichever of
    ``frame``/``t`` is missing (t = frame / frame_rate_hz; frame = index of distinct t)."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"points file not found: {path}")
    if path.is_dir():
        raise ValueError(f"points file {path} is a folder, not a .parquet or .csv file")
    suffix = path.suffix.lower()
    if suffix not in (".parquet", ".csv"):
        raise ValueError(f"points file must be .parquet or .csv, got {path.name!r}")
    try:
        df = pd.read_parquet(path) if suffix == ".parquet" else pd.read_csv(path)
    except Exception as exc:  # pyarrow / pandas parser errors
        raise ValueError(f"{path}: could not parse the points table: {exc}") from None
    if len(df) == 0:
        # an error, not an empty result: a log without a single point is a failed export
        # far more often than a quiet road (and a run of 0 frames is an error too)
        raise ValueError(f"{path}: the points table has no rows (a header only); a log needs "
                         f"at least one point")
    missing = [c for c in REQUIRED if c not in df.columns]
    if "frame" not in df.columns and "t" not in df.columns:
        missing.append("frame or t")
    if missing:
        raise ValueError(f"{path}: missing column(s) {missing}; the table needs frame and/or t, "
                         f"and x, y, v_d (found: {list(df.columns)})")
    for c in [*REQUIRED, *(k for k in ("frame", "t") if k in df.columns)]:
        col = df[c]
        if pd.api.types.is_bool_dtype(col):      # a bool is not a number
            row = 0
        elif not pd.api.types.is_numeric_dtype(col):
            bad = (pd.to_numeric(col, errors="coerce").isna() & col.notna()).to_numpy()
            row = int(np.flatnonzero(bad)[0]) if bad.any() else 0
        else:
            continue
        raise ValueError(f"{path}: column {c!r} must be numeric (row {row}: {col.iloc[row]!r})")
    df = df.reset_index(drop=True)
    given = [c for c in ("frame", "t") if c in df.columns]
    if "frame" in given:
        v = df["frame"].to_numpy(dtype=float)
        bad = np.isfinite(v) & (v != np.round(v))
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise ValueError(f"{path}: column 'frame' must hold integers (row {row}: {float(v[row])!r})")
    if "t" not in df.columns:
        df["t"] = df["frame"].astype(float) / frame_rate_hz
    if "frame" not in df.columns:
        df["frame"] = pd.factorize(df["t"], sort=False)[0]
    for c in ("t", "frame"):
        v = df[c].to_numpy(dtype=float)
        if not np.isfinite(v).all():
            row = int(np.flatnonzero(~np.isfinite(v))[0])
            raise ValueError(f"{path}: column {c!r} is not finite at row {row}")
    t = df["t"].to_numpy(dtype=float)
    big = np.abs(t) > MAX_ABS_T_S
    if big.any():
        row = int(np.flatnonzero(big)[0])
        c = "t" if "t" in given else "frame"
        shown = df[c].iloc[row].item()
        raise ValueError(f"{path}: column {c!r} out of range at row {row} ({shown!r}): |t| "
                         f"must be <= {MAX_ABS_T_S:g} s")
    for c in ("t", "frame"):
        v = df[c].to_numpy(dtype=float)
        back = np.flatnonzero(np.diff(v) < 0)
        if len(back):
            r = int(back[0]) + 1
            raise ValueError(f"{path}: time goes backwards at row {r}: {c}={v[r]} after {v[r - 1]}")
    return df


#: frames per block of the detector's batch and per row group of corrections.parquet:
#: ~40k points of a sparse log, so memory stays flat however long the log is
BLOCK_FRAMES = 4096


def _frame_bounds(points: pd.DataFrame, max_fill: int, n_frames: int | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The frames of ``points`` (rows in time order): (bounds, number, t), frame k is
    rows bounds[k]:bounds[k + 1], numbered number[k] at time t[k]. Frame numbers the
    log skips are frames in which the radar reported nothing (found when array mode
    made such frames common: the run's tracker coasted through them, detect on its
    log did not see them): they are added as empty frames, their time interpolated
    linearly between the frames about them, at most ``max_fill`` per gap (after
    max_misses + 1 empty frames no track is left, so more change nothing). A log
    cannot show the empty frames after its last point: ``n_frames`` (the log's frame
    count, frames 0 .. n_frames - 1) adds them, at most ``max_fill``, one mean frame
    period of the log apart. A log numbered from distinct t (no frame column) has no
    gaps to see."""
    frames = points["frame"].to_numpy().astype(np.int64)
    ts = points["t"].to_numpy(dtype=float)
    starts = np.r_[0, np.flatnonzero(np.diff(frames)) + 1]
    num, t = frames[starts], ts[starts]
    gap = np.diff(num) - 1
    if len(gap) and gap.max() > 0:
        fill = np.minimum(gap, max_fill)
        extra = np.concatenate([num[i] + 1 + np.arange(fill[i])
                                for i in np.flatnonzero(fill > 0)])
        every = np.sort(np.concatenate([num, extra]))
        t = np.interp(every, num, t)
        t[np.searchsorted(every, num)] = ts[starts]          # the logged times exactly
        num = every
    if n_frames is not None and n_frames - 1 > num[-1]:
        period = ((t[-1] - t[0]) / (num[-1] - num[0]) if num[-1] > num[0]
                  else 1.0 / DEFAULT_FRAME_RATE_HZ)
        tail = num[-1] + 1 + np.arange(min(n_frames - 1 - num[-1], max_fill))
        t = np.r_[t, t[-1] + (tail - num[-1]) * period]
        num = np.r_[num, tail]
    bounds = np.r_[np.searchsorted(frames, num, side="left"), len(frames)]
    return bounds, num, t


def method_tables(points: pd.DataFrame, params: DetectorParams, method: str, region: Region,
                  bounds: tuple | None = None, plugin: str | None = None
                  ) -> Iterator[tuple[str, pd.DataFrame, int]]:
    """Run ``method`` over the whole log, block by block (:data:`BLOCK_FRAMES`).
    Yields ("corrections", rows of a block, non-finite points dropped in it) per
    block, then ("detections", all of the method's rows, 0) once: its stations s
    are computed on all its tracks at once, as the table builders of twin.rundir
    do (the geometry's Newton iterations stop on the whole array). ``point`` is the
    row of ``points``; s, ds, in_region follow the twin's rule (twin.rundir). With
    ``plugin`` (``module:Class``), that is run (twin.plugins), named ``method``."""
    det = detector.make(method, params) if plugin is None else PluginAdapter(plugin, params)
    if bounds is None:
        bounds = _frame_bounds(points, params.algorithm.max_misses + 1)
    bounds, frame_of, t_of = bounds                  # per frame: rows, number and time
    xyz = points[list(REQUIRED)].to_numpy(dtype=float)
    starts = bounds[:-1]
    tracks, n_tracks = [], []
    for f0 in range(0, len(starts), BLOCK_FRAMES):
        f1 = min(f0 + BLOCK_FRAMES, len(starts))
        p0, p1 = int(bounds[f0]), int(bounds[f1])
        res = det.process_frames(xyz[p0:p1], bounds[f0:f1 + 1] - p0, t_of[f0:f1])
        corr = pd.DataFrame({"method": method,
                             "frame": np.repeat(frame_of[f0:f1], np.diff(bounds[f0:f1 + 1])),
                             "point": np.arange(p0, p1, dtype=np.int64),
                             "is_ghost": res.is_ghost, "cx": res.corrected[:, 0],
                             "cy": res.corrected[:, 1]})
        tracks.append(res.tracks)
        n_tracks.append(res.n_tracks)
        yield "corrections", corr, int(res.dropped.sum())
    tr = np.concatenate(tracks) if tracks else np.zeros(0, detector.TRACK_DTYPE)
    per_frame = np.concatenate(n_tracks) if n_tracks else np.zeros(0, np.int64)
    yield "detections", detections_table(method, tr, per_frame, frame_of, t_of, region), 0


def detections_table(method: str, tracks: np.ndarray, per_frame, frame_of, t_of,
                     region: Region) -> pd.DataFrame:
    """detections.parquet's rows of one method: ``tracks`` (TRACK_DTYPE, every frame's
    one after the other, ``per_frame`` of them in frame ``frame_of`` at ``t_of``), their
    stations s computed on all at once, ds and in_region by the twin's rule."""
    if len(tracks) == 0:
        return _empty("detections")
    s = region.road.station(tracks["x"], tracks["y"])
    ds, inr = region.at(s)
    return pd.DataFrame({
        "method": method, "frame": np.repeat(frame_of, per_frame),
        "t": np.repeat(t_of, per_frame),
        **{c: tracks[c] for c in ("track_id", "x", "y", "vx", "vy")},
        "s": s, "ds": ds, "in_region": inr})


def _check_out(out: Path) -> None:
    """The output folder is a folder, or can be made one (no file on its path)."""
    for p in (out, *out.parents):
        if p.exists():
            if not p.is_dir():
                raise ValueError(f"output folder {out}: {p} is a file, not a folder")
            return


def detect_log(points_path, params: DetectorParams, methods, out_dir,
               n_frames: int | None = None, plugins=()) -> dict:
    """The ``tunnel-twin detect`` job: read, run every method, write corrections.parquet,
    detections.parquet and a small summary.json, landed like a run directory
    (twin.rundir.land: summary.json last; if anything fails, ``out_dir`` is left as
    it was, and is not created). Returns the summary.

    Method after method, the tables are streamed to the staging folder block by
    block (corrections) or once per method (detections), so memory holds the log,
    one block and one method's tracks, never every frame's results."""
    points = read_points(points_path)
    for m in methods:
        if m not in detector.METHODS:
            detector.make(m, params)  # raises the clear error
    methods = list(dict.fromkeys(methods))
    # (name, plugin spec or None) of everything that runs: the methods, then the plugins
    runs = [(m, None) for m in methods] + [(plugin_name(p), p) for p in dict.fromkeys(plugins)]
    names = [n for n, _ in runs]
    clash = sorted({n for n in names if names.count(n) > 1})
    if clash:
        raise ValueError(f"--plugin {clash[0]!r}: two detectors of one name (a method, or "
                         f"plugins of one class name in two modules); rename one")
    if not runs:
        raise ValueError("nothing to run: give --method and/or --plugin")
    out = Path(out_dir)
    _check_out(out)
    check_target(out, TABLES_OF_DETECT)
    region = Region.of_detector(params)
    if n_frames is not None and not (isinstance(n_frames, int) and not isinstance(n_frames, bool)
                                     and n_frames > int(points["frame"].max())):
        raise ValueError(f"n_frames (--frames) must be an integer above the log's last frame "
                         f"{int(points['frame'].max())}, got {n_frames!r}")
    bounds = _frame_bounds(points, params.algorithm.max_misses + 1, n_frames)
    logged = int(points["frame"].nunique())
    r = params.radar
    # what a bird's-eye plot of the output needs (twin.plots.log_scene): the log and
    # the detector's belief of the tunnel, radar and sensing region
    summary = {"points": int(len(points)), "frames": logged,
               "empty_frames_run": int(len(bounds[1]) - logged),
               "points_file": str(Path(points_path).resolve()),
               "tunnel": params.tunnel.to_dict(),
               "radar": {"x": r.x, "y": r.y, "z": r.z, "yaw": r.yaw},
               "sensing_m": list(params.algorithm.sensing_m), "methods": {}}
    existed = out.exists()
    try:
        with staging(out) as tmp:
            writer = BlockWriter(tmp)
            try:
                for m, plugin in runs:
                    dropped = ghosts = tracks = 0
                    for name, df, n_dropped in method_tables(points, params, m, region, bounds,
                                                             plugin):
                        writer.write(name, df)
                        if name == "corrections":
                            dropped += n_dropped
                            ghosts += int(df["is_ghost"].sum())
                        else:
                            tracks = df["track_id"].nunique() if len(df) else 0
                    summary["methods"][m] = {"dropped_non_finite": dropped, "ghosts": ghosts,
                                             "tracks": int(tracks)}
            finally:
                writer.close()
            land(tmp, out, TABLES_OF_DETECT, summary)
    except BaseException:
        if not existed and out.is_dir() and not any(out.iterdir()):
            out.rmdir()                       # made by staging: leave no trace
        raise
    return summary
