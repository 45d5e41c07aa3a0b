"""The one true description of a tunnel: :class:`TunnelSpec`.

Frames (see DESIGN.md): the tunnel frame has its origin on the centerline at
road level at the entrance portal, x along the tunnel's initial direction,
y to the left, z up, metres. The centerline is the paper's cubic (mmTunnel
Eq. 1, n = 3) ``y = a0 + a1 x + a2 x^2 + a3 x^3`` with ``a0 = 0``.

The cross-section is a circular arc of radius ``radius_m`` whose centre sits
``center_height_m`` above the road; the road is a flat floor, centred on the
centerline, carrying ``lanes`` lanes of ``lane_width_m``.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import hashlib
import json
import math
import numbers
import tomllib
import types
import typing
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import tomli_w

#: Wall materials the radar model knows a reflection loss for.
WALL_MATERIALS = ("concrete", "shotcrete", "tile", "steel")


# -- "did you mean" and dataclasses from TOML tables -----------------------------------
# The one copy for sumo_networks, radar_model and twin; detector/params.py keeps its
# own (the detector imports nothing from the others) and
# tests/test_helper_copies.py checks the two agree.

#: difflib similarity ratio (0-1) an allowed name needs to be offered as the hint;
#: 0.5: an edit of about half the letters (assumption: beyond that a hint misleads).
HINT_CUTOFF = 0.5
#: The same for a value from a short list of names (methods, placements): difflib's
#: default 0.6.
NAME_HINT_CUTOFF = 0.6
#: The same for the keys of a scenario's own tables (twin/scenario.py): 0.4, short
#: keys such as "x", "yaw" have few letters to match.
TABLE_KEY_HINT_CUTOFF = 0.4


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


# -- bounds on what drives a run's cost (README "Bounds") ---------------------------------
#: Longest tunnel, m: 10 km. The longest road tunnel (Laerdal) is 24.5 km, but one radar
#: senses 400 m of it; the network, the radar's wall facets (one row per segment) and
#: SUMO's work grow with the length, so a twin models the stretch around its radar.
MAX_TUNNEL_LENGTH_M = 10_000.0
#: Largest cross-section radius, m: 15. The widest bored road tunnels are ~19 m across
#: (R ~ 9.6 m); the radar's and the detector's sector counts grow with R (Eq. 4).
MAX_RADIUS_M = 15.0
#: Longest approach or departure road, m: 5 km (vehicles drive it before being sensed;
#: SUMO's work and the insertion backlog grow with it).
MAX_ROAD_M = 5_000.0
#: Highest speed of any limit, vehicle or event, m/s: 50 (180 km/h, above any road
#: tunnel's limit; SUMO's car following and the 0.1 s step are not meant for more).
MAX_SPEED_MPS = 50.0
#: Most lanes in one bore: 8 (the widest road tunnels carry 4-5 lanes a bore).
MAX_LANES = 8

#: TunnelSpec fields with an upper bound: name -> (bound, unit)
_TUNNEL_BOUNDS = {"length_m": (MAX_TUNNEL_LENGTH_M, "m"), "radius_m": (MAX_RADIUS_M, "m"),
                  "approach_m": (MAX_ROAD_M, "m"), "departure_m": (MAX_ROAD_M, "m"),
                  "speed_limit_mps": (MAX_SPEED_MPS, "m/s")}


def _finite_positive(name: str, value: float) -> None:
    if name in _TUNNEL_BOUNDS:
        hi, unit = _TUNNEL_BOUNDS[name]
        if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 < value <= hi):
            raise ValueError(f"TunnelSpec.{name} must be a finite number > 0 and <= {hi:g} {unit} "
                             f"(README \"Bounds\"), got {value!r}")
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"TunnelSpec.{name} must be a finite number > 0, got {value!r}")


#: Fixture kinds (Fixture.kind): (bistatic relay RCS, dBsm; drop of the centre below the
#: roof, m). No mm-wave RCS of a jet fan or luminaire is public (docs/research/issue14/
#: sources.md 4), so both come from Mosaic's measured relay ranges (Mosaic Table 3, 77 GHz,
#: car target), relative to its smooth concrete wall (39-59 m). A relay path through the
#: reflector both ways has SNR ~ sigma_r^2 / R^8 (R1 = R2 = R/2), so a range ratio rho is
#: a relay-RCS ratio rho^4. The wall's own relay RCS there is its first Fresnel zone, pi
#: lambda a b / (a + b) |Gamma|^2 = -13.5 dBsm (a = b = 24.5 m, |Gamma|^2 = 0.3, assumed).
#: Jet fan: Mosaic's 32 cm smooth metal traffic-light pole (15-24 m) is (19.5/49)^4 =
#: -16 dB under the wall, -29.5 dBsm; a cylinder's bistatic echo grows with its radius,
#: and a phi 1250 mm fan (road-tunnel standard phi 1000/1250 mm: Ohta et al.; JP
#: Autoceste FBiH) is 3.9x the pole's: +5.9 dB, -23.6 dBsm; hung 0.25 m below the roof
#: (assumed bracket), its centre 0.875 m down. Luminaire: a metal housing about the size
#: of Mosaic's small metal sign (20-36 m): (28/49)^4 = -9.7 dB, -23.2 dBsm; 0.3 m below
#: the roof (assumed). Both are quasi-omni over the paths' directions (assumed; Mosaic
#: measures >= 45 deg fields of view for such reflectors).
#: The third number: the fixture's half-size, m, the least clearance from the wall (the
#: fan's radius; a luminaire housing ~0.3 m deep, assumed).
FIXTURE_KINDS: dict[str, tuple[float, float, float]] = {"jet_fan": (-23.6, 0.875, 0.625),
                                                        "luminaire": (-23.2, 0.3, 0.15)}
#: Most fixtures a tunnel may hold: one every metre of the longest tunnel.
MAX_FIXTURES = 10_000


@dataclass(frozen=True)
class Fixture:
    """A row of tunnel fixtures on the roof (issue 14): one every ``spacing_m`` from
    station ``first_m`` to the exit portal, at lateral offset ``lateral_m`` from the
    centerline and height ``height_m`` (None: the kind's drop below the roof), each a
    quasi-omni relay scatterer of ``rcs_dbsm`` (None: the kind's, FIXTURE_KINDS) -
    radar_model/reflectors.py. Jet fans come in groups ~100 m apart (the jet's
    pressure rise needs 90-115 m to develop: Hindawi Adv. Civ. Eng. 2018, 2721315);
    luminaires metres apart or in continuous rows."""

    kind: str = "jet_fan"
    spacing_m: float = 100.0
    first_m: float = 50.0
    lateral_m: float = 0.0
    height_m: float | None = None
    rcs_dbsm: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in FIXTURE_KINDS:
            raise ValueError(f"Fixture.kind must be one of {', '.join(FIXTURE_KINDS)}, got "
                             f"{self.kind!r}{nearest_name(str(self.kind), FIXTURE_KINDS)}")
        _finite_positive("spacing_m", self.spacing_m)
        for name in ("first_m", "lateral_m", "height_m", "rcs_dbsm"):
            v = getattr(self, name)
            if v is not None and not (_is_number(v) and math.isfinite(v)):
                raise ValueError(f"Fixture.{name} must be a finite number, got {v!r}")

    def height_in(self, radius_m: float, center_height_m: float) -> float:
        """The fixtures' height in a section of this radius and centre height, m: the
        roof's above lateral_m less the kind's drop (NaN where lateral_m is outside)."""
        if self.height_m is not None:
            return float(self.height_m)
        if abs(self.lateral_m) >= radius_m:
            return math.nan
        return (center_height_m + math.sqrt(radius_m**2 - self.lateral_m**2)
                - FIXTURE_KINDS[self.kind][1])

    @property
    def rcs(self) -> float:
        """The fixtures' bistatic RCS, dBsm."""
        return FIXTURE_KINDS[self.kind][0] if self.rcs_dbsm is None else float(self.rcs_dbsm)


@dataclass(frozen=True)
class TunnelSpec:
    """A road tunnel: centerline, cross-section, lanes and the roads outside it.

    All lengths in metres, speeds in m/s.

    Attributes:
        name: a label (the preset's name, or "custom").
        length_m: tunnel length along the centerline (arc length), portal to portal.
        centerline: (a0, a1, a2, a3) of y = a0 + a1 x + a2 x^2 + a3 x^3 (mmTunnel
            Eq. 1), tunnel frame; a0 must be 0 (the origin is on the centerline).
        radius_m: R_tunnel, radius of the circular cross-section.
        center_height_m: H_center, height of the circle's centre above the road.
        lanes: number of lanes, all in the direction of +s (one-way tunnel bore).
        lane_width_m: width of each lane; the carriageway is centred on the
            centerline and is ``lanes * lane_width_m`` wide.
        speed_limit_mps: posted speed limit inside the tunnel and on its roads.
        approach_m: length of the straight road before the entrance portal.
        departure_m: length of the straight road after the exit portal.
        wall_material: one of :data:`WALL_MATERIALS`.
        fixtures: rows of roof fixtures (:class:`Fixture`; tables in TOML, [[tunnel.fixtures]]),
            relay scatterers for the radar; none by default.
    """

    length_m: float
    centerline: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    radius_m: float = 5.5
    center_height_m: float = 1.6
    lanes: int = 2
    lane_width_m: float = 4.0
    speed_limit_mps: float = 80 / 3.6
    approach_m: float = 200.0
    departure_m: float = 150.0
    wall_material: str = "concrete"
    fixtures: tuple = ()
    name: str = field(default="custom")

    def __post_init__(self) -> None:
        coeffs = tuple(float(c) for c in self.centerline)
        if len(coeffs) != 4 or not all(math.isfinite(c) for c in coeffs):
            raise ValueError(
                f"TunnelSpec.centerline must be 4 finite numbers (a0, a1, a2, a3), "
                f"got {self.centerline!r}"
            )
        object.__setattr__(self, "centerline", coeffs)
        if coeffs[0] != 0.0:
            raise ValueError(
                "TunnelSpec.centerline[0] (a0) must be 0: the tunnel frame's origin is on "
                f"the centerline at the entrance portal, got {coeffs[0]!r}"
            )
        for name in ("length_m", "radius_m", "lane_width_m", "speed_limit_mps",
                     "approach_m", "departure_m"):
            _finite_positive(name, getattr(self, name))
        if not (math.isfinite(self.center_height_m) and 0 <= self.center_height_m < self.radius_m):
            raise ValueError(
                f"TunnelSpec.center_height_m must be in [0, radius_m={self.radius_m}) so the "
                f"arc meets the road, got {self.center_height_m!r}"
            )
        if (isinstance(self.lanes, bool) or not isinstance(self.lanes, int)
                or not 1 <= self.lanes <= MAX_LANES):
            raise ValueError(f"TunnelSpec.lanes must be an integer >= 1 and <= {MAX_LANES}, "
                             f"got {self.lanes!r}")
        floor = 2 * self.floor_half_width_m
        if self.lanes * self.lane_width_m > floor + 1e-9:
            raise ValueError(
                f"TunnelSpec.lanes * lane_width_m = {self.lanes * self.lane_width_m:.3f} m is "
                f"wider than the tunnel floor at road level, 2*sqrt(R^2 - H_center^2) = "
                f"{floor:.3f} m; allowed: lane_width_m <= {floor / self.lanes:.3f}"
            )
        if self.wall_material not in WALL_MATERIALS:
            raise ValueError(
                f"TunnelSpec.wall_material must be one of {WALL_MATERIALS}, got "
                f"{self.wall_material!r}{nearest_name(str(self.wall_material), WALL_MATERIALS)}"
            )
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"TunnelSpec.name must be a non-empty string, got {self.name!r}")
        self._check_fixtures()
        # Curvature: every point of the tunnel has a unique road frame (s, n) only
        # if the radius of curvature exceeds the largest |n| inside the tunnel.
        rho = self.min_curvature_radius_m
        if rho <= 2 * self.floor_half_width_m:
            raise ValueError(
                f"TunnelSpec.centerline is too sharply curved: its smallest radius of curvature "
                f"is {rho:.1f} m; allowed: > {2 * self.floor_half_width_m:.1f} m (twice the "
                f"half-width of the floor, so lanes and the road frame stay well defined)"
            )

    def _check_fixtures(self) -> None:
        """fixtures as a tuple of Fixture (tables become Fixtures), each row inside the
        tunnel: its stations in [0, length_m], its point inside the cross-section."""
        if not isinstance(self.fixtures, (list, tuple)):
            raise ValueError(f"TunnelSpec.fixtures must be a list of fixture tables, got "
                             f"{_quoted(self.fixtures)}")
        rows, total = [], 0
        for i, f in enumerate(self.fixtures):
            where = f"fixtures[{i}]"
            if isinstance(f, dict):
                f = from_table(Fixture, f, where)
            elif not isinstance(f, Fixture):
                raise ValueError(f"TunnelSpec.{where} must be a table, got {_quoted(f)}")
            if not 0 <= f.first_m <= self.length_m:
                raise ValueError(f"TunnelSpec.{where}.first_m must be in [0, length_m = "
                                 f"{self.length_m}] (inside the tunnel), got {f.first_m}")
            z = f.height_in(self.radius_m, self.center_height_m)
            r = math.hypot(f.lateral_m, z - self.center_height_m)
            half = FIXTURE_KINDS[f.kind][2]
            if not (z > half and r + half <= self.radius_m):      # NaN fails too
                raise ValueError(
                    f"TunnelSpec.{where}: the fixture at lateral_m = {f.lateral_m}, height_m "
                    f"= {z:.2f} is outside the tunnel's cross-section (radius {self.radius_m} "
                    f"m about height {self.center_height_m} m, above the road, with its "
                    f"half-size {half} m of clearance)")
            total += int((self.length_m - f.first_m) // f.spacing_m) + 1
            rows.append(f)
        if total > MAX_FIXTURES:
            raise ValueError(f"TunnelSpec.fixtures place {total} fixtures; allowed: at most "
                             f"{MAX_FIXTURES}")
        object.__setattr__(self, "fixtures", tuple(rows))

    def fixture_points(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every fixture: (F,) station s and lateral n (road frame, m), height z (m), and
        (F,) RCS, dBsm - in the order of the rows, stations ascending in each."""
        s, n, z, rcs = [], [], [], []
        for f in self.fixtures:
            st = np.arange(f.first_m, self.length_m + 1e-9, f.spacing_m)
            s.append(st)
            n.append(np.full(len(st), f.lateral_m))
            z.append(np.full(len(st), f.height_in(self.radius_m, self.center_height_m)))
            rcs.append(np.full(len(st), f.rcs))
        if not s:
            return np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0)
        return tuple(np.concatenate(x) for x in (s, n, z, rcs))

    # -- derived constants (cached; pure functions of the fields) -------------------

    @property
    def floor_half_width_m(self) -> float:
        """Lateral offset where the cross-section arc meets the road, sqrt(R^2 - H_center^2), m."""
        return math.sqrt(self.radius_m**2 - self.center_height_m**2)

    @property
    def road_width_m(self) -> float:
        """Width of the drivable carriageway, lanes * lane_width_m, m."""
        return self.lanes * self.lane_width_m

    @property
    def arc_span_rad(self) -> float:
        """Angular span of the roof arc above the road: 2 pi - 2 arccos(H_center / R)
        (mmTunnel Eq. 2 with N = 1), radians."""
        return 2 * math.pi - 2 * math.acos(self.center_height_m / self.radius_m)

    @cached_property
    def x_end(self) -> float:
        """Tunnel-frame x of the exit portal (where the arc length reaches length_m), m."""
        from .geometry import x_of_s_cubic

        return float(x_of_s_cubic(self.centerline, np.array([self.length_m]))[0])

    @cached_property
    def min_curvature_radius_m(self) -> float:
        """Smallest radius of curvature of the centerline over the tunnel, m (inf if straight)."""
        a = self.centerline
        # Bound x_end from above by length_m (arc length >= chord in x).
        x = np.linspace(0.0, self.length_m, 2001)
        d1 = a[1] + 2 * a[2] * x + 3 * a[3] * x**2
        d2 = 2 * a[2] + 6 * a[3] * x
        kappa = np.abs(d2) / (1 + d1**2) ** 1.5
        kmax = float(kappa.max())
        return math.inf if kmax == 0 else 1.0 / kmax

    # -- serialization -----------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the fields (TOML/JSON friendly)."""
        d = dataclasses.asdict(self)
        d["centerline"] = list(self.centerline)
        # fixtures as tables, without the unset (None: the kind's) fields: TOML has no None
        d["fixtures"] = [{k: v for k, v in dataclasses.asdict(f).items() if v is not None}
                         for f in self.fixtures]
        return d

    @classmethod
    def from_dict(cls, table: dict[str, Any], where: str = "tunnel") -> "TunnelSpec":
        """Build from a dict/TOML table; an unknown key is a ValueError naming the
        key and the nearest valid one."""
        return from_table(cls, table, where, required=("length_m",))

    def to_toml(self) -> str:
        """The spec as a TOML document (floats written exactly, by repr)."""
        return tomli_w.dumps(self.to_dict())

    @classmethod
    def from_toml(cls, text: str) -> "TunnelSpec":
        """Inverse of :meth:`to_toml`. Accepts a bare table or one under ``[tunnel]``."""
        data = tomllib.loads(text)
        if set(data) == {"tunnel"} and isinstance(data["tunnel"], dict):
            data = data["tunnel"]
        return cls.from_dict(data)

    def content_hash(self) -> str:
        """sha256 (hex) of the canonical JSON of the fields: equal specs, equal hashes."""
        blob = json.dumps(self.to_dict(), sort_keys=True, allow_nan=False)
        return hashlib.sha256(blob.encode()).hexdigest()
