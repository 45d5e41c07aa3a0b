"""The mmTunnel detector and its baselines; works on any point stream (x, y, v_d),
simulated or a real radar log. Imports nothing from the other packages."""

from .model import TunnelModel, build_model
from .params import Algorithm, DetectorParams, DetectorRadar, DetectorTunnel
from .pipeline import METHODS, TRACK_DTYPE, Detector, FrameResult, make

__all__ = ["Algorithm", "DetectorParams", "DetectorRadar", "DetectorTunnel", "TunnelModel",
           "build_model", "METHODS", "TRACK_DTYPE", "Detector", "FrameResult", "make"]
