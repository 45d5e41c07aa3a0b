"""Sweep files: read, check and expand into runs (run by :mod:`twin.sweep`).

    name = "placement"
    base = "../scenarios/cars-straight-entrance.toml"   # or an inline [base] table
    methods = ["ghost_removal", "mmtunnel"]            # optional: overrides [detector]

    [[axis]]                     # a grid axis over any scenario key (dotted path)
    key = "radar.placement"
    values = ["entrance", "exit"]
    [[axis]]
    key = "seed"
    values = [1, 2, 3]

    [random]                     # optional random draws, crossed with the grid
    n = 5
    seed = 0
    [[random.axis]]
    key = "radar.height_m"
    low = 4.5
    high = 6.0                   # or choices = [...]

Every run is its base scenario with the axis values set, identified by a hash of
that resolved scenario, and checked (as a scenario) before anything runs.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import re
from pathlib import Path

import numpy as np

from .scenario import ScenarioError, from_dict, plugins_importable, read_toml

_INDEX = re.compile(r"^(\w+)\[(\d+)\]$")
#: most runs one sweep expands to: each run is one SUMO simulation (seconds to hours),
#: one runs/<id> folder and one row of results.parquet; a grid beyond that (a typo in
#: an axis, ten axes of ten values) is refused before anything is built or run
MAX_RUNS = 100_000


class SweepError(ValueError):
    """A sweep that cannot run: names the file, the key and what is allowed."""


def describe(exc: BaseException) -> str:
    """An exception as one line for a record: ``Type: message``; a SystemExit says
    it was a sys.exit() inside the run (a plugin's, not the sweep's)."""
    if isinstance(exc, SystemExit):   # sys.exit() inside the run: a plugin, not the sweep
        return f"SystemExit: sys.exit({exc.code!r}) inside the run"
    return f"{type(exc).__name__}: {exc}"


# -- spec ------------------------------------------------------------------------------


def set_key(d: dict, key: str, value) -> None:
    """Set a dotted key (``radar.placement``, ``traffic.flow[0].per_hour``) in d."""
    parts = key.split(".")
    cur = d
    for i, part in enumerate(parts):
        m = _INDEX.match(part)
        last = i == len(parts) - 1
        if m:
            name, idx = m.group(1), int(m.group(2))
            lst = cur.get(name)
            if not isinstance(lst, list) or idx >= len(lst):
                raise SweepError(f"axis key {key!r}: {name!r} has no entry [{idx}]")
            if last:
                lst[idx] = value
            else:
                cur = lst[idx]
                if not isinstance(cur, dict):
                    raise SweepError(f"axis key {key!r}: {part!r} is not a table")
        elif last:
            cur[part] = value
        else:
            cur = cur.setdefault(part, {})
            if not isinstance(cur, dict):
                raise SweepError(f"axis key {key!r}: {part!r} is not a table")


def _read_toml(path: Path, what: str) -> dict:
    """A sweep or base file as a dict; SweepError (one line naming the file) when it is
    missing, a folder, not UTF-8 or not TOML."""
    if path.is_dir():
        raise SweepError(f"{what} file {path} is a folder; give a .toml file")
    try:
        return read_toml(path, what, SweepError)
    except UnicodeDecodeError:
        raise SweepError(f"{path}: {what} file is not UTF-8 text (not TOML)") from None
    except OSError as exc:
        raise SweepError(f"{what} file {path} cannot be read: {exc.strerror or exc}") from None


def load_sweep(path: str | Path) -> dict:
    """Read a sweep file (not yet expanded: see :func:`expand`)."""
    path = Path(path)
    spec = _read_toml(path, "sweep")
    plugins_importable(path.parent)           # and beside the sweep file, and the cwd
    spec["_dir"] = str(path.parent.resolve())
    spec["_source"] = str(path)
    return spec


def is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _check_spec(spec: dict, src: str) -> None:
    """The sweep file's own keys and types (the scenarios are checked by from_dict)."""
    allowed = {"name", "base", "methods", "axis", "random", "description", "_dir", "_source"}
    for k in spec:
        if k not in allowed:
            raise SweepError(f"{src}: unknown key {k!r}; allowed: "
                             f"{', '.join(sorted(a for a in allowed if not a.startswith('_')))}")
    for k in ("name", "description"):
        if k in spec and not isinstance(spec[k], str):
            raise SweepError(f"{src}: {k!r} must be a string, got {spec[k]!r}")
    if "methods" in spec and not (isinstance(spec["methods"], list)
                                  and all(isinstance(m, str) for m in spec["methods"])):
        raise SweepError(f"{src}: 'methods' must be a list of method names (strings)")
    axes = spec.get("axis", [])
    if not (isinstance(axes, list) and all(isinstance(ax, dict) for ax in axes)):
        raise SweepError(f"{src}: 'axis' must be [[axis]] tables (key, values)")
    for i, ax in enumerate(axes):
        if "values" not in ax or ("key" not in ax and "keys" not in ax):
            raise SweepError(f"{src}: axis[{i}] needs 'key' (or 'keys') and 'values'")
        if "key" in ax and not isinstance(ax["key"], str):
            raise SweepError(f"{src}: axis[{i}].key must be a dotted key (a string)")
        if "keys" in ax and not (isinstance(ax["keys"], list) and ax["keys"]
                                 and all(isinstance(k, str) for k in ax["keys"])):
            raise SweepError(f"{src}: axis[{i}].keys must be a list of dotted keys (strings)")
        if not isinstance(ax["values"], list):
            raise SweepError(f"{src}: axis[{i}].values must be a list")
    rnd = spec.get("random")
    if rnd is None or rnd == {}:        # an empty [random] table draws nothing
        return
    if not isinstance(rnd, dict):
        raise SweepError(f"{src}: 'random' must be a table (n, seed, [[random.axis]])")
    n = rnd.get("n", 0)
    if not (is_int(n) and 0 < n <= MAX_RUNS):
        raise SweepError(f"{src}: random.n must be an integer in 1..{MAX_RUNS}, got {n!r}")
    if not is_int(rnd.get("seed", 0)):
        raise SweepError(f"{src}: random.seed must be an integer, got {rnd.get('seed')!r}")
    raxes = rnd.get("axis", [])
    if not (isinstance(raxes, list) and all(isinstance(ax, dict) for ax in raxes)):
        raise SweepError(f"{src}: 'random.axis' must be [[random.axis]] tables")
    for j, ax in enumerate(raxes):
        if not isinstance(ax.get("key"), str):
            raise SweepError(f"{src}: random.axis[{j}] needs 'key' (a dotted key)")
        if "choices" in ax:
            if not isinstance(ax["choices"], list):
                raise SweepError(f"{src}: random.axis[{j}].choices must be a list")
        elif not (is_number(ax.get("low")) and is_number(ax.get("high"))
                  and ax["low"] <= ax["high"]):
            raise SweepError(f"{src}: random.axis[{j}] ({ax['key']}) needs 'choices' or "
                             f"finite numbers low <= high")


def expand(spec: dict) -> list[dict]:
    """All runs of a sweep: [{"id", "axes": {key: value}, "scenario": dict}], validated
    (every resolved scenario goes through the scenario checks) before anything runs."""
    src = spec.get("_source", "<sweep>")
    _check_spec(spec, src)
    base = spec.get("base")
    if isinstance(base, str):
        p = Path(spec.get("_dir", ".")) / base
        plugins_importable(p.parent)          # plugins beside the base scenario
        if not p.exists():
            raise SweepError(f"{src}: base scenario not found: {p}")
        base = _read_toml(p, "base scenario")
    if not isinstance(base, dict):
        raise SweepError(f"{src}: 'base' must be a scenario file or a [base] table")
    base = copy.deepcopy(base)
    base.pop("expect", None)          # a sweep measures; the suite checks bounds
    if "methods" in spec:
        base.setdefault("detector", {})["methods"] = list(spec["methods"])
    grid = []
    for i, ax in enumerate(spec.get("axis", [])):
        if not ax["values"]:
            raise SweepError(f"{src}: axis[{i}] ({ax.get('key', ax.get('keys'))}) is empty")
        if "keys" in ax:    # several keys moved together: values are lists, one per key
            keys_i = list(ax["keys"])
            for v in ax["values"]:
                if not isinstance(v, list) or len(v) != len(keys_i):
                    raise SweepError(f"{src}: axis[{i}] values must be lists of "
                                     f"{len(keys_i)} (one per key), got {v!r}")
            grid.append((tuple(keys_i), [tuple(v) for v in ax["values"]]))
        else:
            grid.append((ax["key"], list(ax["values"])))
    rnd = spec.get("random")
    n_runs = math.prod(len(v) for _, v in grid) * (rnd["n"] if rnd else 1)
    if n_runs > MAX_RUNS:
        raise SweepError(f"{src}: the axes give {n_runs} runs; at most {MAX_RUNS} per sweep "
                         f"(split it into several sweeps)")
    draws = [{}]
    if rnd:
        rng = np.random.default_rng(rnd.get("seed", 0))
        draws = []
        for _ in range(rnd["n"]):
            d = {}
            for j, ax in enumerate(rnd.get("axis", [])):
                if "choices" in ax:
                    if not ax["choices"]:
                        raise SweepError(f"{src}: random.axis[{j}] ({ax.get('key')}) is empty")
                    d[ax["key"]] = ax["choices"][int(rng.integers(len(ax["choices"])))]
                else:
                    d[ax["key"]] = float(rng.uniform(ax["low"], ax["high"]))
            draws.append(d)
    runs = []
    keys = [k for k, _ in grid]
    for combo in itertools.product(*[v for _, v in grid]) if grid else [()]:
        for draw in draws:
            axes = {}
            for k, v in zip(keys, combo):
                axes.update(zip(k, v) if isinstance(k, tuple) else [(k, v)])
            axes |= draw
            scn = copy.deepcopy(base)
            for k, v in axes.items():
                set_key(scn, k, v)
            scn.setdefault("name", spec.get("name", "sweep"))
            rid = run_id(scn)
            scn["name"] = f"{spec.get('name', 'sweep')}-{rid[:8]}"
            try:
                from_dict(scn, source=f"{src} run {axes}")
            except ScenarioError as exc:
                raise SweepError(str(exc)) from None
            except KeyboardInterrupt:
                raise
            except BaseException as exc:   # a plugin's import raised or called sys.exit()
                raise SweepError(f"{src} run {axes}: checking the scenario raised "
                                 f"{describe(exc)} (a plugin's import?)") from None
            runs.append({"id": rid, "axes": axes, "scenario": scn})
    ids = [r["id"] for r in runs]
    if len(set(ids)) != len(ids):
        raise SweepError(f"{src}: two runs resolve to the same scenario (duplicate axis values)")
    return runs


def run_id(scenario: dict) -> str:
    """sha256 of the canonical JSON of a fully resolved scenario (name excluded)."""
    body = {k: v for k, v in scenario.items() if k != "name"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()[:16]


