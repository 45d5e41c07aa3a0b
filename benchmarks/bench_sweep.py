"""Sweep throughput with 1 and 2 local workers (runs/hour, simulated frames/s, the
speed-up), and - with --long - the peak memory of a one-hour (36,000-frame) run.
One JSON object per measurement."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SWEEP = f'''name = "bench"
base = "{ROOT / 'studies' / 'base-traffic.toml'}"
[[axis]]
key = "seed"
values = [1, 2, 3, 4, 5, 6, 7, 8]
[[axis]]
key = "duration_s"
values = [30.0]
'''


def throughput(workers: int) -> dict:
    from twin.sweep import load_sweep, run_sweep

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "bench.toml"
        p.write_text(SWEEP)
        t0 = time.perf_counter()
        df = run_sweep(load_sweep(p), Path(d) / "out", workers=workers, log=lambda *_: None)
        wall = time.perf_counter() - t0
    frames = int(df["frames"].sum())
    return {"benchmark": "sweep", "workers": workers, "runs": len(df), "seconds": round(wall, 2),
            "runs_per_hour": round(3600 * len(df) / wall), "frames_per_s": round(frames / wall, 1)}


def long_run_memory(duration_s: float = 3600.0) -> dict:
    """A one-hour run (36,000 frames) of the placement study's mixed traffic with three
    methods, in its own process; its peak resident memory."""
    code = f'''
import resource, time
from dataclasses import replace
from twin.scenario import load
from twin.run import run
scn = replace(load("{ROOT / 'studies' / 'base-traffic.toml'}"), duration_s={duration_s},
              methods=("raw", "ghost_removal", "mmtunnel"))
t0 = time.perf_counter()
s = run(scn)
print(s["frames"], time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
'''
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    frames, secs, rss_kb = out.stdout.split()[-3:]
    return {"benchmark": "long_run", "frames": int(frames), "seconds": round(float(secs), 1),
            "peak_rss_mb": round(int(rss_kb) / 1024), "streamed_block_frames": 2000}


if __name__ == "__main__":
    one = throughput(1)
    print(json.dumps(one), flush=True)
    two = throughput(2)
    two["speedup_vs_1"] = round(two["frames_per_s"] / one["frames_per_s"], 2)
    print(json.dumps(two), flush=True)
    if "--long" in sys.argv:
        print(json.dumps(long_run_memory()), flush=True)
