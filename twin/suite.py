"""Scenario suites: run every scenario of a folder, check its [expect] bounds, write
JUnit XML for a user's CI."""

from __future__ import annotations

import fnmatch
import math
import time
import xml.etree.ElementTree as ET
from pathlib import Path

from sumo_networks.paths import PathEscapeError, confined, safe_slug

from .progress import eta
from .run import run
from .scenario import ScenarioError, load
from .sweep_spec import describe


def check_expect(summary: dict, expect: dict) -> list[str]:
    """The violated bounds of ``expect`` in ``summary`` (empty when all hold)."""
    failures = []
    methods = summary["methods"]
    for key, bounds in expect.items():
        if key == "f1_order":
            f1 = [methods[m]["f1"] for m in bounds]
            for (a, fa), (b, fb) in zip(zip(bounds, f1), zip(bounds[1:], f1[1:])):
                if fa is None or fb is None or not fa > fb:
                    failures.append(f"f1_order: F1 {a}={_fmt(fa)} is not above {b}={_fmt(fb)}")
            continue
        metric, kind = key.rsplit("_", 1)
        for m, bound in bounds.items():
            value = methods[m].get(metric)
            ok = value is not None and not (isinstance(value, float) and math.isnan(value)) and (
                value >= bound if kind == "min" else value <= bound)
            if not ok:
                rel = ">=" if kind == "min" else "<="
                failures.append(f"{metric} of {m} = {_fmt(value)}, expected {rel} {bound}")
    return failures


def _load(path: Path, overrides: dict | None = None):
    """:func:`load`; a plugin whose import raises or calls sys.exit() is bad input too."""
    try:
        return load(path, **(overrides or {}))
    except (ScenarioError, KeyboardInterrupt):
        raise
    except BaseException as exc:
        raise ScenarioError(f"{path}: loading it raised {describe(exc)} (a plugin's "
                            f"import?)") from None


def check_unique_names(files: list[Path], scenarios: list) -> None:
    """Refuse two scenarios with one name: they would share a JUnit case name and, with
    ``--out``, one run directory (the second overwriting the first)."""
    seen: dict[str, Path] = {}
    for path, scn in zip(files, scenarios):
        if scn.name in seen:
            raise ScenarioError(f"{seen[scn.name]} and {path} are both named {scn.name!r}; "
                                f"give each scenario of a suite its own name")
        seen[scn.name] = path


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.4f}"


def scenario_files(folder: str | Path) -> list[Path]:
    """The scenario files of a folder: *.toml, except names starting with '_'."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ScenarioError(f"suite folder not found: {folder}")
    files = sorted(p for p in folder.glob("*.toml") if not p.name.startswith("_"))
    if not files:
        raise ScenarioError(f"{folder}: no scenario files (*.toml)")
    return files


def select(files: list[Path], pattern: str | None) -> list[Path]:
    """The files whose name without .toml matches ``pattern``: a shell pattern when it
    holds * ? or [, else a substring; ScenarioError naming the pattern when none does."""
    if pattern is None:
        return files
    glob = any(c in pattern for c in "*?[")
    chosen = [p for p in files
              if (fnmatch.fnmatchcase(p.stem, pattern) if glob else pattern in p.stem)]
    if not chosen:
        raise ScenarioError(f"-k {pattern!r} matches none of the {len(files)} scenario files "
                            f"({', '.join(p.stem for p in files[:5])}"
                            f"{', ...' if len(files) > 5 else ''})")
    return chosen


def run_suite(folder: str | Path, junit: str | Path | None = None, out_dir=None,
              quiet: bool = True, log=print, pattern: str | None = None,
              overrides: dict | None = None, workers: int = 1) -> list[dict]:
    """Run every scenario (whose file name matches ``pattern``: :func:`select`); returns
    one record per scenario (name, ok, failures, time, summary), in file order.
    ``overrides``: duration_s / seed / methods for every scenario
    (twin.scenario.with_overrides). Every file is validated before the first one runs.
    ``workers`` > 1 runs that many scenarios at a time, each in a process of its own
    (libsumo: one simulation per process); a process that dies is that scenario's
    error, never the others'. Each finished scenario is logged with the count done and
    the ETA at the mean time per scenario so far."""
    if not (isinstance(workers, int) and not isinstance(workers, bool)
            and 1 <= workers <= MAX_WORKERS):
        raise ScenarioError(f"--workers must be an integer in 1..{MAX_WORKERS}, got {workers!r}")
    files = select(scenario_files(folder), pattern)
    scenarios = [_load(p, overrides) for p in files]    # bad input fails before any run
    check_unique_names(files, scenarios)           # JUnit case names and run folders
    dirs = run_dirs(out_dir, files, scenarios)     # slugs of distinct names can collide too
    n = len(files)
    records: list[dict | None] = [None] * n
    t0 = time.perf_counter()

    def done(i: int, rec: dict) -> None:
        records[i] = rec
        k = sum(r is not None for r in records)
        status = "ok" if rec["ok"] else "FAILED"
        left = f", ETA {eta(time.perf_counter() - t0, k, n)}" if k < n else ""
        log(f"{status:6s} {rec['name']} ({rec['seconds']:.1f} s) [{k}/{n}{left}]")
        for f in rec["failures"]:
            log(f"       {f}")
        if rec["error"]:
            log(f"       error: {rec['error']}")

    cases = [(str(p), overrides, None if d is None else str(d)) for p, d in zip(files, dirs)]
    if workers == 1 or n == 1:
        for i, (path, scn, run_dir) in enumerate(zip(files, scenarios, dirs)):
            done(i, run_case(path, scn, run_dir, quiet))
    else:
        for i, rec in _in_processes(cases, [s.name for s in scenarios], workers):
            done(i, rec)
    if junit:
        write_junit(junit, records)
    return records


#: how long a suite worker may take to exit after sending its record, s
CHILD_EXIT_S = 30.0

#: suite --workers upper bound (each is a process with a libsumo simulation, ~270 MB)
MAX_WORKERS = 64


def run_case(path: Path, scn, run_dir: Path | None, quiet: bool) -> dict:
    """One scenario of a suite: run it, check its [expect]; a plugin's crash or
    sys.exit() is a failed case (Ctrl-C still stops the suite)."""
    t0 = time.perf_counter()
    try:
        summary = run(scn, run_dir, quiet=quiet)
        failures = check_expect(summary, scn.expect)
        error = None
    except KeyboardInterrupt:     # the user's Ctrl-C stops the suite
        raise
    except BaseException as exc:  # a plugin's crash or sys.exit() is a failed case
        summary, failures, error = None, [], describe(exc)
    return {"name": scn.name, "file": str(path), "ok": not failures and error is None,
            "failures": failures, "error": error, "seconds": time.perf_counter() - t0,
            "summary": summary}


def _case_in_child(conn, path: str, overrides, run_dir: str | None, parent: int) -> None:
    """A suite worker (spawned): bound to the parent, Ctrl-C left to it; sends the
    case's record and ends."""
    import signal

    from .sweep import _die_with_parent

    _die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    scn = _load(Path(path), overrides)
    conn.send(run_case(Path(path), scn, None if run_dir is None else Path(run_dir), True))
    conn.close()


def _in_processes(cases, names: list[str], workers: int):
    """Yield (index, record) of every case as it finishes, ``workers`` processes at a
    time, one process per case; a process that ends without a record (killed, a
    segfault) is its case's error."""
    import multiprocessing
    import os
    from multiprocessing.connection import wait

    from .sweep import _death

    ctx = multiprocessing.get_context("spawn")
    pending = list(enumerate(cases))
    running: dict[int, tuple] = {}
    try:
        while pending or running:
            while pending and len(running) < workers:
                i, (path, overrides, run_dir) = pending.pop(0)
                recv, send = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_case_in_child, name="tunnel-twin-suite-worker",
                                   args=(send, path, overrides, run_dir, os.getpid()))
                proc.start()
                send.close()
                running[i] = (proc, recv, time.perf_counter())
            ready = set(wait([c for _, c, _ in running.values()]
                             + [p.sentinel for p, _, _ in running.values()]))
            for i, (proc, recv, t0) in list(running.items()):
                if recv not in ready and proc.sentinel not in ready:
                    continue
                rec = None
                try:
                    rec = recv.recv()
                except (EOFError, OSError):
                    pass
                proc.join(timeout=CHILD_EXIT_S)     # it has sent its record: it ends now,
                if proc.is_alive():                 # or (a plugin's thread?) is ended
                    proc.kill()
                    proc.join()
                recv.close()
                del running[i]
                if rec is None:
                    rec = {"name": names[i], "file": cases[i][0], "ok": False, "failures": [],
                           "error": _death(proc.exitcode), "seconds": time.perf_counter() - t0,
                           "summary": None}
                yield i, rec
    finally:                  # Ctrl-C or an error of the parent: stop every case
        for proc, recv, _ in running.values():
            proc.kill()
            proc.join()
            recv.close()


def run_dirs(out_dir, files: list[Path], scenarios) -> list[Path | None]:
    """Each scenario's run directory, OUT/<safe_slug(name)> confined under OUT (None
    without OUT); ScenarioError if two scenarios would share one (one name twice)."""
    if not out_dir:
        return [None] * len(scenarios)
    seen: dict[str, Path] = {}
    dirs = []
    for path, scn in zip(files, scenarios):
        slug = safe_slug(scn.name)
        if slug in seen:
            raise ScenarioError(f"{path}: name {scn.name!r} is also the name of {seen[slug]}; "
                                f"their run directories under {out_dir} would overwrite each "
                                f"other (give each scenario its own name)")
        seen[slug] = path
        try:
            dirs.append(confined(out_dir, slug))
        except PathEscapeError as exc:
            raise ScenarioError(f"{path}: {exc}") from None
    return dirs


def write_junit(path: str | Path, records: list[dict]) -> None:
    suite = ET.Element("testsuite", name="tunnel-twin", tests=str(len(records)),
                       failures=str(sum(bool(r["failures"]) for r in records)),
                       errors=str(sum(r["error"] is not None for r in records)),
                       time=f"{sum(r['seconds'] for r in records):.3f}")
    for r in records:
        case = ET.SubElement(suite, "testcase", classname="scenarios", name=r["name"],
                             file=r["file"], time=f"{r['seconds']:.3f}")
        if r["failures"]:
            ET.SubElement(case, "failure", message="; ".join(r["failures"])).text = \
                "\n".join(r["failures"])
        if r["error"]:
            ET.SubElement(case, "error", message=r["error"]).text = r["error"]
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    ET.ElementTree(suite).write(tmp, encoding="utf-8", xml_declaration=True)
    tmp.replace(path)
