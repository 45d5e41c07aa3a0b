"""The sensor: radar spec and pose, the true tunnel surface, scatterers, occlusion,
multipath paths, radar equation, measurement, and the per-frame point cloud."""

from .radar import POINT_DTYPE, Radar, RadarFrame
from .scene import OCCLUDED_BELOW, scattering_centres, segments_blocked
from .spec import PLACEMENTS, RadarPose, RadarSpec, placement_pose
from .surface import Facets, build_facets

__all__ = ["POINT_DTYPE", "Radar", "RadarFrame", "OCCLUDED_BELOW", "scattering_centres",
           "segments_blocked", "PLACEMENTS", "RadarPose", "RadarSpec", "placement_pose",
           "Facets", "build_facets"]
