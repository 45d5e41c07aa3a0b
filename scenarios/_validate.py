"""The README's validation table: the twin's method-independent figures next to the
mmTunnel paper's measured ones, for both radar measurement modes (issue 13).

    python scenarios/_validate.py runs/validate                      # both modes
    python scenarios/_validate.py runs/validate --measurement array  # one mode
    python scenarios/_validate.py runs/validate --table              # only the table
    python scenarios/_validate.py runs/validate --only 'cars-*'      # some scenarios

Every library scenario (scenarios/*.toml, not those starting with "_") is run with its
``[radar] measurement`` set to the mode (the mode-dependent defaults - reference SNR,
antenna pattern, road lobing - resolved again for that mode) into
DIR/<mode>/<scenario>/ with :func:`twin.run.run`; a finished run (summary.json
present) is not run again, so the script resumes. The figures come from the run
directories only (docs/data-contract.md): summary.json and the truth and points tables.

Paper figures (/work/shared/papers/mmtunnel.txt) are pooled over its 16 controlled
scenarios (PAPER_SCENARIOS: cars, trucks, congestion, occlusion x straight, curved x
entrance, exit), TP, FP and FN summed over them (micro-averaged); the public tunnel's
(Section 4.3.1) from public-dense. Prints the table and writes DIR/validation.md and
DIR/validation.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import fnmatch
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from twin.run import run
from twin.scenario import Scenario, load
from twin.scoring import RANGE_BINS_M, prf

HERE = Path(__file__).parent
MODES = ("points", "array")
#: mmTunnel Section 3.1 "Test Scenarios": four scenarios at each of four deployments.
PAPER_SCENARIOS = tuple(f"{kind}-{tunnel}-{place}"
                        for kind in ("cars", "trucks", "congestion", "occlusion")
                        for tunnel in ("straight", "curved")
                        for place in ("entrance", "exit"))
#: The public tunnel's scenario (mmTunnel Section 4).
PUBLIC_SCENARIO = "public-dense"
#: The range bins of Pd and F1 against range: twin.scoring's (mmTunnel Fig. 16's 50 m).
BINS = tuple(f"{a}-{b}" for a, b in zip(RANGE_BINS_M[:-1], RANGE_BINS_M[1:]))
#: The RadarSpec fields whose default depends on the measurement mode (None: resolved
#: again by RadarSpec.__post_init__ for the new mode).

#: Section 3.2.4's sentence on Fig. 13(a), quoted in validation.md.
ENTRANCE_EXIT_QUOTE = (
    "\"As shown in Figure 13(a), the F1 score is 3.3% to 4.5% lower when the radar is "
    "installed at the tunnel entrance compared to the exit.\" The same paragraph then "
    "explains why the entrance is *better* (\"when the radar is installed at the tunnel "
    "entrance, vehicles move from near to far ... leading to improved overall "
    "performance\"; at the exit \"larger localization errors and less stable clustering "
    "results for distant targets\"), Fig. 13(b) gives the exit the larger spatial lag "
    "\"leading to a reduced recall rate\", and Section 3.2.8 finds \"a more pronounced "
    "drop when the radar is deployed at the tunnel exit\". This table reads \"lower\" as "
    "a slip: the entrance's F1 is 3.3 to 4.5 points HIGHER than the exit's, "
    "entrance - exit = +3.3 to +4.5 points.")


# -- running ------------------------------------------------------------------------------


def library(only: str | None = None, folder: Path = HERE) -> list[Path]:
    """The library's scenario files, sorted; ``only`` a shell pattern over their names
    ("cars-*"; a plain name matches itself)."""
    paths = sorted(p for p in folder.glob("*.toml") if not p.name.startswith("_"))
    return [p for p in paths if only is None or fnmatch.fnmatchcase(p.stem, only)]


def with_measurement(scn: Scenario, measurement: str) -> Scenario:
    """``scn`` with its radar measuring in ``measurement`` ("points" or "array") and the
    mode-dependent defaults (snr_ref_db, antenna_pattern, road_lobing) resolved again
    for that mode (RadarSpec.with_measurement)."""
    return dataclasses.replace(scn, radar_spec=scn.radar_spec.with_measurement(measurement))


def run_all(out: Path, modes=MODES, only: str | None = None,
            duration_s: float | None = None, folder: Path = HERE, seed_offset: int = 0,
            methods=None) -> list[Path]:
    """Run every library scenario (matching ``only``) in every mode of ``modes`` into
    out/<mode>/<scenario>/; a folder with a summary.json is kept (after checking that
    it was measured in that mode). ``duration_s`` shortens every scenario (smoke
    tests). ``seed_offset`` is added to every scenario's traffic and radar seeds (held-out
    runs: the same scenarios, other traffic and noise); ``methods`` replaces the
    scenarios' detector methods. Returns the run directories."""
    dirs = []
    for mode in modes:
        for path in library(only, folder):
            d = out / mode / path.stem
            dirs.append(d)
            done = d / "summary.json"
            if done.exists():
                got = json.loads(done.read_text())["radar_spec"].get("measurement", "points")
                if got != mode:
                    raise SystemExit(f"{d} holds a run measured in {got!r} mode, not {mode!r}: "
                                     f"remove it or choose another OUT_DIR")
                continue
            scn = with_measurement(load(path), mode)
            if duration_s is not None:
                scn = dataclasses.replace(scn, duration_s=float(duration_s))
            if seed_offset:
                scn = dataclasses.replace(scn, seed=scn.seed + seed_offset,
                                          radar_seed=scn.radar_seed + seed_offset)
            if methods:
                scn = dataclasses.replace(scn, methods=tuple(methods))
            t0 = time.perf_counter()
            run(scn, d)
            print(f"{mode}/{scn.name}: {scn.frames} frames in {time.perf_counter() - t0:.0f} s",
                  file=sys.stderr)
    return dirs


# -- figures of one run -------------------------------------------------------------------


def pd_by_range(truth: pd.DataFrame, points: pd.DataFrame, bins=RANGE_BINS_M) -> dict:
    """Detection probability against range, as counts: per bin [lo, hi) of the truth's
    ds (m), the vehicle-frames in the region (truth ``in_region``), those with at least
    one order-1 (direct) point of that vehicle and those with any point of it.

    Args:
        truth: truth.parquet's frame, vehicle_id, ds, in_region; points: points.parquet's
            frame, vehicle_id, order. Neither is modified.

    Returns:
        {"lo-hi": [vehicle_frames, with_direct, with_any]} for each bin.
    """
    tr = truth[truth["in_region"].to_numpy(bool)]
    veh = points[points["vehicle_id"] != ""]
    key = pd.MultiIndex.from_arrays([tr["frame"].to_numpy(), tr["vehicle_id"].to_numpy()])

    def seen(p):
        return key.isin(pd.MultiIndex.from_arrays([p["frame"].to_numpy(),
                                                   p["vehicle_id"].to_numpy()]))

    has_any = seen(veh) if len(veh) else np.zeros(len(tr), bool)
    direct = veh[veh["order"] == 1]
    has_direct = seen(direct) if len(direct) else np.zeros(len(tr), bool)
    edges = np.asarray(bins, dtype=float)
    b = np.digitize(tr["ds"].to_numpy(dtype=float), edges) - 1
    out = {}
    for i in range(len(edges) - 1):
        sel = b == i
        out[f"{bins[i]:g}-{bins[i + 1]:g}"] = [int(sel.sum()), int(has_direct[sel].sum()),
                                               int(has_any[sel].sum())]
    return out


def point_figures(points: pd.DataFrame) -> dict:
    """Counts behind ghost share and purity: all points, those of order >= 2 (ghosts),
    those of order >= 1 with a purity and the sum of their purities (purity NaN-free
    rows only; a format-1 run has no purity column: 0 and 0)."""
    order = points["order"].to_numpy()
    out = {"points": int(len(points)), "ghost_points": int((order >= 2).sum()),
           "purity_n": 0, "purity_sum": 0.0}
    if "purity" in points.columns:
        pur = points["purity"].to_numpy(dtype=float)[order >= 1]
        pur = pur[np.isfinite(pur)]
        out["purity_n"], out["purity_sum"] = int(len(pur)), float(pur.sum())
    return out


#: the summary figures kept per method
_KEEP = ("tp", "fp", "fn", "spatial_lag_m", "vehicles_detected")


def run_figures(run_dir: Path) -> dict:
    """The counts one run directory adds to the validation figures (from summary.json,
    truth.parquet and points.parquet only)."""
    d = Path(run_dir)
    summary = json.loads((d / "summary.json").read_text())
    truth = pd.read_parquet(d / "truth.parquet", columns=["frame", "vehicle_id", "ds",
                                                          "in_region", "occluded"])
    cols = ["frame", "vehicle_id", "order"]
    if "purity" in pq.read_schema(d / "points.parquet").names:
        cols.append("purity")
    points = pd.read_parquet(d / "points.parquet", columns=cols)
    methods = {m: {k: s.get(k) for k in _KEEP} | {
        "by_range": {b: {k: v[k] for k in ("tp", "fp", "fn")}
                     for b, v in s.get("by_range", {}).items()}}
        for m, s in summary["methods"].items()}
    return {"scenario": summary["scenario"], "tunnel": summary["tunnel"]["name"],
            "placement": summary["placement"],
            "measurement": summary["radar_spec"].get("measurement", "points"),
            "frames": int(summary["frames"]), "methods": methods,
            "pd": pd_by_range(truth, points),
            "pd_visible": pd_by_range(truth[~truth["occluded"].to_numpy(bool)], points),
            **point_figures(points)}


# -- pooling over runs --------------------------------------------------------------------


def micro(rows: list[dict], method: str) -> dict:
    """Precision, recall and F1 of ``method`` with TP, FP and FN summed over ``rows``
    (run_figures dicts; rows without the method are skipped)."""
    have = [r["methods"][method] for r in rows if method in r["methods"]]
    return prf(*(sum(m[k] for m in have) for k in ("tp", "fp", "fn")))


def micro_by_range(rows: list[dict], method: str) -> dict:
    """{bin: prf} of ``method``, each bin's TP, FP, FN summed over ``rows``."""
    out = {}
    for b in BINS:
        c = [r["methods"][method]["by_range"][b] for r in rows
             if method in r["methods"] and b in r["methods"][method]["by_range"]]
        out[b] = prf(*(sum(x[k] for x in c) for k in ("tp", "fp", "fn")))
    return out


def pd_pooled(rows: list[dict], key: str = "pd") -> dict:
    """{bin: {"n", "direct", "any"}} vehicle-frame counts summed over ``rows`` (their
    ``key``: "pd" all in-region vehicle-frames, "pd_visible" the unoccluded ones) and
    the shares "pd_direct", "pd_any" (NaN in an empty bin)."""
    out = {}
    for b in BINS:
        n, direct, anyp = (sum(r[key][b][i] for r in rows if b in r[key]) for i in range(3))
        out[b] = {"n": n, "direct": direct, "any": anyp,
                  "pd_direct": direct / n if n else math.nan,
                  "pd_any": anyp / n if n else math.nan}
    return out


def entrance_minus_exit(rows: list[dict], method: str = "mmtunnel") -> dict:
    """Per tunnel, F1 of ``method`` at the entrance minus F1 at the exit, each
    micro-averaged over that tunnel's runs at that placement; only tunnels with runs
    of the method at both placements."""
    have = [r for r in rows if method in r["methods"]]
    out = {}
    for tunnel in sorted({r["tunnel"] for r in have}):
        at = {p: [r for r in have if r["tunnel"] == tunnel and r["placement"] == p]
              for p in ("entrance", "exit")}
        if at["entrance"] and at["exit"]:
            out[tunnel] = micro(at["entrance"], method)["f1"] - micro(at["exit"], method)["f1"]
    return out


def lag_by_placement(rows: list[dict], method: str = "mmtunnel") -> dict:
    """Spatial lag of ``method`` per placement, m: the mean over every detected vehicle
    of the placement's runs (each run's spatial_lag_m weighted by its
    vehicles_detected); NaN when none was detected."""
    out = {}
    for place in sorted({r["placement"] for r in rows}):
        lag = n = 0.0
        for r in rows:
            m = r["methods"].get(method)
            if r["placement"] != place or m is None or not m["vehicles_detected"]:
                continue
            lag += m["spatial_lag_m"] * m["vehicles_detected"]
            n += m["vehicles_detected"]
        out[place] = lag / n if n else math.nan
    return out


def figures(rows: list[dict]) -> dict:
    """Every validation figure of one mode: the paper's over the PAPER_SCENARIOS among
    ``rows``, the public tunnel's from PUBLIC_SCENARIO."""
    paper = [r for r in rows if r["scenario"] in PAPER_SCENARIOS]
    public = [r for r in rows if r["scenario"] == PUBLIC_SCENARIO]
    frames = sum(r["frames"] for r in paper)
    pts = sum(r["points"] for r in paper)
    pur_n = sum(r["purity_n"] for r in paper)
    return {
        "paper_scenarios": len(paper),
        "raw": micro(paper, "raw"),
        "ghost_removal": micro(paper, "ghost_removal"),
        "mmtunnel": micro(paper, "mmtunnel"),
        "pd_by_range": pd_pooled(paper),
        "pd_visible_by_range": pd_pooled(paper, "pd_visible"),
        "mmtunnel_by_range": {p: micro_by_range([r for r in paper if r["placement"] == p],
                                                "mmtunnel") for p in ("entrance", "exit")},
        "entrance_minus_exit": entrance_minus_exit(paper),
        "spatial_lag_m": lag_by_placement(paper),
        "points_per_frame": pts / frames if frames else math.nan,
        "ghost_share": sum(r["ghost_points"] for r in paper) / pts if pts else math.nan,
        "purity_mean": sum(r["purity_sum"] for r in paper) / pur_n if pur_n else math.nan,
        "public": {m: micro(public, m) for m in ("raw", "ghost_removal", "mmtunnel")}
        if public else {},
    }


# -- the table ----------------------------------------------------------------------------


def _pct(x) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{100 * x:.1f} %"


def _pts(x) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{100 * x:+.1f} pts"


def _num(x, fmt=".1f", unit="") -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:{fmt}}{unit}"


def table_rows(figs: dict) -> list[dict]:
    """The table: one row per figure, {"figure", "paper", "source", mode: text}."""
    def row(figure, paper, source, get):
        r = {"figure": figure, "paper": paper, "source": source}
        for mode in MODES:
            f = figs.get(mode)
            try:
                r[mode] = get(f) if f else "not run"
            except KeyError:
                r[mode] = "-"
        return r

    fig11 = "Sec. 3.2.1, Fig. 11(a)"
    rows = [
        row("raw-point F1 (method raw), 16 scenarios micro", "68.6 %", fig11,
            lambda f: _pct(f["raw"]["f1"])),
        row("ghost-removal recall, 16 scenarios micro", "80.1 %", fig11,
            lambda f: _pct(f["ghost_removal"]["recall"])),
        row("mmtunnel F1, 16 scenarios micro (context)", "93.7 %", fig11,
            lambda f: _pct(f["mmtunnel"]["f1"])),
    ]
    for b in BINS:
        rows.append(row(f"Pd, a direct (order-1) point, ds {b} m", "not reported",
                        "no Pd in the paper",
                        lambda f, b=b: _pct(f["pd_by_range"][b]["pd_direct"])))
    for b in BINS:
        rows.append(row(f"Pd, any point of the vehicle, ds {b} m", "not reported",
                        "no Pd in the paper",
                        lambda f, b=b: _pct(f["pd_by_range"][b]["pd_any"])))
    for b in BINS:
        rows.append(row(f"Pd, a direct point, unoccluded vehicle-frames, ds {b} m",
                        "not reported", "no Pd in the paper",
                        lambda f, b=b: _pct(f["pd_visible_by_range"][b]["pd_direct"])))
    for b in BINS:
        rows.append(row(f"mmtunnel F1 at the entrance, ds {b} m", "> 94 %",
                        "Sec. 3.2.8, Fig. 16(a)",
                        lambda f, b=b: _pct(f["mmtunnel_by_range"]["entrance"][b]["f1"])))
    for b in BINS:
        rows.append(row(f"mmtunnel F1 at the exit, ds {b} m",
                        "falls with range, more than at the entrance",
                        "Sec. 3.2.8, Fig. 16(b) (no values in the text)",
                        lambda f, b=b: _pct(f["mmtunnel_by_range"]["exit"][b]["f1"])))
    for tunnel in ("straight", "curved"):
        rows.append(row(f"mmtunnel F1 entrance - exit, {tunnel} tunnel",
                        "+3.3 to +4.5 pts (entrance better; see note)",
                        "Sec. 3.2.4, Fig. 13(a)",
                        lambda f, t=tunnel: _pts(f["entrance_minus_exit"][t])))
    for place, paper in (("entrance", "~10 m"), ("exit", "~50 m")):
        rows.append(row(f"mmtunnel spatial lag, {place}", paper, "Sec. 3.2.4, Fig. 13(b)",
                        lambda f, p=place: _num(f["spatial_lag_m"][p], unit=" m")))
    rows += [
        row("points per frame", "not reported", "-",
            lambda f: _num(f["points_per_frame"])),
        row("ghost share of points (order >= 2)", "not reported", "-",
            lambda f: _pct(f["ghost_share"])),
        row("mean purity of order >= 1 points", "not reported", "-",
            lambda f: _num(f["purity_mean"], ".3f")),
    ]
    sec4 = "Sec. 4.3.1, Fig. 19"
    rows += [
        row("public tunnel: raw-point F1 (public-dense)", "69.2 %", sec4,
            lambda f: _pct(f["public"]["raw"]["f1"])),
        row("public tunnel: ghost-removal F1 (public-dense)", "81.3 %", sec4,
            lambda f: _pct(f["public"]["ghost_removal"]["f1"])),
        row("public tunnel: mmtunnel F1 (public-dense, context)", "91.5 %", sec4,
            lambda f: _pct(f["public"]["mmtunnel"]["f1"])),
    ]
    return rows


def markdown(figs: dict, runs: dict) -> str:
    """validation.md: the table, the note on Fig. 13(a) and a per-scenario table."""
    lines = ["| figure | paper | twin points | twin array | paper source |",
             "|---|---|---|---|---|"]
    for r in table_rows(figs):
        lines.append(f"| {r['figure']} | {r['paper']} | {r['points']} | {r['array']} | "
                     f"{r['source']} |")
    n = {m: f["paper_scenarios"] for m, f in figs.items()}
    lines += ["", f"Paper scenarios pooled per mode: {n} of {len(PAPER_SCENARIOS)}. Micro: TP, "
              "FP, FN summed over the scenarios. Pd: share of the in-region vehicle-frames "
              "(truth in_region; unoccluded: also not truth occluded) with at least one "
              "(direct) point of that vehicle. Spatial lag: the "
              "mean over detected vehicles.", "",
              "Note on Sec. 3.2.4: " + ENTRANCE_EXIT_QUOTE, "",
              "| mode | scenario | raw F1 | ghost-removal recall | mmtunnel F1 | points/frame "
              "| ghost share | Pd direct | Pd any |", "|---|---|---|---|---|---|---|---|---|"]
    for mode, rows in runs.items():
        for r in rows:
            p = pd_pooled([r])
            n_all = sum(v["n"] for v in p.values())
            lines.append(
                f"| {mode} | {r['scenario']} | {_pct(micro([r], 'raw')['f1'])} | "
                f"{_pct(micro([r], 'ghost_removal')['recall'])} | "
                f"{_pct(micro([r], 'mmtunnel')['f1'])} | "
                f"{_num(r['points'] / r['frames'] if r['frames'] else math.nan)} | "
                f"{_pct(r['ghost_points'] / r['points'] if r['points'] else math.nan)} | "
                f"{_pct(sum(v['direct'] for v in p.values()) / n_all if n_all else math.nan)} | "
                f"{_pct(sum(v['any'] for v in p.values()) / n_all if n_all else math.nan)} |")
    return "\n".join(lines) + "\n"


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def tables(out: Path, modes=MODES, only: str | None = None, folder: Path = HERE) -> dict:
    """Read the finished runs under ``out`` (of the library's scenarios matching
    ``only``), write out/validation.md and out/validation.json, print the markdown.
    Returns validation.json's content."""
    names = [p.stem for p in library(only, folder)]
    runs = {}
    for mode in modes:
        dirs = [out / mode / n for n in names if (out / mode / n / "summary.json").exists()]
        if dirs:
            runs[mode] = [run_figures(d) for d in dirs]
    figs = {mode: figures(rows) for mode, rows in runs.items()}
    text = markdown(figs, runs)
    result = _jsonable({"figures": figs, "rows": table_rows(figs),
                        "runs": runs, "entrance_exit_note": ENTRANCE_EXIT_QUOTE})
    (out / "validation.md").write_text(text)
    (out / "validation.json").write_text(json.dumps(result, indent=1, allow_nan=False))
    print(text, end="")
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("out", type=Path, help="OUT_DIR: runs in OUT_DIR/<mode>/<scenario>/")
    ap.add_argument("--measurement", choices=(*MODES, "both"), default="both")
    ap.add_argument("--table", action="store_true", help="only the table of finished runs")
    ap.add_argument("--only", metavar="PATTERN", help="scenario names matching a shell pattern")
    ap.add_argument("--duration-s", type=float, metavar="S",
                    help="shorten every scenario to S seconds (smoke tests)")
    ap.add_argument("--seed-offset", type=int, default=0, metavar="N",
                    help="add N to every scenario's seeds (held-out traffic and noise)")
    ap.add_argument("--methods", help="comma-separated detector methods instead of the "
                                      "scenarios' (rescore others with _rescore.py)")
    args = ap.parse_args(argv)
    modes = MODES if args.measurement == "both" else (args.measurement,)
    if not library(args.only):
        ap.error(f"--only {args.only!r} matches no library scenario")
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.table:
        run_all(args.out, modes, args.only, args.duration_s, seed_offset=args.seed_offset,
                methods=args.methods.split(",") if args.methods else None)
    tables(args.out, modes, args.only)
    return 0


if __name__ == "__main__":
    sys.exit(main())
