"""Scenario suites: run every scenario of a folder, check its [expect] bounds, write
JUnit XML for a user's CI."""

from __future__ import annotations

import fnmatch
import math
import time
import xml.etree.ElementTree as ET
from pathlib import Path

from sumo_networks.paths import PathEscapeError, confined, safe_slug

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
              overrides: dict | None = None) -> list[dict]:
    """Run every scenario (whose file name matches ``pattern``: :func:`select`); returns
    one record per scenario (name, ok, failures, time, summary). ``overrides``:
    duration_s / seed / methods for every scenario (twin.scenario.with_overrides).
    Every file is validated before the first one runs."""
    files = select(scenario_files(folder), pattern)
    scenarios = [_load(p, overrides) for p in files]    # bad input fails before any run
    check_unique_names(files, scenarios)           # JUnit case names and run folders
    dirs = run_dirs(out_dir, files, scenarios)     # slugs of distinct names can collide too
    records = []
    for path, scn, run_dir in zip(files, scenarios, dirs):
        t0 = time.perf_counter()
        try:
            summary = run(scn, run_dir, quiet=quiet)
            failures = check_expect(summary, scn.expect)
            error = None
        except KeyboardInterrupt:     # the user's Ctrl-C stops the suite
            raise
        except BaseException as exc:  # a plugin's crash or sys.exit() is a failed case
            summary, failures, error = None, [], describe(exc)
        rec = {"name": scn.name, "file": str(path), "ok": not failures and error is None,
               "failures": failures, "error": error, "seconds": time.perf_counter() - t0,
               "summary": summary}
        records.append(rec)
        status = "ok" if rec["ok"] else "FAILED"
        log(f"{status:6s} {scn.name} ({rec['seconds']:.1f} s)")
        for f in failures:
            log(f"       {f}")
        if error:
            log(f"       error: {error}")
    if junit:
        write_junit(junit, records)
    return records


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
