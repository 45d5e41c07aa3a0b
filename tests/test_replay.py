"""The 3D replay (issue 16 item 1): tunnel-twin replay writes a Rerun recording of a
run directory; read back here with rerun's own reader and checked against the run's
tables, entity by entity and frame by frame."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w

from twin import cli
from twin.replay import POINT_Z_M, TRAIL_FRAMES, record
from twin.rundir import load_run
from twin.run import run
from twin.scenario import from_dict

#: 5 s, three vehicles: a box truck right behind a car in lane 0 (seen from the
#: entrance radar, it hides the car: occluded boxes), a car in lane 1
SCENARIO = {
    "name": "replay", "seed": 1, "duration_s": 5.0,
    "tunnel": {"preset": "straight"},
    "radar": {"placement": "entrance"},
    "traffic": {"vehicle": [
        {"vclass": "car", "lane": 0, "speed_mps": 14.0, "depart_station_m": 75.0},
        {"vclass": "box_truck", "lane": 0, "speed_mps": 14.0, "depart_station_m": 62.0},
        {"vclass": "car", "lane": 1, "speed_mps": 15.0, "depart_station_m": 50.0}]},
    "detector": {"methods": ["raw", "mmtunnel"]},
}
#: the ghost-label convention (docs/data-contract.md) written out: class id of (order, type)
CLASS_OF = {(0, 0): 0, (1, 0): 10, (2, 1): 21, (2, 2): 22, (3, 2): 32}
PER_FRAME = ["truth/boxes", "radar/points", *(f"methods/{m}/{e}" for m in ("raw", "mmtunnel")
                                               for e in ("corrected", "tracks", "trails"))]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    run(from_dict(SCENARIO), out, quiet=True)
    return out


@pytest.fixture(scope="module")
def tables(run_dir):
    return load_run(run_dir)


def read(path):
    """The recording as (static, temporal): static {entity: {column: last value}},
    temporal {entity: DataFrame, one row per logged frame, sorted by frame}."""
    from rerun.chunk import RrdReader

    static, rows = {}, {}
    for chunk in RrdReader(path).stream():
        d = chunk.to_record_batch().to_pydict()
        d.pop("rerun.controls.RowId", None)
        e = chunk.entity_path.lstrip("/")
        if chunk.is_static:
            static.setdefault(e, {}).update({k: v[-1] for k, v in d.items()})
        else:
            rows.setdefault(e, []).extend({k: d[k][i] for k in d} for i in range(chunk.num_rows))
    return static, {e: pd.DataFrame(r).sort_values("frame", ignore_index=True)
                    for e, r in rows.items()}


@pytest.fixture(scope="module")
def rrd(run_dir, tmp_path_factory):
    return record(run_dir, tmp_path_factory.mktemp("rrd") / "all.rrd")


@pytest.fixture(scope="module")
def recording(rrd):
    return read(rrd)


def flat(df: pd.DataFrame, col: str) -> np.ndarray:
    """The instances of ``col`` of every row, concatenated (frame order)."""
    vals = [v for row in df[col] for v in (row if row is not None else [])]
    return np.array(vals)


def test_every_entity_is_there_and_every_frame_on_the_timeline(recording, tables):
    static, temporal = recording
    summary, truth = tables[0], tables[1]
    assert {"tunnel/mesh", "tunnel/wireframe", "tunnel/lanes", "radar/sensor",
            "radar/fov"} <= set(static)
    assert set(PER_FRAME) <= set(temporal)
    for e in PER_FRAME:
        assert temporal[e]["frame"].tolist() == list(range(summary["frames"])), e
    # sim_time is the run's own clock: the truth table's t of each frame
    t = temporal["truth/boxes"].set_index("frame")["sim_time"].map(pd.Timedelta.total_seconds)
    t_truth = truth.groupby("frame")["t"].first()
    assert np.allclose(t.loc[t_truth.index], t_truth, atol=1e-9)


def test_radar_points_are_the_runs_points_with_class_ids_of_their_labels(recording, tables):
    _, temporal = recording
    points = tables[2].sort_values("frame", kind="stable")
    rp = temporal["radar/points"]
    pos = flat(rp, "Points3D:positions")
    assert pos.shape == (len(points), 3)
    assert np.allclose(pos[:, :2], points[["x", "y"]].to_numpy(), atol=1e-5)     # float32
    assert np.all(pos[:, 2] == np.float32(POINT_Z_M))
    expected = [CLASS_OF[(o, t)] for o, t in zip(points["order"], points["type"])]
    assert flat(rp, "Points3D:class_ids").tolist() == expected
    assert flat(rp, "snr_db") == pytest.approx(points["snr_db"].to_numpy())
    # one chosen frame, on its own: the one with the most kinds of points
    f = int(points.groupby("frame").apply(lambda g: len(set(zip(g["order"], g["type"]))),
                                          include_groups=False).idxmax())
    row = rp[rp["frame"] == f].iloc[0]
    pf = points[points["frame"] == f]
    assert len(set(zip(pf["order"], pf["type"]))) >= 2
    assert np.allclose(np.array(row["Points3D:positions"])[:, :2], pf[["x", "y"]], atol=1e-5)
    assert list(row["Points3D:class_ids"]) == [CLASS_OF[k] for k in zip(pf["order"], pf["type"])]


def test_the_legend_names_every_class_logged(recording):
    static, temporal = recording
    ctx = static["radar/points"]["AnnotationContext:context"][0]
    labels = {c["class_id"]: c["class_description"]["info"]["label"] for c in ctx}
    assert set(CLASS_OF.values()) <= set(labels)
    assert "direct" in labels[10] and "clutter" in labels[0]
    assert set(flat(temporal["radar/points"], "Points3D:class_ids")) <= set(labels)
    boxes = static["truth/boxes"]["AnnotationContext:context"][0]
    assert {c["class_description"]["info"]["label"] for c in boxes} == {"visible", "occluded"}


def test_a_default_layout_and_a_legend_come_with_it(rrd, recording):
    from rerun.chunk import RrdReader

    static, _ = recording
    text = static["legend"]["TextDocument:text"][0]
    for k in CLASS_OF.values():
        assert f"| {k} |" in text
    assert "raw:" in text and "mmtunnel:" in text and "occluded vehicle" in text
    # the blueprint: a 3D view (its eye set) and the legend's text view
    reader = RrdReader(rrd)
    (blueprint,) = reader.blueprints()
    kinds, paths = [], []
    for chunk in reader.stream(store=blueprint):
        paths.append(chunk.entity_path)
        d = chunk.to_record_batch().to_pydict()
        kinds += [k for row in d.get("ViewBlueprint:class_identifier", []) for k in row]
    assert sorted(kinds) == ["3D", "TextDocument"]
    assert any(p.endswith("/EyeControls3D") for p in paths)


def test_truth_boxes_are_the_vehicles_occluded_ones_marked(recording, tables):
    _, temporal = recording
    truth = tables[1].sort_values("frame", kind="stable")
    tb = temporal["truth/boxes"]
    assert truth["occluded"].any() and not truth["occluded"].all()   # the scenario shows both
    occluded_id = next(c["class_id"] for c in
                       recording[0]["truth/boxes"]["AnnotationContext:context"][0]
                       if c["class_description"]["info"]["label"] == "occluded")
    ids = flat(tb, "Boxes3D:class_ids")
    assert ((ids == occluded_id) == truth["occluded"].to_numpy()).all()
    labels = flat(tb, "Boxes3D:labels")
    assert [lab.split()[0] for lab in labels] == truth["vehicle_id"].tolist()
    assert [lab.endswith("(occluded)") for lab in labels] == truth["occluded"].tolist()
    c = flat(tb, "Boxes3D:centers")
    assert np.allclose(c, np.column_stack([truth["x"], truth["y"], truth["height"] / 2]),
                       atol=1e-4)
    half = flat(tb, "Boxes3D:half_sizes")
    assert np.allclose(half * 2, truth[["length", "width", "height"]], atol=1e-5)
    # the rotation turns the box's x axis to the vehicle's heading, about z
    q = flat(tb, "Boxes3D:quaternions")                                  # x, y, z, w
    assert np.allclose(q[:, :2], 0.0)
    ang = 2 * np.arctan2(q[:, 2], q[:, 3])
    err = (ang - truth["heading"].to_numpy() + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(err).max() < 1e-5


@pytest.mark.parametrize("method", ["raw", "mmtunnel"])
def test_each_methods_corrected_points_and_tracks(recording, tables, method):
    _, temporal = recording
    corr, dets = tables[3], tables[4]
    c = corr[(corr["method"] == method) & corr["is_ghost"] & corr["cx"].notna()]
    c = c.sort_values("frame", kind="stable")
    got = temporal[f"methods/{method}/corrected"]
    assert len(c) > 0
    assert np.allclose(flat(got, "Points3D:positions")[:, :2], c[["cx", "cy"]], atol=1e-5)
    counts = got.set_index("frame")["Points3D:positions"].map(len)
    assert counts.to_dict() == c.groupby("frame").size().reindex(counts.index, fill_value=0) \
        .to_dict()
    d = dets[dets["method"] == method].sort_values("frame", kind="stable")
    tr = temporal[f"methods/{method}/tracks"]
    assert np.allclose(flat(tr, "Points3D:positions")[:, :2], d[["x", "y"]], atol=1e-5)
    assert flat(tr, "track_id").tolist() == d["track_id"].tolist()
    # the trails: per track, its positions in the last TRAIL_FRAMES frames, oldest first
    trails = temporal[f"methods/{method}/trails"]
    assert trails["frame"].tolist() == list(range(tables[0]["frames"]))
    strips = [np.array(s) for row in trails["LineStrips3D:strips"] for s in row]
    assert len(strips) == len(d)
    assert max(len(s) for s in strips) == TRAIL_FRAMES
    for (_, row), strip in zip(d.iterrows(), strips):
        past = d[(d["track_id"] == row["track_id"]) & (d["frame"] > row["frame"] - TRAIL_FRAMES)
                 & (d["frame"] <= row["frame"])]
        assert np.allclose(strip[:, :2], past[["x", "y"]], atol=1e-5)


@pytest.fixture(scope="module")
def turned(run_dir, tmp_path_factory):
    """The run with its radar turned and moved (an exit radar looks back: yaw near pi)."""
    d = tmp_path_factory.mktemp("turned") / "run"
    shutil.copytree(run_dir, d)
    s = json.loads((d / "summary.json").read_text())
    s["radar_pose"] = {"x": 500.0, "y": 1.5, "z": 5.5, "yaw": 3.0}
    (d / "summary.json").write_text(json.dumps(s))
    return read(record(d, max_s=0.2))


@pytest.mark.parametrize("which", ["entrance", "turned"])
def test_radar_pose_and_its_field_of_view(recording, turned, tables, which):
    static, _ = recording if which == "entrance" else turned
    spec = tables[0]["radar_spec"]
    pose = tables[0]["radar_pose"] if which == "entrance" else \
        {"x": 500.0, "y": 1.5, "z": 5.5, "yaw": 3.0}
    sensor = static["radar/sensor"]
    assert np.allclose(sensor["Transform3D:translation"][0], [pose["x"], pose["y"], pose["z"]])
    axis_angle = sensor["Transform3D:rotation_axis_angle"][0]
    assert np.allclose(axis_angle["axis"], [0, 0, 1])
    assert axis_angle["angle"] == pytest.approx(pose["yaw"], abs=1e-6)
    fan = np.array(static["radar/fov"]["LineStrips3D:strips"][0])
    d = fan[:, :2] - [pose["x"], pose["y"]]
    r = np.hypot(d[:, 0], d[:, 1])
    near, far = np.isclose(r, spec["min_range_m"], atol=1e-3), np.isclose(r, spec["max_range_m"],
                                                                          atol=1e-3)
    assert (near | far).all() and near.any() and far.any()
    az = (np.arctan2(d[:, 1], d[:, 0]) - pose["yaw"] + np.pi) % (2 * np.pi) - np.pi
    half = spec["azimuth_fov_rad"] / 2
    assert az.min() == pytest.approx(-half, abs=1e-5) and az.max() == pytest.approx(half, abs=1e-5)
    assert np.allclose(fan[:, 2], pose["z"]) and np.allclose(fan[0], fan[-1])     # closed


def test_the_tunnel_mesh_is_the_vault_and_see_through(recording, tables):
    static, _ = recording
    tunnel = tables[0]["tunnel"]                               # the straight preset
    mesh = static["tunnel/mesh"]
    v = np.array(mesh["Mesh3D:vertex_positions"])
    tri = np.array(mesh["Mesh3D:triangle_indices"])
    used = v[np.unique(tri)]
    # every wall vertex lies on the vault's circle (centreline y = 0 here)
    rad = np.hypot(used[:, 1], used[:, 2] - tunnel["center_height_m"])
    assert np.allclose(rad, tunnel["radius_m"], atol=1e-4)
    assert used[:, 0].min() == pytest.approx(0.0, abs=1e-4)
    assert used[:, 0].max() == pytest.approx(tunnel["length_m"], abs=1e-3)
    alpha = mesh["Mesh3D:albedo_factor"][0] & 0xFF                   # RGBA packed
    assert 0 < alpha < 255


def test_max_s_and_methods_choose_what_goes_in(run_dir, tables, tmp_path):
    truth = tables[1]
    path = record(run_dir, tmp_path / "part.rrd", methods=["mmtunnel"], max_s=2.0)
    static, temporal = read(path)
    frames = sorted(truth.loc[truth["t"] <= 2.0 + 1e-9, "frame"].unique())
    assert 0 < len(frames) < tables[0]["frames"]
    for e in ("truth/boxes", "radar/points", "methods/mmtunnel/tracks"):
        assert temporal[e]["frame"].tolist() == frames, e
    assert not any(e.startswith("methods/raw") for e in temporal)


def test_cli_replay_default_out_and_how_to_open(run_dir, tmp_path, capsys):
    d = tmp_path / "run"
    shutil.copytree(run_dir, d)
    assert cli.main(["replay", str(d), "--max-s", "1", "--methods", "raw,mmtunnel"]) == 0
    out = capsys.readouterr().out
    assert f"rerun {d / 'replay.rrd'}" in out
    _, temporal = read(d / "replay.rrd")
    assert len(temporal["radar/points"]) == 10                         # 1 s at 10 Hz
    assert sorted(p.name for p in d.iterdir()) == sorted(
        [*(p.name for p in run_dir.iterdir()), "replay.rrd"])           # nothing else


@pytest.mark.parametrize("argv, says", [
    (["--methods", "raw,bogus"], "unknown method 'bogus'; this run has: raw, mmtunnel"),
    (["--methods", "mmtunel"], "unknown method 'mmtunel' (did you mean 'mmtunnel'?); this run "
                               "has: raw, mmtunnel"),
    (["--methods", " , "], "--methods ' , ' has an empty name; give method names separated "
                           "by commas"),
    (["--max-s", "0"], "--max-s must be a number of seconds > 0"),
    (["--max-s", "nan"], "--max-s must be a number of seconds > 0"),
    (["--max-s", "0.05"], "--max-s 0.05 holds no frame: the first is at t = 0.1 s"),
    (["--out", "{tmp}/no/such/x.rrd"], "does not exist"),
    (["--out", "{tmp}/x.gif"], "must end in .rrd"),
    (["--out", "{tmp}"], "is a folder"),
])
def test_cli_bad_input_is_one_line_and_writes_nothing(run_dir, tmp_path, argv, says):
    before = sorted(p.name for p in run_dir.iterdir())
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    with pytest.raises(SystemExit) as exc:
        cli.main(["replay", str(run_dir), *argv])
    assert exc.value.code == cli.EXIT_BAD_INPUT
    msg = str(exc.value)
    assert msg.startswith("tunnel-twin replay: ") and says in msg and "\n" not in msg
    assert sorted(p.name for p in run_dir.iterdir()) == before
    assert list(tmp_path.rglob("*")) == []


def test_cli_replay_of_a_folder_that_is_not_a_run(tmp_path):
    with pytest.raises(SystemExit) as exc:
        cli.main(["replay", str(tmp_path), "--out", str(tmp_path / "x.rrd")])
    assert exc.value.code == cli.EXIT_BAD_INPUT
    assert "no summary.json" in str(exc.value) and "\n" not in str(exc.value)
    assert list(tmp_path.iterdir()) == []


def test_a_failed_recording_keeps_the_earlier_file_and_leaves_no_part(run_dir, tmp_path,
                                                                     monkeypatch):
    import twin.replay as replay

    out = tmp_path / "r.rrd"
    record(run_dir, out, max_s=0.5)
    before = out.read_bytes()

    def broken(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(replay, "_log_frames", broken)
    with pytest.raises(RuntimeError):
        record(run_dir, out)
    assert out.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["r.rrd"]


def test_a_bug_while_recording_is_a_crash_not_bad_input(run_dir, tmp_path, monkeypatch):
    import twin.replay as replay

    def broken(*a, **k):
        raise ValueError("a bug")         # a ValueError, yet not the user's input

    monkeypatch.setattr(replay, "_log_frames", broken)
    with pytest.raises(SystemExit) as exc:
        cli.main(["replay", str(run_dir), "--out", str(tmp_path / "x.rrd")])
    assert exc.value.code == cli.EXIT_CRASHED and "a bug" in str(exc.value)
    assert list(tmp_path.iterdir()) == []


def write_scenario(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(tomli_w.dumps(SCENARIO | {"detector": {"methods": ["raw"]}}))
    return p


def test_run_plots_writes_the_3d_replay_too(tmp_path):
    out = tmp_path / "o"
    assert cli.main(["run", str(write_scenario(tmp_path)), "--out", str(out), "--plots",
                     "--duration", "1", "--quiet"]) == 0
    static, temporal = read(out / "replay.rrd")
    assert temporal["radar/points"]["frame"].tolist() == list(range(10))
    assert "methods/raw/tracks" in temporal and "tunnel/mesh" in static
    assert json.loads((out / "summary.json").read_text())["frames"] == 10


def test_a_run_with_a_replay_can_be_replaced_with_force(tmp_path):
    scn = str(write_scenario(tmp_path))
    out = tmp_path / "o"
    assert cli.main(["run", scn, "--out", str(out), "--duration", "0.5", "--quiet"]) == 0
    record(out)
    assert cli.main(["run", scn, "--out", str(out), "--duration", "0.5", "--quiet",
                     "--force"]) == 0
    assert not (out / "replay.rrd").exists()      # the old run's replay went with it


def test_the_cli_starts_without_importing_rerun():
    """rerun (~0.5 s to import) is imported by twin.replay only, when a replay is written."""
    code = "import sys, twin.cli; twin.cli.build_parser(); print('rerun' in sys.modules)"
    env = dict(os.environ, PYTHONPATH=str(Path(cli.__file__).parents[1]))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.stdout.strip() == "False", r.stderr
