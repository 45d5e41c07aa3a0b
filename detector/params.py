"""Detector parameters: the tunnel it believes in, the radar pose, the algorithm.

Everything a tunnel operator needs to run the detector on a real radar log:
construction parameters of the tunnel, the calibrated radar pose, and the
paper's algorithm defaults (mmTunnel Section 2). Frozen dataclasses that
round-trip to TOML tables; bad values are a ValueError naming the field.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from dataclasses import dataclass, field

import tomli_w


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


def from_table(cls, table: dict, where: str, required=(), cutoff: float = HINT_CUTOFF):
    """A frozen dataclass ``cls`` from a TOML/dict table: unknown keys are a ValueError
    (:func:`check_keys`), so is a missing ``required`` key; lists become tuples
    (TOML has no tuples); the rest is ``cls``'s own validation."""
    check_keys(table, [f.name for f in dataclasses.fields(cls)], where, cutoff)
    for key in required:
        if key not in table:
            raise ValueError(f"[{where}] missing required key {key!r}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in table.items()})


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
        if not (math.isfinite(self.center_height_m) and 0 <= self.center_height_m < self.radius_m):
            raise ValueError(f"DetectorTunnel.center_height_m must be in [0, radius_m), got "
                             f"{self.center_height_m!r}")
        if not (isinstance(self.lanes, int) and self.lanes >= 1):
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
        if self.n_sectors is not None and not (isinstance(self.n_sectors, int)
                                               and self.n_sectors >= 1):
            raise ValueError(f"Algorithm.n_sectors must be an integer >= 1 or None, got "
                             f"{self.n_sectors!r}")
        if self.path_angle_deg is not None and not (0 < self.path_angle_deg < 45):
            raise ValueError(f"Algorithm.path_angle_deg must be in (0, 45) or None, got "
                             f"{self.path_angle_deg!r}")
        w = tuple(float(v) for v in self.weights)
        if len(w) != 3 or min(w) < 0:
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


@dataclass(frozen=True)
class DetectorParams:
    """Everything the detector needs: tunnel, radar, algorithm."""

    tunnel: DetectorTunnel = field(default_factory=DetectorTunnel)
    radar: DetectorRadar = field(default_factory=DetectorRadar)
    algorithm: Algorithm = field(default_factory=Algorithm)

    def to_dict(self) -> dict:
        return {"tunnel": self.tunnel.to_dict(), "radar": self.radar.to_dict(),
                "algorithm": self.algorithm.to_dict()}

    @classmethod
    def from_dict(cls, table: dict) -> "DetectorParams":
        tables = ("tunnel", "radar", "algorithm")
        for key in table:
            if key not in tables:
                raise ValueError(f"unknown table [{key}]{nearest_name(key, tables)}; "
                                 f"allowed: {', '.join(tables)}")
        return cls(DetectorTunnel.from_dict(table.get("tunnel", {})),
                   DetectorRadar.from_dict(table.get("radar", {})),
                   Algorithm.from_dict(table.get("algorithm", {})))

    def to_toml(self) -> str:
        return tomli_w.dumps(self.to_dict())

    @classmethod
    def from_toml(cls, text: str) -> "DetectorParams":
        return cls.from_dict(tomllib.loads(text))
