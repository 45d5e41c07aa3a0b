"""From the simulated world to what the detector believes: TunnelSpec + radar pose ->
DetectorParams (optionally with calibration error)."""

from __future__ import annotations

from dataclasses import replace

from detector import Algorithm, DetectorParams, DetectorRadar, DetectorTunnel, Plus
from radar_model import RadarPose
from sumo_networks import TunnelSpec


def detector_tunnel(spec: TunnelSpec) -> DetectorTunnel:
    """The construction parameters of ``spec`` as the detector's tunnel (whole tunnel)."""
    return DetectorTunnel(radius_m=spec.radius_m, center_height_m=spec.center_height_m,
                          lanes=spec.lanes, lane_width_m=spec.lane_width_m,
                          centerline=spec.centerline, x_range=(0.0, spec.x_end))


def detector_params(spec: TunnelSpec, pose: RadarPose, algorithm: Algorithm | None = None,
                    calibration: dict | None = None, plus: Plus | None = None) -> DetectorParams:
    """DetectorParams for a radar at ``pose`` in ``spec``.

    ``calibration`` perturbs the detector's belief (the paper's main practical
    limit): keys ``radius_m``, ``center_height_m`` (added to the true values, m)
    and ``x``, ``y``, ``z``, ``yaw`` (added to the pose, m / rad).
    """
    tunnel = detector_tunnel(spec)
    radar = DetectorRadar(pose.x, pose.y, pose.z, pose.yaw)
    cal = dict(calibration or {})
    allowed = {"radius_m", "center_height_m", "x", "y", "z", "yaw"}
    unknown = set(cal) - allowed
    if unknown:
        raise ValueError(f"calibration: unknown keys {sorted(unknown)}; allowed: {sorted(allowed)}")
    tunnel = replace(tunnel, **{k: getattr(tunnel, k) + cal[k]
                                for k in ("radius_m", "center_height_m") if k in cal})
    radar = replace(radar, **{k: getattr(radar, k) + cal[k] for k in ("x", "y", "z", "yaw")
                              if k in cal})
    return DetectorParams(tunnel, radar, algorithm or Algorithm(), plus or Plus())


def scenario_params(scn) -> DetectorParams:
    """The DetectorParams a twin Scenario's run gives its methods and plugins: the true
    tunnel and the pose the radar publishes, with the detector's calibration error."""
    return detector_params(scn.tunnel, scn.published_pose, scn.algorithm, scn.calibration,
                           scn.plus)
