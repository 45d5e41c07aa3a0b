"""Vehicle classes as SUMO vTypes with real dimensions.

Dimensions are the envelope box of a typical vehicle of the class (length x
width x height, metres). Heights matter to the radar: a truck's height decides
which roof reflections pass over it and whom it hides.

Sources:
* car: a C-segment hatchback (VW Golf 8: 4.28 x 1.79 x 1.46 m), rounded to SUMO's
  passenger defaults for width/height; length 4.5 m.
* suv: a compact SUV (Toyota RAV4 2019: 4.60 x 1.86 x 1.69 m), rounded up.
* flatbed: an 18 t rigid flatbed truck; 9.5 m long, 2.5 m wide, the cab sets the
  height (3.2 m) - the load bed itself is ~1.3 m high, the box is the envelope.
* box_truck: a rigid box truck at the EU limits of Directive (EU) 2015/719 /
  96/53/EC for rigid vehicles: 12.0 m long, 2.55 m wide, 4.0 m high (the paper's
  occlusion case uses a 4 m tall, 12 m long truck).
* tractor_trailer: an articulated semi-trailer combination at the EU limits,
  16.5 x 2.55 x 4.0 m.

Dynamics are SUMO's defaults for the vClass (accel, decel, emergencyDecel) with
Krauss car following; sigma (driver imperfection) 0.5 for cars, 0.3 for trucks.
"""

from __future__ import annotations

from dataclasses import dataclass

from .spec import nearest_name


@dataclass(frozen=True)
class VehicleClass:
    """One vehicle class: SUMO vType attributes plus the radar's broad class.

    Attributes:
        name: the vType id.
        length_m, width_m, height_m: box dimensions, metres.
        sumo_vclass: SUMO's vClass (passenger, truck, trailer).
        radar_class: the broad class results are reported by ("car" or "truck",
            as in mmTunnel Fig. 21).
        accel, decel, emergency_decel: m/s^2; max_speed_mps: m/s.
        min_gap_m: standstill gap to the leader, metres; tau_s: headway, s.
        sigma: Krauss driver imperfection in [0, 1].
        speed_dev: std dev of the per-vehicle speed factor (desired speed / limit).
    """

    name: str
    length_m: float
    width_m: float
    height_m: float
    sumo_vclass: str
    radar_class: str
    accel: float
    decel: float
    emergency_decel: float
    max_speed_mps: float
    min_gap_m: float = 2.5
    tau_s: float = 1.0
    sigma: float = 0.5
    speed_dev: float = 0.1


VEHICLE_CLASSES: dict[str, VehicleClass] = {
    c.name: c
    for c in (
        VehicleClass("car", 4.5, 1.8, 1.5, "passenger", "car", 2.6, 4.5, 9.0, 50.0),
        VehicleClass("suv", 4.7, 1.9, 1.75, "passenger", "car", 2.6, 4.5, 9.0, 50.0),
        VehicleClass("flatbed", 9.5, 2.5, 3.2, "truck", "truck", 1.3, 4.0, 7.0, 25.0,
                     sigma=0.3, speed_dev=0.05),
        VehicleClass("box_truck", 12.0, 2.55, 4.0, "truck", "truck", 1.3, 4.0, 7.0, 25.0,
                     sigma=0.3, speed_dev=0.05),
        VehicleClass("tractor_trailer", 16.5, 2.55, 4.0, "trailer", "truck", 1.0, 4.0, 7.0,
                     25.0, sigma=0.3, speed_dev=0.05),
    )
}


def vehicle_class(name: str) -> VehicleClass:
    """The class ``name``; ValueError naming the allowed classes otherwise."""
    try:
        return VEHICLE_CLASSES[name]
    except KeyError:
        raise ValueError(
            f"unknown vehicle class {name!r}{nearest_name(str(name), VEHICLE_CLASSES)}; "
            f"allowed: {', '.join(VEHICLE_CLASSES)}"
        ) from None


def vtype_attributes(c: VehicleClass, **overrides) -> dict[str, str]:
    """The SUMO ``<vType>`` attributes of class ``c`` (strings, in a fixed order)."""
    attrs = {
        "id": c.name,
        "vClass": c.sumo_vclass,
        "length": c.length_m,
        "width": c.width_m,
        "height": c.height_m,
        "accel": c.accel,
        "decel": c.decel,
        "emergencyDecel": c.emergency_decel,
        "maxSpeed": c.max_speed_mps,
        "minGap": c.min_gap_m,
        "tau": c.tau_s,
        "sigma": c.sigma,
        "speedDev": c.speed_dev,
        "carFollowModel": "Krauss",
        "laneChangeModel": "LC2013",
    }
    attrs.update(overrides)
    return {k: (repr(v) if isinstance(v, float) else str(v)) for k, v in attrs.items()}
