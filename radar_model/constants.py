"""Tolerances and fixed numbers of the radar model, in one place.

Each has its unit and where it comes from (a source, or the assumption it
states). Physical model parameters with a source of their own (class RCS, the
radar's data-sheet figures) live beside the model they parametrize
(scene.CLASS_RCS_M2, spec.RadarSpec); what is here are the numbers a reader
would otherwise meet bare in the code.
"""

from __future__ import annotations

import math

import numpy as np

# -- physics -------------------------------------------------------------------------

#: Speed of light in vacuum, m/s (exact, SI definition of the metre).
SPEED_OF_LIGHT_MPS = 299_792_458.0
#: 10 log10(4 pi), dB: the 4 pi of the bistatic radar equation (Mosaic Eq. 1)
#: for a wall treated as a relay scatterer.
C4PI_DB = 10 * math.log10(4 * math.pi)

# -- numerical guards ----------------------------------------------------------------

#: Smallest power ratio converted to dB (dimensionless, = -300 dB): an aspect gain
#: of exactly 0 (a face turned away) gives a finite, hopelessly weak path instead of
#: -inf. Far below any threshold, so it never decides a detection.
POWER_FLOOR = 1e-30
#: Floor on |ray . normal| (m, ray lengths are tens of metres) in the image-method
#: intersection and on a ray's box-frame component in the slab test: a ray parallel
#: to a plane or a slab gets a huge finite parameter t instead of a division by 0.
PARALLEL_GUARD = 1e-12
#: Parametric tolerance (fraction of the leg, dimensionless) at both ends of a leg in
#: the occlusion slab test: an end point on a box's own surface does not block it.
SEGMENT_END_EPS = 1e-6

# -- scene ---------------------------------------------------------------------------

#: How far out of its face a scattering centre sits, m (keeps it off its own box, so
#: the occlusion test does not see a centre blocked by its own vehicle). Assumption:
#: > SEGMENT_END_EPS x a leg, << any vehicle dimension.
SURFACE_OFFSET_M = 0.02
#: visible_fraction below this = occluded (dimensionless; the paper's "almost fully
#: occluded", mmTunnel Section 4: read as less than a quarter in direct view).
OCCLUDED_BELOW = 0.25

# -- the tunnel surface ---------------------------------------------------------------

#: Default largest image-point error of the faceted wall, m: the E_c and E_p of
#: mmTunnel Eq. 4 (surface.build_facets); an eighth of the 2 m range resolution, so
#: facetting moves a ghost far less than a range cell (assumption).
FACET_MAX_ERROR_M = 0.25

# -- the inner wall of a curve (radar._tunnel_blocked) -------------------------------

#: Fractions along a leg at which it is tested against the tunnel's circle
#: (dimensionless): 10 samples, the ends left out (they lie on a wall facet or a
#: vehicle). Assumption: a leg cuts the inner wall of a curve over metres, far
#: more than a tenth of its length, so 10 samples find it.
LEG_SAMPLES = np.linspace(0.05, 0.95, 10)
LEG_SAMPLES.setflags(write=False)
#: A sample counts as outside the tunnel when beyond radius + this, m. Assumption:
#: above the ~3 cm by which the lateral offset from a segment's chord line departs
#: from the road frame's n (the chord's sagitta) and the facets' chord-vs-arc error,
#: so a leg ending on a wall facet is not blocked by its own wall.
WALL_CLEARANCE_M = 0.05

# -- the specular search (paths) -----------------------------------------------------

#: Prefilter margin on the chord coordinate w, m: a sector is searched when its
#: specular point, seen from PREFILTER_FRAMES segments spread from the radar's to
#: the point's, comes within this of its chord. Assumption, checked by the test that
#: the search equals the plain 3D search (test_section_search_equals_the_plain_3d_search).
PREFILTER_MARGIN_M = 0.5
#: Segments (frames) the prefilter looks from, evenly spread from the radar's segment
#: to the scatterer's, both ends included (count; >= 2).
PREFILTER_FRAMES = 5
#: Fixed-point iterations for a road facet's segment (count): the specular point's
#: segment is updated until it stays; the road is flat, so it settles in 1-2 steps,
#: 6 is a safe cap (pairs still moving fail the facet bounds).
ROAD_SEGMENT_ITERATIONS = 6
#: Bisection steps beyond ceil(log2(segments)) in the curved search (count): slack
#: for pairs whose specular point sits on a segment boundary.
BISECT_EXTRA_STEPS = 2

# -- measurement ---------------------------------------------------------------------

#: Bits per range, azimuth and Doppler bin index in a resolution cell's int64 key
#: (3 x 21 = 63 bits); azimuth and Doppler indices are offset by 2^20 so negative
#: bins stay positive. Holds +-2^20 bins each, far beyond any field of view.
CELL_KEY_BITS = 21
#: Clutter (false alarms that pass the static filter): |v_d| uniform between
#: max(static_filter_mps, CLUTTER_MIN_SPEED_MPS) and CLUTTER_MAX_SPEED_MPS, m/s, either
#: sign; SNR the threshold plus an exponential excess of mean CLUTTER_EXCESS_DB, dB.
#: Assumption: false alarms just above the threshold, at road-traffic speeds.
CLUTTER_MIN_SPEED_MPS = 0.1
CLUTTER_MAX_SPEED_MPS = 20.0
CLUTTER_EXCESS_DB = 2.0

# -- pose checks ---------------------------------------------------------------------

#: The radar's boresight must be within this of the road's heading, either way, rad
#: (a traffic radar looks along the road; beyond it the road leaves the field of view).
MAX_YAW_OFF_ROAD_RAD = math.radians(60)
#: A wall-mounted radar sits this far in from the wall, m (bracket depth; assumption).
WALL_INSET_M = 0.3
