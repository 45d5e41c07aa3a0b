"""A radar's datasheet: the figures a RadarSpec is derived from, read from TOML.

    ds = load_datasheet("asn850")           # radar_model/datasheets/asn850.toml
    ds = load_datasheet("my_radar.toml")    # or any path to a file of the same keys
    ds.reference_snr_db()                   # RadarSpec.snr_ref_db from Pd at max range

Each figure's source (or "assumed: why") is a comment beside it in the TOML; the
fields are documented on :class:`Datasheet`. Loading validates types strictly (a
string, a bool or 2.7 where an integer is due is refused) and the bounds below,
each error one line naming the field.

Sensitivity (:func:`reference_snr_db`): the datasheet's max range is read as "a
car (RCS sigma_car) is detected there with probability Pd". For a Swerling I
target (exponential power: the coherent sum of a car's many scattering centres
fluctuates so from frame to frame) and a square-law detector with threshold
T = -ln(Pfa) on noise-normalised power, Pd = Pfa^(1 / (1 + SNR)), so the mean SNR
needed is SNR_req = ln(Pfa) / ln(Pd) - 1. The radar equation scales it to the
RadarSpec reference (rcs_ref at range_ref), as radar.direct_paths does:

    SNR_ref = SNR_req - 10 log(sigma_car / sigma_ref) + 40 log(R_max / R_ref) - G_pat

with G_pat the two-way antenna gain (dB, <= 0) towards the car at R_max relative
to boresight (0 when the pattern is not applied).

Array mode (``reference_snr_db(chain="array")``, radar_model/array.py) detects
differently: the windows' ENBW raises the per-cell noise, M = n_tx x n_rx channels
are integrated non-coherently and CA-CFAR sets the threshold from N training cells.
array_detection_probability is that detector's exact Pd (derivation in its
docstring) and required_array_snr its inverse; SNR_req is then the beamformed
peak's SNR with rectangular windows, scaled to the reference as above. For the
shipped asn850 (M 48, N 144, Hann x Hann ENBW 2.25) it needs 8.3 dB more than
chain="points": 3.5 dB ENBW, 4.8 dB non-coherent integration over 48 channels
against one coherent look, 0.03 dB CFAR against a known noise floor.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import scipy.integrate
import scipy.optimize
import scipy.special

from sumo_networks.spec import from_table

from .antenna import MAX_BEAMWIDTH_RAD, MAX_TILT_RAD, Beam
from .array import WINDOWS, cfar_alpha, enbw_bins
from .constants import SPEED_OF_LIGHT_MPS
from .spec import MAX_FRAME_RATE_HZ, MAX_POINTS

# -- bounds (each keeps a derived RadarSpec or an array-mode frame's cost sane) ----------
#: Carrier band accepted, Hz: 1-300 GHz. Radar models here are mm-wave (24/60/77/79 GHz);
#: outside it ITU-R P.2040's material models (lobing) are not defined.
MIN_CARRIER_HZ, MAX_CARRIER_HZ = 1e9, 300e9
#: Longest max range, m: 2000. Far-range traffic radars reach 300-500 m; the range axis
#: (max_range / range_res cells) and every path search grow with it.
MAX_RANGE_M = 2000.0
#: Most TX and RX channels: 48 and 64 (a 4-chip cascade has 12 x 16); the virtual array
#: (n_tx x n_rx, at most MAX_VIRTUAL) is the per-cell channel count of array mode.
MAX_TX, MAX_RX, MAX_VIRTUAL = 48, 64, 1024
#: Most chirps per TX per frame: 4096 (Doppler bins; radars use 64-512).
MAX_CHIRPS = 4096
#: Highest mount, m: 20 (gantries and tunnel roofs are 5-8 m; the pattern and lobing
#: geometry assume a roadside mount).
MAX_MOUNT_HEIGHT_M = 20.0
#: TX power per channel accepted, dBm: -30 to 40 (mm-wave transceivers give 10-15 dBm).
TX_POWER_DBM_RANGE = (-30.0, 40.0)
#: Noise figure accepted, dB: 0 to 40 (77 GHz receivers are 10-15 dB).
NOISE_FIGURE_DB_RANGE = (0.0, 40.0)
#: Boltzmann constant, J/K (exact, SI 2019); standard noise temperature T0, K (IEEE).
BOLTZMANN_J_PER_K = 1.380649e-23
NOISE_TEMPERATURE_K = 290.0
#: A datasheet name (the file stem under radar_model/datasheets/): letters, digits, _ -.
_NAME = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


@dataclass(frozen=True)
class Datasheet:
    """A radar's figures. Units in the names (Hz, m, deg, m/s, dBm, dB; wl =
    wavelengths). Every field is required.

    name: the radar. band_low_hz, band_high_hz, carrier_hz: its band and carrier.
    range_res_m: range resolution (sets the bandwidth c / (2 res)).
    min_range_m, max_range_m: sensing range; pd_at_max_range: detection probability of
    a max_range_rcs_m2 target at max_range_m; pfa: CFAR false-alarm probability per cell.
    azimuth_fov_deg: full azimuth field of view. n_tx, n_rx: channels of a TDM-MIMO
    horizontal linear array, RX spaced rx_spacing_wl, TX spaced tx_spacing_wl.
    azimuth_accuracy_deg: 1-sigma azimuth accuracy of a strong point target.
    tx_/rx_ az_/el_ bw_deg: one-way 3 dB full beamwidths of the TX and RX elements;
    mount_tilt_deg: downward boresight tilt; mount_height_m: mount height above the
    road; polarization: "H" or "V". frame_rate_hz: frames per second.
    doppler_res_mps: Doppler (radial speed) resolution; n_chirps: chirps per TX per
    frame. max_targets: most points a frame reports. tx_power_dbm: per TX channel;
    noise_figure_db: receiver noise figure.
    """

    name: str
    band_low_hz: float
    band_high_hz: float
    carrier_hz: float
    range_res_m: float
    min_range_m: float
    max_range_m: float
    pd_at_max_range: float
    max_range_rcs_m2: float
    pfa: float
    azimuth_fov_deg: float
    n_tx: int
    n_rx: int
    rx_spacing_wl: float
    tx_spacing_wl: float
    azimuth_accuracy_deg: float
    tx_az_bw_deg: float
    rx_az_bw_deg: float
    tx_el_bw_deg: float
    rx_el_bw_deg: float
    mount_tilt_deg: float
    mount_height_m: float
    polarization: str
    frame_rate_hz: float
    doppler_res_mps: float
    n_chirps: int
    max_targets: int
    tx_power_dbm: float
    noise_figure_db: float

    def __post_init__(self):
        if not (isinstance(self.name, str) and self.name.strip()):
            raise ValueError(f"name must be a non-empty string, got {self.name!r}")
        ints = ("n_tx", "n_rx", "n_chirps", "max_targets")
        for f in self.__dataclass_fields__:
            v = getattr(self, f)
            if f in ints:
                if isinstance(v, bool) or not isinstance(v, int):
                    raise ValueError(f"{f} must be an integer, got {v!r}")
            elif f not in ("name", "polarization"):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ValueError(f"{f} must be a finite number, got {v!r}")
        positive = ("range_res_m", "min_range_m", "max_range_rcs_m2", "rx_spacing_wl",
                    "tx_spacing_wl", "azimuth_accuracy_deg", "mount_height_m",
                    "doppler_res_mps", "frame_rate_hz")
        for f in positive:
            if not getattr(self, f) > 0:
                raise ValueError(f"{f} must be > 0, got {getattr(self, f)!r}")
        if not MIN_CARRIER_HZ <= self.band_low_hz < self.band_high_hz <= MAX_CARRIER_HZ:
            raise ValueError(f"band_low_hz < band_high_hz must lie in [{MIN_CARRIER_HZ:g}, "
                             f"{MAX_CARRIER_HZ:g}] Hz, got {self.band_low_hz!r}, "
                             f"{self.band_high_hz!r}")
        if not self.band_low_hz <= self.carrier_hz <= self.band_high_hz:
            raise ValueError(f"carrier_hz must be in the band [{self.band_low_hz:g}, "
                             f"{self.band_high_hz:g}] Hz, got {self.carrier_hz!r}")
        if self.bandwidth_hz > self.band_high_hz - self.band_low_hz:
            raise ValueError(f"range_res_m = {self.range_res_m!r} needs {self.bandwidth_hz:.4g} "
                             f"Hz of bandwidth, more than the band's "
                             f"{self.band_high_hz - self.band_low_hz:.4g} Hz")
        if not self.min_range_m < self.max_range_m <= MAX_RANGE_M:
            raise ValueError(f"max_range_m must be in (min_range_m, {MAX_RANGE_M:g}] m, got "
                             f"{self.max_range_m!r} (min_range_m {self.min_range_m!r})")
        if not 0 < self.pfa < 1:
            raise ValueError(f"pfa must be in (0, 1), got {self.pfa!r}")
        if not self.pfa < self.pd_at_max_range < 1:
            raise ValueError(f"pd_at_max_range must be in (pfa, 1), got "
                             f"{self.pd_at_max_range!r}")
        if not 0 < self.azimuth_fov_deg < 180:
            raise ValueError(f"azimuth_fov_deg must be in (0, 180), got {self.azimuth_fov_deg!r}")
        for f, top in (("n_tx", MAX_TX), ("n_rx", MAX_RX), ("n_chirps", MAX_CHIRPS),
                       ("max_targets", MAX_POINTS)):
            if not 1 <= getattr(self, f) <= top:
                raise ValueError(f"{f} must be an integer in [1, {top}], got {getattr(self, f)!r}")
        if self.n_virtual > MAX_VIRTUAL:
            raise ValueError(f"n_tx x n_rx must be at most {MAX_VIRTUAL} virtual channels, got "
                             f"{self.n_tx} x {self.n_rx} = {self.n_virtual}")
        # an FFT beamformer over a uniform virtual array of spacing d (wavelengths)
        # tells sin(theta) apart modulo 1/d: the field of view must span less
        d_v = self.virtual_spacing_wl
        if d_v * 2 * math.sin(math.radians(self.azimuth_fov_deg) / 2) >= 1:
            raise ValueError(f"the virtual array (spacing {d_v:g} wavelengths) aliases inside "
                             f"azimuth_fov_deg = {self.azimuth_fov_deg!r}: needs spacing < "
                             f"1 / (2 sin(fov / 2)) = "
                             f"{1 / (2 * math.sin(math.radians(self.azimuth_fov_deg) / 2)):.3g}")
        if self.azimuth_accuracy_deg >= self.azimuth_fov_deg:
            raise ValueError(f"azimuth_accuracy_deg must be < azimuth_fov_deg, got "
                             f"{self.azimuth_accuracy_deg!r}")
        top_bw = math.degrees(MAX_BEAMWIDTH_RAD)
        for f in ("tx_az_bw_deg", "rx_az_bw_deg", "tx_el_bw_deg", "rx_el_bw_deg"):
            if not 0 < getattr(self, f) <= top_bw:
                raise ValueError(f"{f} must be in (0, {top_bw:g}] deg, got {getattr(self, f)!r}")
        if abs(self.mount_tilt_deg) > math.degrees(MAX_TILT_RAD):
            raise ValueError(f"mount_tilt_deg must be within +-{math.degrees(MAX_TILT_RAD):g} "
                             f"deg, got {self.mount_tilt_deg!r}")
        if self.mount_height_m > MAX_MOUNT_HEIGHT_M:
            raise ValueError(f"mount_height_m must be in (0, {MAX_MOUNT_HEIGHT_M:g}] m, got "
                             f"{self.mount_height_m!r}")
        if self.polarization not in ("H", "V"):
            raise ValueError(f"polarization must be 'H' or 'V', got {self.polarization!r}")
        if self.frame_rate_hz > MAX_FRAME_RATE_HZ:
            raise ValueError(f"frame_rate_hz must be in (0, {MAX_FRAME_RATE_HZ:g}] Hz, got "
                             f"{self.frame_rate_hz!r}")
        # the chirps of all TX must fit in one frame
        if self.n_chirps * self.n_tx * self.chirp_period_s > 1 / self.frame_rate_hz:
            raise ValueError(f"doppler_res_mps = {self.doppler_res_mps!r} needs a "
                             f"{self.coherent_time_s * 1e3:.3g} ms chirp train, longer than a "
                             f"frame (1 / frame_rate_hz = {1e3 / self.frame_rate_hz:.3g} ms)")
        for f, (lo, hi) in (("tx_power_dbm", TX_POWER_DBM_RANGE),
                            ("noise_figure_db", NOISE_FIGURE_DB_RANGE)):
            if not lo <= getattr(self, f) <= hi:
                raise ValueError(f"{f} must be in [{lo:g}, {hi:g}], got {getattr(self, f)!r}")

    # -- derived figures ----------------------------------------------------------------

    @property
    def wavelength_m(self) -> float:
        return SPEED_OF_LIGHT_MPS / self.carrier_hz

    @property
    def bandwidth_hz(self) -> float:
        """Swept bandwidth, Hz: c / (2 range_res)."""
        return SPEED_OF_LIGHT_MPS / (2 * self.range_res_m)

    @property
    def n_virtual(self) -> int:
        return self.n_tx * self.n_rx

    def virtual_positions_wl(self) -> np.ndarray:
        """(n_tx * n_rx,) virtual element positions along the array, wavelengths, TX-major
        (tx i, rx j at i tx_spacing + j rx_spacing). A new array."""
        return (np.arange(self.n_tx)[:, None] * self.tx_spacing_wl
                + np.arange(self.n_rx)[None, :] * self.rx_spacing_wl).ravel()

    @property
    def virtual_spacing_wl(self) -> float:
        """Smallest gap between distinct virtual positions, wavelengths."""
        u = np.unique(np.round(self.virtual_positions_wl(), 9))
        return float(np.diff(u).min()) if len(u) > 1 else self.rx_spacing_wl

    @property
    def aperture_wl(self) -> float:
        """Virtual aperture, wavelengths: span of the positions plus one spacing."""
        p = self.virtual_positions_wl()
        return float(p.max() - p.min()) + self.virtual_spacing_wl

    @property
    def azimuth_res_rad(self) -> float:
        """Rayleigh resolution at boresight of the virtual aperture, rad: 1 / aperture
        (wavelengths), = 2 / N for N elements at lambda / 2."""
        return 1.0 / self.aperture_wl

    @property
    def coherent_time_s(self) -> float:
        """Chirp-train length the Doppler resolution needs, s: lambda / (2 dv)."""
        return self.wavelength_m / (2 * self.doppler_res_mps)

    @property
    def chirp_period_s(self) -> float:
        """One chirp slot, s: the chirp train shared by n_tx x n_chirps chirps (TDM)."""
        return self.coherent_time_s / (self.n_chirps * self.n_tx)

    @property
    def max_speed_mps(self) -> float:
        """Unambiguous radial speed, m/s: +-lambda / (4 n_tx T_chirp) (TDM MIMO)."""
        return self.wavelength_m / (4 * self.n_tx * self.chirp_period_s)

    @property
    def tx_directivity_dbi(self) -> float:
        """Kraus's directivity 41253 / (bw_az bw_el) (deg^2) of a TX element, dBi."""
        return 10 * math.log10(41253.0 / (self.tx_az_bw_deg * self.tx_el_bw_deg))

    @property
    def eirp_dbm(self) -> float:
        """Peak EIRP of one TX channel, dBm (TDM: one TX at a time)."""
        return self.tx_power_dbm + self.tx_directivity_dbi

    def radar_equation_snr_db(self, range_m: float, rcs_m2: float,
                              loss_db: float = 0.0) -> float:
        """Mean SNR (dB) after range-Doppler-angle processing of a ``rcs_m2`` scatterer
        at ``range_m`` on boresight from the power figures (a cross-check of
        :meth:`reference_snr_db`, whose figures are not public):

            SNR = P_t G_t G_r lambda^2 sigma (n_rx T_coh) / ((4 pi)^3 R^4 k T0 F L)

        TDM MIMO: one TX at a time for the whole chirp train T_coh, each of the n_rx
        receivers integrating it, the virtual-array beamformer summing coherently;
        G_t = G_r the Kraus directivity (RX elements of the RX beamwidths), T0 = 290 K."""
        g_rx = 10 * math.log10(41253.0 / (self.rx_az_bw_deg * self.rx_el_bw_deg))
        return (self.tx_power_dbm - 30 + self.tx_directivity_dbi + g_rx
                + 20 * math.log10(self.wavelength_m) + 10 * math.log10(rcs_m2)
                + 10 * math.log10(self.n_rx * self.coherent_time_s)
                - 30 * math.log10(4 * math.pi) - 40 * math.log10(range_m)
                - 10 * math.log10(BOLTZMANN_J_PER_K * NOISE_TEMPERATURE_K)
                - self.noise_figure_db - loss_db)

    def tx_beam(self) -> Beam:
        return Beam(math.radians(self.tx_az_bw_deg), math.radians(self.tx_el_bw_deg),
                    math.radians(self.mount_tilt_deg))

    def rx_beam(self) -> Beam:
        return Beam(math.radians(self.rx_az_bw_deg), math.radians(self.rx_el_bw_deg),
                    math.radians(self.mount_tilt_deg))

    def pattern_gain_db(self, range_m: float, target_height_m: float) -> float:
        """Two-way antenna gain, dB (<= 0), towards a scatterer ``target_height_m`` above
        the road at horizontal distance ``range_m`` on the boresight azimuth."""
        el = math.atan2(target_height_m - self.mount_height_m, range_m)
        return float(self.tx_beam().gain_db(0.0, el) + self.rx_beam().gain_db(0.0, el))

    def cfar_ring_cells(self, cfar_guard: int = 2, cfar_train: int = 4) -> int:
        """Training cells N of array mode's CA-CFAR ring (array.ArraySpec): the square
        of half-width g + t about the cell under test less the guard square of g,
        (2 (g + t) + 1)^2 - (2 g + 1)^2; ValueError unless g >= 0, t >= 1 (integers)
        and the outer square fits in the n_chirps Doppler bins."""
        g, t = cfar_guard, cfar_train
        for f, v, lo in (("cfar_guard", g, 0), ("cfar_train", t, 1)):
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"{f} must be an integer >= {lo}, got {v!r}")
        if 2 * (g + t) + 1 > self.n_chirps:
            raise ValueError(f"cfar_guard + cfar_train = {g + t} is too wide for "
                             f"n_chirps={self.n_chirps} Doppler bins")
        return (2 * (g + t) + 1) ** 2 - (2 * g + 1) ** 2

    def window_enbw(self, range_window: str = "hann", doppler_window: str = "hann") -> float:
        """Product of the range and Doppler windows' equivalent noise bandwidths, bins
        (array.enbw_bins; range window over ceil(max_range / range_res) + 1 bins as
        array.ArraySpec.n_range_bins, Doppler window over n_chirps)."""
        for f, w in (("range_window", range_window), ("doppler_window", doppler_window)):
            if w not in WINDOWS:
                raise ValueError(f"{f} must be one of {sorted(WINDOWS)}, got {w!r}")
        n_range = int(math.ceil(self.max_range_m / self.range_res_m)) + 1
        return enbw_bins(range_window, n_range) * enbw_bins(doppler_window, self.n_chirps)

    def reference_snr_db(self, range_ref_m: float = 100.0, rcs_ref_m2: float = 1.0,
                         target_height_m: float | None = None, chain: str = "points",
                         cfar_guard: int = 2, cfar_train: int = 4,
                         range_window: str = "hann", doppler_window: str = "hann") -> float:
        """RadarSpec.snr_ref_db (mean SNR of rcs_ref at range_ref on boresight) that
        detects this sheet's max_range_rcs_m2 target at max_range_m with probability
        pd_at_max_range at pfa (module docstring); with ``target_height_m`` the
        antenna pattern's two-way gain towards it is made up for.

        ``chain``: "points" (the square-law detector on one channel, required_snr; the
        CFAR and window arguments are not used) or "array" (the array chain's exact Pd,
        required_array_snr: M = n_virtual channels, N = cfar_ring_cells(cfar_guard,
        cfar_train) training cells, the windows' window_enbw; the SNR is then that of
        the beamformed peak with rectangular windows, as array mode defines it)."""
        g = 0.0 if target_height_m is None else self.pattern_gain_db(self.max_range_m,
                                                                      target_height_m)
        if chain == "points":
            return reference_snr_db(self.pd_at_max_range, self.pfa, self.max_range_m,
                                    self.max_range_rcs_m2, range_ref_m, rcs_ref_m2, g)
        if chain != "array":
            raise ValueError(f"chain must be 'points' or 'array', got {chain!r}")
        n_train = self.cfar_ring_cells(cfar_guard, cfar_train)
        snr = required_array_snr(self.pd_at_max_range, self.n_virtual, n_train, self.pfa,
                                 self.window_enbw(range_window, doppler_window))
        return _referred_db(10 * math.log10(snr), self.max_range_m, self.max_range_rcs_m2,
                            range_ref_m, rcs_ref_m2, g)


def required_snr(pd: float, pfa: float) -> float:
    """Mean SNR (linear) at which a Swerling I target is detected with probability
    ``pd`` by a square-law detector at false-alarm probability ``pfa``:
    Pd = Pfa^(1/(1+SNR)) -> SNR = ln(Pfa) / ln(Pd) - 1."""
    if not 0 < pfa < pd < 1:
        raise ValueError(f"need 0 < pfa < pd < 1, got pfa={pfa!r}, pd={pd!r}")
    return math.log(pfa) / math.log(pd) - 1.0


def reference_snr_db(pd: float, pfa: float, range_m: float, rcs_m2: float,
                     range_ref_m: float = 100.0, rcs_ref_m2: float = 1.0,
                     pattern_gain_db: float = 0.0) -> float:
    """SNR_ref (dB) of a rcs_ref_m2 scatterer at range_ref_m such that a ``rcs_m2``
    Swerling I target at ``range_m`` (m) is detected with probability ``pd``
    (module docstring); ``pattern_gain_db`` (<= 0) the two-way antenna gain there."""
    return _referred_db(10 * math.log10(required_snr(pd, pfa)), range_m, rcs_m2,
                        range_ref_m, rcs_ref_m2, pattern_gain_db)


def _referred_db(snr_req_db: float, range_m: float, rcs_m2: float, range_ref_m: float,
                 rcs_ref_m2: float, pattern_gain_db: float) -> float:
    """The radar equation's scaling of a required SNR (dB) of a ``rcs_m2`` target at
    ``range_m`` to the reference scatterer (module docstring)."""
    return (snr_req_db - 10 * math.log10(rcs_m2 / rcs_ref_m2)
            + 40 * math.log10(range_m / range_ref_m) - pattern_gain_db)


# -- the array chain (measurement mode "array", radar_model/array.py) --------------------


def _log_gammainc(a: float, x: np.ndarray) -> np.ndarray:
    """log P(a, x), P the regularized lower incomplete gamma, also where P underflows:
    scipy's gammainc where it is above 1e-280, else the series
    P(a, x) = x^a e^-x / Gamma(a + 1) sum_k x^k / ((a + 1) ... (a + k)) (there x << a,
    so its terms fall at least as fast as x / (a + 1))."""
    x = np.asarray(x, dtype=float)
    shape = x.shape
    x = x.reshape(-1)
    p = scipy.special.gammainc(a, x)
    with np.errstate(divide="ignore"):
        out = np.log(p)
    small = p < 1e-280
    if small.any():
        xs = x[small]
        term = np.ones_like(xs)
        total = np.ones_like(xs)
        k = 1
        while np.any(term > 1e-17 * total):
            term = term * xs / (a + k)
            total = total + term
            k += 1
        with np.errstate(divide="ignore"):
            out[small] = (a * np.log(xs) - xs - scipy.special.gammaln(a + 1)
                          + np.log(total))
    return out.reshape(shape)


def swerling1_nci_exceedance(tau, snr: float, n_channels: int) -> np.ndarray:
    """P(T > tau) for the non-coherent sum T = sum_v |x_v|^2 of M = n_channels unit-noise
    channels x = A s + n carrying one Swerling I target: s a steering vector (|s_v| = 1),
    A ~ CN(0, snr / M) common to all channels, n ~ CN(0, I). ``snr`` the mean SNR of the
    coherently beamformed peak (|s^H x|^2 / M), linear, noise per channel 1; tau >= 0
    (array). Derivation: in an orthonormal basis whose first vector is u = s / sqrt(M),
    u^H x = A sqrt(M) + u^H n ~ CN(0, 1 + snr) and the other M - 1 coordinates are pure
    unit noise, independent of it, so T = E + G with E ~ Exp(mean mu = 1 + snr) and
    G ~ Gamma(M - 1, 1). Conditioning on G (density g):

        P(T > tau) = P(G > tau) + int_0^tau g(y) exp(-(tau - y) / mu) dy
                   = Q(M-1, tau) + exp(-tau/mu) (1 - 1/mu)^-(M-1) P(M-1, tau (1 - 1/mu))

    (the integral is a Gamma(M-1) density with rate 1 - 1/mu, renormalised), P, Q the
    regularized lower/upper incomplete gamma; M = 1: exp(-tau / mu); snr = 0: Q(M, tau).
    The second term is taken in logs (its factor (1 - 1/mu)^-(M-1) overflows for a small
    snr, where P underflows: _log_gammainc)."""
    tau = np.asarray(tau, dtype=float)
    M = int(n_channels)
    mu = 1.0 + snr
    if M == 1:
        return np.exp(-tau / mu)
    if snr == 0:
        return scipy.special.gammaincc(M, tau)
    a = M - 1
    b = snr / mu                                  # 1 - 1/mu without the cancellation
    with np.errstate(divide="ignore"):
        second = np.exp(-tau / mu - a * math.log(b) + _log_gammainc(a, tau * b))
    return scipy.special.gammaincc(a, tau) + second


def _check_array_args(M, n_train, pfa, enbw):
    if isinstance(M, bool) or not isinstance(M, (int, np.integer)) or not 1 <= M <= MAX_VIRTUAL:
        raise ValueError(f"M must be an integer in [1, {MAX_VIRTUAL}] channels, got {M!r}")
    if isinstance(n_train, bool) or not isinstance(n_train, (int, np.integer)) \
            or not n_train >= 1:
        raise ValueError(f"n_train must be an integer >= 1 training cells, got {n_train!r}")
    if not (isinstance(pfa, (int, float)) and 0 < pfa < 1):
        raise ValueError(f"pfa must be in (0, 1), got {pfa!r}")
    if not (isinstance(enbw, (int, float)) and math.isfinite(enbw) and enbw > 0):
        raise ValueError(f"enbw must be a finite number > 0 (bins), got {enbw!r}")


def array_detection_probability(snr: float, M: int, n_train: int, pfa: float,
                                enbw: float = 1.0) -> float:
    """Exact Pd of the array chain's detector (radar_model/array.py stages 2-3) for a
    Swerling I target at a cell centre (range and Doppler on bin centres, the window
    responses 1 there).

    ``snr``: the path's mean SNR, linear, defined with rectangular windows as the
    beamformed peak's (per-channel |a|^2 = snr / M x noise_power); M channels
    integrated non-coherently, P = sum_v |x_v|^2; CA-CFAR P > alpha / N sum(training)
    over N = ``n_train`` noise-only cells, alpha = array.cfar_alpha(N, M, pfa); ``enbw``
    the product of the range and Doppler windows' equivalent noise bandwidths, bins
    (array.enbw_bins), which raise the per-cell noise while the signal keeps its peak.

    Derivation. Normalising the noise per channel after the windows to sigma^2 = 1, the
    target's SNR is S = snr / enbw and the cell's power is T = E + G, E ~ Exp(mean
    1 + S) (the signal direction), G ~ Gamma(M - 1, 1) (the orthogonal noise), whose
    tail P(T > tau) is swerling1_nci_exceedance (closed form, derived there). The
    training sum is Z ~ Gamma(N M, 1), independent of T, and the threshold tau =
    alpha Z / N, so

        Pd = E_Z[P(T > alpha Z / N)] = int f_{NM}(z) P(T > alpha z / N) dz,

    f_K(z) = z^(K-1) e^-z / Gamma(K), integrated with scipy.integrate.quad (epsabs
    1e-12, epsrel 1e-10) between Z's 1e-15 and 1 - 1e-15 quantiles (truncation <= 2e-15):
    Pd to ~1e-11 absolute (against the closed form of M = 1, (1 + alpha / (N (1 +
    S)))^-N, the test holds 1e-6). snr = 0 gives pfa (the definition of alpha).
    """
    _check_array_args(M, n_train, pfa, enbw)
    if not (isinstance(snr, (int, float)) and math.isfinite(snr) and snr >= 0):
        raise ValueError(f"snr must be a finite number >= 0 (linear), got {snr!r}")
    M, N = int(M), int(n_train)
    beta = cfar_alpha(N, M, float(pfa)) / N
    S = snr / enbw
    K = float(N * M)
    lo = float(scipy.special.gammaincinv(K, 1e-15))
    hi = float(scipy.special.gammainccinv(K, 1e-15))
    log_norm = float(scipy.special.gammaln(K))

    def integrand(z):
        return math.exp((K - 1) * math.log(z) - z - log_norm) * float(
            swerling1_nci_exceedance(beta * z, S, M))

    val, _ = scipy.integrate.quad(integrand, lo, hi, points=[max(K - 1, lo)],
                                  epsabs=1e-12, epsrel=1e-10, limit=200)
    return min(max(val, 0.0), 1.0)


def required_array_snr(pd: float, M: int, n_train: int, pfa: float,
                       enbw: float = 1.0) -> float:
    """The snr (linear, as array_detection_probability defines it) at which the array
    chain detects a Swerling I target at a cell centre with probability ``pd``: the root
    of array_detection_probability(snr) = pd (brentq, relative tolerance 1e-12; Pd
    rises monotonically from pfa at snr = 0)."""
    _check_array_args(M, n_train, pfa, enbw)
    if not (isinstance(pd, (int, float)) and pfa < pd < 1):
        raise ValueError(f"need pfa < pd < 1, got pfa={pfa!r}, pd={pd!r}")

    def excess(snr):
        return array_detection_probability(snr, M, n_train, pfa, enbw) - pd

    hi = enbw * required_snr(pd, pfa) / M       # a fixed threshold on one channel's worth
    while excess(hi) < 0:
        hi *= 4.0
        if hi > 1e15:
            raise ValueError(f"no snr below 1e15 reaches pd={pd!r}")
    return float(scipy.optimize.brentq(excess, 0.0, hi, xtol=1e-12, rtol=1e-12))


def datasheet_names() -> list[str]:
    """The datasheets shipped under radar_model/datasheets/ (file stems), sorted."""
    root = resources.files("radar_model") / "datasheets"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def load_datasheet(name_or_path: str | Path) -> Datasheet:
    """A :class:`Datasheet` from a shipped name ("asn850") or a path to a TOML file
    (anything with a "/" or ending in ".toml", or a Path). ValueError, one line naming
    the file and the field, for an unknown name, a missing or unreadable file, bad
    TOML, an unknown or missing key or a bad value."""
    if isinstance(name_or_path, str) and not name_or_path.endswith(".toml") \
            and "/" not in name_or_path and "\\" not in name_or_path:
        names = datasheet_names()
        if not _NAME.match(name_or_path) or name_or_path not in names:
            raise ValueError(f"datasheet: unknown name {name_or_path!r}; shipped: "
                             f"{', '.join(names)} (or give a path to a .toml file)")
        where = f"datasheet {name_or_path}"
        text = (resources.files("radar_model") / "datasheets" / f"{name_or_path}.toml"
                ).read_text(encoding="utf-8")
    elif isinstance(name_or_path, (str, Path)):
        path = Path(name_or_path)
        where = f"datasheet {path}"
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"{where}: cannot read it ({type(exc).__name__}: "
                             f"{exc.strerror if isinstance(exc, OSError) else exc})") from None
    else:
        raise ValueError(f"datasheet: expected a name or a path, got {name_or_path!r}")
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{where}: not valid TOML ({exc})") from None
    return from_table(Datasheet, table, where)
