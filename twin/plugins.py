"""A user's detector (``module:Class``) behind the pipeline's interface, in a twin run
(twin.run) and on a recorded log (``tunnel-twin detect --plugin``).

The class is constructed with the DetectorParams if its constructor takes an
argument, else with none. ``process(points, t)`` gets (n, 3) x, y, v_d (tunnel frame,
m and m/s) and returns the frame's confirmed tracks, as any of:

- an object with a ``tracks`` attribute (and optional ``is_ghost``, (n,) bool, and
  ``corrected``, (n, 2) x, y or a DataFrame with cx, cy), like detector.FrameResult;
- the tracks themselves: a numpy structured array, a pandas DataFrame or a dict of
  arrays with ``track_id``, ``x``, ``y`` (optional ``vx``, ``vy``).

Before any run, :func:`check_plugin` calls a fresh instance once on an empty frame
and once on a tiny one (three points before the radar): a return that is none of
these fails then, in one line naming the plugin, not minutes into a run.
"""

from __future__ import annotations

import contextlib
import inspect
import math

import numpy as np
import pandas as pd

import detector

from .scenario import load_plugin, plugin_name

TRACK_FIELDS = ("track_id", "x", "y")
OPTIONAL_FIELDS = ("vx", "vy")


class PluginError(RuntimeError):
    """A user's plugin ended its run by exiting (sys.exit, GeneratorExit): an error of
    the run, never the command's own exit status."""


class PluginCheckError(ValueError):
    """A plugin failed its check on a test frame (:func:`check_plugin`): bad input,
    reported before the run starts."""


@contextlib.contextmanager
def _plugin_code(name: str, where: str):
    """Run a plugin's code: its sys.exit() (or a GeneratorExit) becomes a PluginError;
    its exceptions pass as they are; Ctrl-C stays Ctrl-C."""
    try:
        yield
    except (SystemExit, GeneratorExit) as exc:
        code = f"sys.exit({exc.code!r})" if isinstance(exc, SystemExit) else "GeneratorExit"
        raise PluginError(f"plugin {name}: SystemExit: {code} inside the run (in its "
                          f"{where})" if isinstance(exc, SystemExit) else
                          f"plugin {name}: {code} inside the run (in its {where})") from None


def _what(obj) -> str:
    return type(obj).__name__ if obj is not None else "None"


def _rows(tracks) -> int | None:
    """How many rows a tracks return has (None when it is not a table of any kind)."""
    if isinstance(tracks, pd.DataFrame):
        return len(tracks)
    if isinstance(tracks, np.ndarray):
        return len(tracks) if tracks.ndim else None
    if isinstance(tracks, (list, tuple)):
        return len(tracks)
    if isinstance(tracks, dict):
        return min((np.size(v) for v in tracks.values()), default=0)
    return None


def _track_columns(tracks, name: str) -> dict[str, np.ndarray]:
    """The track fields of a plugin's tracks (structured array, DataFrame, dict of
    arrays; anything of no rows - ``[]``, an empty DataFrame - is no tracks);
    ValueError naming the plugin and what is allowed otherwise."""
    if _rows(tracks) == 0:
        return {f: np.zeros(0) for f in TRACK_FIELDS}
    if isinstance(tracks, pd.DataFrame):
        names, get = list(tracks.columns), (lambda f: tracks[f].to_numpy())
    elif isinstance(tracks, np.ndarray) and tracks.dtype.names:
        names, get = list(tracks.dtype.names), (lambda f: tracks[f])
    elif isinstance(tracks, dict):
        names, get = list(tracks), (lambda f: tracks[f])
    else:
        raise ValueError(f"plugin {name}: process() returned tracks as {_what(tracks)}; "
                         f"allowed: a numpy structured array, a pandas DataFrame or a dict "
                         f"of arrays with track_id, x, y (optional vx, vy), or an object "
                         f"with such a .tracks")
    missing = [f for f in TRACK_FIELDS if f not in names]
    if missing:
        raise ValueError(f"plugin {name}: tracks have no field {missing[0]!r} "
                         f"(need track_id, x, y; optional vx, vy)")
    cols = {}
    for f in (*TRACK_FIELDS, *OPTIONAL_FIELDS):
        if f not in names:
            continue
        v = np.asarray(get(f))
        if v.ndim != 1:
            raise ValueError(f"plugin {name}: tracks field {f!r} has shape {v.shape}; need "
                             f"one value per track")
        if v.dtype.kind in "iu" and f == "track_id":
            cols[f] = v.astype(np.int64)       # exact: a float64 would round ids > 2^53
            continue
        try:
            cols[f] = v.astype(float)
        except (TypeError, ValueError):
            raise ValueError(f"plugin {name}: tracks field {f!r} is not numeric") from None
        if v.dtype.kind == "b":
            raise ValueError(f"plugin {name}: tracks field {f!r} is bool, not a number")
    n = {len(v) for v in cols.values()}
    if len(n) > 1:
        raise ValueError(f"plugin {name}: tracks fields have different lengths "
                         f"({', '.join(f'{k} {len(v)}' for k, v in cols.items())})")
    ids = cols["track_id"]
    if ids.dtype.kind == "f":
        bad = ~(np.isfinite(ids) & (ids == np.round(ids)) & (np.abs(ids) < 2.0**53))
        if bad.any():
            raise ValueError(f"plugin {name}: track_id must hold integers, got {ids[bad][0]!r}")
    for f in ("x", "y"):
        if not np.isfinite(cols[f]).all():
            raise ValueError(f"plugin {name}: tracks field {f!r} holds a non-finite value "
                             f"(NaN or inf); a confirmed track has a position")
    return cols


def frame_result(res, n: int, name: str) -> detector.FrameResult:
    """A plugin's return for a frame of ``n`` points as a detector.FrameResult."""
    tracks = getattr(res, "tracks", res)
    cols = _track_columns(tracks, name)
    tr = np.zeros(len(cols["track_id"]), detector.TRACK_DTYPE)
    for f, v in cols.items():
        tr[f] = v.astype(np.int64) if f == "track_id" else v
    is_ghost = getattr(res, "is_ghost", None)
    is_ghost = np.zeros(n, bool) if is_ghost is None else np.asarray(is_ghost, bool).reshape(-1)
    corrected = getattr(res, "corrected", None)
    if corrected is None:
        corrected = np.full((n, 2), np.nan)
    elif isinstance(corrected, pd.DataFrame):
        corrected = corrected[["cx", "cy"]].to_numpy(dtype=float) if {"cx", "cy"} <= set(
            corrected.columns) else corrected.to_numpy(dtype=float)
    corrected = np.asarray(corrected, dtype=float)
    if is_ghost.shape != (n,):
        raise ValueError(f"plugin {name}: is_ghost has {is_ghost.size} values for {n} "
                         f"points (need one per point)")
    if corrected.shape != (n, 2):
        raise ValueError(f"plugin {name}: corrected has shape {corrected.shape} for {n} "
                         f"points (need ({n}, 2): x, y per point)")
    return detector.FrameResult(is_ghost, corrected, tr)


def _construct(cls, params, name: str):
    try:
        takes = len(inspect.signature(cls).parameters) > 0
    except (TypeError, ValueError):
        takes = False
    with _plugin_code(name, "__init__"):
        return cls(params) if takes else cls()


class PluginAdapter:
    """A plugin behind the interface of a detector method: ``process(points, t)`` per
    frame, ``process_frames(points, bounds, times)`` over a log (tunnel-twin detect)."""

    def __init__(self, spec: str, params):
        self.cls = load_plugin(spec)
        self.name = plugin_name(spec)
        self.obj = _construct(self.cls, params, self.name)

    def process(self, points: np.ndarray, t: float) -> detector.FrameResult:
        with _plugin_code(self.name, "process()"):
            res = self.obj.process(points, t)
        return frame_result(res, len(points), self.name)

    def process_frames(self, points: np.ndarray, bounds, times):
        """Frame after frame, as a detector's process_frames gives them: frame f is
        points[bounds[f]:bounds[f + 1]] at times[f]; non-finite points are not passed
        to the plugin (counted in ``dropped``, never ghosts, corrected NaN), as the
        built-in methods drop them."""
        from detector.pipeline import FramesResult

        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        n = len(pts)
        is_ghost, corrected = np.zeros(n, bool), np.full((n, 2), np.nan)
        tracks, n_tracks, dropped = [], [], []
        for f in range(len(bounds) - 1):
            a, b = int(bounds[f]), int(bounds[f + 1])
            ok = np.isfinite(pts[a:b]).all(axis=1)
            rows = np.flatnonzero(ok) + a
            res = self.process(pts[rows], float(times[f]))
            is_ghost[rows], corrected[rows] = res.is_ghost, res.corrected
            tracks.append(res.tracks)
            n_tracks.append(len(res.tracks))
            dropped.append(int((~ok).sum()))
        tr = np.concatenate(tracks) if tracks else np.zeros(0, detector.TRACK_DTYPE)
        return FramesResult(is_ghost, corrected, tr, np.asarray(n_tracks, np.int64),
                            np.asarray(dropped, np.int64))


def probe_frame(params) -> np.ndarray:
    """Three points 100-140 m before the radar (DetectorParams' pose), approaching at
    15 m/s: a car's two returns and a point beside it."""
    r = params.radar
    c, s = math.cos(r.yaw), math.sin(r.yaw)
    along = np.array([100.0, 100.5, 140.0])
    across = np.array([-1.8, -1.6, 2.0])
    return np.column_stack([r.x + along * c - across * s, r.y + along * s + across * c,
                            np.full(3, -15.0)])


def check_plugins(scn, params) -> None:
    """:func:`check_plugin` for every plugin of a Scenario, with the DetectorParams its
    run gives them."""
    for spec in scn.plugins:
        check_plugin(spec, params)


def check_plugin(spec: str, params) -> None:
    """Call a fresh instance of the plugin on an empty frame at t = 0 and on
    :func:`probe_frame` at t = 0.1 s; PluginCheckError (one line, naming the plugin)
    when it raises or returns what the run could not read. The run's own instance
    never sees these frames."""
    name = plugin_name(spec)
    try:
        probe = PluginAdapter(spec, params)
    except Exception as exc:  # its constructor failed: bad input too (its sys.exit: a
        if isinstance(exc, PluginError):         # PluginError, as in the run)
            raise
        msg = " ".join(str(exc).split())
        raise PluginCheckError(f"plugin {name}: constructing it raised {type(exc).__name__}: "
                               f"{msg} (before the run)") from None
    for t, pts in ((0.0, np.zeros((0, 3))), (0.1, probe_frame(params))):
        where = f"on a test frame of {len(pts)} points at t = {t:g} s, before the run"
        try:
            with _plugin_code(name, "process()"):   # its sys.exit(): as in the run
                res = probe.obj.process(pts, t)
        except Exception as exc:  # the plugin's own error, reported as bad input
            if isinstance(exc, PluginError):
                raise
            msg = " ".join(str(exc).split())
            raise PluginCheckError(f"plugin {name}: process() raised {type(exc).__name__}: "
                                   f"{msg} ({where})") from None
        try:
            frame_result(res, len(pts), name)
        except ValueError as exc:
            raise PluginCheckError(f"{exc} ({where})") from None
