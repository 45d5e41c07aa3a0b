"""scenarios/_expect_from_runs.py: the library's [expect] rule on hand-made summaries."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location(
    "_expect_from_runs", Path(__file__).resolve().parents[1] / "scenarios" / "_expect_from_runs.py")
X = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(X)


@pytest.mark.parametrize("f1, bound", [(0.853, 0.80), (0.86, 0.81), (0.8599, 0.80),
                                       (0.05, 0.0), (0.01, 0.0), (1.0, 0.95)])
def test_the_bound_is_the_measured_value_minus_five_points_rounded_down(f1, bound):
    assert X.floor2(f1) == pytest.approx(bound, abs=1e-12)


def _summary(raw, gr, occ=None):
    m = {"raw": {"f1": raw}, "ghost_removal": {"f1": gr},
         "mmtunnel": {"f1": 0.9, "occluded_recall": occ}}
    return {"methods": m}


def test_f1_order_only_where_ghost_removal_measured_above_raw():
    assert X.expect_from(_summary(0.5, 0.9), "cars-straight-entrance")["f1_order"] == [
        "ghost_removal", "raw"]
    assert "f1_order" not in X.expect_from(_summary(0.983, 0.983), "cars-straight-exit")


def test_occluded_recall_bound_only_in_the_70m_straight_occlusion_scenarios():
    e = X.expect_from(_summary(0.5, 0.9, occ=0.2098), "occlusion-straight-entrance")
    assert e["occluded_recall_min"] == {"mmtunnel": 0.15}
    assert e["f1_min"] == {"raw": 0.45, "ghost_removal": 0.85, "mmtunnel": 0.85}
    assert "occluded_recall_min" not in X.expect_from(_summary(0.5, 0.9, occ=0.5),
                                                      "occlusion-curved-entrance")
