"""Plugins and real logs (issue 16 item 5): plugins found beside the scenario and in the
working directory; checked on test frames before SUMO starts; DataFrame and dict
returns; plugins in `tunnel-twin detect`."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pandas as pd
import pytest
import tomli_w

import plugins as test_plugins
from test_exit_codes import SMALL
from twin import cli
from twin.run import run
from twin.scenario import from_dict

#: a plugin module written into a folder: ghost_removal behind the hook
MODULE = textwrap.dedent("""
    import detector

    class Mine:
        def __init__(self, params):
            self.det = detector.make("ghost_removal", params)

        def process(self, points, t):
            return self.det.process(points, t).tracks
""")


def scenario(plugins, methods=("ghost_removal",), **kw):
    return SMALL | {"detector": {"methods": list(methods), "plugins": list(plugins)}} | kw


def _cli(*args, cwd):
    """The installed console script (whose sys.path, unlike `python -m`'s, does not hold
    the working directory) in a new process without tests/ on its path."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    script = os.path.join(os.path.dirname(sys.executable), "tunnel-twin")
    return subprocess.run([script, *map(str, args)], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)


@pytest.mark.parametrize("where", ["beside the scenario", "in the working directory"])
def test_a_plugin_is_found_beside_the_scenario_or_in_the_cwd(tmp_path, where):
    scn_dir, cwd = tmp_path / "scenarios", tmp_path / "work"
    scn_dir.mkdir()
    cwd.mkdir()
    (scn_dir if where == "beside the scenario" else cwd).joinpath("my_det.py").write_text(MODULE)
    # a detector.py beside the scenario must not shadow the detector package
    (scn_dir / "detector.py").write_text("raise SystemExit('shadowed the package')\n")
    path = scn_dir / "s.toml"
    path.write_text(tomli_w.dumps(scenario(["my_det:Mine"])))
    r = _cli("compare", path, "--json", "--out", tmp_path / "o", cwd=cwd)
    assert r.returncode == 0, r.stderr
    import json

    m = json.loads(r.stdout)["methods"]
    # the plugin is ghost_removal: the same figures
    assert m["Mine"]["f1"] == m["ghost_removal"]["f1"] and m["Mine"]["tp"] > 0


def test_a_plugin_found_nowhere_is_a_one_line_error(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(tomli_w.dumps(scenario(["nowhere_det:Mine"])))
    r = _cli("run", path, "--out", tmp_path / "o", cwd=tmp_path)
    assert r.returncode == cli.EXIT_BAD_INPUT
    assert "plugin 'nowhere_det:Mine' cannot be loaded" in r.stderr
    assert r.stderr.count("\n") == 1 and not (tmp_path / "o").exists()


@pytest.mark.parametrize("plugin, words", [
    ("ReturnsText", "process() returned tracks as str; allowed: a numpy structured array, "
                    "a pandas DataFrame or a dict"),
    ("NoTrackId", "tracks have no field 'track_id'"),
    ("WrongGhostLength", "is_ghost has"),
    ("FailsOnEmpty", "process() raised ValueError"),
    ("CrashingDetector", "process() raised RuntimeError: firmware fault"),
])
def test_a_bad_plugin_fails_before_sumo_starts(tmp_path, monkeypatch, capsys, plugin, words):
    from sumo_networks.simulation import Simulation

    def no_sumo(self):
        raise AssertionError("SUMO was started")

    monkeypatch.setattr(Simulation, "start", no_sumo)
    path = tmp_path / "s.toml"
    path.write_text(tomli_w.dumps(scenario([f"plugins:{plugin}"])))
    out = tmp_path / "o"
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", str(path), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert exc.value.code == cli.EXIT_BAD_INPUT, err
    assert f"plugin {plugin}: " in err and words in err and "before the run" in err
    assert err.count("\n") == 1 and not out.exists()


def test_the_check_uses_its_own_instance(tmp_path):
    """The run's instance never sees the test frames: they go to a fresh one."""
    test_plugins.CallLog.calls.clear()
    test_plugins.CallLog.made = 0
    scn = from_dict(scenario(["plugins:CallLog"]))
    run(scn)
    first = [c for c in test_plugins.CallLog.calls if c[0] == 1]
    second = [c for c in test_plugins.CallLog.calls if c[0] == 2]
    assert test_plugins.CallLog.made == 2
    assert [(t, n) for _, t, n in first] == [(0.0, 0), (0.1, 3)]
    assert len(second) == scn.frames and second[0][1] == 0.1
    assert [t for _, t, _ in second] == sorted({t for _, t, _ in second})


@pytest.mark.parametrize("kind", ["DataFrameTracks", "DictTracks"])
def test_dataframe_and_dict_returns_are_accepted(kind):
    summary = run(from_dict(scenario([f"plugins:{kind}", "plugins:GhostRemovalPlugin"],
                                     methods=[], duration_s=6.0)))
    m = summary["methods"]
    # the same detector behind three kinds of return: the same tracks, the same scores
    for k in ("tp", "fp", "fn", "mota", "idf1"):
        assert m[kind][k] == m["GhostRemovalPlugin"][k], k
    assert m[kind]["tp"] > 0
    if kind == "DataFrameTracks":          # its is_ghost and corrected came through too
        assert m[kind]["ghost_in_box"] == m["GhostRemovalPlugin"]["ghost_in_box"]


# -- tunnel-twin detect --plugin ------------------------------------------------------------


@pytest.fixture(scope="module")
def log_files(tmp_path_factory):
    """A recorded log (a short run's points) and the tunnel and radar TOML of its radar."""
    d = tmp_path_factory.mktemp("plugin_log")
    out = d / "run"
    run(from_dict(SMALL | {"duration_s": 6.0, "detector": {"methods": ["raw"]}}), out)
    pts = pd.read_parquet(out / "points.parquet")[["frame", "t", "x", "y", "v_d"]]
    pts.to_parquet(d / "log.parquet")
    import json

    pose = json.loads((out / "summary.json").read_text())["radar_pose"]
    (d / "radar.toml").write_text(tomli_w.dumps({"radar": pose}))
    return d


def test_detect_runs_plugins_beside_the_methods(log_files, tmp_path):
    out = tmp_path / "d"
    r = subprocess.run([sys.executable, "-m", "twin.cli", "detect", str(log_files / "log.parquet"),
                        "--tunnel", "straight", "--radar", str(log_files / "radar.toml"),
                        "--method", "ghost_removal", "--plugin", "plugins:GhostRemovalPlugin",
                        "--plugin", "plugins:DataFrameTracks", "--out", str(out), "--quiet"],
                       capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, PYTHONPATH=os.path.dirname(test_plugins.__file__)))
    assert r.returncode == 0, r.stderr
    det = pd.read_parquet(out / "detections.parquet")
    cor = pd.read_parquet(out / "corrections.parquet")
    assert set(det["method"]) == {"ghost_removal", "GhostRemovalPlugin", "DataFrameTracks"}
    cols = ["frame", "track_id", "x", "y", "vx", "vy", "in_region"]

    def of(table, m, c):
        return table[table["method"] == m][c].reset_index(drop=True)

    ref = of(det, "ghost_removal", cols)
    assert len(ref) > 10
    for m in ("GhostRemovalPlugin", "DataFrameTracks"):
        pd.testing.assert_frame_equal(of(det, m, cols), ref)
    # the plugin's per-point labels came through (DataFrameTracks returns them)
    pd.testing.assert_frame_equal(of(cor, "DataFrameTracks", ["point", "is_ghost"]),
                                  of(cor, "ghost_removal", ["point", "is_ghost"]))
    assert (out / "bird_eye.png").exists()


def test_detect_plugin_only_and_bad_plugins(log_files, tmp_path, capsys, monkeypatch):
    monkeypatch.syspath_prepend(os.path.dirname(test_plugins.__file__))
    base = ["detect", str(log_files / "log.parquet"), "--tunnel", "straight", "--radar",
            str(log_files / "radar.toml")]
    out = tmp_path / "only"
    assert cli.main([*base, "--plugin", "plugins:DictTracks", "--out", str(out),
                     "--quiet", "--no-plot"]) == 0
    assert set(pd.read_parquet(out / "detections.parquet")["method"]) == {"DictTracks"}
    for plugin, words in (("plugins:ReturnsText", "process() returned tracks as str"),
                          ("plugins:Nope", "--plugin 'plugins:Nope' cannot be loaded"),
                          ("plugins", "must be 'module:Class'")):
        bad = tmp_path / "bad"
        with pytest.raises(SystemExit) as exc:
            cli.main([*base, "--plugin", plugin, "--out", str(bad)])
        err = capsys.readouterr().err
        assert exc.value.code == cli.EXIT_BAD_INPUT and words in err, err
        assert err.count("\n") == 1 and not bad.exists()
    np.testing.assert_equal(len(list(tmp_path.iterdir())), 1)


def test_the_example_plugin_runs_as_the_readme_says(tmp_path):
    """examples/plugin: the plugin beside its scenario, run from elsewhere."""
    from pathlib import Path

    example = Path(__file__).resolve().parent.parent / "examples" / "plugin" / "plugin-only.toml"
    out = tmp_path / "o"
    r = _cli("run", example, "--duration", "25", "--out", out, "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    import json

    m = json.loads((out / "summary.json").read_text())["methods"]
    assert list(m) == ["MyDetector"] and m["MyDetector"]["tp"] > 0


@pytest.mark.parametrize("plugin, words", [
    ("NanPosition", "tracks field 'x' holds a non-finite value"),
    ("TwoDimensional", "tracks field 'track_id' has shape (1, 2)"),
    ("InitFails", "constructing it raised OSError: calibration file missing"),
])
def test_more_bad_plugins_are_bad_input(tmp_path, capsys, plugin, words):
    path = tmp_path / "s.toml"
    path.write_text(tomli_w.dumps(scenario([f"plugins:{plugin}"])))
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", str(path), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert exc.value.code == cli.EXIT_BAD_INPUT and f"plugin {plugin}: " in err and words in err


def test_empty_returns_and_huge_ids(tmp_path):
    from twin.plugins import frame_result

    for empty in ([], pd.DataFrame(), np.zeros(0), {}):
        assert len(frame_result(empty, 0, "p").tracks) == 0
    ids = np.array([2**60 + 1, 2**60 + 2], dtype=np.int64)
    res = frame_result({"track_id": ids, "x": [1.0, 2.0], "y": [0.0, 0.0]}, 0, "p")
    assert res.tracks["track_id"].tolist() == ids.tolist()     # not rounded to one id
    # a whole run with both
    summary = run(from_dict(scenario(["plugins:EmptyFrameNoColumns", "plugins:HugeIds",
                                      "plugins:GhostRemovalPlugin"], methods=[],
                                     duration_s=6.0)))
    m = summary["methods"]
    for k in ("tp", "fp", "fn", "idf1"):
        assert m["EmptyFrameNoColumns"][k] == m["HugeIds"][k] == m["GhostRemovalPlugin"][k]


def test_in_a_suite_a_plugin_failing_its_check_is_that_cases_error(tmp_path, capsys):
    """A suite runs plugin code only inside its runs: a plugin failing the check is a
    failed case (exit 1), the other cases run."""
    folder = tmp_path / "suite"
    folder.mkdir()
    (folder / "a-good.toml").write_text(tomli_w.dumps(scenario([]) | {"name": "a-good"}))
    (folder / "b-bad.toml").write_text(tomli_w.dumps(scenario(["plugins:ReturnsText"])
                                                     | {"name": "b-bad"}))
    assert cli.main(["suite", str(folder)]) == cli.EXIT_CHECKS_FAILED
    out = capsys.readouterr().out
    assert "ok     a-good" in out and "FAILED b-bad" in out
    assert "error: PluginCheckError: plugin ReturnsText: process() returned tracks as str" in out


@pytest.mark.parametrize("value", ["raw,", ",", "", " , mmtunnel"])
def test_an_empty_method_name_is_a_one_line_error(tmp_path, capsys, value):
    path = tmp_path / "s.toml"
    path.write_text(tomli_w.dumps(scenario([])))
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", str(path), "--out", str(tmp_path / "o"), "--methods", value])
    err = capsys.readouterr().err
    assert exc.value.code == cli.EXIT_BAD_INPUT and "has an empty name" in err
    assert err.count("\n") == 1 and not (tmp_path / "o").exists()
