"""The CLI's what-if options (issue 16, "CLI for CI"): --duration, --seed, --methods on
run / compare / suite, suite -k, compare --json, --version, help on every argument."""

from __future__ import annotations

import json

import pytest
import tomli_w

from test_exit_codes import SMALL as EXIT_SMALL
from twin import cli
from twin.scenario import ScenarioError, load, with_overrides
from twin.suite import scenario_files, select

#: test_exit_codes' small scenario (one car, 3 s), with three methods and bounds
SMALL = EXIT_SMALL | {
    "detector": {"methods": ["raw", "ghost_removal", "mmtunnel"]},
    "expect": {"f1_min": {"raw": 0.0, "mmtunnel": 0.0},
               "f1_order": ["mmtunnel", "raw"]},
}


def write(path, table):
    path.write_text(tomli_w.dumps(table))
    return path


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    out = capsys.readouterr().out.strip()
    assert out.startswith("tunnel-twin ") and out != "tunnel-twin "


def test_run_takes_duration_seed_and_methods(tmp_path):
    p = write(tmp_path / "s.toml", SMALL)
    out = tmp_path / "o"
    assert cli.main(["run", str(p), "--out", str(out), "--duration", "1.5", "--seed", "7",
                     "--methods", "raw, mmtunnel_plus", "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["frames"] == 15 and s["seed"] == 7 and s["duration_s"] == 1.5
    assert set(s["methods"]) == {"raw", "mmtunnel_plus"}


def test_seed_moves_the_radars_seed_unless_the_radar_has_its_own(tmp_path):
    p = write(tmp_path / "s.toml", SMALL)
    assert load(p, seed=9).radar_seed == 9 and load(p).radar_seed == 1
    q = write(tmp_path / "r.toml", SMALL | {"radar": {"placement": "entrance", "seed": 4}})
    assert load(q, seed=9).radar_seed == 4 and load(q, seed=9).seed == 9


def test_methods_leave_out_the_bounds_of_methods_not_run():
    d = with_overrides(SMALL, methods=["raw", "ghost_removal"])
    assert d["detector"]["methods"] == ["raw", "ghost_removal"]
    assert d["expect"] == {"f1_min": {"raw": 0.0}}          # f1_order named mmtunnel
    assert SMALL["detector"]["methods"] == ["raw", "ghost_removal", "mmtunnel"]  # unchanged
    d = with_overrides(SMALL, methods=["mmtunnel", "raw"])
    assert d["expect"]["f1_order"] == ["mmtunnel", "raw"]


@pytest.mark.parametrize("argv, says", [
    (["--methods", "raw,mmtunnl"], "unknown method 'mmtunnl' (did you mean 'mmtunnel'?)"),
    (["--seed", "-1"], "seed must be an integer in [0, 2^31)"),
    (["--duration", "0.01"], "at least one frame"),
    (["--duration", "0"], "--duration must be > 0"),
])
def test_bad_what_ifs_are_one_line_before_anything_is_written(tmp_path, argv, says):
    p = write(tmp_path / "s.toml", SMALL)
    with pytest.raises(SystemExit) as exc:
        cli.main(["run", str(p), "--out", str(tmp_path / "o"), "--quiet", *argv])
    assert exc.value.code == cli.EXIT_BAD_INPUT
    assert says in str(exc.value) and "\n" not in str(exc.value)
    assert not (tmp_path / "o").exists()


def test_compare_json(tmp_path, capsys):
    p = write(tmp_path / "s.toml", SMALL)
    assert cli.main(["compare", str(p), "--out", str(tmp_path / "c"), "--json",
                     "--methods", "ghost_removal,mmtunnel", "--duration", "2"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["frames"] == 20 and set(got["methods"]) == {"ghost_removal", "mmtunnel"}
    assert set(got["methods"]["mmtunnel"]) >= {"f1", "precision", "recall", "tp", "fp", "fn"}
    assert (tmp_path / "c" / "methods.txt").exists()


def test_suite_k_selects_by_shell_pattern_or_substring(tmp_path):
    for n in ("cars-a", "cars-b", "trucks-a"):
        write(tmp_path / f"{n}.toml", SMALL | {"name": n})
    files = scenario_files(tmp_path)
    assert [p.stem for p in select(files, "cars-*")] == ["cars-a", "cars-b"]
    assert [p.stem for p in select(files, "-a")] == ["cars-a", "trucks-a"]
    assert [p.stem for p in select(files, None)] == ["cars-a", "cars-b", "trucks-a"]
    with pytest.raises(ScenarioError, match=r"-k 'bus\*' matches none of the 3"):
        select(files, "bus*")


def test_suite_runs_the_selection_with_the_what_ifs(tmp_path, capsys):
    plain = {k: v for k, v in SMALL.items() if k != "expect"}
    for n in ("cars-a", "trucks-a"):
        write(tmp_path / f"{n}.toml", plain | {"name": n})
    code = cli.main(["suite", str(tmp_path), "-k", "trucks", "--duration", "2", "--seed", "3",
                     "--methods", "raw,mmtunnel", "--out", str(tmp_path / "runs"), "--quiet"])
    assert code == 0 and "1 passed, 0 failed" in capsys.readouterr().out
    s = json.loads((tmp_path / "runs" / "trucks-a" / "summary.json").read_text())
    assert s["frames"] == 20 and s["seed"] == 3 and set(s["methods"]) == {"raw", "mmtunnel"}
    assert not (tmp_path / "runs" / "cars-a").exists()
    with pytest.raises(SystemExit, match=r"-k 'bus' matches none"):
        cli.main(["suite", str(tmp_path), "-k", "bus", "--quiet"])


def test_every_argument_of_every_command_has_help():
    parser = cli.build_parser()
    commands = next(a for a in parser._actions if a.dest == "command").choices
    missing = {name: [a.dest for a in sub._actions if a.dest != "help" and not a.help]
               for name, sub in commands.items()}
    assert {k: v for k, v in missing.items() if v} == {}
    assert len(commands) >= 13


def test_each_sweep_run_keeps_its_resolved_scenario_that_re_runs_the_same(tmp_path):
    import math

    write(tmp_path / "base.toml", {k: v for k, v in SMALL.items() if k != "expect"})
    write(tmp_path / "sw.toml", {"name": "sw", "base": "base.toml",
                                 "axis": [{"key": "seed", "values": [1, 2]},
                                          {"key": "detector.plus.split", "values": [False]}]})
    assert cli.main(["sweep", str(tmp_path / "sw.toml"), "--out", str(tmp_path / "o"),
                     "--workers", "1", "--quiet"]) == 0
    runs = sorted((tmp_path / "o" / "runs").iterdir())
    assert len(runs) == 2
    for d in runs:
        scn = load(d / "scenario.toml")
        assert scn.plus.split is False and scn.seed in (1, 2)
        result = json.loads((d / "result.json").read_text())
        out = tmp_path / f"re-{d.name}"
        assert cli.main(["run", str(d / "scenario.toml"), "--out", str(out), "--quiet"]) == 0
        again = json.loads((out / "summary.json").read_text())["methods"]
        for m, v in result["methods"].items():
            a, b = v["f1"], again[m]["f1"]
            assert (a is None and b is None) or math.isclose(a, b, abs_tol=1e-12), m


def test_the_readme_example_scenario_runs_as_written(tmp_path):
    """The README's "Writing a scenario" TOML block, as printed, loads and runs."""
    from pathlib import Path

    text = (Path(__file__).parent.parent / "README.md").read_text()
    block = text.split("### Writing a scenario", 1)[1].split("```toml\n", 1)[1]
    block = block.split("```", 1)[0]
    (tmp_path / "example.toml").write_text(block)
    scn = load(tmp_path / "example.toml")
    assert scn.plus.split and scn.methods == ("raw", "ghost_removal", "mmtunnel")
    out = tmp_path / "o"
    assert cli.main(["run", str(tmp_path / "example.toml"), "--out", str(out), "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["frames"] == 400 and s["truth_vehicle_frames_in_region"] > 0


def test_a_run_too_short_to_see_a_vehicle_says_so(tmp_path, capsys):
    p = write(tmp_path / "s.toml", {k: v for k, v in SMALL.items() if k != "expect"}
              | {"traffic": {"flow": [{"vclass": "car", "per_hour": 600.0}]}})
    assert cli.main(["run", str(p), "--out", str(tmp_path / "o"), "--duration", "1"]) == 0
    err = capsys.readouterr().err
    assert "warning: no vehicle reached the sensing region (50-350 m from the radar) in 1 s" in err
    assert "duration too short" in err
    # --quiet drops the progress, not the warning (a CI log is where it matters)
    assert cli.main(["run", str(p), "--out", str(tmp_path / "o2"), "--duration", "1",
                     "--quiet"]) == 0
    assert "no vehicle reached the sensing region" in capsys.readouterr().err
    assert cli.main(["run", str(p), "--out", str(tmp_path / "o3"), "--duration", "30",
                     "--quiet"]) == 0
    assert "warning" not in capsys.readouterr().err      # vehicles seen: nothing to say


def test_suite_workers_runs_scenarios_in_their_own_processes(tmp_path, capsys):
    """suite --workers 2: the records come back in file order whatever order they finish
    in, a scenario whose process dies (SIGKILL, as an out-of-memory kill) is its own
    error, and the other scenarios pass; each line says how many are done and the ETA."""
    folder = tmp_path / "suite"
    folder.mkdir()
    bounds = {"f1_min": {"raw": 0.0, "mmtunnel": 0.0}}
    good = SMALL | {"name": "a-good", "expect": bounds}
    killed = SMALL | {"name": "b-killed", "expect": {},
                      "detector": {"methods": ["raw"], "plugins": ["plugins:KillSelf"]}}
    also = SMALL | {"name": "c-good", "seed": 4, "expect": bounds}
    for d in (good, killed, also):
        write(folder / f"{d['name']}.toml", d)
    junit = tmp_path / "j.xml"
    code = cli.main(["suite", str(folder), "--workers", "2", "--junit", str(junit)])
    out = capsys.readouterr().out
    assert code == cli.EXIT_CHECKS_FAILED
    assert "FAILED b-killed" in out and "worker died: SIGKILL" in out
    assert "ok     a-good" in out and "ok     c-good" in out and "2 passed, 1 failed" in out
    assert "[3/3]" in out and "ETA" in out
    import xml.etree.ElementTree as ET

    names = [c.get("name") for c in ET.parse(junit).getroot()]
    assert names == ["a-good", "b-killed", "c-good"]
    # the same figures as one at a time, in this process
    from twin.suite import run_suite

    one = run_suite(folder, pattern="*-good", log=lambda *_: None)
    two = run_suite(folder, pattern="*-good", log=lambda *_: None, workers=2)
    def figures(recs):        # every figure but the speed, which is the machine's
        return [{m: {k: v for k, v in f.items() if k != "frames_per_s"}
                 for m, f in r["summary"]["methods"].items()} for r in recs]

    assert figures(one) == figures(two) and len(one) == 2


@pytest.mark.parametrize("bad", ["0", "-1", "65"])
def test_suite_workers_must_be_in_range(tmp_path, capsys, bad):
    folder = tmp_path / "suite"
    folder.mkdir()
    write(folder / "a.toml", SMALL)
    with pytest.raises(SystemExit) as exc:
        cli.main(["suite", str(folder), "--workers", bad])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--workers must be an integer in 1..64" in err
