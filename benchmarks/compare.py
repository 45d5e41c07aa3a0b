"""Benchmarks that compare commits: the working tree against a reference commit, in one
run, interleaved, with the ratio per benchmark row and a history kept in
benchmarks/history.jsonl (issue 17). `make bench` runs it.

    python benchmarks/compare.py [--ref REV] [--only twin-points,radar-array] [--rounds N]

How (the approach of airspeed velocity, asv, without its per-commit environments):
- the reference commit is checked out once into a temporary git worktree (no build:
  the packages are pure Python; numba caches its kernels per tree);
- each benchmark script runs in a subprocess with PYTHONPATH set to one tree, so it
  imports that tree's code, using *that tree's own* copy of the script (an old
  commit's benchmark knows its old API); each tree runs once first to warm caches;
- the two trees alternate for ``--rounds`` rounds; per row (matched on its identifying
  fields: benchmark, preset, measurement, methods, vehicles, ...) the best round counts,
  so a noisy machine slows a row, never speeds it;
- ratio = frames/s of the working tree over the reference (or the reference's
  ms per frame over the tree's): > 1 is faster. Machines of this kind differ about 2x
  per core: only ratios measured in one run mean anything.

The default reference is benchmarks/REFERENCE (one commit: the radar as it was before
issue 17, 3954d88), or the last git tag if that file is missing.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HISTORY = ROOT / "benchmarks" / "history.jsonl"
REFERENCE_FILE = ROOT / "benchmarks" / "REFERENCE"

#: the benchmarks compared: name -> (script, arguments); each prints JSON lines. A
#: reference commit's script that predates an option ignores it (the scripts read no
#: options before issue 17) and runs its defaults: its rows then carry no
#: "measurement", which means points mode (the only one before issue 13)
BENCHMARKS = {
    "twin-points": ("bench_twin.py", ["--measurement", "points"]),
    "twin-array": ("bench_twin.py", ["--measurement", "array"]),
    "radar-points": ("bench_radar.py", ["--measurement", "points"]),
    "radar-array": ("bench_radar.py", ["--measurement", "array"]),
    # the working tree's script on both trees' detectors, on one saved set of frames
    # (made by the working tree's radar): the same points for both
    "detector": ("bench_detector.py", ["--frames-file", "{tmp}/detector_frames.npz"]),
}
#: benchmarks run with the working tree's own script on both trees (their input must be
#: the same: the others run each tree's own script, as that commit measured itself)
CURRENT_SCRIPT = ("detector",)
#: rows of these benchmarks without a "measurement" are of points mode
POINTS_BEFORE_MEASUREMENT = ("radar_frame", "twin_loop")

#: fields that identify a row (the rest are measurements)
#: (not the templates or walls: a commit's default radar is the one it measured)
KEY_FIELDS = ("benchmark", "preset", "scenario", "measurement", "methods", "vehicles",
              "method")
#: measurements compared, and whether larger is faster
SPEEDS = {"frames_per_s": True, "ms_per_frame": False}


def default_ref() -> str:
    if REFERENCE_FILE.exists():
        return REFERENCE_FILE.read_text().split()[0]
    tag = subprocess.run(["git", "describe", "--tags", "--abbrev=0"], cwd=ROOT,
                         capture_output=True, text=True)
    if tag.returncode != 0:
        raise SystemExit("compare.py: no benchmarks/REFERENCE and no git tag; give --ref REV")
    return tag.stdout.strip()


def resolve(rev: str) -> str:
    r = subprocess.run(["git", "rev-parse", "--verify", f"{rev}^{{commit}}"], cwd=ROOT,
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"compare.py: --ref {rev!r} is not a commit of this repository")
    return r.stdout.strip()


def key(row: dict) -> str:
    row = dict(row)
    if row.get("benchmark") in POINTS_BEFORE_MEASUREMENT:
        row.setdefault("measurement", "points")
    return json.dumps({k: row[k] for k in KEY_FIELDS if k in row}, sort_keys=True)


def run_script(tree: Path, script: str, args: list[str], script_tree: Path | None = None
               ) -> list[dict]:
    """One run of a benchmark script (``script_tree``'s, default the tree's own) on
    ``tree``'s code; its JSON rows ([] if the tree has no such script)."""
    path = (script_tree or tree) / "benchmarks" / script
    if not path.exists():
        return []
    env = dict(os.environ, PYTHONPATH=str(tree))
    res = subprocess.run([sys.executable, str(path), *args], cwd=tree, env=env,
                         capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"{tree}/benchmarks/{script} {' '.join(args)} failed: "
                           f"{res.stderr.strip()[-500:]}")
    rows = []
    for line in res.stdout.splitlines():
        line = line.strip()
        if line.startswith("{"):
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                pass
    return rows


def best(rows_by_round: list[list[dict]]) -> dict[str, dict]:
    """Per row key, the fastest of the rounds."""
    out: dict[str, dict] = {}
    for rows in rows_by_round:
        for r in rows:
            k = key(r)
            speed = next((f for f in SPEEDS if f in r), None)
            if speed is None:
                out.setdefault(k, r)
                continue
            old = out.get(k)
            faster = SPEEDS[speed]
            if old is None or (r[speed] > old[speed]) == faster and r[speed] != old[speed]:
                out[k] = r
    return out


def ratio(tree_row: dict, ref_row: dict) -> float | None:
    for f, larger_faster in SPEEDS.items():
        if f in tree_row and f in ref_row and tree_row[f] and ref_row[f]:
            return (tree_row[f] / ref_row[f]) if larger_faster else (ref_row[f] / tree_row[f])
    return None


def compare(ref: str, names: list[str], rounds: int, log=print) -> list[dict]:
    ref_sha = resolve(ref)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                          text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain"], cwd=ROOT,
                                capture_output=True, text=True).stdout.strip())
    tmp = Path(tempfile.mkdtemp(prefix="tunnel-twin-ref-"))
    ref_tree = tmp / ref_sha[:10]
    subprocess.run(["git", "worktree", "add", "--detach", "--quiet", str(ref_tree), ref_sha],
                   cwd=ROOT, check=True)
    results = []
    try:
        for name in names:
            script, args = BENCHMARKS[name]
            args = [a.replace("{tmp}", str(tmp)) for a in args]
            own = ROOT if name in CURRENT_SCRIPT else None
            log(f"{name}: warming both trees")
            run_script(ROOT, script, args)
            run_script(ref_tree, script, args, own)
            mine, theirs = [], []
            for k in range(rounds):
                log(f"{name}: round {k + 1}/{rounds}")
                mine.append(run_script(ROOT, script, args))
                theirs.append(run_script(ref_tree, script, args, own))
            a, b = best(mine), best(theirs)
            for k, row in a.items():
                ref_row = b.get(k)
                r = ratio(row, ref_row) if ref_row else None
                results.append({"bench": name, "key": json.loads(k),
                                "tree": {f: row[f] for f in SPEEDS if f in row},
                                "ref": None if ref_row is None else
                                {f: ref_row[f] for f in SPEEDS if f in ref_row},
                                "ratio": None if r is None else round(r, 3)})
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(ref_tree)], cwd=ROOT,
                       check=False)
        shutil.rmtree(tmp, ignore_errors=True)
    entry = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
             "tree": head + ("+dirty" if dirty else ""), "ref": ref_sha, "rounds": rounds,
             "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                                         "platform": platform.platform()},
             "rows": results}
    with HISTORY.open("a") as f:
        f.write(json.dumps(entry) + "\n")
    return results


def table(results: list[dict]) -> str:
    lines = [f"{'benchmark':54s} {'tree':>12s} {'ref':>12s} {'ratio':>7s}"]
    for r in results:
        k = r["key"]
        label = " ".join(str(v) if not isinstance(v, list) else "+".join(map(str, v))
                         for v in k.values())
        f = next(iter(r["tree"]), None)
        tv = r["tree"].get(f) if f else None
        rv = (r["ref"] or {}).get(f) if f else None
        unit = "" if f is None else (" f/s" if f == "frames_per_s" else " ms")
        tree = "" if tv is None else f"{tv:g}{unit}"
        ref = "n/a" if rv is None else f"{rv:g}{unit}"
        x = "n/a" if r["ratio"] is None else f"{r['ratio']:.2f}x"
        lines.append(f"{label[:54]:54s} {tree:>12s} {ref:>12s} {x:>7s}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ref", help="the reference commit (default: benchmarks/REFERENCE, "
                                 "else the last tag)")
    p.add_argument("--only", help=f"comma-separated benchmarks ({', '.join(BENCHMARKS)}; "
                                  f"default all)")
    p.add_argument("--rounds", type=int, default=2, help="interleaved rounds per tree (2)")
    args = p.parse_args(argv)
    names = list(BENCHMARKS) if not args.only else [n.strip() for n in args.only.split(",")]
    bad = [n for n in names if n not in BENCHMARKS]
    if bad:
        raise SystemExit(f"compare.py: --only {bad[0]!r} is not a benchmark; allowed: "
                         f"{', '.join(BENCHMARKS)}")
    if args.rounds < 1:
        raise SystemExit(f"compare.py: --rounds must be >= 1, got {args.rounds}")
    results = compare(args.ref or default_ref(), names, args.rounds,
                      log=lambda m: print(m, file=sys.stderr, flush=True))
    print(table(results))
    print(f"\nhistory: {HISTORY.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
