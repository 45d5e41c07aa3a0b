"""Radar specification and pose.

Defaults are those of a commercial far-range 77 GHz traffic radar of the kind
the paper used (mmTunnel Section 3.1: a roadside traffic radar at 5.1 m, 10
frames/s, sensing 50-350 m, range resolution 2 m); where the paper is silent
the figure is a typical data-sheet value, said so beside it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
from dataclasses import dataclass

import tomli_w

from sumo_networks.spec import NAME_HINT_CUTOFF, from_table, nearest_name

from .antenna import MAX_BEAMWIDTH_RAD, MAX_TILT_RAD
from .constants import SPEED_OF_LIGHT_MPS, WALL_INSET_M

#: Points mode's reference SNR, dB (1 m^2 at 100 m): gives ~19 dB at 350 m for a 10 m^2
#: car (data-sheet detection of cars beyond 350 m); the twin's figure before issue 13
#: (a point model's 12 independent centres per car are not one Swerling target, so the
#: datasheet calibration of radar_model.datasheet does not hold for it).
POINTS_SNR_REF_DB = 40.0


# -- bounds on what drives a run's cost (README "Bounds") ---------------------------------
#: Fastest frame rate, Hz: 50. Traffic radars report at 10-20 Hz (the paper's at 10);
#: automotive corner radars cycle at 20 ms at most. Each frame is one radar + detector
#: step, so the rate multiplies a run's time (1e5 Hz ran until killed).
MAX_FRAME_RATE_HZ = 50.0
#: Most points a frame reports: 4096. Traffic-radar firmware caps a frame at a few
#: hundred to ~1000 points (the default 512); the detector's per-frame arrays are
#: points x sectors and points x segments.
MAX_POINTS = 4096
#: Most false alarms a frame, on average: 1000. A CFAR radar's are cells x Pfa
#: (~400 range x 18 azimuth x 100 Doppler cells x 1e-6 ~ 1); the Poisson draw and the
#: per-point work grow with it (1e9 exhausts memory).
MAX_CLUTTER_PER_FRAME = 1000.0


#: What a radar reports of its paths: "points" (every path a point, powers add in a fixed
#: cell grid: the fast mode for big sweeps) or "array" (the coherent MIMO measurement
#: chain of radar_model/array.py: range-Doppler cells, virtual array, CA-CFAR).
MEASUREMENTS = ("points", "array")
WALL_REFLECTIONS = ("constant", "fresnel", "physical")


@dataclass(frozen=True)
class ArrayLayout:
    """[radar.array]: the MIMO layout and processing of measurement "array".

    Defaults: the Huawei ASN850 sheet (radar_model/datasheets/asn850.toml, where each
    figure's source or assumption is given): 6 TX x 8 RX TDM-MIMO, RX at lambda/2, TX
    4 lambda apart (a filled 48-element virtual array, Rayleigh resolution 2.39 deg),
    256 chirps per TX. The waveform's other figures come from RadarSpec (carrier,
    range_res_m -> bandwidth, doppler_res_mps -> chirp period, max_range_m,
    azimuth_fov_rad, pfa); see radar_model.array.ArraySpec for each field's meaning.
    """

    n_tx: int = 6
    n_rx: int = 8
    rx_spacing_wl: float = 0.5
    tx_spacing_wl: float | None = None   # None: n_rx * rx_spacing_wl (filled; 4.0 for 6 x 8)
    n_chirps: int = 256
    range_window: str = "hann"
    doppler_window: str = "hann"
    angle_window: str = "hamming"
    angle_fft_size: int = 64
    cfar_guard: int = 2
    cfar_train: int = 4
    max_peaks_per_cell: int = 2

    def __post_init__(self):
        if self.tx_spacing_wl is None and isinstance(self.n_rx, int) and isinstance(
                self.rx_spacing_wl, (int, float)):
            object.__setattr__(self, "tx_spacing_wl", self.n_rx * self.rx_spacing_wl)


@dataclass(frozen=True)
class RadarSpec:
    """What the radar can do. Lengths m, angles rad, speeds m/s, powers dB.

    Power is given as one reference: ``snr_ref_db`` is the mean SNR of a direct
    return from a ``rcs_ref_m2`` scatterer at ``range_ref_m`` (this folds carrier,
    transmit power, antenna gains and noise figure of the radar equation into one
    calibrated figure, as a data sheet's detection range does).

    The mode-dependent fields (measurement, snr_ref_db, antenna_pattern, road_lobing)
    are resolved once, in __post_init__: dataclasses.replace keeps their resolved
    values (replace(RadarSpec(), ideal=True) is an ideal *array* radar, refused; use
    RadarSpec(ideal=True, ...) or with_measurement to switch modes).
    """

    carrier_hz: float = 77e9              # 76-81 GHz automotive/traffic band
    # 1 m^2 at 100 m. None: points mode POINTS_SNR_REF_DB; array mode the value at which
    # this spec's chain detects the ASN850 sheet's car at its max range with its Pd
    # (radar_model.datasheet, the chain's exact Pd)
    snr_ref_db: float | None = None
    range_ref_m: float = 100.0
    rcs_ref_m2: float = 1.0
    pfa: float = 1e-6                     # CFAR false-alarm probability per cell (typical)
    # detection threshold on SNR for a square-law detector: T = -ln(Pfa) (11.4 dB)
    range_res_m: float = 2.0              # the paper's radar (Section 2.3.3)
    azimuth_res_rad: float = math.radians(1.0)   # 1 deg: typical far-range traffic radar
    doppler_res_mps: float = 0.25         # typical (FMCW chirp-train length)
    range_noise_m: float = 0.25           # measurement noise std devs (sub-cell
    azimuth_noise_rad: float = math.radians(0.15)  # interpolation), typical
    doppler_noise_mps: float = 0.05
    azimuth_fov_rad: float = math.radians(18.0)    # full width; far-range radars +-9 deg
    min_range_m: float = 30.0             # gating; the twin scores 50-350 m
    max_range_m: float = 400.0
    frame_rate_hz: float = 10.0           # the paper's 10 FPS
    static_filter_mps: float = 0.3        # points with |v_d| below are dropped: a stopped
    #                                       vehicle vanishes from the point cloud
    max_points: int = 512                 # per frame, strongest kept (typical firmware limit)
    clutter_per_frame: float = 1.0        # mean false alarms per frame passing the filter
    ideal: bool = False                   # exact geometry: no noise/quantization/merging/
    #                                       fluctuation/clutter, fixed threshold
    azimuth_mode: str = "arrival"         # order-2 azimuth: "arrival" or "mimo" (mean of
    #                                       departure and arrival, Mosaic Section 3)
    wall_model: str = "specular"          # "specular" image method or "relay" scatterer
    # loss of a wall bounce (WALL_REFLECTIONS): "physical" (the default since issue 14):
    # ITU-R P.2040 Fresnel at the bounce's grazing angle for this radar's polarisation,
    # the roughness factor and the curved section's focusing (radar_model/walls.py);
    # "fresnel": without the focusing; "constant": the loss per material of
    # surface.MATERIAL_LOSS_DB (6 dB concrete: the model before issue 14)
    wall_reflection: str = "physical"
    # vehicles' scattering centres (radar_model/vehicles.py): "per_face" (the default
    # since issue 14: the templates shipped in radar_model/templates/, per class and
    # face, with a flatbed's cab and load bed and the box bodies' sides as mirrors),
    # "grid" (a regular grid, the class's RCS split evenly: the model before issue 14)
    # or a folder of <class>.toml
    vehicle_templates: str = "per_face"
    road_bounces: bool = False            # road-surface facets as reflectors
    roughness_lobe_rad: float = 0.0       # rough walls (Mosaic 2.4): besides the specular
    roughness_loss_db: float = 10.0       # facet, its neighbours in the branch scatter too,
    #                                       down by loss + a Gaussian lobe of this width; 0 off
    orders: tuple[int, ...] = (1, 2, 3)
    # -- measurement "array" (issue 13; radar_model/array.py, radar.measure_array) ------
    # MEASUREMENTS; None: "array" (the default, README "Measurement"), or "points" for
    # an ideal radar (the exact geometry is the points mode's)
    measurement: str | None = None
    array: ArrayLayout = ArrayLayout()    # [radar.array]
    # antenna patterns (radar_model/antenna.py: Gaussian main lobes fitted to the 3 dB
    # beamwidths, one-way, applied per leg): the ASN850 sheet's assumed figures
    antenna_pattern: bool | None = None   # None: on in array mode, off in points mode
    tx_az_bw_rad: float = math.radians(25.5)   # FOV edge = two-way -3 dB (asn850.toml)
    tx_el_bw_rad: float = math.radians(10.0)
    rx_az_bw_rad: float = math.radians(25.5)
    rx_el_bw_rad: float = math.radians(10.0)
    tilt_rad: float = math.radians(2.0)   # downward: atan(5.1 / 150) rounded (asn850.toml)
    # the road-reflected ray of every radar leg in the coherent sum (radar_model/lobing.py,
    # ITU-R P.2040 concrete at the carrier); None: on in array mode (unless road_bounces
    # models the road), off in points mode
    road_lobing: bool | None = None
    polarization: str = "V"               # asn850.toml: series-fed patch columns

    def __post_init__(self):
        object.__setattr__(self, "orders", tuple(int(o) for o in self.orders))
        if self.measurement is None:
            object.__setattr__(self, "measurement", "points" if self.ideal is True else "array")
        if self.measurement not in MEASUREMENTS:
            raise ValueError(f"RadarSpec.measurement must be one of {', '.join(MEASUREMENTS)}, "
                             f"got {self.measurement!r}")
        if isinstance(self.array, dict):
            try:
                lay = from_table(ArrayLayout, self.array, "radar.array")
            except ValueError as exc:
                msg = str(exc).removeprefix("[radar.array] ")
                sep = "." if msg.split(" ", 1)[0] in ArrayLayout.__dataclass_fields__ else ": "
                raise ValueError(f"array{sep}{msg}") from None
            object.__setattr__(self, "array", lay)
        if not isinstance(self.array, ArrayLayout):
            raise ValueError(f"RadarSpec.array must be a [radar.array] table, got {self.array!r}")
        array_mode = self.measurement == "array"
        for name in ("antenna_pattern", "road_lobing"):
            v = getattr(self, name)
            if v is None:
                object.__setattr__(self, name, array_mode and not (
                    name == "road_lobing" and self.road_bounces is True))
            elif not isinstance(v, bool):
                raise ValueError(f"RadarSpec.{name} must be true or false, got {v!r}")
        if self.polarization not in ("H", "V"):
            raise ValueError(f"RadarSpec.polarization must be 'H' or 'V', got "
                             f"{self.polarization!r}")
        for name in ("tx_az_bw_rad", "tx_el_bw_rad", "rx_az_bw_rad", "rx_el_bw_rad"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                    and 0 < v <= MAX_BEAMWIDTH_RAD):
                raise ValueError(f"RadarSpec.{name} must be in (0, {MAX_BEAMWIDTH_RAD:.4g}] "
                                 f"rad, got {v!r}")
        if not (isinstance(self.tilt_rad, (int, float)) and not isinstance(self.tilt_rad, bool)
                and abs(self.tilt_rad) <= MAX_TILT_RAD):
            raise ValueError(f"RadarSpec.tilt_rad must be within +-{MAX_TILT_RAD:.4g} rad, got "
                             f"{self.tilt_rad!r}")
        if array_mode and self.ideal:
            raise ValueError("RadarSpec.ideal is the points mode's exact geometry; measurement "
                             "'array' always measures (noise, CFAR): set measurement = "
                             "'points' for an ideal radar")
        if self.road_lobing and self.road_bounces:
            raise ValueError("RadarSpec.road_lobing and road_bounces both model the road's "
                             "reflection: set at most one of them true")
        if not (isinstance(self.frame_rate_hz, (int, float)) and not isinstance(
                self.frame_rate_hz, bool) and 0 < self.frame_rate_hz <= MAX_FRAME_RATE_HZ):
            raise ValueError(f"RadarSpec.frame_rate_hz must be in (0, {MAX_FRAME_RATE_HZ:g}] Hz "
                             f"(README \"Bounds\"), got {self.frame_rate_hz!r}")
        if not (isinstance(self.clutter_per_frame, (int, float))
                and 0 <= self.clutter_per_frame <= MAX_CLUTTER_PER_FRAME):
            raise ValueError(f"RadarSpec.clutter_per_frame must be in [0, "
                             f"{MAX_CLUTTER_PER_FRAME:g}] (README \"Bounds\"), got "
                             f"{self.clutter_per_frame!r}")
        if self.snr_ref_db is None and not array_mode:
            object.__setattr__(self, "snr_ref_db", POINTS_SNR_REF_DB)
        for name in ("snr_ref_db", "carrier_hz", "pfa"):
            v = getattr(self, name)
            if v is None and name == "snr_ref_db":
                continue                 # array mode: resolved below, after the checks
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"RadarSpec.{name} must be a finite number, got {v!r}")
        for name in ("carrier_hz", "range_ref_m", "rcs_ref_m2", "range_res_m",
                     "azimuth_res_rad", "doppler_res_mps", "azimuth_fov_rad", "max_range_m",
                     "frame_rate_hz"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"RadarSpec.{name} must be a finite number > 0, got {v!r}")
        for name in ("range_noise_m", "azimuth_noise_rad", "doppler_noise_mps",
                     "static_filter_mps", "clutter_per_frame", "min_range_m", "roughness_lobe_rad",
                     "roughness_loss_db"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"RadarSpec.{name} must be a finite number >= 0, got {v!r}")
        if not 0 < self.pfa < 1:
            raise ValueError(f"RadarSpec.pfa must be in (0, 1), got {self.pfa!r}")
        if self.min_range_m >= self.max_range_m:
            raise ValueError("RadarSpec.min_range_m must be < max_range_m")
        if self.azimuth_fov_rad >= 2 * math.pi:
            raise ValueError("RadarSpec.azimuth_fov_rad must be < 2 pi")
        if not (isinstance(self.max_points, int) and not isinstance(self.max_points, bool)
                and 1 <= self.max_points <= MAX_POINTS):
            raise ValueError(f"RadarSpec.max_points must be an integer in [1, {MAX_POINTS}] "
                             f"(README \"Bounds\"), got {self.max_points!r}")
        if self.azimuth_mode not in ("arrival", "mimo"):
            raise ValueError(f"RadarSpec.azimuth_mode must be 'arrival' or 'mimo', got "
                             f"{self.azimuth_mode!r}")
        if self.wall_reflection not in WALL_REFLECTIONS:
            raise ValueError(f"RadarSpec.wall_reflection must be one of "
                             f"{', '.join(WALL_REFLECTIONS)}, got {self.wall_reflection!r}")
        if not isinstance(self.vehicle_templates, str) or not self.vehicle_templates:
            raise ValueError(f"RadarSpec.vehicle_templates must be 'grid', 'per_face' or a "
                             f"folder, got {self.vehicle_templates!r}")
        from .vehicles import TemplateError, template_set
        try:
            template_set(self.vehicle_templates)     # a bad file fails here, named
        except TemplateError as exc:
            raise ValueError(f"RadarSpec.vehicle_templates: {exc}") from None
        if self.wall_model not in ("specular", "relay"):
            raise ValueError(f"RadarSpec.wall_model must be 'specular' or 'relay', got "
                             f"{self.wall_model!r}")
        if not set(self.orders) <= {1, 2, 3} or not self.orders:
            raise ValueError(f"RadarSpec.orders must be a non-empty subset of (1, 2, 3), got "
                             f"{self.orders!r}")
        # -- measurement "array": after every field above is known to be sane ----------
        lay = self.array
        if array_mode and isinstance(lay.n_tx, int) and isinstance(lay.n_rx, int) and (
                lay.n_tx >= 1 and lay.n_rx >= 1 and lay.n_tx * lay.n_rx < 2):
            raise ValueError(f"RadarSpec.array.n_tx x n_rx must be >= 2 virtual channels (one "
                             f"channel has a flat angle spectrum: no azimuth, no peak), got "
                             f"{lay.n_tx} x {lay.n_rx}")
        if array_mode:
            self.array_spec()            # a layout that cannot work fails here, named
            # the chirp train (n_chirps per TX; TDM: the TX share it) must fit in a frame
            train_s = self.array.n_chirps * self.array_spec().chirp_period_s
            if train_s > 1 / self.frame_rate_hz:
                raise ValueError(
                    f"RadarSpec.doppler_res_mps = {self.doppler_res_mps!r} needs a "
                    f"{train_s * 1e3:.4g} ms chirp train (lambda / (2 doppler_res)), longer "
                    f"than a frame (1 / frame_rate_hz = {1e3 / self.frame_rate_hz:.4g} ms); "
                    f"allowed: doppler_res_mps >= "
                    f"{self.wavelength_m * self.frame_rate_hz / 2:.4g}")
        if self.snr_ref_db is None:
            object.__setattr__(self, "snr_ref_db", array_reference_snr_db(self))

    def with_measurement(self, measurement: str) -> "RadarSpec":
        """This spec measuring with ``measurement``, the mode-dependent fields
        (snr_ref_db, antenna_pattern, road_lobing) re-resolved for it. (Found in
        review: dataclasses.replace(spec, measurement="array") keeps the points mode's
        resolved 40 dB, no pattern and no lobing.)"""
        return dataclasses.replace(self, measurement=measurement, snr_ref_db=None,
                                   antenna_pattern=None, road_lobing=None)

    def array_spec(self):
        """The radar_model.array.ArraySpec of measurement "array": the [radar.array]
        layout with this spec's carrier, range and Doppler resolution, range gate, field
        of view and Pfa (chirp period lambda / (2 n_chirps doppler_res)). ValueError,
        one line naming the [radar] or [radar.array] field, if it cannot work."""
        return _array_spec(self)

    @property
    def threshold_db(self) -> float:
        """Detection threshold on SNR, dB: 10 log10(-ln Pfa) (square-law detector)."""
        return 10 * math.log10(-math.log(self.pfa))

    @property
    def wavelength_m(self) -> float:
        return SPEED_OF_LIGHT_MPS / self.carrier_hz

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["orders"] = list(self.orders)
        return d

    @classmethod
    def from_dict(cls, table: dict, where: str = "radar") -> "RadarSpec":
        return from_table(cls, table, where)

    def to_toml(self) -> str:
        return tomli_w.dumps(self.to_dict())

    @classmethod
    def from_toml(cls, text: str) -> "RadarSpec":
        return cls.from_dict(tomllib.loads(text))


#: ArraySpec fields that come from RadarSpec, by the RadarSpec field they come from
_FROM_RADAR = {"carrier_hz": "carrier_hz", "bandwidth_hz": "range_res_m",
               "chirp_period_s": "doppler_res_mps", "max_range_m": "max_range_m",
               "azimuth_fov_rad": "azimuth_fov_rad", "pfa": "pfa"}


@functools.lru_cache(maxsize=64)
def _array_spec(spec: RadarSpec):
    from .array import ArraySpec

    lay = spec.array
    kw = dataclasses.asdict(lay)
    lam = SPEED_OF_LIGHT_MPS / spec.carrier_hz
    try:
        return ArraySpec(carrier_hz=spec.carrier_hz,
                         bandwidth_hz=SPEED_OF_LIGHT_MPS / (2 * spec.range_res_m),
                         chirp_period_s=lam / (2 * lay.n_chirps * spec.doppler_res_mps),
                         max_range_m=spec.max_range_m, azimuth_fov_rad=spec.azimuth_fov_rad,
                         pfa=spec.pfa, **kw)
    except ValueError as exc:
        msg = str(exc)
        field = msg.split(" ", 1)[0].removeprefix("ArraySpec.").rstrip(":")
        if field in _FROM_RADAR:
            raise ValueError(f"RadarSpec.{_FROM_RADAR[field]} does not give a working array "
                             f"waveform: {msg}") from None
        raise ValueError(f"RadarSpec.array.{msg.removeprefix('ArraySpec.')}") from None


def array_reference_snr_db(spec: RadarSpec) -> float:
    """snr_ref_db of measurement "array" when none is given: the radar's hardware
    sensitivity, fixed by the ASN850 sheet and scaled by the radar equation to this
    spec's hardware, never by its mount:

        SNR_ref = S_sheet + 10 log(M / M_sheet) + 10 log(D_tx / D_tx,sheet)
                  + 10 log(D_rx / D_rx,sheet)

    S_sheet (sheet_array_snr_db) is the SNR (rcs_ref at range_ref, beamformed with
    rectangular windows) at which the sheet's own radar - its 6 x 8 channels, beams,
    tilt, the default CA-CFAR ring and Hann windows - detects the sheet's car with
    its Pd at its max range (datasheet.reference_snr_db(chain="array"): the exact Pd
    of a Swerling I target through NCI and CA-CFAR). M = n_tx n_rx: the beamformed
    SNR grows with the channels (TDM: each TX its own chirps, each RX integrating
    them); D = 41253 / (bw_az bw_el) the Kraus directivity of the TX and RX elements
    (a narrower beam has more gain on boresight). The tilt, the pattern switch, the
    windows, CFAR and Pfa are not in it: they act through the chain itself, so a
    what-if on them shows their effect (found in review: a per-spec calibration made
    a 6 deg tilt raise the sensitivity by exactly the far car's pattern loss)."""
    from .datasheet import load_datasheet

    ds = load_datasheet("asn850")
    lay = spec.array
    d_tx = math.radians(ds.tx_az_bw_deg) * math.radians(ds.tx_el_bw_deg) / (
        spec.tx_az_bw_rad * spec.tx_el_bw_rad)
    d_rx = math.radians(ds.rx_az_bw_deg) * math.radians(ds.rx_el_bw_deg) / (
        spec.rx_az_bw_rad * spec.rx_el_bw_rad)
    return (sheet_array_snr_db(spec.range_ref_m, spec.rcs_ref_m2)
            + 10 * math.log10(lay.n_tx * lay.n_rx / ds.n_virtual)
            + 10 * math.log10(d_tx) + 10 * math.log10(d_rx))


@functools.lru_cache(maxsize=8)
def sheet_array_snr_db(range_ref_m: float = 100.0, rcs_ref_m2: float = 1.0) -> float:
    """The ASN850 sheet's reference SNR for array mode (array_reference_snr_db): 41.64
    dB for 1 m^2 at 100 m (its car 0.75 m up, CALIBRATION_TARGET_HEIGHT_M)."""
    from .datasheet import load_datasheet

    return load_datasheet("asn850").reference_snr_db(
        range_ref_m, rcs_ref_m2, target_height_m=CALIBRATION_TARGET_HEIGHT_M, chain="array")


#: Height of the calibration car's return, m: assumed, a passenger car's bumper-to-bonnet
#: middle (its centres sit 0.3-1.2 m up, radar_model/scene.py).
CALIBRATION_TARGET_HEIGHT_M = 0.75


@dataclass(frozen=True)
class RadarPose:
    """Where the radar is: position (tunnel frame, m) and yaw (rad CCW from +x) of its
    boresight; the boresight is horizontal."""

    x: float
    y: float
    z: float
    yaw: float

    def __post_init__(self):
        for name in ("x", "y", "z", "yaw"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"RadarPose.{name} must be a finite number, got {v!r}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, table: dict, where: str = "radar.pose") -> "RadarPose":
        return from_table(cls, table, where)


PLACEMENTS = ("entrance", "exit", "wall")


def pose_problem(spec, pose: RadarPose) -> str | None:
    """Why a radar cannot stand at ``pose`` in tunnel ``spec`` (a TunnelSpec), or None:
    the checks radar.Radar makes when it is built, made before any network is.

    The position must be inside the cross-section and on the roads (station in
    [-approach_m, length_m + departure_m]); the boresight within
    constants.MAX_YAW_OFF_ROAD_RAD of the road's heading there, either way."""
    from sumo_networks import geometry

    from .constants import MAX_YAW_OFF_ROAD_RAD

    s, n = geometry.tunnel_to_road(spec, pose.x, pose.y)
    s, n = float(s), float(n)
    if not (-spec.approach_m <= s <= spec.length_m + spec.departure_m):
        return (f"x, y, z = ({pose.x}, {pose.y}, {pose.z}) is at station {s:.1f} m, off the "
                f"roads; allowed: stations [{-spec.approach_m:g}, "
                f"{spec.length_m + spec.departure_m:g}] m")
    if not bool(geometry.inside_cross_section(spec, n, pose.z)):
        return (f"x, y, z = ({pose.x}, {pose.y}, {pose.z}) is outside the tunnel cross-section "
                f"(lateral {n:.2f} m, R={spec.radius_m}, H_center={spec.center_height_m})")
    _, _, road_h = geometry.centerline_at_s(spec, s)
    if abs(math.cos(pose.yaw - float(road_h))) < math.cos(MAX_YAW_OFF_ROAD_RAD):
        return (f"yaw = {pose.yaw:.3f} rad faces away from the road (road heading "
                f"{float(road_h):.3f} rad); allowed: within "
                f"{math.degrees(MAX_YAW_OFF_ROAD_RAD):.0f} deg of the road, either way")
    return None


def placement_pose(spec, placement: str, height_m: float = 5.1,
                   wall_offset_m: float | None = None) -> RadarPose:
    """The pose of a named placement in tunnel ``spec`` (a TunnelSpec).

    * ``entrance``: at the entrance portal (s = 0) on the axis, looking along +s.
    * ``exit``: at the exit portal (s = length) on the axis, looking back along -s.
    * ``wall``: at the entrance on the upper left side wall (the public tunnel),
      looking along +s (the direction of traffic, as in mmTunnel Section 4.1);
      its lateral offset is where the cross-section is ``height_m`` high,
      constants.WALL_INSET_M (0.3 m) in from the wall, unless ``wall_offset_m`` is given.

    Raises ValueError for an unknown placement or a pose outside the cross-section.
    """
    from sumo_networks import geometry

    if placement not in PLACEMENTS:
        raise ValueError(f"radar placement must be one of {PLACEMENTS}, got "
                         f"{placement!r}{nearest_name(str(placement), PLACEMENTS, NAME_HINT_CUTOFF)}")
    if placement == "exit":
        s, n, flip = spec.length_m, 0.0, math.pi
    elif placement == "entrance":
        s, n, flip = 0.0, 0.0, 0.0
    else:
        dz = height_m - spec.center_height_m
        if abs(dz) >= spec.radius_m:
            raise ValueError(f"radar height_m={height_m} is outside the cross-section")
        n = wall_offset_m if wall_offset_m is not None else (
            math.sqrt(spec.radius_m**2 - dz**2) - WALL_INSET_M)
        s, flip = 0.0, 0.0
    if not bool(geometry.inside_cross_section(spec, n, height_m)):
        raise ValueError(f"radar height_m={height_m} at lateral offset {n:.2f} m is outside "
                         f"the tunnel cross-section (R={spec.radius_m}, "
                         f"H_center={spec.center_height_m}); allowed heights: (0, "
                         f"{float(geometry.roof_height(spec, n)):.2f}]")
    x, y = geometry.road_to_tunnel(spec, s, n)
    _, _, h = geometry.centerline_at_s(spec, s)
    return RadarPose(float(x), float(y), float(height_m), float(h) + flip)
