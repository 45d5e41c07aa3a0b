"""SUMO's files in every run directory (issue 16 item 2): the network, the routes, the
events, a .sumocfg that SUMO saved from the run's own options and SUMO's FCD output;
`sumo -c` on the saved config replays the same traffic; sumo-gui opens on it."""

from __future__ import annotations

import gzip
import math
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest
import tomli_w

from sumo_networks import LaneClosure, SpeedLimit, StopAndGo
from sumo_networks.demand import event_changes, events_additional_xml
from sumo_networks.network import sumo_binary, sumo_home
from sumo_networks.simulation import SUMO_FILES
from twin import cli
from twin.rundir import SUMO_DIR
from twin.sumo_gui import RADAR_FILE, VIEW_FILE, gui_command, region_polygon

#: a short run with every kind of event, where its vehicles are within 24 s: a speed
#: limit on the approach, stop-and-go and a lane closure in the tunnel (the
#: additional file), an incident (a vehicle of the routes); flows of two classes
EVENTS = {
    "name": "events", "seed": 5, "duration_s": 24.0,
    "tunnel": {"preset": "straight"},
    "radar": {"placement": "entrance"},
    "traffic": {
        "flow": [{"vclass": "car", "per_hour": 1800.0}, {"vclass": "box_truck", "per_hour": 300.0}],
        "event": [
            {"kind": "speed_limit", "edge": "approach", "speed_mps": 6.0, "begin_s": 6.0},
            {"kind": "lane_closure", "edge": "tunnel", "lane": 1, "begin_s": 13.0,
             "end_s": 20.0},
            {"kind": "stop_and_go", "edge": "tunnel", "low_mps": 6.0, "high_mps": 16.0,
             "period_s": 8.0, "begin_s": 3.0},
            {"kind": "incident", "lane": 0, "s_m": 300.0, "begin_s": 2.0, "duration_s": 10.0},
        ],
    },
    "detector": {"methods": ["raw"]},
}


def fcd_rows(path) -> list[tuple]:
    """(time, id, x, y, speed, lane) of every vehicle of an FCD file, in file order."""
    opener = gzip.open if str(path).endswith(".gz") else open
    with opener(path, "rb") as f:
        root = ET.parse(f).getroot()
    return [(float(ts.get("time")), v.get("id"), float(v.get("x")), float(v.get("y")),
             float(v.get("speed")), v.get("lane"))
            for ts in root.iter("timestep") for v in ts.iter("vehicle")]


@pytest.fixture(scope="module")
def events_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("sumo_files")
    scn = d / "events.toml"
    scn.write_text(tomli_w.dumps(EVENTS))
    out = d / "run"
    assert cli.main(["run", str(scn), "--out", str(out), "--quiet"]) == 0
    return out


def test_run_directory_holds_sumo_files(events_run):
    folder = events_run / SUMO_DIR
    assert {p.name for p in folder.iterdir()} == {*SUMO_FILES, RADAR_FILE, VIEW_FILE}
    cfg = ET.parse(folder / "run.sumocfg").getroot()
    inputs = {e.tag: e.get("value") for e in cfg.find("input")}
    # paths relative to the config: the run directory can be moved or copied
    assert inputs == {"net-file": "network.net.xml", "route-files": "routes.rou.xml",
                      "additional-files": "events.add.xml"}
    # the run's own options, as SUMO saved them
    assert cfg.find("random_number/seed").get("value") == "5"
    assert cfg.find("time/step-length").get("value") == "0.1"
    assert cfg.find("processing/lanechange.duration").get("value") == "5.0"


def test_sumo_replays_the_saved_config_with_the_same_vehicles(events_run, tmp_path):
    """`sumo -c sumo/run.sumocfg` (SUMO's own binary, a new process) drives every vehicle
    exactly as the run did: its FCD equals the run's FCD row for row, and the run's
    truth table holds the same vehicles at the same places."""
    folder = tmp_path / "copy"
    shutil.copytree(events_run / SUMO_DIR, folder)       # relative paths: it moves
    replay = tmp_path / "replay.xml"
    env = dict(os.environ, SUMO_HOME=str(sumo_home()))
    res = subprocess.run([str(sumo_binary("sumo")), "-c", str(folder / "run.sumocfg"),
                          "--fcd-output", str(replay)], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    run_fcd = fcd_rows(events_run / SUMO_DIR / "fcd.xml.gz")
    again = fcd_rows(replay)
    assert len(run_fcd) > 500
    # the config ends 1 s after the run's last step (the run's own --end), the run
    # stopped stepping at its duration
    last = run_fcd[-1][0]
    assert again[:len(run_fcd)] == run_fcd and again[len(run_fcd)][0] > last
    # the events did something: the incident stood; the approach's limit of 6 m/s from
    # 6 s held from 10 s on (SUMO's speed factors reach ~1.3 x the limit), where
    # vehicles drove above 15 m/s before
    assert any(r[1].startswith("incident") and r[4] == 0.0 for r in again)
    approach = [(t, v) for t, _, _, _, v, lane in again if lane.startswith("approach")]
    assert max(v for t, v in approach if t < 6.0) > 15.0
    assert max(v for t, v in approach if t >= 10.0) <= 6.0 * 1.3
    # against the run's truth: same vehicles in every frame; SUMO's FCD position is
    # the front bumper, truth the box centre (twin: front - length/2 along heading)
    truth = pd.read_parquet(events_run / "truth.parquet")
    fcd = pd.DataFrame(again, columns=["time", "id", "x", "y", "speed", "lane"])
    # FCD's timestep t is the state after the step that began at t; truth frame k is
    # after k + 1 steps, at t = (k + 1) * 0.1
    fcd["frame"] = np.rint(fcd["time"] / 0.1).astype(int)
    fcd = fcd[fcd["frame"] <= truth["frame"].max()]
    a = fcd.set_index(["frame", "id"]).sort_index()
    b = truth.set_index(["frame", "vehicle_id"]).sort_index()
    assert list(a.index) == list(b.index)
    front_x = b["x"] + b["length"] / 2 * np.cos(b["heading"])
    front_y = b["y"] + b["length"] / 2 * np.sin(b["heading"])
    # FCD writes 2 decimals (SUMO's default --precision)
    assert np.abs(a["x"].to_numpy() - front_x.to_numpy()).max() <= 0.0051
    assert np.abs(a["y"].to_numpy() - front_y.to_numpy()).max() <= 0.0051
    assert np.abs(a["speed"].to_numpy() - b["speed"].to_numpy()).max() <= 0.0051


def test_a_new_run_replaces_the_old_sumo_folder(events_run, tmp_path):
    out = tmp_path / "o"
    shutil.copytree(events_run, out)
    old_routes = (out / SUMO_DIR / "routes.rou.xml").read_text()
    small = dict(EVENTS, duration_s=3.0, traffic={"flow": [{"vclass": "car", "per_hour": 900.0}]})
    scn = tmp_path / "s.toml"
    scn.write_text(tomli_w.dumps(small))
    assert cli.main(["run", str(scn), "--out", str(out), "--quiet", "--force"]) == 0
    assert (out / SUMO_DIR / "routes.rou.xml").read_text() != old_routes
    assert ET.parse(out / SUMO_DIR / "events.add.xml").getroot().findall("*") == []
    assert ET.parse(out / SUMO_DIR / "run.sumocfg").getroot().find(
        "time/end").get("value") == "4.0"


# -- the events' one schedule, by hand ------------------------------------------------


def test_event_changes_known_values():
    # posted 20 m/s; 10 m/s on "tunnel" during [1.0, 2.0); lane tunnel_1 closed [0.5, 1.5)
    ev = (SpeedLimit("tunnel", 10.0, 1.0, 2.0), LaneClosure("tunnel", 1, 0.5, 1.5))
    assert event_changes(ev, 20.0, 6, 0.5) == [
        (0, "speed", "tunnel", 20.0), (0, "closed", "tunnel_1", False),
        (1, "closed", "tunnel_1", True), (2, "speed", "tunnel", 10.0),
        (3, "closed", "tunnel_1", False), (4, "speed", "tunnel", 20.0)]
    # stop-and-go, period 2 s, duty 0.25: low on [0, 0.5), high on [0.5, 2), ...; a
    # lower speed limit wins while both are active
    sg = (StopAndGo("tunnel", 3.0, 12.0, 2.0, duty=0.25), SpeedLimit("tunnel", 5.0, 2.5, 3.0))
    assert event_changes(sg, 20.0, 8, 0.5) == [
        (0, "speed", "tunnel", 3.0), (1, "speed", "tunnel", 12.0), (4, "speed", "tunnel", 3.0),
        (5, "speed", "tunnel", 5.0), (6, "speed", "tunnel", 12.0)]
    assert event_changes((), 20.0, 100, 0.1) == []


def test_events_additional_file_holds_the_schedule():
    changes = [(0, "speed", "tunnel", 20.0), (0, "closed", "tunnel_1", False),
               (3, "closed", "tunnel_1", True), (5, "speed", "tunnel", 7.5),
               (9, "closed", "tunnel_1", False), (12, "closed", "tunnel_1", True)]
    root = ET.fromstring(events_additional_xml(changes, {"tunnel": ["tunnel_0", "tunnel_1"]},
                                               0.1, 30.0))
    vss = root.find("variableSpeedSign")
    assert vss.get("lanes") == "tunnel_0 tunnel_1"
    assert [(float(s.get("time")), float(s.get("speed"))) for s in vss] == [(0.0, 20.0),
                                                                            (0.5, 7.5)]
    rr = root.find("rerouter")
    assert rr.get("edges") == "tunnel"
    spans = [(float(i.get("begin")), float(i.get("end")), i.find("closingLaneReroute").get("id"),
              i.find("closingLaneReroute").get("disallow")) for i in rr.iter("interval")]
    assert spans == [(0.3, 0.9, "tunnel_1", "all"), (1.2, 30.0, "tunnel_1", "all")]


# -- sumo-gui ----------------------------------------------------------------------------


def test_radar_shapes_cover_the_radar_and_its_region(events_run):
    from twin.scenario import load

    scn = load(_scenario_file(events_run))
    poly = region_polygon(scn)
    # independent: the straight preset's centerline is y = 0, so the region is the
    # rectangle x in [x_radar + near, x_radar + far], |y| <= floor half width
    near, far = scn.algorithm.sensing_m
    pose = scn.radar_pose
    half = scn.tunnel.floor_half_width_m
    assert poly[:, 0].min() == pytest.approx(pose.x + near, abs=1e-6)
    assert poly[:, 0].max() == pytest.approx(min(pose.x + far, scn.tunnel.length_m), abs=1e-6)
    assert np.abs(poly[:, 1]).max() == pytest.approx(half, abs=1e-6)
    root = ET.parse(events_run / SUMO_DIR / RADAR_FILE).getroot()
    poi = root.find("poi")
    assert (float(poi.get("x")), float(poi.get("y"))) == pytest.approx((pose.x, pose.y), abs=0.01)
    view = ET.parse(events_run / SUMO_DIR / VIEW_FILE).getroot().find("viewport")
    assert float(view.get("x")) == pytest.approx((pose.x + poly[:, 0].max()) / 2, abs=0.01)


def _scenario_file(run_dir):
    path = run_dir.parent / "events.toml"
    assert path.exists()
    return path


def test_gui_command_opens_the_run_config(events_run):
    cmd = gui_command(events_run)
    assert cmd[0].endswith("sumo-gui")
    assert cmd[cmd.index("-c") + 1] == str(events_run / SUMO_DIR / "run.sumocfg")
    assert str(events_run / SUMO_DIR / RADAR_FILE) in cmd[cmd.index("--additional-files") + 1]


def test_gui_errors_are_one_line_before_any_work(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    scn = tmp_path / "s.toml"
    scn.write_text(tomli_w.dumps(dict(EVENTS, duration_s=3.0)))
    out = tmp_path / "o"
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", str(scn), "--out", str(out), "--gui"])
    assert exc.value.code == 2
    msg = capsys.readouterr().err
    assert "DISPLAY is not set" in msg and msg.count("\n") == 1
    assert not out.exists()                          # refused before the run
    with pytest.raises(SystemExit):
        cli.main(["gui", str(tmp_path)])
    assert "is not a complete run directory (no summary.json)" in capsys.readouterr().err


@pytest.mark.parametrize("args, words", [
    (["--at", "3"], "--at needs --snapshot"),
    (["--snapshot", "x.png", "--at", "-1"], "--at must be a time >= 0 s"),
    (["--snapshot", "x.gif"], "allowed file types .png, .jpg, .svg"),
])
def test_gui_option_errors(events_run, args, words, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["gui", str(events_run), *args])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and words in err and err.count("\n") == 1


@pytest.mark.skipif(shutil.which("xvfb-run") is None,
                    reason="no xvfb-run here (Debian's xvfb): sumo-gui needs a display")
def test_sumo_gui_saves_a_snapshot_under_xvfb(events_run, tmp_path):
    shot = tmp_path / "gui.png"
    res = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1700x900x24", sys.executable,
                          "-m", "twin.cli", "gui", str(events_run), "--snapshot", str(shot),
                          "--at", "12"], capture_output=True, text=True, timeout=240)
    assert res.returncode == 0, res.stderr
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("RGB"))
    assert img.shape[1] >= 1000 and img.std() > 5       # a drawn view, not a blank one
    assert math.isfinite(float(img.mean()))


def test_the_run_directory_lists_agree():
    from twin.rundir import SUMO_DIR_FILES

    assert set(SUMO_DIR_FILES) == {*SUMO_FILES, RADAR_FILE, VIEW_FILE}


def test_a_sumo_folder_that_is_not_a_runs_is_never_deleted(tmp_path, capsys):
    """A user's own sumo/ folder in --out: run refuses the folder (even with --force),
    detect lands beside it and leaves it as it was."""
    out = tmp_path / "proj"
    (out / SUMO_DIR).mkdir(parents=True)
    mine = out / SUMO_DIR / "my_real_tunnel.net.xml"
    mine.write_text("<net/>")
    scn = tmp_path / "s.toml"
    scn.write_text(tomli_w.dumps(dict(EVENTS, duration_s=3.0)))
    for force in ([], ["--force"]):
        with pytest.raises(SystemExit) as exc:
            cli.main(["run", str(scn), "--out", str(out), "--quiet", *force])
        err = capsys.readouterr().err
        assert exc.value.code == 2 and "holds files that are not a run's (sumo)" in err
    assert mine.read_text() == "<net/>"
    # detect's landing never touches a sumo/ folder
    pts = pd.DataFrame({"frame": [0, 1], "x": [100.0, 101.0], "y": [-1.8, -1.8],
                        "v_d": [-15.0, -15.0]})
    pts.to_parquet(tmp_path / "log.parquet")
    (tmp_path / "radar.toml").write_text("x = 0.0\ny = 0.0\nz = 5.0\nyaw = 0.0\n")
    assert cli.main(["detect", str(tmp_path / "log.parquet"), "--tunnel", "straight",
                     "--radar", str(tmp_path / "radar.toml"), "--method", "raw", "--out",
                     str(out), "--quiet", "--no-plot"]) == 0
    assert mine.read_text() == "<net/>" and (out / "detections.parquet").exists()


def test_closures_of_every_lane_at_once_are_refused(tmp_path, capsys):
    ev = [{"kind": "lane_closure", "edge": "tunnel", "lane": 0, "begin_s": 2.0, "end_s": 10.0},
          {"kind": "lane_closure", "edge": "tunnel", "lane": 1, "begin_s": 5.0, "end_s": 8.0}]
    scn = tmp_path / "s.toml"
    flow = [{"vclass": "car", "per_hour": 900.0}]
    scn.write_text(tomli_w.dumps(dict(EVENTS, traffic={"flow": flow, "event": ev})))
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", str(scn), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1
    assert "traffic.event[0], traffic.event[1] (LaneClosure) close every lane of 'tunnel' " \
           "at t = 5 s" in err
    # apart in time they are fine
    ev[1] |= {"begin_s": 10.0, "end_s": 12.0}
    from twin.scenario import from_dict

    from_dict(dict(EVENTS, traffic={"flow": flow, "event": ev}))


def test_gui_checks_the_snapshot_and_the_time_first(events_run, tmp_path, capsys):
    for args, words in ((["--snapshot", str(tmp_path / "no" / "x.png")], "folder does not exist"),
                        (["--snapshot", str(tmp_path / "x.png"), "--at", "25"],
                         "--at 25 s is after the run's end (24 s)")):
        with pytest.raises(SystemExit) as exc:
            cli.main(["gui", str(events_run), *args])
        err = capsys.readouterr().err
        assert exc.value.code == 2 and words in err and err.count("\n") == 1
