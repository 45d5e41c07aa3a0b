"""The mmTunnel detector, its baselines and mmtunnel_plus; works on any point stream (x, y, v_d),
simulated or a real radar log. Imports nothing from the other packages."""

from .model import TunnelModel, build_model
from .params import Algorithm, DetectorParams, DetectorRadar, DetectorTunnel, Plus
from .pipeline import METHODS, PAPER_METHODS, TRACK_DTYPE, Detector, FrameResult, make

__all__ = ["Algorithm", "DetectorParams", "DetectorRadar", "DetectorTunnel", "Plus",
           "TunnelModel", "build_model", "METHODS", "PAPER_METHODS", "TRACK_DTYPE", "Detector",
           "FrameResult", "make"]
