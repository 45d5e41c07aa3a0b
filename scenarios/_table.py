"""The README's library tables from a suite's run directories:

    tunnel-twin suite scenarios/ --out runs/library
    python scenarios/_table.py runs/library

prints F1 per scenario and method, then the library's micro-averaged precision,
recall and F1 (TP, FP, FN summed over the scenarios) with the occluded recall pooled
over the four 70 m occlusion scenarios (all occluded frames, and those with a ghost
path)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from detector import METHODS
from twin.scoring import prf

OCCLUSION = ["occlusion-curved-entrance", "occlusion-curved-exit",
             "occlusion-straight-entrance", "occlusion-straight-exit"]


def main(folder: str) -> None:
    runs = {p.parent.name: json.loads(p.read_text())["methods"]
            for p in sorted(Path(folder).glob("*/summary.json"))}
    print("| scenario | " + " | ".join(METHODS) + " |")
    print("|---" * (len(METHODS) + 1) + "|")
    for name, m in runs.items():
        # F1 is undefined (None) where a method reported nothing and missed nothing
        print(f"| {name} | " + " | ".join("-" if m[k]["f1"] is None else f"{m[k]['f1']:.3f}"
                                          for k in METHODS) + " |")
    print()
    print("| method | precision | recall | F1 | occluded recall | occluded recall, with a "
          "ghost path |")
    print("|---|---|---|---|---|---|")
    for k in METHODS:
        tp = sum(m[k]["tp"] for m in runs.values())
        fp = sum(m[k]["fp"] for m in runs.values())
        fn = sum(m[k]["fn"] for m in runs.values())
        f = prf(tp, fp, fn)
        occ = [runs[n][k] for n in OCCLUSION if n in runs]
        o = (sum(x["occluded_recall"] * x["occluded_frames"] for x in occ)
             / sum(x["occluded_frames"] for x in occ))
        reach = [x for x in occ if x["occluded_reachable_frames"]]
        oreach = (sum(x["occluded_recall_reachable"] * x["occluded_reachable_frames"]
                      for x in reach) / sum(x["occluded_reachable_frames"] for x in reach))
        print(f"| {k} | {f['precision']:.3f} | {f['recall']:.3f} | {f['f1']:.3f} | {o:.3f} "
              f"| {oreach:.3f} |")


if __name__ == "__main__":
    main(sys.argv[1])
