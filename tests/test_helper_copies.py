"""The detector's copies of the shared helpers agree with the originals, and the twin
plots headless.

The detector imports nothing from the other packages, so it keeps its own copy of
sumo_networks.spec's "did you mean" hint and dataclass-from-TOML-table reader
(detector/params.py). These tests run both on one table of inputs: the same
messages, the same objects, the same errors.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

import detector.params as dp
import sumo_networks.spec as sp
from detector import Algorithm, DetectorRadar, DetectorTunnel
from radar_model import RadarPose, RadarSpec
from sumo_networks import Flow, ScriptedVehicle, TunnelSpec

ALGO_FIELDS = [f for f in Algorithm.__dataclass_fields__]
SPEC_FIELDS = [f for f in RadarSpec.__dataclass_fields__]

#: (name, allowed, cutoff): typos near one name, near two, nowhere near, empty lists,
#: case, the three cutoffs and their edges
HINT_CASES = [
    ("radius", ["radius_m", "center_height_m"], sp.HINT_CUTOFF),
    ("d_clus", ALGO_FIELDS, sp.HINT_CUTOFF),
    ("idael", SPEC_FIELDS, sp.HINT_CUTOFF),
    ("zzzz", ALGO_FIELDS, sp.HINT_CUTOFF),
    ("", ["a", "b"], sp.HINT_CUTOFF),
    ("x", [], sp.HINT_CUTOFF),
    ("mmtunel", ["raw", "ghost_removal", "mmtunnel"], sp.NAME_HINT_CUTOFF),
    ("MMTUNNEL", ["raw", "mmtunnel"], sp.NAME_HINT_CUTOFF),
    ("centr", ["mean", "direct"], sp.HINT_CUTOFF),
    ("yw", ["x", "y", "yaw"], sp.TABLE_KEY_HINT_CUTOFF),
    ("lane_wdth", ["lane_width_m", "lanes"], 0.0),
    ("lane_wdth", ["lane_width_m", "lanes"], 1.0),
    ("curve", ["curve_model", "least_distance"], 0.6),
    ("ab", ["ax"], sp.HINT_CUTOFF),                     # ratio exactly 0.5
    ("lanes_m", ["lanes", "lane_width_m"], sp.HINT_CUTOFF),
]


@pytest.mark.parametrize("name, allowed, cutoff", HINT_CASES)
def test_the_two_did_you_mean_helpers_give_the_same_hint(name, allowed, cutoff):
    assert dp.nearest_name(name, allowed, cutoff) == sp.nearest_name(name, allowed, cutoff)
    assert dp.nearest_name(name, tuple(allowed)) == sp.nearest_name(name, tuple(allowed))


def test_did_you_mean_known_values():
    # difflib ratio 2 M / T: "radius" vs "radius_m" = 12/14 = 0.86 -> hinted
    assert sp.nearest_name("radius", ["radius_m", "lanes"]) == " (did you mean 'radius_m'?)"
    # "yw" vs "yaw": 4/5 = 0.8; vs "y": 2/3 = 0.67; the best one is named
    assert sp.nearest_name("yw", ["x", "y", "yaw"]) == " (did you mean 'yaw'?)"
    # "ab" vs "ax": 2/4 = 0.5: hinted at cutoff 0.5, not at 0.6
    assert sp.nearest_name("ab", ["ax"], 0.5) == " (did you mean 'ax'?)"
    assert sp.nearest_name("ab", ["ax"], 0.6) == ""
    assert sp.nearest_name("zzzz", ["radius_m"]) == ""
    # the cutoffs themselves are the same numbers in both copies
    assert (dp.HINT_CUTOFF, dp.NAME_HINT_CUTOFF) == (sp.HINT_CUTOFF, sp.NAME_HINT_CUTOFF)


#: (cls, table, required): good tables (lists for tuples), unknown keys with and
#: without a near name, a missing required key, bad values the class rejects
TABLE_CASES = [
    (Algorithm, {}, ()),
    (Algorithm, {"d_clu": 3.0, "weights": [1, 0.5, 2], "sensing_m": [40, 300]}, ()),
    (Algorithm, {"d_clus": 3.0}, ()),
    (Algorithm, {"centre": "centr"}, ()),
    (Algorithm, {"weights": [1, 2]}, ()),
    (DetectorTunnel, {"radius_m": 5.6, "centerline": [0, 0.01, 0, 0], "x_range": [0, 400]}, ()),
    (DetectorTunnel, {"radius_m": -1.0}, ()),
    (DetectorTunnel, {"radus_m": 5.0, "qqqq": 1}, ()),
    (DetectorRadar, {"x": 1.0, "yaw": 0.1}, ()),
    (DetectorRadar, {"x": math.nan}, ()),
    (RadarSpec, {"ideal": True, "orders": [1, 3]}, ()),
    (RadarSpec, {"idael": True}, ()),
    (RadarSpec, {"orders": [4]}, ()),
    (RadarPose, {"x": 0.0, "y": 0.0, "z": 5.1, "yaw": 0.0}, ()),
    (RadarPose, {"x": 0.0}, ()),
    (TunnelSpec, {"length_m": 300.0, "centerline": [0, 0, 1e-4, 0]}, ("length_m",)),
    (TunnelSpec, {"radius_m": 5.0}, ("length_m",)),
    (TunnelSpec, {"length_m": 300.0, "radius": 5.0}, ("length_m",)),
    (ScriptedVehicle, {"vclass": "car", "lane": 1, "speed_mps": 10.0}, ()),
    (ScriptedVehicle, {"vclas": "car"}, ()),
    (Flow, {"vclass": "car", "per_hour": 300.0, "profile": [[0.0, 1.0], [10.0, 2.0]]}, ()),
]


def _outcome(fn, cls, table, required):
    try:
        return "ok", fn(cls, table, "t", required=required)
    except Exception as exc:  # the comparison is of the error itself
        return type(exc), str(exc)


@pytest.mark.parametrize("cls, table, required", TABLE_CASES,
                         ids=[f"{c.__name__}-{i}" for i, (c, _, _) in enumerate(TABLE_CASES)])
def test_the_two_table_readers_give_the_same_objects_and_errors(cls, table, required):
    before = {k: (list(v) if isinstance(v, list) else v) for k, v in table.items()}
    shared = _outcome(sp.from_table, cls, table, required)
    copy = _outcome(dp.from_table, cls, table, required)
    assert shared == copy
    if shared[0] == "ok":
        assert type(shared[1]) is cls and type(copy[1]) is cls
    assert table == before                    # the caller's table is not changed


def test_table_reader_known_outcomes():
    a = sp.from_table(Algorithm, {"weights": [1, 0.5, 2]}, "detector.algorithm")
    assert a == Algorithm(weights=(1.0, 0.5, 2.0))
    with pytest.raises(ValueError, match=r"^\[detector\.algorithm\] unknown key 'd_clus' "
                                         r"\(did you mean 'd_clu'\?\); allowed: range_res_m, "):
        sp.from_table(Algorithm, {"d_clus": 3.0}, "detector.algorithm")
    with pytest.raises(ValueError, match=r"^\[tunnel\] missing required key 'length_m'$"):
        sp.from_table(TunnelSpec, {"radius_m": 5.0}, "tunnel", required=("length_m",))
    # the public from_dict methods are these readers
    assert TunnelSpec.from_dict({"length_m": 300.0, "centerline": [0, 0, 1e-4, 0]}) == \
        TunnelSpec(length_m=300.0, centerline=(0.0, 0.0, 1e-4, 0.0))
    assert RadarSpec.from_dict({"orders": [1]}) == RadarSpec(orders=(1,))


def test_check_keys_copies_agree():
    for table, allowed in (({"a": 1, "bb": 2}, ("a", "b")), ({"yw": 1}, ("x", "yaw")),
                           ({}, ()), ({"q": 1}, ())):
        out = []
        for mod in (sp, dp):
            try:
                mod.check_keys(table, allowed, "w")
                out.append(None)
            except ValueError as exc:
                out.append(str(exc))
        assert out[0] == out[1]
    with pytest.raises(ValueError, match=r"^\[w\] unknown key 'bb' \(did you mean 'b'\?\); "
                                         r"allowed: a, b$"):
        sp.check_keys({"a": 1, "bb": 2}, ("a", "b"), "w")


def test_detector_imports_nothing_from_the_other_packages():
    src = "\n".join(p.read_text() for p in Path(dp.__file__).parent.glob("*.py"))
    for pkg in ("sumo_networks", "radar_model", "twin"):
        assert f"import {pkg}" not in src and f"from {pkg}" not in src, pkg


# -- headless plotting ------------------------------------------------------------------


def _headless_env():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY",
                                                           "MPLBACKEND")}
    return env


def test_plot_modules_leave_the_backend_alone():
    code = ("import sys, twin.plots, twin.report, twin.coverage; "
            "print('matplotlib.pyplot' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], env=_headless_env(), capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == "False"


def test_tunnel_twin_plot_writes_pngs_without_a_display(tmp_path):
    from twin.run import run
    from twin.scenario import from_dict

    scn = from_dict({"name": "headless", "seed": 3, "duration_s": 4.0,
                     "tunnel": {"preset": "straight"}, "radar": {"placement": "entrance"},
                     "traffic": {"vehicle": [{"vclass": "car", "lane": 0, "speed_mps": 15.0,
                                              "depart_station_m": 60.0}]},
                     "detector": {"methods": ["raw", "mmtunnel"]}})
    run(scn, tmp_path)
    exe = Path(sys.executable).with_name("tunnel-twin")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "twin.cli"]
    done = subprocess.run([*cmd, "plot", str(tmp_path), "--no-gif"], env=_headless_env(),
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    for name in ("bird_eye.png", "methods.png", "f1_range.png", "f1_count.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, name
