"""Spin from the smeared marker images themselves (analysis by synthesis).

At a long exposure a marker is not a mark: at 3 ms and 150 rps it turns 160°
while the shutter is open, and what the camera records is a faint arc (a
7 mm dot covers ~20° of the ball, so any one pixel of the arc is dark for
about an eighth of the exposure). The detector's mid-exposure marker centres
then scatter by 10–20° and the dot's arc and the X's arc, on opposite poles,
together look much the same in every frame: the marker fit reads a half or a
whole turn per frame. This module instead predicts what each frame's ball
should look like for a given spin — the dot and, opposite it, the X, each
swept across the exposure while the ball also flies — and fits the spin to
the pixels. The length of each arc gives |ω|·exposure, which no alias shares
(ω ± fps/2 changes it by 120° at 3 ms), and the arcs' advance from frame to
frame gives the rate and its sign to a fraction of a percent.

Stages, each a pure function of arrays:

1. :func:`darkening` — each frame's ball on a grid in ball-radius units,
   divided by the mean of its neighbours (the ball without the markers,
   which move on) and with what stays put across the segment removed. The
   model is put through the same linear filter (:func:`reference_filter`):
   at a long exposure a marker's arc covers a point in half the frames, so
   the neighbours are not free of ink, and a model that ignored this fitted
   markers too large and axes tilted (4° on a ball 10 px across).
2. :func:`surface_normals` — the ball surface under each grid point at
   several instants through the exposure (the ball's own flight included).
3. :func:`coarse_search` — for one axis, every rate (0.1 rps steps) and
   phase at once: per frame, the darkening mapped to the ball's latitude and
   longitude (turned back by the smear) and correlated with a marker over
   longitude by FFT; across frames, a coherent sum over ω as a matrix product
   on the phase harmonics.
4. :func:`refine` — least squares on axis, rate, dot direction and marker
   size, the markers' darkness solved linearly at every step (variable
   projection, the model's Jacobian analytic).
5. :func:`measure_smear` — the candidates of every axis refined; the best,
   with how much better it explains the images than the best other rate.

Modules: ``views`` (stages 1–2: the ball's images sampled and filtered,
the surface under each sample), ``model`` (the markers' coverage and
darkness), ``search`` (stages 3–4: coarse search and refinement) and
``measure`` (stage 5 and the segment result).

Nothing here assumes the marker size, the ball's colour or the lighting: the
marker's angular radius is fitted, its darkness solved, the background taken
from the footage.
"""

from __future__ import annotations

from .measure import (
    AGREE_DEG,
    MAX_SMEAR_PHASE_RESIDUAL_DEG,
    MIN_AGREEING_SHARE,
    MIN_MARGIN,
    MIN_MARKER_CIRCLE_PX,
    SmearMeasurement,
    distinct,
    explained_by,
    fit_near,
    images_rule_out,
    measure_smear,
    smear_axes,
    spin_from_smear,
)
from .measure import _measurement as _measurement
from .measure import _refine_best as _refine_best
from .measure import _with_mirror as _with_mirror
from .model import _EDGE as _EDGE
from .model import _TANH_SATURATED as _TANH_SATURATED
from .model import (
    MAX_RHO_RAD,
    SEARCH_RHO_RAD,
    coverage,
)
from .model import _coverage_jacobian_per_view as _coverage_jacobian_per_view
from .model import _coverage_per_view as _coverage_per_view
from .model import _marker_cover as _marker_cover
from .model import _marker_directions as _marker_directions
from .model import _solve_darkness as _solve_darkness
from .model import _solve_darkness_columns as _solve_darkness_columns
from .model import _tanh_edge as _tanh_edge
from .search import _HARMONICS as _HARMONICS
from .search import _LAT as _LAT
from .search import _LON as _LON
from .search import _N_LAT as _N_LAT
from .search import _N_LON as _N_LON
from .search import (
    SmearCandidate,
    SmearFit,
    coarse_search,
    frame_phase_offsets,
    refine,
)
from .search import _correlation_harmonics as _correlation_harmonics
from .search import _frame_map_stack as _frame_map_stack
from .search import _harmonic_phasors as _harmonic_phasors
from .search import _sphere_coords as _sphere_coords
from .search import _tangent as _tangent
from .search import _tangent_derivatives as _tangent_derivatives
from .search import _templates as _templates
from .views import (
    HALF_WINDOW,
    BallViews,
    FloatArray,
    darkening,
    exposure_instants,
    reference_filter,
    sample_ball_views,
    surface_normals,
)
from .views import _grey_at as _grey_at
from .views import _window_mean as _window_mean

__all__ = [
    "AGREE_DEG",
    "HALF_WINDOW",
    "MAX_RHO_RAD",
    "MAX_SMEAR_PHASE_RESIDUAL_DEG",
    "MIN_AGREEING_SHARE",
    "MIN_MARGIN",
    "MIN_MARKER_CIRCLE_PX",
    "SEARCH_RHO_RAD",
    "BallViews",
    "FloatArray",
    "SmearCandidate",
    "SmearFit",
    "SmearMeasurement",
    "coarse_search",
    "coverage",
    "darkening",
    "distinct",
    "explained_by",
    "exposure_instants",
    "fit_near",
    "frame_phase_offsets",
    "images_rule_out",
    "measure_smear",
    "reference_filter",
    "refine",
    "sample_ball_views",
    "smear_axes",
    "spin_from_smear",
    "surface_normals",
]
