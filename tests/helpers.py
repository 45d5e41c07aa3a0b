"""Helpers shared by the tests: vehicle states at road-frame positions, the check
that a run directory lands atomically."""

from __future__ import annotations

import hashlib
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from sumo_networks import geometry
from sumo_networks.simulation import VEHICLE_STATE_DTYPE
from sumo_networks.vtypes import vehicle_class

#: The radar model before issue 14 (6 dB per concrete bounce, the regular grid of
#: scattering centres): the known-value tests of the image method and Mosaic Eq. 1 work
#: their values by hand for it; the physical walls and templates have their own
#: (tests/test_walls.py, tests/test_reflectors.py).
PRE14 = {"wall_reflection": "constant", "vehicle_templates": "grid"}


def vehicle(vid, vclass, spec, s, n, speed=15.0, direction=1.0):
    """One vehicle state: box centre at road frame (s, n), heading along the road."""
    c = vehicle_class(vclass)
    x, y = geometry.road_to_tunnel(spec, s, n)
    _, _, h = geometry.centerline_at_s(spec, s)
    heading = float(h) if direction > 0 else float(h) + math.pi
    return (vid, vclass, float(x), float(y), heading, speed, 0.0, c.length_m, c.width_m,
            c.height_m, 0, s, n)


def states(*rows):
    """A VEHICLE_STATE_DTYPE array of ``vehicle`` rows."""
    out = np.zeros(len(rows), VEHICLE_STATE_DTYPE)
    for i, r in enumerate(rows):
        out[i] = r
    return out


def traffic(spec, n=12, seed=0):
    """A realistic frame: n vehicles of mixed classes in both lanes, 60-340 m."""
    rng = np.random.default_rng(seed)
    classes = ["car", "car", "suv", "box_truck", "flatbed", "tractor_trailer"]
    s = np.sort(rng.uniform(60, 340, n))
    return states(*(vehicle(f"v{i}", classes[i % 6], spec, float(s[i]), [-2.0, 2.0][i % 2])
                    for i in range(n)))


def _digest(path: Path) -> str:
    """sha256 of a file, or of a folder's files (names and contents, sorted)."""
    if path.is_dir():
        h = hashlib.sha256()
        for p in sorted(path.rglob("*")):
            if p.is_file():
                h.update(str(p.relative_to(path)).encode() + b"\0" + p.read_bytes())
        return h.hexdigest()
    return hashlib.sha256(path.read_bytes()).hexdigest()


def digests(folder: Path) -> dict[str, str]:
    """sha256 of every file directly in ``folder`` and of every folder in it (a run's
    sumo/), staging folders (``.writing-*``) left out."""
    from twin.rundir import STAGING_PREFIX

    return {p.name: _digest(p) for p in sorted(folder.iterdir())
            if not p.name.startswith(STAGING_PREFIX)}


def assert_lands_atomically(monkeypatch, tmp_path, write_old, write_new, files, load=None):
    """Over a copy of the folder ``write_old`` made, run ``write_new`` and kill it just
    before its 1st, 2nd, ... rename into the folder, until it gets through. After
    every kill, the folder holds either no summary.json (and ``load`` refuses it) or
    one whole run: every file of ``files`` and all from the same run, old or new."""
    import twin.rundir as rundir

    first = tmp_path / "old"
    write_old(first)
    old = digests(first)
    assert set(old) == set(files)
    real = os.replace
    for k in range(1, len(files) + 2):
        out = tmp_path / f"kill{k}"
        shutil.copytree(first, out)
        moved, renames = {}, []

        def replace(src, dst, out=out, k=k, moved=moved, renames=renames):
            if Path(dst).parent == out:
                renames.append(Path(dst).name)
                if len(renames) == k:
                    raise OSError(f"killed before rename {k}")
                moved[Path(dst).name] = _digest(Path(src))
            real(src, dst)

        monkeypatch.setattr(rundir.os, "replace", replace)
        try:
            write_new(out)
            killed = False
        except OSError as exc:
            assert str(exc) == f"killed before rename {k}"
            killed = True
        finally:
            monkeypatch.setattr(rundir.os, "replace", real)
        assert [p.name for p in out.iterdir()              # no staging left
                if p.name.startswith(rundir.STAGING_PREFIX)] == []
        now = digests(out)
        whose = {f: "old" if h == old.get(f) else "new" if h == moved.get(f) else "?"
                 for f, h in now.items()}
        assert "?" not in whose.values(), (k, whose)
        if "summary.json" in now:
            assert set(now) == set(files) and len(set(whose.values())) == 1, (k, whose)
        elif load is not None:
            with pytest.raises(ValueError, match="no summary.json"):
                load(out)
        if not killed:
            break
    assert k == len(files) + 1 and set(whose.values()) == {"new"}, (k, whose)
    assert all(moved[f] != old[f] for f in files)        # the two runs differ in every file
