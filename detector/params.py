"""Detector parameters: the tunnel it believes in, the radar pose, the algorithm.

Everything a tunnel operator needs to run the detector on a real radar log:
construction parameters of the tunnel, the calibrated radar pose, and the
paper's algorithm defaults (mmTunnel Section 2). Frozen dataclasses that
round-trip to TOML tables; bad values are a ValueError naming the field.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import numbers
import tomllib
import types
import typing
from dataclasses import dataclass, field

import numpy as np
import tomli_w

from .constants import PATH_ANGLE_MARGIN


# -- "did you mean" and dataclasses from TOML tables -----------------------------------
# The detector's own copy of sumo_networks/spec.py's (the detector imports nothing
# from the other packages); tests/test_helper_copies.py checks the two agree:
# same messages, same objects, same errors. Change both or neither.

#: difflib similarity ratio (0-1) an allowed name needs to be offered as the hint;
#: 0.5: an edit of about half the letters (assumption: beyond that a hint misleads).
HINT_CUTOFF = 0.5
#: The same for a value from a short list of names (methods, placements): difflib's
#: default 0.6.
NAME_HINT_CUTOFF = 0.6


def nearest_name(name: str, allowed, cutoff: float = HINT_CUTOFF) -> str:
    """A hint ``" (did you mean 'x'?)"`` naming the closest allowed name (difflib
    ratio >= ``cutoff``), or ``""``."""
    close = difflib.get_close_matches(name, list(allowed), n=1, cutoff=cutoff)
    return f" (did you mean {close[0]!r}?)" if close else ""


def check_keys(table, allowed, where: str, cutoff: float = HINT_CUTOFF) -> None:
    """ValueError naming the first key of ``table`` not in ``allowed``, the nearest
    allowed one and all of them: ``[where] unknown key 'k' (did you mean ...); allowed: ...``."""
    allowed = list(allowed)
    for key in table:
        if key not in allowed:
            raise ValueError(f"[{where}] unknown key {key!r}{nearest_name(key, allowed, cutoff)}; "
                             f"allowed: {', '.join(allowed)}")


#: field(metadata=INF_ALLOWED): a float field that also takes +inf ("never ends").
INF_ALLOWED = {"inf_allowed": True}
#: Longest repr of a bad value quoted in a message, characters (one short line).
MAX_QUOTED_CHARS = 60


def _quoted(value) -> str:
    text = repr(value)
    return text if len(text) <= MAX_QUOTED_CHARS else text[:MAX_QUOTED_CHARS - 3] + "..."


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _is_integer(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _plural(tp) -> str:
    """What a list of ``tp`` holds, in words: finite numbers, integers, pairs of ..."""
    words = {float: "finite numbers", int: "integers", str: "strings", bool: "booleans"}
    if tp in words:
        return words[tp]
    args = typing.get_args(tp)
    if typing.get_origin(tp) is tuple and len(args) == 2 and args[1] is not Ellipsis:
        return f"pairs of {_plural(args[0])}"
    return "values"


def _described(tp, inf_ok: bool = False) -> str:
    """What a value of annotation ``tp`` must be, in words (TOML has no None: an
    optional field is described by its other type)."""
    if typing.get_origin(tp) in (types.UnionType, typing.Union):
        return _described(next(a for a in typing.get_args(tp) if a is not type(None)), inf_ok)
    if tp is float:
        return "a number or inf" if inf_ok else "a finite number"
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_plural(args[0])}"
        return f"a list of {len(args)} {_plural(args[0])}"
    return {int: "an integer", bool: "true or false", str: "a string"}.get(tp, str(tp))


_BAD = object()


def _typed(tp, v, inf_ok: bool = False):
    """``v`` as annotation ``tp`` takes it (lists become tuples, all the way down), or
    _BAD: a float is a finite real number (+inf too if ``inf_ok``), not a bool; an int
    is an integer, not a bool and not 2.0; a bool is True or False; a str a string."""
    if typing.get_origin(tp) in (types.UnionType, typing.Union):
        if v is None and type(None) in typing.get_args(tp):
            return None
        return _typed(next(a for a in typing.get_args(tp) if a is not type(None)), v, inf_ok)
    if tp is float:
        ok = _is_number(v) and (math.isfinite(v) or (inf_ok and v == math.inf))
        return v if ok else _BAD
    if tp is int:
        return v if _is_integer(v) else _BAD
    if tp is bool or tp is str:
        return v if isinstance(v, tp) else _BAD
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if not isinstance(v, (list, tuple)):
            return _BAD
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(v)
        if len(v) != len(args):
            return _BAD
        out = tuple(_typed(a, x) for a, x in zip(args, v))
        return _BAD if any(x is _BAD for x in out) else out
    return v                                   # an annotation this reader does not know


@functools.cache
def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


def from_table(cls, table: dict, where: str, required=(), cutoff: float = HINT_CUTOFF):
    """A frozen dataclass ``cls`` from a TOML/dict table, strictly typed.

    Unknown keys are a ValueError (:func:`check_keys`), so is a missing ``required``
    key or field without a default, and a value that is not of its field's type
    (:func:`_typed`: ``[where] key must be a number, got 'high'``); lists become
    tuples (TOML has no tuples); the rest is ``cls``'s own validation, its message
    prefixed with ``[where]``. ``table`` itself is not changed.
    """
    if not isinstance(table, dict):
        raise ValueError(f"[{where}] must be a table, got {_quoted(table)}")
    fields = dataclasses.fields(cls)
    check_keys(table, [f.name for f in fields], where, cutoff)
    no_default = [f.name for f in fields if f.default is dataclasses.MISSING
                  and f.default_factory is dataclasses.MISSING]
    for key in [*required, *(k for k in no_default if k not in required)]:
        if key not in table:
            raise ValueError(f"[{where}] missing required key {key!r}")
    hints, kwargs = _hints(cls), {}
    for f in fields:
        if f.name in table:
            inf_ok = bool(f.metadata.get("inf_allowed"))
            value = _typed(hints[f.name], table[f.name], inf_ok)
            if value is _BAD:
                what = _described(hints[f.name], inf_ok)
                if what == "a finite number" and not _is_number(table[f.name]):
                    what = "a number"              # "a finite number, got 'high'" misleads
                raise ValueError(f"[{where}] {f.name} must be {what}, "
                                 f"got {_quoted(table[f.name])}")
            kwargs[f.name] = value
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise ValueError(f"[{where}] {exc}") from None


# -- bounds on what drives the detector's cost (README "Bounds") -----------------------
#: Finest error budget (Algorithm.range_res_m), m: 0.0375 = c / (2 x 4 GHz), the range
#: resolution of a radar sweeping all of the 76-81 GHz band's 4 GHz; a budget finer
#: than any radar resolves is meaningless, and the sector count grows as 1 / budget
#: (1e-6 m reached 18 GB in under a minute).
MIN_RANGE_RES_M = 0.0375
#: Coarsest error budget, m: 10 (five of the paper's 2 m cells; coarser than any traffic
#: radar's resolution).
MAX_RANGE_RES_M = 10.0
#: Most roof sectors N, fixed or from Eq. 4: 1024 (the paper's tunnel needs 12; the
#: finest budget on a 5.5 m radius ~550). Correction works on ghosts x N / 2 arrays
#: (n_sectors = 1e7 took 8.9 GB).
MAX_SECTORS = 1024
#: Shortest and longest path segment L_max, m: 10 (five 2 m range cells) to 1000
#: (beyond the radar's 400 m range a longer segment changes nothing). The segment
#: count grows as the model's length / L_max (1e-6 m ran until killed) and the
#: points x segments arrays with it.
MIN_L_MAX_M = 10.0
MAX_L_MAX_M = 1000.0
#: Smallest path angle delta-phi, deg, fixed or from Eq. 4 (atan(range_res_m / L_max)):
#: 0.05. A cubic's heading turns by less than pi, so this caps the segments cut by the
#: angle at ~3600 (the paper's 1.15 deg gives 2-3 on its curved tunnel).
MIN_PATH_ANGLE_DEG = 0.05
#: Most cells of the tunnel model, sectors N x path segments M (M estimated as
#: length / L_max + turning / delta-phi + 1, its upper bound): 20000 (the paper's
#: curved tunnel has 12 x 13 = 156). Correction locates ghosts x N / 2 candidates
#: over M segments a frame; measured with 512 points a frame (curved preset):
#: 550 x 286 cells took 784 MB and 1.4 s a frame, 1024 x 13 273 MB and 0.16 s.
MAX_MODEL_CELLS = 20_000
#: Largest detector tunnel radius, m: 15 (the same bound as sumo_networks.spec's
#: MAX_RADIUS_M: the widest road tunnels have R ~ 9.6 m; sectors grow with R).
MAX_DETECTOR_RADIUS_M = 15.0


def _positive(obj, *names):
    for name in names:
        v = getattr(obj, name)
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                and v > 0):
            raise ValueError(f"{type(obj).__name__}.{name} must be a finite number > 0, "
                             f"got {v!r}")


@dataclass(frozen=True)
class DetectorTunnel:
    """The tunnel as its construction drawings describe it (tunnel frame, metres).

    Attributes:
        radius_m, center_height_m: R_tunnel and H_center of the circular section.
        lanes, lane_width_m: the drivable lanes, centred on the centerline unless
            ``lane_edges_m`` (right, left lateral offsets) is given.
        centerline: (a0, a1, a2, a3) of y = a0 + a1 x + a2 x^2 + a3 x^3 (Eq. 1).
        x_range: (x_min, x_max) over which the model is built; points beyond it
            are labelled but not corrected.
    """

    radius_m: float = 5.5
    center_height_m: float = 1.6
    lanes: int = 2
    lane_width_m: float = 4.0
    centerline: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    x_range: tuple[float, float] = (0.0, 500.0)
    lane_edges_m: tuple[float, float] | None = None

    def __post_init__(self):
        _positive(self, "radius_m", "lane_width_m")
        if self.radius_m > MAX_DETECTOR_RADIUS_M:
            raise ValueError(f"DetectorTunnel.radius_m must be <= {MAX_DETECTOR_RADIUS_M:g} m "
                             f"(README \"Bounds\"), got {self.radius_m!r}")
        if not (math.isfinite(self.center_height_m) and 0 <= self.center_height_m < self.radius_m):
            raise ValueError(f"DetectorTunnel.center_height_m must be in [0, radius_m), got "
                             f"{self.center_height_m!r}")
        if not (isinstance(self.lanes, int) and not isinstance(self.lanes, bool) and self.lanes >= 1):
            raise ValueError(f"DetectorTunnel.lanes must be an integer >= 1, got {self.lanes!r}")
        c = tuple(float(v) for v in self.centerline)
        if len(c) != 4 or not all(math.isfinite(v) for v in c):
            raise ValueError("DetectorTunnel.centerline must be 4 finite numbers (a0..a3)")
        object.__setattr__(self, "centerline", c)
        xr = tuple(float(v) for v in self.x_range)
        if len(xr) != 2 or not xr[0] < xr[1]:
            raise ValueError(f"DetectorTunnel.x_range must be (x_min, x_max) with x_min < x_max, "
                             f"got {self.x_range!r}")
        object.__setattr__(self, "x_range", xr)
        if self.lane_edges_m is not None:
            e = tuple(float(v) for v in self.lane_edges_m)
            if len(e) != 2 or not e[0] < e[1]:
                raise ValueError("DetectorTunnel.lane_edges_m must be (right, left) with "
                                 "right < left")
            object.__setattr__(self, "lane_edges_m", e)

    @property
    def lane_edges(self) -> tuple[float, float]:
        """(right, left) lateral offsets of the drivable-lane boundary, metres."""
        if self.lane_edges_m is not None:
            return self.lane_edges_m
        half = self.lanes * self.lane_width_m / 2
        return (-half, half)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["centerline"], d["x_range"] = list(self.centerline), list(self.x_range)
        if self.lane_edges_m is None:
            del d["lane_edges_m"]
        else:
            d["lane_edges_m"] = list(self.lane_edges_m)
        return d

    @classmethod
    def from_dict(cls, table: dict, where: str = "tunnel") -> "DetectorTunnel":
        return from_table(cls, table, where)


@dataclass(frozen=True)
class DetectorRadar:
    """The calibrated radar pose: position (tunnel frame, m), yaw (rad CCW from +x)."""

    x: float = 0.0
    y: float = 0.0
    z: float = 5.1
    yaw: float = 0.0

    def __post_init__(self):
        for name in ("x", "y", "z", "yaw"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"DetectorRadar.{name} must be a finite number, got {v!r}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, table: dict, where: str = "radar") -> "DetectorRadar":
        return from_table(cls, table, where)


#: Algorithm.centre: how a cluster's position is computed from its points.
CENTRES = ("mean", "direct")


@dataclass(frozen=True)
class Algorithm:
    """The paper's algorithm parameters (mmTunnel Sections 2.3-2.5 and DESIGN.md).

    Attributes:
        range_res_m: radar range resolution, the error budget of Eq. 4 (2 m).
        l_max_m: maximum path-segment length L_max (100 m).
        n_sectors, path_angle_deg: fixed N and delta-phi; None derives them from
            Eq. 4 and the error budget (N = 12, 1.15 deg for the paper's tunnel).
        h_car_m: assumed reflection height H_car (1.5 m).
        d_max_m: spatial-distance gate of Eq. 16 (4 m).
        use_predictions: Eq. 16 against the tracker's predictions for this frame
            instead of the previous frame's detections.
        weights: (lateral, longitudinal, Doppler) weights of Eq. 18 (1, 0.5, 4).
        d_clu: DBSCAN distance threshold (4); min_samples: DBSCAN core size (1:
            the paper names none; every point then belongs to a cluster).
        centre: a cluster's position (Section 2.5.2 "cluster centers"): "mean" of
            all its points (the paper's reading), or "direct": the mean of its
            direct (uncorrected) points when it has any, of its corrected ghosts
            otherwise - a corrected ghost is a model estimate metres off where
            the correction is ill-conditioned, a direct point a measurement.
        gate_m: association gate of the tracker, m; confirm_hits / max_misses: a
            track is output after 3 consecutive matches, dropped after 5 misses.
        output_coasting: output confirmed tracks at their prediction while they coast.
        accel_noise: white-noise acceleration of the constant-velocity model, m/s^2.
        meas_noise_m: measurement noise of a cluster centre, m.
        sensing_m: (near, far) sensing region, metres from the radar along the road.
    """

    range_res_m: float = 2.0
    l_max_m: float = 100.0
    n_sectors: int | None = None
    path_angle_deg: float | None = None
    h_car_m: float = 1.5
    d_max_m: float = 4.0
    use_predictions: bool = False
    weights: tuple[float, float, float] = (1.0, 0.5, 4.0)
    d_clu: float = 4.0
    min_samples: int = 1
    centre: str = "mean"
    gate_m: float = 8.0
    confirm_hits: int = 3
    max_misses: int = 5
    output_coasting: bool = True
    accel_noise: float = 3.0
    meas_noise_m: float = 1.0
    sensing_m: tuple[float, float] = (50.0, 350.0)

    def __post_init__(self):
        _positive(self, "range_res_m", "l_max_m", "h_car_m", "d_max_m", "d_clu", "gate_m",
                  "accel_noise", "meas_noise_m")
        if not MIN_RANGE_RES_M <= self.range_res_m <= MAX_RANGE_RES_M:
            raise ValueError(f"Algorithm.range_res_m must be in [{MIN_RANGE_RES_M:g}, "
                             f"{MAX_RANGE_RES_M:g}] m (README \"Bounds\"), got "
                             f"{self.range_res_m!r}")
        if not MIN_L_MAX_M <= self.l_max_m <= MAX_L_MAX_M:
            raise ValueError(f"Algorithm.l_max_m must be in [{MIN_L_MAX_M:g}, {MAX_L_MAX_M:g}] m "
                             f"(README \"Bounds\"), got {self.l_max_m!r}")
        if self.n_sectors is not None and not (isinstance(self.n_sectors, int)
                                               and not isinstance(self.n_sectors, bool)
                                               and 1 <= self.n_sectors <= MAX_SECTORS):
            raise ValueError(f"Algorithm.n_sectors must be an integer in [1, {MAX_SECTORS}] or "
                             f"None (README \"Bounds\"), got {self.n_sectors!r}")
        if self.path_angle_deg is not None and not (
                isinstance(self.path_angle_deg, (int, float))
                and MIN_PATH_ANGLE_DEG <= self.path_angle_deg < 45):
            raise ValueError(f"Algorithm.path_angle_deg must be in [{MIN_PATH_ANGLE_DEG:g}, 45) "
                             f"deg or None (README \"Bounds\"), got {self.path_angle_deg!r}")
        if self.path_angle_deg is None and (math.degrees(math.atan(
                self.range_res_m / self.l_max_m)) < MIN_PATH_ANGLE_DEG):
            raise ValueError(f"the path angle atan(range_res_m / l_max_m) = atan("
                             f"{self.range_res_m!r} / {self.l_max_m!r}) is below "
                             f"{MIN_PATH_ANGLE_DEG:g} deg (README \"Bounds\"); allowed: "
                             f"range_res_m / l_max_m >= "
                             f"{math.tan(math.radians(MIN_PATH_ANGLE_DEG)):.2e}")
        w = tuple(float(v) for v in self.weights)
        if len(w) != 3 or not all(math.isfinite(v) and v >= 0 for v in w):
            raise ValueError("Algorithm.weights must be three numbers >= 0")
        object.__setattr__(self, "weights", w)
        for name in ("min_samples", "confirm_hits", "max_misses"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"Algorithm.{name} must be an integer >= 1, got {v!r}")
        if self.centre not in CENTRES:
            raise ValueError(f"Algorithm.centre must be one of {', '.join(CENTRES)}, got "
                             f"{self.centre!r}{nearest_name(str(self.centre), CENTRES)}")
        sm = tuple(float(v) for v in self.sensing_m)
        if len(sm) != 2 or not 0 <= sm[0] < sm[1]:
            raise ValueError("Algorithm.sensing_m must be (near, far) with 0 <= near < far")
        object.__setattr__(self, "sensing_m", sm)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for k in ("weights", "sensing_m"):
            d[k] = list(d[k])
        return {k: v for k, v in d.items() if v is not None}

    @classmethod
    def from_dict(cls, table: dict, where: str = "algorithm") -> "Algorithm":
        return from_table(cls, table, where)


#: Plus.height_sigma_m's largest value, m: twice the widest detector radius, above any
#: tunnel's crown (beyond it the weights underflow to 0 and ghost-only clusters vanish).
MAX_HEIGHT_SIGMA_M = 30.0
#: Plus.geometry: which line a ghost is mirrored across (mmtunnel_plus).
GEOMETRIES = ("tangent", "segment")
#: Plus.anchors: Eq. 16's reference positions (mmtunnel_plus).
ANCHORS = ("tracks", "detections")


@dataclass(frozen=True)
class Plus:
    """mmtunnel_plus's own parameters (detector.plus, whose docstring has the method):
    one set for every tunnel and placement; each idea switches off on its own (the
    README's ablation). Defaults are the method; the ideas measured not to pay are
    off by default.

    Attributes:
        geometry: "tangent": mirror a ghost across the centerline's tangent where the
            bounce happens (Appendix A, Eq. 19-24, per sector); "segment": across the
            path segment that holds the ghost (Eq. 9), as mmtunnel.
        explain: a ghost with a candidate within d_clu (Eq. 18) of a direct point of
            its frame is that vehicle's support and never moves a cluster.
        conditioning: weigh a corrected ghost in its cluster's centre by 1 / (1 + (S
            height_sigma_m / meas_noise_m)^2), S the lateral shift per metre of
            scatterer height of its sector; off: 0 beside direct points, 1 alone.
        height_sigma_m: spread of the scatterers' heights about H_car, m. Assumed 1 m:
            the per-face templates' centres run 0.05-1.45 m on cars and to 3.90 m on
            trucks (radar_model.vehicles, README "Vehicle templates").
        ghost_gate: a ghost-only cluster updates a track only within d_max (Eq. 16's
            gate) of its prediction and starts one only beyond d_max of every track.
        split: split a cluster between the confirmed tracks its points lie nearest to.
        anchors: Eq. 16's references: "tracks", every track's prediction for the
            frame, or "detections", the previous frame's reported tracks (the paper).
        ghost_confirm_hits: consecutive matches before a track that never matched a
            cluster with a direct point is reported (<= Algorithm.confirm_hits: the
            same rule as every track).
        motion_check: confirm such a track only in a frame where its velocity runs
            along the road, within max_heading_deg (degrees) of the centerline (once
            confirmed it stays so).
        heights_m: more scatterer heights tried for every ghost (Eq. 6-8); only
            Algorithm.h_car_m gives Eq. 15's path-loss choice.
        max_sensitivity: sectors whose S (m/m) exceeds this give no path-loss choice;
            inf: every sector does.
    """

    geometry: str = "tangent"
    explain: bool = True
    conditioning: bool = True
    height_sigma_m: float = 1.0
    ghost_gate: bool = True
    split: bool = True
    anchors: str = "tracks"
    ghost_confirm_hits: int = 3
    motion_check: bool = False
    max_heading_deg: float = 20.0
    heights_m: tuple[float, ...] = ()
    max_sensitivity: float = field(default=math.inf, metadata=INF_ALLOWED)

    def __post_init__(self):
        for name, allowed in (("geometry", GEOMETRIES), ("anchors", ANCHORS)):
            v = getattr(self, name)
            if v not in allowed:
                raise ValueError(f"Plus.{name} must be one of {', '.join(allowed)}, got "
                                 f"{v!r}{nearest_name(str(v), allowed)}")
        for name in ("explain", "conditioning", "ghost_gate", "split", "motion_check"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"Plus.{name} must be true or false, got "
                                 f"{_quoted(getattr(self, name))}")
        if not (_is_number(self.height_sigma_m) and 0 <= self.height_sigma_m
                <= MAX_HEIGHT_SIGMA_M):
            raise ValueError(f"Plus.height_sigma_m must be a number in [0, "
                             f"{MAX_HEIGHT_SIGMA_M:g}] m, got {_quoted(self.height_sigma_m)}")
        h = self.heights_m
        if not (isinstance(h, (list, tuple)) and all(_is_number(v) and math.isfinite(v)
                                                     and v >= 0 for v in h)):
            raise ValueError(f"Plus.heights_m must be a list of finite heights >= 0 m, got "
                             f"{_quoted(h)}")
        if len(set(float(v) for v in h)) != len(h):
            raise ValueError(f"Plus.heights_m must not repeat a height, got {_quoted(h)}")
        object.__setattr__(self, "heights_m", tuple(float(v) for v in h))
        if not (_is_integer(self.ghost_confirm_hits) and self.ghost_confirm_hits >= 1):
            raise ValueError(f"Plus.ghost_confirm_hits must be an integer >= 1, got "
                             f"{_quoted(self.ghost_confirm_hits)}")
        if not (_is_number(self.max_heading_deg) and 0 < self.max_heading_deg <= 90):
            raise ValueError(f"Plus.max_heading_deg must be in (0, 90] deg, got "
                             f"{_quoted(self.max_heading_deg)}")
        if not (_is_number(self.max_sensitivity) and self.max_sensitivity > 0):
            raise ValueError(f"Plus.max_sensitivity must be a number > 0 (m/m) or inf, got "
                             f"{_quoted(self.max_sensitivity)}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["heights_m"] = list(d["heights_m"])
        return d

    @classmethod
    def from_dict(cls, table: dict, where: str = "plus") -> "Plus":
        return from_table(cls, table, where)


def sector_angle_limit(radius_m: float, error_m: float) -> float:
    """Largest theta (rad) with E_c = 2R(sin(theta/2) + sin^2(theta/2)) <= error (Eq. 4)."""
    c = error_m / (2 * radius_m)
    return 2 * math.asin((-1 + math.sqrt(1 + 4 * c)) / 2)


def path_angle_limit(l_max_m: float, error_m: float) -> float:
    """Largest delta-phi (rad) with E_p = L_max tan(delta-phi) <= error (Eq. 4)."""
    return math.atan(error_m / l_max_m)


@dataclass(frozen=True)
class DetectorParams:
    """Everything the detector needs: tunnel, radar, algorithm."""

    tunnel: DetectorTunnel = field(default_factory=DetectorTunnel)
    radar: DetectorRadar = field(default_factory=DetectorRadar)
    algorithm: Algorithm = field(default_factory=Algorithm)
    plus: Plus = field(default_factory=Plus)

    def __post_init__(self):
        self._check_plus_heights()
        # the sector count Eq. 4 derives from the budget and this tunnel's radius
        # (sector_angle_limit, as build_model does; it needs range_res_m / (2 R) <= 2)
        n = self.algorithm.n_sectors
        if n is None:
            R, hc = self.tunnel.radius_m, self.tunnel.center_height_m
            if self.algorithm.range_res_m / (2 * R) > 2:
                raise ValueError(f"Algorithm.range_res_m = {self.algorithm.range_res_m!r} m must "
                                 f"be <= 4 x the tunnel radius ({4 * R:g} m) for Eq. 4")
            span = 2 * math.pi - 2 * math.acos(hc / R)
            n = math.ceil(span / sector_angle_limit(R, self.algorithm.range_res_m))
            if n > MAX_SECTORS:
                raise ValueError(f"Algorithm.range_res_m = {self.algorithm.range_res_m!r} m on "
                                 f"a radius of {R:g} m needs {n} sectors (Eq. 4); allowed: at "
                                 f"most {MAX_SECTORS} (README \"Bounds\"): a coarser "
                                 f"range_res_m or a fixed n_sectors")
        m = self.segments_bound()
        if n * m > MAX_MODEL_CELLS:
            raise ValueError(f"the detector's tunnel model would have {n} sectors x up to {m} "
                             f"path segments = {n * m} cells; allowed: at most "
                             f"{MAX_MODEL_CELLS} (README \"Bounds\"): a coarser range_res_m "
                             f"or n_sectors, a longer l_max_m or a larger path_angle_deg")

    def _check_plus_heights(self) -> None:
        top = self.tunnel.center_height_m + self.tunnel.radius_m
        for h in self.plus.heights_m:
            if h > top:
                raise ValueError(f"Plus.heights_m: {h:g} m is above the tunnel's crown "
                                 f"({top:g} m = center_height_m + radius_m)")

    def segments_bound(self) -> int:
        """Most path segments Eq. 3 cuts over the model's x_range: each ends where its
        chord reaches L_max (at most length / L_max of them) or its tangent has turned
        by delta-phi (at most turning / delta-phi), and the last; from the centerline
        sampled at 2001 points."""
        algo, (x0, x1), a = self.algorithm, self.tunnel.x_range, self.tunnel.centerline
        x = np.linspace(x0, x1, 2001)
        y = a[0] + x * (a[1] + x * (a[2] + x * a[3]))
        length = float(np.hypot(np.diff(x), np.diff(y)).sum())
        turning = float(np.abs(np.diff(np.arctan(a[1] + 2 * a[2] * x + 3 * a[3] * x * x))).sum())
        dphi = (math.radians(algo.path_angle_deg) if algo.path_angle_deg
                else path_angle_limit(algo.l_max_m, algo.range_res_m) * PATH_ANGLE_MARGIN)
        return int(length // algo.l_max_m) + int(turning // dphi) + 1

    def to_dict(self) -> dict:
        return {"tunnel": self.tunnel.to_dict(), "radar": self.radar.to_dict(),
                "algorithm": self.algorithm.to_dict(), "plus": self.plus.to_dict()}

    @classmethod
    def from_dict(cls, table: dict) -> "DetectorParams":
        tables = ("tunnel", "radar", "algorithm", "plus")
        for key in table:
            if key not in tables:
                raise ValueError(f"unknown table [{key}]{nearest_name(key, tables)}; "
                                 f"allowed: {', '.join(tables)}")
        return cls(DetectorTunnel.from_dict(table.get("tunnel", {})),
                   DetectorRadar.from_dict(table.get("radar", {})),
                   Algorithm.from_dict(table.get("algorithm", {})),
                   Plus.from_dict(table.get("plus", {})))

    def to_toml(self) -> str:
        return tomli_w.dumps(self.to_dict())

    @classmethod
    def from_toml(cls, text: str) -> "DetectorParams":
        return cls.from_dict(tomllib.loads(text))
