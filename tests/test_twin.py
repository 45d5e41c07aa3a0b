"""The twin: scoring rules, the closed loop end to end, run directories, suites."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import linear_sum_assignment

from helpers import assert_lands_atomically, digests
from sumo_networks.simulation import Simulation
from twin import cli
from twin.run import load_run, run
from twin.rundir import SCHEMAS, SUMMARY_KEYS, TABLES
from twin.scenario import ScenarioError, from_dict, load
from twin.scoring import add_ghost_counts, ghost_counts, ghost_in_box, match_frame, score_method
from twin.suite import check_expect, scenario_files

BASE = {
    "name": "t", "seed": 1, "duration_s": 12.0,
    "tunnel": {"preset": "straight"},
    "radar": {"placement": "entrance"},
    "traffic": {"vehicle": [{"vclass": "car", "lane": 0, "speed_mps": 15.0,
                             "depart_station_m": 60.0},
                            {"vclass": "box_truck", "lane": 1, "speed_mps": 15.0,
                             "depart_station_m": 40.0}]},
}


def frame_tables(truth_rows, det_rows):
    """Hand-made truth and detections tables in the run-directory schema."""
    cols = ["frame", "vehicle_id", "vclass", "x", "y", "heading", "road_heading", "ds",
            "length", "width", "occluded", "in_region", "ghost_points"]
    truth = pd.DataFrame(truth_rows, columns=cols)
    dets = pd.DataFrame(det_rows, columns=["frame", "track_id", "x", "y", "ds", "in_region"])
    return truth, dets


def car(frame, vid, x, y, occluded=False, in_region=True, length=4.5):
    return [frame, vid, "car", x, y, 0.0, 0.0, x, length, 1.8, occluded, in_region, 0]


def test_lateral_and_longitudinal_thresholds():
    truth, dets = frame_tables(
        [car(0, "a", 100.0, -2.0), car(0, "b", 150.0, 2.0), car(0, "c", 200.0, -2.0),
         car(0, "d", 250.0, 2.0)],
        [[0, 1, 104.9, -2.0, 104.9, True],      # lon 4.9: TP
         [0, 2, 150.0, 3.4, 150.0, True],       # lat 1.4: TP
         [0, 3, 205.2, -2.0, 205.2, True],      # lon 5.2: FP + FN
         [0, 4, 250.0, 3.6, 250.0, True]])      # lat 1.6: FP + FN
    s = score_method(truth, dets)
    assert (s["tp"], s["fp"], s["fn"]) == (2, 2, 2)
    assert s["precision"] == pytest.approx(0.5) and s["recall"] == pytest.approx(0.5)
    assert s["f1"] == pytest.approx(0.5)


def test_long_vehicle_counts_along_its_body():
    truck = [0, "t", "box_truck", 100.0, -2.0, 0.0, 0.0, 100.0, 12.0, 2.55, False, True, 0]
    # its rear face at 94.0, seen 0.3 m long by range noise: still a TP
    truth, dets = frame_tables([truck], [[0, 1, 93.7, -2.0, 93.7, True]])
    assert score_method(truth, dets)["tp"] == 1
    assert score_method(truth, dets, strict=True)["tp"] == 0           # the paper's 5 m alone
    # one range cell (2 m) past its end counts, more does not
    for x, tp in ((92.1, 1), (91.9, 0), (107.9, 1), (108.1, 0)):
        truth, dets = frame_tables([truck], [[0, 1, x, -2.0, x, True]])
        assert score_method(truth, dets)["tp"] == tp, x
    # a car keeps the paper's 5 m from its centre
    truth, dets = frame_tables([car(0, "c", 100.0, -2.0)], [[0, 1, 94.9, -2.0, 94.9, True]])
    assert score_method(truth, dets)["tp"] == 0


def test_detections_outside_the_region_are_ignored():
    truth, dets = frame_tables(
        [car(0, "a", 100.0, -2.0), car(0, "far", 360.0, -2.0, in_region=False)],
        [[0, 1, 100.0, -2.0, 100.0, True], [0, 2, 360.0, -2.0, 360.0, False],
         [0, 3, 30.0, 2.0, 30.0, False]])
    s = score_method(truth, dets)
    assert (s["tp"], s["fp"], s["fn"]) == (1, 0, 0)


def test_hungarian_resolves_a_one_to_one_conflict():
    # greedy nearest-first would give detection 1 to truth b (0.5 m) and leave a
    # unmatched; the optimal assignment makes both TPs
    truth, dets = frame_tables(
        [car(0, "a", 100.0, -2.0), car(0, "b", 104.0, -2.0)],
        [[0, 1, 103.5, -2.0, 103.5, True], [0, 2, 108.5, -2.0, 108.5, True]])
    s = score_method(truth, dets)
    assert (s["tp"], s["fp"], s["fn"]) == (2, 0, 0)
    pairs, tp, _, _ = match_frame(np.array([100.0, 104.0]), np.array([-2.0, -2.0]),
                                  np.zeros(2), np.array([103.5, 108.5]), np.array([-2.0, -2.0]))
    assert sorted(map(tuple, pairs)) == [(0, 0), (1, 1)] and tp.all()


def test_occluded_recall_and_breakdowns():
    truth, dets = frame_tables(
        [car(0, "a", 100.0, -2.0), car(0, "b", 120.0, -2.0, occluded=True),
         car(1, "a", 101.0, -2.0), car(1, "b", 121.0, -2.0, occluded=True)],
        [[0, 1, 100.0, -2.0, 100.0, True], [1, 1, 101.0, -2.0, 101.0, True],
         [1, 2, 121.0, -2.0, 121.0, True]])
    s = score_method(truth, dets)
    assert s["occluded_recall"] == pytest.approx(0.5)
    assert s["visible_recall"] == pytest.approx(1.0)
    assert s["by_range"]["100-150"]["tp"] == 3
    assert s["by_count"]["2"]["recall"] == pytest.approx(0.75)
    assert s["spatial_lag_m"] == pytest.approx(0.5)        # a at once (0), b one frame late (1)


def test_ghost_in_box_by_class_and_by_elevation_of_the_bounce():
    # a car (4.5 x 1.8 m) at (100, -2) heading +x; four ghost points of it, one clutter
    # ghost, one normal point. Section: R 5.5 m, centre 1.6 m high.
    truth = pd.DataFrame({"frame": [0], "vehicle_id": ["a"], "vclass": ["car"], "x": [100.0],
                          "y": [-2.0], "heading": [0.0], "length": [4.5], "width": [1.8]})
    r, hc = 5.5, 1.6
    elev = np.radians([-10.0, 20.0, 45.0, 45.0, 80.0, 45.0])
    points = pd.DataFrame({"frame": 0, "vehicle_id": ["a", "a", "a", "a", "", "a"],
                           "qz": hc + r * np.sin(elev)})
    corrections = pd.DataFrame({
        "point": range(6), "is_ghost": [True, True, True, True, True, False],
        # in box, 0.2 m outside its side (within the margin), 1.0 m beside it, not
        # corrected, clutter, a normal point
        "cx": [101.0, 100.0, 100.0, np.nan, 50.0, 100.0],
        "cy": [-2.0, -2.0 + 0.9 + 0.2, -2.0 - 0.9 - 1.0, np.nan, 0.0, -2.0]})
    g = ghost_in_box(truth, points, corrections, section=(r, hc))
    assert g["ghost_points"] == 4                    # from a vehicle and labelled ghost
    assert g["ghost_in_box"] == pytest.approx(2 / 4)
    assert g["ghost_corrected"] == pytest.approx(3 / 4)
    assert g["ghost_in_box_by_class"] == {"car": pytest.approx(0.5)}
    by = g["ghost_by_elevation"]
    assert by["-90..0"] == {"share": pytest.approx(0.25), "in_box": pytest.approx(1.0)}
    assert by["0..30"] == {"share": pytest.approx(0.25), "in_box": pytest.approx(1.0)}
    assert by["30..60"] == {"share": pytest.approx(0.5), "in_box": pytest.approx(0.0)}
    assert by["60..90"]["share"] == 0 and np.isnan(by["60..90"]["in_box"])
    # two blocks add up to the whole
    both = add_ghost_counts(ghost_counts(truth, points.iloc[:2], corrections.iloc[:2], (r, hc)),
                            ghost_counts(truth, points, corrections.iloc[2:], (r, hc)))
    assert both == ghost_counts(truth, points, corrections, (r, hc))


# -- the closed loop ------------------------------------------------------------------


@pytest.fixture(scope="module")
def e2e_run(tmp_path_factory):
    scn = from_dict(BASE | {"name": "e2e", "detector": {"plugins": ["plugins:GhostRemovalPlugin"]}})
    out = tmp_path_factory.mktemp("run")
    summary = run(scn, out)
    return out, summary


def test_end_to_end_summary_agrees_with_the_parquet_files(e2e_run):
    out, summary = e2e_run
    s, truth, points, corr, dets = load_run(out)
    assert s == json.loads(json.dumps(summary))
    assert set(s["methods"]) == {"raw", "ghost_removal", "least_distance", "least_path_loss",
                                 "curve_model", "mmtunnel", "mmtunnel_plus", "GhostRemovalPlugin"}
    assert s["frames"] == 120 and truth["frame"].nunique() == 120
    assert len(points) == s["points"] and len(corr) == 8 * len(points)
    # independent recomputation of TP/FP/FN from the files
    for m, v in s["methods"].items():
        d = dets[(dets["method"] == m) & dets["in_region"]]
        tp = fp = fn = 0
        for f, tf in truth[truth["in_region"]].groupby("frame"):
            df = d[d["frame"] == f]
            ex = df["x"].to_numpy()[None, :] - tf["x"].to_numpy()[:, None]
            ey = df["y"].to_numpy()[None, :] - tf["y"].to_numpy()[:, None]
            ok = (np.abs(ey) <= 1.5) & (np.abs(ex) <= np.maximum(5.0, tf["length"].to_numpy()[:, None] / 2 + 2.0))
            r, c = linear_sum_assignment(np.hypot(ex, ey) + np.where(ok, 0, 1e6))
            hits = int(ok[r, c].sum())
            tp += hits
            fn += len(tf) - hits
            fp += len(df) - hits
        fp += int(((d["frame"].isin(set(d["frame"]) - set(truth[truth["in_region"]]["frame"])))).sum())
        assert (v["tp"], v["fp"], v["fn"]) == (tp, fp, fn), m
        assert v["f1"] == pytest.approx(2 * tp / (2 * tp + fp + fn), abs=1e-12)
    # the plugin is the ghost_removal baseline: identical figures
    assert s["methods"]["GhostRemovalPlugin"]["tp"] == s["methods"]["ghost_removal"]["tp"]
    assert s["methods"]["mmtunnel"]["recall"] > 0.8          # two vehicles, clear view
    # the files are the contract: its columns and types, its summary keys
    import pyarrow.parquet as pq

    for n in TABLES:
        assert pq.read_schema(out / f"{n}.parquet").equals(SCHEMAS[n]), n
    assert set(SUMMARY_KEYS) <= set(s)
    # the region rule is visible in the files
    assert {"s", "in_region"} <= set(dets.columns)
    assert (truth.loc[truth["in_region"], "ds"].between(50, 350)).all()


# -- the run directory is written atomically (the real writer of run()) -------------------

SMALL = BASE | {"detector": {"methods": ["raw"]}}


def test_landing_is_atomic_at_every_rename(tmp_path, monkeypatch):
    """A run killed before any rename of its landing never leaves a folder that looks
    complete but mixes runs (summary.json must land last, the old one go first)."""
    a = from_dict(SMALL | {"name": "a", "duration_s": 4.0})
    b = from_dict(SMALL | {"name": "b", "duration_s": 5.0, "seed": 2})
    assert_lands_atomically(monkeypatch, tmp_path, lambda d: run(a, d), lambda d: run(b, d),
                            ["summary.json", "sumo", *(f"{n}.parquet" for n in TABLES)],
                            load_run)


@pytest.mark.parametrize("where", ["writer", "loop"])
def test_a_run_killed_between_blocks_leaves_the_previous_run_intact(tmp_path, monkeypatch,
                                                                    where):
    """Killed after its first block of frames is written (by the block writer itself,
    or by the loop), a run changes nothing in the folder: the previous complete run
    is there, file for file, and no staging folder is left."""
    import twin.rundir as rundir
    import twin.run as twin_run

    out = tmp_path / "run"
    run(from_dict(SMALL | {"duration_s": 4.0}), out)
    before = digests(out)
    written = []
    real_write, real_frame = rundir.BlockWriter.write, twin_run.Radar.frame

    def write(self, name, df):
        if where == "writer" and len(written) == len(TABLES):
            raise OSError("killed between blocks")
        written.append(name)
        real_write(self, name, df)

    def frame(self, st, t):
        if where == "loop" and t > 1.55:                   # frame 15: block 2 of 10 frames
            raise OSError("killed between blocks")
        return real_frame(self, st, t)

    monkeypatch.setattr(rundir.BlockWriter, "write", write)
    monkeypatch.setattr(twin_run.Radar, "frame", frame)
    with pytest.raises(OSError, match="killed between blocks"):
        run(from_dict(SMALL | {"duration_s": 5.0, "seed": 2}), out, chunk_frames=10)
    assert written == list(TABLES)                         # block 1 was written whole
    assert digests(out) == before
    assert sorted(p.name for p in out.iterdir()) == sorted(before)
    assert Simulation._active is None                      # and SUMO was shut down
    assert load_run(out)[0]["duration_s"] == 4.0


def test_plots_are_written(e2e_run):
    out, _ = e2e_run
    from twin.plots import plot_run, replay

    paths = plot_run(out, gif=False)
    assert [p.name for p in paths] == ["bird_eye.png", "methods.png", "f1_range.png", "f1_count.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)
    gif = replay(out, every=10, max_s=6.0)
    assert gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")


# -- bad input fails before SUMO starts ---------------------------------------------------


@pytest.mark.parametrize("change, match", [
    ({"duraton_s": 5.0}, r"unknown key 'duraton_s' \(did you mean 'duration_s'\?\)"),
    ({"duration_s": -1.0}, r"duration_s must be a number in \(0, 7200\]"),
    ({"radar": {"placement": "entrance", "height_m": 9.0}}, r"outside the tunnel cross-section"),
    ({"radar": {"placment": "exit"}}, r"\[radar\] unknown key 'placment' \(did you mean 'placement'\?\)"),
    ({"traffic": {"vehicle": [{"vclass": "car", "lane": 3}]}}, r"lane must be an integer in \[0, 1\]"),
    ({"detector": {"methods": ["mmtunel"]}}, r"unknown method 'mmtunel' \(did you mean 'mmtunnel'\?\)"),
    ({"detector": {"plugins": ["nowhere:Thing"]}}, r"plugin 'nowhere:Thing' cannot be loaded"),
    ({"detector": {"plugins": ["plugins:NoProcess"]}}, r"has no process\(points, t\) method"),
    ({"expect": {"f1_min": {"nope": 0.5}}}, r"names method\(s\) \['nope'\] not run"),
    ({"tunnel": {"preset": "stright"}}, r"unknown tunnel preset 'stright'"),
    ({"traffic": {"event": [{"kind": "flood"}]}}, r"kind must be one of speed_limit"),
])
def test_bad_scenarios_fail_before_sumo_starts(change, match, monkeypatch):
    # nothing may be built or simulated before the scenario is valid
    import twin.run

    def no(*_, **__):
        raise AssertionError("work started before the scenario was validated")
    monkeypatch.setattr(twin.run, "build_network", no)
    monkeypatch.setattr(Simulation, "start", no)
    with pytest.raises(ScenarioError, match=match):
        from_dict(BASE | change, source="bad.toml")
    assert Simulation._active is None


def test_scenario_file_errors_name_the_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("name = 'x'\nseed = 1\nduration_s = 5\n[tunnel]\npreset='straight'\n[radar]\nideal = 'yes'\n")
    with pytest.raises(ScenarioError, match=r"broken\.toml"):
        load(p)
    with pytest.raises(SystemExit, match=r"broken\.toml"):
        cli.main(["run", str(p), "--out", str(tmp_path / "o")])


# -- suites ------------------------------------------------------------------------------


# collected without the suite's own lookup, so this module imports where the library
# is absent (mutmut's copy of the tree); the test below checks both agree
LIBRARY = sorted(p for p in (Path(__file__).resolve().parents[1] / "scenarios").glob("*.toml")
                 if not p.name.startswith("_"))


def test_the_library_holds_its_19_scenarios():
    assert LIBRARY == [p.resolve() for p in scenario_files("scenarios")]
    assert [p.stem for p in LIBRARY][:2] == ["cars-curved-entrance", "cars-curved-exit"]
    assert len(LIBRARY) == 19


@pytest.mark.slow
@pytest.mark.parametrize("path", LIBRARY, ids=lambda p: p.stem)
def test_library_scenario_meets_its_bounds_and_shows_the_effects(path):
    """One scenario of the library (what `tunnel-twin suite scenarios/` runs, the default
    array measurement): its own [expect] bounds hold; ghost removal beats raw points;
    where ghost paths exist, mmtunnel recovers occluded vehicles raw cannot; inside the
    unrecoverable shadow no method sees the occluded car.

    Occluded recall, measured with issue 14's physics (per_face templates, physical
    walls): mmtunnel 0.291 / 0.252 against raw 0.060 / 0.042 (entrance / exit; reachable
    1.00 / 0.76 against 0.14 / 0.05), so "> raw + 0.1"; before it 0.161 / 0.147 against
    0.028 / 0.021; the points mode gave 0.336 / 0.224 against none ("> raw + 0.2"
    before array mode was the default). The mechanism (before issue 14): the array
    reports a ghost of the hidden car in 18 / 16 frames against the points mode's
    43 / 41, and where it does mmtunnel recovers the car in 78 % / 81 % of them
    (reachable recall below). Found why (entrance, every occluded vehicle-frame with a
    ghost path): the strongest ghost's realised SNR is 16 dB (median; 9-22 dB 10-90 %),
    the chain needs ~18 dB (non-coherent integration of 48 channels and the Hann
    windows) where the points mode thresholds at 11.4 dB: 34 of 50 are too weak, 16
    detected, none masked by the occluder in the CFAR ring."""
    scn = load(path)
    summary = run(scn)
    assert check_expect(summary, scn.expect) == []
    m = summary["methods"]
    assert m["ghost_removal"]["f1"] > m["raw"]["f1"]
    if scn.name in ("occlusion-straight-entrance", "occlusion-straight-exit"):
        assert m["mmtunnel"]["occluded_recall"] > (m["raw"]["occluded_recall"] or 0.0) + 0.1
        assert (m["mmtunnel"]["occluded_recall_reachable"]
                > (m["raw"]["occluded_recall_reachable"] or 0.0) + 0.5)
    if scn.name in ("occlusion-close-straight-entrance", "occlusion-close-straight-exit"):
        assert m["mmtunnel"]["occluded_recall"] == 0.0
        assert m["mmtunnel"]["occluded_reachable_frames"] == 0


def test_a_broken_plugin_fails_the_suite_with_a_readable_report(tmp_path, capsys):
    folder = tmp_path / "suite"
    folder.mkdir()
    import tomli_w

    good = BASE | {"name": "good", "detector": {"methods": ["ghost_removal"]},
                   "expect": {"f1_min": {"ghost_removal": 0.5}}}
    broken = BASE | {"name": "broken", "detector": {"methods": ["ghost_removal"],
                                                    "plugins": ["plugins:BrokenDetector"]},
                     "expect": {"f1_min": {"BrokenDetector": 0.5}}}
    crash = BASE | {"name": "crash", "detector": {"methods": [], "plugins": ["plugins:CrashingDetector"]}}
    for d in (good, broken, crash):
        (folder / f"{d['name']}.toml").write_text(tomli_w.dumps(d))
    junit = tmp_path / "j.xml"
    code = cli.main(["suite", str(folder), "--junit", str(junit)])
    out = capsys.readouterr().out
    assert code == 1
    assert "FAILED broken" in out and "f1 of BrokenDetector = 0.0000, expected >= 0.5" in out
    assert "FAILED crash" in out and "RuntimeError: firmware fault" in out
    assert "ok     good" in out and "1 passed, 2 failed" in out
    cases = {c.get("name"): c for c in ET.parse(junit).getroot()}
    assert cases["broken"].find("failure") is not None
    assert cases["crash"].find("error") is not None
    assert cases["good"].find("failure") is None


def test_check_expect_order_and_bounds():
    s = {"methods": {"a": {"f1": 0.9, "recall": 0.5}, "b": {"f1": 0.95, "recall": 0.7}}}
    assert check_expect(s, {"f1_min": {"a": 0.8}}) == []
    assert check_expect(s, {"recall_max": {"b": 0.6}}) == ["recall of b = 0.7000, expected <= 0.6"]
    assert check_expect(s, {"f1_order": ["a", "b"]}) == ["f1_order: F1 a=0.9000 is not above b=0.9500"]


def test_streamed_blocks_give_the_same_run(tmp_path):
    """A run written in blocks of 37 frames scores exactly like one in a single block,
    and its parquet files hold one row group per block."""
    import pyarrow.parquet as pq

    scn = from_dict(BASE | {"name": "blocks", "detector": {"methods": ["raw", "mmtunnel"]}})
    a = run(scn, tmp_path / "a", chunk_frames=37)
    b = run(scn, tmp_path / "b", chunk_frames=10_000)
    strip = ("frames_per_s",)
    for m in ("raw", "mmtunnel"):
        va = {k: v for k, v in a["methods"][m].items() if k not in strip}
        vb = {k: v for k, v in b["methods"][m].items() if k not in strip}
        assert va == vb, m
    assert pq.ParquetFile(tmp_path / "a" / "points.parquet").num_row_groups == 4   # 120 frames
    assert pq.ParquetFile(tmp_path / "b" / "points.parquet").num_row_groups == 1
    pa_, pb_ = (pd.read_parquet(tmp_path / d / "corrections.parquet") for d in ("a", "b"))
    pd.testing.assert_frame_equal(pa_.sort_values(["method", "point"]).reset_index(drop=True),
                                  pb_.sort_values(["method", "point"]).reset_index(drop=True))


def test_radar_calibration_error_in_a_scenario(tmp_path):
    scn = from_dict(BASE | {"radar": {"placement": "entrance", "calibration": {"yaw": 0.02}}})
    assert scn.published_pose.yaw == pytest.approx(scn.radar_pose.yaw + 0.02)
    with pytest.raises(ScenarioError, match=r"\[radar\.calibration\] unknown key 'yw'"):
        from_dict(BASE | {"radar": {"placement": "entrance", "calibration": {"yw": 0.1}}})
    good = run(from_dict(BASE | {"detector": {"methods": ["ghost_removal"]}}))
    bad = run(scn.__class__(**{**scn.__dict__, "methods": ("ghost_removal",)}))
    g, b = good["methods"]["ghost_removal"]["by_range"], bad["methods"]["ghost_removal"]["by_range"]
    # 0.02 rad moves points 0.02 r sideways: under the 1.5 m bound before 75 m (half of
    # the 50-100 m bin the two vehicles cross at one speed), 4-5 m at 200-250 m (array
    # mode keeps 39 of 56; points mode kept more, its ghost points widening clusters)
    assert b["50-100"]["tp"] >= 0.5 * g["50-100"]["tp"]
    assert g["200-250"]["tp"] > 20 and b["200-250"]["tp"] == 0


def test_the_readme_scenario_example_is_valid():
    import re

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = re.search(r"### Writing a scenario\s+```toml\n(.*?)```", text, re.S).group(1)
    block = "\n".join(ln for ln in block.splitlines() if not ln.startswith("plugins"))
    import tomllib

    scn = from_dict(tomllib.loads(block), source="README.md")
    assert scn.name == "occlusion-straight-entrance" and len(scn.demand.vehicles) == 2
