"""The run-directory contract (twin.rundir): the in-region rule, stations on the
detector's tunnel, the table builders from FrameRecords, the writer's schema check."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy.integrate import quad

from detector import FrameResult, TRACK_DTYPE
from sumo_networks import preset
from twin.bridge import detector_tunnel
from twin.rundir import (SCHEMAS, BlockWriter, FrameRecord, Region, Road, corrections_table,
                         detections_table, in_region, load_run)


def test_in_region_known_values():
    # radar at s = 400 looking back (-1) in a 500 m tunnel, sensing 50-350 m
    s = np.array([460.0, 350.0, 349.9, 50.0, 49.9, -10.0])
    ds, inr = in_region(s, 400.0, -1.0, (50.0, 350.0), 500.0)
    np.testing.assert_array_equal(ds, [-60.0, 50.0, 400.0 - 349.9, 350.0, 400.0 - 49.9, 410.0])
    assert inr.tolist() == [False, True, True, True, False, False]
    # radar at s = 20 looking ahead in a 200 m tunnel: 230 m away is in range, past the portal
    ds, inr = in_region(np.array([199.9, 200.0, 200.1, 250.0]), 20.0, 1.0, (50.0, 350.0), 200.0)
    assert inr.tolist() == [True, True, False, False]


def test_detector_road_stations_are_arc_length_as_the_run_has_them():
    spec = preset("curved")
    a = spec.centerline
    dtun, truth = Road.of_detector(detector_tunnel(spec)), Road.of_spec(spec)
    assert dtun.length_m == pytest.approx(spec.length_m, abs=1e-9)
    slope = lambda x: a[1] + 2 * a[2] * x + 3 * a[3] * x * x
    for x0, n in ((30.0, 2.0), (200.0, -3.5), (450.0, 1.0)):
        # a point n m left of the centerline at x0, and its station by quadrature
        f, d = a[0] + a[1] * x0 + a[2] * x0**2 + a[3] * x0**3, slope(x0)
        px, py = x0 - n * d / math.hypot(1, d), f + n / math.hypot(1, d)
        s_ref = quad(lambda u: math.sqrt(1 + slope(u) ** 2), 0.0, x0, epsabs=1e-12)[0]
        for road in (dtun, truth):
            assert float(road.station(np.array([px]), np.array([py]))[0]) == pytest.approx(
                s_ref, abs=1e-6)
    # past the exit portal: straight on along the last heading
    h = math.atan(slope(spec.x_end))
    y_end = a[0] + a[1] * spec.x_end + a[2] * spec.x_end**2 + a[3] * spec.x_end**3
    px, py = spec.x_end + 30 * math.cos(h), y_end + 30 * math.sin(h)
    assert float(dtun.station(np.array([px]), np.array([py]))[0]) == pytest.approx(
        spec.length_m + 30, abs=1e-6)


def tracks(*xs):
    tr = np.zeros(len(xs), TRACK_DTYPE)
    tr["track_id"], tr["x"], tr["vx"] = np.arange(1, len(xs) + 1), xs, 10.0
    return tr


def result(n, ghosts=(), tr=()):
    g = np.zeros(n, bool)
    g[list(ghosts)] = True
    return FrameResult(g, np.arange(2 * n, dtype=float).reshape(n, 2), tracks(*tr))


def test_the_builders_turn_records_into_the_contract_tables():
    # a straight 100 m tunnel, radar at its entrance looking in, sensing 10-150 m
    road = Road((0.0, 0.0, 0.0, 0.0), 100.0, 100.0)
    region = Region.facing(road, 0.0, 0.0, 0.0, (10.0, 150.0))
    assert (region.s_radar, region.direction) == (0.0, 1.0)
    recs = [FrameRecord(frame=0, t=0.1, first_point=0,
                        results={"a": result(2, [0], [20.0]), "b": result(2)}),
            FrameRecord(frame=1, t=0.2, first_point=2,
                        results={"a": result(3, [1, 2], [60.0, 120.0, 5.0]),
                                 "b": result(3, [], [30.0])})]
    before = recs[1].results["a"].tracks.copy()
    c = corrections_table(recs)
    assert list(c.columns) == SCHEMAS["corrections"].names
    assert c["method"].tolist() == ["a"] * 5 + ["b"] * 5
    assert c["frame"].tolist() == [0, 0, 1, 1, 1] * 2
    assert c["point"].tolist() == [0, 1, 2, 3, 4] * 2
    assert c["is_ghost"].tolist() == [True, False, False, True, True] + [False] * 5
    assert c["cy"].tolist() == [1.0, 3.0, 1.0, 3.0, 5.0] * 2
    d = detections_table(recs, region)
    assert list(d.columns) == SCHEMAS["detections"].names
    assert d[["method", "frame", "x"]].values.tolist() == [
        ["a", 0, 20.0], ["a", 1, 60.0], ["a", 1, 120.0], ["a", 1, 5.0], ["b", 1, 30.0]]
    assert d["t"].tolist() == [0.1, 0.2, 0.2, 0.2, 0.2]
    np.testing.assert_allclose(d["s"], [20.0, 60.0, 120.0, 5.0, 30.0], rtol=0, atol=1e-9)
    # 120 m is within 150 m but past the 100 m portal; 5 m is nearer than 10 m
    assert d["in_region"].tolist() == [True, True, False, False, True]
    np.testing.assert_array_equal(recs[1].results["a"].tracks, before)   # inputs unchanged
    # no tracks at all: an empty table with the contract's columns and dtypes
    empty = detections_table([FrameRecord(0, 0.1, 0, {"a": result(1)})], region)
    assert len(empty) == 0 and list(empty.columns) == SCHEMAS["detections"].names
    assert empty["in_region"].dtype == bool and empty["frame"].dtype == np.int64


def test_the_writer_holds_blocks_to_the_contract(tmp_path):
    w = BlockWriter(tmp_path)
    bad = pd.DataFrame({"method": ["a"], "frame": [0], "point": [0], "is_ghost": [False],
                        "cy": [0.0], "cx": [0.0]})
    with pytest.raises(ValueError, match=r"corrections: columns .* are not the run directory's"):
        w.write("corrections", bad)
    w.write("corrections", bad[["method", "frame", "point", "is_ghost", "cx", "cy"]])
    w.close()
    assert pd.read_parquet(tmp_path / "corrections.parquet")["cx"].tolist() == [0.0]


def test_load_run_refuses_an_incomplete_folder(tmp_path):
    with pytest.raises(ValueError, match=r"not a complete run directory \(no summary.json\)"):
        load_run(tmp_path)
    (tmp_path / "summary.json").write_text("{}")
    with pytest.raises(ValueError, match=r"no truth.parquet, points.parquet, corrections.parquet, "
                                         r"detections.parquet"):
        load_run(tmp_path)


def test_the_data_contract_page_lists_every_column_and_summary_key():
    """docs/data-contract.md is what users read: every column of every table (in
    order) and every summary.json key must be on it."""
    import re
    from pathlib import Path

    from twin.rundir import SCHEMAS, SUMMARY_KEYS

    text = (Path(__file__).resolve().parents[1] / "docs" / "data-contract.md").read_text()
    for name, schema in SCHEMAS.items():
        section = text.split(f"### {name}.parquet", 1)[1].split("###", 1)[0]
        listed = re.findall(r"^\| (\w+) \|", section, flags=re.M)
        assert listed[1:] == schema.names, name          # listed[0] is the header
    summary = text.split("### summary.json", 1)[1]
    for key in SUMMARY_KEYS:
        assert f"`{key}`" in summary, key
