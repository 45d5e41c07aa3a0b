"""The real-log entry point (tunnel-twin detect) and tunnel-twin model."""

from __future__ import annotations

import json
import math
import tomllib

import numpy as np
import pandas as pd
import pytest

from radar_model import Radar, RadarSpec, placement_pose
from sumo_networks import preset
from twin import cli
from twin.bridge import detector_params, detector_tunnel
from twin.detect import detect_log, read_points
from twin.run import load_run, run
from twin.scenario import from_dict

from helpers import assert_lands_atomically, states, vehicle


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    """A recorded log: 40 frames of the radar model watching two cars drive away."""
    spec = preset("straight")
    radar = Radar(spec, RadarSpec(), placement_pose(spec, "entrance"), seed=2)
    rows = []
    for k in range(40):
        v = states(vehicle("a", "car", spec, 80.0 + 1.5 * k, -2.0),
                   vehicle("b", "box_truck", spec, 120.0 + 1.5 * k, 2.0))
        p = radar.frame(v, 0.1 * k).points
        rows.append(pd.DataFrame({"frame": k, "t": 0.1 * k, "x": p["x"], "y": p["y"],
                                  "v_d": p["v_d"]}))
    d = tmp_path_factory.mktemp("log")
    df = pd.concat(rows, ignore_index=True)
    df.to_parquet(d / "points.parquet")
    df.drop(columns=["t"]).to_csv(d / "points.csv", index=False)
    (d / "radar.toml").write_text("x = 0.0\ny = 0.0\nz = 5.1\nyaw = 0.0\n")
    return d, df


def test_model_command_prints_the_paper_numbers(capsys):
    assert cli.main(["model", "straight"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_sectors"] == 12
    assert out["sector_angle_limit_deg"] == pytest.approx(18.08, abs=0.005)
    assert out["path_angle_limit_deg"] == pytest.approx(1.15, abs=0.005)
    assert out["n_segments"] == len(out["segments"]) == 5
    assert all(s["length_m"] <= 100.0 + 1e-9 for s in out["segments"])


@pytest.mark.parametrize("name", ["points.parquet", "points.csv"])
def test_detect_writes_the_design_schema(log, tmp_path, name, capsys):
    d, df = log
    out = tmp_path / "out"
    assert cli.main(["detect", str(d / name), "--tunnel", "straight", "--radar",
                     str(d / "radar.toml"), "--method", "mmtunnel", "--method", "raw",
                     "--out", str(out)]) == 0
    corr = pd.read_parquet(out / "corrections.parquet")
    dets = pd.read_parquet(out / "detections.parquet")
    assert list(corr.columns) == ["method", "frame", "point", "is_ghost", "cx", "cy"]
    assert list(dets.columns) == ["method", "frame", "t", "track_id", "x", "y", "vx", "vy",
                                  "s", "ds", "in_region"]
    assert len(corr) == 2 * len(df)
    assert set(corr["method"]) == {"mmtunnel", "raw"}
    mm = dets[dets["method"] == "mmtunnel"]
    last = mm[mm["frame"] == 39]
    # both vehicles tracked near where they are, moving away at ~15 m/s
    assert len(last) >= 2
    assert (last["vx"] > 10).all() and last["in_region"].all()
    assert math.isclose(last["s"].min(), last["x"].min(), abs_tol=1e-6)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 40 and summary["methods"]["mmtunnel"]["dropped_non_finite"] == 0


def test_detect_params_take_the_plus_table(log, tmp_path):
    """--params [plus] reaches mmtunnel_plus: the tables are detect_log's with that Plus,
    and the switch shows (explain = false uses the ghosts an explained ghost is not)."""
    import detector

    d, _ = log
    (tmp_path / "p.toml").write_text("[algorithm]\nh_car_m = 1.2\n[plus]\nexplain = false\n")
    argv = ["detect", str(d / "points.parquet"), "--tunnel", "straight", "--radar",
            str(d / "radar.toml"), "--method", "mmtunnel_plus", "--quiet"]
    assert cli.main([*argv, "--params", str(tmp_path / "p.toml"), "--out",
                     str(tmp_path / "a")]) == 0
    assert cli.main([*argv, "--out", str(tmp_path / "b")]) == 0
    tunnel = detector_tunnel(preset("straight"))
    radar = detector.DetectorRadar(**tomllib.loads((d / "radar.toml").read_text()))
    want = detector.DetectorParams(tunnel, radar, detector.Algorithm(h_car_m=1.2),
                                   detector.Plus(explain=False))
    detect_log(d / "points.parquet", want, ["mmtunnel_plus"], tmp_path / "c")
    a, b, c = (pd.read_parquet(tmp_path / x / "corrections.parquet") for x in "abc")
    pd.testing.assert_frame_equal(a, c)
    assert a["cx"].notna().sum() > b["cx"].notna().sum()


def test_detect_bad_input_is_named(log, tmp_path):
    d, df = log
    bad = df.drop(columns=["v_d"])
    bad.to_csv(tmp_path / "no_vd.csv", index=False)
    with pytest.raises(ValueError, match=r"missing column\(s\) \['v_d'\]"):
        read_points(tmp_path / "no_vd.csv")
    back = df.copy()
    back.loc[10, "t"] = -1.0
    back.to_parquet(tmp_path / "back.parquet")
    with pytest.raises(ValueError, match=r"time goes backwards at row 10"):
        read_points(tmp_path / "back.parquet")
    (tmp_path / "junk.parquet").write_text("not parquet")
    with pytest.raises(ValueError, match=r"could not parse"):
        read_points(tmp_path / "junk.parquet")
    txt = df.astype({"x": str})
    txt.loc[3, "x"] = "abc"
    txt.to_csv(tmp_path / "text.csv", index=False)
    with pytest.raises(ValueError, match=r"column 'x' must be numeric \(row 3: 'abc'\)"):
        read_points(tmp_path / "text.csv")
    with pytest.raises(SystemExit, match=r"unknown detector method 'mmtunel'"):
        cli.main(["detect", str(d / "points.csv"), "--tunnel", "straight", "--radar",
                  str(d / "radar.toml"), "--method", "mmtunel", "--out", str(tmp_path / "o")])
    assert not (tmp_path / "o" / "corrections.parquet").exists()


def test_detect_drops_and_counts_nan_rows(log, tmp_path):
    d, df = log
    nan = df.copy()
    nan.loc[[5, 50], "x"] = np.nan
    nan.to_parquet(tmp_path / "nan.parquet")
    out = tmp_path / "out"
    cli.main(["detect", str(tmp_path / "nan.parquet"), "--tunnel", "straight", "--radar",
              str(d / "radar.toml"), "--out", str(out), "--quiet"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["methods"]["mmtunnel"]["dropped_non_finite"] == 2
    corr = pd.read_parquet(out / "corrections.parquet")
    assert corr.loc[corr["point"].isin([5, 50]), "cx"].isna().all()


# -- detect and run: one in-region rule, one landing ----------------------------------------

#: a curved tunnel short enough that the radar's 50-350 m pass its exit portal (260 m)
PORTAL = {"name": "portal", "seed": 3, "duration_s": 24.0,
          "tunnel": {"preset": "curved", "length_m": 260.0},
          "radar": {"placement": "entrance", "measurement": "points"},   # the curve cases below
          "traffic": {"vehicle": [
              {"vclass": "car", "lane": 0, "speed_mps": 16.0, "depart_station_m": 120.0},
              {"vclass": "box_truck", "lane": 1, "speed_mps": 14.0, "depart_station_m": 90.0}],
              "flow": [{"vclass": "car", "per_hour": 600.0}]},
          "detector": {"methods": ["raw", "mmtunnel", "mmtunnel_plus"],
                       "plus": {"geometry": "segment"}}}


def test_detect_and_run_give_the_same_in_region(tmp_path):
    """A run's points fed to detect with the run's own DetectorParams: the same tracks
    get the same station, ds and in_region, on a curved tunnel and past a portal; the
    scenario's [detector.plus] reaches the run's mmtunnel_plus."""
    import detector

    scn = from_dict(PORTAL)
    run(scn, tmp_path / "run")
    _, _, _, _, ran = load_run(tmp_path / "run")
    assert scn.plus.geometry == "segment"
    params = detector_params(scn.tunnel, scn.published_pose, scn.algorithm, scn.calibration,
                             scn.plus)
    methods = ["raw", "mmtunnel", "mmtunnel_plus"]
    detect_log(tmp_path / "run" / "points.parquet", params, methods, tmp_path / "det")
    got = pd.read_parquet(tmp_path / "det" / "detections.parquet")
    same = ["method", "frame", "t", "track_id", "x", "y", "vx", "vy"]
    pd.testing.assert_frame_equal(got[same], ran[same])            # the same tracks
    # the override mattered: mmtunnel_plus with its default geometry tracks otherwise
    detect_log(tmp_path / "run" / "points.parquet",
               detector_params(scn.tunnel, scn.published_pose, scn.algorithm, scn.calibration),
               ["mmtunnel_plus"], tmp_path / "det2")
    other = pd.read_parquet(tmp_path / "det2" / "detections.parquet")
    mine = ran[ran["method"] == "mmtunnel_plus"].reset_index(drop=True)
    assert len(mine) and not (len(other) == len(mine) and np.allclose(other["x"], mine["x"]))
    assert (got["in_region"] == ran["in_region"]).all()
    np.testing.assert_allclose(got["s"], ran["s"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(got["ds"], ran["ds"], rtol=0, atol=1e-9)
    # the cases are there: tracks past the exit portal within 50-350 m (out of the
    # region), and on the curve chord stations (the detector model's) 0.1 m off arc length
    lo, hi = scn.algorithm.sensing_m
    past = (ran["s"] > scn.tunnel.length_m) & ran["ds"].between(lo, hi)
    assert past.sum() >= 50 and not ran.loc[past, "in_region"].any()
    _, chord, _ = detector.make("raw", params).model.locate(ran["x"].to_numpy(),
                                                            ran["y"].to_numpy())
    inside = ran["s"].between(0, scn.tunnel.length_m)
    assert np.abs(chord - ran["s"].to_numpy())[inside].max() > 0.1


def _assert_frame_by_frame(got, pts, params, n_frames):
    """``got`` (detections.parquet rows of "raw") are the raw method's tracks run frame by
    frame over frames 0 .. n_frames - 1 of ``pts`` at t = 0.1 k (a frame without rows
    run empty)."""
    import detector

    det = detector.make("raw", params)
    want = []
    for k in range(n_frames):
        f = pts[pts["frame"] == k]
        res = det.process(f[["x", "y", "v_d"]].to_numpy(float), 0.1 * k)
        want += [(k, r["track_id"], r["x"], r["y"]) for r in res.tracks]
    want = pd.DataFrame(want, columns=["frame", "track_id", "x", "y"])
    pd.testing.assert_frame_equal(got[["frame", "track_id", "x", "y"]].reset_index(drop=True),
                                  want, check_dtype=False)


def test_frames_a_log_skips_are_empty_frames_the_tracker_coasts_through(log, tmp_path):
    """A frame number missing from a log is a frame in which the radar reported nothing
    (common in array mode): detect runs it as an empty frame at its interpolated time,
    as the twin's run does, so a confirmed track coasts through it at its prediction
    instead of jumping. A gap of 10,000 frames costs at most max_misses + 1 of them."""
    from twin.detect import read_points

    d, df = log
    spec = preset("straight")
    params = detector_params(spec, placement_pose(spec, "entrance"))
    a = params.algorithm
    gap = df[df["frame"] != 12]
    gap.to_parquet(tmp_path / "gap.parquet")
    detect_log(tmp_path / "gap.parquet", params, ["raw"], tmp_path / "g")
    got = pd.read_parquet(tmp_path / "g" / "detections.parquet")
    assert (got["frame"] == 12).sum() >= 1                       # the coasting track
    assert np.allclose(got.loc[got["frame"] == 12, "t"], 1.2, atol=1e-12)
    # by hand: the raw method frame by frame, frame 12 empty
    _assert_frame_by_frame(got, read_points(tmp_path / "gap.parquet"), params,
                           int(df["frame"].max()) + 1)
    # a log that ends in empty frames (found in review: the run coasts through them, a
    # log cannot show them): --frames N runs them; without it detect stops at the last
    # logged frame
    cut = df[df["frame"] < 37]
    cut.to_parquet(tmp_path / "cut.parquet")
    s1 = detect_log(tmp_path / "cut.parquet", params, ["raw"], tmp_path / "c1")
    s2 = detect_log(tmp_path / "cut.parquet", params, ["raw"], tmp_path / "c2", n_frames=40)
    short = pd.read_parquet(tmp_path / "c1" / "detections.parquet")
    full = pd.read_parquet(tmp_path / "c2" / "detections.parquet")
    assert short["frame"].max() <= 36 and (full["frame"] > 36).sum() >= 1
    assert s1["empty_frames_run"] == 0 and s2["empty_frames_run"] == 3 and s2["frames"] == 37
    _assert_frame_by_frame(full, cut, params, 40)
    with pytest.raises(ValueError, match=r"n_frames \(--frames\) must be an integer above"):
        detect_log(tmp_path / "cut.parquet", params, ["raw"], tmp_path / "c3", n_frames=30)
    # a long gap: the frames after it are numbered as logged, the gap filled only as far
    # as a track can live
    far = df.copy()
    late = far["frame"] > 12
    far.loc[late, "frame"] += 10_000
    far.loc[late, "t"] += 1000.0
    far.to_parquet(tmp_path / "far.parquet")
    detect_log(tmp_path / "far.parquet", params, ["raw"], tmp_path / "h")
    got = pd.read_parquet(tmp_path / "h" / "detections.parquet")
    inside = got[(got["frame"] > 12) & (got["frame"] < 10_013)]
    assert len(inside) >= 1 and inside["frame"].max() <= 12 + a.max_misses + 1
    assert set(got["frame"]) <= set(far["frame"]) | set(range(13, 13 + a.max_misses + 1))


def test_detect_lands_atomically_like_a_run(log, tmp_path, monkeypatch):
    """detect lands its tables and summary.json through the run's landing."""
    from detector import DetectorParams, DetectorRadar
    from twin.bridge import detector_tunnel

    d, _ = log
    params = DetectorParams(detector_tunnel(preset("straight")), DetectorRadar(0.0, 0.0, 5.1, 0.0))
    assert_lands_atomically(
        monkeypatch, tmp_path,
        lambda o: detect_log(d / "points.parquet", params, ["raw"], o),
        lambda o: detect_log(d / "points.parquet", params, ["raw", "mmtunnel"], o),
        ["summary.json", "corrections.parquet", "detections.parquet"])


def test_detect_will_not_land_beside_another_runs_tables(log, tmp_path):
    d, _ = log
    out = tmp_path / "out"
    out.mkdir()
    pd.DataFrame({"frame": [0]}).to_parquet(out / "truth.parquet")
    with pytest.raises(SystemExit, match=r"holds truth\.parquet of another run"):
        cli.main(["detect", str(d / "points.parquet"), "--tunnel", "straight", "--radar",
                  str(d / "radar.toml"), "--out", str(out), "--quiet"])
    assert sorted(p.name for p in out.iterdir()) == ["truth.parquet"]


# -- bad input: one line naming the file or column, nothing written (issue 11 items 9, 10) --

RADAR = "x = 0.0\ny = 0.0\nz = 5.1\nyaw = 0.0\n"
ROWS = "frame,t,x,y,v_d\n0,0.0,100.0,2.0,-15.0\n1,0.1,101.5,2.0,-15.0\n"

#: case -> (files to write: name -> text or bytes, or None for a folder; option changes;
#: what the one-line message says)
BAD = {
    "header_only_csv": ({"p.csv": "frame,t,x,y,v_d\n"}, {}, "has no rows"),
    "header_only_parquet": ({}, {"points": "empty.parquet"}, "has no rows"),
    "t_1e300": ({"p.csv": "t,x,y,v_d\n0.0,100,2,-15\n1e300,101,2,-15\n"}, {},
                "column 't' out of range at row 1"),
    "frame_1e300": ({"p.csv": "frame,x,y,v_d\n0,100,2,-15\n1e300,101,2,-15\n"}, {},
                    "column 'frame' out of range at row 1"),
    "frame_not_integer": ({"p.csv": "frame,x,y,v_d\n0,100,2,-15\n2.5,101,2,-15\n"}, {},
                          "column 'frame' must hold integers (row 1: 2.5)"),
    "x_bool": ({"p.csv": "frame,x,y,v_d\n0,True,2,-15\n1,False,2,-15\n"}, {},
               "column 'x' must be numeric"),
    "points_is_a_folder": ({"p.csv": None}, {}, "is a folder, not a .parquet or .csv file"),
    "out_is_a_file": ({"out": "a file"}, {}, "is a file, not a folder"),
    "out_below_a_file": ({"f": "a file"}, {"out": "f/out"}, "f is a file, not a folder"),
    "radar_missing": ({}, {"radar": "nope.toml"}, "--radar nope.toml: file not found"),
    "radar_folder": ({"r.toml": None}, {"radar": "r.toml"}, "--radar r.toml is a folder"),
    "radar_binary": ({"r.toml": b"\xff\xfe\x00\x01"}, {"radar": "r.toml"}, "not UTF-8 text"),
    "radar_not_utf8": ({"r.toml": b'x = "\xe9"\n'}, {"radar": "r.toml"}, "not UTF-8 text"),
    "radar_not_toml": ({"r.toml": "x = = 0\n"}, {"radar": "r.toml"},
                       "--radar r.toml: not valid TOML"),
    "radar_not_a_table": ({"r.toml": "radar = 5\n"}, {"radar": "r.toml"},
                          "radar must be a table, got 5"),
    "radar_without_yaw": ({"r.toml": "x = 500.0\ny = 0.0\nz = 5.1\n"}, {"radar": "r.toml"},
                          "--radar r.toml: yaw is required"),
    "params_missing": ({}, {"params": "nope.toml"}, "--params nope.toml: file not found"),
    "params_folder": ({"a.toml": None}, {"params": "a.toml"}, "--params a.toml is a folder"),
    "params_binary": ({"a.toml": b"\x00\xff\x10"}, {"params": "a.toml"}, "not UTF-8 text"),
    "params_not_toml": ({"a.toml": "[algorithm\n"}, {"params": "a.toml"},
                        "--params a.toml: not valid TOML"),
    "params_not_a_table": ({"a.toml": "algorithm = 5\n"}, {"params": "a.toml"},
                           "algorithm must be a table, got 5"),
    "params_plus_not_a_table": ({"a.toml": "plus = 5\n"}, {"params": "a.toml"},
                                "plus must be a table, got 5"),
    "params_unknown_table": ({"a.toml": "[algoritm]\nh_car_m = 2.0\n"}, {"params": "a.toml"},
                             "unknown table [algoritm] (did you mean 'algorithm'?); allowed: "
                             "algorithm, plus"),
    "params_top_level_key": ({"a.toml": "h_car_m = 2.0\n"}, {"params": "a.toml"},
                             "'h_car_m' must be inside a table: [algorithm], [plus]"),
    "params_plus_unknown_key": ({"a.toml": "[plus]\nsplt = false\n"}, {"params": "a.toml"},
                                "[plus] unknown key 'splt' (did you mean 'split'?)"),
    "params_plus_bad_value": ({"a.toml": "[plus]\ngeometry = \"curvy\"\n"},
                              {"params": "a.toml"},
                              "Plus.geometry must be one of tangent, segment, got 'curvy'"),
    "tunnel_folder": ({"t.toml": None}, {"tunnel": "t.toml"}, "--tunnel t.toml is a folder"),
    "tunnel_binary": ({"t.toml": b"\xff\x00"}, {"tunnel": "t.toml"}, "not UTF-8 text"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_detect_bad_input_is_one_line_and_writes_nothing(tmp_path, monkeypatch, case):
    files, opts, says = BAD[case]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "radar.toml").write_text(RADAR)
    (tmp_path / "p.csv").write_text(ROWS)
    pd.DataFrame({"frame": pd.Series([], dtype=int), "x": [], "y": [], "v_d": []}).to_parquet(
        tmp_path / "empty.parquet")
    for name, text in files.items():
        p = tmp_path / name
        if p.is_file():
            p.unlink()
        if text is None:
            p.mkdir()
        elif isinstance(text, bytes):
            p.write_bytes(text)
        else:
            p.write_text(text)
    before = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*"))
    o = {"points": "p.csv", "tunnel": "straight", "radar": "radar.toml", "out": "out", **opts}
    argv = ["detect", o["points"], "--tunnel", o["tunnel"], "--radar", o["radar"],
            "--out", o["out"], "--quiet"]
    if "params" in o:
        argv += ["--params", o["params"]]
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    msg = str(exc.value)
    assert msg.startswith("tunnel-twin detect: ") and "\n" not in msg
    assert says in msg
    # nothing written: no output folder made, no file added or changed
    assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*")) == before
    if case == "out_is_a_file":
        assert (tmp_path / "out").read_text() == "a file"


def test_detect_failing_midway_leaves_no_output_folder(log, tmp_path, monkeypatch):
    """A failure after the output folder was made (inside the detector) removes the
    folder it made, and leaves an existing one as it was."""
    import twin.detect as detect_mod

    d, _ = log

    def boom(*a, **k):
        raise ValueError("boom")
        yield

    monkeypatch.setattr(detect_mod, "method_tables", boom)
    argv = ["detect", str(d / "points.parquet"), "--tunnel", "straight", "--radar",
            str(d / "radar.toml"), "--quiet", "--out"]
    with pytest.raises(SystemExit, match="boom"):
        cli.main([*argv, str(tmp_path / "new")])
    assert not (tmp_path / "new").exists()
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "keep.txt").write_text("x")
    with pytest.raises(SystemExit, match="boom"):
        cli.main([*argv, str(tmp_path / "old")])
    assert [p.name for p in (tmp_path / "old").iterdir()] == ["keep.txt"]
