"""Nothing written outside the output folder (issue 11 item 4) and run --out (items 9, 11).

A name from a file (a scenario's ``name``, a tunnel's ``name``) becomes a folder:
compare's default runs/NAME, suite's OUT/NAME, the network cache entry. The
path-escape table runs each hostile name through the real command and compares a
snapshot of the whole temporary tree before and after: every new file must lie in
the one folder the name was given, directly under the intended root.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import pytest

from helpers import assert_lands_atomically, digests
from sumo_networks import TunnelSpec, build_network, preset
from sumo_networks.paths import PathEscapeError, confined, safe_slug
from twin import cli
from twin.rundir import TABLES

#: a safe folder name, independently of the code: the allowed characters, no leading
#: dot or dash, at most 64 + 1 + 12 characters, not a device name Windows reserves
SAFE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9._-]*$")
SLUG_LIMIT = 77
RESERVED = {"con", "prn", "aux", "nul"} | {f"{d}{i}" for d in ("com", "lpt") for i in range(10)}

#: hostile names; "{abs}" is replaced by an absolute path inside the test's tmp folder
NAMES = ["../../x", "../../../../x", "{abs}", "a/b", "..", ".", "", "con", "tünnel/ü",
         "x" * 300, "-rf", ".hidden"]


def _names(tmp_path):
    return [n.replace("{abs}", str(tmp_path / "abs")) for n in NAMES]


def _tree(root: Path) -> set[Path]:
    return {p for p in root.rglob("*") if p.is_file()}


def _is_safe(name: str, limit: int = SLUG_LIMIT) -> bool:
    return (bool(SAFE.match(name)) and len(name) <= limit
            and name.split(".")[0].lower() not in RESERVED)


# -- safe_slug and confined ---------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES + ["/tmp/abs", "CON.txt", "nul", "a.", "a b", "ü"])
def test_safe_slug_is_a_safe_folder_name_with_a_hash_when_changed(name):
    slug = safe_slug(name)
    assert _is_safe(slug), slug
    assert slug == safe_slug(name)
    digest = hashlib.sha256(name.encode()).hexdigest()[:12]
    assert slug.endswith("-" + digest)


@pytest.mark.parametrize("name", ["occlusion-straight-entrance", "straight", "custom", "a.b",
                                  "x" * 64, "run_1", "1.28.0"])
def test_safe_names_are_kept_as_they_are(name):
    assert safe_slug(name) == name


def test_safe_slug_never_maps_two_names_to_one_folder():
    names = NAMES + ["a-b", "a b", "a\\b", "a:b", "x" * 301, "x" * 64 + "y", "CON", "con."]
    slugs = [safe_slug(n) for n in names]
    assert len(set(slugs)) == len(names)


def test_safe_slug_takes_a_non_string():
    assert safe_slug(123) == "123"


@pytest.mark.parametrize("parts", [("..",), ("../x",), ("a", "..", ".."), ("/etc",), (".",),
                                   ("link", "y")])
def test_confined_refuses_a_path_outside_its_root(tmp_path, parts):
    root = tmp_path / "root"
    root.mkdir()
    (root / "link").symlink_to(tmp_path)          # a symlink out of the root
    with pytest.raises(PathEscapeError, match="outside"):
        confined(root, *parts)


def test_confined_returns_the_resolved_path_inside(tmp_path):
    assert confined(tmp_path / "r", "a", "b") == (tmp_path / "r" / "a" / "b").resolve()
    assert confined(tmp_path / "r", "a/../c") == (tmp_path / "r" / "c").resolve()


# -- the path-escape table through the real commands ---------------------------------------


def _scenario_toml(name: str) -> str:
    # json.dumps writes a valid TOML basic string (\" \\ \uXXXX escapes)
    return (f"name = {json.dumps(name)}\nseed = 1\nduration_s = 1.0\n"
            "[tunnel]\npreset = 'straight'\n[radar]\nplacement = 'entrance'\n"
            "[detector]\nmethods = ['raw']\n"
            "[[traffic.vehicle]]\nvclass = 'car'\nlane = 0\nspeed_mps = 15.0\n"
            "depart_station_m = 60.0\n")


def _assert_confined(new: set[Path], root: Path, limit: int = SLUG_LIMIT) -> Path:
    """Every new file lies in one folder directly under ``root`` (resolved), with a safe
    name of at most ``limit`` characters; that folder is returned."""
    root = root.resolve()
    assert new, "nothing was written"
    homes = set()
    for f in new:
        rel = f.resolve().relative_to(root) if f.resolve().is_relative_to(root) else None
        assert rel is not None and len(rel.parts) >= 2, f"{f} is not in a folder under {root}"
        homes.add(rel.parts[0])
    assert len(homes) == 1, homes
    home = homes.pop()
    assert _is_safe(home, limit), home
    return root / home


@pytest.mark.parametrize("i", range(len(NAMES)), ids=[repr(n)[:24] for n in NAMES])
def test_compare_writes_only_under_runs(tmp_path, monkeypatch, capsys, i):
    name = _names(tmp_path)[i]
    work = tmp_path / "p1" / "p2" / "p3" / "work"
    work.mkdir(parents=True)
    scn = tmp_path / "s.toml"
    scn.write_text(_scenario_toml(name), encoding="utf-8")
    monkeypatch.chdir(work)
    before = _tree(tmp_path)
    outside_before = sorted(p.name for p in tmp_path.parent.iterdir())
    try:
        cli.main(["compare", str(scn), "--quiet"])
    except SystemExit as exc:         # a name refused at load time is fine: one line,
        assert "\n" not in str(exc)   # nothing written
        assert _tree(tmp_path) == before
        return
    home = _assert_confined(_tree(tmp_path) - before, work / "runs")
    assert {"summary.json", "methods.txt", "methods.png"} <= {p.name for p in home.iterdir()}
    assert sorted(p.name for p in tmp_path.parent.iterdir()) == outside_before
    assert not Path(str(tmp_path / "abs")).exists()


def test_suite_out_writes_only_under_out(tmp_path, capsys):
    """Every hostile name in one suite: each run directory lands in its own safe
    folder directly under --out, nothing anywhere else."""
    folder = tmp_path / "suite"
    folder.mkdir()
    for k, name in enumerate(_names(tmp_path)):
        (folder / f"s{k:02d}.toml").write_text(_scenario_toml(name), encoding="utf-8")
    out = tmp_path / "p1" / "p2" / "out"
    before = _tree(tmp_path)
    try:
        cli.main(["suite", str(folder), "--out", str(out), "--quiet"])
    except SystemExit as exc:
        assert "\n" not in str(exc)
        assert _tree(tmp_path) == before
        return
    new = _tree(tmp_path) - before
    homes = {_assert_confined({f}, out) for f in new}
    assert len(homes) == len(NAMES)                   # one folder per scenario
    assert all((h / "summary.json").exists() for h in homes)


def test_suite_refuses_two_scenarios_with_one_name_before_running(tmp_path, capsys):
    folder = tmp_path / "suite"
    folder.mkdir()
    for k in range(2):
        (folder / f"s{k}.toml").write_text(_scenario_toml("same"), encoding="utf-8")
    out = tmp_path / "out"
    with pytest.raises(SystemExit, match=r"s0\.toml and .*s1\.toml are both named 'same'"):
        cli.main(["suite", str(folder), "--out", str(out), "--quiet"])
    assert not out.exists()


@pytest.mark.parametrize("i", [i for i, n in enumerate(NAMES) if n],
                         ids=[repr(n)[:24] for n in NAMES if n])
def test_network_cache_entry_stays_in_the_cache(tmp_path, monkeypatch, i):
    name = _names(tmp_path)[i]
    cache = tmp_path / "p1" / "p2" / "cache"
    monkeypatch.setenv("TUNNEL_TWIN_CACHE", str(cache))
    spec = TunnelSpec.from_dict(preset("straight").to_dict() | {"name": name})
    before = _tree(tmp_path)
    net = build_network(spec)
    # the cache key: the slug, then -<16 hex>-v<format>-sumo<version> (~31 characters)
    home = _assert_confined(_tree(tmp_path) - before, cache / "networks", SLUG_LIMIT + 40)
    assert net.net_file.resolve() == home / "tunnel.net.xml"
    assert build_network(spec).net_file == net.net_file          # and it is reused


def test_a_preset_network_keeps_its_cache_folder_name(tmp_path, monkeypatch):
    monkeypatch.setenv("TUNNEL_TWIN_CACHE", str(tmp_path))
    net = build_network(preset("straight"))
    assert net.directory.name.startswith("straight-")
    assert net.directory.parent == (tmp_path / "networks").resolve()


# -- run --out: a file, a folder holding a run or other files, --force ---------------------


@pytest.fixture
def no_network(monkeypatch):
    """Fails the test if a network is built (the checks must come before any work)."""
    import twin.run

    def build(*a, **k):
        raise AssertionError("a network was built")

    monkeypatch.setattr(twin.run, "build_network", build)


@pytest.fixture
def scenario(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(_scenario_toml("s"))
    return p


def _run(scenario, out, *extra, seed=None):
    """tunnel-twin run; with ``seed``, a variant of the scenario (that seed, 1.5 s)."""
    if seed is not None:
        text = scenario.read_text().replace("seed = 1", f"seed = {seed}")
        scenario = scenario.with_name(f"s{seed}.toml")
        scenario.write_text(text.replace("duration_s = 1.0", "duration_s = 1.5"))
    return cli.main(["run", str(scenario), "--out", str(out), "--quiet", *extra])


@pytest.mark.parametrize("case, match", [
    ("file", r"^tunnel-twin run: --out .*f is a file, not a folder$"),
    ("below a file", r"^tunnel-twin run: --out .*f/sub is below .*f, which is a file, not a folder$"),
    ("other files", r"^tunnel-twin run: --out .*d holds files that are not a run's \(notes.txt\)"),
    ("other files, --force", r"^tunnel-twin run: --out .*d holds files that are not a run's"),
])
def test_run_out_that_cannot_take_a_run_is_one_line_before_any_work(
        tmp_path, scenario, no_network, case, match):
    (tmp_path / "f").write_text("keep me")
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "notes.txt").write_text("keep me")
    out = {"file": "f", "below a file": "f/sub"}.get(case, "d")
    before = _tree(tmp_path)
    with pytest.raises(SystemExit, match=match):
        _run(scenario, tmp_path / out, *(["--force"] if "force" in case else []))
    assert _tree(tmp_path) == before
    assert (tmp_path / "f").read_text() == "keep me" == (tmp_path / "d" / "notes.txt").read_text()


def test_run_into_a_folder_holding_a_run_needs_force(tmp_path, scenario, monkeypatch, capsys):
    out = tmp_path / "o"
    assert _run(scenario, out) == 0
    before = digests(out)
    import twin.run

    monkeypatch.setattr(twin.run, "build_network",
                        lambda *a, **k: pytest.fail("a network was built"))
    with pytest.raises(SystemExit, match=r"^tunnel-twin run: --out .*o already holds a run; "
                                         r"add --force to replace it"):
        _run(scenario, out, seed=2)
    assert digests(out) == before


def test_run_force_replaces_the_run_and_its_plots(tmp_path, scenario, capsys):
    out = tmp_path / "o"
    _run(scenario, out)
    (out / "methods.png").write_bytes(b"old plot")
    (out / ".writing-stale").mkdir()                   # a killed run's leftover: ignored
    assert _run(scenario, out, "--force", seed=2) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] == 2
    assert not (out / "methods.png").exists()
    assert {p.name for p in out.iterdir() if p.is_file()} == \
        {"summary.json", *(f"{n}.parquet" for n in TABLES)}


def test_run_into_an_empty_folder_or_one_with_a_staging_leftover(tmp_path, scenario, capsys):
    for k, extra in enumerate([[], [".writing-x"]]):
        out = tmp_path / f"o{k}"
        out.mkdir()
        for e in extra:
            (out / e).mkdir()
        assert _run(scenario, out) == 0
        assert (out / "summary.json").exists()


def test_run_force_lands_atomically(tmp_path, scenario, monkeypatch, capsys):
    """--force over a finished run, killed before each rename of its landing: the
    folder holds the old run, no summary.json, or the new run - never a mix."""
    from twin.run import load_run

    monkeypatch.setenv(cli.DEBUG_ENV, "1")      # the injected kill propagates as itself
    assert_lands_atomically(monkeypatch, tmp_path, lambda d: _run(scenario, d),
                            lambda d: _run(scenario, d, "--force", seed=2),
                            ["summary.json", "sumo", *(f"{n}.parquet" for n in TABLES)],
                            load_run)


def test_compare_reruns_into_its_folder_and_says_so(tmp_path, scenario, capsys):
    """compare (make demo) re-runs into its folder: the earlier run and its plots are
    replaced, and a line says so; a folder of other files is still refused."""
    out = tmp_path / "c"
    assert cli.main(["compare", str(scenario), "--out", str(out), "--quiet"]) == 0
    (out / "bird_eye.png").write_bytes(b"old plot")
    assert "replaced" not in capsys.readouterr().out
    assert cli.main(["compare", str(scenario), "--out", str(out), "--quiet"]) == 0
    assert f"replaced the earlier run in {out}" in capsys.readouterr().out
    assert not (out / "bird_eye.png").exists()
    (out / "notes.txt").write_text("keep me")
    with pytest.raises(SystemExit, match=r"^tunnel-twin compare: --out .*c holds files that "
                                         r"are not a run's \(notes.txt\)"):
        cli.main(["compare", str(scenario), "--out", str(out), "--quiet"])
