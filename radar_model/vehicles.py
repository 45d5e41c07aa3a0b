"""Vehicle scattering-centre templates as data: one TOML file per class.

A template (radar_model/templates/<class>.toml, format in each file's header) gives per
face (front, rear, side) a few dominant scattering centres with their position on the
face, height and share of the face's RCS, from published measurements and regulated
heights (each file cites its sources; the shares are assumptions, none being public at
76-81 GHz: docs/research/issue14/sources.md). It may also split the vehicle's occlusion
box into parts (a flatbed: the cab and a 1.3 m load bed) and declare the flat side
panels planar mirrors (box bodies; radar_model/reflectors.py).

``RadarSpec.vehicle_templates`` chooses the set: "grid" (the regular grid of centres
with the class's RCS split evenly, radar_model/scene.class_template, the model before
issue 14), "per_face" (the files shipped here), or a folder of the user's own files
(each <class>.toml replaces the shipped one of that class; the others stay).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from sumo_networks.vtypes import VEHICLE_CLASSES

from .walls import MATERIALS

#: The template sets RadarSpec.vehicle_templates names (else a folder).
BUILTIN_SETS = ("grid", "per_face")
TEMPLATE_DIR = Path(__file__).parent / "templates"
FACES = ("front", "rear", "side")
#: Shares of a face must sum to 1 within this (they are written with 2-3 decimals).
SHARE_SUM_TOL = 1e-6
#: Heights may sit this far above a part's top (rounding of the written heights), m.
HEIGHT_TOL_M = 1e-6
_CENTRE_KEYS = {"name", "u", "v", "z_m", "share"}
_BOX_KEYS = {"name", "u_from", "u_to", "top_m"}
_MIRROR_KEYS = {"u_from", "u_to", "z_from_m", "z_to_m", "material"}
_TOP_KEYS = {"total_rcs_dbsm", "box", "mirror", *FACES}


class TemplateError(ValueError):
    """A template file that cannot be used; the message names the file and field."""


@dataclass(frozen=True)
class Mirror:
    """A vehicle's flat side panels as planar mirrors: u from/to (fractions of the
    length, -0.5 rear to +0.5 front), heights z from/to (m), wall material name."""

    u_from: float
    u_to: float
    z_from_m: float
    z_to_m: float
    material: str


@dataclass(frozen=True)
class Template:
    """One class's template. centres[face] (n, 4): u, v fractions, z (m), RCS (m^2) at
    normal incidence; names[face]; boxes (B, 3): u_from, u_to fractions and top (m);
    mirror or None; source: the file."""

    vclass: str
    centres: dict
    names: dict
    boxes: np.ndarray
    mirror: Mirror | None
    source: str


def _fail(path: Path, field: str, problem: str) -> None:
    raise TemplateError(f"{path}: {field}: {problem}")


def _num(path: Path, field: str, value, lo: float | None = None,
         hi: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        _fail(path, field, f"must be a finite number, got {value!r}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        _fail(path, field, f"must be in [{lo}, {hi}], got {value!r}")
    return float(value)


def load_template(path: Path, vclass: str) -> Template:
    """The template of ``vclass`` in ``path``, validated (TemplateError naming the file
    and field otherwise): every centre inside the class's envelope box and inside one of
    its occlusion parts, shares >= 0 summing to 1 per face, a known mirror material."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise TemplateError(f"{path}: cannot read: {exc}") from None
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        _fail(path, unknown[0], f"unknown key; allowed: {', '.join(sorted(_TOP_KEYS))}")
    cls = VEHICLE_CLASSES[vclass]
    height = cls.height_m
    boxes = []
    if not isinstance(data.get("box", []), list):
        _fail(path, "box", "must be a list of [[box]] tables")
    for i, b in enumerate(data.get("box", [])):
        f = f"box[{i}]"
        if not isinstance(b, dict) or set(b) - _BOX_KEYS or not {"u_from", "u_to", "top_m"} <= set(b):
            _fail(path, f, f"needs u_from, u_to, top_m (and an optional name), got {b!r}")
        lo = _num(path, f + ".u_from", b["u_from"], -0.5, 0.5)
        hi = _num(path, f + ".u_to", b["u_to"], -0.5, 0.5)
        if hi <= lo:
            _fail(path, f + ".u_to", f"must exceed u_from = {lo}, got {hi}")
        top = _num(path, f + ".top_m", b["top_m"], 0.0, height)
        if top <= 0:
            _fail(path, f + ".top_m", f"must be > 0, got {top}")
        boxes.append((lo, hi, top))
    if not boxes:
        boxes = [(-0.5, 0.5, height)]
    boxes = np.array(boxes)
    totals = data.get("total_rcs_dbsm")
    if not isinstance(totals, dict) or set(totals) != set(FACES):
        _fail(path, "total_rcs_dbsm", f"must give front, rear and side (dBsm), got {totals!r}")
    centres, names = {}, {}
    for face in FACES:
        rows = data.get(face)
        if not isinstance(rows, list) or not rows:
            _fail(path, face, "needs at least one [[" + face + "]] centre")
        total = 10 ** (_num(path, f"total_rcs_dbsm.{face}", totals[face]) / 10)
        arr, seen = [], set()
        for i, r in enumerate(rows):
            f = f"{face}[{i}]"
            if not isinstance(r, dict) or set(r) != _CENTRE_KEYS:
                _fail(path, f, f"needs exactly {', '.join(sorted(_CENTRE_KEYS))}, got "
                      f"{sorted(r) if isinstance(r, dict) else r!r}")
            if not isinstance(r["name"], str) or not r["name"] or r["name"] in seen:
                _fail(path, f + ".name", f"must be a name unique on its face, got {r['name']!r}")
            seen.add(r["name"])
            u = _num(path, f + ".u", r["u"], -0.5, 0.5)
            v = _num(path, f + ".v", r["v"], -0.5, 0.5)
            z = _num(path, f + ".z_m", r["z_m"], 0.0, height)
            share = r["share"]
            if (isinstance(share, bool) or not isinstance(share, (int, float))
                    or not math.isfinite(share) or share <= 0):
                _fail(path, f + ".share", f"an RCS share must be a number > 0, got {share!r}")
            u_box = -u if face == "rear" else u           # fraction towards the front
            if not ((boxes[:, 0] <= u_box) & (u_box <= boxes[:, 1])
                    & (z <= boxes[:, 2] + HEIGHT_TOL_M)).any():
                _fail(path, f + ".u, .z_m", f"centre {r['name']!r} at u = {u}, z = {z} m lies "
                      "outside every occlusion part ([[box]]) of the vehicle")
            arr.append((u, v, z, float(share)))
        arr = np.array(arr)
        s = arr[:, 3].sum()
        if abs(s - 1.0) > SHARE_SUM_TOL:
            _fail(path, f"{face}[*].share", f"shares must sum to 1, got {s:.6f}")
        arr[:, 3] *= total
        arr.setflags(write=False)
        centres[face] = arr
        names[face] = tuple(str(r["name"]) for r in rows)
    mirror = None
    if "mirror" in data:
        m = data["mirror"]
        if not isinstance(m, dict) or set(m) != _MIRROR_KEYS:
            _fail(path, "mirror", f"needs exactly {', '.join(sorted(_MIRROR_KEYS))}, got {m!r}")
        if m["material"] not in MATERIALS:
            _fail(path, "mirror.material", f"unknown material {m['material']!r}; allowed: "
                  f"{', '.join(MATERIALS)}")
        lo = _num(path, "mirror.u_from", m["u_from"], -0.5, 0.5)
        hi = _num(path, "mirror.u_to", m["u_to"], -0.5, 0.5)
        z0 = _num(path, "mirror.z_from_m", m["z_from_m"], 0.0, height)
        z1 = _num(path, "mirror.z_to_m", m["z_to_m"], 0.0, height)
        if hi <= lo or z1 <= z0:
            _fail(path, "mirror", f"needs u_from < u_to and z_from_m < z_to_m, got {m!r}")
        # the panel must be the vehicle's body: inside the parts over its whole length
        edges = np.unique(np.concatenate([[lo, hi], boxes[:, :2].ravel()]))
        edges = edges[(edges >= lo) & (edges <= hi)]
        mids = 0.5 * (edges[1:] + edges[:-1])
        covered = [((boxes[:, 0] <= x) & (x <= boxes[:, 1]) & (z1 <= boxes[:, 2] + HEIGHT_TOL_M)
                    ).any() for x in mids]
        if not all(covered):
            _fail(path, "mirror", f"the panel u {lo}..{hi}, z {z0}..{z1} m is not inside the "
                  "vehicle's occlusion parts ([[box]]) everywhere")
        mirror = Mirror(lo, hi, z0, z1, str(m["material"]))
    boxes.setflags(write=False)
    return Template(vclass, centres, names, boxes, mirror, str(path))


@lru_cache(maxsize=16)
def template_set(source: str) -> dict[str, Template] | None:
    """The templates of RadarSpec.vehicle_templates ``source`` by class, or None for
    "grid". A folder's <class>.toml files replace the shipped ones (TemplateError for
    a file that names no class or fails load_template); a missing folder fails. Read
    once per process and source string (a scenario's relative folder is resolved
    against the scenario's own folder first, twin/scenario.py)."""
    if source == "grid":
        return None
    out = {c: load_template(TEMPLATE_DIR / f"{c}.toml", c) for c in VEHICLE_CLASSES}
    if source == "per_face":
        return out
    folder = Path(source)
    if not folder.is_dir():
        raise TemplateError(f"vehicle_templates must be one of {', '.join(BUILTIN_SETS)} or a "
                            f"folder of <class>.toml files, got {source!r} (no such folder)")
    for f in sorted(folder.glob("*.toml")):
        if f.stem not in VEHICLE_CLASSES:
            raise TemplateError(f"{f}: the file name must be a vehicle class "
                                f"({', '.join(VEHICLE_CLASSES)}).toml")
        out[f.stem] = load_template(f, f.stem)
    return out
