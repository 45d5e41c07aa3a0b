"""Array measurement core speed: ms per frame of radar_model.array.measure_paths on the
paths the radar model makes of 12 vehicles (bench_radar's traffic, straight preset, all
orders), next to today's points-mode measure() on the same paths, for each layout of
LAYOUTS (the default 3 TX x 4 RX and the datasheet's 6 TX x 8 RX with a 64- and a
128-point angle FFT); then the growth with the number of paths (6-48 vehicles) per
layout. Prints one JSON object per line.

The machine is shared: each figure is the best of REPEATS blocks of frames (array and
points blocks interleaved), the least disturbed estimate of the code's own cost.

Paths carry one azimuth today (Paths.azimuth), so departure = arrival here; the
amplitude is sqrt(per-channel SNR) x the carrier phase of 2 x range x a Swerling I
draw (what the lead's integration will pass)."""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_radar import traffic  # noqa: E402
from radar_model import Radar, RadarSpec, placement_pose  # noqa: E402
from radar_model.array import ArraySpec, measure_paths, path_phase  # noqa: E402
from radar_model.radar import measure  # noqa: E402
from sumo_networks import preset  # noqa: E402


def scene_paths(radar, vehicles):
    sc, bounces = radar.propagate(vehicles)
    ids = vehicles["id"]
    return radar.paths(sc, bounces), sc, ids


def array_inputs(paths, aspec: ArraySpec, rng):
    snr = 10 ** (paths.snr_db / 10) / aspec.n_virtual          # per channel
    amp = np.sqrt(snr * rng.exponential(1.0, len(snr))) * path_phase(2 * paths.range,
                                                                     aspec.carrier_hz)
    return paths.range, paths.v_d, paths.azimuth, paths.azimuth, amp


#: (name, ArraySpec arguments): the default 3 x 4 and the datasheet layout
#: (radar_model/datasheets/asn850.toml: 6 TX x 8 RX, RX lambda/2, TX 4 lambda, 256 chirps)
LAYOUTS = [
    ("3x4", {}),
    ("6x8/fft64", {"n_tx": 6, "n_rx": 8, "rx_spacing_wl": 0.5, "tx_spacing_wl": 4.0,
                   "n_chirps": 256, "angle_fft_size": 64}),
    ("6x8/fft128", {"n_tx": 6, "n_rx": 8, "rx_spacing_wl": 0.5, "tx_spacing_wl": 4.0,
                    "n_chirps": 256, "angle_fft_size": 128}),
]
REPEATS = 5


def _time(fn, frames):
    """ms per call of fn(k), k = 0 .. frames - 1 (after one warm-up call)."""
    fn(0)
    t0 = time.perf_counter()
    for k in range(frames):
        fn(k)
    return 1e3 * (time.perf_counter() - t0) / frames


def _best(fns, frames, repeats=REPEATS):
    """The best (least disturbed) ms per call of each of fns, blocks interleaved."""
    best = [math.inf] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            best[i] = min(best[i], _time(fn, frames))
    return best


def bench_frame(name="straight", frames=40) -> list[dict]:
    tspec = preset(name)
    rspec = RadarSpec()
    radar = Radar(tspec, rspec, placement_pose(tspec, "entrance"), seed=1)
    scenes = [scene_paths(radar, traffic(tspec, n=12, seed=k)) for k in range(8)]

    def run_points(k):
        p, sc, ids = scenes[k % 8]
        measure(p, sc, ids, rspec, np.random.default_rng(k), radar.published_pose)

    rows = []
    for layout, kwargs in LAYOUTS:
        aspec = ArraySpec(**kwargs)
        inputs = [array_inputs(p, aspec, np.random.default_rng(k)) for k, (p, _, _) in
                  enumerate(scenes)]
        peaks = [len(measure_paths(aspec, np.random.default_rng(k), *inputs[k % 8]))
                 for k in range(8)]

        def run_array(k):
            measure_paths(aspec, np.random.default_rng(k), *inputs[k % 8])

        ms_array, ms_points = _best([run_array, run_points], frames)
        rows.append({"benchmark": "array_frame", "preset": name, "vehicles": 12,
                     "paths_per_frame": round(float(np.mean([len(p) for p, _, _ in scenes])), 1),
                     "layout": layout, "n_virtual": aspec.n_virtual,
                     "angle_fft_size": aspec.angle_fft_size, "frames": frames,
                     "repeats": REPEATS, "ms_per_frame_array": round(ms_array, 3),
                     "ms_per_frame_points_measure": round(ms_points, 3),
                     "ratio_array_to_points_measure": round(ms_array / ms_points, 2),
                     "peaks_per_frame": round(float(np.mean(peaks)), 1)})
    return rows


def bench_growth(name="straight", frames=20) -> list[dict]:
    tspec = preset(name)
    radar = Radar(tspec, RadarSpec(), placement_pose(tspec, "entrance"), seed=1)
    scenes = {n: [scene_paths(radar, traffic(tspec, n=n, seed=k))[0] for k in range(4)]
              for n in (6, 12, 24, 48)}
    rows = []
    for layout, kwargs in LAYOUTS[:2]:
        aspec = ArraySpec(**kwargs)
        part = []
        for n, paths in scenes.items():
            inputs = [array_inputs(p, aspec, np.random.default_rng(k)) for k, p in
                      enumerate(paths)]
            ms, = _best([lambda k: measure_paths(aspec, np.random.default_rng(k),
                                                 *inputs[k % 4])], frames, repeats=3)
            n_paths = float(np.mean([len(p) for p in paths]))
            part.append({"benchmark": "array_growth", "preset": name, "layout": layout,
                         "vehicles": n, "paths_per_frame": round(n_paths, 1),
                         "ms_per_frame": round(ms, 3),
                         "us_per_path": round(1e3 * ms / n_paths, 2)})
        # linear model ms = a + b * paths, least squares over the rows
        x = np.array([r["paths_per_frame"] for r in part])
        y = np.array([r["ms_per_frame"] for r in part])
        b, a = np.polyfit(x, y, 1)
        fit = np.polyval([b, a], x)
        part.append({"benchmark": "array_growth_fit", "layout": layout,
                     "ms_fixed": round(float(a), 3), "us_per_path": round(1e3 * float(b), 2),
                     "max_rel_residual": round(float(np.max(np.abs(y - fit) / y)), 3)})
        rows += part
    return rows


if __name__ == "__main__":
    for row in bench_frame():
        print(json.dumps(row), flush=True)
    for row in bench_growth():
        print(json.dumps(row), flush=True)
