"""Pure-numpy real spherical harmonics for PRT Bake.

Conventions (DEVELOPERS.md): order n = n*n coefficients, index i = l(l+1)+m; real SH with the
Condon-Shortley phase (y_1^-1 = -0.488603 y, y_1^0 = 0.488603 z, y_1^1 = -0.488603 x); Z up;
Blender equirect mapping u = 0.5 - atan2(y, x)/(2 pi), v = 0.5 + asin(z)/pi, arrays (H, W, C)
with row 0 at the top.  Float64 internally.  No bpy, no scipy.
"""

from ._util import MAX_ORDER
from .basis import basis, evaluate, project_samples, row_sums
from .projection import (direction_to_equirect_uv, equirect_directions, fejer1_weights,
                         legendre_rows, project_equirect)
from .rotation import ORTHONORMAL_TOL, check_rotation, rotate, rotation, rotation_z
from .irradiance import (clamped_cosine_coeffs, convert_phase, cosine_convolution_weights,
                         cosine_lobe, irradiance, per_coefficient, rh_irradiance)
from .sampling import (cosine_hemisphere, fibonacci_sphere, hemisphere_directions,
                       random_rotation, sobol_2d, sobol_2d_uint, tangent_frames)
from .windowing import apply_window, dering, window
from .truncation import (band_power, choose_order, irradiance_band_energy, irradiance_truncation_error,
                         truncation_error_from_energy)
from .sun import Sun, detect_sun, disc_directions, disc_radius, sun_coefficients, sun_lighting
from .exr import read_exr, write_exr

__all__ = [
    "MAX_ORDER", "basis", "evaluate", "project_samples", "row_sums",
    "project_equirect", "equirect_directions", "direction_to_equirect_uv", "fejer1_weights",
    "legendre_rows",
    "rotation", "rotate", "rotation_z", "check_rotation", "ORTHONORMAL_TOL",
    "irradiance", "cosine_convolution_weights", "per_coefficient", "clamped_cosine_coeffs",
    "cosine_lobe", "convert_phase", "rh_irradiance",
    "fibonacci_sphere", "sobol_2d", "sobol_2d_uint", "cosine_hemisphere", "tangent_frames",
    "hemisphere_directions", "random_rotation",
    "window", "apply_window", "dering",
    "band_power", "irradiance_band_energy", "truncation_error_from_energy", "irradiance_truncation_error",
    "choose_order", "Sun", "detect_sun", "disc_directions", "disc_radius", "sun_coefficients", "sun_lighting",
    "read_exr", "write_exr",
]
