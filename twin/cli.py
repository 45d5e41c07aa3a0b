"""The ``tunnel-twin`` command line.

Subcommands: ``demo`` (build the three presets and run 60 s of traffic in each),
``presets`` (the tunnel presets as TOML), ``network`` (build a preset's or a TOML
file's SUMO network and print its path), ``run`` (a scenario's run directory),
``compare`` (run a scenario and print the method table), ``gui`` (sumo-gui on a run
directory's SUMO files), ``budget`` (the
headroom of ghost correction: truth-assisted oracles per stage), ``suite`` (every scenario
of a folder against its [expect] bounds), ``plot`` (PNGs and a replay of a run
directory), ``replay`` (a 3D Rerun recording of a run directory),
``sweep`` and ``report`` (what-if sweeps and their tables with
confidence intervals), ``coverage`` (coverage maps of radar poses), ``model`` (the
detector's segmented tunnel model as JSON) and ``detect`` (a detector method on a
recorded points table).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from sumo_networks import (Demand, Flow, TunnelSpec, build_network, cars, occlusion, preset,
                           preset_names, public_dense)
from sumo_networks.simulation import Simulation

#: The paper's sensing stretch, metres from the radar along the road (mmTunnel 3.1).
SENSING_RANGE_M = (50.0, 350.0)


def load_tunnel(arg: str) -> TunnelSpec:
    """A preset name or the path of a TOML file holding a TunnelSpec table."""
    path = Path(arg)
    if path.suffix == ".toml" or path.exists():
        if not path.exists():
            raise SystemExit(f"tunnel file not found: {path}")
        try:
            return TunnelSpec.from_toml(path.read_text())
        except ValueError as exc:
            raise SystemExit(f"{path}: {exc}") from None
    try:
        return preset(arg)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None


def demo_demands() -> dict[str, Demand]:
    """The demo's traffic: Occlusion with background flows in the straight tunnel,
    Cars plus light flows in the curved one, dense congested traffic in the public one."""
    background = (Flow("car", 300.0, begin_s=5.0), Flow("box_truck", 40.0, begin_s=5.0))
    return {
        "straight": Demand(vehicles=occlusion("entrance"), flows=background),
        "curved": Demand(vehicles=cars(2), flows=background),
        "public": public_dense(),
    }


def cmd_demo(args: argparse.Namespace) -> int:
    lo, hi = SENSING_RANGE_M
    rows = []
    for name, demand in demo_demands().items():
        spec = preset(name)
        t0 = time.perf_counter()
        net = build_network(spec)
        t_net = time.perf_counter() - t0
        t0 = time.perf_counter()
        max_in_range, vehicle_steps, seen = 0, 0, set()
        with Simulation(net, demand, seed=args.seed, duration_s=args.duration) as sim:
            for _, st in sim.run():
                in_range = (st["s"] >= lo) & (st["s"] <= hi)
                max_in_range = max(max_in_range, int(in_range.sum()))
                vehicle_steps += len(st)
                seen.update(st["id"].tolist())
        stats = sim.stats()        # after close: SUMO writes its warnings log then
        wall = time.perf_counter() - t0
        rows.append(dict(
            preset=name, length_m=spec.length_m, vehicles=len(seen),
            max_in_sensing_range=max_in_range,
            flow_asked_per_hour=round(stats["flow_asked_per_hour"]),
            flow_achieved_per_hour=round(stats["flow_achieved_per_hour"]),
            teleports=stats["teleports"], collisions=stats["collisions"],
            emergency_braking=stats["warnings_emergency_braking"],
            network_build_s=round(t_net, 3), sumo_s=round(wall, 3),
            us_per_vehicle_step=round(1e6 * wall / max(vehicle_steps, 1), 1),
            net_file=str(net.net_file),
        ))
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"tunnel-twin demo: {args.duration:.0f} s of SUMO traffic per preset, seed {args.seed}")
    print(f"(vehicles in the sensing stretch = box centre {lo:.0f}-{hi:.0f} m from the entrance)\n")
    cols = ["preset", "length_m", "vehicles", "max_in_sensing_range", "flow_asked_per_hour",
            "flow_achieved_per_hour", "teleports", "collisions", "emergency_braking",
            "us_per_vehicle_step"]
    heads = ["preset", "length m", "vehicles", "max in range", "asked veh/h", "achieved veh/h",
             "teleports", "collisions", "emerg. brake", "us/veh-step"]
    widths = [max(len(h), *(len(str(r[c])) for r in rows)) for h, c in zip(heads, cols)]
    print("  ".join(h.ljust(w) for h, w in zip(heads, widths)))
    for r in rows:
        print("  ".join(str(r[c]).ljust(w) for c, w in zip(cols, widths)))
    print("\nnetworks:", *(r["net_file"] for r in rows), sep="\n  ")
    return 0


def cmd_presets(args: argparse.Namespace) -> int:
    for name in preset_names():
        print(f"[{name}]")
        print(preset(name).to_toml())
    return 0


def cmd_network(args: argparse.Namespace) -> int:
    spec = load_tunnel(args.tunnel)
    print(build_network(spec).net_file)
    return 0


def load_detector_tunnel(arg: str):
    """A preset name, a TOML TunnelSpec (has length_m) or a TOML DetectorTunnel table
    (optionally under [tunnel]) -> DetectorTunnel."""
    import tomllib

    from detector import DetectorTunnel
    from twin.bridge import detector_tunnel

    path = Path(arg)
    if not path.exists() and path.suffix != ".toml":
        return detector_tunnel(load_tunnel(arg))
    if not path.exists():
        raise SystemExit(f"tunnel file not found: {path}")
    try:
        data = tomllib.loads(path.read_text())
        if set(data) == {"tunnel"}:
            data = data["tunnel"]
        if "length_m" in data:
            return detector_tunnel(TunnelSpec.from_dict(data))
        return DetectorTunnel.from_dict(data)
    except (ValueError, tomllib.TOMLDecodeError) as exc:
        raise SystemExit(f"{path}: {exc}") from None


def cmd_model(args: argparse.Namespace) -> int:
    from detector import Algorithm, build_model

    tunnel = load_detector_tunnel(args.tunnel)
    algo = Algorithm(range_res_m=args.range_res, l_max_m=args.l_max)
    print(json.dumps(build_model(tunnel, algo).to_json(), indent=2))
    return 0


def cmd_detect(args: argparse.Namespace) -> int:
    import tomllib

    from detector import Algorithm, DetectorParams, DetectorRadar, Plus
    from detector.params import nearest_name
    from twin.detect import detect_log
    from twin.plugins import check_plugin
    from twin.scenario import ScenarioError, load_plugin, plugins_importable

    # the tables a --params file may hold
    PARAMS_TABLES = ("algorithm", "plus")

    def fail(msg) -> SystemExit:
        # one line, whatever the library's message looks like (parser errors have newlines)
        return SystemExit("tunnel-twin detect: " + " ".join(str(msg).split()))

    def text_of(option: str, arg: str) -> str:
        path = Path(arg)
        if not path.exists():
            raise fail(f"{option} {path}: file not found")
        if path.is_dir():
            raise fail(f"{option} {path} is a folder, not a TOML file")
        try:
            return path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise fail(f"{option} {path}: not UTF-8 text (a TOML file is UTF-8)") from None
        except OSError as exc:
            raise fail(f"{option} {path}: cannot read it ({exc.strerror})") from None

    def table_of(option: str, arg: str, key: str) -> dict:
        try:
            data = tomllib.loads(text_of(option, arg))
        except tomllib.TOMLDecodeError as exc:
            raise fail(f"{option} {arg}: not valid TOML: {exc}") from None
        tbl = data.get(key, data) if key == "radar" else data.get(key, {})
        if not isinstance(tbl, dict):
            raise fail(f"{option} {arg}: {key} must be a table, got {tbl!r}")
        return tbl

    if Path(args.tunnel).exists():
        text_of("--tunnel", args.tunnel)    # a folder, unreadable or not UTF-8: one line
    try:
        tunnel = load_detector_tunnel(args.tunnel)
    except SystemExit as exc:
        raise fail(f"--tunnel {exc}") from None
    except OSError as exc:
        raise fail(f"--tunnel {args.tunnel}: {exc}") from None
    radar_tbl = table_of("--radar", args.radar, "radar")
    plugins = tuple(args.plugin or ())
    plugins_importable()                  # the working directory, after installed packages
    for spec in plugins:
        try:
            load_plugin(spec, "--plugin")
        except ScenarioError as exc:
            raise fail(str(exc).replace("--plugin: [detector] plugin", "--plugin")) from None
    algo_tbl, plus_tbl = {}, {}
    if args.params:
        try:
            data = tomllib.loads(text_of("--params", args.params))
        except tomllib.TOMLDecodeError as exc:
            raise fail(f"--params {args.params}: not valid TOML: {exc}") from None
        for key in data:
            if key not in PARAMS_TABLES and not isinstance(data[key], dict):
                raise fail(f"--params {args.params}: {key!r} must be inside a table: "
                           f"{', '.join(f'[{t}]' for t in PARAMS_TABLES)}")
            if key not in PARAMS_TABLES:
                raise fail(f"--params {args.params}: unknown table [{key}]"
                           f"{nearest_name(key, PARAMS_TABLES)}; allowed: "
                           f"{', '.join(PARAMS_TABLES)}")
        for key in PARAMS_TABLES:
            if not isinstance(data.get(key, {}), dict):
                raise fail(f"--params {args.params}: {key} must be a table, got "
                           f"{data[key]!r}")
        algo_tbl, plus_tbl = data.get("algorithm", {}), data.get("plus", {})
    if "yaw" not in radar_tbl:
        # a default of 0 would be silently wrong for every radar not looking along +x
        # (an exit radar looks back along the road: yaw = pi)
        raise fail(f"--radar {args.radar}: yaw is required (rad, counter-clockwise from +x; "
                   f"0 looks along +x, into the tunnel from the entrance; an exit radar "
                   f"looking back has pi)")
    try:
        radar = DetectorRadar.from_dict(radar_tbl)
        params = DetectorParams(tunnel, radar, Algorithm.from_dict(algo_tbl),
                                Plus.from_dict(plus_tbl))
        for spec in plugins:      # a bad return fails here, before the log is read
            check_plugin(spec, params)
        summary = detect_log(args.points, params, args.method, args.out, args.frames,
                             plugins=plugins)
    except (ValueError, OSError) as exc:
        raise fail(exc) from None
    if not args.quiet:
        print(json.dumps(summary, indent=2))
    if not args.no_plot:
        from twin.plots import bird_eye, log_scene

        path = bird_eye(args.out, log_scene(args.out), None)   # plot's default method
        if not args.quiet:
            print(f"written: {path}", file=sys.stderr)
    return 0


def _table(summary: dict) -> str:
    cols = ("precision", "recall", "f1", "occluded_recall", "occluded_recall_reachable",
            "ghost_in_box", "mota", "idf1", "frames_per_s")
    heads = ("precision", "recall", "F1", "occl. recall", "occl. w/ path", "ghost in box",
             "MOTA", "IDF1", "frames/s")
    head = f"{'method':16s}" + "".join(f"{h:>14s}" for h in heads)
    lines = [head]
    for m, v in summary["methods"].items():
        cells = []
        for c in cols:
            x = v.get(c)
            cells.append(f"{'n/a':>14s}" if x is None else
                         (f"{x:14.0f}" if c == "frames_per_s" else f"{x:14.3f}"))
        lines.append(f"{m:16s}" + "".join(cells))
    return "\n".join(lines)


def _load_scenario(path: str, args: argparse.Namespace | None = None):
    from twin.scenario import ScenarioError, load

    try:
        return load(path, **_overrides(args)) if args is not None else load(path)
    except ScenarioError as exc:
        raise SystemExit(f"tunnel-twin: {exc}") from None


def _method_list(text: str | None, cmd: str) -> list[str] | None:
    """A --methods value, ``raw,mmtunnel``, as its names (None when not given). An empty
    name (``raw,``, ``,``, ``""``) is a one-line error: a typo, never "no method"."""
    if text is None:
        return None
    names = [m.strip() for m in text.split(",")]
    if not all(names):
        raise SystemExit(f"tunnel-twin {cmd}: --methods {text!r} has an empty name; give method "
                         f"names separated by commas, e.g. raw,mmtunnel")
    return names


def _overrides(args: argparse.Namespace) -> dict:
    """The --duration / --seed / --methods a command was given (None where not)."""
    return {"duration_s": getattr(args, "duration", None), "seed": getattr(args, "seed", None),
            "methods": _method_list(getattr(args, "methods", None), args.command)}


def _run_checked(cmd: str, scn, out: Path, quiet: bool) -> dict:
    """twin.run.run, a vehicle SUMO dropped as the one-line error of ``cmd``, and a
    note (stderr) naming scripted vehicles still waiting to be inserted at the end."""
    from sumo_networks.simulation import VehicleLostError
    from twin.plugins import PluginCheckError
    from twin.run import run

    try:
        summary = run(scn, out, quiet=quiet)
    except VehicleLostError as exc:   # the run went wrong, not its input: a crash
        raise _exit(EXIT_CRASHED, f"tunnel-twin {cmd}: {exc}") from None
    except PluginCheckError as exc:   # a plugin failed on the test frames: bad input
        raise SystemExit(f"tunnel-twin {cmd}: {exc}") from None
    sumo = summary.get("sumo", {})
    if sumo.get("scripted_not_departed") and not quiet:
        ids = sumo["scripted_not_departed_ids"]
        more = ", ..." if sumo["scripted_not_departed"] > len(ids) else ""
        print(f"note: {sumo['scripted_not_departed']} scripted vehicle(s) were still waiting "
              f"to be inserted at the end: {', '.join(ids[:5])}{more}", file=sys.stderr)
    if not summary.get("truth_vehicle_frames_in_region"):
        near, far = scn.algorithm.sensing_m
        print(f"warning: no vehicle reached the sensing region ({near:g}-{far:g} m from the "
              f"radar) in {scn.duration_s:g} s: duration too short? Vehicles enter "
              f"{scn.tunnel.approach_m:g} m before the entrance portal; every F1 is n/a",
              file=sys.stderr)
    return summary


def _check_out(cmd: str, out: Path, force: bool) -> bool:
    from twin.rundir import OutDirError, check_out

    try:
        return check_out(out, force)
    except OutDirError as exc:
        raise SystemExit(f"tunnel-twin {cmd}: {exc}") from None


def _check_folder(cmd: str, out: Path) -> None:
    from twin.rundir import OutDirError, check_folder

    try:
        check_folder(out)
    except OutDirError as exc:
        raise SystemExit(f"tunnel-twin {cmd}: {exc}") from None


def _gui_error(cmd: str, exc) -> SystemExit:
    return SystemExit(f"tunnel-twin {cmd}: {exc}")


def cmd_run(args: argparse.Namespace) -> int:
    from twin.sumo_gui import GuiError, check_display, open_gui

    scn = _load_scenario(args.scenario, args)
    _check_out("run", Path(args.out), args.force)     # before any network is built
    if args.gui:
        try:
            check_display()                           # before the run, not after it
        except GuiError as exc:
            raise _gui_error("run", exc) from None
    summary = _run_checked("run", scn, Path(args.out), args.quiet)
    if args.plots:
        from twin.plots import plot_run
        plot_run(args.out, gif=True)
        from twin.replay import record
        record(args.out)                          # RUN_DIR/replay.rrd
    if not args.quiet:
        print(_table(summary))
        print(f"\nrun directory: {args.out}")
    if args.gui:
        try:
            return open_gui(Path(args.out))
        except GuiError as exc:
            raise _gui_error("run", exc) from None
    return 0


#: the screenshot formats sumo-gui writes by the file's extension
SHOT_TYPES = (".png", ".jpg", ".svg")


def cmd_gui(args: argparse.Namespace) -> int:
    from twin.sumo_gui import GuiError, open_gui, sumo_folder

    try:
        sumo_folder(Path(args.run_dir))
        if args.at is not None and args.snapshot is None:
            raise GuiError("--at needs --snapshot (the time of the screenshot, s)")
        if args.at is not None and not (math.isfinite(args.at) and args.at >= 0):
            raise GuiError(f"--at must be a time >= 0 s, got {args.at:g}")
        if args.snapshot is not None and Path(args.snapshot).suffix.lower() not in SHOT_TYPES:
            raise GuiError(f"--snapshot {args.snapshot}: allowed file types "
                           f"{', '.join(SHOT_TYPES)} (sumo-gui's screenshot formats)")
        if args.snapshot is not None and not Path(args.snapshot).resolve().parent.is_dir():
            raise GuiError(f"--snapshot {args.snapshot}: its folder does not exist")
        if args.at is not None:
            duration = json.loads((Path(args.run_dir) / "summary.json").read_text())[
                "duration_s"]
            if args.at > duration:
                raise GuiError(f"--at {args.at:g} s is after the run's end ({duration:g} s)")
        return open_gui(Path(args.run_dir), snapshot=args.snapshot, at_s=args.at)
    except GuiError as exc:
        raise _gui_error("gui", exc) from None


def cmd_compare(args: argparse.Namespace) -> int:
    from sumo_networks.paths import PathEscapeError, confined, safe_slug
    from twin.plots import method_bars

    scn = _load_scenario(args.scenario, args)
    try:  # the default folder is named by the file's contents: slugged, kept under runs/
        out = Path(args.out) if args.out else confined("runs", safe_slug(scn.name))
    except PathEscapeError as exc:
        raise SystemExit(f"tunnel-twin compare: {exc}") from None
    # compare re-runs into its folder by design (make demo): an earlier run is
    # replaced, and said so; a file or a folder of other files is refused
    replaced = _check_out("compare", out, force=True)
    summary = _run_checked("compare", scn, out, args.quiet or args.json)
    table = _table(summary)
    (out / "methods.txt").write_text(table + "\n")
    method_bars(out, summary)
    if args.json:
        from twin.sweep import METRICS     # what a sweep records of every method

        keys = METRICS + ("tp", "fp", "fn")
        print(json.dumps({"scenario": scn.name, "run_directory": str(out),
                          "frames": summary["frames"],
                          "methods": {m: {k: v.get(k) for k in keys}
                                      for m, v in summary["methods"].items()}}, indent=2))
        return 0
    if replaced:
        print(f"replaced the earlier run in {out}")
    print(f"{scn.name}: {summary['frames']} frames, "
          f"{summary['truth_vehicle_frames_in_region']} vehicle-frames in range "
          f"({summary['occluded_vehicle_frames_in_region']} occluded)\n")
    print(table)
    print(f"\nsaved: {out / 'methods.txt'}, {out / 'methods.png'}")
    return 0


def cmd_budget(args: argparse.Namespace) -> int:
    from twin.budget import format_budget, run_budget

    scn = _load_scenario(args.scenario)
    if args.out:
        _check_out("budget", Path(args.out), False)     # before any network is built
    b = run_budget(scn, args.out, quiet=args.quiet or args.json)
    if args.json:
        print(json.dumps(b, indent=2))
    else:
        print(f"{scn.name} ({scn.placement}): error budget of ghost correction, "
              f"{scn.frames} frames\n")
        print(format_budget(b))
    return 0


def cmd_suite(args: argparse.Namespace) -> int:
    from twin.scenario import ScenarioError
    from twin.suite import run_suite

    if args.out:
        _check_folder("suite", Path(args.out))
    try:
        records = run_suite(args.folder, junit=args.junit, out_dir=args.out, quiet=args.quiet,
                            log=(lambda *_: None) if args.quiet else print,
                            pattern=args.pattern, overrides=_overrides(args),
                            workers=args.workers)
    except ScenarioError as exc:
        raise SystemExit(f"tunnel-twin suite: {exc}") from None
    bad = [r for r in records if not r["ok"]]
    print(f"{len(records) - len(bad)} passed, {len(bad)} failed")
    return EXIT_CHECKS_FAILED if bad else EXIT_OK


def cmd_plot(args: argparse.Namespace) -> int:
    from twin.plots import plot_run

    if args.max_s is not None and not args.max_s > 0:     # NaN too
        raise SystemExit(f"tunnel-twin plot: --max-s must be > 0 seconds, got {args.max_s:g}")
    try:
        paths = plot_run(args.run_dir, gif=not args.no_gif, method=args.method,
                         max_s=args.max_s)
    except ValueError as exc:
        raise SystemExit(f"tunnel-twin plot: {' '.join(str(exc).split())}") from None
    print("\n".join(str(p) for p in paths))
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from twin.replay import ReplayError, record

    try:
        path = record(args.run_dir, args.out, methods=_method_list(args.methods, "replay"),
                      max_s=args.max_s)
    except ReplayError as exc:          # bad input; anything else is a crash (exit 3)
        raise SystemExit(f"tunnel-twin replay: {exc}") from None
    print(f"written: {path}")
    print(f"open it with: rerun {path}  (the Rerun viewer, installed with rerun-sdk; it needs "
          f"a display: on a headless machine copy the file)")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from twin.scenario import ScenarioError
    from twin.sweep import SweepError, load_sweep, rebuild_results, run_sweep

    log = (lambda *_: None) if args.quiet else print
    try:
        if args.rebuild:
            df = rebuild_results(args.out)
        else:
            df = run_sweep(load_sweep(args.sweep), args.out, workers=args.workers,
                           scheduler=args.scheduler, dask_local=args.dask,
                           retry_failed=args.retry_failed, log=log)
    except (SweepError, ScenarioError) as exc:
        raise SystemExit(f"tunnel-twin sweep: {exc}") from None
    counts = df["status"].value_counts().to_dict()
    print(f"results: {Path(args.out) / 'results.parquet'} ({counts})")
    return EXIT_OK if counts.get("failed", 0) == 0 else EXIT_CHECKS_FAILED


def cmd_report(args: argparse.Namespace) -> int:
    from twin.report import make_report

    try:
        path = make_report(args.sweep_dir)
    except (ValueError, FileNotFoundError) as exc:
        raise SystemExit(f"tunnel-twin report: {exc}") from None
    print(path.read_text())
    print(f"written: {path.parent}")
    return 0


def cmd_coverage(args: argparse.Namespace) -> int:
    from twin.coverage import compare_poses

    scn = _load_scenario(args.scenario)
    poses = [p.strip() for p in args.poses.split(",") if p.strip()]
    try:
        table = compare_poses(scn, poses, args.out, truck_gap_m=args.truck_gap,
                              height_m=args.height)
    except ValueError as exc:
        raise SystemExit(f"tunnel-twin coverage: {exc}") from None
    print(table.to_string(index=False))
    print(f"written: {Path(args.out) / 'coverage.png'}, coverage.csv, coverage.md")
    return 0


def _version() -> str:
    """The installed package's version (pyproject.toml)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("tunnel-twin")
    except PackageNotFoundError:          # run from a source tree that was never installed
        return "unknown (not installed)"


def _what_if_options(parser) -> None:
    """--duration, --seed, --methods: a scenario's figures changed for this run only."""
    parser.add_argument("--duration", type=float, metavar="S",
                        help="simulated seconds instead of the scenario's duration_s")
    parser.add_argument("--seed", type=int, metavar="N",
                        help="traffic seed instead of the scenario's (the radar's too, "
                             "unless its [radar] seed is set)")
    parser.add_argument("--methods", metavar="LIST",
                        help="comma-separated detector methods instead of [detector] methods, "
                             "e.g. raw,mmtunnel (plugins still run)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tunnel-twin", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"tunnel-twin {_version()}")
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="build the three preset networks and run traffic in each")
    d.add_argument("--duration", type=float, default=60.0, help="seconds per preset (60)")
    d.add_argument("--seed", type=int, default=1, help="SUMO's seed (1)")
    d.add_argument("--json", action="store_true", help="print the summary as JSON")
    d.set_defaults(func=cmd_demo)
    s = sub.add_parser("presets", help="print the tunnel presets as TOML")
    s.set_defaults(func=cmd_presets)
    n = sub.add_parser("network", help="build (or reuse) a SUMO network, print its path")
    n.add_argument("tunnel", help="a preset name or a TOML file with a TunnelSpec table")
    n.set_defaults(func=cmd_network)
    r = sub.add_parser("run", help="run a scenario, write its run directory")
    r.add_argument("scenario", help="the scenario's TOML file")
    r.add_argument("--out", required=True, help="the run directory to write")
    r.add_argument("--plots", action="store_true",
                   help="also write the plots, the replay GIF and the 3D replay (replay.rrd)")
    r.add_argument("--gui", action="store_true",
                   help="then open sumo-gui on the run's sumo/run.sumocfg (needs a display)")
    r.add_argument("--force", action="store_true",
                   help="replace the run already in --out (never other files)")
    _what_if_options(r)
    r.add_argument("--quiet", action="store_true", help="no progress, no method table")
    r.set_defaults(func=cmd_run)
    g = sub.add_parser("gui", help="sumo-gui on a run directory's sumo/run.sumocfg")
    g.add_argument("run_dir", help="a run directory written by tunnel-twin run or compare")
    g.add_argument("--snapshot", help="save the view to this PNG file and quit (for "
                   "xvfb-run on a machine without a screen)")
    g.add_argument("--at", type=float, help="simulation time of the --snapshot, s (0)")
    g.set_defaults(func=cmd_gui)
    c = sub.add_parser("compare", help="run a scenario and print/save the method table")
    c.add_argument("scenario", help="the scenario's TOML file")
    c.add_argument("--out", help="run directory (default runs/NAME)")
    c.add_argument("--json", action="store_true",
                   help="print the methods' figures as JSON instead of the table")
    _what_if_options(c)
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=cmd_compare)
    bu = sub.add_parser("budget", help="headroom of ghost correction: oracles per stage")
    bu.add_argument("scenario", help="the scenario's TOML file")
    bu.add_argument("--json", action="store_true", help="print the budget as JSON")
    bu.add_argument("--out", help="also keep the run directory here")
    bu.add_argument("--quiet", action="store_true", help="no progress bar")
    bu.set_defaults(func=cmd_budget)
    su = sub.add_parser("suite", help="run every scenario of a folder, check [expect]")
    su.add_argument("folder", help="a folder of scenario files (*.toml, not _*.toml)")
    su.add_argument("--junit", help="write JUnit XML here")
    su.add_argument("--out", help="keep each run directory under this folder")
    su.add_argument("-k", dest="pattern", metavar="PATTERN",
                    help="only the scenarios whose file name (without .toml) matches: a shell "
                         "pattern (cars-*) or, without * ? [, a substring")
    su.add_argument("--workers", type=int, default=1,
                    help="scenarios run at a time, each in its own process (1)")
    _what_if_options(su)
    su.add_argument("--quiet", action="store_true", help="no progress, one line per scenario")
    su.set_defaults(func=cmd_suite)
    pl = sub.add_parser("plot", help="plots (PNG) and a replay (GIF) of a run directory "
                                     "or a detect output")
    pl.add_argument("run_dir", help="a run directory (tunnel-twin run --out) or a detect "
                                    "output (tunnel-twin detect --out)")
    pl.add_argument("--no-gif", action="store_true", help="no replay.gif (the slow part)")
    pl.add_argument("--method", metavar="M",
                    help="the method whose labels and tracks the bird's-eye view and the "
                         "replay show (default: mmtunnel if it ran, else the first)")
    pl.add_argument("--max-s", type=float, default=60.0, metavar="S",
                    help="replay the first S simulated seconds (60; a longer run is cut "
                         "with a note on stderr)")
    pl.set_defaults(func=cmd_plot)
    rpl = sub.add_parser("replay", help="a scrubbable 3D replay of a run directory: a Rerun "
                                        "recording (.rrd)")
    rpl.add_argument("run_dir", help="a run directory (tunnel-twin run --out)")
    rpl.add_argument("--out", metavar="PATH",
                     help="the .rrd file to write, in an existing folder (default "
                          "RUN_DIR/replay.rrd)")
    rpl.add_argument("--max-s", type=float, metavar="S",
                     help="only the first S seconds of the run (default: all of it)")
    rpl.add_argument("--methods", metavar="LIST",
                     help="comma-separated methods whose corrected points and tracks go in "
                          "(default: all of the run's)")
    rpl.set_defaults(func=cmd_replay)
    sw = sub.add_parser("sweep", help="run a what-if sweep (resumable)")
    sw.add_argument("sweep", nargs="?", help="SWEEP.toml")
    sw.add_argument("--out", required=True, help="sweep folder (results.parquet, runs/)")
    sw.add_argument("--workers", type=int, default=2, help="local processes or Dask workers (2)")
    sw.add_argument("--scheduler", help="a Dask scheduler address, tcp://host:port")
    sw.add_argument("--dask", action="store_true", help="run on a Dask LocalCluster")
    sw.add_argument("--retry-failed", action="store_true", help="run failed runs again")
    sw.add_argument("--rebuild", action="store_true", help="only rebuild results.parquet")
    sw.add_argument("--quiet", action="store_true", help="no progress lines")
    sw.set_defaults(func=cmd_sweep)
    rp = sub.add_parser("report", help="tables with CIs over seeds and plots of a sweep")
    rp.add_argument("sweep_dir", help="a sweep folder (tunnel-twin sweep --out)")
    rp.set_defaults(func=cmd_report)
    cv = sub.add_parser("coverage", help="coverage maps of radar poses (direct / ghost / none)")
    cv.add_argument("scenario", help="a scenario (its tunnel and radar spec are used)")
    cv.add_argument("--poses", default="entrance,exit,wall", help="comma-separated placements")
    cv.add_argument("--truck-gap", type=float, default=10.0, help="truck-to-car gap, m (10)")
    cv.add_argument("--height", type=float, default=5.1, help="radar height, m (5.1)")
    cv.add_argument("--out", required=True, help="folder for coverage.png, coverage.csv and coverage.md")
    cv.set_defaults(func=cmd_coverage)
    m = sub.add_parser("model", help="print the detector's segmented tunnel model as JSON")
    m.add_argument("tunnel", help="a preset name or a TOML file (TunnelSpec or detector tunnel)")
    m.add_argument("--range-res", type=float, default=2.0, help="error budget, m (2)")
    m.add_argument("--l-max", type=float, default=100.0, help="L_max, m (100)")
    m.set_defaults(func=cmd_model)
    dt = sub.add_parser("detect", help="run a detector on a recorded points table")
    dt.add_argument("points", help="points table (.parquet or .csv): frame and/or t, x, y, v_d")
    dt.add_argument("--tunnel", required=True, help="preset name or TOML tunnel file")
    dt.add_argument("--radar", required=True, help="TOML with the radar pose: x, y, z, yaw")
    dt.add_argument("--params", help="TOML with an [algorithm] table of overrides")
    dt.add_argument("--method", action="append", default=None,
                    help="method (repeatable; default mmtunnel, or none with --plugin)")
    dt.add_argument("--plugin", action="append", default=None, metavar="MODULE:CLASS",
                    help="your detector too (repeatable): process(points, t) -> tracks; "
                         "found on the path, or in the working directory")
    dt.add_argument("--out", required=True, help="output folder")
    dt.add_argument("--frames", type=int, default=None,
                    help="the log's frame count (frames 0..N-1): frames after its last point "
                         "are run as empty frames, so tracks coast to their end (a run's "
                         "summary.json has it as 'frames')")
    dt.add_argument("--no-plot", action="store_true",
                    help="do not write OUT/bird_eye.png (the busiest frame: points, ghost "
                         "labels, corrected points and tracks of mmtunnel if it ran, else of "
                         "the first method, as plot draws it)")
    dt.add_argument("--quiet", action="store_true", help="no summary on stdout")
    dt.set_defaults(func=cmd_detect)
    return p


#: Exit codes, one per failure class (README "How failures are reported").
EXIT_OK = 0
#: the work ran and a check failed: a suite bound, a sweep run that failed
EXIT_CHECKS_FAILED = 1
#: the command cannot start: bad input (options, scenario/sweep/tunnel/log files,
#: values, output folder); argparse's own usage errors use the same code
EXIT_BAD_INPUT = 2
#: a run crashed after it started (SUMO, a plugin outside a suite/sweep, a bug)
EXIT_CRASHED = 3
#: Ctrl-C / SIGINT (128 + 2, the shell's convention)
EXIT_INTERRUPTED = 130
#: set to 1 to see the traceback of a crash instead of its one-line summary
DEBUG_ENV = "TUNNEL_TWIN_DEBUG"


def _exit(code: int, message: str | None = None) -> SystemExit:
    """A SystemExit with ``code`` whose str() is ``message`` (printed here, once)."""
    if message:
        print(message, file=sys.stderr)
    exc = SystemExit(message) if message else SystemExit(code)
    exc.code = code
    return exc


def _interrupted(exc: BaseException) -> bool:
    """A Ctrl-C that reached Python inside compiled code comes back wrapped: numba's
    dispatcher returns with the KeyboardInterrupt set and CPython raises "SystemError:
    ... returned a result with an exception set" from it (found: the intermittent
    exit 3 of test_ctrl_c_is_exit_130..., when the signal fell in an array-mode kernel).
    True when a KeyboardInterrupt is anywhere in the exception's cause/context chain."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def main(argv: list[str] | None = None) -> int:
    """Run one command. Every failure ends in one line on stderr and one exit code
    per class (EXIT_*); a traceback only with TUNNEL_TWIN_DEBUG=1."""
    import os

    args = build_parser().parse_args(argv)
    command = getattr(args, "command", "")
    restore = _sticky_ctrl_c()
    try:
        if command == "detect" and not args.method:
            # without --method: mmtunnel, unless plugins are given (then only they run)
            args.method = [] if args.plugin else ["mmtunnel"]
        if command == "sweep" and not args.sweep and not args.rebuild:
            raise SystemExit("tunnel-twin sweep: give SWEEP.toml (or --rebuild with --out)")
        if getattr(args, "duration", None) is not None and args.duration <= 0:
            raise SystemExit(f"tunnel-twin {command}: --duration must be > 0, got "
                             f"{args.duration}")
        return args.func(args)
    except KeyboardInterrupt:
        raise _exit(EXIT_INTERRUPTED, f"tunnel-twin {command}: interrupted (a run directory "
                    f"lands only when complete; a sweep resumes where it stopped)") from None
    except SystemExit as exc:
        if isinstance(exc.code, str):          # our one-line bad-input errors
            raise _exit(EXIT_BAD_INPUT, exc.code) from None
        raise
    except Exception as exc:
        if _interrupted(exc):
            raise _exit(EXIT_INTERRUPTED, f"tunnel-twin {command}: interrupted (a run "
                        f"directory lands only when complete; a sweep resumes where it "
                        f"stopped)") from None
        if os.environ.get(DEBUG_ENV) == "1":
            raise
        first = (str(exc).strip().splitlines() or [""])[0]
        raise _exit(EXIT_CRASHED, f"tunnel-twin {command}: crashed: {type(exc).__name__}: "
                    f"{first} (set {DEBUG_ENV}=1 for the traceback)") from None
    finally:
        restore()


def _sticky_ctrl_c():
    """While a command runs, Ctrl-C also sets twin.run.INTERRUPTED (then raises
    KeyboardInterrupt as Python's own handler does), so that the run loop stops at its
    next frame even where the exception did not get out (a numba kernel's SystemError
    recorded by a suite as a failed case). Only where Python's default
    handler is in place (never over an ignored SIGINT) and in the main thread. Returns
    the function that puts the old handler back."""
    import signal
    import threading

    from twin import run as run_mod

    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        return lambda: None

    def on_ctrl_c(signum, frame):
        run_mod.INTERRUPTED.set()
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, on_ctrl_c)

    def restore():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        run_mod.INTERRUPTED.clear()

    return restore


if __name__ == "__main__":
    sys.exit(main())
