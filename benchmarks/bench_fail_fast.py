"""How fast bad input fails: seconds from the call to the one-line error, for a bad
scenario (validated before SUMO starts) and a Dask scheduler that does not answer (a
bounded connect timeout). These were wall-clock asserts in the tests; they live here
now and only print. One JSON object per case."""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

from twin.scenario import ScenarioError, from_dict
from twin.sweep import SweepError, load_sweep, run_sweep

BAD = {"name": "bad", "seed": 1, "duration_s": 12.0, "tunnel": {"preset": "straight"},
       "radar": {"placment": "exit"}}
ROOT = Path(__file__).resolve().parents[1]
SWEEP = f"""name = "s"
base = "{ROOT / 'scenarios' / 'cars-straight-entrance.toml'}"
methods = ["ghost_removal"]
[[axis]]
key = "seed"
values = [1]
"""


def timed(fn, exc):
    t0 = time.perf_counter()
    try:
        fn()
    except exc as e:
        return time.perf_counter() - t0, str(e).splitlines()[0]
    raise SystemExit(f"{fn} did not fail")


def main() -> None:
    s, msg = timed(lambda: from_dict(BAD, source="bad.toml"), ScenarioError)
    print(json.dumps({"case": "bad_scenario", "seconds": round(s, 4), "error": msg}))
    with tempfile.TemporaryDirectory() as d:
        sweep = Path(d) / "sweep.toml"
        sweep.write_text(SWEEP)
        spec = load_sweep(sweep)
        s, msg = timed(lambda: run_sweep(spec, Path(d) / "out", scheduler="tcp://127.0.0.1:9",
                                         log=lambda *_: None), SweepError)
    print(json.dumps({"case": "unanswering_scheduler", "seconds": round(s, 2), "error": msg}))


if __name__ == "__main__":
    main()
