"""SUMO stepping + state extraction speed on the public preset at its densest.

Prints one JSON object per reader ("getters", "subscriptions"): vehicle-steps per
second over the whole run, and the mean wall time per 0.1 s step for steps with
~12 vehicles in the network and for the densest steps (>= 12 vehicles in the
50-350 m sensing stretch). Target: well under 1 ms per step at 12 vehicles.
"""

from __future__ import annotations

import json
import time

import numpy as np

from sumo_networks import build_network, preset, public_dense
from sumo_networks.simulation import Simulation


def bench(reader: str, duration_s: float = 300.0, seed: int = 3) -> dict:
    net = build_network(preset("public"))
    times, n_net, n_range = [], [], []
    with Simulation(net, public_dense(), seed=seed, duration_s=duration_s, reader=reader) as sim:
        n_steps = int(round(duration_s / sim.step_length))
        for _ in range(n_steps):
            t0 = time.perf_counter()
            st = sim.step()
            times.append(time.perf_counter() - t0)
            n_net.append(len(st))
            n_range.append(int(((st["s"] >= 50) & (st["s"] <= 350)).sum()))
    times, n_net, n_range = map(np.asarray, (times, n_net, n_range))
    near12 = (n_net >= 10) & (n_net <= 14)
    dense = n_range >= 12
    return {
        "benchmark": "sumo_step", "reader": reader, "preset": "public", "seed": seed,
        "steps": int(len(times)), "vehicle_steps": int(n_net.sum()),
        "vehicle_steps_per_s": round(float(n_net.sum() / times.sum())),
        "mean_ms_per_step": round(1e3 * float(times.mean()), 4),
        "ms_per_step_at_10_14_vehicles": round(1e3 * float(times[near12].mean()), 4)
        if near12.any() else None,
        "max_vehicles_in_range": int(n_range.max()),
        "ms_per_step_at_12plus_in_range": round(1e3 * float(times[dense].mean()), 4)
        if dense.any() else None,
        "mean_vehicles_in_network_at_12plus_in_range": round(float(n_net[dense].mean()), 1)
        if dense.any() else None,
    }


if __name__ == "__main__":
    for reader in ("getters", "subscriptions"):
        print(json.dumps(bench(reader)), flush=True)
