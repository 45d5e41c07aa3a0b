"""The world: tunnel specs and presets, SUMO networks and demand, running SUMO."""

from .demand import (Demand, Flow, Incident, LaneClosure, ScriptedVehicle, SpeedLimit,
                     StopAndGo, congestion, cars, occlusion, public_dense, public_flows, trucks)
from .network import Network, NetconvertError, build_network
from .presets import PRESETS, preset, preset_names
from .spec import WALL_MATERIALS, TunnelSpec
from .vtypes import VEHICLE_CLASSES, VehicleClass, vehicle_class

__all__ = [
    "Demand", "Flow", "Incident", "LaneClosure", "ScriptedVehicle", "SpeedLimit", "StopAndGo",
    "cars", "congestion", "occlusion", "public_dense", "public_flows", "trucks",
    "Network", "NetconvertError", "build_network",
    "PRESETS", "preset", "preset_names", "TunnelSpec", "WALL_MATERIALS",
    "VEHICLE_CLASSES", "VehicleClass", "vehicle_class",
]
