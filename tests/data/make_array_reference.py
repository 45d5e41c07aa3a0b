"""Record tests/data/array_reference.npz: measure_paths' rows (and range_doppler_cells'
arrays for a few small frames) for the frames of tests/test_array.py REFERENCE_FRAMES,
with the next draw of the rng after each call. Run from the repository root:

    .venv/bin/python tests/data/make_array_reference.py

Only on purpose: the file is what the optimised array core must reproduce."""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from test_array import (REFERENCE, REFERENCE_CELLS, REFERENCE_FRAMES,  # noqa: E402
                        REFERENCE_SPECS, reference_inputs)

from radar_model.array import ArraySpec, measure_paths, range_doppler_cells  # noqa: E402


def digest(a: np.ndarray) -> str:
    """sha256 of the values (a + 0 turns -0.0 into 0.0), as tests/test_array.py _digest."""
    a = np.ascontiguousarray(a)
    return hashlib.sha256((a + 0 if a.dtype.kind in "fc" else a).tobytes()).hexdigest()


def main() -> None:
    out = {}
    for i, (row, seed, rseed) in enumerate(REFERENCE_FRAMES):
        spec = ArraySpec(**REFERENCE_SPECS[row])
        args = reference_inputs(spec, seed)
        rng = np.random.default_rng(rseed)
        out[f"peaks_{i}"] = measure_paths(spec, rng, *args)
        out[f"next_{i}"] = np.array(rng.random())
        if i in REFERENCE_CELLS:
            cells = range_doppler_cells(spec, np.random.default_rng(rseed), *args)
            for name in ("cut", "cfar", "local_max", "n_train", "train_sum", "power"):
                out[f"cells_{i}_{name}"] = getattr(cells, name)
            rows = np.flatnonzero(cells.index >= 0)
            out[f"cells_{i}_index"] = np.stack([rows, cells.index[rows]])
            out[f"cells_{i}_x"] = cells.x
            for name in ("seen", "steer", "pair_key", "pair_path", "pair_coef"):
                out[f"cells_{i}_{name}"] = np.array(digest(getattr(cells, name)))
        print(i, REFERENCE_SPECS[row], len(args[0]), "paths", len(out[f"peaks_{i}"]), "peaks")
    np.savez_compressed(REFERENCE, **out)
    print(REFERENCE, REFERENCE.stat().st_size, "bytes")


if __name__ == "__main__":
    main()
