"""Shared fixtures: a per-session network cache (real netconvert), seeded rngs."""

from __future__ import annotations

import numpy as np
import pytest

from sumo_networks import build_network, preset, preset_names

#: Tolerances, in one place (STYLE.md 8).
TOL_ROUNDTRIP_M = 1e-7
TOL_LANE_M = 0.05


@pytest.fixture(scope="session", autouse=True)
def _cache(tmp_path_factory):
    """Build networks into a fresh cache so the tests exercise netconvert for real."""
    mp = pytest.MonkeyPatch()
    mp.setenv("TUNNEL_TWIN_CACHE", str(tmp_path_factory.mktemp("cache")))
    yield
    mp.undo()


@pytest.fixture(scope="session")
def networks(_cache):
    return {name: build_network(preset(name)) for name in preset_names()}


@pytest.fixture
def rng():
    return np.random.default_rng(20261214)
