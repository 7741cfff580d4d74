"""GLSL shaders generated from the parameter schema, one idea a module:

- :mod:`._shader`: :func:`generate_shader`, the image shader of each target (its camera, sun and
  step uniforms, its entry point, the direct and tables modes); the targets are described there;
- :mod:`._parameters`: the parameter block, generated from :data:`atmos._schema.PARAMETERS`;
- :mod:`._source`: a shader put together (``#version``, header, defines, block, the libraries in
  ``atmos/glsl/``, entry point), and :func:`with_defines`;
- :mod:`._sky_view`: the sky-view and cells passes of the tables mode;
- :mod:`._direct_tiles`: the tiles of its split draws (the screen tiles that hold a pixel integrated directly);
- :mod:`._tables` and :mod:`._table_passes`: the tables of ``scattering="multiple"`` and their passes;
- :mod:`._rules`: the Gauss–Legendre rules carried as constant arrays;
- :mod:`._shadertoy`: the Shadertoy entry point and a harness to run it elsewhere;
- :mod:`._limits`, :mod:`._literals`: loop bounds; float literals and ASCII text.

Examples
--------
>>> generate_shader("glsl").splitlines()[0]
'#version 330 core'
"""

from ._direct_tiles import DIRECT_TILE, direct_tile_grid, generate_direct_tiles_shader
from ._limits import GAUSS_RULE_STEPS, MAX_GAUSS_SUN_STEPS, MAX_SHADER_SUN_STEPS, MAX_SUN_STEPS, MAX_VIEW_STEPS
from ._literals import float_literal
from ._parameters import parameter_uniforms
from ._rules import gauss_rule_table
from ._shader import CAMERA_UNIFORMS, SHADER_MODES, generate_shader, markdown_uniforms, uniform_names
from ._shadertoy import SHADERTOY_VIEW, shadertoy_harness
from ._sky_view import (
    REALTIME_TABLES,
    SKY_VIEW_MULTIPLE_STEPS,
    SKY_VIEW_SIZE,
    SKY_VIEW_STEPS,
    SKY_VIEW_SUN_STEPS,
    SKY_VIEW_TEXTURES,
    generate_sky_view_shader,
)
from ._source import (
    TARGETS,
    _assemble,  # noqa: F401 (white-box tests assemble their own entry points)
    library_source,
    realtime_library_source,
    with_defines,
)
from ._table_passes import generate_table_shader
from ._tables import (
    TABLE_PASSES,
    TABLE_READS,
    TABLE_UNIFORMS,
    VIEW_TABLES,
    _table_defines,  # noqa: F401 (white-box tests check the library against it)
    table_shape,
)

__all__ = [
    "TARGETS",
    "CAMERA_UNIFORMS",
    "MAX_VIEW_STEPS",
    "MAX_SHADER_SUN_STEPS",
    "MAX_SUN_STEPS",
    "MAX_GAUSS_SUN_STEPS",
    "GAUSS_RULE_STEPS",
    "gauss_rule_table",
    "TABLE_PASSES",
    "TABLE_READS",
    "TABLE_UNIFORMS",
    "VIEW_TABLES",
    "table_shape",
    "generate_shader",
    "generate_table_shader",
    "SHADER_MODES",
    "SKY_VIEW_SIZE",
    "SKY_VIEW_STEPS",
    "SKY_VIEW_SUN_STEPS",
    "SKY_VIEW_MULTIPLE_STEPS",
    "SKY_VIEW_TEXTURES",
    "REALTIME_TABLES",
    "generate_sky_view_shader",
    "DIRECT_TILE",
    "direct_tile_grid",
    "generate_direct_tiles_shader",
    "parameter_uniforms",
    "uniform_names",
    "library_source",
    "realtime_library_source",
    "with_defines",
    "SHADERTOY_VIEW",
    "shadertoy_harness",
    "float_literal",
    "markdown_uniforms",
]
