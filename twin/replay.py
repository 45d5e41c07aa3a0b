"""A scrubbable 3D replay of a run directory: a Rerun recording (.rrd).

``tunnel-twin replay RUN_DIR`` (and ``tunnel-twin run --plots``) write one; the
Rerun viewer (``rerun replay.rrd``, shipped with rerun-sdk) plays it on the
simulation timeline. Everything is in the tunnel frame (x along the tunnel, y
left, z up, metres; docs/data-contract.md):

=============================  ===========================================================
entity                         what
=============================  ===========================================================
``tunnel/mesh``                the radar's wall facets (radar_model.surface), translucent
``tunnel/road``                the road surface facets, translucent
``tunnel/wireframe``           the outline of every wall facet
``tunnel/lanes``               the drivable boundary and lane lines at road level
``radar/sensor``               the radar pose (Transform3D), its axes and a small box
``radar/fov``                  the field of view (azimuth FoV, min to max range) at its height
``truth/boxes``                the vehicles' boxes, class 0 visible, 1 occluded
``radar/points``               the published points, class id 10 * order + type
``methods/<m>/corrected``      method m's corrected positions of the points it flagged ghost
``methods/<m>/tracks``         method m's confirmed tracks (labels: track id)
``methods/<m>/trails``         each track's last TRAIL_FRAMES positions, a line strip
``legend``                     the colour legend (markdown)
=============================  ===========================================================

A default blueprint lays out one 3D view (the eye behind and above the radar, along
its boresight) and the legend beside it; the viewer's own layout tools change it.

Per-frame entities are logged for every frame (an empty frame clears the last
one, so scrubbing never shows a stale frame) on two timelines: ``frame`` (the
run's frame index) and ``sim_time`` (the simulation time of the frame, s). The
columnar API (``send_columns``) logs them in blocks of BLOCK_FRAMES frames, so a
long run costs neither a Python loop per frame nor all frames in memory at once
inside the SDK.

Points are 2D: they are drawn at the fixed height POINT_Z_M (inside a car's box,
above the road surface), as are corrected points and tracks.

rerun is imported here only (a 0.5 s import), never by the CLI at start-up.
"""

from __future__ import annotations

import math
import os
import uuid
from pathlib import Path

import numpy as np
import pandas as pd

#: height at which the 2D points, corrected points and tracks are drawn, m
POINT_Z_M = 0.5
#: frames of history in a track's trail (methods/<m>/trails): 1 s at 10 Hz
TRAIL_FRAMES = 10
#: frames per send_columns call
BLOCK_FRAMES = 2000
#: the application id of the recordings (the viewer groups recordings by it)
APPLICATION_ID = "tunnel-twin"
#: the default file name, in the run directory
DEFAULT_NAME = "replay.rrd"

#: class ids of the points: 10 * order + type (docs/data-contract.md, ghost labels)
POINT_CLASSES = {
    0: ("clutter (order 0)", (150, 150, 150)),
    10: ("direct (order 1)", (230, 40, 40)),
    21: ("ghost, order 2 type 1: last bounce on the vehicle", (255, 150, 0)),
    22: ("ghost, order 2 type 2: last bounce on the wall", (0, 200, 230)),
    32: ("ghost, order 3 type 2: mirror image", (150, 100, 255)),
}
#: class ids of the truth boxes (purple as in twin.plots' bird's-eye view)
BOX_VISIBLE, BOX_OCCLUDED = 0, 1
BOX_CLASSES = {BOX_VISIBLE: ("visible", (0, 170, 0)), BOX_OCCLUDED: ("occluded", (150, 0, 170))}
def method_rgb(method: str) -> tuple[int, int, int]:
    """A method's colour as in every plot (twin.plots.method_color), 0-255 RGB."""
    from matplotlib.colors import to_rgb

    from .plots import method_color

    return tuple(int(round(255 * c)) for c in to_rgb(method_color(method)))


class ReplayError(ValueError):
    """Bad input to :func:`record` (one line, naming the option or the folder)."""


def point_class(order, type_) -> np.ndarray:
    """The class id of points of path ``order`` and ``type``: 10 * order + type."""
    return 10 * np.asarray(order, dtype=np.int64) + np.asarray(type_, dtype=np.int64)


def check_out(out: str | Path) -> Path:
    """ReplayError (one line) unless ``out`` is an .rrd path in an existing folder that
    is not itself a folder."""
    out = Path(out)
    if out.is_dir():
        raise ReplayError(f"--out {out} is a folder; give a file name ending in .rrd")
    if out.suffix != ".rrd":
        raise ReplayError(f"--out {out}: must end in .rrd (the viewer reads Rerun recordings)")
    if not out.parent.is_dir():
        raise ReplayError(f"--out {out}: folder {out.parent} does not exist (it is not created)")
    return out


def run_methods(summary: dict, corrections: pd.DataFrame, detections: pd.DataFrame) -> list[str]:
    """The methods of a run: the summary's order, then any only in the tables."""
    names = list(summary.get("methods", {}))
    for m in (*corrections["method"].unique(), *detections["method"].unique()):
        if m not in names:
            names.append(str(m))
    return names


def check_methods(methods, allowed: list[str]) -> list[str]:
    """``methods`` (None: all ``allowed``) checked against the run's methods."""
    if methods is None:
        return list(allowed)
    methods = list(methods)
    if not methods:
        raise ReplayError(f"--methods is empty; allowed: {', '.join(allowed)}")
    bad = [m for m in methods if m not in allowed]
    if bad:
        from detector.params import nearest_name

        raise ReplayError(f"--methods: unknown method {bad[0]!r}{nearest_name(bad[0], allowed)}; "
                          f"this run has: {', '.join(allowed)}")
    return list(dict.fromkeys(methods))


def _log_static(rr, rec, summary: dict) -> None:
    """The tunnel, the lanes, the radar and its field of view, the legends."""
    from radar_model.surface import build_facets
    from sumo_networks import geometry

    from .rundir import spec_of_summary

    spec = spec_of_summary(summary)
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    fac = build_facets(spec, road=True)
    mesh = fac.to_trimesh()
    road = mesh.face_attributes["sector"] < 0
    for name, faces, rgba in (("mesh", ~road, (170, 170, 185, 60)), ("road", road, (90, 90, 90, 90))):
        rec.log(f"tunnel/{name}", rr.Mesh3D(
            vertex_positions=mesh.vertices, triangle_indices=mesh.faces[faces],
            vertex_normals=mesh.vertex_normals, albedo_factor=rgba), static=True)
    # wireframe: the outline of every wall facet
    walls = fac.corners()[fac.sector >= 0]
    rec.log("tunnel/wireframe", rr.LineStrips3D(np.concatenate([walls, walls[:, :1]], axis=1),
                                                colors=(200, 200, 210), radii=0.03), static=True)
    s = np.arange(-spec.approach_m, spec.length_m + spec.departure_m + 1.0, 2.0)
    half = spec.road_width_m / 2
    lines = [np.column_stack([*geometry.road_to_tunnel(spec, s, np.full_like(s, n)),
                              np.full_like(s, 0.02)])
             for n in np.linspace(-half, half, spec.lanes + 1)]
    rec.log("tunnel/lanes", rr.LineStrips3D(lines, colors=(240, 240, 240), radii=0.05),
            static=True)

    pose, radar = summary["radar_pose"], summary.get("radar_spec", {})
    xyz = np.array([pose["x"], pose["y"], pose["z"]], dtype=float)
    rec.log("radar/sensor", rr.Transform3D(
        translation=xyz, rotation_axis_angle=rr.RotationAxisAngle(axis=(0, 0, 1),
                                                                  radians=float(pose["yaw"]))),
        rr.TransformAxes3D(3.0),
        rr.Boxes3D(half_sizes=[(0.1, 0.2, 0.1)], colors=(255, 255, 255), labels=["radar"]),
        static=True)
    rec.log("radar/fov", rr.LineStrips3D([fov_fan(pose, radar)], colors=(255, 255, 0),
                                         radii=0.08, labels=["field of view"]), static=True)
    rec.log("radar/points", rr.AnnotationContext(
        [rr.AnnotationInfo(id=k, label=lab, color=c) for k, (lab, c) in POINT_CLASSES.items()]),
        static=True)
    rec.log("truth/boxes", rr.AnnotationContext(
        [rr.AnnotationInfo(id=k, label=lab, color=c) for k, (lab, c) in BOX_CLASSES.items()]),
        static=True)


#: names of the colours above, for the legend
COLOR_NAMES = {(150, 150, 150): "grey", (230, 40, 40): "red", (255, 150, 0): "orange",
               (0, 200, 230): "cyan", (150, 100, 255): "violet", (0, 170, 0): "green",
               (150, 0, 170): "purple"}


def _hex(rgb) -> str:
    return f"{COLOR_NAMES.get(tuple(rgb), '')} #%02x%02x%02x".strip() % tuple(rgb)


def legend(methods: list[str]) -> str:
    """The colour legend (markdown) of the points, the boxes and the methods."""
    rows = ["| colour | class | what |", "|---|---|---|"]
    rows += [f"| {_hex(c)} | {k} | {lab} |" for k, (lab, c) in POINT_CLASSES.items()]
    rows += [f"| {_hex(c)} | box {k} | {lab} vehicle |" for k, (lab, c) in BOX_CLASSES.items()]
    rows += [f"| {_hex(method_rgb(m))} | | {m}: corrected points, tracks, trails |"
             for m in methods]
    return ("# tunnel-twin replay\n\nRadar points: class id = 10 x order + type "
            "(docs/data-contract.md).\n\n" + "\n".join(rows) + "\n")


def _blueprint(pose: dict):
    """One 3D view of everything, the eye behind and above the radar looking along its
    boresight, and the legend beside it."""
    import rerun.blueprint as rrb

    look = np.array([math.cos(pose["yaw"]), math.sin(pose["yaw"]), 0.0])
    xyz = np.array([pose["x"], pose["y"], pose["z"]], dtype=float)
    eye = rrb.EyeControls3D(position=xyz - 25.0 * look + [0, 0, 12.0],
                            look_target=xyz + 120.0 * look - [0, 0, xyz[2]], eye_up=(0, 0, 1))
    return rrb.Blueprint(rrb.Horizontal(
        rrb.Spatial3DView(origin="/", contents=["+ /**", "- /legend"], name="tunnel",
                          eye_controls=eye),
        rrb.TextDocumentView(origin="/legend", name="legend"), column_shares=[5, 1]))


def fov_fan(pose: dict, radar: dict, n_arc: int = 33) -> np.ndarray:
    """The field of view as one closed line strip in the horizontal plane at the
    radar's height: the min-range arc, the far edge, the max-range arc back, (n, 3)."""
    fov = float(radar.get("azimuth_fov_rad", math.radians(18.0)))
    r0, r1 = float(radar.get("min_range_m", 0.0)), float(radar.get("max_range_m", 400.0))
    az = float(pose["yaw"]) + np.linspace(-fov / 2, fov / 2, n_arc)
    r = np.concatenate([np.full(n_arc, r0), np.full(n_arc, r1), [r0]])
    a = np.concatenate([az, az[::-1], az[:1]])
    return np.column_stack([pose["x"] + r * np.cos(a), pose["y"] + r * np.sin(a),
                            np.full(len(a), float(pose["z"]))])


def _send_per_frame(rr, rec, path: str, df: pd.DataFrame, n_frames: int, times: np.ndarray,
                    columns) -> None:
    """Log ``df`` (rows with a ``frame`` column) as one row of ``path`` per frame
    0..n_frames-1, frames without rows empty, BLOCK_FRAMES at a time. ``columns(rows)``
    turns a slice of the rows into unpartitioned ComponentColumnLists."""
    df = df.iloc[np.argsort(df["frame"].to_numpy(), kind="stable")]
    counts = np.bincount(df["frame"].to_numpy(np.int64), minlength=n_frames)[:n_frames]
    offsets = np.concatenate([[0], np.cumsum(counts)])
    for b in range(0, n_frames, BLOCK_FRAMES):
        e = min(b + BLOCK_FRAMES, n_frames)
        rows = df.iloc[offsets[b]:offsets[e]]
        lengths = counts[b:e]
        frames = np.arange(b, e)
        rec.send_columns(path, indexes=[rr.TimeColumn("frame", sequence=frames),
                                        rr.TimeColumn("sim_time", duration=times[b:e])],
                         columns=[c for cl in columns(rows) for c in cl.partition(lengths)])


def _at(rows: pd.DataFrame, x: str = "x", y: str = "y") -> np.ndarray:
    return np.column_stack([rows[x].to_numpy(float), rows[y].to_numpy(float),
                            np.full(len(rows), POINT_Z_M)])


def record(run_dir: str | Path, out_path: str | Path | None = None, methods=None,
           max_s: float | None = None) -> Path:
    """Write the Rerun recording of the run directory ``run_dir`` to ``out_path``
    (default RUN_DIR/replay.rrd): every frame, or those of the first ``max_s``
    seconds; the corrected points and tracks of ``methods`` (default: all of the
    run's). Checks everything first (ReplayError, one line); the file appears only
    when complete (written beside it, then renamed). Returns its path."""
    from .rundir import STAGING_PREFIX, frame_times, load_run

    if max_s is not None and not (max_s > 0 and math.isfinite(max_s)):
        raise ReplayError(f"--max-s must be a number of seconds > 0, got {max_s}")
    run_dir = Path(run_dir)
    out = check_out(run_dir / DEFAULT_NAME if out_path is None else out_path)
    try:
        summary, truth, points, corrections, detections = load_run(run_dir)
    except ValueError as exc:                   # not a (complete) run directory
        raise ReplayError(str(exc)) from None
    chosen = check_methods(methods, run_methods(summary, corrections, detections))
    rate = float(summary.get("radar_spec", {}).get("frame_rate_hz", 10.0))
    n_frames = int(summary["frames"])
    times = frame_times(n_frames, truth, points, detections, rate_hz=rate)
    if max_s is not None:
        n_frames = int(np.searchsorted(times, max_s + 1e-9, side="right"))
        if n_frames == 0:
            raise ReplayError(f"--max-s {max_s:g} holds no frame: the first is at "
                              f"t = {times[0]:g} s")
        times = times[:n_frames]
    truth = truth[truth["frame"] < n_frames]
    points = points[points["frame"] < n_frames]

    import rerun as rr

    # written beside the target, renamed over it when complete: never a partial file
    # at ``out``, an earlier one kept if this one fails
    rec_id = str(uuid.uuid4())
    tmp = out.with_name(f"{STAGING_PREFIX}{out.name}.{rec_id}.tmp")   # check_out skips it
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=rec_id)
    try:
        rec.save(tmp, default_blueprint=_blueprint(summary["radar_pose"]))
        # strict: a value rerun cannot log raises here instead of a warning and a gap
        with rr.error_utils.catch_and_log_exceptions("tunnel-twin replay", strict=True):
            _log_static(rr, rec, summary)
            _log_frames(rr, rec, truth, points, corrections, detections, chosen, n_frames,
                        times)
        rec.flush()
        rec.disconnect()                  # closes the file: its footer is written
        os.replace(tmp, out)
    finally:
        rec.disconnect()
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def _log_frames(rr, rec, truth, points, corrections, detections, methods, n_frames, times):
    def boxes(rows):
        occ = rows["occluded"].to_numpy(bool)
        h = rows["heading"].to_numpy(float)
        size = rows[["length", "width", "height"]].to_numpy(float) / 2
        centre = np.column_stack([rows["x"].to_numpy(float), rows["y"].to_numpy(float),
                                  size[:, 2]])
        quat = np.column_stack([np.zeros((len(h), 2)), np.sin(h / 2), np.cos(h / 2)])
        labels = (rows["vehicle_id"].astype(str) + " " + rows["vclass"].astype(str)
                  + np.where(occ, " (occluded)", "")).tolist()
        return [rr.Boxes3D.columns(centers=centre, half_sizes=size, quaternions=quat,
                                   class_ids=np.where(occ, BOX_OCCLUDED, BOX_VISIBLE),
                                   labels=labels),
                rr.AnyValues.columns(visible_fraction=rows["visible_fraction"].to_numpy(float))]

    def radar_points(rows):
        return [rr.Points3D.columns(positions=_at(rows),
                                    class_ids=point_class(rows["order"], rows["type"])),
                rr.AnyValues.columns(snr_db=rows["snr_db"].to_numpy(float),
                                     v_d=rows["v_d"].to_numpy(float),
                                     order=rows["order"].to_numpy(np.int64),
                                     type=rows["type"].to_numpy(np.int64),
                                     vehicle_id=rows["vehicle_id"].astype(str).to_numpy())]

    rec.log("legend", rr.TextDocument(legend(methods), media_type=rr.MediaType.MARKDOWN),
            static=True)
    _send_per_frame(rr, rec, "truth/boxes", truth, n_frames, times, boxes)
    # the look of an entity, once (static: one value for all its instances at all times)
    rec.log("radar/points", rr.Points3D.from_fields(radii=0.25), static=True)
    _send_per_frame(rr, rec, "radar/points", points, n_frames, times, radar_points)
    for m in methods:
        color = method_rgb(m)
        part = rr.escape_entity_path_part(m)
        rec.log(f"methods/{part}/corrected", rr.Points3D.from_fields(colors=color, radii=0.2),
                static=True)
        rec.log(f"methods/{part}/tracks", rr.Points3D.from_fields(colors=color, radii=0.6),
                static=True)
        rec.log(f"methods/{part}/trails", rr.LineStrips3D.from_fields(colors=color, radii=0.1),
                static=True)
        c = corrections[(corrections["method"] == m) & corrections["is_ghost"]
                        & corrections["cx"].notna() & (corrections["frame"] < n_frames)]

        def corrected(rows):
            return [rr.Points3D.columns(positions=_at(rows, "cx", "cy")),
                    rr.AnyValues.columns(point=rows["point"].to_numpy(np.int64))]

        d = detections[(detections["method"] == m) & (detections["frame"] < n_frames)]

        def tracks(rows, m=m):
            return [rr.Points3D.columns(positions=_at(rows),
                                        labels=(f"{m} #" + rows["track_id"].astype(str)).tolist()),
                    rr.AnyValues.columns(track_id=rows["track_id"].to_numpy(np.int64),
                                         vx=rows["vx"].to_numpy(float),
                                         vy=rows["vy"].to_numpy(float))]

        xyz, start, stop = trail_windows(d)
        d = d.assign(trail_start=start, trail_stop=stop)

        def trail_strips(rows, xyz=xyz):
            strips = _strips(xyz, rows["trail_start"].to_numpy(), rows["trail_stop"].to_numpy(),
                             rr.components.LineStrip3DBatch._ARROW_DATATYPE)
            return [rr.LineStrips3D.columns(strips=strips)]

        _send_per_frame(rr, rec, f"methods/{part}/corrected", c, n_frames, times, corrected)
        _send_per_frame(rr, rec, f"methods/{part}/tracks", d, n_frames, times, tracks)
        _send_per_frame(rr, rec, f"methods/{part}/trails", d, n_frames, times, trail_strips)


def trail_windows(det: pd.DataFrame, n: int | None = None):
    """The trails of one method's detections ``det``: for each row, its track's
    positions over the last ``n`` frames (default TRAIL_FRAMES) up to the row's own
    are ``xyz[start:stop]``, oldest first. Returns (xyz (K, 3) at POINT_Z_M, start,
    stop), start and stop aligned with the rows of ``det``."""
    n = TRAIL_FRAMES if n is None else n
    tid = det["track_id"].to_numpy(np.int64)
    f = det["frame"].to_numpy(np.int64)
    order = np.lexsort((f, tid))                     # by track, then frame
    xyz = _at(det)[order]
    if not len(det):
        return xyz, np.zeros(0, np.int64), np.zeros(0, np.int64)
    # one sorted key per (track, frame): a row's window starts at the first key of its
    # track with frame > f - n (span > the largest frame + n keeps tracks apart)
    span = int(f.max()) + n + 1
    key = (tid[order] - tid.min()) * span + f[order]
    start, stop = np.zeros(len(det), np.int64), np.zeros(len(det), np.int64)
    start[order] = np.searchsorted(key, key - n + 1)
    stop[order] = np.arange(len(det)) + 1
    return xyz, start, stop


def _strips(xyz: np.ndarray, start: np.ndarray, stop: np.ndarray, arrow_type):
    """The line strips xyz[start[i]:stop[i]] as one Arrow list array of ``arrow_type``
    (rerun's LineStrip3D), built without a Python loop over the strips."""
    import pyarrow as pa

    lengths = stop - start
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
    idx = np.arange(offsets[-1]) - np.repeat(offsets[:-1], lengths) + np.repeat(start, lengths)
    values = pa.FixedSizeListArray.from_arrays(
        pa.array(xyz[idx].astype(np.float32).ravel()), type=arrow_type.value_type)
    return pa.ListArray.from_arrays(pa.array(offsets), values, type=arrow_type)
