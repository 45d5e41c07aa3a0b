"""Tolerances and fixed numbers of the detector, in one place (the detector imports
nothing from the other packages, so it keeps its own). Each has its unit and the
reason for its value."""

from __future__ import annotations

#: Floor on |x_ghost - x_radar| in Eq. 19's slope b1, m: a ghost straight across the
#: tunnel from the radar (never in the sensing region, 50-350 m along the road).
MIN_DX_M = 1e-9
#: Floor on |g'(x_s)| in the Newton step on Eq. 23 (dimensionless): a tangency (the line grazes
#: the offset curve), where the step is undefined; the step then fails to converge.
MIN_SLOPE = 1e-12
#: Newton on Eq. 23 stops when every step is below this, m (a nanometre).
NEWTON_STEP_M = 1e-9
#: A (ghost, sector) solve counts as converged when its last step is below this, m:
#: a millimetre, far below the radar's 2 m range resolution.
NEWTON_CONVERGED_M = 1e-6
#: Newton iterations on Eq. 23, from the radar-ghost midpoint. Measured on a frame
#: of 12 vehicles in the curved preset: of 258 (ghost, sector) solves with a root,
#: 226 converge within 5, 253 within 6, 257 within 8 and 12 (the last needs more).
NEWTON_ITERATIONS = 12
#: The path angle used when Algorithm.path_angle_deg is 0: just under Eq. 4's limit
#: (dimensionless factor), so E_p stays strictly inside the error budget.
PATH_ANGLE_MARGIN = 0.999
#: Dividing points closer than this to the model's end are not cut, m.
CUT_TOL_M = 1e-9
#: brentq's absolute tolerance on the dividing points' x (Eq. 3), m.
CUT_XTOL_M = 1e-12
