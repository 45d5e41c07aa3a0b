"""Plots of a run directory or of a ``tunnel-twin detect`` output (PNG) and an
animated bird's-eye replay (GIF).

Figures are :class:`matplotlib.figure.Figure` objects made directly, never through
pyplot: no backend is chosen or switched at import, nothing needs a display, and no
figure is left registered between plots (twin.report and twin.coverage build
theirs the same way). The ``*_figure`` functions build a figure without saving it
(tests read their Axes back); the others save it into the folder they are given,
through a temporary file renamed into place (an old plot is replaced only by a
finished one).

The bird's-eye window is computed from the radar pose and the sensing region
(:func:`window`): it holds the radar and the whole sensing stretch, 10 m of road
beyond, and the tunnel's full width; x and y are not drawn to the same scale (a
400 m stretch of a 10 m wide tunnel would be a line).
"""

from __future__ import annotations

import math
import os
import sys
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from sumo_networks import geometry

from .rundir import STAGING_PREFIX, SUMMARY, Region, Road, frame_times

#: a stable colour per method: the paper's, mmtunnel_plus and the oracles (twin.oracle);
#: any other name (a plugin) gets one of FALLBACK_COLORS by a hash of its name
COLORS = {"raw": "#888888", "ghost_removal": "#d9a400", "least_distance": "#6aa84f",
          "least_path_loss": "#3d85c6", "curve_model": "#8e7cc3", "mmtunnel": "#cc0000",
          "mmtunnel_plus": "#e377c2",
          "oracle": "#000000", "oracle_all": "#5b3a29", "oracle_height": "#17becf",
          "oracle_sector": "#ff7f0e", "oracle_resolution": "#2ca02c",
          "oracle_segment": "#1f3d7a", "oracle_cluster": "#bcbd22"}
#: matplotlib's tab10 without the hues COLORS already uses for the paper's methods
FALLBACK_COLORS = ("#1f77b4", "#9467bd", "#8c564b", "#7f7f7f", "#d62728", "#393b79",
                   "#637939", "#8c6d31", "#843c39", "#7b4173")

#: road beyond the radar and the sensing stretch shown by the bird's-eye window, m
WINDOW_MARGIN_M = 10.0
#: lateral room beside the tunnel wall in the window, m
WINDOW_PAD_M = 1.0
#: the replay's default length, simulated seconds (``plot --max-s``)
REPLAY_MAX_S = 60.0



def method_color(method: str) -> str:
    """The colour of ``method`` in every plot: COLORS, else a fallback picked by a CRC of
    the name (the same in every figure and every process, unlike hash())."""
    return COLORS.get(method) or FALLBACK_COLORS[zlib.crc32(method.encode()) % len(FALLBACK_COLORS)]


def subplots(figsize: tuple[float, float]) -> tuple[Figure, Axes]:
    """A figure of ``figsize`` (inches) with one axes, outside pyplot (headless; saved
    with the Agg renderer by ``fig.savefig``)."""
    fig = Figure(figsize=figsize)
    return fig, fig.add_subplot()


def no_data(ax: Axes, what: str = "no data") -> None:
    """Mark an Axes that has nothing to show: centred text, no ticks."""
    ax.text(0.5, 0.5, what, transform=ax.transAxes, ha="center", va="center",
            fontsize=12, color="#666666")
    ax.set_xticks([])
    ax.set_yticks([])


def mark_empty_bars(ax: Axes, xs, heights) -> None:
    """Say the bars that cannot be seen: "0" over a bar of height 0, "n/a" where there
    is no value (NaN), so a method that scored 0 is not taken for one not shown."""
    for x, v in zip(xs, heights):
        if not v > 0:
            ax.text(x, 0.01, "0" if v == 0 else "n/a", ha="center", va="bottom", fontsize=6,
                    rotation=90, color="#333333", transform=ax.get_xaxis_transform())


def save(fig: Figure, path: Path, dpi: int = 90) -> Path:
    """``fig`` saved to ``path`` through a temporary file beside it (renamed into place)."""
    path = Path(path)
    tmp = path.with_name(f"{STAGING_PREFIX}{path.name}")
    try:
        fig.savefig(tmp, dpi=dpi)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


# -- what a bird's-eye view draws -------------------------------------------------------


@dataclass(frozen=True)
class View:
    """The static part of a bird's-eye view: the road (twin.rundir.Road), the drivable
    lanes' lateral edges (right, left), the tunnel wall's offset at road level (None:
    unknown), the radar (x, y, yaw), its sensing region (near, far; m from the radar
    along the road in its look direction), its full azimuth field of view and maximum
    range (None: unknown)."""

    road: Road
    lane_edges: tuple[float, float]
    wall_half_m: float | None
    radar: tuple[float, float, float]
    sensing_m: tuple[float, float]
    fov_rad: float | None = None
    max_range_m: float | None = None

    @property
    def region(self) -> Region:
        x, y, yaw = self.radar
        return Region.facing(self.road, x, y, yaw, self.sensing_m)

    def stations(self, margin_m: float = WINDOW_MARGIN_M) -> tuple[float, float]:
        """(s_lo, s_hi): the stations from the radar over the whole sensing stretch,
        ``margin_m`` beyond either end."""
        reg = self.region
        ends = [reg.s_radar + reg.direction * d for d in (0.0, *self.sensing_m)]
        return min(ends) - margin_m, max(ends) + margin_m


def window(view: View, margin_m: float = WINDOW_MARGIN_M,
           pad_m: float = WINDOW_PAD_M) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) of the bird's-eye axes: the bounding box of the road between
    :meth:`View.stations` out to the tunnel wall (the lanes' edges when the wall is
    unknown), and of the radar, ``pad_m`` more on every side. Straight or curved,
    entrance (looking along +s) or exit radar (looking back)."""
    s_lo, s_hi = view.stations(margin_m)
    s = np.linspace(s_lo, s_hi, 401)
    half = max(abs(view.lane_edges[0]), abs(view.lane_edges[1]), view.wall_half_m or 0.0)
    xs, ys = [view.radar[0]], [view.radar[1]]
    for n in (-half, half):
        x, y = geometry.road_to_tunnel(view.road, s, np.full_like(s, n))
        xs.extend(x)
        ys.extend(y)
    return (float(min(xs)) - pad_m, float(max(xs)) + pad_m,
            float(min(ys)) - pad_m, float(max(ys)) + pad_m)


@dataclass
class Scene:
    """Everything a bird's-eye view draws of a run directory (kind "run") or of a
    ``tunnel-twin detect`` output (kind "log", no truth)."""

    kind: str
    name: str
    view: View
    methods: list[str]
    frames: int
    points: pd.DataFrame            # frame, x, y; index = the point's row (corrections' point)
    corrections: pd.DataFrame
    detections: pd.DataFrame
    truth: pd.DataFrame | None = None

    def times(self) -> np.ndarray:
        """t (s) of frames 0 .. frames - 1 (twin.rundir.frame_times of the tables)."""
        return frame_times(self.frames, self.truth, self.points, self.detections)

    def method(self, method: str | None) -> str:
        """``method``, checked against the scene's (ValueError, one line, naming them);
        None: mmtunnel if it ran, else the first method."""
        if not self.methods:
            raise ValueError(f"{self.name}: no detector method in the summary")
        if method is None:
            return "mmtunnel" if "mmtunnel" in self.methods else self.methods[0]
        if method not in self.methods:
            raise ValueError(f"--method {method!r} is not a method of this "
                             f"{'run' if self.kind == 'run' else 'detect output'}; "
                             f"its methods: {', '.join(self.methods)}")
        return method


def _run_sensing(summary: dict, truth: pd.DataFrame | None) -> tuple[float, float]:
    """The sensing region of a run: summary["sensing_m"] when recorded, else the
    detector's default (50, 350) m widened to every in-region truth row's ds (a run
    directory written before summary.json recorded [detector.algorithm] sensing_m)."""
    if summary.get("sensing_m"):
        near, far = summary["sensing_m"]
        return float(near), float(far)
    from detector import Algorithm

    near, far = Algorithm().sensing_m
    if truth is not None and len(truth) and truth["in_region"].any():
        ds = truth.loc[truth["in_region"], "ds"]
        near, far = min(near, float(ds.min())), max(far, float(ds.max()))
    return near, far


def run_scene(run_dir: str | Path) -> Scene:
    """The Scene of a run directory (twin.rundir.load_run)."""
    from .rundir import load_run, spec_of_summary

    summary, truth, points, corrections, detections = load_run(run_dir)
    spec = spec_of_summary(summary)
    pose, rs = summary["radar_pose"], summary.get("radar_spec", {})
    half = spec.lanes * spec.lane_width_m / 2
    view = View(Road.of_spec(spec), (-half, half), spec.floor_half_width_m,
                (pose["x"], pose["y"], pose["yaw"]), _run_sensing(summary, truth),
                rs.get("azimuth_fov_rad"), rs.get("max_range_m"))
    return Scene("run", summary["scenario"], view, list(summary["methods"]),
                 int(summary["frames"]), points, corrections, detections, truth)


#: what a detect output's summary.json must hold for its bird's-eye view
LOG_KEYS = ("points_file", "tunnel", "radar", "sensing_m")


def log_scene(out_dir: str | Path, note: Callable[[str], None] | None = None) -> Scene:
    """The Scene of a ``tunnel-twin detect`` output: its tables, and the points of the
    log it read (summary["points_file"]). A log that is gone, or no longer has the
    rows it had, is said in ``note`` and the points are left out (tracks only)."""
    import json

    from detector import DetectorTunnel

    from .detect import read_points

    d = Path(out_dir)
    summary = json.loads((d / SUMMARY).read_text())
    missing = [k for k in LOG_KEYS if k not in summary]
    if missing:
        raise ValueError(f"{d}: this detect output's summary.json lacks {', '.join(missing)} "
                         f"(written by an older tunnel-twin detect); run detect again")
    tunnel = DetectorTunnel.from_dict(summary["tunnel"])
    r = summary["radar"]
    wall = math.sqrt(max(tunnel.radius_m ** 2 - tunnel.center_height_m ** 2, 0.0))
    view = View(Road.of_detector(tunnel), tunnel.lane_edges, wall, (r["x"], r["y"], r["yaw"]),
                tuple(summary["sensing_m"]))
    name = f"log {Path(summary['points_file']).name}"
    points = pd.DataFrame({"frame": pd.Series(dtype="int64"), "t": pd.Series(dtype=float),
                           "x": pd.Series(dtype=float), "y": pd.Series(dtype=float)})
    try:
        got = read_points(summary["points_file"])
        if len(got) != summary["points"]:
            raise ValueError(f"it has {len(got)} rows, detect read {summary['points']}")
        points = got[["frame", "t", "x", "y"]]
    except ValueError as exc:
        (note or _stderr)(f"note: {name}: points not drawn ({' '.join(str(exc).split())})")
    corrections = pd.read_parquet(d / "corrections.parquet")
    detections = pd.read_parquet(d / "detections.parquet")
    frames = int(max(points["frame"].max() + 1 if len(points) else 0,
                     detections["frame"].max() + 1 if len(detections) else 0,
                     summary.get("frames", 0), 1))
    return Scene("log", name, view, list(summary["methods"]), frames, points, corrections,
                 detections)


def load_scene(path: str | Path) -> Scene:
    """A run directory's or a detect output's Scene (ValueError, one line, otherwise)."""
    d = Path(path)
    if not (d / SUMMARY).exists():
        raise ValueError(f"{d} is not a run directory or a detect output (no summary.json)")
    if (d / "truth.parquet").exists() or (d / "points.parquet").exists():
        return run_scene(d)
    if (d / "corrections.parquet").exists() and (d / "detections.parquet").exists():
        return log_scene(d)
    raise ValueError(f"{d} is not a run directory (tunnel-twin run) or a detect output "
                     f"(tunnel-twin detect): no truth.parquet or detections.parquet")


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr)


# -- drawing ----------------------------------------------------------------------------

_BOX = np.array([[-.5, -.5], [.5, -.5], [.5, .5], [-.5, .5], [-.5, -.5]])
_NONE = np.zeros((0, 2))
RADAR_COLOR = "#1155cc"


def _draw_static(ax: Axes, view: View) -> list:
    """Road, tunnel wall, portals, sensing region and the radar; returns legend proxies."""
    s_lo, s_hi = view.stations()
    s = np.linspace(s_lo, s_hi, 400)
    road = view.road
    for n in view.lane_edges:
        x, y = geometry.road_to_tunnel(road, s, np.full_like(s, n))
        ax.plot(x, y, color="k", lw=0.8)
    handles = [Line2D([], [], color="k", lw=0.8, label="lane edges")]
    inside = s[(s >= 0) & (s <= road.length_m)]
    if view.wall_half_m and len(inside):
        for n in (-view.wall_half_m, view.wall_half_m):
            x, y = geometry.road_to_tunnel(road, inside, np.full_like(inside, n))
            ax.plot(x, y, color="k", lw=0.6, ls=":")
        for sp in (0.0, road.length_m):
            if s_lo <= sp <= s_hi:
                x, y = geometry.road_to_tunnel(road, np.full(2, sp),
                                               np.array([-view.wall_half_m, view.wall_half_m]))
                ax.plot(x, y, color="k", lw=1.6)
        handles.append(Line2D([], [], color="k", lw=0.6, ls=":",
                              label="tunnel wall, portals (solid)"))
    near, far = view.sensing_m
    outline = view.region.footprint(*view.lane_edges)
    if len(outline):
        ax.fill(*outline.T, color="#fff2cc", zorder=0, lw=0)
        handles.append(Patch(color="#fff2cc", label=f"sensing region {near:g}-{far:g} m"))
    x, y, yaw = view.radar
    reach = view.max_range_m or far + 50.0
    ax.plot([x, x + reach * math.cos(yaw)], [y, y + reach * math.sin(yaw)],
            color=RADAR_COLOR, lw=0.8, ls="--")
    if view.fov_rad:
        for sgn in (-1, 1):
            a = yaw + sgn * view.fov_rad / 2
            ax.plot([x, x + reach * math.cos(a)], [y, y + reach * math.sin(a)],
                    color=RADAR_COLOR, lw=0.6, ls=":", alpha=0.6)
    ax.plot([x], [y], marker="D", ms=7, color=RADAR_COLOR, ls="none", zorder=5)
    handles.append(Line2D([], [], marker="D", ms=6, color=RADAR_COLOR, ls="--", lw=0.8,
                          label="radar, boresight" + (" and field of view" if view.fov_rad
                                                      else "")))
    return handles


class _Frame:
    """The changing artists of a bird's-eye view (created once, updated per frame):
    truth boxes (visible / occluded), points (normal / ghost by the method, or
    unlabelled when the method labels none), corrected points, tracks."""

    def __init__(self, ax: Axes, scene: Scene, method: str):
        self.scene, self.method = scene, method
        self.boxes = LineCollection([], colors="green", lw=1.2)
        self.occl = LineCollection([], colors="purple", lw=1.2)
        ax.add_collection(self.boxes)
        ax.add_collection(self.occl)
        self.normal = ax.scatter([], [], s=8, c="red", zorder=3)
        self.ghost = ax.scatter([], [], s=8, c="black", zorder=3)
        self.plain = ax.scatter([], [], s=8, c="#666666", zorder=3)
        self.moved = ax.scatter([], [], s=14, c="blue", marker="x", zorder=4, lw=1)
        self.tracks = ax.scatter([], [], s=70, facecolors="none", edgecolors="orange",
                                 lw=1.6, zorder=4)
        c = scene.corrections
        self.corr = c[c["method"] == method]
        d = scene.detections
        self.dets = d[d["method"] == method]
        self.labelled = len(self.corr) > 0
        self._by = {}
        self.window = window(scene.view)

    def inside(self, df: pd.DataFrame, xc: str, yc: str) -> np.ndarray:
        """Rows of ``df`` whose (xc, yc) lie in the window."""
        x0, x1, y0, y1 = self.window
        x, y = df[xc].to_numpy(float), df[yc].to_numpy(float)
        return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)

    def _rows(self, name: str, df: pd.DataFrame | None, frame: int) -> pd.DataFrame | None:
        if df is None:
            return None
        if name not in self._by:
            self._by[name] = {f: g for f, g in df.groupby("frame")}
        return self._by[name].get(frame, df.iloc[:0])

    def contents(self, frame: int) -> dict[str, int]:
        """How many of each drawn kind the frame has (what :meth:`update` draws)."""
        tf = self._rows("truth", self.scene.truth, frame)
        pf = self._rows("points", self.scene.points, frame)
        cf = self._rows("corr", self.corr, frame)
        df = self._rows("dets", self.dets, frame)
        ghost = (cf.set_index("point")["is_ghost"].reindex(pf.index).fillna(False)
                 .to_numpy(bool))
        moved = cf[cf["is_ghost"] & cf["cx"].notna()]
        if len(moved) and len(pf):        # a ghost kept where it is (raw) is not corrected
            at = pf.reindex(moved["point"].to_numpy())
            moved = moved[~(np.isclose(at["x"].to_numpy(float), moved["cx"].to_numpy(float))
                            & np.isclose(at["y"].to_numpy(float), moved["cy"].to_numpy(float)))]
        # counted where the window shows them (a mirror ghost beyond the wall may lie
        # outside it): the legend names only what can be seen
        seen = self.inside
        out = {"tracks": int(seen(df, "x", "y").sum()),
               "corrected": int(seen(moved, "cx", "cy").sum())}
        p_in = seen(pf, "x", "y")
        if self.labelled:
            out |= {"normal": int((~ghost & p_in).sum()), "ghost": int((ghost & p_in).sum())}
        else:
            out["points"] = int(p_in.sum())
        out["outside"] = int((~p_in).sum())
        if tf is not None:
            occ, t_in = tf["occluded"].to_numpy(bool), seen(tf, "x", "y")
            out |= {"truth": int((~occ & t_in).sum()), "occluded": int((occ & t_in).sum())}
        self._last = (tf, pf, ghost, moved, df)
        return out

    def update(self, frame: int) -> dict[str, int]:
        n = self.contents(frame)
        tf, pf, ghost, moved, df = self._last
        xy = pf[["x", "y"]].to_numpy(float)
        if self.labelled:
            self.normal.set_offsets(xy[~ghost] if len(xy) else _NONE)
            self.ghost.set_offsets(xy[ghost] if len(xy) else _NONE)
        else:
            self.plain.set_offsets(xy if len(xy) else _NONE)
        self.moved.set_offsets(moved[["cx", "cy"]].to_numpy(float) if len(moved) else _NONE)
        self.tracks.set_offsets(df[["x", "y"]].to_numpy(float) if len(df) else _NONE)
        if tf is not None:
            occ = tf["occluded"].to_numpy(bool)
            segs = _box_segments(tf)
            self.boxes.set_segments(segs[~occ])
            self.occl.set_segments(segs[occ])
        return n

    def legend_handles(self, present: set[str]) -> list:
        """Proxies of the kinds in ``present`` (keys of :meth:`contents` with rows)."""
        m = self.method
        kinds = [("truth", Line2D([], [], color="green", lw=1.2, label="truth box")),
                 ("occluded", Line2D([], [], color="purple", lw=1.2,
                                     label="truth box, occluded")),
                 ("normal", Line2D([], [], marker="o", ms=4, color="red", ls="none",
                                   label=f"points kept by {m}")),
                 ("ghost", Line2D([], [], marker="o", ms=4, color="black", ls="none",
                                  label=f"points flagged ghost by {m}")),
                 ("points", Line2D([], [], marker="o", ms=4, color="#666666", ls="none",
                                   label=f"points ({m} labels none)")),
                 ("corrected", Line2D([], [], marker="x", ms=5, color="blue", ls="none",
                                      label=f"ghosts corrected by {m}")),
                 ("tracks", Line2D([], [], marker="o", ms=8, mfc="none", mec="orange",
                                   mew=1.6, ls="none", label=f"{m} tracks"))]
        return [h for k, h in kinds if k in present]


def _box_segments(tf: pd.DataFrame) -> np.ndarray:
    """(V, 5, 2) closed outlines of the truth boxes."""
    if not len(tf):
        return np.zeros((0, 5, 2))
    h = tf["heading"].to_numpy(float)[:, None]
    bx = _BOX[None, :, 0] * tf["length"].to_numpy(float)[:, None]
    by = _BOX[None, :, 1] * tf["width"].to_numpy(float)[:, None]
    x = tf["x"].to_numpy(float)[:, None] + bx * np.cos(h) - by * np.sin(h)
    y = tf["y"].to_numpy(float)[:, None] + bx * np.sin(h) + by * np.cos(h)
    return np.stack([x, y], axis=-1)


def _axes(ax: Axes, scene: Scene) -> list:
    handles = _draw_static(ax, scene.view)
    x0, x1, y0, y1 = window(scene.view)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xlabel("x (m, tunnel frame)")
    ax.set_ylabel("y (m)")
    return handles


def _title(scene: Scene, method: str, frame: int, t: float) -> str:
    if scene.kind == "log":
        return f"{scene.name} (radar log, no truth): frame {frame}, t = {t:.1f} s ({method})"
    return f"{scene.name}: frame {frame}, t = {t:.1f} s ({method})"


def busiest_frame(scene: Scene, method: str) -> int:
    """A run's frame with the most occluded vehicles in the region, then the most
    vehicles there, then the most tracks of ``method`` there; a log's frame with the
    most tracks of ``method`` in the region, then the most points. The first such
    frame; 0 when there is none."""
    d = scene.detections
    d = d[(d["method"] == method) & d["in_region"]]
    keys = [d.groupby("frame").size()]
    if scene.truth is not None:
        inr = scene.truth[scene.truth["in_region"]]
        keys = [inr.groupby("frame")["occluded"].sum(), inr.groupby("frame").size(), *keys]
    else:
        keys.append(scene.points.groupby("frame").size())
    score = pd.concat(keys, axis=1).fillna(0)
    if not len(score):
        return 0
    return int(score.sort_values(list(score.columns), ascending=False, kind="stable")
               .index[0])


def bird_eye_figure(scene: Scene, method: str | None = None,
                    frame: int | None = None) -> tuple[Figure, Axes]:
    """mmTunnel Fig. 12 style, one frame (default :func:`busiest_frame`): the points
    (normal / ghost as ``method`` labels them), its corrected points and tracks, the
    truth boxes (purple: occluded; a run only), the road, tunnel wall and portals,
    the sensing region and the radar with its boresight and field of view. The
    legend lists only what the frame shows."""
    method = scene.method(method)
    if frame is None:
        frame = busiest_frame(scene, method)
    fig = Figure(figsize=(12, 4.8), layout="constrained")
    ax = fig.add_subplot()
    handles = _axes(ax, scene)
    art = _Frame(ax, scene, method)
    n = art.update(frame)
    handles += art.legend_handles({k for k, v in n.items() if v})
    title = (_title(scene, method, frame, float(scene.times()[frame]))
             if frame < scene.frames else f"{scene.name}: frame {frame} ({method})")
    if n["outside"]:
        title += f"; {n['outside']} point(s) outside the window"
    ax.set_title(title)
    fig.legend(handles=handles, loc="outside lower center", ncol=5, fontsize=7,
               frameon=False)
    return fig, ax


def bird_eye(out_dir: str | Path, scene: Scene | None = None, method: str | None = None,
             frame: int | None = None) -> Path:
    """:func:`bird_eye_figure` saved as DIR/bird_eye.png."""
    scene = scene or load_scene(out_dir)
    fig, _ = bird_eye_figure(scene, method, frame)
    return save(fig, Path(out_dir) / "bird_eye.png")


def replay_frames(scene: Scene, every: int = 2, max_s: float | None = REPLAY_MAX_S
                  ) -> tuple[list[int], str | None]:
    """The frames a replay shows: every ``every``-th from frame 0 while t - t(0) <
    ``max_s`` (None: all), and the note to print when that cuts the run short."""
    t = scene.times()
    keep = np.arange(scene.frames) if max_s is None else np.flatnonzero(t - t[0] < max_s)
    frames = [int(f) for f in keep[::every]]
    note = None
    if len(keep) < scene.frames:
        whole = t[-1] - t[0] + (t[1] - t[0] if len(t) > 1 else 0.1)
        note = (f"note: replay covers 0-{max_s:g} s of {whole:g} s; --max-s to change")
    return frames, note


def replay_figure(scene: Scene, method: str, frames: list[int], dpi: int = 80):
    """The replay's figure, its update function (frame -> None) and the artists that
    change: the axes are fixed once from :func:`window`, the legend lists what any of
    ``frames`` shows, each frame only moves the artists' data (and the title)."""
    fig = Figure(figsize=(10, 4.2), dpi=dpi, layout="constrained")
    ax = fig.add_subplot()
    handles = _axes(ax, scene)
    art = _Frame(ax, scene, method)
    present = set()
    for f in frames:
        present |= {k for k, v in art.contents(f).items() if v}
    fig.legend(handles=handles + art.legend_handles(present), loc="outside lower center",
               ncol=5, fontsize=7, frameon=False)
    t = scene.times()
    title = ax.set_title(_title(scene, method, frames[0], float(t[frames[0]])) if frames else "")
    dynamic = [art.boxes, art.occl, art.normal, art.ghost, art.plain, art.moved, art.tracks,
               title]
    # lay the figure out once (every title is as wide as the first, give or take a
    # digit): the layout engine would otherwise run again for every frame
    FigureCanvasAgg(fig).draw()
    fig.set_layout_engine("none")

    def draw(f):
        art.update(f)
        title.set_text(_title(scene, method, f, float(t[f])))

    return fig, ax, draw, dynamic


def replay(out_dir: str | Path, scene: Scene | None = None, method: str | None = None,
           every: int = 2, max_s: float | None = REPLAY_MAX_S, progress=None,
           note: Callable[[str], None] | None = None, dpi: int = 80) -> Path:
    """An animated bird's-eye replay (DIR/replay.gif) of every ``every``-th frame of the
    first ``max_s`` simulated seconds (None: the whole run; a cut is said in ``note``,
    default stderr), playing in real time. ``progress``: an object with update(k) and
    close() (default twin.progress.Progress: a bar with ETA on a terminal, plain lines
    elsewhere, after 2 s).

    The still parts (road, radar, legend, axes) are rendered once; each frame restores
    that background and draws only what changes (Agg blitting), then Pillow writes
    the GIF."""
    from PIL import Image

    scene = scene or load_scene(out_dir)
    method = scene.method(method)
    frames, cut = replay_frames(scene, every, max_s)
    if not frames:
        raise ValueError(f"{scene.name}: no frame to replay")
    if cut:
        (note or _stderr)(cut)
    if progress is None:
        from .progress import Progress

        progress = Progress(len(frames), "replay.gif")
    fig, _, draw, dynamic = replay_figure(scene, method, frames, dpi)
    canvas = FigureCanvasAgg(fig)
    for a in dynamic:
        a.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    try:
        for k, f in enumerate(frames):
            canvas.restore_region(background)
            draw(f)
            for a in dynamic:
                fig.draw_artist(a)
            images.append(Image.frombuffer("RGBA", canvas.get_width_height(),
                                           canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
                          .convert("RGB").quantize(colors=256, method=Image.Quantize.FASTOCTREE))
            progress.update(k + 1)
    finally:
        progress.close()
    t = scene.times()
    period = every * (t[1] - t[0]) if len(t) > 1 and t[1] > t[0] else every / 10.0
    out = Path(out_dir) / "replay.gif"
    tmp = out.with_name(f"{STAGING_PREFIX}replay.gif")
    try:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                       duration=max(int(round(1000 * period)), 20), loop=0)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out


# -- figures of a run's summary ---------------------------------------------------------


def method_bars(run_dir: Path, summary: dict) -> Path:
    """mmTunnel Fig. 11a style: precision, recall, F1 per method."""
    methods = list(summary["methods"])
    vals = np.array([[summary["methods"][m][k] if summary["methods"][m][k] is not None
                      else np.nan for k in ("precision", "recall", "f1")] for m in methods],
                    dtype=float).reshape(len(methods), 3)
    fig, ax = subplots(figsize=(max(6.0, 1.2 * len(methods) + 2), 4))
    if not np.isfinite(vals).any():
        no_data(ax, "no data (no vehicle in the sensing region)")
    else:
        w = 0.27
        for i, k in enumerate(("precision", "recall", "F1")):
            ax.bar(np.arange(len(methods)) + (i - 1) * w, vals[:, i], w, label=k)
        ax.set_xticks(np.arange(len(methods)), methods, rotation=15)
        ax.set_ylim(0, 1)
        ax.legend()
    ax.set_title(f"{summary['scenario']}: detection by method")
    fig.tight_layout()
    return save(fig, Path(run_dir) / "methods.png")


def _bin_order(b: str) -> float:
    return float(str(b).split("-")[0].rstrip("+"))


def f1_by_figure(summary: dict, key: str, xlabel: str) -> tuple[Figure, Axes]:
    """F1 per method and bin (``key``: by_range, mmTunnel Fig. 16, or by_count, Fig. 15)
    as grouped bars, one bar per method in its colour (identical methods stay
    visible), the bin's count of truth vehicle-frames (tp + fn) under its label. A
    bin without truth or detections has no bar; no bin at all: "no data"."""
    methods = list(summary["methods"])
    bins = sorted({b for m in methods for b in (summary["methods"][m].get(key) or {})},
                  key=_bin_order)
    fig, ax = subplots(figsize=(max(8.0, 0.18 * len(bins) * len(methods) + 2), 4.2))
    f1 = np.array([[_f1(summary["methods"][m].get(key, {}).get(b)) for b in bins]
                   for m in methods], dtype=float).reshape(len(methods), len(bins))
    if not np.isfinite(f1).any():
        no_data(ax, "no data (no vehicle or detection in any bin)")
        ax.set_title(summary["scenario"])
        return fig, ax
    n = [max((summary["methods"][m].get(key, {}).get(b) or {}).get("tp", 0)
             + (summary["methods"][m].get(key, {}).get(b) or {}).get("fn", 0)
             for m in methods) for b in bins]
    w = 0.8 / len(methods)
    x = np.arange(len(bins))
    for i, m in enumerate(methods):
        xi = x - 0.4 + (i + 0.5) * w
        ax.bar(xi, f1[i], w, label=m, color=method_color(m))
        mark_empty_bars(ax, xi, f1[i])
    ax.set_xticks(x, [f"{b}\nn={k}" for b, k in zip(bins, n)], fontsize=8)
    ax.set_xlabel(f"{xlabel} (n: truth vehicle-frames in the bin)")
    ax.set_ylabel("F1")
    ax.set_ylim(0, 1.0)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.005, 1.0), frameon=False)
    ax.set_title(f"{summary['scenario']}: F1 by {xlabel}")
    fig.tight_layout()
    return fig, ax


def _f1(v) -> float:
    return np.nan if not v or v.get("f1") is None else float(v["f1"])


def f1_by(run_dir: Path, summary: dict, key: str, xlabel: str, name: str) -> Path:
    """:func:`f1_by_figure` saved as DIR/``name``."""
    fig, _ = f1_by_figure(summary, key, xlabel)
    return save(fig, Path(run_dir) / name)


def plot_run(run_dir: str | Path, gif: bool = True, method: str | None = None,
             max_s: float | None = REPLAY_MAX_S, note: Callable[[str], None] | None = None
             ) -> list[Path]:
    """All plots of a run directory (bird_eye.png, methods.png, f1_range.png,
    f1_count.png, replay.gif) or of a detect output (bird_eye.png, replay.gif: it has
    no scores). ``method`` (bird's-eye and replay) is checked before anything is drawn."""
    import json

    run_dir = Path(run_dir)
    scene = load_scene(run_dir)
    method = scene.method(method)
    if max_s is not None and not (isinstance(max_s, (int, float)) and max_s > 0
                                  and math.isfinite(max_s)):
        raise ValueError(f"--max-s must be a number of seconds > 0, got {max_s!r}")
    out = [bird_eye(run_dir, scene, method)]
    if scene.kind == "run":
        summary = json.loads((run_dir / SUMMARY).read_text())
        out += [method_bars(run_dir, summary),
                f1_by(run_dir, summary, "by_range", "range from the radar (m)", "f1_range.png"),
                f1_by(run_dir, summary, "by_count", "vehicles in range", "f1_count.png")]
    if gif:
        out.append(replay(run_dir, scene, method, max_s=max_s, note=note))
    return out
