"""Every bad scenario is one ScenarioError before any network is built: one line,
naming the file, the full key and what is allowed (issue 11 items 3, 7, 8, 9, 10, 11).

One table of (case, change to a small valid scenario, expected part of the message),
a table of unreadable files, and a property test over generated scenarios.
"""

from __future__ import annotations

import hashlib
import math
import re

import pytest
from hypothesis import HealthCheck, given, settings

from strategies import BASE, DELETE, patched, scenarios, valid_scenarios
from twin.scenario import Scenario, ScenarioError, from_dict, load, read_toml

POSE = {"radar.placement": DELETE, "radar.height_m": DELETE}
INCIDENT = {"kind": "incident", "lane": 1, "s_m": 202.0, "begin_s": 1.0, "duration_s": 5.0}

#: (case, change, part of the message). A change maps a dotted path of BASE
#: (tests/strategies.py) to its new value (DELETE removes the key).
CASES = [
    # -- item 10 / 8: wrong types name the key, not a conversion -------------------------
    ("height-word", {"radar.height_m": "high"}, "[radar] height_m must be a number, got 'high'"),
    ("height-string", {"radar.height_m": "5.5"}, "[radar] height_m must be a number, got '5.5'"),
    ("height-bool", {"radar.height_m": True}, "[radar] height_m must be a number, got True"),
    ("height-nan", {"radar.height_m": math.nan}, "[radar] height_m must be a finite number"),
    ("speed-bool", {"traffic.vehicle[0].speed_mps": True},
     "[traffic.vehicle[0]] speed_mps must be a number, got True"),
    ("radar-seed-float", {"radar.seed": 2.7}, "[radar] seed must be an integer in [0, 2^31)"),
    ("radar-seed-negative", {"radar.seed": -1}, "[radar] seed must be an integer in [0, 2^31)"),
    ("radar-seed-bool", {"radar.seed": True}, "[radar] seed must be an integer in [0, 2^31)"),
    ("seed-float", {"seed": 2.0}, "seed must be an integer in [0, 2^31)"),
    ("name-int", {"name": 123}, "name must be a non-empty string, got 123"),
    ("name-empty", {"name": ""}, "name must be a non-empty string, got ''"),
    ("description-int", {"description": 5}, "description must be a string, got 5"),
    ("duration-bool", {"duration_s": True}, "duration_s must be a number in (0, 7200]"),
    ("snr-nan", {"radar.snr_ref_db": math.nan}, "[radar] snr_ref_db must be a finite number"),
    ("ideal-string", {"radar.ideal": "yes"}, "[radar] ideal must be true or false, got 'yes'"),
    ("max-points-float", {"radar.max_points": 2.7}, "[radar] max_points must be an integer"),
    ("max-points-whole-float", {"radar.max_points": 512.0},
     "[radar] max_points must be an integer, got 512.0"),
    ("orders-string", {"radar.orders": "12"}, "[radar] orders must be a list of integers"),
    ("orders-bool", {"radar.orders": [True]}, "[radar] orders must be a list of integers"),
    ("lanes-bool", {"tunnel.lanes": True}, "[tunnel] lanes must be an integer, got True"),
    ("radius-string", {"tunnel.radius_m": "5"}, "[tunnel] radius_m must be a number"),
    ("tunnel-speed-inf", {"tunnel.speed_limit_mps": math.inf},
     "[tunnel] speed_limit_mps must be a finite number, got inf"),
    ("material-int", {"tunnel.wall_material": 3}, "[tunnel] wall_material must be a string"),
    ("centerline-word", {"tunnel.centerline": [0, "a", 0, 0]},
     "[tunnel] centerline must be a list of 4 finite numbers"),
    ("lane-float", {"traffic.vehicle[0].lane": 1.0},
     "[traffic.vehicle[0]] lane must be an integer, got 1.0"),
    ("vclass-int", {"traffic.vehicle[0].vclass": 5},
     "[traffic.vehicle[0]] vclass must be a string"),
    ("depart-string", {"traffic.vehicle[0].depart_s": "0"},
     "[traffic.vehicle[0]] depart_s must be a number"),
    ("per-hour-string", {"traffic.flow[0].per_hour": "300"},
     "[traffic.flow[0]] per_hour must be a number"),
    ("profile-nan-factor", {"traffic.flow[0].profile": [[0.0, math.nan]]},
     "[traffic.flow[0]] profile must be a list of pairs of finite numbers"),
    ("profile-nan-time", {"traffic.flow[0].profile": [[math.nan, 1.0]]},
     "[traffic.flow[0]] profile must be a list of pairs of finite numbers"),
    ("profile-inf-factor", {"traffic.flow[0].profile": [[0.0, 1.0], [5.0, math.inf]]},
     "[traffic.flow[0]] profile must be a list of pairs of finite numbers"),
    ("profile-word", {"traffic.flow[0].profile": "x"},
     "[traffic.flow[0]] profile must be a list of pairs"),
    ("flow-end-nan", {"traffic.flow[0].end_s": math.nan},
     "[traffic.flow[0]] end_s must be a number"),
    ("weights-nan", {"detector.algorithm.weights": [math.nan, 0.5, 4.0]},
     "[detector.algorithm] weights must be a list of 3 finite numbers"),
    ("d-clu-string", {"detector.algorithm.d_clu": "4"},
     "[detector.algorithm] d_clu must be a number"),
    ("predictions-int", {"detector.algorithm.use_predictions": 1},
     "[detector.algorithm] use_predictions must be true or false"),
    ("confirm-hits-float", {"detector.algorithm.confirm_hits": 2.5},
     "[detector.algorithm] confirm_hits must be an integer"),
    ("methods-string", {"detector.methods": "raw"}, "[detector] methods must be a list of strings"),
    ("methods-int", {"detector.methods": [1]}, "[detector] methods must be a list of strings"),
    ("plugins-string", {"detector.plugins": "plugins:GhostRemovalPlugin"},
     "[detector] plugins must be a list of strings"),
    ("expect-string", {"expect.f1_min.mmtunnel": "high"},
     "[expect] f1_min.mmtunnel must be a finite number"),
    ("expect-nan", {"expect.f1_min.mmtunnel": math.nan},
     "[expect] f1_min.mmtunnel must be a finite number"),
    ("expect-bool", {"expect.f1_min.mmtunnel": True},
     "[expect] f1_min.mmtunnel must be a finite number"),
    ("f1-order-string", {"expect.f1_order": "raw"}, "[expect] f1_order must be a list of strings"),
    ("radar-table-number", {"radar": 5}, "[radar] must be a table, got 5"),
    ("vehicles-table", {"traffic.vehicle": {"vclass": "car"}},
     "[traffic] vehicle must be a list of tables"),
    ("vehicle-number", {"traffic.vehicle": [5]}, "[traffic.vehicle[0]] must be a table"),
    ("wall-offset-string", {"radar.placement": "wall", "radar.wall_offset_m": "x"},
     "[radar] wall_offset_m must be a number"),
    ("radar-calibration-inf", {"radar.calibration.yaw": math.inf},
     "[radar.calibration] yaw must be a finite number, got inf"),
    ("radar-calibration-string", {"radar.calibration.x": "1"},
     "[radar.calibration] x must be a finite number"),
    # -- item 7: what fired at run time fires at load time -------------------------------
    ("pose-above-roof", POSE | {"radar.x": 10.0, "radar.y": 0.0, "radar.z": 20.0,
                                "radar.yaw": 0.0}, "[radar] x, y, z"),
    ("pose-beyond-roads", POSE | {"radar.x": 5000.0, "radar.y": 0.0, "radar.z": 5.0,
                                  "radar.yaw": 0.0}, "[radar] x, y, z"),
    ("pose-facing-away", POSE | {"radar.x": 0.0, "radar.y": 0.0, "radar.z": 5.0,
                                 "radar.yaw": 1.6}, "[radar] yaw"),
    ("pose-word", POSE | {"radar.x": "a", "radar.y": 0.0, "radar.z": 5.0, "radar.yaw": 0.0},
     "[radar] x must be a number"),
    ("calibration-string", {"detector.calibration.radius_m": "a"},
     "[detector.calibration] radius_m must be a finite number"),
    ("calibration-nan", {"detector.calibration.radius_m": math.nan},
     "[detector.calibration] radius_m must be a finite number"),
    ("calibration-inf", {"detector.calibration.x": math.inf},
     "[detector.calibration] x must be a finite number"),
    ("calibration-negative-radius", {"detector.calibration.radius_m": -6.0},
     "[detector.calibration] radius_m"),
    ("calibration-height-above-radius", {"detector.calibration.center_height_m": 10.0},
     "[detector.calibration] center_height_m"),
    ("incident-duration-inf", {"traffic.event[1].duration_s": math.inf},
     "[traffic.event[1]] duration_s must be a finite number, got inf"),
    ("depart-huge", {"traffic.vehicle[0].depart_s": 1e300},
     "traffic.vehicle[0]: depart_s must be <= 86400 s"),
    ("depart-after-the-end", {"traffic.vehicle[0].depart_s": 100.0},
     "traffic.vehicle[0]: depart_s must be in [0, duration_s = 2.0), got 100.0"),
    ("incident-after-the-end", {"traffic.event[1].begin_s": 2.0},
     "traffic.event[1] (Incident): begin_s must be in [0, duration_s = 2.0)"),
    ("zero-frames", {"duration_s": 0.04}, "duration_s = 0.04 s at frame_rate_hz = 10.0 Hz"),
    # SUMO ends the run with a fatal error if a departSpeed is above the lane's limit
    ("depart-speed-above-limit", {"traffic.vehicle[0].speed_mps": 25.0},
     "traffic.vehicle[0]: speed_mps = 25.0 is above the speed limit of its departure edge "
     "'tunnel'"),
    ("depart-speed-under-event", {"traffic.event[0].edge": "tunnel", "traffic.event[0].begin_s":
                                  0.0, "traffic.event[0].speed_mps": 10.0},
     "speed_mps = 15.0 is above the speed limit of its departure edge 'tunnel' at its depart "
     "(10 m/s"),
    ("speed-limit-inf", {"traffic.event[0].speed_mps": math.inf},
     "[traffic.event[0]] speed_mps must be a finite number, got inf"),
    ("speed-limit-huge", {"traffic.event[0].speed_mps": 1000.0},
     "traffic.event[0] (SpeedLimit): speed_mps must be in (0, 50]"),
    ("incident-lane-string", {"traffic.event[1].lane": "0"},
     "[traffic.event[1]] lane must be an integer"),
    # -- item 3: bounds on what drives memory and time -----------------------------------
    ("range-res-tiny", {"detector.algorithm.range_res_m": 1e-6},
     "[detector.algorithm] Algorithm.range_res_m must be in [0.0375, 10]"),
    ("n-sectors-huge", {"detector.algorithm.n_sectors": 10**7},
     "[detector.algorithm] Algorithm.n_sectors must be an integer in [1, 1024]"),
    ("l-max-tiny", {"detector.algorithm.l_max_m": 1e-6},
     "[detector.algorithm] Algorithm.l_max_m must be in [10, 1000]"),
    ("path-angle-tiny", {"detector.algorithm.path_angle_deg": 1e-9},
     "[detector.algorithm] Algorithm.path_angle_deg must be in [0.05, 45)"),
    ("path-angle-derived-tiny", {"detector.algorithm.range_res_m": 0.04,
                                 "detector.algorithm.l_max_m": 1000.0},
     "[detector.algorithm] the path angle atan(range_res_m / l_max_m)"),
    ("model-cells-huge", {"detector.algorithm.n_sectors": 1024, "detector.algorithm.l_max_m": 10.0},
     "[detector] the detector's tunnel model would have 1024 sectors x up to 51 path segments"),
    ("frame-rate-huge", {"radar.frame_rate_hz": 1e5},
     "[radar] RadarSpec.frame_rate_hz must be in (0, 50]"),
    ("max-points-huge", {"radar.max_points": 10**9},
     "[radar] RadarSpec.max_points must be an integer in [1, 4096]"),
    ("clutter-huge", {"radar.clutter_per_frame": 1e9},
     "[radar] RadarSpec.clutter_per_frame must be in [0, 1000]"),
    ("tunnel-length-huge", {"tunnel.length_m": 1e6},
     "[tunnel] TunnelSpec.length_m must be a finite number > 0 and <= 10000 m"),
    ("tunnel-radius-huge", {"tunnel.radius_m": 1e4},
     "[tunnel] TunnelSpec.radius_m must be a finite number > 0 and <= 15 m"),
    ("facets-too-many", {"tunnel": {"preset": "straight", "length_m": 10000.0,
                                    "centerline": [0, 0, 2e-3, 0]}},
     "[tunnel] the radar's surface model of this tunnel has 106344 facets"),
    ("profile-peak-huge", {"traffic.flow[0].profile": [[0.0, 1.0], [5.0, 1e6]]},
     "traffic.flow[0]: per_hour * the profile's largest factor"),
    ("frames-huge", {"duration_s": 7200.0, "radar.frame_rate_hz": 50.0},
     "duration_s * frame_rate_hz = 360000 frames"),
    ("vehicles-too-many", {"traffic.vehicle": [{"vclass": "car"}] * 100_001},
     "[traffic] vehicle has 100001 entries; allowed: at most 100000"),
    ("flows-too-many", {"traffic.flow": [{"vclass": "car", "per_hour": 1.0}] * 101},
     "[traffic] flow has 101 entries; allowed: at most 100"),
    # -- item 11: overlapping incidents in one lane ---------------------------------------
    ("incidents-overlap", {"traffic.event": BASE["traffic"]["event"] + [INCIDENT]},
      "traffic.event[2] (Incident) overlaps traffic.event[1] (Incident) in lane 1"),
]


@pytest.fixture
def no_network(monkeypatch, tmp_path):
    """Fail the test if a network is built or SUMO starts; the cache must stay empty."""
    import sumo_networks
    import sumo_networks.network
    import twin.run
    from sumo_networks.simulation import Simulation

    def no(*_, **__):
        raise AssertionError("work started before the scenario was validated")
    for mod in (twin.run, sumo_networks, sumo_networks.network):
        monkeypatch.setattr(mod, "build_network", no)
    monkeypatch.setattr(Simulation, "start", no)
    cache = tmp_path / "cache"
    cache.mkdir()
    monkeypatch.setenv("TUNNEL_TWIN_CACHE", str(cache))
    yield
    assert list(cache.iterdir()) == []


def test_the_base_scenario_is_valid(no_network):
    scn = from_dict(BASE, source="base.toml")
    assert scn.frames == 20 and scn.radar_seed == 7 and len(scn.demand.events) == 2
    assert scn.demand.flows[0].profile == ((0.0, 1.0), (10.0, 2.0))


@pytest.mark.parametrize("change, expected", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_a_bad_scenario_is_one_line_naming_file_and_key(change, expected, no_network):
    with pytest.raises(ScenarioError) as err:
        from_dict(patched(change), source="bad.toml")
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("bad.toml: "), msg
    assert expected in msg, msg
    assert KEYS & _named(msg), msg


@pytest.mark.parametrize("change", [{"begin_s": 5.5}, {"s_m": 190.0}, {"lane": 0}],
                         ids=["after-the-first-leaves", "a-car-length-and-gap-behind",
                              "another-lane"])
def test_incidents_apart_in_time_space_or_lane_load(change, no_network):
    # the first incident: lane 1, front at 200 m, 0.5-5.5 s; a car is 4.5 m + 2.5 m gap
    scn = from_dict(patched({"traffic.event": BASE["traffic"]["event"] + [INCIDENT | change],
                             "duration_s": 6.0}))
    assert len(scn.demand.events) == 3


@pytest.mark.parametrize("name", ["straight", "curved", "public"])
@pytest.mark.parametrize("algo", [{}, {"l_max_m": 10.0}, {"path_angle_deg": 0.3},
                                  {"range_res_m": 0.5}, {"range_res_m": 0.3, "l_max_m": 300.0}])
def test_the_segment_bound_is_at_least_what_the_model_cuts(name, algo):
    from detector import Algorithm
    from detector.model import build_model
    from radar_model import placement_pose
    from sumo_networks import preset
    from twin.bridge import detector_params

    spec = preset(name)
    params = detector_params(spec, placement_pose(spec, "entrance"), Algorithm(**algo))
    model = build_model(params.tunnel, params.algorithm)
    assert model.n_segments <= params.segments_bound() <= model.n_segments + 5


def test_the_case_ids_are_unique():
    assert len({c[0] for c in CASES}) == len(CASES) >= 60


# -- item 9: files that are not TOML text ------------------------------------------------


@pytest.mark.parametrize("case, make, expected", [
    ("binary", lambda p: p.write_bytes(bytes(range(256))), "is not UTF-8 text"),
    ("latin-1", lambda p: p.write_bytes("name = 'caf\xe9'\n".encode("latin-1")),
     "is not UTF-8 text"),
    ("nul", lambda p: p.write_bytes(b"name = 'x'\x00\n"), "not valid TOML"),
    ("folder", lambda p: p.mkdir(), "is a folder, not a scenario file"),
    ("missing", lambda p: None, "scenario file not found"),
])
def test_an_unreadable_scenario_file_is_one_line(case, make, expected, tmp_path, no_network):
    path = tmp_path / "s.toml"
    make(path)
    with pytest.raises(ScenarioError) as err:
        load(path)
    msg = str(err.value)
    assert "\n" not in msg and str(path) in msg and expected in msg, msg


def test_read_toml_raises_the_callers_error_for_a_sweep_file(tmp_path):
    class SweepLike(ValueError):
        pass

    with pytest.raises(SweepLike, match=r"is a folder, not a sweep file$"):
        read_toml(tmp_path, "sweep", SweepLike)
    bad = tmp_path / "b.toml"
    bad.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(SweepLike, match=r"b\.toml: is not UTF-8 text"):
        read_toml(bad, "sweep", SweepLike)


# -- a valid scenario is what it was ----------------------------------------------------


def test_a_valid_scenario_loads_to_the_same_objects():
    """Strict reading changes nothing for valid input: the objects equal those built
    directly (digest of their repr, known from main before the change)."""
    base = BASE | {"radar": BASE["radar"] | {"measurement": "points"}}
    scn = from_dict(base, source="base.toml")
    text = repr((scn.tunnel, scn.radar_spec, scn.radar_pose, scn.published_pose, scn.demand,
                 scn.algorithm, scn.calibration, scn.expect, scn.methods, scn.radar_seed))
    # issue 14 added RadarSpec.wall_reflection (default "physical"): cut from the repr,
    # the digest is the one before
    assert ", wall_reflection='physical'" in text
    text = text.replace(", wall_reflection='physical'", "")
    # and Demand.lane_change_duration_s (default 5 s, the published average)
    assert ", lane_change_duration_s=5.0" in text
    text = text.replace(", lane_change_duration_s=5.0", "")
    # and RadarSpec.vehicle_templates (default "per_face")
    assert ", vehicle_templates='per_face'" in text
    text = text.replace(", vehicle_templates='per_face'", "")
    # and TunnelSpec.fixtures (default none)
    assert ", fixtures=()" in text
    text = text.replace(", fixtures=()", "")
    assert hashlib.sha256(text.encode()).hexdigest() == BASE_DIGEST
    # without the key: the default, array mode (issue 13), and nothing else differs
    arr = from_dict(BASE, source="base.toml")
    assert arr.radar_spec == scn.radar_spec.with_measurement("array")
    assert (arr.tunnel, arr.demand, arr.algorithm, arr.expect) == (
        scn.tunnel, scn.demand, scn.algorithm, scn.expect)


#: issue 13 appended RadarSpec's measurement-array fields (measurement ... polarization);
#: with them cut from the repr the digest is the one before, a97404f5...67759e6567c62.
#: With measurement = "points" given: the points mode was the default before.
BASE_DIGEST = "2e819d4dabdb21e6bf082b4f96abbbcb5b39a0fa6c0ae4f2f3b4464e393e1ee1"


# -- property: never another exception ---------------------------------------------------


def _schema_keys() -> set[str]:
    """Every key a scenario may hold: its own tables' and every dataclass field."""
    import dataclasses

    import twin.scenario as ts
    from detector import Algorithm
    from radar_model import RadarSpec
    from sumo_networks import Flow, ScriptedVehicle, TunnelSpec

    keys = set(ts.TOP_KEYS + ts.RADAR_KEYS + ts.TRAFFIC_KEYS + ts.DETECTOR_KEYS
               + ts.EXPECT_KEYS + ts.DETECTOR_CALIBRATION_KEYS + ("preset", "kind"))
    for cls in (Algorithm, RadarSpec, TunnelSpec, ScriptedVehicle, Flow,
                *ts.EVENT_KINDS.values()):
        keys |= {f.name for f in dataclasses.fields(cls)}
    return keys


KEYS = _schema_keys()
#: where a message names a key: "[radar] height_m", "[traffic.vehicle[0]]", "seed must",
#: "unknown key 'x'", "radius_m = -6", "vehicle has 5 entries", "traffic.event[1]"
_NAMED = [re.compile(p) for p in (
    r"\[[\w.\[\]]+\] (\w+)", r"\[(?:\w+\.)*(\w+)(?:\[\d+\])?\]", r"(\w+) must ",
    r"unknown key '(\w+)'", r"(\w+) = ", r"(\w+) has \d+ entries", r"(\w+)\[\d+\]")]


def _named(msg: str) -> set[str]:
    return {k for p in _NAMED for k in p.findall(msg)}


def _outcome(data):
    try:
        return from_dict(data, source="gen.toml")
    except ScenarioError as exc:
        msg = str(exc)
        assert "\n" not in msg and msg.startswith("gen.toml: "), msg
        named = _named(msg[len("gen.toml: "):])
        assert KEYS & named or re.search(r"unknown key '[^']*'; allowed: ", msg), msg
        return exc


@settings(max_examples=500, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(scenarios())
def test_any_scenario_loads_or_is_one_line_error(data):
    out = _outcome(data)
    assert isinstance(out, (Scenario, ScenarioError))


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(valid_scenarios())
def test_the_valid_strategy_gives_valid_scenarios(data):
    assert isinstance(from_dict(data, source="gen.toml"), Scenario)
