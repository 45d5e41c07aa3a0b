"""What-if sweeps: a base scenario plus axes, run on a local process pool or on Dask.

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

Each run is identified by a hash of its fully resolved scenario. A finished run's
metrics land atomically in DIR/runs/<id>/result.json as soon as it finishes (a
failed run in error.json); a restarted sweep skips both and runs only the rest.
DIR/results.parquet (one row per run: every axis value and every metric) is
rebuilt from those files at the end, and by ``rebuild_results`` on demand.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import re
import time
import tomllib
import traceback
from pathlib import Path

import numpy as np
import pandas as pd

from .scenario import ScenarioError, from_dict, read_toml

SWEEP_FORMAT_VERSION = 1
METRICS = ("precision", "recall", "f1", "occluded_recall", "occluded_recall_reachable",
           "ghost_in_box", "spatial_lag_m", "mota", "idf1", "frames_per_s")
_INDEX = re.compile(r"^(\w+)\[(\d+)\]$")


class SweepError(ValueError):
    """A sweep that cannot run: names the file, the key and what is allowed."""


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
        elif last:
            cur[part] = value
        else:
            cur = cur.setdefault(part, {})
            if not isinstance(cur, dict):
                raise SweepError(f"axis key {key!r}: {part!r} is not a table")


def load_sweep(path: str | Path) -> dict:
    """Read a sweep file (not yet expanded: see :func:`expand`)."""
    path = Path(path)
    spec = read_toml(path, "sweep", SweepError)
    spec["_dir"] = str(path.parent.resolve())
    spec["_source"] = str(path)
    return spec


def expand(spec: dict) -> list[dict]:
    """All runs of a sweep: [{"id", "axes": {key: value}, "scenario": dict}], validated
    (every resolved scenario goes through the scenario checks) before anything runs."""
    src = spec.get("_source", "<sweep>")
    allowed = {"name", "base", "methods", "axis", "random", "description", "_dir", "_source"}
    for k in spec:
        if k not in allowed:
            raise SweepError(f"{src}: unknown key {k!r}; allowed: "
                             f"{', '.join(sorted(a for a in allowed if not a.startswith('_')))}")
    base = spec.get("base")
    if isinstance(base, str):
        p = Path(spec.get("_dir", ".")) / base
        if not p.exists():
            raise SweepError(f"{src}: base scenario not found: {p}")
        base = tomllib.loads(p.read_text())
    if not isinstance(base, dict):
        raise SweepError(f"{src}: 'base' must be a scenario file or a [base] table")
    base = copy.deepcopy(base)
    base.pop("expect", None)          # a sweep measures; the suite checks bounds
    if "methods" in spec:
        base.setdefault("detector", {})["methods"] = list(spec["methods"])
    grid = []
    for i, ax in enumerate(spec.get("axis", [])):
        if "values" not in ax or ("key" not in ax and "keys" not in ax):
            raise SweepError(f"{src}: axis[{i}] needs 'key' (or 'keys') and 'values'")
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
    draws = [{}]
    rnd = spec.get("random")
    if rnd:
        n = rnd.get("n", 0)
        if not (isinstance(n, int) and n > 0):
            raise SweepError(f"{src}: random.n must be an integer > 0")
        rng = np.random.default_rng(rnd.get("seed", 0))
        draws = []
        for _ in range(n):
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
            runs.append({"id": rid, "axes": axes, "scenario": scn})
    ids = [r["id"] for r in runs]
    if len(set(ids)) != len(ids):
        raise SweepError(f"{src}: two runs resolve to the same scenario (duplicate axis values)")
    return runs


def run_id(scenario: dict) -> str:
    """sha256 of the canonical JSON of a fully resolved scenario (name excluded)."""
    body = {k: v for k, v in scenario.items() if k != "name"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()[:16]


# -- one run (runs in a worker process) ---------------------------------------------------


def run_one(run: dict, out_dir: str) -> dict:
    """Run one scenario and write its result (or its error) atomically; returns it."""
    from .run import run as run_scenario

    d = Path(out_dir) / "runs" / run["id"]
    d.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        scn = from_dict(run["scenario"], source=f"run {run['id']}")
        summary = run_scenario(scn)
        record = {"id": run["id"], "status": "ok", "axes": run["axes"],
                  "seconds": time.perf_counter() - t0, "frames": summary["frames"],
                  "vehicle_frames_in_region": summary["truth_vehicle_frames_in_region"],
                  "methods": {m: {k: v.get(k) for k in METRICS + ("by_range", "by_count")}
                              for m, v in summary["methods"].items()}}
        name = "result.json"
    except Exception as exc:  # recorded, never stops the sweep
        record = {"id": run["id"], "status": "failed", "axes": run["axes"],
                  "seconds": time.perf_counter() - t0,
                  "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
        name = "error.json"
    tmp = d / f".{name}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(record, indent=1, allow_nan=True))
    os.replace(tmp, d / name)
    return record


# -- the sweep --------------------------------------------------------------------------


def _check_dir(out: Path, spec: dict) -> None:
    meta = out / "sweep.json"
    if meta.exists():
        try:
            old = json.loads(meta.read_text())
        except json.JSONDecodeError:
            raise SweepError(f"{out}: sweep.json is not readable; not overwriting it") from None
        if old.get("format_version") != SWEEP_FORMAT_VERSION:
            raise SweepError(f"{out} was written by an incompatible tunnel-twin sweep (format "
                             f"{old.get('format_version')!r}, this one writes "
                             f"{SWEEP_FORMAT_VERSION}); use a new folder")
    elif out.exists() and any(out.iterdir()):
        raise SweepError(f"{out} exists and is not a sweep folder; use a new folder")


def run_sweep(spec: dict, out_dir: str | Path, workers: int = 1, scheduler: str | None = None,
              dask_local: bool = False, retry_failed: bool = False, log=print) -> pd.DataFrame:
    """Run every run of ``spec`` not yet done into ``out_dir``; returns the results
    table. Executors: a local process pool (default), a Dask LocalCluster
    (``dask_local``), or the Dask scheduler at ``scheduler``."""
    runs = expand(spec)
    out = Path(out_dir)
    _check_dir(out, spec)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"format_version": SWEEP_FORMAT_VERSION, "name": spec.get("name", "sweep"),
            "source": spec.get("_source"), "runs": [{"id": r["id"], "axes": r["axes"]}
                                                    for r in runs]}
    tmp = out / ".sweep.json.tmp"
    tmp.write_text(json.dumps(meta, indent=1, default=str))
    os.replace(tmp, out / "sweep.json")
    todo = []
    for r in runs:
        d = out / "runs" / r["id"]
        if (d / "result.json").exists():
            continue
        if (d / "error.json").exists() and not retry_failed:
            continue
        todo.append(r)
    log(f"{len(runs)} runs, {len(runs) - len(todo)} already done, {len(todo)} to run")
    t0 = time.perf_counter()
    if todo:
        if scheduler or dask_local:
            _run_dask(todo, out, workers, scheduler, log)
        else:
            _run_local(todo, out, workers, log)
    log(f"done in {time.perf_counter() - t0:.1f} s")
    return rebuild_results(out)


def _report(rec: dict, k: int, n: int, log) -> None:
    status = "ok" if rec["status"] == "ok" else f"FAILED ({rec['error']})"
    log(f"[{k}/{n}] {rec['id']} {rec['axes']} {status} {rec['seconds']:.1f} s")


def _run_local(todo, out: Path, workers: int, log) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # one simulation per process (libsumo); spawn so no libsumo state is inherited
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as ex:
        futs = [ex.submit(run_one, r, str(out)) for r in todo]
        for k, f in enumerate(as_completed(futs), 1):
            _report(f.result(), k, len(todo), log)


def _run_dask(todo, out: Path, workers: int, scheduler: str | None, log) -> None:
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler:
        try:
            client = Client(scheduler, timeout="5s")
        except (OSError, TimeoutError) as exc:
            raise SweepError(f"Dask scheduler {scheduler} does not answer: {exc}") from None
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    try:
        futs = [client.submit(run_one, r, str(out), key=f"run-{r['id']}", pure=False)
                for r in todo]
        for k, f in enumerate(as_completed(futs), 1):
            _report(f.result(), k, len(todo), log)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def rebuild_results(out_dir: str | Path) -> pd.DataFrame:
    """results.parquet from the per-run files: one row per run, the axis values
    (``axis.<key>``) and every metric (``<metric>.<method>``). Written atomically."""
    out = Path(out_dir)
    meta = json.loads((out / "sweep.json").read_text())
    rows = []
    for r in meta["runs"]:
        d = out / "runs" / r["id"]
        row = {"id": r["id"], **{f"axis.{k}": v for k, v in r["axes"].items()}}
        if (d / "result.json").exists():
            rec = json.loads((d / "result.json").read_text())
            row.update(status="ok", seconds=rec["seconds"], frames=rec["frames"],
                       vehicle_frames_in_region=rec["vehicle_frames_in_region"])
            for m, v in rec["methods"].items():
                for k in METRICS:
                    x = v.get(k)
                    row[f"{k}.{m}"] = math.nan if x is None else x
        elif (d / "error.json").exists():
            rec = json.loads((d / "error.json").read_text())
            row.update(status="failed", error=rec["error"], seconds=rec["seconds"])
        else:
            row.update(status="missing")
        rows.append(row)
    df = pd.DataFrame(rows)
    tmp = out / ".results.parquet.tmp"
    df.to_parquet(tmp, index=False)
    os.replace(tmp, out / "results.parquet")
    return df
