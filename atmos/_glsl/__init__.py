"""GLSL shaders generated from the parameter schema (see :mod:`atmos._glsl._shader`)."""

from ._shader import *  # noqa: F403
from ._shader import VIEW_TABLES, _assemble, _table_defines, realtime_library_source, with_defines  # noqa: F401
from ._shader import __all__  # noqa: F401
