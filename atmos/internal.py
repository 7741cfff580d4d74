"""Semi-public helpers for atmos's sibling package :mod:`fitting`, the benchmarks and tests.

Everything here is re-exported from atmos's private modules so that ``fitting`` depends on
names, not on the module layout; like ``equinox.internal``, there is no stability promise
beyond this repository.
"""

from ._files import (
    atomic_path,
    check_output_folder,
    check_output_path,
    dumps_json,
    finite_or_none,
    read_json,
    write_text_atomic,
)
from ._image import encode_srgb, read_image_header
from ._integrator import (
    DEFAULT_TABLE_SIZES,
    DEFAULT_VIEW_TABLE_SIZES,
    FULL_PHYSICS,
    REALTIME_TABLE_SIZES,
    Medium,
    Physics,
    TableSizes,
    ViewTable,
    ViewTableSizes,
    integrate_ray,
    scattering_tables,
)
from ._options import option_value, positive_float
from ._rays import check_view, view_positions, view_rays, view_shape, view_size
from ._render import (
    DEFAULT_TILE_SIZE,
    atmosphere_tables,
    check_outside_planet,
    check_quadrature,
    check_scattering,
    check_steps,
    check_sun_direction,
    clear_table_cache,
    float_dtype,
    multiple_for,
    origin_view_table,
    ray_bucket,
    rays_meet_sphere,
)
from ._resources import check_memory
from ._schema import is_real_array

__all__ = [
    "DEFAULT_TABLE_SIZES",
    "DEFAULT_VIEW_TABLE_SIZES",
    "DEFAULT_TILE_SIZE",
    "REALTIME_TABLE_SIZES",
    "TableSizes",
    "ViewTable",
    "ViewTableSizes",
    "origin_view_table",
    "clear_table_cache",
    "multiple_for",
    "scattering_tables",
    "FULL_PHYSICS",
    "Physics",
    "atmosphere_tables",
    "check_scattering",
    "Medium",
    "atomic_path",
    "check_memory",
    "check_output_folder",
    "check_output_path",
    "check_outside_planet",
    "check_quadrature",
    "check_steps",
    "check_sun_direction",
    "dumps_json",
    "encode_srgb",
    "finite_or_none",
    "read_json",
    "float_dtype",
    "integrate_ray",
    "is_real_array",
    "option_value",
    "positive_float",
    "ray_bucket",
    "rays_meet_sphere",
    "read_image_header",
    "write_text_atomic",
    # a Camera or Rays, alike (atmos._rays)
    "check_view",
    "view_positions",
    "view_rays",
    "view_shape",
    "view_size",
]
