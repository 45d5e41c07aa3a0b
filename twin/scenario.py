"""Scenarios as TOML files, validated before anything runs.

    name = "occlusion-straight-entrance"
    seed = 1
    duration_s = 40.0

    [tunnel]                  # preset = "straight" and/or any TunnelSpec field
    preset = "straight"

    [radar]                   # placement = entrance | exit | wall, or x, y, z, yaw
    placement = "entrance"
    height_m = 5.1
    ideal = false
    # any RadarSpec field as an override, e.g. snr_ref_db = 38.0
    [radar.calibration]       # the radar's own calibration error: x, y (m), yaw (rad)
    yaw = 0.0

    [[traffic.vehicle]]       # scripted: vclass, depart_s, lane, speed_mps,
    vclass = "car"            #   leader (index), gap_m, depart_pos_m
    speed_mps = 13.9
    [[traffic.flow]]          # Poisson: vclass, per_hour, begin_s, end_s, profile
    vclass = "car"
    per_hour = 300
    [[traffic.event]]         # kind = speed_limit | lane_closure | stop_and_go | incident
    kind = "speed_limit"
    edge = "departure"
    speed_mps = 5.0

    [detector]
    methods = ["raw", "ghost_removal", "mmtunnel"]
    plugins = ["my_package.my_module:MyDetector"]
    [detector.algorithm]      # overrides of detector.Algorithm
    d_max_m = 4.0
    [detector.calibration]    # the detector's belief minus the truth
    radius_m = 0.1

    [expect]                  # bounds the suite checks
    f1_min.mmtunnel = 0.9
    f1_order = ["mmtunnel", "ghost_removal", "raw"]

Unknown keys are an error naming the key and the nearest valid one.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import detector
from detector import Algorithm
from radar_model import RadarPose, RadarSpec, placement_pose
from radar_model.spec import PLACEMENTS
from sumo_networks import (Demand, Flow, Incident, LaneClosure, ScriptedVehicle, SpeedLimit,
                           StopAndGo, TunnelSpec, preset)

TOP_KEYS = ("name", "seed", "duration_s", "description", "tunnel", "radar", "traffic",
            "detector", "expect")
RADAR_KEYS = ("placement", "height_m", "ideal", "x", "y", "z", "yaw", "wall_offset_m", "seed",
              "calibration")
CALIBRATION_KEYS = ("x", "y", "yaw")
TRAFFIC_KEYS = ("vehicle", "flow", "event")
DETECTOR_KEYS = ("methods", "plugins", "algorithm", "calibration")
EVENT_KINDS = {"speed_limit": SpeedLimit, "lane_closure": LaneClosure,
               "stop_and_go": StopAndGo, "incident": Incident}
METRICS = ("f1", "precision", "recall", "occluded_recall", "occluded_recall_reachable",
           "ghost_in_box", "mota", "idf1")
EXPECT_KEYS = tuple(f"{m}_{b}" for m in METRICS for b in ("min", "max")) + ("f1_order",)


class ScenarioError(ValueError):
    """A scenario file that cannot run: names the file, the key and what is allowed."""


def _unknown(keys, allowed, where: str, source: str) -> None:
    for k in keys:
        if k not in allowed:
            close = difflib.get_close_matches(k, list(allowed), n=1, cutoff=0.4)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ScenarioError(f"{source}: [{where}] unknown key {k!r}{hint}; allowed: "
                                f"{', '.join(allowed)}")


@dataclass(frozen=True)
class Scenario:
    """A fully resolved scenario: everything a run needs, validated."""

    name: str
    seed: int
    duration_s: float
    tunnel: TunnelSpec
    radar_spec: RadarSpec
    radar_pose: RadarPose
    published_pose: RadarPose
    placement: str
    demand: Demand
    methods: tuple[str, ...]
    plugins: tuple[str, ...] = ()
    algorithm: Algorithm = field(default_factory=Algorithm)
    calibration: dict = field(default_factory=dict)
    expect: dict = field(default_factory=dict)
    radar_seed: int = 0
    source: str = "<dict>"

    @property
    def frames(self) -> int:
        return int(round(self.duration_s * self.radar_spec.frame_rate_hz))


def read_toml(path: str | Path, what: str = "scenario", error=None) -> dict:
    """A TOML file as a dict; ``error`` (ScenarioError by default) naming the file
    when it is missing or not TOML."""
    error = error or ScenarioError
    path = Path(path)
    if not path.exists():
        raise error(f"{what} file not found: {path}")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None


def load(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    return from_dict(read_toml(path), source=str(path))


def from_dict(data: dict[str, Any], source: str = "<dict>") -> Scenario:
    """Validate a scenario table; ScenarioError naming the key on any problem."""
    _unknown(data, TOP_KEYS, "top level", source)
    try:
        return _build(data, source)
    except ScenarioError:
        raise
    except (ValueError, TypeError) as exc:
        raise ScenarioError(f"{source}: {exc}") from None


def _build(data: dict, source: str) -> Scenario:
    name = data.get("name") or Path(source).stem
    seed = data.get("seed", 0)
    if not (isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed < 2**31):
        raise ScenarioError(f"{source}: seed must be an integer in [0, 2^31), got {seed!r}")
    duration = data.get("duration_s")
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and 0 < duration <= 7200):
        raise ScenarioError(f"{source}: duration_s must be a number in (0, 7200] s, got "
                            f"{duration!r}")
    # tunnel
    ttab = dict(data.get("tunnel", {}))
    pname = ttab.pop("preset", None)
    if pname is not None:
        base = preset(pname).to_dict()
        tunnel = TunnelSpec.from_dict(base | ttab, where="tunnel")
    else:
        tunnel = TunnelSpec.from_dict(ttab, where="tunnel")
    # radar
    rtab = dict(data.get("radar", {}))
    spec_fields = [f.name for f in dataclasses.fields(RadarSpec)]
    _unknown(rtab, RADAR_KEYS + tuple(spec_fields), "radar", source)
    spec_kw = {k: rtab[k] for k in spec_fields if k in rtab}
    radar_spec = RadarSpec(**spec_kw)
    explicit = [k for k in ("x", "y", "z", "yaw") if k in rtab]
    placement = rtab.get("placement", "entrance" if not explicit else "explicit")
    if explicit:
        if len(explicit) != 4:
            raise ScenarioError(f"{source}: [radar] an explicit pose needs all of x, y, z, yaw "
                                f"(got {explicit})")
        pose = RadarPose(*(float(rtab[k]) for k in ("x", "y", "z", "yaw")))
    else:
        if placement not in PLACEMENTS:
            close = difflib.get_close_matches(str(placement), PLACEMENTS, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ScenarioError(f"{source}: [radar] placement {placement!r}{hint}; allowed: "
                                f"{', '.join(PLACEMENTS)} or an explicit x, y, z, yaw")
        pose = placement_pose(tunnel, placement, float(rtab.get("height_m", 5.1)),
                              rtab.get("wall_offset_m"))
    # the radar's own calibration error: it publishes its points through a pose off
    # the true one by these amounts (m, m, rad); the detector believes that pose too
    rcal = dict(rtab.get("calibration", {}))
    _unknown(rcal, CALIBRATION_KEYS, "radar.calibration", source)
    published = RadarPose(pose.x + float(rcal.get("x", 0.0)), pose.y + float(rcal.get("y", 0.0)),
                          pose.z, pose.yaw + float(rcal.get("yaw", 0.0)))
    # traffic
    traffic = data.get("traffic", {})
    _unknown(traffic, TRAFFIC_KEYS, "traffic", source)
    vehicles = tuple(_entry(ScriptedVehicle, v, f"traffic.vehicle[{i}]", source)
                     for i, v in enumerate(traffic.get("vehicle", [])))
    flows = []
    for i, f in enumerate(traffic.get("flow", [])):
        f = dict(f)
        if "profile" in f:
            f["profile"] = tuple(tuple(p) for p in f["profile"])
        flows.append(_entry(Flow, f, f"traffic.flow[{i}]", source))
    events = []
    for i, e in enumerate(traffic.get("event", [])):
        e = dict(e)
        kind = e.pop("kind", None)
        if kind not in EVENT_KINDS:
            raise ScenarioError(f"{source}: traffic.event[{i}].kind must be one of "
                                f"{', '.join(EVENT_KINDS)}, got {kind!r}")
        events.append(_entry(EVENT_KINDS[kind], e, f"traffic.event[{i}]", source))
    demand = Demand(vehicles, tuple(flows), tuple(events))
    demand.validate(tunnel)
    if not vehicles and not flows and not any(isinstance(e, Incident) for e in events):
        raise ScenarioError(f"{source}: [traffic] has no vehicle, flow or incident")
    # detector
    dtab = data.get("detector", {})
    _unknown(dtab, DETECTOR_KEYS, "detector", source)
    methods = tuple(dtab.get("methods", detector.METHODS))
    for m in methods:
        if m not in detector.METHODS:
            close = difflib.get_close_matches(m, detector.METHODS, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ScenarioError(f"{source}: [detector] unknown method {m!r}{hint}; allowed: "
                                f"{', '.join(detector.METHODS)}")
    plugins = tuple(dtab.get("plugins", ()))
    for p in plugins:
        load_plugin(p, source)
    algorithm = Algorithm.from_dict(dtab.get("algorithm", {}), where="detector.algorithm")
    calibration = dict(dtab.get("calibration", {}))
    allowed_cal = ("radius_m", "center_height_m", "x", "y", "z", "yaw")
    _unknown(calibration, allowed_cal, "detector.calibration", source)
    # expect
    expect = dict(data.get("expect", {}))
    _unknown(expect, EXPECT_KEYS, "expect", source)
    names = set(methods) | {plugin_name(p) for p in plugins}
    for k, v in expect.items():
        if k == "f1_order":
            bad = [m for m in v if m not in names]
        else:
            if not isinstance(v, dict):
                raise ScenarioError(f"{source}: [expect] {k} must be a table of method = "
                                    f"bound, e.g. {k}.mmtunnel = 0.9")
            bad = [m for m in v if m not in names]
        if bad:
            raise ScenarioError(f"{source}: [expect] {k} names method(s) {bad} not run by "
                                f"this scenario (methods: {sorted(names)})")
    return Scenario(name=name, seed=seed, duration_s=float(duration), tunnel=tunnel,
                    radar_spec=radar_spec, radar_pose=pose, published_pose=published,
                    placement=placement, demand=demand,
                    methods=methods, plugins=plugins, algorithm=algorithm,
                    calibration=calibration, expect=expect,
                    radar_seed=int(rtab.get("seed", seed)), source=source)


def _entry(cls, table: dict, where: str, source: str):
    names = [f.name for f in dataclasses.fields(cls)]
    _unknown(table, names, where, source)
    try:
        return cls(**table)
    except TypeError as exc:
        raise ScenarioError(f"{source}: [{where}] {exc}") from None


def plugin_name(spec: str) -> str:
    return spec.rsplit(":", 1)[-1]


def load_plugin(spec: str, source: str = "<scenario>"):
    """Import ``module:Class``; ScenarioError if it cannot be loaded or lacks process()."""
    import importlib

    if ":" not in spec:
        raise ScenarioError(f"{source}: [detector] plugin {spec!r} must be 'module:Class'")
    mod, cls = spec.split(":", 1)
    try:
        obj = getattr(importlib.import_module(mod), cls)
    except (ImportError, AttributeError) as exc:
        raise ScenarioError(f"{source}: [detector] plugin {spec!r} cannot be loaded: {exc}") from None
    if not callable(getattr(obj, "process", None)):
        raise ScenarioError(f"{source}: [detector] plugin {spec!r} has no process(points, t) method")
    return obj
