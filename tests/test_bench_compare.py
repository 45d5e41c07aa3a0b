"""benchmarks/compare.py (issue 17): rows matched across commits, the best round, the
ratio's direction."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "compare.py"
spec = importlib.util.spec_from_file_location("bench_compare", PATH)
compare = importlib.util.module_from_spec(spec)
spec.loader.exec_module(compare)


def test_rows_match_across_commits():
    old = {"benchmark": "radar_frame", "preset": "straight", "vehicles": 12, "frames": 400,
           "frames_per_s": 100.0}
    new = {"benchmark": "radar_frame", "preset": "straight", "vehicles": 12, "frames": 200,
           "measurement": "points", "templates": "per_face", "frames_per_s": 150.0}
    # a row from before the measurement option is a points row; templates do not count
    assert compare.key(old) == compare.key(new)
    assert compare.key(new) != compare.key(dict(new, measurement="array"))
    assert compare.key(new) != compare.key(dict(new, vehicles=40))
    # other benchmarks get no default measurement
    det = {"benchmark": "detector", "method": "mmtunnel", "frames_per_s": 1.0}
    assert '"measurement"' not in compare.key(det)


def test_best_round_and_ratio():
    a = {"benchmark": "detector", "method": "raw", "frames_per_s": 100.0}
    b = dict(a, frames_per_s=120.0)
    m = {"benchmark": "radar_by_vehicles", "vehicles": 5, "ms_per_frame": 3.0}
    n = dict(m, ms_per_frame=2.5)
    best = compare.best([[a, m], [b, n]])
    assert best[compare.key(a)]["frames_per_s"] == 120.0      # larger is faster
    assert best[compare.key(m)]["ms_per_frame"] == 2.5        # smaller is faster
    assert compare.ratio(b, a) == pytest.approx(1.2)
    assert compare.ratio(n, m) == pytest.approx(3.0 / 2.5)    # > 1: the tree is faster
    assert compare.ratio({"x": 1}, a) is None


def test_a_bad_option_is_one_line():
    with pytest.raises(SystemExit, match="--only 'nope' is not a benchmark"):
        compare.main(["--only", "nope"])
    with pytest.raises(SystemExit, match="--rounds must be >= 1"):
        compare.main(["--rounds", "0", "--only", "detector"])
    with pytest.raises(SystemExit, match="is not a commit of this repository"):
        compare.resolve("not-a-commit-anywhere")
