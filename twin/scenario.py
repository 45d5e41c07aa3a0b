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
    [detector.plus]           # overrides of detector.Plus (mmtunnel_plus only)
    split = true
    [detector.calibration]    # the detector's belief minus the truth
    radius_m = 0.1

    [expect]                  # bounds the suite checks
    f1_min.mmtunnel = 0.9
    f1_order = ["mmtunnel", "ghost_removal", "raw"]

Unknown keys are an error naming the key and the nearest valid one.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import detector
from detector import Algorithm, Plus
from radar_model import RadarPose, RadarSpec, placement_pose
from radar_model.vehicles import BUILTIN_SETS
from radar_model.constants import FACET_MAX_ERROR_M
from radar_model.spec import PLACEMENTS, pose_problem
from radar_model.surface import MAX_SEGMENT_M, sector_angle_for_error, segment_length_for_error
from sumo_networks import (Demand, Flow, Incident, LaneClosure, ScriptedVehicle, SpeedLimit,
                           StopAndGo, TunnelSpec, preset)
from sumo_networks.spec import (NAME_HINT_CUTOFF, TABLE_KEY_HINT_CUTOFF, check_keys,
                                from_table, nearest_name)

from .bridge import detector_params

TOP_KEYS = ("name", "seed", "duration_s", "description", "tunnel", "radar", "traffic",
            "detector", "expect")
RADAR_KEYS = ("placement", "height_m", "ideal", "x", "y", "z", "yaw", "wall_offset_m", "seed",
              "calibration")
CALIBRATION_KEYS = ("x", "y", "yaw")
TRAFFIC_KEYS = ("vehicle", "flow", "event", "lane_change_duration_s")
DETECTOR_KEYS = ("methods", "plugins", "algorithm", "plus", "calibration")
EVENT_KINDS = {"speed_limit": SpeedLimit, "lane_closure": LaneClosure,
               "stop_and_go": StopAndGo, "incident": Incident}
METRICS = ("f1", "precision", "recall", "occluded_recall", "occluded_recall_reachable",
           "ghost_in_box", "mota", "idf1")
EXPECT_KEYS = tuple(f"{m}_{b}" for m in METRICS for b in ("min", "max")) + ("f1_order",)
DETECTOR_CALIBRATION_KEYS = ("radius_m", "center_height_m", "x", "y", "z", "yaw")
#: Longest scenario, s (2 h: covers a day's peak; assumption, keeps a suite practical).
MAX_DURATION_S = 7200
#: Seeds are integers in [0, SEED_LIMIT) (SUMO's --seed is a 32-bit signed int).
SEED_LIMIT = 2**31
#: Mounting height of a placed radar when [radar] names none, m (mmTunnel Section 3.1).
DEFAULT_RADAR_HEIGHT_M = 5.1
#: Most frames in a run: 144000 = 2 h (MAX_DURATION_S) at 20 Hz, the fastest traffic
#: radar rate; each frame is one radar and detector step (README "Bounds").
MAX_FRAMES = 144_000
#: Most scripted vehicles: 100000 (one vType and route row each; SUMO inserts them all;
#: the issue's 100k-vehicle case is the largest asked for).
MAX_SCRIPTED_VEHICLES = 100_000
#: Most flows: 100 (one Poisson draw and thinning each, per class and profile).
MAX_FLOWS = 100
#: Most events: 1000 (each is a SUMO additional - a variable speed sign step, a
#: rerouter interval - or an incident vehicle; sumo_networks.demand.event_changes).
MAX_EVENTS = 1000
#: Most wall facets of the radar's surface model: 100000 (~45x the curved preset's
#: 2184); a long, curved tunnel needs many short segments (radar_model.surface).
#: Measured (12 vehicles): 103656 facets 0.013 s a frame and 183 MB, the curved preset
#: 0.011 s and 159 MB: the search culls far facets, so the bound keeps the facet
#: arrays (~0.25 KB a facet) and the build time small, with room to spare.
MAX_FACETS = 100_000


class ScenarioError(ValueError):
    """A scenario file that cannot run: names the file, the key and what is allowed."""


def _unknown(keys, allowed, where: str, source: str) -> None:
    try:
        check_keys(keys, allowed, where, TABLE_KEY_HINT_CUTOFF)
    except ValueError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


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
    plus: Plus = field(default_factory=Plus)
    calibration: dict = field(default_factory=dict)
    expect: dict = field(default_factory=dict)
    radar_seed: int = 0
    source: str = "<dict>"

    @property
    def frames(self) -> int:
        return int(round(self.duration_s * self.radar_spec.frame_rate_hz))


def read_toml(path: str | Path, what: str = "scenario", error=None) -> dict:
    """A TOML file as a dict; ``error`` (ScenarioError by default), one line naming the
    file, when it is missing, a folder, unreadable, not UTF-8 text or not TOML."""
    error = error or ScenarioError
    path = Path(path)
    if not path.exists():
        raise error(f"{what} file not found: {path}")
    if path.is_dir():
        raise error(f"{path}: is a folder, not a {what} file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise error(f"{path}: cannot be read: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: is not UTF-8 text (byte {exc.start}); a {what} file is "
                    f"TOML") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {_one_line(str(exc))}") from None


def _one_line(text: str) -> str:
    return " ".join(text.split("\n"))


def plugins_importable(*folders: str | Path) -> None:
    """Let plugins (``module:Class``) be imported from ``folders`` and the working
    directory: each is appended to sys.path (resolved, once), so a plugin module
    beside the scenario file, or where the command runs, is found - after the
    installed packages, so a file there never shadows one (a ``detector.py`` beside
    a scenario is not the detector package). Processes spawned afterwards (suite
    --workers, sweeps) inherit the path."""
    import sys

    for folder in (*folders, Path.cwd()):
        p = str(Path(folder).resolve())
        if p not in sys.path:
            sys.path.append(p)


def load(path: str | Path, duration_s: float | None = None, seed: int | None = None,
         methods=None) -> Scenario:
    """Read and validate a scenario file; ``duration_s``, ``seed`` and ``methods``
    (each None: the file's) replace its figures for this run (:func:`with_overrides`).
    Plugins are found in the file's folder and the working directory too
    (:func:`plugins_importable`)."""
    plugins_importable(Path(path).parent)
    data = with_overrides(read_toml(path), duration_s=duration_s, seed=seed, methods=methods)
    return from_dict(data, source=str(path))


def with_overrides(data: dict, duration_s: float | None = None, seed: int | None = None,
                   methods=None) -> dict:
    """A scenario table with its duration_s, seed or [detector] methods replaced (the
    CLI's --duration, --seed, --methods), validated as the file's own would be. The
    radar's seed follows ``seed`` unless [radar] seed is set. With ``methods``, the
    [expect] bounds of methods no longer run are left out (an f1_order naming one, whole);
    the plugins still run."""
    data = dict(data)
    if duration_s is not None:
        data["duration_s"] = duration_s
    if seed is not None:
        data["seed"] = seed
    if methods is not None:
        det = dict(data.get("detector", {})) if isinstance(data.get("detector"), dict) else {}
        det["methods"] = list(methods)
        data["detector"] = det
        names = set(methods) | {plugin_name(p) for p in det.get("plugins", ())
                                if isinstance(p, str)}
        expect = data.get("expect")
        if isinstance(expect, dict):
            kept = {}
            for k, v in expect.items():
                if k == "f1_order":
                    if isinstance(v, list) and set(v) <= names:
                        kept[k] = v
                elif isinstance(v, dict):
                    bounds = {m: b for m, b in v.items() if m in names}
                    if bounds:
                        kept[k] = bounds
                else:
                    kept[k] = v
            data["expect"] = kept
    return data


def from_dict(data: dict[str, Any], source: str = "<dict>") -> Scenario:
    """Validate a scenario table; ScenarioError naming the key on any problem."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: a scenario is a table, got {type(data).__name__}")
    _unknown(data, TOP_KEYS, "top level", source)
    try:
        return _build(data, source)
    except ScenarioError as exc:
        raise ScenarioError(_one_line(str(exc))) from None
    except (ValueError, TypeError) as exc:
        raise ScenarioError(f"{source}: {_one_line(str(exc))}") from None


# -- strict values of the scenario's own keys -----------------------------------------


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _number(value, key: str, source: str) -> float:
    """``value`` of scenario key ``key`` ("[radar] height_m"): a finite number, not a
    bool or a string."""
    if not _is_number(value):
        raise ScenarioError(f"{source}: {key} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ScenarioError(f"{source}: {key} must be a finite number, got {value!r}")
    return value


def _table(value, key: str, source: str) -> dict:
    if not isinstance(value, dict):
        raise ScenarioError(f"{source}: [{key}] must be a table, got {value!r:.60}")
    return value


def _tables(value, key: str, source: str, most: int) -> list:
    """[[key]]: a list of at most ``most`` tables."""
    table, name = key.rsplit(".", 1)
    if not isinstance(value, list):
        raise ScenarioError(f"{source}: [{table}] {name} must be a list of tables "
                            f"([[{key}]]), got {value!r:.60}")
    if len(value) > most:
        raise ScenarioError(f"{source}: [{table}] {name} has {len(value)} entries; allowed: at "
                            f"most {most} (README \"Bounds\")")
    for i, v in enumerate(value):
        _table(v, f"{key}[{i}]", source)
    return value


def _strings(value, key: str, source: str) -> tuple[str, ...]:
    if not (isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value)):
        raise ScenarioError(f"{source}: {key} must be a list of strings, got {value!r:.60}")
    return tuple(value)


def _radar_seed(seed, source: str):
    if seed is not None and not (isinstance(seed, int) and not isinstance(seed, bool)
                                 and 0 <= seed < SEED_LIMIT):
        raise ScenarioError(f"{source}: [radar] seed must be an integer in [0, 2^31), got "
                            f"{seed!r}")
    return seed


def _build(data: dict, source: str) -> Scenario:
    """The scenario of a table whose top-level keys are known: one parser per table,
    in the order the errors are reported."""
    name = data.get("name", Path(source).stem)
    if not (isinstance(name, str) and name):
        raise ScenarioError(f"{source}: name must be a non-empty string, got {name!r}")
    if not isinstance(data.get("description", ""), str):
        raise ScenarioError(f"{source}: description must be a string, got "
                            f"{data['description']!r}")
    seed = _seed(data.get("seed", 0), source)
    duration = _duration(data.get("duration_s"), source)
    tunnel = _tunnel(_table(data.get("tunnel", {}), "tunnel", source), source)
    radar = _radar(_table(data.get("radar", {}), "radar", source), tunnel, source)
    _frames(duration, radar.spec.frame_rate_hz, source)
    demand = _traffic(_table(data.get("traffic", {}), "traffic", source), tunnel, duration,
                      source)
    det = _detector(_table(data.get("detector", {}), "detector", source), source)
    _belief(tunnel, radar.published, det, source)
    expect = _expect(_table(data.get("expect", {}), "expect", source),
                     set(det.methods) | {plugin_name(p) for p in det.plugins}, source)
    return Scenario(name=name, seed=seed,
                    duration_s=float(duration), tunnel=tunnel, radar_spec=radar.spec,
                    radar_pose=radar.pose, published_pose=radar.published,
                    placement=radar.placement, demand=demand, methods=det.methods,
                    plugins=det.plugins, algorithm=det.algorithm, plus=det.plus,
                    calibration=det.calibration, expect=expect,
                    radar_seed=int(radar.seed if radar.seed is not None else seed),
                    source=source)


def _seed(seed, source: str) -> int:
    if not (isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed < SEED_LIMIT):
        raise ScenarioError(f"{source}: seed must be an integer in [0, 2^31), got {seed!r}")
    return seed


def _duration(duration, source: str):
    if not (_is_number(duration) and math.isfinite(duration)
            and 0 < duration <= MAX_DURATION_S):
        raise ScenarioError(f"{source}: duration_s must be a number in (0, {MAX_DURATION_S}] s, "
                            f"got {duration!r}")
    return duration


def _frames(duration, rate: float, source: str) -> None:
    """A run has at least one frame (Scenario.frames) and at most MAX_FRAMES."""
    n = int(round(duration * rate))
    if n < 1:
        raise ScenarioError(f"{source}: duration_s = {duration!r} s at frame_rate_hz = "
                            f"{rate!r} Hz gives {n} frames; allowed: duration_s >= "
                            f"{0.5 / rate:g} s (at least one frame)")
    if n > MAX_FRAMES:
        raise ScenarioError(f"{source}: duration_s * frame_rate_hz = {n} frames; allowed: at "
                            f"most {MAX_FRAMES} (README \"Bounds\")")


def _tunnel(table: dict, source: str) -> TunnelSpec:
    """[tunnel]: a preset and/or TunnelSpec fields (overriding the preset's)."""
    ttab = dict(table)
    pname = ttab.pop("preset", None)
    if pname is not None:
        if not isinstance(pname, str):
            raise ScenarioError(f"{source}: [tunnel] preset must be a string, got {pname!r:.60}")
        try:
            base = preset(pname)
        except ValueError as exc:
            raise ScenarioError(f"{source}: [tunnel] {exc}") from None
        return TunnelSpec.from_dict(base.to_dict() | ttab, where="tunnel")
    return TunnelSpec.from_dict(ttab, where="tunnel")


class _Radar(NamedTuple):
    spec: RadarSpec
    pose: RadarPose
    published: RadarPose
    placement: str
    seed: Any          # [radar] seed as written (None: the scenario's)


def _radar(table: dict, tunnel: TunnelSpec, source: str) -> _Radar:
    """[radar]: RadarSpec overrides, a placement or an explicit pose, calibration."""
    rtab = dict(table)
    spec_fields = [f.name for f in dataclasses.fields(RadarSpec)]
    _unknown(rtab, RADAR_KEYS + tuple(spec_fields), "radar", source)
    tpl = rtab.get("vehicle_templates")
    if isinstance(tpl, str) and tpl not in BUILTIN_SETS and not Path(tpl).is_absolute():
        # a folder of the user's templates, relative to the scenario file
        rtab["vehicle_templates"] = str((Path(source).parent / tpl).resolve())
    radar_spec = from_table(RadarSpec, {k: rtab[k] for k in spec_fields if k in rtab}, "radar")
    _facets(tunnel, source)
    seed = _radar_seed(rtab.get("seed"), source)
    for k in ("height_m", "wall_offset_m", "x", "y", "z", "yaw"):
        if k in rtab:
            _number(rtab[k], f"[radar] {k}", source)
    explicit = [k for k in ("x", "y", "z", "yaw") if k in rtab]
    placement = rtab.get("placement", "entrance" if not explicit else "explicit")
    if explicit:
        if len(explicit) != 4:
            raise ScenarioError(f"{source}: [radar] an explicit pose needs all of x, y, z, yaw "
                                f"(got {explicit})")
        pose = RadarPose(*(float(rtab[k]) for k in ("x", "y", "z", "yaw")))
    else:
        if not isinstance(placement, str) or placement not in PLACEMENTS:
            hint = nearest_name(str(placement), PLACEMENTS, NAME_HINT_CUTOFF)
            raise ScenarioError(f"{source}: [radar] placement {placement!r}{hint}; allowed: "
                                f"{', '.join(PLACEMENTS)} or an explicit x, y, z, yaw")
        try:
            pose = placement_pose(tunnel, placement,
                                  float(rtab.get("height_m", DEFAULT_RADAR_HEIGHT_M)),
                                  rtab.get("wall_offset_m"))
        except ValueError as exc:
            raise ScenarioError(f"{source}: [radar] {exc}") from None
    # what radar.Radar checks when the run builds it, checked now
    problem = pose_problem(tunnel, pose)
    if problem:
        raise ScenarioError(f"{source}: [radar] {problem}")
    # the radar's own calibration error: it publishes its points through a pose off
    # the true one by these amounts (m, m, rad); the detector believes that pose too
    rcal = _calibration(rtab.get("calibration", {}), CALIBRATION_KEYS, "radar.calibration",
                        source)
    published = RadarPose(pose.x + float(rcal.get("x", 0.0)), pose.y + float(rcal.get("y", 0.0)),
                          pose.z, pose.yaw + float(rcal.get("yaw", 0.0)))
    return _Radar(radar_spec, pose, published, placement, seed)


def _facets(tunnel: TunnelSpec, source: str) -> None:
    """The radar's surface model of ``tunnel`` has at most MAX_FACETS facets (counted
    as radar_model.surface.build_facets cuts them, without building them)."""
    n_sec = math.ceil(tunnel.arc_span_rad / sector_angle_for_error(tunnel.radius_m,
                                                                   FACET_MAX_ERROR_M))
    rho = tunnel.min_curvature_radius_m
    n_seg = 1 if math.isinf(rho) else math.ceil(
        tunnel.length_m / min(segment_length_for_error(rho, FACET_MAX_ERROR_M), MAX_SEGMENT_M))
    if n_sec * n_seg > MAX_FACETS:
        raise ScenarioError(f"{source}: [tunnel] the radar's surface model of this tunnel has "
                            f"{n_sec * n_seg} facets ({n_seg} segments x {n_sec} sectors); "
                            f"allowed: at most {MAX_FACETS} (README \"Bounds\"): a shorter "
                            f"or less curved tunnel")


def _traffic(traffic: dict, tunnel: TunnelSpec, duration, source: str) -> Demand:
    """[traffic]: scripted vehicles, Poisson flows and events, validated on the tunnel;
    every scripted vehicle and incident departs before the run ends."""
    _unknown(traffic, TRAFFIC_KEYS, "traffic", source)
    vehicles = tuple(_entry(ScriptedVehicle, v, f"traffic.vehicle[{i}]", source)
                     for i, v in enumerate(_tables(traffic.get("vehicle", []), "traffic.vehicle",
                                                   source, MAX_SCRIPTED_VEHICLES)))
    flows = [_entry(Flow, f, f"traffic.flow[{i}]", source)
             for i, f in enumerate(_tables(traffic.get("flow", []), "traffic.flow", source,
                                           MAX_FLOWS))]
    events = []
    for i, e in enumerate(_tables(traffic.get("event", []), "traffic.event", source,
                                  MAX_EVENTS)):
        e = dict(e)
        kind = e.pop("kind", None)
        if not isinstance(kind, str) or kind not in EVENT_KINDS:
            raise ScenarioError(f"{source}: traffic.event[{i}].kind must be one of "
                                f"{', '.join(EVENT_KINDS)}, got {kind!r}")
        events.append(_entry(EVENT_KINDS[kind], e, f"traffic.event[{i}]", source))
    lcd = traffic.get("lane_change_duration_s", Demand.lane_change_duration_s)
    if not (isinstance(lcd, (int, float)) and not isinstance(lcd, bool)):
        raise ScenarioError(f"{source}: traffic: lane_change_duration_s must be a number in "
                            f"[0, 60] s, got {lcd!r}")
    demand = Demand(vehicles, tuple(flows), tuple(events), float(lcd))
    demand.validate(tunnel)
    # a vehicle departing after the run's end never appears: a mistake, not a scenario
    late = [(f"traffic.vehicle[{i}]", "depart_s", v.depart_s) for i, v in enumerate(vehicles)]
    late += [(f"traffic.event[{i}] (Incident)", "begin_s", e.begin_s)
             for i, e in enumerate(events) if isinstance(e, Incident)]
    for where, key, t in late:
        if not t < duration:
            raise ScenarioError(f"{source}: {where}: {key} must be in [0, duration_s = "
                                f"{duration!r}), got {t!r}")
    if not vehicles and not flows and not any(isinstance(e, Incident) for e in events):
        raise ScenarioError(f"{source}: [traffic] has no vehicle, flow or incident")
    return demand


class _Detector(NamedTuple):
    methods: tuple[str, ...]
    plugins: tuple[str, ...]
    algorithm: Algorithm
    calibration: dict
    plus: Plus


def _detector(dtab: dict, source: str) -> _Detector:
    """[detector]: methods, plugins (loaded to check them), algorithm, plus
    (mmtunnel_plus's parameters, detector.params.Plus), calibration."""
    _unknown(dtab, DETECTOR_KEYS, "detector", source)
    from .oracle import ORACLES

    methods = _strings(dtab.get("methods", detector.METHODS), "[detector] methods", source)
    allowed = detector.METHODS + ORACLES      # the oracles are opt-in (twin.oracle)
    for m in methods:
        if m not in allowed:
            hint = nearest_name(m, allowed, NAME_HINT_CUTOFF)
            raise ScenarioError(f"{source}: [detector] unknown method {m!r}{hint}; allowed: "
                                f"{', '.join(allowed)}")
    plugins = _strings(dtab.get("plugins", ()), "[detector] plugins", source)
    for p in plugins:
        load_plugin(p, source)
    algorithm = Algorithm.from_dict(dtab.get("algorithm", {}), where="detector.algorithm")
    calibration = _calibration(dtab.get("calibration", {}), DETECTOR_CALIBRATION_KEYS,
                               "detector.calibration", source)
    plus = Plus.from_dict(dtab.get("plus", {}), where="detector.plus")
    return _Detector(methods, plugins, algorithm, calibration, plus)


def _calibration(table, allowed, where: str, source: str) -> dict:
    """A calibration table ([radar.calibration], [detector.calibration]): known keys,
    each a finite number."""
    cal = dict(_table(table, where, source))
    _unknown(cal, allowed, where, source)
    for k, v in cal.items():
        if not (_is_number(v) and math.isfinite(v)):
            raise ScenarioError(f"{source}: [{where}] {k} must be a finite number, got {v!r}")
    return cal


def _belief(tunnel: TunnelSpec, published: RadarPose, det: _Detector, source: str) -> None:
    """The detector's belief (the tunnel plus [detector.calibration]) is a tunnel it can
    model: what the run builds with twin.bridge.detector_params, built now."""
    cal = det.calibration
    radius = tunnel.radius_m + cal.get("radius_m", 0.0)
    height = tunnel.center_height_m + cal.get("center_height_m", 0.0)
    if not radius > 0:
        raise ScenarioError(f"{source}: [detector.calibration] radius_m = {cal['radius_m']!r} "
                            f"makes the detector's tunnel radius {radius:g} m; allowed: "
                            f"radius_m > {-tunnel.radius_m:g}")
    if not 0 <= height < radius:
        raise ScenarioError(f"{source}: [detector.calibration] center_height_m = "
                            f"{cal.get('center_height_m', 0.0)!r} makes the detector's "
                            f"H_center {height:g} m; allowed: 0 <= H_center < its radius "
                            f"{radius:g} m")
    try:
        detector_params(tunnel, published, det.algorithm, cal, det.plus)
    except ValueError as exc:
        raise ScenarioError(f"{source}: [detector] {exc}") from None


def _expect(table: dict, names: set[str], source: str) -> dict:
    """[expect]: bounds per metric and method, each naming methods the scenario runs."""
    expect = dict(table)
    _unknown(expect, EXPECT_KEYS, "expect", source)
    for k, v in expect.items():
        if k == "f1_order":
            bad = [m for m in _strings(v, "[expect] f1_order", source) if m not in names]
        else:
            if not isinstance(v, dict):
                raise ScenarioError(f"{source}: [expect] {k} must be a table of method = "
                                    f"bound, e.g. {k}.mmtunnel = 0.9")
            for m, bound in v.items():
                if not (_is_number(bound) and math.isfinite(bound)):
                    raise ScenarioError(f"{source}: [expect] {k}.{m} must be a finite number, "
                                        f"got {bound!r}")
            bad = [m for m in v if m not in names]
        if bad:
            raise ScenarioError(f"{source}: [expect] {k} names method(s) {bad} not run by "
                                f"this scenario (methods: {sorted(names)})")
    return expect


def _entry(cls, table: dict, where: str, source: str):
    try:
        return from_table(cls, table, where, cutoff=TABLE_KEY_HINT_CUTOFF)
    except ValueError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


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
    except KeyboardInterrupt:
        raise
    except BaseException as exc:   # the module's own code failed or exited on import: a
        # plugin's sys.exit() must never become the command's exit status
        what = (f"called sys.exit({exc.code!r})" if isinstance(exc, SystemExit)
                else f"raised {type(exc).__name__}: {exc}")
        raise ScenarioError(f"{source}: [detector] plugin {spec!r} cannot be loaded: "
                            f"importing it {what}") from None
    if not callable(getattr(obj, "process", None)):
        raise ScenarioError(f"{source}: [detector] plugin {spec!r} has no process(points, t) method")
    return obj
