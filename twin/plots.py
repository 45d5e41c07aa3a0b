"""Plots of a run directory (PNG) and an animated bird's-eye replay (GIF).

Figures are :class:`matplotlib.figure.Figure` objects made directly, never through
pyplot: no backend is chosen or switched at import, nothing needs a display, and no
figure is left registered between plots (twin.report and twin.coverage build
theirs the same way).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from sumo_networks import TunnelSpec, geometry

COLORS = {"raw": "#888888", "ghost_removal": "#d9a400", "least_distance": "#6aa84f",
          "least_path_loss": "#3d85c6", "curve_model": "#8e7cc3", "mmtunnel": "#cc0000"}


def subplots(figsize: tuple[float, float]) -> tuple[Figure, Axes]:
    """A figure of ``figsize`` (inches) with one axes, outside pyplot (headless; saved
    with the Agg renderer by ``fig.savefig``)."""
    fig = Figure(figsize=figsize)
    return fig, fig.add_subplot()


def _outline(ax, spec: TunnelSpec, s_lo: float, s_hi: float) -> None:
    s = np.linspace(max(0.0, s_lo), min(spec.length_m, s_hi), 200)
    right, left = geometry.drivable_boundary(spec, s)
    for line in (right, left):
        ax.plot(line[:, 0], line[:, 1], color="k", lw=0.8)
    for n in (-spec.floor_half_width_m, spec.floor_half_width_m):
        x, y = geometry.road_to_tunnel(spec, s, np.full_like(s, n))
        ax.plot(x, y, color="k", lw=0.6, ls=":")


def _boxes(ax, truth_f: pd.DataFrame) -> None:
    corners = np.array([[-.5, -.5], [.5, -.5], [.5, .5], [-.5, .5], [-.5, -.5]])
    for _, v in truth_f.iterrows():
        c, s = np.cos(v["heading"]), np.sin(v["heading"])
        b = corners * [v["length"], v["width"]]
        ax.plot(v["x"] + b[:, 0] * c - b[:, 1] * s, v["y"] + b[:, 0] * s + b[:, 1] * c,
                color="green" if not v["occluded"] else "purple", lw=1.2)


def _draw_frame(ax, spec, frame, truth, points, corrections, detections, method, window):
    tf = truth[truth["frame"] == frame]
    pf = points[points["frame"] == frame]
    cf = corrections[(corrections["frame"] == frame) & (corrections["method"] == method)]
    df = detections[(detections["frame"] == frame) & (detections["method"] == method)]
    s_lo, s_hi = window
    _outline(ax, spec, s_lo, s_hi)
    _boxes(ax, tf)
    ghost = cf.set_index("point")["is_ghost"].reindex(pf.index).fillna(False).to_numpy(bool)
    ax.scatter(pf["x"][~ghost], pf["y"][~ghost], s=8, c="red", label="normal points")
    ax.scatter(pf["x"][ghost], pf["y"][ghost], s=8, c="black", label="ghost points")
    moved = cf[cf["is_ghost"] & cf["cx"].notna()]
    ax.scatter(moved["cx"], moved["cy"], s=10, c="blue", marker="x", label="corrected")
    ax.scatter(df["x"], df["y"], s=60, facecolors="none", edgecolors="orange", lw=1.5,
               label=f"{method} tracks")
    x0, _ = geometry.road_to_tunnel(spec, max(s_lo, 0.0), 0.0)
    x1, _ = geometry.road_to_tunnel(spec, min(s_hi, spec.length_m), 0.0)
    ax.set_xlim(float(x0), float(x1))
    ax.set_xlabel("x (m, tunnel frame)")
    ax.set_ylabel("y (m)")


def bird_eye(run_dir: Path, summary: dict, truth, points, corrections, detections,
             method: str = "mmtunnel", frame: int | None = None) -> Path:
    """mmTunnel Fig. 12 style: raw normal and ghost points, corrected points, tracks,
    truth boxes (purple: occluded) and the tunnel outline, for one frame (default:
    the frame with the most occluded vehicles in range, then the most vehicles)."""
    spec = TunnelSpec.from_dict({k: v for k, v in summary["tunnel"].items() if k != "x_end"})
    if frame is None:
        inr = truth[truth["in_region"]]
        score = inr.groupby("frame")["occluded"].sum() * 100 + inr.groupby("frame").size()
        frame = int(score.idxmax()) if len(score) else 0
    fig, ax = subplots(figsize=(12, 4.5))
    _draw_frame(ax, spec, frame, truth, points, corrections, detections, method, (0, 400))
    ax.set_title(f"{summary['scenario']}: frame {frame} ({method})")
    ax.legend(loc="upper left", fontsize=7, ncol=5)
    out = Path(run_dir) / "bird_eye.png"
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    return out


def method_bars(run_dir: Path, summary: dict) -> Path:
    """mmTunnel Fig. 11a style: precision, recall, F1 per method."""
    methods = list(summary["methods"])
    vals = np.array([[summary["methods"][m][k] or 0 for k in ("precision", "recall", "f1")]
                     for m in methods])
    fig, ax = subplots(figsize=(9, 4))
    w = 0.27
    for i, k in enumerate(("precision", "recall", "F1")):
        ax.bar(np.arange(len(methods)) + (i - 1) * w, vals[:, i], w, label=k)
    ax.set_xticks(np.arange(len(methods)), methods, rotation=15)
    ax.set_ylim(0, 1)
    ax.legend()
    ax.set_title(f"{summary['scenario']}: detection by method")
    out = Path(run_dir) / "methods.png"
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    return out


def f1_by(run_dir: Path, summary: dict, key: str, xlabel: str, name: str) -> Path:
    """F1 per method against range bin (mmTunnel Fig. 16) or vehicles in range (Fig. 15)."""
    fig, ax = subplots(figsize=(8, 4))
    for m, v in summary["methods"].items():
        bins = list(v[key])
        ax.plot(bins, [v[key][b]["f1"] if v[key][b]["f1"] is not None else np.nan for b in bins],
                marker="o", label=m, color=COLORS.get(m))
    ax.set_xlabel(xlabel)
    ax.set_ylabel("F1")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7)
    ax.set_title(summary["scenario"])
    out = Path(run_dir) / name
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    return out


def replay(run_dir: Path, summary: dict, truth, points, corrections, detections,
           method: str = "mmtunnel", every: int = 2, max_frames: int = 150) -> Path:
    """An animated bird's-eye replay of the run (GIF), every ``every``-th frame."""
    spec = TunnelSpec.from_dict({k: v for k, v in summary["tunnel"].items() if k != "x_end"})
    frames = sorted(truth["frame"].unique())[::every][:max_frames]
    fig, ax = subplots(figsize=(10, 3.6))

    def draw(f):
        ax.clear()
        _draw_frame(ax, spec, f, truth, points, corrections, detections, method, (0, 400))
        ax.set_title(f"{summary['scenario']}  t = {f / 10:.1f} s  ({method})")
        return []

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    out = Path(run_dir) / "replay.gif"
    anim.save(out, writer=PillowWriter(fps=10 // every))
    return out


def plot_run(run_dir: str | Path, gif: bool = True) -> list[Path]:
    """All plots of a run directory."""
    from .run import load_run

    run_dir = Path(run_dir)
    summary, truth, points, corrections, detections = load_run(run_dir)
    out = [bird_eye(run_dir, summary, truth, points, corrections, detections),
           method_bars(run_dir, summary),
           f1_by(run_dir, summary, "by_range", "range from the radar (m)", "f1_range.png"),
           f1_by(run_dir, summary, "by_count", "vehicles in range", "f1_count.png")]
    if gif:
        out.append(replay(run_dir, summary, truth, points, corrections, detections))
    return out
