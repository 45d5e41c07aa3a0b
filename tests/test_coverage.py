"""Coverage maps: the radar model decides which cells a car behind a truck is seen in."""

from __future__ import annotations



from twin.coverage import DIRECT, GHOST3, NONE, compare_poses, coverage_map, shares
from twin.scenario import load


def test_coverage_map_classes_and_shares(tmp_path):
    scn = load("scenarios/cars-straight-entrance.toml")
    m = coverage_map(scn, truck_gap_m=10.0, ds_step=25.0, n_step=1.0)
    assert set(m["cls"]) <= {NONE, GHOST3, DIRECT, 1}
    # right behind a truck on the radar's axis the car is never seen directly
    centre = m[(m["n"].abs() < 0.6) & (m["ds"] >= 100)]
    assert (centre["cls"] != DIRECT).all() and centre["occluded"].all()
    sh = shares(m)
    assert 0 <= sh["direct"] <= sh["direct+3"] <= sh["direct+3+2"] <= 1
    # with no truck gap the whole map... a huge gap puts the truck behind the radar:
    far = coverage_map(scn, truck_gap_m=400.0, ds_step=50.0, n_step=2.0)
    assert (far["cls"] == DIRECT).all() and not far["occluded"].any()
    t = compare_poses(scn, ["entrance", "wall"], tmp_path, truck_gap_m=10.0)
    assert list(t["pose"]) == ["entrance", "wall"]
    assert t.loc[1, "direct+3"] > t.loc[0, "direct+3"]       # the wall mount sees more
    assert (tmp_path / "coverage.png").stat().st_size > 10_000
