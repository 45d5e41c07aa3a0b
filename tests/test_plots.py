"""Figures that do not mislead (issue 16 item 3): the bird's-eye window, radar and
legend, plot --method, the replay's fixed axes / --max-s / progress, grouped F1 bars
with counts, report CIs clipped to [0, 1], rounded labels, "no data", and the
bird's-eye of a ``tunnel-twin detect`` output."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from sumo_networks import TunnelSpec, geometry
from twin import cli, plots, report
from twin.run import run
from twin.scenario import from_dict

#: a few seconds of two vehicles started inside the tunnel; the fast point model
SHORT = {
    "seed": 3, "duration_s": 5.0,
    "radar": {"measurement": "points"},
    "traffic": {"vehicle": [{"vclass": "car", "lane": 0, "speed_mps": 15.0},
                            {"vclass": "box_truck", "lane": 1, "speed_mps": 15.0}]},
}


def _run(tmp_path_factory, name, preset, placement, stations, detector):
    scn = dict(SHORT, name=name, tunnel={"preset": preset},
               radar=SHORT["radar"] | {"placement": placement}, detector=detector)
    scn["traffic"] = {"vehicle": [v | {"depart_station_m": s}
                                  for v, s in zip(SHORT["traffic"]["vehicle"], stations)]}
    out = tmp_path_factory.mktemp(name)
    run(from_dict(scn), out)
    return out


@pytest.fixture(scope="module")
def entrance_run(tmp_path_factory):
    """Straight tunnel, entrance radar, no mmtunnel among the methods."""
    return _run(tmp_path_factory, "entrance", "straight", "entrance", (110.0, 90.0),
                {"methods": ["raw", "ghost_removal"]})


@pytest.fixture(scope="module")
def exit_run(tmp_path_factory):
    """Curved tunnel, exit radar (yaw ~ pi, at the exit portal), a plugin only."""
    return _run(tmp_path_factory, "exit", "curved", "exit", (300.0, 280.0),
                {"methods": [], "plugins": ["plugins:GhostRemovalPlugin"]})


def _summary(d):
    return json.loads((d / "summary.json").read_text())


def _legend(fig) -> list[str]:
    return [t.get_text() for leg in fig.legends for t in leg.get_texts()]


# -- the bird's-eye window --------------------------------------------------------------


@pytest.mark.parametrize("which", ["entrance_run", "exit_run"])
def test_window_holds_the_radar_and_the_whole_sensing_stretch(which, request):
    d = request.getfixturevalue(which)
    s = _summary(d)
    pose = s["radar_pose"]
    spec = TunnelSpec.from_dict({k: v for k, v in s["tunnel"].items() if k != "x_end"})
    # the stretch, from the pose alone: the radar's station, its look direction along
    # the road there, then 50 .. 350 m that way, wall to wall
    s_r = float(geometry.tunnel_to_road(spec, pose["x"], pose["y"])[0])
    heading = float(geometry.centerline_at_s(spec, s_r)[2])
    look = 1.0 if math.cos(pose["yaw"] - heading) > 0 else -1.0
    st = s_r + look * np.linspace(50.0, 350.0, 61)
    pts = [np.stack(geometry.road_to_tunnel(spec, st, np.full_like(st, n)), 1)
           for n in (-spec.floor_half_width_m, spec.floor_half_width_m)]
    must = np.vstack([*pts, [[pose["x"], pose["y"]]]])
    truth = pd.read_parquet(d / "truth.parquet")
    inr = truth.loc[truth["in_region"], ["x", "y"]].to_numpy()
    assert len(inr) > 0
    scene = plots.run_scene(d)
    x0, x1, y0, y1 = plots.window(scene.view)
    _, ax = plots.bird_eye_figure(scene)                 # the figure uses that window
    assert ax.get_xlim() == (x0, x1) and ax.get_ylim() == (y0, y1)
    for xy in (must, inr):
        assert (xy[:, 0] >= x0).all() and (xy[:, 0] <= x1).all()
        assert (xy[:, 1] >= y0).all() and (xy[:, 1] <= y1).all()
    # and not much more than that: the margins (10 m of road, 1 m beside the wall)
    slack = 2 * (plots.WINDOW_MARGIN_M + plots.WINDOW_PAD_M) + 1.0
    assert x1 - x0 <= np.ptp(must[:, 0]) + slack and y1 - y0 <= np.ptp(must[:, 1]) + slack
    if which == "exit_run":   # the case the fixed 0-400 m window cut off
        assert look == -1.0 and pose["x"] > 400.0 and x1 > pose["x"]


def _expected_labels(scene, method, frame) -> set[str]:
    """The legend a frame must have, from the tables (independent of the drawing):
    what lies in the window."""
    x0, x1, y0, y1 = plots.window(scene.view)

    def seen(df, x="x", y="y"):
        return df[(df[x] >= x0) & (df[x] <= x1) & (df[y] >= y0) & (df[y] <= y1)]

    labels = {"lane edges", "tunnel wall, portals (solid)",
              "radar, boresight and field of view"}
    near, far = scene.view.sensing_m
    labels.add(f"sensing region {near:g}-{far:g} m")
    tf = seen(scene.truth[scene.truth["frame"] == frame])
    if (~tf["occluded"]).any():
        labels.add("truth box")
    if tf["occluded"].any():
        labels.add("truth box, occluded")
    c = scene.corrections
    c = c[(c["method"] == method) & (c["frame"] == frame)]
    p = scene.points.loc[c["point"]]
    c = c.assign(x=p["x"].to_numpy(), y=p["y"].to_numpy())
    if (~seen(c)["is_ghost"]).any():
        labels.add(f"points kept by {method}")
    if seen(c)["is_ghost"].any():
        labels.add(f"points flagged ghost by {method}")
    moved = c[c["is_ghost"] & c["cx"].notna() & ~(np.isclose(c["cx"], c["x"])
                                                  & np.isclose(c["cy"], c["y"]))]
    if len(seen(moved, "cx", "cy")):
        labels.add(f"ghosts corrected by {method}")
    dets = scene.detections
    if len(seen(dets[(dets["method"] == method) & (dets["frame"] == frame)])):
        labels.add(f"{method} tracks")
    return labels


def test_bird_eye_of_a_run_without_mmtunnel_uses_its_method_and_draws_the_radar(entrance_run):
    scene = plots.run_scene(entrance_run)
    assert "mmtunnel" not in scene.methods
    fig, ax = plots.bird_eye_figure(scene)
    labels = _legend(fig)
    frame = plots.busiest_frame(scene, "raw")
    assert set(labels) == _expected_labels(scene, "raw", frame)
    assert "(raw)" in ax.get_title() and not any("mmtunnel" in t for t in labels)
    x, y = scene.view.radar[:2]
    assert any(list(ln.get_xdata()) == [x] and list(ln.get_ydata()) == [y] and
               ln.get_marker() == "D" for ln in ax.lines)
    # every frame with an occluded vehicle shows it in the legend, and only those
    occ = scene.truth.groupby("frame")["occluded"].any()
    for f in (int(occ.idxmax()), int(occ.idxmin())):
        fig, _ = plots.bird_eye_figure(scene, "ghost_removal", f)
        assert ("truth box, occluded" in _legend(fig)) == bool(occ[f])
        assert set(_legend(fig)) == _expected_labels(scene, "ghost_removal", f)


def test_bird_eye_of_a_plugin_only_run(exit_run):
    scene = plots.run_scene(exit_run)
    assert scene.methods == ["GhostRemovalPlugin"]
    fig, ax = plots.bird_eye_figure(scene)
    frame = plots.busiest_frame(scene, "GhostRemovalPlugin")
    assert set(_legend(fig)) == _expected_labels(scene, "GhostRemovalPlugin", frame)
    assert "GhostRemovalPlugin tracks" in _legend(fig)


def test_plot_method_bad_is_one_line_naming_the_runs_methods(entrance_run, capsys):
    before = sorted(p.name for p in entrance_run.iterdir())
    with pytest.raises(SystemExit) as exc:
        cli.main(["plot", str(entrance_run), "--method", "mmtunel", "--no-gif"])
    assert exc.value.code == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert err == ("tunnel-twin plot: --method 'mmtunel' is not a method of this run; its "
                   "methods: raw, ghost_removal")
    assert sorted(p.name for p in entrance_run.iterdir()) == before
    with pytest.raises(SystemExit):
        cli.main(["plot", str(entrance_run), "--max-s", "0"])
    assert "--max-s must be > 0" in capsys.readouterr().err


# -- the replay -------------------------------------------------------------------------


def test_replay_axes_are_fixed_and_it_has_a_legend(exit_run):
    scene = plots.run_scene(exit_run)
    frames, _ = plots.replay_frames(scene, every=5, max_s=None)
    fig, ax, draw, _ = plots.replay_figure(scene, "GhostRemovalPlugin", frames)
    limits = {(ax.get_xlim(), ax.get_ylim())}
    for f in frames:
        draw(f)
        limits.add((ax.get_xlim(), ax.get_ylim()))
    x0, x1, y0, y1 = plots.window(scene.view)
    assert limits == {((x0, x1), (y0, y1))}
    assert "GhostRemovalPlugin tracks" in _legend(fig) and "truth box" in _legend(fig)


class Recorder:
    def __init__(self):
        self.seen, self.closed = [], 0

    def update(self, k):
        self.seen.append(k)

    def close(self):
        self.closed += 1


def test_replay_max_s_frames_progress_and_note(entrance_run):
    scene = plots.run_scene(entrance_run)
    truth = pd.read_parquet(entrance_run / "truth.parquet")
    t = truth.groupby("frame")["t"].first()
    notes, rec = [], Recorder()
    gif = plots.replay(entrance_run, scene, "raw", every=2, max_s=1.0, progress=rec,
                       note=notes.append)
    shown = len(range(0, int(((t - t.iloc[0]) < 1.0 - 1e-9).sum()), 2))
    assert Image.open(gif).n_frames == shown
    assert rec.seen == list(range(1, shown + 1)) and rec.closed == 1
    assert notes == [f"note: replay covers 0-1 s of {_summary(entrance_run)['duration_s']:g} s;"
                     f" --max-s to change"]
    notes.clear()
    gif = plots.replay(entrance_run, scene, "raw", every=10, max_s=None, progress=Recorder(),
                       note=notes.append)
    assert Image.open(gif).n_frames == len(range(0, _summary(entrance_run)["frames"], 10))
    assert notes == []          # the whole run: nothing to say


# -- figures of the summary ---------------------------------------------------------------


@pytest.mark.parametrize("key", ["by_range", "by_count"])
def test_f1_bars_one_per_method_and_bin_with_the_count(entrance_run, key):
    s = _summary(entrance_run)
    fig, ax = plots.f1_by_figure(s, key, "x")
    bins = sorted(s["methods"]["raw"][key], key=plots._bin_order)
    bars = {c.get_label(): c for c in ax.containers}
    assert set(bars) == set(s["methods"])
    centres = set()
    for m, c in bars.items():
        want = [np.nan if s["methods"][m][key][b]["f1"] is None else s["methods"][m][key][b]["f1"]
                for b in bins]
        got = [p.get_height() for p in c.patches]
        np.testing.assert_allclose(got, want, equal_nan=True)
        assert all(p.get_facecolor()[:3] == pytest.approx(
            tuple(int(plots.method_color(m)[i:i + 2], 16) / 255 for i in (1, 3, 5)))
            for p in c.patches)
        centres |= {round(p.get_x() + p.get_width() / 2, 9) for p in c.patches}
    assert len(centres) == len(bins) * len(bars)       # identical methods side by side
    ticks = [t.get_text() for t in ax.get_xticklabels()]
    v = s["methods"]["raw"][key]
    assert ticks == [f"{b}\nn={v[b]['tp'] + v[b]['fn']}" for b in bins]


def test_f1_bars_say_no_data_when_no_bin_has_a_value():
    s = {"scenario": "x", "methods": {"raw": {"by_range": {"50-100": {"f1": None, "tp": 0,
                                                                       "fn": 0, "fp": 0}}}}}
    fig, ax = plots.f1_by_figure(s, "by_range", "range")
    assert any(t.get_text().startswith("no data") for t in ax.texts) and not ax.containers


def test_f1_bars_of_zero_and_of_no_value_are_labelled():
    v = {"tp": 0, "fn": 4, "fp": 3}
    s = {"scenario": "x", "methods": {"raw": {"by_range": {"50-100": v | {"f1": 0.0}}},
                                      "mmtunnel": {"by_range": {"50-100": v | {"f1": None}}}}}
    _, ax = plots.f1_by_figure(s, "by_range", "range")
    assert sorted(t.get_text() for t in ax.texts) == ["0", "n/a"]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["50-100\nn=4"]


def test_plot_refuses_a_folder_that_is_not_a_run_or_an_old_detect_output(tmp_path, capsys):
    (tmp_path / "summary.json").write_text(json.dumps({"points": 1, "frames": 1,
                                                       "methods": {"raw": {}}}))
    for name in ("corrections", "detections"):
        pd.DataFrame({"method": ["raw"], "frame": [0]}).to_parquet(tmp_path / f"{name}.parquet")
    with pytest.raises(SystemExit):
        cli.main(["plot", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert "lacks points_file, tunnel, radar, sensing_m" in err and "\n" not in err
    assert not (tmp_path / "bird_eye.png").exists()


def test_every_method_has_its_own_stable_colour():
    import detector
    from twin.oracle import ORACLES

    names = [*detector.METHODS, *ORACLES]
    assert set(names) <= set(plots.COLORS)
    assert len({plots.COLORS[m] for m in names}) == len(names)
    assert plots.method_color("MyPlugin") == plots.method_color("MyPlugin")
    assert plots.method_color("MyPlugin") in plots.FALLBACK_COLORS


# -- the sweep report -----------------------------------------------------------------------


def _results(values, metric="f1", axis=(0.25, 0.75)):
    """results.parquet rows: one group per axis value, the given seed values."""
    rows = []
    for a, vals in zip(axis, values):
        for seed, v in enumerate(vals):
            rows.append({"axis.radar.height_m": a, "axis.seed": seed, "status": "ok",
                         f"{metric}.raw": v, f"{metric}.mmtunnel": v})
    return pd.DataFrame(rows)


def _error_ends(ax):
    """(lower, upper) y of every error bar drawn."""
    ends = []
    for c in ax.containers:
        for coll in getattr(c, "lines", [None, None, []])[2]:
            for seg in coll.get_segments():
                ends.append((seg[:, 1].min(), seg[:, 1].max()))
    return np.array(ends)


@pytest.mark.parametrize("metric", ["f1", "occluded_recall", "recall", "precision"])
def test_ci_bars_of_bounded_metrics_stay_in_0_1(metric):
    df = _results([[1.0, 0.7], [0.0, 0.35]], metric)     # two seeds: CIs cross 1 and 0
    t = report.summary_table(df, metric, ["raw", "mmtunnel"])
    assert (t["raw"] + t["raw ±95%"]).max() > 1 and (t["raw"] - t["raw ±95%"]).min() < 0
    fig, ax = report.bar_figure(t, ["raw", "mmtunnel"], metric)
    ends = _error_ends(ax)
    assert len(ends) == 4 and ends.min() >= 0.0 and ends.max() <= 1.0
    want = np.clip(np.r_[t["raw"] - t["raw ±95%"], t["raw"] + t["raw ±95%"]], 0, 1)
    np.testing.assert_allclose(sorted(ends[:2].ravel()), sorted(want))


def test_ci_bars_of_spatial_lag_are_not_clipped():
    df = _results([[1.0, 0.7], [0.0, 0.35]], "spatial_lag_m")
    t = report.summary_table(df, "spatial_lag_m", ["raw", "mmtunnel"])
    ends = _error_ends(report.bar_figure(t, ["raw", "mmtunnel"], "spatial_lag_m")[1])
    assert ends.min() == pytest.approx((t["raw"] - t["raw ±95%"]).min())
    assert ends.max() == pytest.approx((t["raw"] + t["raw ±95%"]).max())


def test_axis_values_are_rounded_in_labels_and_sentences():
    assert report.fmt_value(5.4554425309821815) == "5.46"
    assert report.fmt_value(350.0) == "350" and report.fmt_value(1234.567) == "1235"
    assert report.fmt_value("exit") == "exit"
    # rounding never merges two different values
    assert report.value_digits([5.4554, 5.4556]) == 4      # 5.455, 5.456
    df = _results([[0.9, 0.91, 0.9], [0.1, 0.11, 0.1]], axis=(5.4554425309821815, 7.1234567))
    t = report.summary_table(df, "f1", ["raw", "mmtunnel"])
    _, ax = report.bar_figure(t, ["raw", "mmtunnel"], "f1")
    assert [x.get_text() for x in ax.get_xticklabels()] == ["5.46", "7.12"]
    said = " ".join(report.significant_differences(df, "f1", "raw"))
    assert "radar.height_m=7.12 is higher" in said or "radar.height_m=5.46 is higher" in said
    assert "5.4554" not in said


def test_an_empty_report_panel_says_no_data():
    df = _results([[np.nan, np.nan], [np.nan, np.nan]], "occluded_recall")
    t = report.summary_table(df, "occluded_recall", ["raw", "mmtunnel"])
    _, ax = report.bar_figure(t, ["raw", "mmtunnel"], "occluded_recall")
    assert [x.get_text() for x in ax.texts] == ["no data"] and not ax.containers
    curves = {"raw": {"a": {"50-100": 0.5, "100-150": 0.25}},
              "ghost_removal": {"a": {"50-100": 0.75}},
              "mmtunnel": {"a": {"50-100": math.nan}}}
    fig, axes = report.binned_figure(curves, "range (m)")
    shown = [a for a in axes if a.get_visible()]
    assert [a.get_title() for a in shown] == ["raw", "ghost_removal", "mmtunnel"]
    assert [[x.get_text() for x in a.texts] for a in shown] == [[], [], ["no data"]]
    np.testing.assert_allclose(shown[0].lines[0].get_ydata(), [0.5, 0.25])
    np.testing.assert_allclose(shown[1].lines[0].get_ydata(), [0.75, np.nan])


# -- a detect output --------------------------------------------------------------------------


def test_detect_writes_its_bird_eye_and_plot_draws_a_log(entrance_run, tmp_path, capsys):
    pose = _summary(entrance_run)["radar_pose"]
    radar = tmp_path / "radar.toml"
    radar.write_text("".join(f"{k} = {pose[k]!r}\n" for k in ("x", "y", "z", "yaw")))
    args = ["detect", str(entrance_run / "points.parquet"), "--tunnel", "straight",
            "--radar", str(radar), "--method", "ghost_removal", "--quiet"]
    assert cli.main([*args, "--out", str(tmp_path / "bare"), "--no-plot"]) == 0
    assert not (tmp_path / "bare" / "bird_eye.png").exists()
    out = tmp_path / "d"
    assert cli.main([*args, "--out", str(out)]) == 0
    assert (out / "bird_eye.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (out / "bird_eye.png").unlink()
    assert cli.main(["plot", str(out), "--no-gif"]) == 0
    assert capsys.readouterr().out.split() == [str(out / "bird_eye.png")]
    scene = plots.load_scene(out)
    assert scene.kind == "log" and scene.truth is None and len(scene.points) > 0
    fig, ax = plots.bird_eye_figure(scene)
    labels = _legend(fig)
    assert not any("truth" in t for t in labels) and "ghost_removal tracks" in labels
    assert {"points kept by ghost_removal", "points flagged ghost by ghost_removal"} & set(labels)
    assert "radar log, no truth" in ax.get_title()
    x0, x1, y0, y1 = plots.window(scene.view)
    p = scene.points[scene.points["frame"] == plots.busiest_frame(scene, "ghost_removal")]
    out_n = int((~p["x"].between(x0, x1) | ~p["y"].between(y0, y1)).sum())
    assert (f"; {out_n} point(s) outside the window" in ax.get_title()) == (out_n > 0)
    assert plots.window(scene.view) == pytest.approx(plots.window(plots.run_scene(
        entrance_run).view), abs=1e-6)
    with pytest.raises(SystemExit):
        cli.main(["plot", str(out), "--method", "raw"])
    assert "its methods: ghost_removal" in capsys.readouterr().err


def test_plot_cli_max_s_and_method_reach_the_replay(entrance_run, tmp_path, capsys):
    """`tunnel-twin plot DIR --method raw --max-s 1`: the GIF holds the frames of the
    first second (every second frame) and the cut is said on stderr."""
    import shutil

    run_dir = tmp_path / "r"
    shutil.copytree(entrance_run, run_dir)
    assert cli.main(["plot", str(run_dir), "--method", "raw", "--max-s", "1"]) == 0
    err = capsys.readouterr().err
    assert "replay covers 0-1 s of" in err
    t = pd.read_parquet(run_dir / "truth.parquet").groupby("frame")["t"].first()
    shown = len(range(0, int(((t - t.iloc[0]) < 1.0 - 1e-9).sum()), 2))
    assert Image.open(run_dir / "replay.gif").n_frames == shown
