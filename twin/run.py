"""The closed loop: libsumo step -> vehicle states -> one radar frame -> every method
processes the same frame -> one FrameRecord per frame -> tables -> scoring -> the
run directory.

The run directory's contract (columns, table builders, block writer, landing,
load_run, the in-region rule) lives in :mod:`twin.rundir`: a folder with a
summary.json is complete, and a run that fails leaves the previous one intact.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd

import detector
from radar_model import Radar
from sumo_networks import build_network
from sumo_networks.simulation import Simulation

from .bridge import scenario_params
from .oracle import ORACLES, Oracle
from .plugins import PluginAdapter, PluginError, check_plugins
from .progress import Progress
from .rundir import (RUN_FORMAT_VERSION, SUMO_DIR, TABLES, BlockWriter, FrameRecord, Region,
                     block_tables, land, load_run, staging)
from .scenario import Scenario, plugin_name
from .scoring import score_method
from .sumo_gui import write_gui_files

# load_run and TABLES are read from here too (plots, notebooks)
__all__ = ["CHUNK_FRAMES", "RUN_FORMAT_VERSION", "TABLES", "PluginAdapter", "PluginError",
           "load_run", "radar_road", "run", "simulate", "summarize"]


#: Set by the CLI's Ctrl-C handler (twin.cli.main) before it raises KeyboardInterrupt. The
#: loop checks it every frame, so a Ctrl-C whose exception did not get out stops the run
#: at the next frame all the same: numba's dispatcher turns one raised inside a kernel
#: into a SystemError (twin.cli._interrupted), which a suite records as a failed case
#: and goes on.
INTERRUPTED = threading.Event()


def radar_road(scn: Scenario):
    """Station of the radar and the direction it looks along the road (+1 / -1)."""
    r = Region.of_scenario(scn)
    return r.s_radar, r.direction


#: frames per block written to the parquet files while a run goes (memory stays flat)
CHUNK_FRAMES = 2000


def simulate(scn: Scenario, quiet: bool = True, on_chunk=None, chunk_frames: int = CHUNK_FRAMES,
             sumo_dir: Path | None = None):
    """Run the loop. Every frame leaves a :class:`~twin.rundir.FrameRecord`; every
    ``chunk_frames`` frames the block's four tables (truth, points - indexed by their
    row in the whole run -, corrections, detections) are built from the records and
    go to ``on_chunk``, and the records are dropped; without ``on_chunk`` the tables
    are kept and returned whole. With ``sumo_dir``, SUMO's files of the run go there
    (the network, routes, events, a .sumocfg that replays them, SUMO's FCD output).
    Returns (truth, points, corrections, detections,
    busy, stage, sumo_stats), the tables None when streamed."""
    # the detector believes the pose the radar publishes through (plus its own errors)
    params = scenario_params(scn)
    check_plugins(scn, params)   # a bad return fails here, before SUMO or the radar starts
    net = build_network(scn.tunnel)
    radar = Radar(scn.tunnel, scn.radar_spec, scn.radar_pose, seed=scn.radar_seed,
                  published_pose=scn.published_pose)
    methods = {m: Oracle(m, params) if m in ORACLES else detector.make(m, params)
               for m in scn.methods}
    # the oracles read the truth of each point (twin.oracle); the rest never see it
    truthful = {m for m in methods if m in ORACLES}
    for p in scn.plugins:
        methods[plugin_name(p)] = PluginAdapter(p, params)
    region = Region.of_scenario(scn)
    busy = {m: 0.0 for m in methods}
    stage = {"sumo": 0.0, "radar": 0.0, "detectors": 0.0}
    kept: list[tuple] = []
    records: list[FrameRecord] = []
    n_points = 0

    def flush():
        if not records:
            return
        block = block_tables(records, region)
        if on_chunk is None:
            kept.append(block)
        else:
            on_chunk(*block)
        records.clear()

    bar = Progress(scn.frames, scn.name, quiet)
    with Simulation(net, scn.demand, seed=scn.seed, duration_s=scn.duration_s,
                    save_dir=sumo_dir) as sim:
        for k in range(scn.frames):
            if INTERRUPTED.is_set():
                raise KeyboardInterrupt
            t0 = time.perf_counter()
            st = sim.step()
            t = sim.time
            t1 = time.perf_counter()
            fr = radar.frame(st, t)
            t2 = time.perf_counter()
            p = fr.points
            pts = np.column_stack([p["x"], p["y"], p["v_d"]])
            results = {}
            for m, det in methods.items():
                a = time.perf_counter()
                results[m] = det.process(pts, t, p) if m in truthful else det.process(pts, t)
                busy[m] += time.perf_counter() - a
            records.append(FrameRecord(frame=k, t=t, first_point=n_points, results=results,
                                       points=p, vehicles=st,
                                       visible_fraction=fr.visible_fraction,
                                       occluded=fr.occluded, occluded_by=fr.occluded_by))
            n_points += len(p)
            stage["sumo"] += t1 - t0
            stage["radar"] += t2 - t1
            stage["detectors"] += time.perf_counter() - t2
            bar.update(k + 1)
            if (k + 1) % chunk_frames == 0:
                flush()
        flush()
    # after the with: SUMO's log is final once closed, and a vehicle SUMO dropped has
    # raised VehicleLostError (sumo_networks.simulation)
    sumo_stats = sim.stats()
    bar.close()
    if on_chunk is not None:
        return None, None, None, None, busy, stage, sumo_stats
    tables = [pd.concat([b[i] for b in kept]) if kept else pd.DataFrame() for i in range(4)]
    truth, points, corrections, detections = tables
    truth = truth.reset_index(drop=True)
    corrections = corrections.reset_index(drop=True)
    detections = detections.reset_index(drop=True)
    return truth, points, corrections, detections, busy, stage, sumo_stats


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _section(scn: Scenario) -> tuple[float, float]:
    """(radius_m, center_height_m) of the true cross-section, for ghost_by_elevation."""
    return scn.tunnel.radius_m, scn.tunnel.center_height_m


def summarize(scn: Scenario, truth, points, corrections, detections, busy=None,
              sumo_stats=None, stage=None, ghost: dict | None = None,
              n_points: int | None = None, frames: int | None = None,
              scores: dict | None = None, counts: tuple[int, int] | None = None) -> dict:
    """summary.json's content from the tables (and timings, if measured). ``ghost``
    (per method, summed ghost_counts) replaces points/corrections for long runs;
    truth and detections may then hold only their in-region rows. ``scores`` (per
    method, a twin.scoring.MethodScore fed block by block) replaces the tables
    altogether, with ``counts`` = (truth vehicle-frames in region, of them occluded)."""
    if scores is not None:
        return _summary(scn, {m: sc.result((ghost or {}).get(m)) for m, sc in scores.items()},
                        frames, n_points, counts, busy, sumo_stats, stage)
    if frames is None:
        frames = int(truth["frame"].max()) + 1 if len(truth) else scn.frames
    names = list(dict.fromkeys(
        list(detections["method"].unique()) + list(ghost or {})
        + (list(corrections["method"].unique()) if corrections is not None else [])))
    methods = {}
    for m in names:
        if ghost is not None:
            sc = score_method(truth, detections[detections["method"] == m],
                              ghost=ghost.get(m))
        else:
            sc = score_method(truth, detections[detections["method"] == m], points,
                              corrections[corrections["method"] == m], section=_section(scn))
        methods[m] = sc
    n_in = int(truth["in_region"].sum()) if len(truth) else 0
    n_occ = int((truth["in_region"] & truth["occluded"]).sum()) if len(truth) else 0
    return _summary(scn, methods, frames, n_points if n_points is not None else len(points),
                    (n_in, n_occ), busy, sumo_stats, stage)


def _summary(scn: Scenario, methods: dict, frames: int, n_points: int,
             counts: tuple[int, int], busy, sumo_stats, stage) -> dict:
    """summary.json from the methods' figures: the run's description, its counts, each
    method's frames/s (from ``busy``), SUMO's statistics and the stages' seconds."""
    for m, sc in methods.items():
        if busy is not None and m in busy:
            sc["frames_per_s"] = frames / busy[m] if busy[m] > 0 else math.nan
    pose = scn.radar_pose
    summary = {
        "format_version": RUN_FORMAT_VERSION,
        "scenario": scn.name, "source": scn.source, "seed": scn.seed, "frames": frames,
        "duration_s": scn.duration_s, "placement": scn.placement,
        "tunnel": scn.tunnel.to_dict() | {"x_end": scn.tunnel.x_end},
        "radar_pose": {"x": pose.x, "y": pose.y, "z": pose.z, "yaw": pose.yaw},
        "radar_spec": scn.radar_spec.to_dict(),
        # the sensing region's near/far, m from the radar along the road (the in-region
        # rule's; the plots' window)
        "sensing_m": list(scn.algorithm.sensing_m),
        "points": int(n_points),
        "truth_vehicle_frames_in_region": int(counts[0]),
        "occluded_vehicle_frames_in_region": int(counts[1]),
        "methods": methods,
    }
    if sumo_stats is not None:
        summary["sumo"] = sumo_stats
    if stage is not None:
        total = sum(stage.values())
        summary["stage_seconds"] = stage
        summary["loop_frames_per_s"] = frames / total if total else math.nan
    return _jsonable(summary)


def method_names(scn: Scenario) -> list[str]:
    """The names of a run's methods, in the order the loop runs them: the scenario's
    methods (oracles included), then its plugins."""
    return list(scn.methods) + [plugin_name(p) for p in scn.plugins]


class _BlockScorer:
    """A run's scoring, block by block, as the loop streams its tables: each method's
    twin.scoring.MethodScore gets the block's in-region truth and its detections,
    ghost_in_box's counts are summed, the in-region counts kept. Nothing of a block is
    kept after it, so a one-hour run scores at flat memory."""

    def __init__(self, scn: Scenario):
        from .scoring import MethodScore

        self.scn = scn
        self.scores = {m: MethodScore() for m in method_names(scn)}
        self.ghost: dict[str, dict] = {}
        self.points = self.in_region = self.occluded = 0

    def __call__(self, truth, points, corrections, detections) -> None:
        from .scoring import add_ghost_counts, ghost_counts

        self.points += len(points)
        for m, c in corrections.groupby("method"):
            self.ghost[m] = add_ghost_counts(self.ghost.get(m), ghost_counts(
                truth, points, c, _section(self.scn)))
        tr = truth[truth["in_region"]]
        self.in_region += len(tr)
        self.occluded += int(tr["occluded"].sum())
        de = detections[detections["in_region"]]
        by = dict(tuple(de.groupby("method")))
        for m, score in self.scores.items():
            score.add(tr, by.get(m, de.iloc[:0]))

    def summary(self, busy, stats, stage) -> dict:
        return summarize(self.scn, None, None, None, None, busy, stats, stage,
                         ghost=self.ghost, n_points=self.points, frames=self.scn.frames,
                         scores=self.scores, counts=(self.in_region, self.occluded))


def run(scn: Scenario, out_dir: str | Path | None = None, quiet: bool = True,
        chunk_frames: int = CHUNK_FRAMES) -> dict:
    """Simulate, score and (with out_dir) write the run directory. Returns the summary.
    Without out_dir nothing is written: the same summary.

    The tables are streamed to parquet block by block (``chunk_frames`` frames) into a
    staging folder and scored block by block as they come (:class:`_BlockScorer`),
    so a one-hour run keeps only one block in memory. Then :func:`twin.rundir.land`
    renames everything into place, summary.json last. If anything fails before that,
    the files already in ``out_dir`` are left as they were (a hard kill can leave a
    ``.writing-*`` staging folder beside them)."""
    scorer = _BlockScorer(scn)
    if out_dir is None:
        _, _, _, _, busy, stage, stats = simulate(scn, quiet, scorer, chunk_frames)
        return scorer.summary(busy, stats, stage)
    out = Path(out_dir)
    with staging(out) as tmp:
        writer = BlockWriter(tmp)

        def on_chunk(truth, points, corrections, detections):
            for name, df in zip(TABLES, (truth, points, corrections, detections)):
                writer.write(name, df)
            scorer(truth, points, corrections, detections)

        try:
            _, _, _, _, busy, stage, stats = simulate(scn, quiet, on_chunk, chunk_frames,
                                                      sumo_dir=tmp / SUMO_DIR)
        finally:
            writer.close()
        summary = scorer.summary(busy, stats, stage)
        write_gui_files(scn, tmp / SUMO_DIR)     # the radar and the view, for sumo-gui
        land(tmp, out, TABLES, summary, folders=(SUMO_DIR,))
    return summary
